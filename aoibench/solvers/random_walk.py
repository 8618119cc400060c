"""The paper's baseline: a random walk (docs/problem.md §7 gives both scheduling readings)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from aoibench.problem import Instance, SimState, make_plan, rollout
from aoibench.problem.schedule import schedule_by_index, weighted_age
from aoibench.solvers.base import Solver, SolveResult
from aoibench.solvers.common import valid_moves


class RandomWalk(Solver):
    """Each slot, each UAV takes a move drawn uniformly from those that keep it in the grid
    (hover included) and schedules the covered device of largest weighted age.

    The safety rule of the simulator brings it home when the battery runs low; the walk is
    drawn from `numpy.random.default_rng(seed)` so a seed gives one plan.
    """

    name: ClassVar[str] = "random-walk"
    summary: ClassVar[str] = "uniform random moves; schedules the covered device of max theta*A"
    uses_seed: ClassVar[bool] = True
    family: ClassVar[str] = "baseline"
    option_types: ClassVar[dict[str, type | tuple[type, ...]] | None] = {}  # takes no options

    def _schedule(self, inst: Instance, state: SimState, rng: np.random.Generator) -> np.ndarray:
        return schedule_by_index(inst, state, weighted_age(inst, state))

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        rng = np.random.default_rng(seed)
        ok = valid_moves(inst)

        def policy(state: SimState) -> tuple[np.ndarray, np.ndarray]:
            mask = ok[state.pos]  # [B, U, V]
            # Uniform choice among allowed moves: argmax of random keys restricted to the mask.
            keys = np.where(mask, rng.random(mask.shape), -1.0)
            return keys.argmax(axis=2), self._schedule(inst, state, rng)

        moves, sched = rollout(inst, policy)
        return SolveResult(make_plan(inst, self.name, moves[0], sched[0]), status="feasible")


class RandomWalkUniform(RandomWalk):
    """The random walk of `RandomWalk` whose schedule is a device drawn uniformly from 1..D,
    covered or not (the other reading of the paper's baseline; out-of-coverage schedules
    deliver nothing and cost the relay energy)."""

    name: ClassVar[str] = "random-walk-uniform"
    summary: ClassVar[str] = "uniform random moves; schedules a uniformly drawn device"
    family: ClassVar[str] = "baseline"

    def _schedule(self, inst: Instance, state: SimState, rng: np.random.Generator) -> np.ndarray:
        if inst.n_devices == 0:
            return np.zeros((state.batch, inst.n_uav), dtype=np.int64)
        return rng.integers(1, inst.n_devices + 1, size=(state.batch, inst.n_uav))
