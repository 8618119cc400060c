"""The result store of an output folder `OUT/`: cell files, plan files, saved instances.

- `cells/<key>.json` — one finished cell (its plan, re-simulated score, status, wall time,
  solver metadata, instance hash, solver config, package version), written atomically: a cell
  file exists completely or not at all, so a run killed at any moment loses only running cells.
- `plans/<instance>__<solver>__s<seed>[__t<limit>].json` — the same plans as `aoibench-plan/1`
  files, for `aoibench evaluate`.
- `instances/<hash>.json` — the YAML text of every instance, so reports can re-simulate plans
  without the original files.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from aoibench.fileio import atomic_write_text
from aoibench.harness.cells import CellSpec, InstanceSource
from aoibench.harness.row import CellRow
from aoibench.problem import InputError, Instance
from aoibench.safepath import plan_file, safe_join


def cell_path(out: Path, key: str) -> Path:
    return safe_join(out, "cells", f"{key}.json")  # a key read from a table is user data


def is_done(out: Path, key: str) -> bool:
    """A cell is done when its file reads back (an unreadable one runs again)."""
    return read_cell(out, key) is not None


def read_cell(out: Path, key: str) -> dict[str, Any] | None:
    """A finished cell, or None when it is missing or unreadable (then it runs again)."""
    try:
        return json.loads(cell_path(out, key).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def plan_path(out: Path, spec: CellSpec) -> Path:
    """The cell's plan file (instance, solver, seed and budget), checked to stay inside OUT."""
    return plan_file(out, spec.instance_name, spec.solver, spec.seed, spec.time_limit_s)


def write_cell(out: Path, spec: CellSpec, row: CellRow) -> dict[str, Any]:
    """Complete a row with the cell's identity and store it atomically (plan file first, cell
    file last: the cell file is what marks the cell done). Returns the cell file's JSON."""
    row = row.with_identity(key=spec.key, instance=spec.instance_name, set=spec.set,
                            family=spec.family,
                            instance_hash=spec.instance.hash,
                            instance_file=spec.instance.source, solver=spec.solver,
                            seed=spec.seed, time_limit_s=spec.time_limit_s,
                            config=row.config or spec.config)
    data = row.to_json()
    if row.plan is not None:
        write_plan_copy(out, spec, row.plan)
    atomic_write_text(cell_path(out, spec.key), json.dumps(data, default=str) + "\n")
    return data


def write_plan_copy(out: Path, spec: CellSpec, plan: dict[str, Any]) -> None:
    """The plan file of a cell: a copy of the plan its cell file holds, for `aoibench
    evaluate`. Atomic but not synced one by one (two fsyncs a cell were a tenth of a cheap
    campaign): the run syncs once at its end, and a cached cell whose copy a crash lost gets
    it written again from the cell (`restore_plan_copy`)."""
    atomic_write_text(plan_path(out, spec), json.dumps(plan) + "\n", sync=False)


def restore_plan_copy(out: Path, spec: CellSpec, row: dict[str, Any]) -> None:
    """Write the plan file of a checked cell again when it is missing or unreadable."""
    if "plan" not in row:
        return
    p = plan_path(out, spec)
    try:
        if json.loads(p.read_text(encoding="utf-8")) == row["plan"]:
            return
    except (OSError, ValueError):
        pass
    write_plan_copy(out, spec, row["plan"])


def write_instances(out: Path, instances: list[tuple[Instance, InstanceSource]]) -> None:
    for inst, src in instances:
        p = out / "instances" / f"{inst.hash}.json"
        if not p.exists():
            atomic_write_text(p, json.dumps({"name": inst.name, **src.to_json()}) + "\n")


def load_stored_instances(out: Path) -> dict[str, Instance]:
    """Instances saved by a run, by hash (for reports and trajectory maps)."""
    found: dict[str, Instance] = {}
    for p in sorted((out / "instances").glob("*.json")):
        d = json.loads(p.read_text(encoding="utf-8"))
        d.pop("name", None)
        try:
            inst = InstanceSource(**d).load()
        except InputError:
            continue
        found[inst.hash] = inst
    return found


# ---------------------------------------------------------------------------------------------
# Trust nothing stored: every cell read back is re-validated and re-simulated.

#: Stored fields compared with the plan's re-simulation (problem.md's scores and the extra metrics
#: that go into the table).
CHECKED_FIELDS = ("weighted_aoi", "mean_aoi", "mean_final_energy", "final_energy", "overrides",
                  "out_of_coverage", "clipped", "peak_aoi", "never_delivered", "stale_share")
#: Score fields a cell without a plan must not carry (a score comes only from a plan).
SCORE_FIELDS = ("weighted_aoi", "mean_aoi", "mean_final_energy")


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list) or isinstance(b, list):
        return (isinstance(a, list) and isinstance(b, list) and len(a) == len(b)
                and all(_same(x, y) for x, y in zip(a, b, strict=True)))
    try:
        fa, fb = float(a), float(b)
    except (TypeError, ValueError):
        return False
    return abs(fa - fb) <= 1e-9 * max(1.0, abs(fa), abs(fb))


def cell_problem(row: Any, inst: Instance | None, key: str | None = None) -> str | None:
    """Why a stored cell cannot be trusted, or None when it checks out.

    A cell with a plan status must hold a plan that validates against its instance, and every
    stored score must equal the plan's re-simulated one; every point of its `anytime` trace
    must name a stored plan that re-simulates to the point's score, the last one its final plan
    (`aoibench.problem.anytime.trace_problem`); a cell without a plan must carry no score; its
    key must be its file's name. Such a cell is stale: a run runs it again, a report leaves it
    out.
    """
    from aoibench.problem import extra_metrics, validate_plan
    from aoibench.problem.anytime import trace_problem
    from aoibench.problem.scoring import scores_from_trajectory, simulate_plan
    from aoibench.solvers.base import NO_PLAN_STATUSES, PLAN_STATUSES, STATUSES

    if not isinstance(row, dict):
        return "not a JSON object"
    if key is not None and row.get("key") != key:
        return f"its key {row.get('key')!r} is not its file name {key!r}"
    status = row.get("status")
    if status not in STATUSES:
        return f"unknown status {status!r}"
    if "plan" not in row and status in NO_PLAN_STATUSES:
        scored = [f for f in SCORE_FIELDS if row.get(f) is not None]
        return f"status {status!r} without a plan but with {', '.join(scored)}" if scored \
            else None
    if status not in PLAN_STATUSES:
        return f"status {status!r} with a plan"
    if "plan" not in row:
        return f"status {status!r} without a plan"
    if inst is None:
        return f"its instance {row.get('instance_hash')!r} is not stored, so it cannot be checked"
    try:
        plan = validate_plan(inst, row["plan"], source="<stored plan>")
    except InputError as exc:
        return f"its plan does not validate: {exc}"
    traj = simulate_plan(inst, plan)  # one simulation for the scores and the extra metrics
    fresh = {**scores_from_trajectory(inst, traj)[0].to_json(), **extra_metrics(inst, traj)}
    for f in CHECKED_FIELDS:
        if not _same(row.get(f), fresh[f]):
            return f"stored {f} = {row.get(f)!r}, its plan re-simulates to {fresh[f]!r}"
    return trace_problem(inst, row, plan, final_score=fresh["weighted_aoi"])


def read_checked_cell(out: Path, key: str, instances: dict[str, Instance]
                      ) -> tuple[dict[str, Any] | None, str | None]:
    """(cell, None) for a cell file that checks out, (None, why) for a stale one, (None, None)
    for a missing one."""
    p = cell_path(out, key)
    if not p.exists():
        return None, None
    row = read_cell(out, key)
    if row is None:
        return None, "unreadable JSON"
    why = cell_problem(row, instances.get(str(row.get("instance_hash", ""))), key)
    return (None, why) if why else (row, None)


def check_folder(out: Path) -> tuple[int, list[tuple[str, str]]]:
    """What `aoibench verify` checks: every cell file of a results folder, every row of its
    table against its cell, every stored bound (recomputed from its step count) and every
    cell's `best_bound` against its instance's stored bound. Returns (cells checked,
    [(file, problem)]); InputError when `out` is not a results folder. Writes nothing."""
    out = Path(out)
    if not (out / "cells").is_dir() or not (out / "instances").is_dir():
        raise InputError("not a results folder of `aoibench run` (no cells/ and instances/)",
                         source=str(out), field="RESULTS_DIR")
    instances = load_stored_instances(out)
    bad: list[tuple[str, str]] = []
    good: dict[str, dict[str, Any]] = {}
    files = sorted((out / "cells").glob("*.json"))
    for p in files:
        row, why = read_checked_cell(out, p.stem, instances)
        if why:
            bad.append((str(p.relative_to(out)), why))
        elif row is not None:
            good[p.stem] = row
    bad.extend(_check_table(out, good))
    bad.extend(_check_bounds(out, instances, good))
    return len(files), bad


def _check_bounds(out: Path, instances: dict[str, Instance], good: dict[str, dict[str, Any]]
                  ) -> list[tuple[str, str]]:
    """Each stored bound recomputes to its value (`harness.lowerbound.recompute`: the same
    subgradient steps, no clock), and each cell's `best_bound` is the stored bound of its
    instance under the budget it names."""
    from aoibench.harness.lowerbound import BoundBudget, read_bound, recompute, stored_bounds

    bad: list[tuple[str, str]] = []
    for p, b in stored_bounds(out):
        where = str(p.relative_to(out))
        if b is None:
            bad.append((where, "not a readable aoibench-bound/1 file"))
            continue
        inst = instances.get(b.instance_hash)
        if inst is None:
            bad.append((where, f"its instance {b.instance_hash!r} is not stored"))
            continue
        again = recompute(inst, b)
        if not _same(again, b.weighted_aoi):
            bad.append((where, f"stored bound {b.weighted_aoi!r}, recomputed with its "
                               f"{b.fleet_steps} steps: {again!r}"))
    for key, row in good.items():
        if row.get("best_bound") is None:
            continue
        where = f"cells/{key}.json"
        inst = instances.get(str(row.get("instance_hash")))
        try:
            budget = BoundBudget.from_json(row.get("bound_budget"))
        except (KeyError, TypeError, ValueError):
            bad.append((where, "best_bound without the budget it was computed with"))
            continue
        b = read_bound(out, inst, budget) if inst is not None else None
        if b is None:
            bad.append((where, f"no stored bound of its instance under {budget.tag}"))
        elif not _same(b.weighted_aoi, row["best_bound"]):
            bad.append((where, f"best_bound {row['best_bound']!r} is not its instance's "
                               f"stored bound {b.weighted_aoi!r}"))
    return bad


def _check_table(out: Path, good: dict[str, dict[str, Any]]) -> list[tuple[str, str]]:
    """Each row of results.csv must come from a cell that checks out, with the same score."""
    import pandas as pd

    table = out / "results.csv"
    if not table.is_file():
        return []
    bad = []
    for i, r in pd.read_csv(table, keep_default_na=False).iterrows():
        row = good.get(str(r.get("key", "")))
        where = f"results.csv row {i + 2}"
        if row is None:
            bad.append((where, f"cell {r.get('key')!r} is missing or stale"))
            continue
        stored = r.get("weighted_aoi")
        want = row.get("weighted_aoi")
        if (want is None) != (stored in ("", None)) or (want is not None
                                                         and not _same(stored, want)):
            bad.append((where, f"weighted_aoi {stored!r}, its cell says {want!r}"))
    return bad


def checked_table(out: Path, table: Any, instances: dict[str, Instance]
                  ) -> tuple[Any, dict[str, dict[str, Any]]]:
    """What a report may use of a stored table: the rows whose cell file checks out against
    its plan and whose scores are the cell's, with those cells by key. Every row left out is
    named on stderr (a tampered cell never reaches a report)."""
    import sys

    cells: dict[str, dict[str, Any]] = {}
    keep = []
    for i, r in table.reset_index(drop=True).iterrows():
        key = str(r.get("key", ""))
        row, why = read_checked_cell(out, key, instances)
        if row is None and why is None:
            why = "its cell file is missing"
        for f in ("weighted_aoi", "mean_aoi") if row is not None else ():
            a, b = row.get(f), r.get(f)
            if not ((a is None and (b is None or b != b)) or (a is not None and _same(a, b))):
                why = f"the table's {f} {b!r} is not its cell's {a!r}"
        if why is not None:
            print(f"warning: {r.get('instance')} / {r.get('solver')} / seed {r.get('seed')} "
                  f"(cell {key}) left out of the report: {why}", file=sys.stderr)
            continue
        cells[key] = row
        keep.append(i)
    kept = table.reset_index(drop=True).loc[keep].reset_index(drop=True)
    kept.attrs["stale"] = len(table) - len(keep)
    return kept, cells
