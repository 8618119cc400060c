"""Small pieces several planners share: in-grid move masks and a closed-loop rollout that keeps to
the solver's time limit. (The max-index schedule rule and `weighted_age` are the problem's:
`aoibench.problem.schedule`.)"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from aoibench.problem import Instance, Plan, SimState, initial_state, make_plan, step
from aoibench.problem.schedule import schedule_by_index, weighted_age
from aoibench.problem.simulator import Policy
from aoibench.solvers.base import SolveResult

#: Share of the time limit after which `timed_rollout` drops the planner's policy for
#: `hold_policy`, and after which it stops simulating and fills the remaining slots with
#: "hover, schedule nothing" (valid and feasible: the simulator's safety rule still applies).
#: The gaps leave room for the cheaper rules and for building and checking the plan.
POLICY_SHARE = 0.7
HOLD_SHARE = 0.85


def warm_up_starts(names: tuple[str, ...]) -> None:
    """The warm-ups of the planners a search starts from (through the registry); one that
    fails to load is left to the solve, which reports it."""
    from aoibench.solvers.registry import make_solver

    for name in names:
        try:
            make_solver(name).warm_up()
        except Exception:  # noqa: BLE001 - the solve says what is wrong with a start
            continue


def best_start(inst: Instance, starts: tuple[str, ...], budget_s: float
               ) -> tuple[Plan, str, float] | None:
    """(plan, planner, weighted AoI) of the best of the planners `starts` by re-simulated
    score (None without starts); they share `budget_s` seconds, each given what is left of it
    split over the starts still to run (a planner out of time returns its plan finished by a
    cheap rule, see `timed_rollout`)."""
    from aoibench.problem import evaluate
    from aoibench.solvers.registry import make_solver

    best: tuple[Plan, str, float] | None = None
    t0 = time.perf_counter()
    for k, name in enumerate(starts):
        share = max(0.05, (budget_s - (time.perf_counter() - t0)) / (len(starts) - k))
        plan = make_solver(name).solve(inst, seed=0, time_limit_s=share).plan
        score = float(evaluate(inst, plan).weighted_aoi)
        if best is None or score < best[2]:
            best = (plan, name, score)
    return best


def valid_moves(inst: Instance) -> np.ndarray:
    """[C, directions] True where move v from cell c stays inside the grid (hover always)."""
    return ~inst.tables.move_clipped[:, : inst.directions]


@dataclass(frozen=True)
class Deadline:
    """A solve's time limit (None: none), measured from when the object is made."""

    limit_s: float | None
    start: float = field(default_factory=time.perf_counter)

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def passed(self, share: float = 1.0) -> bool:
        """True once `share` of the limit has elapsed (never without a limit)."""
        return self.limit_s is not None and self.elapsed() > share * self.limit_s


def hold_policy(inst: Instance, state: SimState) -> tuple[np.ndarray, np.ndarray]:
    """The cheap rule a planner out of time finishes with: hover, and schedule the covered
    device of largest weighted age (O(U D) a slot; the safety rule sends a UAV home)."""
    sched = schedule_by_index(inst, state, weighted_age(inst, state))
    return np.zeros_like(sched), sched


def timed_rollout(inst: Instance, solver: str, policy: Policy, clock: Deadline,
                  meta: dict | None = None) -> SolveResult:
    """`simulator.rollout` of one copy under a time limit: `policy` while less than
    `POLICY_SHARE` of the limit has passed, then `hold_policy`, and past `HOLD_SHARE` no
    simulation at all (the remaining slots hover and schedule nothing). Status `feasible`
    when the policy planned every slot, else `timeout` with `meta["stopped_at_slot"]` (the
    first slot it did not plan) and `meta["hold_until_slot"]` (the first slot left idle, or
    None)."""
    meta = dict(meta or {})
    state = initial_state(inst, 1)
    moves = np.zeros((inst.horizon, inst.n_uav), dtype=np.int64)
    sched = np.zeros_like(moves)
    stopped: int | None = None
    idle: int | None = None
    for t in range(inst.horizon):
        if stopped is None and clock.passed(POLICY_SHARE):
            stopped = state.t
        if stopped is not None and clock.passed(HOLD_SHARE):
            idle = state.t
            break  # the rest stays zeros: hover, no schedule
        m, w = policy(state) if stopped is None else hold_policy(inst, state)
        moves[t], sched[t] = m[0], w[0]
        state, _ = step(inst, state, m, w)
    status = "feasible"
    if stopped is not None:
        status = "timeout"
        meta.update(stopped_at_slot=stopped, hold_until_slot=idle, time_limit_s=clock.limit_s)
    return SolveResult(make_plan(inst, solver, moves, sched), status=status, meta=meta)
