"""Greedy index policies: each UAV chases the most urgent device and schedules by the same index.

`GreedyMaxAge` ranks devices by the weighted age theta_d * A_d; its variants rank them by the
indices of Kadota et al., "Scheduling Policies for Minimizing Age of Information in Broadcast
Wireless Networks" (2018), for reliable channels: `MaxWeight` by theta_d * A_d * (A_d + 2) and
`Whittle` by Whittle's index (theta_d / 2) * A_d * (A_d + 1).

The grid tables (`grid_tables`) and the move chooser (`choose_moves`) are shared with the tour
planner in `aoibench.solvers.tour`. A slot costs O(U D) plus the move choice (O(U V D) for the
cell values at the V reachable cells); nothing per slot is sized by the grid. Past its time
limit a planner finishes the horizon with `common.hold_policy` (status `timeout`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from aoibench.problem import FLYING, Instance, SimState
from aoibench.problem.geometry import cover_distance, fly_cost, via_home
from aoibench.problem.schedule import schedule_by_index
from aoibench.solvers.base import Solver, SolveResult
from aoibench.solvers.common import Deadline, timed_rollout


@dataclass(frozen=True, eq=False)
class GridTables:
    """Per-instance distance tables, computed once per instance (cells k = j*n + i), each
    O(C * D): no table over pairs of cells (`aoibench.problem.geometry`)."""

    to_cover: np.ndarray  # [C, D] fewest moves from c to a cell that covers device d
    fly_cost: int  # worst quanta of one flying slot (schedule included)
    via_home: np.ndarray  # [C, D] quanta to reach a cover cell of d AND still hold its reserve


def grid_tables(inst: Instance) -> GridTables:
    """Distance and energy to each cover set, from the closed-form metric (`geometry`)."""
    return GridTables(to_cover=cover_distance(inst), fly_cost=fly_cost(inst),
                      via_home=via_home(inst))


def lex_argmin(keys: list[np.ndarray]) -> np.ndarray:
    """Lexicographic argmin over the last axis of equally shaped keys [..., K]; remaining
    ties go to the lowest position."""
    mask = np.ones(keys[0].shape, dtype=bool)
    for k in keys:
        kk = np.where(mask, k, np.inf)
        mask &= kk == kk.min(axis=-1, keepdims=True)
    return mask.argmax(axis=-1)


def post_slot_age(inst: Instance, state: SimState, sched: np.ndarray) -> np.ndarray:
    """Ages A_d(t+1) the schedule `sched` [B, U] leads to (every scheduled device is covered,
    as `schedule_by_index` only schedules covered ones): what a UAV arriving next slot finds."""
    b, d = state.batch, inst.n_devices
    hit = np.zeros((b, d + 1), dtype=bool)
    hit[np.arange(b)[:, None], sched] = True
    return np.where(hit[:, 1:], 1, np.minimum(state.age + 1, inst.aoi_max))


def next_cells(inst: Instance, state: SimState) -> np.ndarray:
    """[B, U, V] the cell each move of the model leads to from each UAV's cell."""
    return inst.tables.move_next[state.pos][:, :, : inst.directions]


def goal_distance(gt: GridTables, nxt: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """[B, U, V] fewest moves from each next cell to the cover set of the UAV's target
    (`targets` [B, U], -1: no target, every cell counts as 0)."""
    dist = gt.to_cover[nxt, np.maximum(targets, 0)[:, :, None]]
    return np.where(targets[:, :, None] >= 0, dist, 0)


def choose_moves(
    inst: Instance,
    state: SimState,
    sched: np.ndarray,
    goal: np.ndarray,
    value: np.ndarray,
) -> np.ndarray:
    """Pick one move per UAV, [B, U]: among the moves the safety rule accepts, fewest moves to
    the UAV's goal set (`goal[b, u, v]` = distance to it from the cell move v reaches, see
    `next_cells`), then flying over hovering (3 quanta against 5), then the largest
    `value[b, u, v]` of the cell reached, then the lowest move number. Both keys are given at
    the V cells a UAV can reach, never over the grid: a slot costs O(U V), not O(U C).

    Only moves that keep `e - cost >= reserve(next)` are considered, so the safety rule never
    fires off a depot: a UAV whose battery binds walks home by itself (a move that lowers `home`
    by one costs at most c_fly and is always accepted). It fires once, on a depot, when a UAV
    has too little energy left to leave it: that is how a UAV lands.
    """
    tb = inst.tables
    pos = state.pos[:, :, None]  # [B, U, 1]; every UAV at once: the choices are independent
    nxt = next_cells(inst, state)  # [B, U, V]
    moved = nxt != pos
    sch = (sched != 0).astype(np.int64)[:, :, None]
    cost = tb.cost[pos, moved.astype(np.int64), sch]
    unsafe = state.energy[:, :, None] - cost < tb.reserve[nxt]
    keys = [
        unsafe.astype(np.float64),
        goal.astype(np.float64),
        (~moved).astype(np.float64),
        -value,
    ]
    return np.where(state.mode == FLYING, lex_argmin(keys), 0)


def pick_targets(
    inst: Instance,
    gt: GridTables,
    state: SimState,
    post_index: np.ndarray,
    excluded: np.ndarray,
    uavs: list[int] | None = None,
) -> np.ndarray:
    """Each UAV (of `uavs`, default all) in index order targets the device of largest
    `post_index` [B, D] that no lower-numbered UAV targets and that is not `excluded` [B, D];
    ties go to the nearest, then the lowest device. A device counts only when the UAV can
    still reach its cover set within the horizon and the battery (arriving with the reserve
    the safety rule demands).
    Returns [B, U] device indices, -1 for none (and for UAVs not in `uavs`)."""
    b, n_u = state.pos.shape
    d = inst.n_devices
    targets = np.full((b, n_u), -1, dtype=np.int64)
    if d == 0:
        return targets
    taken = excluded.copy()
    rows = np.arange(b)
    left = inst.horizon - state.t  # slots after this one
    for u in range(n_u) if uavs is None else uavs:
        pos = state.pos[:, u]
        near = gt.to_cover[pos]  # [B, D]
        ok = (np.maximum(near, 1) <= left) & (gt.via_home[pos] <= state.energy[:, u : u + 1])
        ok &= ~taken & (state.mode[:, u : u + 1] == FLYING)
        best = lex_argmin([np.where(ok, -post_index, np.inf), near.astype(np.float64)])
        has = ok[rows, best]
        targets[:, u] = np.where(has, best, -1)
        taken[rows[has], best[has]] = True
    return targets


def cell_value(inst: Instance, post_index: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """[B, U, V] sum of the index of every device a UAV over cell `nxt[b, u, v]` covers (a
    tie-breaker that keeps a UAV where it can deliver the most urgent data); O(U V D)."""
    cov = inst.tables.cover[nxt].astype(np.float64)  # [B, U, V, D]
    return np.matmul(cov, post_index[:, None, :, None])[..., 0]


class GreedyMaxAge(Solver):
    """Closed-loop greedy policy, turned into a plan by `common.timed_rollout` (the simulator's
    rollout under the time limit: past it the remaining slots hover and schedule by weighted
    age, status `timeout`, `meta["stopped_at_slot"]`).

    Each slot:
    1. every UAV schedules the covered device of largest index that no lower-numbered UAV
       schedules (`aoibench.problem.schedule`); the index is theta_d * A_d here;
    2. with the ages this slot leads to, every UAV in index order targets the device of
       largest index that no other UAV targets (ties: the nearest, then the lowest device),
       among the devices whose cover set it can still reach in the horizon with the energy
       to get home from there;
    3. every UAV takes the move with fewest moves left to a cell covering its target, among
       the moves the safety rule accepts; at equal distance it flies rather than hovers (a
       UAV keeps its target covered by oscillating between two cells that both cover it),
       then prefers the cell covering the most urgent data, then the lowest move number.

    The return home is planned: a UAV never takes a move that would trip the safety rule, so it
    heads home exactly when its battery requires it (not earlier, and not at all when the
    horizon ends first), scheduling on the way. The one override a UAV whose battery binds
    shows is its landing on a depot. Deterministic within its time limit; the seed is not
    used.
    """

    name: ClassVar[str] = "greedy-max-age"
    summary: ClassVar[str] = "chase the device of max weighted age; fly, don't hover; plan return"
    family: ClassVar[str] = "classical"
    option_types: ClassVar[dict[str, type | tuple[type, ...]] | None] = {}  # takes no options

    def index(self, weights: np.ndarray, age: np.ndarray) -> np.ndarray:
        """Urgency of each device, [B, D] (larger is more urgent)."""
        return weights * age

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        clock = Deadline(time_limit_s)
        gt = grid_tables(inst)
        w = inst.tables.weights[None, :]

        def policy(state: SimState) -> tuple[np.ndarray, np.ndarray]:
            sched = schedule_by_index(inst, state, self.index(w, state.age))
            post = self.index(w, post_slot_age(inst, state, sched))
            targets = pick_targets(inst, gt, state, post, np.zeros_like(post, dtype=bool))
            nxt = next_cells(inst, state)
            goal = goal_distance(gt, nxt, targets)
            value = cell_value(inst, post, nxt)
            return choose_moves(inst, state, sched, goal, value), sched

        return timed_rollout(inst, self.name, policy, clock)


class MaxWeight(GreedyMaxAge):
    """`GreedyMaxAge` ranking devices by Kadota et al.'s max-weight index
    theta_d * A_d * (A_d + 2) (reliable channels), for targets and schedules alike."""

    name: ClassVar[str] = "max-weight"
    summary: ClassVar[str] = "greedy with Kadota's max-weight index theta*A*(A+2)"
    family: ClassVar[str] = "classical"

    def index(self, weights: np.ndarray, age: np.ndarray) -> np.ndarray:
        return weights * age * (age + 2)


class Whittle(GreedyMaxAge):
    """`GreedyMaxAge` ranking devices by Whittle's index (theta_d / 2) * A_d * (A_d + 1)
    (Kadota et al. 2018, reliable channels), for targets and schedules alike."""

    name: ClassVar[str] = "whittle"
    summary: ClassVar[str] = "greedy with Whittle's index (theta/2)*A*(A+1)"
    family: ClassVar[str] = "classical"

    def index(self, weights: np.ndarray, age: np.ndarray) -> np.ndarray:
        return weights / 2 * age * (age + 1)
