"""Solver plugins. `registry` lists them; `check_solver` is the conformance check every
solver (built-in or third-party) must pass."""

from aoibench.solvers.base import STATUSES, NotApplicable, Solver, SolveResult
from aoibench.solvers.registry import (
    ENTRY_POINT_GROUP,
    get_solver,
    make_solver,
    solver_names,
    solver_targets,
)
from aoibench.solvers.testing import check_solver

__all__ = [
    "ENTRY_POINT_GROUP",
    "STATUSES",
    "NotApplicable",
    "SolveResult",
    "Solver",
    "check_solver",
    "get_solver",
    "make_solver",
    "solver_names",
    "solver_targets",
]
