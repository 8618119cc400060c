"""The simulator of docs/problem.md §4, batched over copies with numpy.

Every path goes through `step`: a plan is simulated as a batch of one copy, the DQN steps
thousands of copies at once, and the exact DP expands a whole layer of states in one call. There
is no second implementation of the rules anywhere in the package.

State of B copies (each a `SimState` field, arrays of shape [B, ...]):
- `pos[b, u]`: cell index k = j*n + i of UAV u, `energy[b, u]`: battery in quanta,
- `mode[b, u]`: FLYING, RETURNING or LANDED, `age[b, d]`: A_d(t).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from aoibench.problem.instance import Instance

FLYING, RETURNING, LANDED = 0, 1, 2
#: Ages are small integers (at most `aoi_max` <= 1e6). int32, because x86's AVX2 has no SIMD
#: int64 minimum or int64-to-float conversion: the [B, D] age work of a slot, which dominates
#: on instances with many devices, runs several times faster. The weighted age sums the same
#: float64 values, so scores are bit-identical to int64 ages; any integer dtype works in `step`.
AGE_DTYPE = np.int32


@dataclass(frozen=True, eq=False)
class SimState:
    """The state of B copies at the start of one slot (`t` is 1-based and shared by all)."""

    pos: np.ndarray  # [B, U] int64
    energy: np.ndarray  # [B, U] int64
    mode: np.ndarray  # [B, U] int8
    age: np.ndarray  # [B, D] integer (AGE_DTYPE from `initial_state`)
    t: int = 1

    @property
    def batch(self) -> int:
        return self.pos.shape[0]


@dataclass(frozen=True, eq=False)
class StepInfo:
    """What happened in one slot, per copy."""

    weighted_age: np.ndarray  # [B] sum_d theta_d A_d(t), before this slot's update
    delivered: np.ndarray  # [B, D] bool
    applied_move: np.ndarray  # [B, U] move actually flown (after the safety rule)
    schedule: np.ndarray  # [B, U] schedule that counted (0 for landed UAVs)
    switched: np.ndarray  # [B, U] bool, switched to returning in this slot
    out_of_coverage: np.ndarray  # [B, U] bool, scheduled a device it does not cover
    clipped: np.ndarray  # [B, U] bool, applied move hit the border
    cost: np.ndarray  # [B, U] quanta spent


def initial_state(inst: Instance, batch: int = 1) -> SimState:
    """All UAVs at their start depots with a full battery, all ages 1 (slot t = 1)."""
    t = inst.tables
    u, d = inst.n_uav, inst.n_devices
    return SimState(
        pos=np.broadcast_to(t.start_cell, (batch, u)).copy(),
        energy=np.full((batch, u), inst.quanta, dtype=np.int64),
        mode=np.zeros((batch, u), dtype=np.int8),
        age=np.ones((batch, d), dtype=AGE_DTYPE),
        t=1,
    )


def step(
    inst: Instance, state: SimState, moves: np.ndarray, schedule: np.ndarray
) -> tuple[SimState, StepInfo]:
    """Advance B copies by one slot (docs/problem.md §4, in its order).

    `moves[b, u]` and `schedule[b, u]` are the chosen actions; they must be valid for the
    model (0..directions-1 and 0..D), which `plan.validate_plan` checks at the boundary.
    """
    tb = inst.tables
    moves = np.asarray(moves, dtype=np.int64)
    schedule = np.asarray(schedule, dtype=np.int64)
    pos, energy, mode = state.pos, state.energy, state.mode

    # 1-2. Actions and the safety rule (P1b).
    active = mode != LANDED
    on_depot = tb.home[pos] == 0
    scheduled = schedule != 0
    chosen_next = tb.move_next[pos, moves]
    chosen_cost = tb.cost[pos, (chosen_next != pos).astype(np.int64), scheduled.astype(np.int64)]
    switched = (mode == FLYING) & (energy - chosen_cost < tb.reserve[chosen_next])
    returning = active & ((mode == RETURNING) | switched)
    lands = returning & on_depot  # lands at once: does nothing in this slot
    acting = active & ~lands
    applied = np.where(returning, tb.return_move[pos], moves)
    applied = np.where(acting, applied, 0)
    nxt = tb.move_next[pos, applied]
    moved = nxt != pos
    sched = np.where(acting, schedule, 0)
    cost = np.where(acting, tb.cost[pos, moved.astype(np.int64), (sched != 0).astype(np.int64)], 0)
    clipped = acting & tb.move_clipped[pos, applied] & (applied != 0)

    # 3. Delivery from the cell before the move; one delivery per device however many cover it.
    b = pos.shape[0]
    d = inst.n_devices
    if d:
        dev = np.maximum(sched - 1, 0)
        covered = (sched != 0) & tb.cover[pos, dev]
        hit = np.zeros((b, d + 1), dtype=bool)
        hit[np.arange(b)[:, None], np.where(covered, sched, 0)] = True
        delivered = hit[:, 1:]
    else:
        covered = np.zeros_like(scheduled)
        delivered = np.zeros((b, 0), dtype=bool)
    out_of_cov = (sched != 0) & ~covered

    # 4-5. Energy, position, mode, AoI.
    weighted_age = state.age @ tb.weights
    new_mode = np.where(returning, RETURNING, mode)
    new_mode = np.where(lands, LANDED, new_mode).astype(np.int8)
    # In place on one new array: [B, D] temporaries are the slot's main cost with many devices.
    new_age = state.age + 1
    np.minimum(new_age, inst.aoi_max, out=new_age)
    new_age[delivered] = 1
    new_state = SimState(
        pos=np.where(acting, nxt, pos),
        energy=energy - cost,
        mode=new_mode,
        age=new_age,
        t=state.t + 1,
    )
    info = StepInfo(
        weighted_age=weighted_age,
        delivered=delivered,
        applied_move=applied,
        schedule=sched,
        switched=switched & active,
        out_of_coverage=out_of_cov,
        clipped=clipped,
        cost=cost,
    )
    return new_state, info


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A simulated batch of plans: every state and every slot's events, stacked over time."""

    pos: np.ndarray  # [B, T+1, U]
    energy: np.ndarray  # [B, T+1, U]
    mode: np.ndarray  # [B, T+1, U]
    age: np.ndarray  # [B, T+1, D]
    weighted_age: np.ndarray  # [B, T]
    delivered: np.ndarray  # [B, T, D]
    applied_move: np.ndarray  # [B, T, U]
    schedule: np.ndarray  # [B, T, U]
    switched: np.ndarray  # [B, T, U]
    out_of_coverage: np.ndarray  # [B, T, U]
    clipped: np.ndarray  # [B, T, U]


def simulate_batch(inst: Instance, moves: np.ndarray, schedule: np.ndarray) -> Trajectory:
    """Simulate B plans of shape [B, T, U] from the initial state, in one batch."""
    moves = np.asarray(moves, dtype=np.int64)
    schedule = np.asarray(schedule, dtype=np.int64)
    b, horizon, _ = moves.shape
    state = initial_state(inst, b)
    states = [state]
    infos = []
    for t in range(horizon):
        state, info = step(inst, state, moves[:, t], schedule[:, t])
        states.append(state)
        infos.append(info)

    def stack_s(name: str) -> np.ndarray:
        return np.stack([getattr(s, name) for s in states], axis=1)

    def stack_i(name: str) -> np.ndarray:
        return np.stack([getattr(i, name) for i in infos], axis=1)

    return Trajectory(
        pos=stack_s("pos"),
        energy=stack_s("energy"),
        mode=stack_s("mode"),
        age=stack_s("age"),
        weighted_age=stack_i("weighted_age"),
        delivered=stack_i("delivered"),
        applied_move=stack_i("applied_move"),
        schedule=stack_i("schedule"),
        switched=stack_i("switched"),
        out_of_coverage=stack_i("out_of_coverage"),
        clipped=stack_i("clipped"),
    )


def weighted_aoi_batch(inst: Instance, moves: np.ndarray, schedule: np.ndarray) -> np.ndarray:
    """The weighted AoI (docs/problem.md §5) of B plans [B, T, U], equal to `evaluate`'s, without
    keeping the trajectory: memory O(B·(T + U + D)) instead of `simulate_batch`'s O(B·T·D),
    which on a city grid is GBs for a batch of a few hundred plans. The same `step`."""
    moves = np.asarray(moves, dtype=np.int64)
    schedule = np.asarray(schedule, dtype=np.int64)
    b, horizon, _ = moves.shape
    state = initial_state(inst, b)
    per_slot = np.empty((b, horizon))
    for t in range(horizon):
        state, info = step(inst, state, moves[:, t], schedule[:, t])
        per_slot[:, t] = info.weighted_age
    return per_slot.sum(axis=1) / horizon  # the sum `scores_from_trajectory` takes

Policy = Callable[[SimState], tuple[np.ndarray, np.ndarray]]


def rollout(inst: Instance, policy: Policy, batch: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Run a closed-loop policy for T slots and return the open-loop plan it produced.

    The simulator is deterministic, so re-simulating the returned (moves, schedule) reproduces
    the rollout exactly; this is how state-feedback planners (random walk, greedy, tour, DQN)
    turn into plans. Returns arrays of shape [B, T, U].
    """
    state = initial_state(inst, batch)
    moves = np.zeros((batch, inst.horizon, inst.n_uav), dtype=np.int64)
    sched = np.zeros_like(moves)
    for t in range(inst.horizon):
        m, w = policy(state)
        moves[:, t], sched[:, t] = m, w
        state, _ = step(inst, state, m, w)
    return moves, sched
