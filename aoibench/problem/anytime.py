"""Anytime traces: how the quality of an improving solver's plan grows with wall time.

One format for every solver (DRL learning curves, MILP / CP-SAT / LNS incumbents): a list of
`[wall_s, weighted_aoi]` pairs, seconds since the solve started and the weighted AoI that
`aoibench.problem.evaluate` gives the plan the solver held at that moment. The harness stores the
list as the cell's `anytime` field and appends the final plan's re-simulated score, so a one-shot
planner's trace is a single point.
"""

from __future__ import annotations

import math
import time
from typing import Any

from aoibench.problem.instance import Instance
from aoibench.problem.plan import make_plan
from aoibench.problem.scoring import evaluate


class AnytimeTrace:
    """Records `[wall_s, weighted_aoi]` points for one solve, clock started at construction
    (or at `t0`, a `time.perf_counter()` reading)."""

    def __init__(self, inst: Instance, solver: str, *, t0: float | None = None) -> None:
        self.inst, self.solver = inst, solver
        self.t0 = time.perf_counter() if t0 is None else t0
        self._points: list[tuple[float, float]] = []

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def record_score(self, weighted_aoi: float, wall_s: float | None = None) -> None:
        """Add a point for a plan already scored by `aoibench.problem.evaluate`."""
        w = self.elapsed() if wall_s is None else float(wall_s)
        self._points.append((round(w, 4), float(weighted_aoi)))

    def record_plan(self, moves: Any, schedule: Any) -> float:
        """Score a plan (moves, schedule [T, U]) by re-simulation, add the point, return it."""
        score = float(evaluate(self.inst, make_plan(self.inst, self.solver, moves,
                                                    schedule)).weighted_aoi)
        self.record_score(score)
        return score

    def points(self) -> tuple[tuple[float, float], ...]:
        return tuple(self._points)


def check_trace(trace: Any) -> list[list[float]]:
    """A stored trace as `[[wall_s, weighted_aoi], ...]`; ValueError when it is not one (wall
    times non-decreasing and >= 0, scores finite and >= 0)."""
    out: list[list[float]] = []
    last = 0.0
    for item in trace or ():
        if not (isinstance(item, (list, tuple)) and len(item) == 2):
            raise ValueError(f"an anytime point is a [wall_s, weighted_aoi] pair, not {item!r}")
        w, s = float(item[0]), float(item[1])
        if not (math.isfinite(w) and math.isfinite(s)) or w < 0 or s < 0:
            raise ValueError(f"anytime point {item!r} is not finite and >= 0")
        if w + 1e-9 < last:
            raise ValueError("anytime wall times must not decrease")
        last = w
        out.append([w, s])
    return out
