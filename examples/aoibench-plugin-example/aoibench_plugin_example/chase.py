"""`chase-oldest`: every UAV flies towards the device of largest weighted age that no other UAV
is already chasing, and schedules the covered device of largest weighted age.

A closed-loop policy turned into an open-loop plan with `aoibench.problem.rollout`, so the
simulator's own rules (safety return, landing, border clipping) apply while the plan is built.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from aoibench.problem import Instance, SimState, make_plan, rollout
from aoibench.problem.schedule import schedule_by_index, weighted_age
from aoibench.solvers.base import Solver, SolveResult
from aoibench.solvers.common import valid_moves


class ChaseOldest(Solver):
    """Greedy pursuit of the stalest device; deterministic, so it ignores the seed."""

    name: ClassVar[str] = "chase-oldest"
    summary: ClassVar[str] = "fly to the stalest unclaimed device; schedule the stalest covered"
    family: ClassVar[str] = "classical"  # a planner (no default: see docs/plugins.md)

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        tb = inst.tables
        ok = valid_moves(inst)  # [C, V]
        nxt = tb.move_next[:, : inst.directions]  # [C, V]

        def policy(state: SimState) -> tuple[np.ndarray, np.ndarray]:
            wa = weighted_age(inst, state)  # [B, D]
            moves = np.zeros((state.batch, inst.n_uav), dtype=np.int64)
            claimed = np.zeros_like(wa, dtype=bool)
            rows = np.arange(state.batch)
            for u in range(inst.n_uav):
                if inst.n_devices == 0:
                    break
                target = np.where(claimed, -np.inf, wa).argmax(axis=1)  # [B]
                claimed[rows, target] = True
                goal = tb.cell_xy[tb.device_cell[target]]  # [B, 2]
                after = tb.cell_xy[nxt[state.pos[:, u]]]  # [B, V, 2]
                dist = np.linalg.norm(after - goal[:, None, :], axis=2)
                dist = np.where(ok[state.pos[:, u]], dist, np.inf)
                moves[:, u] = dist.argmin(axis=1)  # ties -> lowest move number
            return moves, schedule_by_index(inst, state, wa)

        moves, sched = rollout(inst, policy)
        return SolveResult(make_plan(inst, self.name, moves[0], sched[0]), status="feasible")
