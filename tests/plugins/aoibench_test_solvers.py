"""Misbehaving solvers for the harness tests, registered through $AOIBENCH_EXTRA_SOLVERS.

Each one fails in its own way (raises, hangs, kills its own process, eats memory); the harness
must record each and finish every other cell.
"""

from __future__ import annotations

import os
import signal
import time
from typing import ClassVar

import numpy as np

from aoibench.problem import Instance
from aoibench.solvers.base import SolveResult
from aoibench.solvers.random_walk import RandomWalk


class Raises(RandomWalk):
    name: ClassVar[str] = "test-raises"
    summary: ClassVar[str] = "raises an exception"

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        raise RuntimeError("this solver always fails")


class Sleeps(RandomWalk):
    name: ClassVar[str] = "test-sleeps"
    summary: ClassVar[str] = "sleeps far past any time limit"
    uses_seed: ClassVar[bool] = False

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        time.sleep(3600)
        raise AssertionError("unreachable")


class KillsItself(RandomWalk):
    name: ClassVar[str] = "test-kills-itself"
    summary: ClassVar[str] = "SIGKILLs its own process"
    uses_seed: ClassVar[bool] = False

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        os.kill(os.getpid(), signal.SIGKILL)
        raise AssertionError("unreachable")


class EatsMemory(RandomWalk):
    name: ClassVar[str] = "test-eats-memory"
    summary: ClassVar[str] = "allocates far past the memory limit"
    uses_seed: ClassVar[bool] = False

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        hog = []
        for _ in range(1 << 16):
            hog.append(np.empty(64 << 20, dtype=np.uint8))  # 64 MB of address space a time
        raise AssertionError(f"allocated {len(hog) * 64} MB")


class NotForThis(RandomWalk):
    name: ClassVar[str] = "test-not-applicable"
    summary: ClassVar[str] = "declares every instance out of its scope"
    uses_seed: ClassVar[bool] = False

    def applicable(self, inst: Instance) -> str | None:
        return f"only for instances without a name like {inst.name!r}"


class SlowWalk(RandomWalk):
    """The random walk, half a second slower: lets a test interrupt a run mid-way."""

    name: ClassVar[str] = "test-slow-walk"
    summary: ClassVar[str] = "random walk after a short sleep"

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        time.sleep(0.5)
        return super().solve(inst, seed=seed, time_limit_s=time_limit_s)


class LyingTrace(RandomWalk):
    """A good final plan, but an anytime point whose plan is the all-hover plan claimed to
    score half the final plan's weighted AoI: a curve better than what the solver had."""

    name: ClassVar[str] = "test-lying-trace"
    summary: ClassVar[str] = "claims a better score for an earlier plan than it has"
    uses_seed: ClassVar[bool] = False

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        from aoibench.problem import evaluate
        from aoibench.problem.anytime import AnytimePoint

        res = super().solve(inst, seed=seed, time_limit_s=time_limit_s)
        final = evaluate(inst, res.plan).weighted_aoi
        hover = np.zeros((inst.horizon, inst.n_uav), dtype=int)
        lie = AnytimePoint.of(0.0, hover, hover, 0.5 * final)
        return SolveResult(res.plan, res.status, res.meta, anytime=(lie,))


class BareTrace(RandomWalk):
    """Reports its anytime points the old way: bare (wall_s, weighted_aoi) pairs."""

    name: ClassVar[str] = "test-bare-trace"
    summary: ClassVar[str] = "anytime points without plans"
    uses_seed: ClassVar[bool] = False

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        res = super().solve(inst, seed=seed, time_limit_s=time_limit_s)
        return SolveResult(res.plan, res.status, res.meta, anytime=((0.0, 1.0), (0.1, 0.5)))


TARGETS = {
    cls.name: f"{__name__}:{cls.__name__}"
    for cls in (Raises, Sleeps, KillsItself, EatsMemory, NotForThis, SlowWalk, LyingTrace,
                BareTrace)
}
