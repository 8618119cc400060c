"""The tidy table `OUT/results.parquet` / `OUT/results.csv`, rebuilt from the cell files of the
latest run (one row per cell, in the run's order)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from aoibench.fileio import atomic_write_text, atomic_write_with
from aoibench.harness.store import read_checked_cell
from aoibench.problem import Instance

#: Columns of the tidy table, in order (the docs/problem.md scores, the extra metrics, the budget).
TABLE_COLUMNS = [
    "instance", "solver", "seed", "status", "weighted_aoi", "mean_aoi", "mean_final_energy",
    "wall_s", "time_limit_s", "instance_hash", "peak_aoi", "never_delivered", "stale_share",
    "stale_threshold", "overrides", "out_of_coverage", "clipped", "objective", "bound", "gap",
    "message", "n_uav", "n_devices", "directions", "grid", "horizon", "set", "family", "key",
    "version", "best_bound", "certified_gap", "bound_budget", "bound_method", "bound_cut",
    "bound_note", "peak_rss_mib", "warmup_s", "load_start", "load_end", "cpu_count",
]
#: Columns measured rather than computed: they differ between two runs of the same cells (so
#: tests comparing tables, e.g. of two executors, leave them out).
MEASURED_COLUMNS = ("wall_s", "peak_rss_mib", "warmup_s", "load_start", "load_end")


def table_row(row: dict[str, Any], inst: Instance | None) -> dict[str, Any]:
    """One tidy-table row from a cell file (one of before the `set` rename read as renamed)."""
    from aoibench.harness.row import renamed_set

    row = renamed_set(row)
    meta = row.get("meta") or {}
    out = {c: row.get(c) for c in TABLE_COLUMNS}
    for k in ("objective", "bound", "gap"):
        out[k] = meta.get(k)
    # best_bound: the instance's best lower bound (cell.check_bound); certified_gap = the
    # plan's weighted_aoi / that bound (>= 1; 1 proves the plan optimal)
    out["best_bound"], out["certified_gap"] = row.get("best_bound"), row.get("certified_gap")
    # the budget the bound was computed with (`harness.lowerbound.BoundBudget.tag`)
    budget = row.get("bound_budget")
    out["bound_budget"] = (f"{float(budget['seconds']):g}s-{int(budget['iters'])}it"
                           if isinstance(budget, dict) else "")
    if not out.get("family"):  # a cell of before the family was stored: the registry's
        out["family"] = registry_family(str(row.get("solver", "")))
    if inst is not None:
        out.update(n_uav=inst.n_uav, n_devices=inst.n_devices, directions=inst.directions,
                   grid=inst.n, horizon=inst.horizon)
    return out


def registry_family(solver: str) -> str:
    """The family the registry declares for `solver`, "" when it cannot load it."""
    from aoibench.solvers.base import family_of_solver
    from aoibench.solvers.registry import get_solver

    try:
        return family_of_solver(get_solver(solver))
    except Exception:  # noqa: BLE001 - a broken plugin leaves the family unknown, never fatal
        return ""


def normalise_columns(df):
    """A table of before the rename: its `family` column held the instance set, so it becomes
    `set`, and `family` (the solver's) is taken from the registry ("" where unknown)."""
    if "set" in df.columns or "family" not in df.columns:
        return df
    df = df.rename(columns={"family": "set"})
    df["family"] = [registry_family(str(s)) for s in df["solver"]]
    return df


def build_table(out: Path, keys: list[str], instances: dict[str, Instance],
                checked: dict[str, tuple[dict[str, Any] | None, str | None]] | None = None):
    """Rebuild results.parquet and results.csv from the cell files of `keys` (in that order).
    `checked`: (cell, problem) of cells the caller has just checked against their plans'
    re-simulation (`store.cell_problem`), taken as they are; every other cell file is read
    back and checked here."""
    import pandas as pd

    rows = []
    stale: list[tuple[str, str]] = []
    checked = checked or {}
    for key in keys:
        # a tampered cell never gets in
        row, why = checked[key] if key in checked else read_checked_cell(out, key, instances)
        if why is not None:
            stale.append((key, why))
        elif row is not None:
            rows.append(table_row(row, instances.get(row.get("instance_hash", ""))))
    for key, why in stale:
        print(f"warning: cell {key} left out of the table: {why}", file=sys.stderr)
    df = pd.DataFrame(rows, columns=TABLE_COLUMNS)
    for col in ("objective", "bound", "gap", "weighted_aoi", "mean_aoi", "mean_final_energy",
                "stale_share", "stale_threshold", "wall_s", "time_limit_s", "best_bound",
                "certified_gap", "peak_rss_mib", "warmup_s", "load_start", "load_end"):
        df[col] = pd.to_numeric(df[col], errors="coerce").astype("float64")
    for col in ("message", "status", "instance", "solver", "set", "family", "key", "version",
                "bound_budget", "bound_method", "bound_note"):
        df[col] = df[col].fillna("").astype(str)
    df["bound_cut"] = df["bound_cut"].astype("boolean")
    for col in ("peak_aoi", "never_delivered", "overrides", "out_of_coverage", "clipped",
                "cpu_count"):
        df[col] = pd.to_numeric(df[col], errors="coerce").astype("Int64")
    # Gaps to the reference library's best-known plan and bound, where the instance is in it
    # (only the matching entries are loaded and re-simulated).
    from aoibench.library.tables import add_gaps

    df = add_gaps(df)
    atomic_write_with(out / "results.parquet", lambda tmp: df.to_parquet(tmp, index=False))
    atomic_write_text(out / "results.csv", df.to_csv(index=False))
    df.attrs["stale"] = stale
    return df
