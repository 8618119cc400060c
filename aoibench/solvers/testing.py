"""The conformance check of a solver, in the spirit of Gymnasium's `check_env`.

`check_solver` runs it in this process (the test suite runs it over every registered solver);
`aoibench check` (`aoibench.harness.check`) runs the same checks on isolated cell processes,
where a solver that runs past its limit is stopped. Both say everything that is wrong at once:
`class_problems` and `result_problems` return the failures as sentences, and `check_solver`
raises one AssertionError listing them, also for a solver that raises another exception.
"""

from __future__ import annotations

import json
import math
import time
from typing import Any

import numpy as np

from aoibench.problem import Instance, evaluate, validate_plan
from aoibench.problem.anytime import check_trace
from aoibench.solvers.base import FAMILIES, PLAN_STATUSES, NotApplicable, Solver, SolveResult
from aoibench.solvers.registry import id_problem

# A solver never reports its own score: the harness re-simulates every plan.
FORBIDDEN_META = {"weighted_aoi", "mean_aoi", "final_energy", "mean_final_energy", "score"}
#: A solve may end this long past its time limit (plus TIME_SLACK_FRACTION of the limit):
#: the time to build and return a plan once the solver noticed its limit.
TIME_SLACK_S = 1.0
TIME_SLACK_FRACTION = 0.1


def allowed_wall_s(time_limit_s: float | None) -> float | None:
    """The longest a solve under `time_limit_s` may take before it counts as late."""
    if time_limit_s is None:
        return None
    return time_limit_s * (1.0 + TIME_SLACK_FRACTION) + TIME_SLACK_S


def late_problem(wall_s: float | None, time_limit_s: float | None) -> str | None:
    """Why a solve of `wall_s` seconds is late under `time_limit_s`, or None when it is not."""
    limit = allowed_wall_s(time_limit_s)
    if limit is None or wall_s is None or wall_s <= limit:
        return None
    return (f"took {wall_s:.1f} s under a time limit of {time_limit_s:g} s (at most "
            f"{limit:.1f} s allowed): a solver stops at its limit")


def class_problems(cls: type[Solver]) -> list[str]:
    """What is wrong with a solver class before it runs (id, summary, family, flags)."""
    out = []
    problem = id_problem(cls.name) if cls.name else "the class sets no `name`"
    if problem is not None:
        out.append(f"name {cls.name!r}: {problem}")
    if not (isinstance(cls.summary, str) and cls.summary.strip()):
        out.append("empty `summary` (the line `aoibench solvers` shows)")
    if cls.family not in FAMILIES:
        out.append(f"family {cls.family!r} is not one of {', '.join(FAMILIES)}: set it (a "
                   "solver without one is reported as 'unset', never as classical)")
    for flag in ("deterministic", "uses_seed"):
        if not isinstance(getattr(cls, flag), bool):
            out.append(f"`{flag}` is {getattr(cls, flag)!r}, not True or False")
    return out


def result_problems(cls: type[Solver], inst: Instance, *, status: str, plan: Any,
                    meta: Any, anytime: Any = (), wall_s: float | None = None,
                    time_limit_s: float | None = None) -> list[str]:
    """What is wrong with one answer of a solver: its status, the plan (`Plan.to_json()`
    form), `meta`, the anytime trace and the wall time against the limit."""
    out = []
    if status not in PLAN_STATUSES:
        out.append(f"status {status!r} is not one of {', '.join(PLAN_STATUSES)}")
    try:
        p = validate_plan(inst, plan, source=f"<{cls.name} plan>")
    except Exception as exc:  # noqa: BLE001 - any invalid plan is a failure, named
        out.append(f"invalid plan: {exc}")
    else:
        if p.solver != cls.name:
            out.append(f"the plan names solver {p.solver!r}, not {cls.name!r}")
        if not math.isfinite(evaluate(inst, p).weighted_aoi):
            out.append("the plan's weighted_aoi is not finite")
    if not isinstance(meta, dict):
        out.append(f"meta is a {type(meta).__name__}, not a dict")
    else:
        own = sorted(FORBIDDEN_META & set(meta))
        if own:
            out.append(f"reports its own score in meta ({', '.join(own)}): the harness "
                       "re-simulates every plan, a solver never scores itself")
        try:
            json.dumps(meta, sort_keys=True, allow_nan=True)
        except (TypeError, ValueError) as exc:
            out.append(f"meta is not JSON: {exc}")
    try:
        check_trace(anytime)
    except (TypeError, ValueError) as exc:
        out.append(f"invalid anytime trace: {exc}")
    late = late_problem(wall_s, time_limit_s)
    if late is not None:
        out.append(late)
    return out


def check_solver(
    solver: Solver | type[Solver],
    inst: Instance,
    *,
    seed: int = 0,
    time_limit_s: float | None = 30.0,
) -> SolveResult | None:
    """Check a solver on `inst` in this process; return its result (None when it declares
    itself not applicable). Raises one AssertionError listing every failure: the class, the
    answer (`result_problems`, the wall time against `time_limit_s` included), a second solve
    with the same seed giving another plan when the class says it is deterministic, and any
    exception the solver raises (other than NotApplicable)."""
    s = solver() if isinstance(solver, type) else solver
    cls = type(s)
    problems = class_problems(cls)

    def fail() -> None:
        if problems:
            raise AssertionError(f"{cls.name}: " + "; ".join(problems))

    try:
        json.dumps(s.config(), sort_keys=True)  # the harness keys results on it
    except (TypeError, ValueError) as exc:
        problems.append(f"config() is not JSON: {exc}")
    try:
        reason = s.applicable(inst)
    except Exception as exc:  # noqa: BLE001 - named, not let through
        problems.append(f"applicable() raised {type(exc).__name__}: {exc}")
        fail()
    if reason is not None:
        if not (isinstance(reason, str) and reason):
            problems.append("applicable() returned an empty reason")
        fail()
        return None

    def run() -> tuple[SolveResult | None, float]:
        t0 = time.perf_counter()
        try:
            res = s.solve(inst, seed=seed, time_limit_s=time_limit_s)
        except NotApplicable:
            return None, time.perf_counter() - t0
        except Exception as exc:  # noqa: BLE001 - named, not let through
            problems.append(f"solve() raised {type(exc).__name__}: {exc}")
            fail()
        return res, time.perf_counter() - t0

    res, wall = run()
    if res is None:
        fail()
        return None
    if not isinstance(res, SolveResult):
        problems.append(f"solve() returned {type(res).__name__}, not SolveResult")
        fail()
    problems += result_problems(cls, inst, status=res.status, plan=res.plan.to_json(),
                                meta=res.meta, anytime=res.anytime, wall_s=wall,
                                time_limit_s=time_limit_s)
    fail()
    if cls.deterministic:
        again, _ = run()
        if again is None or not (np.array_equal(again.plan.moves, res.plan.moves)
                                 and np.array_equal(again.plan.schedule, res.plan.schedule)):
            problems.append("the same seed gave two different plans (deterministic is True)")
    fail()
    return res
