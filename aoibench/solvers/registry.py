"""Solver registry: the built-in solvers plus third-party ones from the `aoibench.solvers`
entry-point group. Modules are imported only when a solver is used (torch, pyomo and ortools
are heavy).

A solver id goes into file names and tables, so every id is checked when the registry reads
it: kebab-case (as `aoibench.solvers.testing.check_solver` demands), at most 64 characters. A
plugin with another id is listed by `aoibench solvers` as refused, with the reason, and
cannot run.

A solver can also come from a file that is not installed anywhere (`--solver-file my.py`, as
benchopt loads a solver file): `register_solver_source` runs the file's text as a module of its
own and registers the one Solver subclass it defines. The text travels with each cell
(`CellSpec.solver_file`), so a cell process or a Ray worker on another node registers the same
class from the same text, without the file."""

from __future__ import annotations

import hashlib
import importlib
import linecache
import os
import re
import sys
import types
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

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
    "alns": "aoibench.solvers.alns:Alns",
}


#: Solvers registered from files: id -> (class, {"path": ..., "source": ...}).
_FILE_SOLVERS: dict[str, tuple[type[Solver], dict[str, str]]] = {}
SOLVER_FILE_FIELD = "--solver-file"


def _file_error(path: str, msg: str) -> InputError:
    return InputError(msg, source=path, field=SOLVER_FILE_FIELD)


def load_solver_file(path: str | Path) -> type[Solver]:
    """Read a solver file and register its solver (`register_solver_source`)."""
    try:
        source = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise _file_error(str(path), f"cannot read the solver file: {exc}") from None
    return register_solver_source(str(path), source)


def register_solver_source(path: str, source: str) -> type[Solver]:
    """Run `source` (the text of the solver file `path`) as a module and register the one
    Solver subclass it defines under the class's `name`. InputError (exit 2) when the text does
    not import, defines no Solver subclass or more than one (classes it imports do not count),
    or its id is not kebab-case or is taken by another solver. Registering the same text twice
    is harmless (every cell process does it)."""
    digest = hashlib.sha256(source.encode()).hexdigest()[:16]
    for cls, spec in _FILE_SOLVERS.values():
        if spec["source"] == source:
            return cls
    modname = f"aoibench_solver_file_{digest}"
    module = types.ModuleType(modname)
    module.__file__ = path
    # linecache makes tracebacks and inspect show the file's lines even where the file is not
    # (a Ray worker on another node); sys.modules lets dataclasses and pickle find the module.
    linecache.cache[path] = (len(source), None, source.splitlines(keepends=True), path)
    sys.modules[modname] = module
    try:
        exec(compile(source, path, "exec"), module.__dict__)  # noqa: S102 - the user's solver
    except Exception as exc:  # noqa: BLE001 - any failure to import it is bad input
        del sys.modules[modname]
        raise _file_error(path, f"the solver file does not import: {type(exc).__name__}: "
                                f"{exc}") from None
    found = [v for v in vars(module).values() if isinstance(v, type) and issubclass(v, Solver)
             and v.__module__ == modname]
    if len(found) != 1:
        del sys.modules[modname]
        names = ", ".join(c.__name__ for c in found)
        what = "no Solver subclass" if not found else f"{len(found)} Solver subclasses ({names})"
        raise _file_error(path, f"the solver file defines {what}; it must define exactly one "
                                "(a class it imports does not count)")
    cls = found[0]
    problem = id_problem(cls.name) if cls.name else "the class sets no `name`"
    if problem is not None:
        raise _file_error(path, f"{cls.__name__}.name {cls.name!r}: {problem}")
    if cls.name in BUILTIN or cls.name in plugin_targets() or cls.name in _FILE_SOLVERS:
        raise _file_error(path, f"solver id {cls.name!r} is already registered; give the "
                                "class another name")
    _FILE_SOLVERS[cls.name] = (cls, {"path": path, "source": source})
    return cls


def solver_file_of(name: str) -> dict[str, str] | None:
    """{"path", "source"} of a solver registered from a file (what a cell carries), else None."""
    entry = _FILE_SOLVERS.get(name)
    return dict(entry[1]) if entry else None


def _load(target: str) -> type[Solver]:
    module, _, attr = target.partition(":")
    cls = getattr(importlib.import_module(module), attr)
    if not (isinstance(cls, type) and issubclass(cls, Solver)):
        raise TypeError(f"{target} is not an aoibench Solver subclass")
    return cls


#: Extra solvers without installing a package: "id=module:Class,id2=module:Class2" (used by
#: the harness tests; handy for trying a solver out). Entry points win over it.
EXTRA_ENV = "AOIBENCH_EXTRA_SOLVERS"


#: The entry points read once per process (scanning the installed distributions costs ~10 ms,
#: as much as a cheap cell, and a run asks per cell), with the reader they came from: a
#: replaced `entry_points` (tests) is read again.
_ENTRY_POINTS: tuple[Any, dict[str, str]] | None = None


def _entry_point_targets() -> dict[str, str]:
    global _ENTRY_POINTS
    reader = entry_points
    if _ENTRY_POINTS is None or _ENTRY_POINTS[0] is not reader:
        _ENTRY_POINTS = (reader, {ep.name: ep.value
                                  for ep in reader(group=ENTRY_POINT_GROUP)})
    return dict(_ENTRY_POINTS[1])


def plugin_targets() -> dict[str, str]:
    """Third-party solvers: entry-point name -> "module:Class", then $AOIBENCH_EXTRA_SOLVERS."""
    out = _entry_point_targets()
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
    """Every registered solver id -> "module:Class" (built-ins win over a plugin's name), then
    the solvers from files as "path:Class"."""
    out = dict(BUILTIN)
    for name, target in plugin_targets().items():
        out.setdefault(name, target)
    for name, (cls, spec) in _FILE_SOLVERS.items():
        out.setdefault(name, f"{spec['path']}:{cls.__name__}")
    return out


def solver_names() -> list[str]:
    """The ids that can run (what `--solvers all` means); refused ids are left out."""
    return [name for name in solver_targets() if id_problem(name) is None]


def get_solver(name: str) -> type[Solver]:
    if name in _FILE_SOLVERS:
        return _FILE_SOLVERS[name][0]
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
