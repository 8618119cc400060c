"""What the library shows: set summaries, exports, gaps of result rows, and the leaderboard.

Gaps are written the way the field writes them (POMO, rl4co, CVRPLIB tables): in percent,
`gap_best_pct` = 100 (weighted AoI ÷ best-known − 1) and `gap_bound_pct` = 100 (weighted AoI ÷
certified bound − 1). A negative gap to the best-known means the run beat the library: run
`aoibench library improve` to record it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from aoibench.fileio import atomic_write_text
from aoibench.library.store import (
    LibraryError,
    LibrarySet,
    library_dir,
    load_set,
    parse_set,
    read_set_file,
    set_names,
    set_path,
)
from aoibench.safepath import safe_join

CSV_COLUMNS = ["instance", "file", "plan", "best_known", "bound", "bound_method",
               "proven_optimal", "solver", "budget_s"]


def set_summary(s: LibrarySet) -> dict[str, Any]:
    """Counts, mean certified gap (best-known ÷ bound − 1, %) and proven share of a set."""
    gaps = [e.certified_gap for e in s.entries if not math.isnan(e.certified_gap)]
    n = len(s.entries)
    return {
        "set": s.name, "instances": n,
        "with_best_known": sum(e.best is not None for e in s.entries),
        "with_bound": sum(e.bound is not None for e in s.entries),
        "proven_optimal": sum(e.proven_optimal for e in s.entries),
        "proven_share": (sum(e.proven_optimal for e in s.entries) / n) if n else math.nan,
        "mean_certified_gap_pct": 100 * float(np.mean(gaps)) if gaps else math.nan,
        "median_certified_gap_pct": 100 * float(np.median(gaps)) if gaps else math.nan,
        "max_certified_gap_pct": 100 * float(np.max(gaps)) if gaps else math.nan,
        "description": s.description,
    }


def export_set(s: LibrarySet, out: Path) -> Path:
    """Each instance as `OUT/instances/<name>.yaml`, each best-known plan as
    `OUT/plans/<name>.json` (an `aoibench-plan/1` file `aoibench evaluate` reads), and
    `OUT/library.csv` (CSV_COLUMNS; paths relative to OUT). Returns the CSV's path."""
    from aoibench.library.improve import write_sources
    from aoibench.problem.plan import make_plan, write_plan

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise LibraryError("exists and is not a folder", source=str(out), field="--out")
    files = write_sources(s, out / "instances")
    rows = []
    for e, f in zip(s.entries, files, strict=True):
        plan_rel = ""
        if e.best is not None:
            p = safe_join(out / "plans", f"{e.name}.json")
            p.parent.mkdir(parents=True, exist_ok=True)
            write_plan(p, make_plan(e.instance, e.best.solver, e.best.moves, e.best.schedule))
            plan_rel = str(p.relative_to(out))
        rows.append({
            "instance": e.name, "file": str(f.relative_to(out)), "plan": plan_rel,
            "best_known": e.best.weighted_aoi if e.best else math.nan,
            "bound": e.bound.weighted_aoi if e.bound else math.nan,
            "bound_method": e.bound.method if e.bound else "",
            "proven_optimal": e.proven_optimal,
            "solver": e.best.solver if e.best else "",
            "budget_s": e.best.budget_s if e.best else math.nan,
        })
    csv = out / "library.csv"
    atomic_write_text(csv, pd.DataFrame(rows, columns=CSV_COLUMNS).to_csv(index=False))
    return csv


def entries_by_hash(hashes: set[str], directory: str | Path | None = None
                    ) -> dict[str, tuple[str, Any]]:
    """(set name, checked entry) of every library instance whose hash is in `hashes`: only
    the matching entries are parsed and re-simulated, so a run of a few instances pays for
    those only. An unreadable or failing set is skipped here (`aoibench library` names it)."""
    found: dict[str, tuple[str, Any]] = {}
    for name in set_names(directory):
        try:
            data = read_set_file(set_path(name, directory))
        except LibraryError:
            continue
        mine = [d for d in data["entries"] if isinstance(d, dict) and d.get("hash") in hashes]
        if not mine:
            continue
        try:
            part = parse_set({**data, "entries": mine}, name, name)
        except LibraryError:
            continue
        for e in part.entries:
            found.setdefault(e.hash, (name, e))
    return found


def add_gaps(table: pd.DataFrame, directory: str | Path | None = None) -> pd.DataFrame:
    """`table` (one row per cell, `instance_hash` and `weighted_aoi`) with `library_set`,
    `best_known`, `gap_best_pct` and `gap_bound_pct` where the instance is in the library."""
    table = table.copy()
    hashes = set(table["instance_hash"].astype(str)) if len(table) else set()
    found = entries_by_hash(hashes, directory) if hashes else {}
    sets, best, gb, gl = [], [], [], []
    for h, w in zip(table.get("instance_hash", []), table.get("weighted_aoi", []), strict=True):
        name, e = found.get(str(h), ("", None))
        b = e.best.weighted_aoi if e is not None and e.best is not None else math.nan
        lb = e.bound.weighted_aoi if e is not None and e.bound is not None else math.nan
        w = float(w) if w is not None and not pd.isna(w) else math.nan
        sets.append(name)
        best.append(b)
        gb.append(100 * (w / b - 1) if b > 0 else math.nan)
        gl.append(100 * (w / lb - 1) if lb > 0 else math.nan)
    return table.assign(library_set=sets, best_known=best, gap_best_pct=gb, gap_bound_pct=gl)


def iqm_over_instances(values: np.ndarray, *, reps: int = 2000, seed: int = 0
                       ) -> tuple[float, float, float]:
    """Interquartile mean of per-instance gaps with a 95% percentile bootstrap interval over
    instances (the instances are the sample: a set is drawn from a distribution). Seeded."""
    from scipy.stats import trim_mean

    values = np.asarray(values, dtype=float)
    point = float(trim_mean(values, 0.25))
    if len(values) < 2:
        return point, point, point
    rng = np.random.default_rng(seed)
    boot = trim_mean(values[rng.integers(0, len(values), size=(reps, len(values)))], 0.25,
                     axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return point, float(lo), float(hi)


def leaderboard(table: pd.DataFrame, s: LibrarySet, *, reps: int = 2000) -> pd.DataFrame:
    """One row per (time limit, solver) over the cells of `table` on instances of `s`: the
    instances covered, cells, cells without a plan, mean and IQM gap to the best-known (%)
    with its 95% bootstrap interval over instances (`iqm_over_instances`),
    mean gap to the bound (%), mean rank and wins by the reports' ranking rule
    (`report.data.RANKING_RULE`, per time limit), and mean wall seconds. Sorted per time limit
    by that rule (mean rank, then wins)."""
    from aoibench.report.data import rank_instances

    by_hash = s.by_hash()
    t = table[table["instance_hash"].astype(str).isin(by_hash)].copy()
    if t.empty:
        raise LibraryError(f"no cell of these results is on an instance of set {s.name!r}",
                           field="--library")
    best = {h: e.best.weighted_aoi for h, e in by_hash.items() if e.best is not None}
    bound = {h: e.bound.weighted_aoi for h, e in by_hash.items() if e.bound is not None}
    w = t["weighted_aoi"].astype(float)
    t["gap_best"] = 100 * (w / t["instance_hash"].map(best) - 1)
    t["gap_bound"] = 100 * (w / t["instance_hash"].map(bound) - 1)
    t["budget"] = t["time_limit_s"].astype(float).fillna(math.inf)
    rows = []
    for budget, g in t.groupby("budget", sort=True):
        na = g["status"] == "n/a"
        per = (g.assign(m=g["weighted_aoi"].astype(float))
               .groupby(["instance", "solver"], sort=False)
               .agg(mean_aoi=("m", "mean"), na=("status", lambda s_: (s_ == "n/a").all()))
               .reset_index())
        per["applies"] = ~per["na"]
        ranks = rank_instances(per)
        for solver, gs in g[~na].groupby("solver", sort=False):
            ok = gs[gs["weighted_aoi"].notna()]
            per_inst = ok.groupby("instance")["gap_best"].mean().dropna().to_numpy(float)
            est = iqm_over_instances(per_inst, reps=reps) if len(per_inst) else None
            mine = ranks[ranks["solver"] == solver]
            rows.append({
                "time_limit_s": None if budget == math.inf else budget, "solver": solver,
                "instances": int(gs["instance"].nunique()), "cells": int(len(gs)),
                "no_plan": int(gs["weighted_aoi"].isna().sum()),
                "mean_gap_best_pct": float(ok["gap_best"].mean()) if len(ok) else math.nan,
                "iqm_gap_best_pct": est[0] if est else math.nan,
                "iqm_lo": est[1] if est else math.nan, "iqm_hi": est[2] if est else math.nan,
                "mean_gap_bound_pct": float(ok["gap_bound"].mean()) if len(ok) else math.nan,
                "mean_rank": float(mine["rank"].mean()) if len(mine) else math.nan,
                "wins": int(mine["win"].sum()),
                "mean_wall_s": float(gs["wall_s"].mean()),
            })
    out = pd.DataFrame(rows)
    out["_b"] = out["time_limit_s"].fillna(math.inf)
    out = out.sort_values(["_b", "mean_rank", "wins"], ascending=[True, True, False])
    return out.drop(columns="_b").reset_index(drop=True)


def leaderboard_markdown(lb: pd.DataFrame, set_name: str) -> str:
    """One table per time limit (what `aoibench leaderboard` prints)."""
    from aoibench.report.data import RANKING_RULE

    parts = [f"# Leaderboard: library set `{set_name}`", "",
             "Gap = 100 (weighted AoI ÷ reference − 1), reference = the set's best-known plan "
             "(*gap best*) or its certified lower bound (*gap bound*); IQM of the per-instance "
             "gaps with its 95% bootstrap interval over instances. Ranking: " + RANKING_RULE, ""]
    for budget, g in lb.groupby(lb["time_limit_s"].fillna(math.inf), sort=True):
        parts += [f"## {'no limit' if budget == math.inf else f'{budget:g} s'} per cell", ""]
        view = pd.DataFrame({
            "solver": g["solver"], "mean rank": g["mean_rank"].round(2), "wins": g["wins"],
            "instances": g["instances"], "no plan": g["no_plan"],
            "mean gap best %": g["mean_gap_best_pct"].round(2),
            "IQM gap best % [95% CI]": [
                f"{p:.2f} [{lo:.2f}, {hi:.2f}]" if not math.isnan(p) else "–"
                for p, lo, hi in zip(g["iqm_gap_best_pct"], g["iqm_lo"], g["iqm_hi"],
                                     strict=True)],
            "mean gap bound %": g["mean_gap_bound_pct"].round(2),
            "mean s": g["mean_wall_s"].round(2),
        })
        parts += [view.to_markdown(index=False), ""]
    return "\n".join(parts)


def summaries(directory: str | Path | None = None) -> list[dict[str, Any]]:
    """`set_summary` of every set (each one loaded and checked)."""
    return [set_summary(load_set(n, directory)) for n in set_names(directory)]


def summary_json(directory: str | Path | None = None) -> str:
    return json.dumps({"library": str(library_dir(directory)), "sets": summaries(directory)},
                      indent=1)


def gap_summary(table: pd.DataFrame) -> pd.DataFrame:
    """Per (time limit, solver), over its rows on library instances (`add_gaps` columns): the
    instances, mean and max gap to the best-known (%), the share within 1 % of it, and the mean
    gap to the certified bound (%). Empty when no row is on a library instance."""
    cols = ["time_limit_s", "solver", "instances", "mean_gap_best_pct", "max_gap_best_pct",
            "within_1pct", "mean_gap_bound_pct"]
    if "gap_best_pct" not in table or not table["gap_best_pct"].notna().any():
        return pd.DataFrame(columns=cols)
    t = table[table["gap_best_pct"].notna()]
    rows = []
    for (budget, solver), g in t.groupby([t["time_limit_s"].fillna(math.inf), "solver"],
                                         sort=True):
        per = g.groupby("instance")[["gap_best_pct", "gap_bound_pct"]].mean()
        rows.append({"time_limit_s": None if budget == math.inf else budget, "solver": solver,
                     "instances": len(per),
                     "mean_gap_best_pct": float(per["gap_best_pct"].mean()),
                     "max_gap_best_pct": float(per["gap_best_pct"].max()),
                     "within_1pct": float((per["gap_best_pct"] <= 1.0).mean()),
                     "mean_gap_bound_pct": float(per["gap_bound_pct"].mean())})
    out = pd.DataFrame(rows, columns=cols)
    return out.sort_values(["time_limit_s", "mean_gap_best_pct"]).reset_index(drop=True)
