"""One cell of a benchmark: run one solver on one instance with one seed, then re-simulate its
plan and score it. Used in-process by `aoibench solve` and inside the harness's workers."""

from __future__ import annotations

import time
import traceback
from typing import Any

from aoibench import __version__
from aoibench.problem import Instance, extra_metrics, validate_plan
from aoibench.problem.anytime import check_trace
from aoibench.problem.scoring import scores_from_trajectory, simulate_plan
from aoibench.solvers.base import NotApplicable
from aoibench.solvers.registry import make_solver

#: Wall-time budget of the per-instance bound the cell checks plans against (any budget gives a
#: valid bound; a longer one a tighter one). Computed once per instance and process.
CELL_BOUND_S = 10.0
#: ... and its cap on subgradient steps (`lower_bound(steps=)`): the check needs a valid bound,
#: not the tightest, and a campaign of cheap cells must not wait on bounds (the report
#: computes its own, tighter ones).
CELL_BOUND_STEPS = 50
_BOUNDS: dict[str, float] = {}


class BoundViolation(RuntimeError):
    """A lower bound above a plan's re-simulated score: the bound or the scorer is wrong."""


def instance_bound(inst: Instance) -> float:
    """The best lower bound on weighted_aoi of `inst` (cached by instance hash)."""
    if inst.hash not in _BOUNDS:
        from aoibench.problem.bounds import lower_bound

        _BOUNDS[inst.hash] = float(lower_bound(inst, time_limit_s=CELL_BOUND_S,
                                               steps=CELL_BOUND_STEPS).weighted_aoi)
    return _BOUNDS[inst.hash]


def check_row(inst: Instance, row: dict[str, Any]) -> dict[str, Any]:
    """Add `best_bound` and `certified_gap` to a cell row with a plan; a bound above the plan's
    score turns the row into status `error` with the message (never a silent row)."""
    if row.get("weighted_aoi") is None or "plan" not in row:
        return row
    try:
        bound = check_bound(inst, float(row["weighted_aoi"]))
    except BoundViolation as exc:
        row.update(status="error", message=str(exc))
        return row
    row.update(best_bound=bound,
               certified_gap=float(row["weighted_aoi"]) / bound if bound > 0 else None)
    return row


def check_bound(inst: Instance, weighted_aoi: float) -> float:
    """The instance's best bound; BoundViolation when it exceeds the plan's score."""
    bound = instance_bound(inst)
    if bound > weighted_aoi + 1e-9 * max(1.0, abs(weighted_aoi)):
        raise BoundViolation(f"internal error: lower bound {bound!r} of {inst.name} is above "
                             f"the plan's re-simulated weighted_aoi {weighted_aoi!r}")
    return bound


def solve_cell(
    inst: Instance,
    solver_name: str,
    *,
    seed: int = 0,
    time_limit_s: float | None = None,
    options: dict[str, Any] | None = None,
    bound_check: bool = True,
) -> dict[str, Any]:
    """Run and score one cell; never raises for a solver's failure (status `error`, `n/a`).

    A MemoryError is recorded as status `killed` (out of memory), any other exception as `error`.
    Returns a JSON-ready dict: `solver`, `seed`, `status`, `message`, `wall_s`, `time_limit_s`,
    `meta`, `config`, and when a plan exists, `plan` plus every SPEC section 5 score, the
    extra metrics and `anytime` (the solver's `[wall_s, weighted_aoi]` trace, ending with the
    final plan's score). With `bound_check` the row is checked against the instance's best
    bound (`check_row`); the harness's isolated children skip it and the parent checks the
    row it receives, so the bound's time is never charged to the solver's deadline.
    """
    row: dict[str, Any] = {
        "instance": inst.name,
        "instance_hash": inst.hash,
        "solver": solver_name,
        "seed": seed,
        "time_limit_s": time_limit_s,
        "status": "error",
        "message": "",
        "wall_s": 0.0,
        "meta": {},
        "config": dict(options or {}),
        "version": __version__,
    }
    t0 = time.perf_counter()
    try:
        solver = make_solver(solver_name, **(options or {}))
        row["config"] = solver.config()
        reason = solver.applicable(inst)
        if reason is not None:
            raise NotApplicable(reason)
        res = solver.solve(inst, seed=seed, time_limit_s=time_limit_s)
        row["wall_s"] = time.perf_counter() - t0
        # Re-validate: a plugin's plan is user input as far as scoring is concerned.
        plan = validate_plan(inst, res.plan.to_json(), source=f"<{solver_name} plan>")
        traj = simulate_plan(inst, plan)  # once: the score and the extra metrics share it
        score = scores_from_trajectory(inst, traj)[0]
        row.update(status=res.status, meta=dict(res.meta), plan=plan.to_json())
        row.update(score.to_json())
        # The solver's trace, then the final plan's re-simulated score at the cell's wall time.
        trace = check_trace(res.anytime)
        trace.append([round(max(row["wall_s"], trace[-1][0] if trace else 0.0), 4),
                      float(score.weighted_aoi)])
        row["anytime"] = trace
        row.update(extra_metrics(inst, traj))
        if bound_check:
            check_row(inst, row)
    except NotApplicable as exc:
        row.update(status="n/a", message=str(exc), wall_s=time.perf_counter() - t0)
    except MemoryError as exc:
        # Out of memory (the harness sets an address-space limit on each cell's process).
        row.update(status="killed", message=f"MemoryError: out of memory {exc}".strip(),
                   wall_s=time.perf_counter() - t0)
    except Exception as exc:  # a failing solver never takes the run down
        row.update(
            status="error",
            message=f"{type(exc).__name__}: {exc}",
            traceback=traceback.format_exc(limit=20),
            wall_s=time.perf_counter() - t0,
        )
    return row
