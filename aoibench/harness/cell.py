"""One cell of a benchmark: run one solver on one instance with one seed, then re-simulate its
plan and every point of its anytime trace and score them. Used in-process by `aoibench solve`
and inside the harness's workers; the row is a `CellRow` (`harness.row`)."""

from __future__ import annotations

import time
import traceback
from dataclasses import replace
from typing import Any

from aoibench.harness.lowerbound import RUN_BOUND, BoundBook, StoredBound
from aoibench.harness.row import CellRow
from aoibench.problem import Instance, extra_metrics, validate_plan
from aoibench.problem.anytime import TraceError, resimulate
from aoibench.problem.scoring import scores_from_trajectory, simulate_plan
from aoibench.solvers.base import NotApplicable
from aoibench.solvers.registry import make_solver, register_solver_source

#: The bounds of this process when no run stores them (`aoibench solve`): one per instance,
#: under the run's budget (`harness.lowerbound.RUN_BOUND`), so every command shows one bound.
_BOOK = BoundBook(None, RUN_BOUND)


class BoundViolation(RuntimeError):
    """A lower bound above a plan's re-simulated score: the bound or the scorer is wrong."""


def instance_bound(inst: Instance) -> float:
    """The best lower bound on weighted_aoi of `inst` under the run's budget (kept in
    memory per process)."""
    return _BOOK.get(inst).weighted_aoi


def check_bound(bound: StoredBound, name: str, weighted_aoi: float, what: str = "the plan's"
                ) -> float:
    """The bound's value; BoundViolation when it exceeds a re-simulated score."""
    if bound.weighted_aoi > weighted_aoi + 1e-9 * max(1.0, abs(weighted_aoi)):
        raise BoundViolation(f"internal error: lower bound {bound.weighted_aoi!r} of {name} "
                             f"({bound.budget.describe()}) is above {what} re-simulated "
                             f"weighted_aoi {weighted_aoi!r}")
    return bound.weighted_aoi


def bound_note(bound: StoredBound) -> str:
    """A sentence naming how a bound was reached when it fell short of its budget ("" when
    not): the fleet bound cut by the clock before its steps (a loaded machine gives it few),
    or refused for the instance's size, so that relaxation R may be what is left."""
    b = bound.budget
    if bound.fleet_cut:
        return (f"cut: the fleet bound stopped at its {b.seconds:g} s clock after "
                f"{bound.fleet_steps} of {b.iters} subgradient steps; the bound is "
                f"{bound.method}")
    if bound.fleet is None and bound.relaxation_r > 0:
        return "the fleet bound was refused (instance too large); the bound is relaxation-R"
    return ""


def check_row(inst: Instance, row: CellRow, book: BoundBook | None = None) -> CellRow:
    """The row with `best_bound`, its budget and `certified_gap` when it has a plan; a bound
    above the plan's score or any trace point's makes it an `error` with the message (never a
    silent row)."""
    w = row.weighted_aoi
    if row.plan is None or w is None:
        return row
    bound = (book or _BOOK).get(inst)
    try:
        check_bound(bound, inst.name, w)
        for i, (t, s) in enumerate(row.anytime):
            check_bound(bound, inst.name, s, f"anytime point {i}'s (at {t:g} s)")
    except BoundViolation as exc:
        return row.as_failure("error", str(exc))
    value = bound.weighted_aoi
    return replace(row, best_bound=value, bound_budget=bound.budget.to_json(),
                   certified_gap=w / value if value > 0 else None, bound_method=bound.method,
                   bound_cut=bool(bound.fleet_cut), bound_note=bound_note(bound))


def run_cell(
    inst: Instance,
    solver_name: str,
    *,
    seed: int = 0,
    time_limit_s: float | None = None,
    options: dict[str, Any] | None = None,
    bound_check: bool = True,
    solver_file: dict[str, str] | None = None,
) -> CellRow:
    """Run and score one cell; never raises for a solver's failure (status `error`, `n/a`).

    A MemoryError is recorded as status `killed` (out of memory), any other exception as
    `error`. With a plan the row holds the plan, every docs/problem.md §5 score, the extra metrics
    and the re-simulated anytime trace (`aoibench.problem.anytime.resimulate`: a point whose
    claimed score is not its plan's makes the cell an `error` naming the point; bare-score
    points are dropped with a warning). With `bound_check` the row is checked against the
    instance's bound (`check_row`); the harness's isolated children skip it and the parent
    checks the row it receives, so the bound's time is never charged to the solver's deadline.
    `solver_file` ({"path", "source"}, from `CellSpec.solver_file`) first registers a solver
    loaded from a file.
    """
    base = CellRow(status="error", solver=solver_name, seed=seed, time_limit_s=time_limit_s,
                   config=dict(options or {}), instance=inst.name, instance_hash=inst.hash)
    t0 = time.perf_counter()
    try:
        if solver_file is not None:
            register_solver_source(solver_file["path"], solver_file["source"])
        solver = make_solver(solver_name, **(options or {}))
        base = replace(base, config=solver.config())
        reason = solver.applicable(inst)
        if reason is not None:
            raise NotApplicable(reason)
        # The timing contract: the clock runs from the call of solve() to its return (the
        # solver's warm-up ran before, on no clock; building it and asking `applicable` are
        # not its time either).
        t0 = time.perf_counter()
        res = solver.solve(inst, seed=seed, time_limit_s=time_limit_s)
        wall = time.perf_counter() - t0
        # Re-validate: a plugin's plan is user input as far as scoring is concerned.
        plan = validate_plan(inst, res.plan.to_json(), source=f"<{solver_name} plan>")
        traj = simulate_plan(inst, plan)  # once: the score and the extra metrics share it
        score = scores_from_trajectory(inst, traj)[0]
        try:
            trace = resimulate(inst, solver_name, res.anytime, plan, wall,
                               final_score=score.weighted_aoi)
        except TraceError as exc:
            return replace(base, status="error", wall_s=wall, meta=dict(res.meta),
                           message=f"the solver's anytime trace does not check out: {exc}")
        row = replace(
            base, status=res.status, wall_s=wall, meta=dict(res.meta), plan=plan.to_json(),
            message=str(res.meta.get("message", "")),  # e.g. why a plan is a `timeout`
            scores={**score.to_json(), **extra_metrics(inst, traj)},
            anytime=trace.points, anytime_plans=trace.plans, anytime_plan=trace.plan_of,
            warnings=tuple(trace.warnings),
        )
        return check_row(inst, row) if bound_check else row
    except NotApplicable as exc:
        return replace(base, status="n/a", message=str(exc), wall_s=time.perf_counter() - t0)
    except MemoryError as exc:
        # Out of memory (the harness sets an address-space limit on each cell's process).
        return replace(base, status="killed",
                       message=f"MemoryError: out of memory {exc}".strip(),
                       wall_s=time.perf_counter() - t0)
    except Exception as exc:  # a failing solver never takes the run down
        return replace(base, status="error", message=f"{type(exc).__name__}: {exc}",
                       traceback=traceback.format_exc(limit=20),
                       wall_s=time.perf_counter() - t0)


def solve_cell(inst: Instance, solver_name: str, **kw: Any) -> dict[str, Any]:
    """`run_cell` as the JSON of its row (what a cell process writes and `aoibench solve`
    prints)."""
    return run_cell(inst, solver_name, **kw).to_json()
