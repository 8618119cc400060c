"""Every observation a DRL policy here reads, and what it may choose (masks, action layout):
numpy-batched over copies, no torch, one module.

- The paper's state (`encode`): one flat vector per copy (`aoibench.drl.env` serves it to
  Gymnasium; the DQN's `obs="flat"`, the PPO's `features="env"`).
- Per-UAV geometry (`uav_features`): the DQN's `obs="geo"`, one vector per UAV.
- The PPO's geometry observation (`geometry_observer`): the paper's state plus per-UAV cover
  flags, offsets to the nearest covering cells, a fuel ratio and, for its field head, the
  distance after each move.
- Device tokens (`observe_tokens`, `Tokens`): the size-invariant view of the generalising
  policy (`aoibench.drl.ppo_general`).
- Masks (`move_masks`, `battery_safe_moves`, `learned_mask`) and the action layout of the
  per-instance learners (`action_sizes`, `to_env_actions`).

Distances to coverage are one rule everywhere: the fewest moves (Chebyshev with 9 directions,
Manhattan with 5) from a cell to the nearest cell covering the device,
`aoibench.problem.geometry.cover_distance` (= `cover_geometry(inst).dist`). Where an encoder
also needs *which* nearest cell (an offset to it, the reserve there), ties go to the lowest
cell index (`cover_geometry(inst).nearest`), except the PPO's offsets, which were trained with
ties to the straighter path first (`nearest_cover_offsets`); changing either changes what
trained weights read.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from aoibench.problem import LANDED, RETURNING, Instance, SimState
from aoibench.problem import geometry as problem_geometry
from aoibench.problem.geometry import cover_geometry, move_metric, nearest_cover_straight
from aoibench.problem.schedule import schedule_by_index, weighted_age

# ---------------------------------------------------------------------------------------------
# The paper's state (one flat vector per copy; layout in `aoibench.drl.env`)


def age_scale(inst: Instance) -> float:
    """tau of the age feature: the steady age of round-robin service, D / U (at least 1)."""
    return max(inst.n_devices / max(inst.n_uav, 1), 1.0)


def age_features(inst: Instance, age: np.ndarray) -> np.ndarray:
    """A_d -> 1 - exp(-(A_d - 1) / tau) in [0, 1): monotone, 0 right after a delivery, and
    steep where scheduling decisions are made (ages around D / U), where A_d / A_max would
    squeeze every useful difference into a few hundredths."""
    return 1.0 - np.exp(-(age - 1.0) / age_scale(inst))


def encode_dim(inst: Instance) -> int:
    """Length of `encode`'s vector: 5 U + D + 1."""
    return 5 * inst.n_uav + inst.n_devices + 1


def encode(inst: Instance, state: SimState) -> np.ndarray:
    """The normalised state vector of every copy, [B, encode_dim] float32 (the paper's state,
    its layout in `aoibench.drl.env`'s docstring)."""
    tb = inst.tables
    n1 = max(inst.n - 1, 1)
    col = (state.pos % inst.n) / n1
    row = (state.pos // inst.n) / n1
    margin = np.clip((state.energy - tb.reserve[state.pos]) / inst.quanta, -1.0, 1.0)
    returning = (state.mode == RETURNING).astype(np.float64)
    landed = (state.mode == LANDED).astype(np.float64)
    age = age_features(inst, state.age)
    frac = np.full((state.batch, 1), min((state.t - 1) / inst.horizon, 1.0))
    obs = np.concatenate([col, row, margin, returning, landed, age, frac], axis=1)
    return obs.astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Masks and the action layout of the per-instance learners


def move_masks(inst: Instance, state: SimState) -> np.ndarray:
    """[B, U, directions] True for moves that keep the UAV inside the grid (hover always)."""
    return ~inst.tables.move_clipped[state.pos][:, :, : inst.directions]


def battery_safe_moves(inst: Instance, state: SimState) -> np.ndarray:
    """[B, U, directions] True for moves after which the UAV can still get home (hover always;
    a returning or landed UAV's action is ignored by the simulator, so all stay valid)."""
    tb = inst.tables
    nxt = tb.move_next[state.pos][:, :, : inst.directions]  # [B, U, V]
    moved = (nxt != state.pos[:, :, None]).astype(np.int64)
    cost = tb.cost[state.pos[:, :, None], moved, 1]  # worst case: it also relays
    ok = state.energy[:, :, None] - cost >= tb.reserve[nxt]
    ok[:, :, 0] = True
    ok |= (state.mode != 0)[:, :, None]
    return ok


def learned_mask(inst: Instance, state: SimState, *, rule_schedule: bool,
                 mask_uncovered: bool = False, mask_battery: bool = False) -> np.ndarray:
    """[B, K] True for the actions a DRL policy may take, in its component layout: the moves
    that stay in the grid (and, with `mask_battery`, keep a way home) and, when the schedule is
    learned rather than the max-age rule, every schedule, or with `mask_uncovered` only the
    covered devices and "none"."""
    mm = move_masks(inst, state)
    if mask_battery:
        mm = mm & battery_safe_moves(inst, state)
    if rule_schedule:
        return mm.reshape(state.batch, -1)
    sm = np.ones((state.batch, inst.n_uav, inst.n_devices + 1), dtype=bool)
    if mask_uncovered:
        sm[:, :, 1:] = inst.tables.cover[state.pos]
    return np.concatenate([mm, sm], axis=2).reshape(state.batch, -1)




def action_sizes(inst: Instance, learned_schedule: bool) -> list[int]:
    """Sizes of the learned action components: (move_1, sched_1, move_2, ...) with a learned
    schedule, (move_1, move_2, ...) with the rule schedule."""
    per = [inst.directions, inst.n_devices + 1] if learned_schedule else [inst.directions]
    return per * inst.n_uav


def rule_schedule(inst: Instance, state: SimState) -> np.ndarray:
    """[B, U] the rule schedule: each UAV serves the covered device of largest theta_d * A_d
    that no lower-numbered UAV serves in this slot (0 when it covers none)."""
    return schedule_by_index(inst, state, weighted_age(inst, state))


def to_env_actions(inst: Instance, state: SimState, comp: np.ndarray, learned_schedule: bool
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Learned components [B, K] -> (moves [B, U], schedule [B, U]) for the simulator: the
    rule schedule fills in when it is not learned."""
    if not learned_schedule:
        return comp, rule_schedule(inst, state)
    a = comp.reshape(state.batch, inst.n_uav, 2)
    return a[:, :, 0], a[:, :, 1]


# ---------------------------------------------------------------------------------------------
# Per-UAV geometry (the DQN's obs="geo"), one vector per UAV of every copy:
#
#   per device d (6 D values, device-major): age feature 1 - exp(-(A_d - 1) / tau)
#     (`age_features`), weight theta_d / max theta, covered (1 when u's cell covers d now),
#     moves from u's cell to the nearest cell covering d / (n - 1), offset (column, row) to
#     that cell / (n - 1);
#   per UAV (7 values): x, y of its cell / (n - 1), battery margin (e - reserve) / e_max,
#     distance home / (n - 1), returning and landed flags, slot fraction (t - 1) / T;
#   the other UAVs (2 (U - 1) values): their offsets from u, in the order u+1, u+2, ... mod U;
#   UAV id (U values): one-hot of u.
#
# Everything is a table lookup indexed by the UAV cells: a loop over UAVs, never over copies.

PER_DEVICE = 6
PER_UAV = 7


@dataclass(frozen=True, eq=False)
class Geometry:
    """Move distances and offsets from every cell to every device's nearest covering cell."""

    dist: np.ndarray  # [C, D] moves from cell c to the nearest cell covering d (0: c covers d)
    offset: np.ndarray  # [C, D, 2] (d column, d row) from c to that cell
    cell_ij: np.ndarray  # [C, 2] (column, row) of every cell


def move_distance(inst: Instance, a_ij: np.ndarray, b_ij: np.ndarray) -> np.ndarray:
    """Moves between cells (..., 2) and (..., 2): Chebyshev with 9 directions, else Manhattan
    (`geometry.move_metric`)."""
    d = a_ij - b_ij
    return move_metric(inst.directions, d[..., 0], d[..., 1])


@lru_cache(maxsize=32)
def _geometry(inst: Instance) -> Geometry:
    # `cover_geometry`'s nearest cell has the lowest index among ties, the rule of an argmin
    # over all cells that these features were defined with; it needs no [C, C] table.
    geo = cover_geometry(inst)
    dist = geo.dist.astype(np.int64)
    offset = (geo.cell_ij[geo.nearest] - geo.cell_ij[:, None, :]).astype(np.int64)
    ij = geo.cell_ij
    for a in (dist, offset):
        a.setflags(write=False)
    return Geometry(dist=dist, offset=offset, cell_ij=ij)


def geometry(inst: Instance) -> Geometry:
    """The (cached) geometry tables of an instance."""
    return _geometry(inst)


def uav_feature_dim(inst: Instance) -> int:
    """Length of one UAV's feature vector."""
    u = inst.n_uav
    return PER_DEVICE * inst.n_devices + PER_UAV + 2 * (u - 1) + u


def uav_features(inst: Instance, state: SimState) -> np.ndarray:
    """[B, U, uav_feature_dim] float32 observation of every UAV of every copy (module docstring)."""
    geo, tb = geometry(inst), inst.tables
    b, u, d = state.batch, inst.n_uav, inst.n_devices
    scale = float(max(inst.n - 1, 1))
    pos = state.pos  # [B, U]
    age = np.broadcast_to(age_features(inst, state.age)[:, None, :], (b, u, d))
    w = tb.weights / max(float(tb.weights.max(initial=0.0)), 1e-9)
    dev = np.stack([
        age,
        np.broadcast_to(w, (b, u, d)),
        tb.cover[pos],
        geo.dist[pos] / scale,
        geo.offset[pos][..., 0] / scale,
        geo.offset[pos][..., 1] / scale,
    ], axis=3).reshape(b, u, PER_DEVICE * d)
    ij = geo.cell_ij[pos]  # [B, U, 2]
    own = np.stack([
        ij[..., 0] / scale,
        ij[..., 1] / scale,
        np.clip((state.energy - tb.reserve[pos]) / inst.quanta, -1.0, 1.0),
        tb.home[pos] / scale,
        (state.mode == RETURNING).astype(np.float64),
        (state.mode == LANDED).astype(np.float64),
        np.full((b, u), min((state.t - 1) / inst.horizon, 1.0)),
    ], axis=2)
    others = [np.roll(ij, -s, axis=1) - ij for s in range(1, u)]  # [B, U, 2] each
    rel = (np.concatenate(others, axis=2) / scale) if others else np.zeros((b, u, 0))
    ids = np.broadcast_to(np.eye(u), (b, u, u))
    return np.concatenate([dev, own, rel, ids], axis=2).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# The PPO's geometry observation (one flat vector per copy)


def nearest_cover_offsets(inst: Instance) -> np.ndarray:
    """[C, D, 2] (dx, dy) / (n-1) from each cell to the nearest cell covering each device (by
    the number of moves: Chebyshev distance with 9 directions, Manhattan with 5; ties to the
    straighter path, then the lowest cell; 0 where no cell covers it). From
    `geometry.nearest_cover_straight`: no [C, C] table."""
    n = inst.n
    near = nearest_cover_straight(inst).astype(np.int64)  # [C, D], -1: none covers
    cells = np.arange(n * n)[:, None]
    out = np.stack([near % n - cells % n, near // n - cells // n], axis=2).astype(np.float64)
    out[near < 0] = 0.0
    return out / max(n - 1, 1)


def capped_cover_distance(inst: Instance) -> np.ndarray:
    """[C, D] moves from each cell to the nearest cell covering each device (Chebyshev with 9
    directions, Manhattan with 5), capped at n (also where no cell covers it), as float64.
    The cap is the feature as trained so far: it was the "no cell" value of a minimum over
    all cells, so a Manhattan distance above n reads n (kept, for equal observations)."""
    return np.minimum(problem_geometry.cover_distance(inst), inst.n).astype(np.float64)


def move_cover_distance(inst: Instance) -> np.ndarray:
    """[C, directions, D] `capped_cover_distance` after each move, in moves."""
    return capped_cover_distance(inst)[inst.tables.move_next[:, : inst.directions]]


@lru_cache(maxsize=4)
def observer_tables(inst: Instance, field: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """(offsets [C, D, 2], field [C, M, D] or None) of `geometry_observer`, float32 and cached per
    instance: every evaluation builds an observer, and on 101x101 / 500 devices the tables take
    seconds and 0.2 GB (float32 holds the same values: observations are float32 in the end)."""
    offsets = nearest_cover_offsets(inst).astype(np.float32)
    table = (move_cover_distance(inst) / max(inst.n - 1, 1)).astype(np.float32) if field else None
    for a in (offsets, table):
        if a is not None:
            a.setflags(write=False)
    return offsets, table


def geometry_observer(inst: Instance, field: bool) -> Callable[[SimState], np.ndarray]:
    """state -> [B, obs_dim] float32: the PPO's "geometry" observation. `encode`'s state, then
    per UAV its cover flags [D], the offsets to each device's nearest covering cell [D, 2],
    a fuel ratio and, with `field`, the distance after each move [M, D] in moves / (n-1)."""
    tb = inst.tables
    offsets, field_table = observer_tables(inst, field)
    cheapest = float(max(tb.cost[:, :, 0].min(), 1))  # quanta of the cheapest slot anywhere

    def observe(state: SimState) -> np.ndarray:
        b = state.batch
        left = max(inst.horizon - state.t + 1, 1)
        # Battery over what the rest of the horizon needs at the cheapest rate (hovering can
        # cost more than flying): below 1 the UAV will be sent home before the horizon ends.
        fuel = np.clip((state.energy - tb.reserve[state.pos]) / (cheapest * left), 0.0, 2.0) / 2
        geo = [tb.cover[state.pos].reshape(b, -1), offsets[state.pos].reshape(b, -1), fuel]
        if field_table is not None:  # distances in moves / (n-1), per UAV x move x device
            geo.append(field_table[state.pos].reshape(b, -1))
        return np.concatenate([encode(inst, state), *geo], axis=1).astype(np.float32)

    return observe


def geometry_obs_dim(inst: Instance, field: bool) -> int:
    """Length of `geometry_observer`'s vector: `encode`'s, then per UAV 3 D + 1 (and M D with
    `field`)."""
    per_uav = 3 * inst.n_devices + 1 + (inst.directions * inst.n_devices if field else 0)
    return encode_dim(inst) + per_uav * inst.n_uav


def field_inputs(inst: Instance) -> dict[str, object]:
    """Where the PPO's field head finds its inputs in `geometry_observer(inst, True)`'s vector
    (the keyword arguments of `aoibench.drl.nets.FieldLayout`): the ages of `encode` from 5 U,
    then U x D cover flags, U x D x 2 offsets, U fuel ratios, U x M x D distances."""
    u, d = inst.n_uav, inst.n_devices
    cov = encode_dim(inst)
    w = np.asarray(inst.weights) / max(max(inst.weights), 1e-9)
    return {"n_uav": u, "n_devices": d, "directions": inst.directions,
            "ages": slice(5 * u, 5 * u + d), "cover_at": cov, "fuel_at": cov + 3 * u * d,
            "grid_scale": max(inst.n - 1, 1), "weights": tuple(float(x) for x in w)}


# The observations a per-instance learner can ask for by name.
OBSERVATIONS = ("flat", "geo", "geometry", "field")


def obs_dim(inst: Instance, kind: str) -> int:
    """Length of one copy's observation of `kind` (`OBSERVATIONS`)."""
    if kind == "flat":
        return encode_dim(inst)
    if kind == "geo":
        return inst.n_uav * uav_feature_dim(inst)
    return geometry_obs_dim(inst, kind == "field")


def observer(inst: Instance, kind: str) -> Callable[[SimState], np.ndarray]:
    """state -> [B, obs_dim(inst, kind)] float32: "flat" (`encode`), "geo" (`uav_features`,
    UAV-major), "geometry" / "field" (`geometry_observer` without / with the field distances)."""
    if kind == "flat":
        return lambda state: encode(inst, state)
    if kind == "geo":
        return lambda state: uav_features(inst, state).reshape(state.batch, -1)
    return geometry_observer(inst, kind == "field")


# ---------------------------------------------------------------------------------------------
# Device tokens of the generalising policy (size-invariant)
#
# One token per (UAV, device) pair and one per UAV.
#
# The generalising policy (`aoibench.drl.ppo_general`) must read any instance, from 7x7 with one
# UAV to 101x101 with 16 UAVs and 500 devices, with the same parameters. So nothing here has a
# shape that depends on the grid, U or D except along the token axes: every UAV of every copy
# is one row, and its view of the world is a set of device tokens (attention pools over them) plus
# one vector of its own. Every value is a count of moves or quanta that means the same on any
# grid (no division by n); large counts are squashed (`_near`, `_far`) so that a 300-move
# distance on a city grid reads as "far" rather than out of range.
#
# Per (UAV u, device d), `DEVICE_FEATURES` (13 values):
#   age (A_d - 1) / (A_max - 1), weight theta_d / mean theta, weighted age theta_d A_d / (mean
#   theta A_max) now and on arrival (A_d + moves, capped), covered by u now, moves from u to d's
#   cover set (two squashings), reachable before the horizon, battery margin after flying there
#   and keeping the reserve the safety rule wants there (and its sign), and the same move count
#   for the nearest other active UAV (two squashings, and whether one covers d now).
# Per (UAV u, device d, move v): `delta[.., v]` = change of the moves to d's cover set if u takes
#   move v (-1, 0 or +1): what each move does for each device, on any grid.
# Per UAV, `UAV_FEATURES` (8 + 9 values): fuel ratio (battery margin over what the remaining
#   slots cost at the cheapest rate), battery margin in returning steps, moves home, returning and
#   landed flags, slots left, the share of the horizon gone, 1 / U, and per move the change of
#   the moves home.
#
# Candidates (`observe_tokens(..., candidates=K)`): each UAV reads only the K devices of fewest
# moves to their cover sets (ties: lower device index), in device order. The shipped policy was
# trained on at most 30 devices, and its attention softmaxes over all tokens: 500 devices dilute
# both the context read and the pointer (the pulls of far devices in every direction cancel out).
# The K nearest are the neighbourhood a UAV of a training grid sees; with K >= D nothing changes.
# The features that speak of the whole instance (mean weight, the nearest other UAV) are computed
# over all devices first. `mates` replaces the cells from which the nearest other UAV is measured
# (the cells teammates that already chose will move to: `decode.play`).
#
# Rows are ordered copy-major (row = b * U + u). `stack` pads several instances' tokens along
# the device axis into one batch (with `dev_mask`), which is how one network forward serves a
# batch of different instances. `LAYOUT_VERSION` names this layout: a checkpoint records it, and
# one of another layout is refused.

LAYOUT_VERSION = 1
MOVES = 9  # the 9-direction move set; 5-direction instances mask moves 5..8
DEVICE_FEATURES = (
    "age", "weight", "weighted_age", "weighted_age_on_arrival", "covered", "near", "far",
    "in_time", "battery_margin", "battery_ok", "other_near", "other_far", "other_covers",
)
UAV_FEATURES = (
    "fuel", "margin", "home", "returning", "landed", "slots_left", "elapsed", "inv_uavs",
    *(f"home_delta_{v}" for v in range(MOVES)),
)


@dataclass(frozen=True, eq=False)
class Tokens:
    """One batch of rows (row = one UAV of one copy), float32 features, bool masks."""

    dev: np.ndarray  # [N, D, len(DEVICE_FEATURES)]
    delta: np.ndarray  # [N, D, MOVES] change of moves to d's cover set after each move
    dev_mask: np.ndarray  # [N, D] True for a real device (False: padding)
    uav: np.ndarray  # [N, len(UAV_FEATURES)]
    move_mask: np.ndarray  # [N, MOVES] moves the UAV may take

    @property
    def rows(self) -> int:
        return self.uav.shape[0]


def _near(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + x)


def _far(x: np.ndarray) -> np.ndarray:
    return np.log1p(x) / 4.0


def nearest_devices(dist: np.ndarray, k: int) -> np.ndarray:
    """[B, U, k] indices (ascending) of the k devices of fewest moves in `dist` [B, U, D]
    (ties: lower index; an integer key, so the choice is the same on every machine)."""
    d = dist.shape[2]
    key = dist.astype(np.int64) * d + np.arange(d)
    idx = np.argpartition(key, k - 1, axis=2)[:, :, :k]
    idx.sort(axis=2)
    return idx


def observe_tokens(inst: Instance, state: SimState, candidates: int | None = None,
            mates: np.ndarray | None = None) -> Tokens:
    """Tokens of every UAV of every copy of one instance (module docstring): each UAV reads
    its `candidates` nearest devices (None: all), the other UAVs seen at `mates` [B, U]
    (None: where they are)."""
    tb, geo = inst.tables, cover_geometry(inst)
    b, u, d = state.batch, inst.n_uav, inst.n_devices
    pos, energy = state.pos, state.energy  # [B, U]
    t_left = max(inst.horizon - state.t + 1, 0)
    w_mean = float(tb.weights.mean()) if d else 1.0
    amax = float(inst.aoi_max)

    dist = geo.dist[pos].astype(np.float64)  # [B, U, D]
    # The nearest other UAV that still flies: min over u' != u by the two smallest values.
    active = state.mode != LANDED
    seen = dist if mates is None else geo.dist[mates].astype(np.float64)
    dist_act = np.where(active[:, :, None], seen, np.inf)
    if u > 1:
        order = np.argsort(dist_act, axis=1, kind="stable")
        first = np.take_along_axis(dist_act, order[:, :1], axis=1)
        second = np.take_along_axis(dist_act, order[:, 1:2], axis=1)
        is_first = order[:, :1] == np.arange(u)[None, :, None]
        other = np.where(is_first, second, first)
    else:
        other = np.full((b, u, d), np.inf)
    other_f = np.where(np.isfinite(other), other, 1e6)

    nxt = tb.move_next[pos]  # [B, U, 9]
    if candidates is not None and candidates < d:
        idx = nearest_devices(dist, candidates)  # [B, U, K]
        dist = np.take_along_axis(dist, idx, axis=2)
        other_f = np.take_along_axis(other_f, idx, axis=2)
        age = state.age[np.arange(b)[:, None, None], idx].astype(np.float64)
        w = tb.weights[idx]
        cov = tb.cover[pos[:, :, None], idx]
        near_cell = geo.nearest[pos[:, :, None], idx]
        dist_next = geo.dist[nxt[:, :, :, None], idx[:, :, None, :]]  # [B, U, 9, K]
        d = candidates
    else:
        age = np.broadcast_to(state.age[:, None, :], (b, u, d)).astype(np.float64)
        w = np.broadcast_to(tb.weights, (b, u, d))
        cov = tb.cover[pos]
        near_cell = geo.nearest[pos]
        dist_next = geo.dist[nxt]  # [B, U, 9, D]
    arrive = np.minimum(age + dist, amax)
    margin = (energy[:, :, None] - tb.c_fly * dist - tb.reserve[near_cell]) / (
        10.0 * tb.c_fly)
    dev = np.stack([
        (age - 1.0) / max(amax - 1.0, 1.0),
        w / w_mean,
        age * w / (w_mean * amax),
        arrive * w / (w_mean * amax),
        cov.astype(np.float64),
        _near(dist),
        _far(dist),
        (dist < t_left).astype(np.float64),
        np.clip(margin, -1.0, 1.0),
        (margin >= 0).astype(np.float64),
        _near(other_f),
        np.minimum(_far(other_f), 2.0),
        (other_f == 0).astype(np.float64),
    ], axis=3)

    delta = dist_next.astype(np.float64) - dist[:, :, None, :]  # [B, U, 9, D]
    delta = np.moveaxis(delta, 2, 3)  # [B, U, D, 9]

    cheapest = float(max(tb.cost[:, :, 0].min(), 1))
    spare = energy - tb.reserve[pos]
    home = tb.home[pos].astype(np.float64)
    uav = np.concatenate([
        np.stack([
            np.clip(spare / (cheapest * max(t_left, 1)), 0.0, 2.0) / 2.0,
            np.clip(spare / (10.0 * tb.c_fly), -1.0, 3.0),
            _far(home),
            (state.mode == RETURNING).astype(np.float64),
            (state.mode == LANDED).astype(np.float64),
            np.full((b, u), _far(np.float64(t_left))),
            np.full((b, u), min((state.t - 1) / inst.horizon, 1.0)),
            np.full((b, u), 1.0 / u),
        ], axis=2),
        tb.home[nxt] - home[:, :, None],
    ], axis=2)

    # In the grid and keeping a way home (the "invariant" mask of theilem/uavSim): a move the
    # safety rule would override only sends the UAV home for good.
    move_mask = np.zeros((b, u, MOVES), dtype=bool)
    move_mask[:, :, : inst.directions] = move_masks(inst, state) & battery_safe_moves(inst, state)
    n = b * u
    return Tokens(
        dev=dev.reshape(n, d, len(DEVICE_FEATURES)).astype(np.float32),
        delta=delta.reshape(n, d, MOVES).astype(np.float32),
        dev_mask=np.ones((n, d), dtype=bool),
        uav=uav.reshape(n, len(UAV_FEATURES)).astype(np.float32),
        move_mask=move_mask.reshape(n, MOVES),
    )


def stack(parts: list[Tokens]) -> Tokens:
    """Concatenate rows of several instances, padding the device axis to the largest D."""
    if len(parts) == 1:
        return parts[0]
    dmax = max(p.dev.shape[1] for p in parts)

    def pad(a: np.ndarray, fill: float | bool) -> np.ndarray:
        extra = dmax - a.shape[1]
        if not extra:
            return a
        shape = (a.shape[0], extra, *a.shape[2:])
        return np.concatenate([a, np.full(shape, fill, dtype=a.dtype)], axis=1)

    return Tokens(
        dev=np.concatenate([pad(p.dev, 0.0) for p in parts]),
        delta=np.concatenate([pad(p.delta, 0.0) for p in parts]),
        dev_mask=np.concatenate([pad(p.dev_mask, False) for p in parts]),
        uav=np.concatenate([p.uav for p in parts]),
        move_mask=np.concatenate([p.move_mask for p in parts]),
    )
