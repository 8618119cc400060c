"""`aoibench check SOLVER [INSTANCE...]`: the conformance check of `aoibench.solvers.testing`,
run the way the harness runs a cell.

Each solve runs in its own process through `isolate.run_isolated` under the time limit (a solver
still running at the deadline is stopped and fails), and its row goes through the same checks
as `check_solver`'s in-process answers: status, plan shape and solver name, no score of its
own in `meta`, the anytime trace, the wall time against the limit; a deterministic solver is
solved twice and must give the same plan. Every failure is listed; none stops the check.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import yaml

from aoibench.harness.cells import InstanceSource, plan_cells
from aoibench.harness.isolate import run_isolated
from aoibench.harness.options import DEFAULT_CHECK_GRACE_S, DEFAULT_CHECK_TIME_LIMIT_S
from aoibench.harness.row import CellRow
from aoibench.problem import Instance, parse_instance
from aoibench.solvers.base import PLAN_STATUSES
from aoibench.solvers.registry import get_solver
from aoibench.solvers.testing import class_problems, late_problem, result_problems

#: The instances checked when none is given: small, one tiny enough for the exact solvers, one
#: with 9 directions and one UAV, one with 5 directions, two UAVs, unequal weights and a battery
#: short enough for the safety return.
DEFAULT_INSTANCES: dict[str, dict[str, Any]] = {
    "check-3x3-u1-d2-5dir": {"grid": {"size": 3}, "horizon": 8, "directions": 5,
                             "devices": {"cells": [[1, 2], [2, 0]], "coverage_radius_m": 150.0},
                             "energy": {"battery_j": 1000, "quanta": 20}},
    "check-5x5-u1-d3-9dir": {"grid": {"size": 5}, "horizon": 20, "directions": 9,
                             "devices": {"count": 3, "seed": 1}},
    "check-6x6-u2-d4-5dir": {"grid": {"size": 6}, "horizon": 30, "directions": 5,
                             "uav": {"count": 2},
                             "devices": {"count": 4, "seed": 2, "weights": [1, 2, 1, 3]},
                             "energy": {"battery_j": 2500, "quanta": 50}},
}


#: How the built-in instances' sources begin (so a message can say it checked those).
BUILTIN_SOURCE = "<aoibench check: "


def default_instances() -> list[tuple[Instance, InstanceSource]]:
    out = []
    for name, data in DEFAULT_INSTANCES.items():
        text = yaml.safe_dump({"name": name, **data}, sort_keys=False)
        src = f"{BUILTIN_SOURCE}{name}>"
        inst = parse_instance(yaml.safe_load(text), source=src, default_name=name)
        out.append((inst, InstanceSource(text, src, name, inst.hash)))
    return out


@dataclass
class CheckReport:
    """What `conformance` found: `lines` (each check, passed or not) and `failures`."""

    solver: str
    lines: list[str] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    checked: int = 0  # instances the solver applied to and was checked on

    def ok(self, what: str) -> None:
        self.lines.append(f"ok    {what}")

    def fail(self, what: str) -> None:
        self.lines.append(f"FAIL  {what}")
        self.failures.append(what)


def _same_plan(a: dict[str, Any], b: dict[str, Any]) -> bool:
    return a.get("moves") == b.get("moves") and a.get("schedule") == b.get("schedule")


def conformance(
    solver: str,
    instances: list[tuple[Instance, InstanceSource]],
    *,
    seed: int = 0,
    time_limit_s: float = DEFAULT_CHECK_TIME_LIMIT_S,
    options: dict[str, Any] | None = None,
    memory_mb: int = 0,
    grace_s: float = DEFAULT_CHECK_GRACE_S,
    on_line: Callable[[str], None] | None = None,
) -> CheckReport:
    """Check `solver` (a registered id; InputError when unknown or when its options are bad)
    on every instance; `on_line` sees each line as it is decided."""
    cls = get_solver(solver)
    rep = CheckReport(solver)

    def say(ok: bool, what: str) -> None:
        rep.ok(what) if ok else rep.fail(what)
        if on_line is not None:
            on_line(rep.lines[-1])

    problems = class_problems(cls)
    for p in problems:
        say(False, f"class: {p}")
    if not problems:
        say(True, f"class: id, summary, family {cls.family!r}, deterministic "
                  f"{cls.deterministic}, uses_seed {cls.uses_seed}")
    opts = {solver: dict(options or {})}
    na: list[str] = []  # why it did not apply, per instance
    for inst, src in instances:
        (cell,) = plan_cells([(inst, src)], [solver], seeds=1, time_limit_s=time_limit_s,
                             options=opts)
        cell = replace(cell, seed=seed)
        where = f"{inst.name} (seed {seed}, limit {time_limit_s:g} s)"
        raw = run_isolated(cell.to_json(), memory_mb=memory_mb, grace_s=grace_s)
        # Read as a run reads it: a deadline kill without a plan is `overtime`.
        row = CellRow.from_worker(raw, time_limit_s).to_json()
        status = row.get("status")
        if status == "n/a":
            na.append(f"{inst.name}: {row.get('message') or 'no reason given'}")
            ok = bool(str(row.get("message", "")).strip())
            say(ok, f"{where}: not applicable ({row.get('message') or 'no reason given'})")
            late = late_problem(row.get("wall_s"), time_limit_s)
            if late is not None:  # deciding it does not apply is part of the budget too
                say(False, f"{where}: {late}")
            continue
        if status not in PLAN_STATUSES or "plan" not in row:
            say(False, f"{where}: {status} after {row.get('wall_s', 0.0):.1f} s: "
                       f"{row.get('message', '')}")
            continue
        rep.checked += 1
        # The row's trace ends with the harness's own point; the solver's trace is the rest.
        trace = (row.get("anytime") or [])[:-1]
        found = result_problems(cls, inst, status=status, plan=row["plan"],
                                meta=row.get("meta"), anytime=trace, wall_s=row.get("wall_s"),
                                time_limit_s=time_limit_s)
        for p in found:
            say(False, f"{where}: {p}")
        if not found:
            say(True, f"{where}: {status}, weighted_aoi {row['weighted_aoi']:.4f} "
                      f"(re-simulated), {row['wall_s']:.2f} s")
        if cls.deterministic:
            again = run_isolated(cell.to_json(), memory_mb=memory_mb, grace_s=grace_s)
            same = "plan" in again and _same_plan(again["plan"], row["plan"])
            say(same, f"{where}: deterministic, the same seed gives the same plan" if same else
                f"{where}: deterministic is True, but a second solve with the same seed "
                f"gave {'another plan' if 'plan' in again else again.get('status')}")
    if instances and rep.checked == 0 and len(rep.failures) == len(problems):
        builtin = all(src.source.startswith(BUILTIN_SOURCE) for _, src in instances)
        say(False, "the solver applied to none of the "
                   + ("built-in instances it was given (aoibench check's own, used when no "
                      "INSTANCE is named)" if builtin else "instances")
                   + f": nothing was checked ({'; '.join(na)})"
                   + (". A solver for a fixed shape (a policy trained on one grid, U, D) is "
                      "checked on instances it applies to: aoibench check SOLVER FILE.yaml..."
                      if builtin else ""))
    return rep
