"""Size-invariant observations: one token per (UAV, device) pair and one per UAV, numpy-batched.

The generalising policy (`aoibench.drl.ppo_general`) must read any instance, from 7x7 with one
UAV to 101x101 with 16 UAVs and 500 devices, with the same parameters. So nothing here has a
shape that depends on the grid, U or D except along the token axes: every UAV of every copy
is one row, and its view of the world is a set of device tokens (attention pools over them) plus
one vector of its own. Every value is a count of moves or quanta that means the same on any
grid (no division by n); large counts are squashed (`_near`, `_far`) so that a 300-move
distance on a city grid reads as "far" rather than out of range.

Per (UAV u, device d), `DEVICE_FEATURES` (13 values):
  age (A_d - 1) / (A_max - 1), weight theta_d / mean theta, weighted age theta_d A_d / (mean
  theta A_max) now and on arrival (A_d + moves, capped), covered by u now, moves from u to d's
  cover set (two squashings), reachable before the horizon, battery margin after flying there
  and keeping the reserve the safety rule wants there (and its sign), and the same move count
  for the nearest other active UAV (two squashings, and whether one covers d now).
Per (UAV u, device d, move v): `delta[.., v]` = change of the moves to d's cover set if u takes
  move v (-1, 0 or +1): what each move does for each device, on any grid.
Per UAV, `UAV_FEATURES` (8 + 9 values): fuel ratio (battery margin over what the remaining
  slots cost at the cheapest rate), battery margin in returning steps, moves home, returning and
  landed flags, slots left, the share of the horizon gone, 1 / U, and per move the change of
  the moves home.

Candidates (`observe(..., candidates=K)`): each UAV reads only the K devices of fewest moves
to their cover sets (ties: lower device index), in device order. The shipped policy was trained
on at most 30 devices, and its attention softmaxes over all tokens: 500 devices dilute both the
context read and the pointer (the pulls of far devices in every direction cancel out). The K
nearest are the neighbourhood a UAV of a training grid sees; with K >= D nothing changes.
The features that speak of the whole instance (mean weight, the nearest other UAV) are
computed over all devices first. `mates` replaces the cells from which the nearest other UAV
is measured (the cells teammates that already chose will move to: `ppo_general.play`).

Rows are ordered copy-major (row = b * U + u). `stack` pads several instances' tokens along
the device axis into one batch (with `dev_mask`), which is how one network forward serves a
batch of different instances. `LAYOUT_VERSION` names this layout: a checkpoint records it, and
one of another layout is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aoibench.drl.env import move_masks
from aoibench.drl.features import battery_safe_moves
from aoibench.problem import LANDED, RETURNING, Instance, SimState
from aoibench.problem.geometry import cover_geometry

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


def observe(inst: Instance, state: SimState, candidates: int | None = None,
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
