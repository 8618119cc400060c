"""Per-UAV observations that carry the geometry of coverage, numpy-batched over copies.

The paper's state (`aoibench.drl.env.encode`) gives the UAV coordinates and the ages, and leaves
the network to learn which cells cover which device. With sparse coverage (radius 150-400 m on a
grid of 100 m cells) that is the hard part, so these features hand it over: for UAV u of copy b,

  per device d (6 D values, device-major):
    age feature 1 - exp(-(A_d - 1) / tau)        (`aoibench.drl.env.age_features`)
    weight theta_d / max theta
    covered: 1 when u's cell covers d now        (`inst.tables.cover`)
    distance: moves from u's cell to the nearest cell covering d, / (n - 1)
    offset: (column, row) from u's cell to that cell, / (n - 1)      (2 values)
  per UAV (7 values): x, y of its cell / (n - 1), battery margin (e - reserve) / e_max, distance
    home / (n - 1), returning and landed flags, slot fraction (t - 1) / T
  the other UAVs (2 (U - 1) values): their offsets from u, in the order u+1, u+2, ... (mod U)
  UAV id (U values): one-hot of u

Moves are counted as the instance flies them: Chebyshev with 9 directions, Manhattan with 5,
the same metric as `Tables.home`. Everything is a table lookup indexed by the UAV cells, so a
batch of copies costs a few array gathers (a loop over the handful of UAVs, never over copies).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from aoibench.drl.env import age_features, encode, move_masks
from aoibench.problem import LANDED, RETURNING, Instance, SimState
from aoibench.problem import geometry as problem_geometry
from aoibench.problem.geometry import cover_geometry, move_metric, nearest_cover_straight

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
# Action masks shared by the DRL algorithms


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
