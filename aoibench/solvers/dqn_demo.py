"""HYBRID: the DQN with greedy-max-age demonstrations in its replay (DQfD-like, no margin loss).

Not pure RL: a planner is in the loop. Before training, the replay is seeded with episodes that
follow the `greedy-max-age` plan (perturbed: each component random with probability 0.1); then
it trains exactly as `dqn` does (same options, same budget rules, same anytime trace). Reported
beside `dqn`, never instead of it.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from aoibench.problem import Instance
from aoibench.solvers.dqn import Dqn


class DqnDemo(Dqn):
    """`dqn` whose replay starts with perturbed greedy-max-age episodes (a hybrid)."""

    name: ClassVar[str] = "dqn-demo"
    family: ClassVar[str] = "hybrid"
    summary: ClassVar[str] = "HYBRID: dqn with greedy-max-age demonstrations in the replay"
    cache_tag: ClassVar[str] = "demo-"
    warm_modules: ClassVar[tuple[str, ...]] = ("aoibench.drl.dqn", "aoibench.solvers.greedy")

    def demonstration(self, inst: Instance, cfg: Any) -> np.ndarray:
        from aoibench.solvers.greedy import GreedyMaxAge

        plan = GreedyMaxAge().solve(inst).plan
        moves, sched = np.asarray(plan.moves), np.asarray(plan.schedule)
        if cfg.schedule == "rule":
            return moves
        return np.stack([moves, sched], axis=2).reshape(moves.shape[0], -1)
