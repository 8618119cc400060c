"""A solver that logs every solve, for the one-run-per-folder tests (tests/test_lock.py).

Registered through $AOIBENCH_EXTRA_SOLVERS; each solve appends "<instance> <seed> <pid>" to the
file named by $AOIBENCH_TEST_SOLVE_LOG, then sleeps, so two runs on one folder overlap and a
cell solved twice shows up as a repeated line.
"""

from __future__ import annotations

import os
import time
from typing import ClassVar

from aoibench.problem import Instance
from aoibench.solvers.base import SolveResult
from aoibench.solvers.random_walk import RandomWalk

LOG_ENV = "AOIBENCH_TEST_SOLVE_LOG"


class LoggedWalk(RandomWalk):
    name: ClassVar[str] = "test-logged-walk"
    summary: ClassVar[str] = "random walk that logs each solve, after a short sleep"

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        with open(os.environ[LOG_ENV], "a", encoding="utf-8") as log:
            log.write(f"{inst.name} {seed} {os.getpid()}\n")
        time.sleep(0.4)
        return super().solve(inst, seed=seed, time_limit_s=time_limit_s)


TARGET = f"{LoggedWalk.name}={__name__}:{LoggedWalk.__name__}"
