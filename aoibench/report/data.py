"""What a report is computed from: the tidy table, the cell files (traces, plans), the stored
instances, and per-instance reference values (lower bound, best plan found)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from aoibench.harness.store import checked_table, load_stored_instances
from aoibench.problem import InputError, Instance
from aoibench.solvers.base import NO_PLAN_STATUSES

#: The status of a cell whose solver does not apply to the instance (the last of
#: NO_PLAN_STATUSES; the others are failures).
NOT_APPLICABLE = NO_PLAN_STATUSES[-1]

#: Solvers drawn as reference lines: the paper's baseline in both readings.
RANDOM_WALKS = ("random-walk", "random-walk-uniform")


def solver_family(solver: str, families: dict[str, str] | None = None) -> str:
    """The report group of a solver id (`Solver.family`: drl, hybrid, baseline, classical, or
    "unset" for a solver that leaves it unset): the family its rows store (`families`, from
    the results' `family` column: no registry needed), else the registry's; a budget suffix
    (`dqn @ 5 s`) is ignored, and an id known to neither counts as "unknown", never as
    classical (a broken plugin never breaks a report, nor becomes the best classical
    planner)."""
    from aoibench.solvers.base import family_of_solver
    from aoibench.solvers.registry import get_solver

    name = solver.split(" @ ")[0]
    if families and families.get(name):
        return families[name]
    try:
        return family_of_solver(get_solver(name))
    except Exception:  # noqa: BLE001
        return "baseline" if name in RANDOM_WALKS else "unknown"


def is_drl(solver: str, families: dict[str, str] | None = None) -> bool:
    """Pure DRL (`family == "drl"`); hybrids with a planner in the loop are not."""
    return solver_family(solver, families) == "drl"


def stored_families(table: pd.DataFrame) -> dict[str, str]:
    """Per solver, the family its rows store (the first non-empty one); none for old tables."""
    if "family" not in table.columns:
        return {}
    fam = table[["solver", "family"]].astype(str)
    fam = fam[fam["family"].str.len() > 0]
    return dict(zip(fam["solver"], fam["family"], strict=True))
DQN = "dqn"


@dataclass(frozen=True, eq=False)
class Results:
    """One results folder, loaded."""

    root: Path
    table: pd.DataFrame  # the tidy table, plus `has_plan`
    cells: dict[str, dict[str, Any]]  # key -> cell file (traces, plan, meta)
    instances: dict[str, Instance]  # instance name -> Instance
    lower_bound: dict[str, float]  # instance name -> lower bound on mean_aoi (missing: absent)
    lower_bound_note: str  # why bounds are missing, when they are
    #: the latest run was made with `--bound off` (its run.json says so): no bound, no gap
    bound_off: bool = False
    #: cores of the machine that ran the latest run (run.json), for rows that lack their own
    cpu_count: int | None = None
    #: solver -> family (`solver_family`: stored in the rows, else the registry's)
    families: dict[str, str] | None = None
    #: instance -> how its bound fell short of its budget (`harness.cell.bound_note`), for
    #: the instances whose bound was cut
    bound_cut: dict[str, str] | None = None

    def family(self, solver: str) -> str:
        return solver_family(solver, self.families)

    def weighted_bound(self, instance: str) -> float:
        """The instance's lower bound on weighted AoI (NaN: none)."""
        lb = self.lower_bound.get(instance)
        inst = self.instances.get(instance)
        if lb is None or inst is None:
            return math.nan
        return lb * (float(sum(inst.weights)) or 1.0)

    @property
    def solvers(self) -> list[str]:
        """Solvers in a stable order: the random walks first, then as they appear."""
        seen = list(dict.fromkeys(self.table["solver"]))
        return [s for s in RANDOM_WALKS if s in seen] + [s for s in seen if s not in RANDOM_WALKS]

    def ok(self) -> pd.DataFrame:
        """Rows with a plan (and therefore a score)."""
        return self.table[self.table["has_plan"]]


def best_bounds(table: pd.DataFrame, instances: dict[str, Instance],
                computed: dict[str, float]) -> dict[str, float]:
    """Best lower bound on mean_aoi per instance: the larger of the computed one and every
    cell's `best_bound` (weighted_aoi scale, checked by the harness against the cell's plan)."""
    out = dict(computed)
    if "best_bound" not in table:
        return out
    cell = pd.to_numeric(table["best_bound"], errors="coerce")
    for name, value in cell.groupby(table["instance"]).max().items():
        if name in instances and pd.notna(value):
            mean = float(value) / (float(sum(instances[name].weights)) or 1.0)
            out[name] = max(out.get(name, -math.inf), mean)
    return out


def certified_gaps(res: Results) -> dict[str, float]:
    """Per instance: best plan found (mean_aoi) / best lower bound, >= 1 (1 proves the plan
    optimal); instances without a plan or a positive bound are absent."""
    best = res.ok().groupby("instance")["mean_aoi"].min().to_dict()
    return {name: float(best[name]) / lb for name, lb in res.lower_bound.items()
            if name in best and lb > 0}


def overloaded_cells(table: pd.DataFrame, cpu_count: int | None = None) -> pd.DataFrame:
    """The rows of cells that ran with the 1-minute load average above the core count of their
    machine, at their start or at their end (`load_start`, `load_end`, `cpu_count`; the
    latter from run.json, `cpu_count`, for rows without it): their wall-clock budget was shared
    with other work, so their wall-time-limited results may be worse than the budget says.
    Rows without a recorded load (older tables, `n/a` cells) are never flagged. The rows come
    with a `cores` column (the core count each was held to)."""
    if "load_start" not in table or "load_end" not in table:
        return table.iloc[0:0].assign(cores=pd.Series(dtype="float64"))
    cores = (pd.to_numeric(table["cpu_count"], errors="coerce") if "cpu_count" in table
             else pd.Series(math.nan, index=table.index)).astype("float64")
    if cpu_count:
        cores = cores.fillna(float(cpu_count))
    load = pd.concat([pd.to_numeric(table["load_start"], errors="coerce"),
                      pd.to_numeric(table["load_end"], errors="coerce")], axis=1).max(axis=1)
    hot = (load > cores).fillna(False).astype(bool)
    return table[hot].assign(cores=cores[hot])


def _run_info(root: Path) -> dict[str, Any]:
    """The results folder's run.json (what the latest run was asked for), {} when unreadable:
    a report never fails for it."""
    try:
        d = json.loads((root / "run.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return d if isinstance(d, dict) else {}


def _lower_bounds(root: Path, instances: dict[str, Instance]) -> tuple[dict[str, float], str]:
    """Lower bound on mean_aoi per instance: the one the run stored in RESULTS/bounds/ under the
    instance hash and its budget (`aoibench.harness.lowerbound`; the largest when several
    budgets were run). A report computes no bound and writes nothing in the results folder;
    the note names the budget, or says which instances have none."""
    from aoibench.harness.lowerbound import BOUND_VERSION, stored_bounds

    by_hash: dict[str, Any] = {}
    for _, b in stored_bounds(root):
        if b is None or b.version != BOUND_VERSION:
            continue
        if b.instance_hash not in by_hash or b.weighted_aoi > by_hash[b.instance_hash].weighted_aoi:
            by_hash[b.instance_hash] = b
    out: dict[str, float] = {}
    budgets: set[str] = set()
    missing = []
    for name, inst in instances.items():
        b = by_hash.get(inst.hash)
        if b is None:
            missing.append(name)
            continue
        out[name] = b.weighted_aoi / (float(sum(inst.weights)) or 1.0)
        budgets.add(b.budget.describe())
    notes = []
    if budgets:
        notes.append("the best of relaxation R and the fleet bound, computed by the run with a "
                     f"budget of {', '.join(sorted(budgets))} per instance")
    if missing:
        notes.append(f"no stored bound for {', '.join(missing[:3])}"
                     + (f" and {len(missing) - 3} more" if len(missing) > 3 else ""))
    return out, "; ".join(notes)


def load_results(root: Path) -> Results:
    """Load a results folder written by `aoibench run`; InputError when it is not one."""
    root = Path(root)
    table_path = root / "results.parquet"
    if not table_path.is_file():
        raise InputError("no results.parquet here; run `aoibench run` first", source=str(root))
    from aoibench.harness.table import normalise_columns

    table = normalise_columns(pd.read_parquet(table_path))  # `family` of old tables -> `set`
    by_hash = load_stored_instances(root)
    # Trust nothing stored: rows whose cell does not re-simulate to its scores are left out.
    table, cells = checked_table(root, table, by_hash)
    table["has_plan"] = table["mean_aoi"].notna()
    instances = {}
    for h in table["instance_hash"].unique():
        if h in by_hash:
            instances[by_hash[h].name] = by_hash[h]
    lb, note = _lower_bounds(root, instances)
    run = _run_info(root)
    bound_off = run.get("bound") == "off"
    best = best_bounds(table, instances, lb)
    if bound_off and not best:
        note = ("none: the run was made with `--bound off`, so no lower bound was computed and "
                "no certified gap either")
    cores = run.get("cpu_count")
    return Results(root, table, cells, instances, best, note, bound_off=bound_off,
                   cpu_count=int(cores) if isinstance(cores, int) else None,
                   families=_families_warned(table), bound_cut=_cut_bounds(root, table,
                                                                           instances))


def _families_warned(table: pd.DataFrame) -> dict[str, str]:
    """Each solver's family: stored in its rows, else the registry's. A solver known to
    neither is warned about on stderr (grouped as "unknown", so not in DRL against classical),
    never dropped silently."""
    import sys

    stored = stored_families(table)
    out = {}
    for solver in dict.fromkeys(table["solver"].astype(str)):
        out[solver] = solver_family(solver, stored)
        if out[solver] == "unknown":
            print(f"warning: solver {solver!r}: its rows store no family and it cannot be "
                  "loaded (give its --solver-file, or install it): reported as \"unknown\", "
                  "so it takes no part in DRL against classical", file=sys.stderr)
    return out


def _cut_bounds(root: Path, table: pd.DataFrame, instances: dict[str, Instance]
                ) -> dict[str, str]:
    """Per instance, the note of a bound that fell short of its budget: from the rows'
    `bound_note`, else from the stored bound files (results of before the rows held it)."""
    from aoibench.harness.cell import bound_note
    from aoibench.harness.lowerbound import stored_bounds

    out: dict[str, str] = {}
    if "bound_note" in table.columns:
        for name, note in zip(table["instance"], table["bound_note"].fillna(""), strict=True):
            if note and name not in out:
                out[str(name)] = str(note)
    by_hash = {inst.hash: name for name, inst in instances.items()}
    for _, b in stored_bounds(root):
        name = by_hash.get(b.instance_hash) if b is not None else None
        if name is not None and name not in out and bound_note(b):
            out[name] = bound_note(b)
    return out


def status_summary(statuses: pd.Series) -> str:
    counts = statuses.value_counts()
    return ", ".join(f"{s}×{n}" if n > 1 else s for s, n in counts.items())


def comparison(res: Results) -> pd.DataFrame:
    """One row per (instance, solver): weighted_aoi mean and std over seeds (the report's one
    metric; mean_aoi too, for the paper's figures), mean_final_energy,
    wall time, statuses, ratio to the lower bound and to the best plan found, gap."""
    rows = []
    best = res.ok().groupby("instance")["weighted_aoi"].min().to_dict()
    gaps = certified_gaps(res)
    for (inst, solver), g in res.table.groupby(["instance", "solver"], sort=False):
        ok = g[g["has_plan"]]
        m = ok["weighted_aoi"].mean() if len(ok) else math.nan
        lb = res.weighted_bound(inst)
        rows.append({
            "instance": inst, "solver": solver, "set": g["set"].iloc[0],
            "family": res.family(solver), "seeds": len(g),
            "weighted_aoi": m,
            "weighted_aoi_std": ok["weighted_aoi"].std(ddof=0) if len(ok) > 1 else 0.0
            if len(ok) else math.nan,
            "mean_aoi": ok["mean_aoi"].mean() if len(ok) else math.nan,
            "mean_final_energy": ok["mean_final_energy"].mean() if len(ok) else math.nan,
            "wall_s": g["wall_s"].mean(),
            "time_limit_s": g["time_limit_s"].iloc[0],
            "status": status_summary(g["status"]),
            "na_cells": int((g["status"] == NOT_APPLICABLE).sum()),
            "lower_bound": lb,
            "ratio_lb": m / lb if lb and not math.isnan(lb) and lb > 0 else math.nan,
            "ratio_best": m / best[inst] if inst in best and best[inst] > 0 else math.nan,
            "certified_gap": gaps.get(inst, math.nan),  # best plan / best bound, per instance
            "gap": ok["gap"].mean() if "gap" in ok and ok["gap"].notna().any() else math.nan,
            "message": "; ".join(sorted(set(g.loc[~g["has_plan"], "message"].astype(str))))[:200],
        })
    return pd.DataFrame(rows)


def applies(comp: pd.DataFrame) -> pd.Series:
    """Per (instance, solver) row of `comparison`: whether the solver applies there, i.e. not
    every one of its cells on the instance is `n/a`."""
    na = comp["na_cells"] if "na_cells" in comp else pd.Series(0, index=comp.index)
    return na < comp["seeds"]


#: The one ranking rule of the report: the overall ranking, the ranking per time limit and the
#: performance profile all follow it (`rank_instances`), and the report prints it.
RANKING_RULE = (
    "A solver is ranked on each instance where it applies (not every one of its cells there "
    "is `n/a`). Rank 1 = the lowest weighted AoI (mean over its seeds with a plan). A solver that "
    "applies but has no plan on the instance (error, overtime, killed) ranks last there, "
    "tied "
    "with any other such solver (its rank is 1 + the number of solvers with a plan); a "
    "`timeout` cell has a plan (the one its own limit stopped it at) and is ranked by it; a "
    "solver that does not apply is not ranked there. Mean rank = over the instances where "
    "it is ranked (*ranked on*), *no plan* = how many of those it failed; wins = instances "
    "where it ranks first with a plan (ties count for each).")


def rank_instances(scores: pd.DataFrame) -> pd.DataFrame:
    """`RANKING_RULE` on one row per (instance, solver): columns instance, solver, mean_aoi
    (NaN where it has no plan) and applies. One row per (instance, solver) that applies, with
    its rank there, win (rank 1 with a plan) and failed (no plan)."""
    cols = ["instance", "solver", "rank", "win", "failed"]
    ranks = []
    # weighted AoI, the report's metric (on one instance the same order as mean_aoi)
    col = "weighted_aoi" if "weighted_aoi" in scores.columns else "mean_aoi"
    for inst, g in scores[scores["applies"].astype(bool)].groupby("instance", sort=False):
        # A failure is scored +inf, so it ranks after every plan and ties with the others.
        r = g[col].astype(float).fillna(np.inf).rank(method="min")
        ranks.append(pd.DataFrame({"instance": inst, "solver": g["solver"], "rank": r,
                                   "win": (r == 1) & g[col].notna(),
                                   "failed": g[col].isna()}))
    return pd.concat(ranks, ignore_index=True) if ranks else pd.DataFrame(columns=cols)


def ranking(comp: pd.DataFrame) -> pd.DataFrame:
    """`RANKING_RULE` over every instance of the comparison.

    Columns: solver, mean_rank (NaN where it applies nowhere), wins, instances (where it
    applies), failed (of those, without a plan), na_cells (cells `n/a`), applies (anywhere),
    reason (the `n/a` message of a solver that applies nowhere, else ""). Ranked solvers come
    first by mean rank; those that apply nowhere last, in their order of appearance.
    """
    cols = ["solver", "mean_rank", "wins", "instances", "failed", "na_cells", "applies",
            "reason"]
    if comp.empty:
        return pd.DataFrame(columns=cols)
    comp = comp.assign(applies=applies(comp),
                       na_cells=comp.get("na_cells", pd.Series(0, index=comp.index)))
    allr = rank_instances(comp)
    rows = []
    for solver, g in comp.groupby("solver", sort=False):
        mine = allr[allr["solver"] == solver]
        where = g["applies"].any()
        reason = "" if where else next((m for m in g["message"] if m), NOT_APPLICABLE)
        rows.append({
            "solver": solver, "mean_rank": mine["rank"].mean() if len(mine) else math.nan,
            "wins": int(mine["win"].sum()), "instances": int(len(mine)),
            "failed": int(mine["failed"].sum()), "na_cells": int(g["na_cells"].sum()),
            "applies": bool(where), "reason": reason,
        })
    out = pd.DataFrame(rows, columns=cols)
    out["_order"] = range(len(out))
    out = out.sort_values(["applies", "mean_rank", "wins", "_order"],
                          ascending=[False, True, False, True], na_position="last")
    return out.drop(columns="_order").reset_index(drop=True)


def traces(res: Results, names: list[str], field: str) -> dict[str, np.ndarray]:
    """Per solver, the mean over seeds and over the given instances of a per-slot trace
    (`aoi_trace` or `energy_trace`); instances of different horizons are cut to the shortest."""
    out: dict[str, list[np.ndarray]] = {}
    ok = res.ok()
    for _, row in ok[ok["instance"].isin(names)].iterrows():
        cell = res.cells.get(row["key"])
        if cell and field in cell:
            out.setdefault(row["solver"], []).append(np.asarray(cell[field], dtype=float))
    result = {}
    for s, arrs in out.items():
        t = min(len(a) for a in arrs)
        result[s] = np.mean([a[:t] for a in arrs], axis=0)
    return result


def plan_of(res: Results, instance: str, solver: str) -> dict[str, Any] | None:
    """The stored plan of the lowest seed of (instance, solver) that has one."""
    ok = res.ok()
    g = ok[(ok["instance"] == instance) & (ok["solver"] == solver)].sort_values("seed")
    for key in g["key"]:
        cell = res.cells.get(key)
        if cell and "plan" in cell:
            return cell["plan"]
    return None


def write_json(path: Path, obj: Any) -> None:
    path.write_text(json.dumps(obj, indent=1, default=str) + "\n", encoding="utf-8")
