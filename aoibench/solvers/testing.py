"""`check_solver`: the conformance check run over every registered solver, also for plugin
authors (in the spirit of Gymnasium's `check_env`)."""

from __future__ import annotations

import json
import math

import numpy as np

from aoibench.problem import Instance, evaluate, validate_plan
from aoibench.solvers.base import NotApplicable, Solver, SolveResult
from aoibench.solvers.registry import SOLVER_ID

# A solver never reports its own score: the harness re-simulates every plan.
FORBIDDEN_META = {"weighted_aoi", "mean_aoi", "final_energy", "mean_final_energy", "score"}


def check_solver(
    solver: Solver | type[Solver],
    inst: Instance,
    *,
    seed: int = 0,
    time_limit_s: float | None = 30.0,
) -> SolveResult | None:
    """Assert that a solver follows the interface on `inst`; returns its result (None when the
    solver declares itself not applicable). Raises AssertionError naming what is wrong."""
    s = solver() if isinstance(solver, type) else solver
    cls = type(s)
    assert SOLVER_ID.match(cls.name), f"solver id {cls.name!r} is not kebab-case"
    assert cls.summary, f"{cls.name}: empty summary"
    json.dumps(s.config(), sort_keys=True)  # the harness keys results on it
    reason = s.applicable(inst)
    if reason is not None:
        assert isinstance(reason, str) and reason, f"{cls.name}: empty not-applicable reason"
        return None
    try:
        res = s.solve(inst, seed=seed, time_limit_s=time_limit_s)
    except NotApplicable:
        return None
    assert isinstance(res, SolveResult), f"{cls.name}: solve() returned {type(res).__name__}"
    plan = validate_plan(inst, res.plan.to_json(), source=f"<{cls.name} plan>")
    assert plan.solver == cls.name, f"{cls.name}: plan names solver {plan.solver!r}"
    assert not FORBIDDEN_META & set(res.meta), f"{cls.name}: reports its own score in meta"
    json.dumps(res.meta, sort_keys=True, allow_nan=True)
    score = evaluate(inst, plan)
    assert math.isfinite(score.weighted_aoi)
    if cls.deterministic:
        again = s.solve(inst, seed=seed, time_limit_s=time_limit_s)
        assert np.array_equal(again.plan.moves, res.plan.moves) and np.array_equal(
            again.plan.schedule, res.plan.schedule
        ), f"{cls.name}: the same seed gave two different plans"
    return res
