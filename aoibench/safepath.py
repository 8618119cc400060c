"""The one place where strings from user data become paths.

Instance names, solver ids, seeds and figure names come from files and plugins that anyone may
have written. `check_name` is the rule for an instance name (docs/problem.md §6); `safe_join` builds
a path below an output folder from such strings and checks, after resolving symbolic links,
that the result is still inside that folder. Nothing else in the package joins user strings
into paths.
"""

from __future__ import annotations

import re
from pathlib import Path

from aoibench.problem.errors import InputError
from aoibench.problem.schema import NAME_MAX, NAME_RULE, name_problem

__all__ = ["NAME_MAX", "NAME_RULE", "check_name", "is_safe_name", "name_problem", "plan_file",
           "safe_join", "shorten"]

#: One path component built from names: the name alphabet, at most 255 bytes (POSIX NAME_MAX).
_PART = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]*")
PART_MAX = 255


def is_safe_name(value: object) -> bool:
    return name_problem(value) is None


def check_name(value: object, *, source: str | None = None, field: str = "name") -> str:
    """Return `value` when it is a usable instance name, else raise `InputError`."""
    problem = name_problem(value)
    if problem is not None:
        raise InputError(f"{problem}; got {shorten(value)}", source=source, field=field)
    return value  # type: ignore[return-value]


def shorten(value: object, limit: int = 60) -> str:
    """repr() of a user value, cut to `limit` characters (a 10k-character name stays readable)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def safe_join(root: str | Path, *parts: str | int) -> Path:
    """`root / part / ...` where every part is one plain path component (no separator, no NUL,
    not "." or "..", not hidden) and the resolved result lies inside the resolved `root`
    (a symbolic link inside `root` cannot lead out of it). Raises `InputError` otherwise."""
    base = Path(root)
    for part in parts:
        text = str(part)
        if len(text.encode("utf-8")) > PART_MAX or _PART.fullmatch(text) is None:
            raise InputError(f"refusing to build a path from {shorten(text)}: expected one "
                             "file name of A-Z a-z 0-9 . _ -, not starting with '.' or '-'",
                             source=str(base))
    path = base.joinpath(*map(str, parts))
    top = base.resolve()
    where = path.resolve()
    if where != top and top not in where.parents:
        raise InputError(f"{path} resolves to {where}, outside the output folder {top}",
                         source=str(base))
    return path


def plan_file(out: str | Path, instance: str, solver: str, seed: int,
              time_limit_s: float | None = None) -> Path:
    """`OUT/plans/<instance>__<solver>__s<seed>__t<budget>.json` (one file per cell of a
    `--time-limit 10,60,300` run), checked by `safe_join`."""
    budget = "none" if time_limit_s is None else f"{float(time_limit_s):g}"
    return safe_join(out, "plans", f"{instance}__{solver}__s{int(seed)}__t{budget}.json")
