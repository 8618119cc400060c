"""Solver registry: the built-in solvers plus third-party ones from the `aoibench.solvers`
entry-point group. Modules are imported only when a solver is used (torch, pyomo and ortools
are heavy)."""

from __future__ import annotations

import importlib
import os
import re
from importlib.metadata import entry_points

from aoibench.problem.errors import InputError
from aoibench.solvers.base import Solver

ENTRY_POINT_GROUP = "aoibench.solvers"
SOLVER_ID = re.compile(r"^[a-z0-9]+(-[a-z0-9]+)*$")

BUILTIN: dict[str, str] = {
    "random-walk": "aoibench.solvers.random_walk:RandomWalk",
    "random-walk-uniform": "aoibench.solvers.random_walk:RandomWalkUniform",
    "dqn": "aoibench.solvers.dqn:Dqn",
    "dqn-demo": "aoibench.solvers.dqn_demo:DqnDemo",
    "greedy-max-age": "aoibench.solvers.greedy:GreedyMaxAge",
    "max-weight": "aoibench.solvers.greedy:MaxWeight",
    "whittle": "aoibench.solvers.greedy:Whittle",
    "tour": "aoibench.solvers.tour:Tour",
    "dp": "aoibench.solvers.dp:DynamicProgramming",
    "milp": "aoibench.solvers.milp:Milp",
    "cpsat": "aoibench.solvers.cpsat:CpSat",
}


def _load(target: str) -> type[Solver]:
    module, _, attr = target.partition(":")
    cls = getattr(importlib.import_module(module), attr)
    if not (isinstance(cls, type) and issubclass(cls, Solver)):
        raise TypeError(f"{target} is not an aoibench Solver subclass")
    return cls


#: Extra solvers without installing a package: "id=module:Class,id2=module:Class2" (used by
#: the harness tests; handy for trying a solver out). Entry points win over it.
EXTRA_ENV = "AOIBENCH_EXTRA_SOLVERS"


def plugin_targets() -> dict[str, str]:
    """Third-party solvers: entry-point name -> "module:Class", then $AOIBENCH_EXTRA_SOLVERS."""
    out = {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}
    for item in os.environ.get(EXTRA_ENV, "").split(","):
        name, sep, target = item.strip().partition("=")
        if sep and name and target:
            out.setdefault(name.strip(), target.strip())
    return out


def solver_targets() -> dict[str, str]:
    """Every registered solver id -> "module:Class" (built-ins win over a plugin's name)."""
    out = dict(BUILTIN)
    for name, target in plugin_targets().items():
        out.setdefault(name, target)
    return out


def solver_names() -> list[str]:
    return list(solver_targets())


def get_solver(name: str) -> type[Solver]:
    targets = solver_targets()
    if name not in targets:
        raise InputError(
            f"unknown solver {name!r}; known: {', '.join(targets)}", field="--solver"
        )
    cls = _load(targets[name])
    if cls.name != name:
        raise TypeError(
            f"solver {targets[name]} declares name {cls.name!r}, registered as {name!r}"
        )
    return cls


def make_solver(name: str, **options: object) -> Solver:
    return get_solver(name)(**options)
