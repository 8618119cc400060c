"""Parsing of `aoibench run`'s options that are more than one value: `--option SOLVER.KEY=VALUE`
items, `--time-limit` lists and `--bound SECONDS|off`."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import yaml

from aoibench.problem import InputError

if TYPE_CHECKING:
    from aoibench.harness.lowerbound import BoundBudget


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


def parse_fail_on(text: str | None) -> tuple[str, ...]:
    """`--fail-on error,timeout` -> ("error", "timeout"): the cell statuses that make
    `aoibench run` exit 1. An unknown status is an InputError naming the known ones."""
    from aoibench.solvers.base import STATUSES

    if text is None:
        return ()
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise InputError(f"expected statuses ({', '.join(STATUSES)}), got {text!r}",
                         field="--fail-on")
    for item in items:
        if item not in STATUSES:
            raise InputError(f"unknown status {item!r}; known: {', '.join(STATUSES)}",
                             field="--fail-on")
    return tuple(dict.fromkeys(items))


# ---------------------------------------------------------------------------------------------
# The defaults of `aoibench run`, in one place (RunOptions and the command line both read them).
# They are chosen so that `aoibench run instances/*.yaml` with no flag runs every applicable
# solver family, the DRL ones included, on the curated set in about 10 minutes on 2 cores.

#: Seeds per (instance, solver): one, so the first look is quick (the statistics need 3+).
DEFAULT_SEEDS = 1
#: Seconds per cell, handed to each solver: the DRL training budget and the exact solvers' limit.
DEFAULT_TIME_LIMIT_S = 30.0
#: What `--time-limit` reads when not given (a comma list is one cell per budget).
DEFAULT_TIME_LIMIT = "30"
#: Where cells run (`local` process pool or `ray`).
DEFAULT_EXECUTOR = "local"
#: Where results go.
DEFAULT_OUT = "results"
#: Address-space limit per cell process in MB (0: none).
DEFAULT_MEMORY_MB = 8192
#: Seconds past the time limit before a cell is killed (plus 10% of the limit).
DEFAULT_GRACE_S = 10.0
#: What `--solvers all` means: every registered solver (one that does not apply to an instance
#: is recorded as `n/a` by the parent, without starting a process, so it costs nothing).
ALL_SOLVERS = "all"
#: Seconds per solve of `aoibench check` when `--time-limit` is not given: long enough for a
#: planner, short enough that a DRL solver's two solves per instance stay under a minute.
DEFAULT_CHECK_TIME_LIMIT_S = 5.0
#: Seconds past the time limit (plus 10% of it) before `aoibench check` stops a solve: smaller
#: than a run's grace, but longer than the lateness it reports (10% + 1 s past the limit) plus
#: the process's start-up, so that a solver that answers late is told by how much.
DEFAULT_CHECK_GRACE_S = 5.0


def default_jobs() -> int:
    """Cells at once on the local executor: 2, or 1 on a one-core machine (two cells on two
    cores keep wall times honest enough for a first look; raise `--jobs` for throughput)."""
    import os

    return max(1, min(2, os.cpu_count() or 1))


def parse_time_limits(text: str | float | None) -> tuple[float, ...]:
    """`--time-limit 10,60,300` -> (10.0, 60.0, 300.0): one cell per budget, in that order,
    duplicates dropped. Every budget is a positive number of seconds; anything else is an
    InputError naming `--time-limit`."""
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        items = [str(text)]
    else:
        items = [t.strip() for t in str(text or "").split(",")]
    out: list[float] = []
    for item in items:
        try:
            value = float(item)
        except ValueError:
            raise InputError(f"expected positive seconds, or a comma list of them "
                             f"(10,60,300); got {item!r}", field="--time-limit") from None
        if not (value > 0 and value != float("inf")):
            raise InputError(f"expected a positive, finite time limit, got {item!r}",
                             field="--time-limit")
        if value not in out:
            out.append(value)
    return tuple(out)


#: What `--bound` reads to compute no bound at all.
BOUND_OFF = "off"


def parse_bound(text: str | None) -> BoundBudget | None:
    """`--bound SECONDS|off` -> the run's bound budget: not given, the run's default
    (`lowerbound.RUN_BOUND`: 20 s / 3000 steps, or `AOIBENCH_BOUND`); SECONDS, those wall
    seconds under the same cap of subgradient steps (`lowerbound.budget_of_seconds`); `off`,
    None (no bound). Anything else is an InputError naming `--bound`."""
    from aoibench.harness.lowerbound import RUN_BOUND, budget_of_seconds

    if text is None:
        return RUN_BOUND
    item = str(text).strip()
    if item.lower() == BOUND_OFF:
        return None
    try:
        value = float(item)
    except ValueError:
        raise InputError(f"expected positive seconds or {BOUND_OFF!r}, got {item!r}",
                         field="--bound") from None
    if not (value > 0 and math.isfinite(value)):
        raise InputError(f"expected positive, finite seconds or {BOUND_OFF!r}, got {item!r}",
                         field="--bound")
    return budget_of_seconds(value)
