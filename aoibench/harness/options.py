"""Parsing of `aoibench run`'s options that are more than one value: `--option SOLVER.KEY=VALUE`
items and `--time-limit` lists."""

from __future__ import annotations

from typing import Any

import yaml

from aoibench.problem import InputError


def parse_options(items: list[str], solvers: list[str]) -> dict[str, dict[str, Any]]:
    """`--option SOLVER.KEY=VALUE` items -> {solver: {key: value}}; VALUE is read as a YAML
    scalar (`3`, `0.5`, `true`, `[64, 64]`, `text`)."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        target, sep, raw = item.partition("=")
        solver, dot, key = target.partition(".")
        if not (sep and dot and solver and key):
            raise InputError(f"expected SOLVER.KEY=VALUE, got {item!r}", field="--option")
        if solver not in solvers:
            raise InputError(f"option for {solver!r}, which is not among the solvers run",
                             field="--option")
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError:
            raise InputError(f"cannot read the value of {item!r}", field="--option") from None
        out.setdefault(solver, {})[key] = value
    return out
