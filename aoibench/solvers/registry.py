"""Solver registry: the built-in solvers plus third-party ones from the `aoibench.solvers`
entry-point group. Modules are imported only when a solver is used (torch, pyomo and ortools
are heavy).

A solver id goes into file names and tables, so every id is checked when the registry reads
it: kebab-case (as `aoibench.solvers.testing.check_solver` demands), at most 64 characters. A
plugin with another id is listed by `aoibench solvers` as refused, with the reason, and
cannot run."""

from __future__ import annotations

import importlib
import os
import re
from importlib.metadata import entry_points

from aoibench.problem.errors import InputError
from aoibench.solvers.base import Solver

ENTRY_POINT_GROUP = "aoibench.solvers"
# \Z, not $: "$" also matches before a trailing newline.
SOLVER_ID = re.compile(r"^[a-z0-9]+(-[a-z0-9]+)*\Z")
SOLVER_ID_MAX = 64

BUILTIN: dict[str, str] = {
    "random-walk": "aoibench.solvers.random_walk:RandomWalk",
    "random-walk-uniform": "aoibench.solvers.random_walk:RandomWalkUniform",
    "dqn": "aoibench.solvers.dqn:Dqn",
    "ppo": "aoibench.solvers.ppo:Ppo",
    "dqn-demo": "aoibench.solvers.dqn_demo:DqnDemo",
    "ppo-general": "aoibench.solvers.ppo_general:PpoGeneral",
    "greedy-max-age": "aoibench.solvers.greedy:GreedyMaxAge",
    "max-weight": "aoibench.solvers.greedy:MaxWeight",
    "whittle": "aoibench.solvers.greedy:Whittle",
    "tour": "aoibench.solvers.tour:Tour",
    "dp": "aoibench.solvers.dp:DynamicProgramming",
    "milp": "aoibench.solvers.milp:Milp",
    "cpsat": "aoibench.solvers.cpsat:CpSat",
    "lns": "aoibench.solvers.lns:Lns",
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


def id_problem(name: str) -> str | None:
    """Why `name` cannot be a solver id, or None when it can."""
    if len(name) > SOLVER_ID_MAX:
        return f"solver id is {len(name)} characters long, over {SOLVER_ID_MAX}"
    if SOLVER_ID.match(name) is None:
        return "solver id is not kebab-case (lower-case letters and digits joined by '-')"
    return None


def refused_solvers() -> dict[str, str]:
    """Registered ids that are refused -> why (they are listed, never run)."""
    out = {}
    for name in solver_targets():
        problem = id_problem(name)
        if problem is not None:
            out[name] = problem
    return out


def solver_targets() -> dict[str, str]:
    """Every registered solver id -> "module:Class" (built-ins win over a plugin's name)."""
    out = dict(BUILTIN)
    for name, target in plugin_targets().items():
        out.setdefault(name, target)
    return out


def solver_names() -> list[str]:
    """The ids that can run (what `--solvers all` means); refused ids are left out."""
    return [name for name in solver_targets() if id_problem(name) is None]


def get_solver(name: str) -> type[Solver]:
    targets = solver_targets()
    if name not in targets:
        raise InputError(
            f"unknown solver {name[:80]!r}; known: {', '.join(solver_names())}", field="--solver"
        )
    problem = id_problem(name)
    if problem is not None:
        raise InputError(f"solver {name!r} ({targets[name]}) is refused: {problem}",
                         field="--solvers")
    cls = _load(targets[name])
    if cls.name != name:
        raise TypeError(
            f"solver {targets[name]} declares name {cls.name!r}, registered as {name!r}"
        )
    return cls


def make_solver(name: str, **options: object) -> Solver:
    return get_solver(name)(**options)
