"""Build the report of a results folder: `report.md` (figures as PNG files beside it),
`report.html` (self-contained: figures embedded as base64) and `report.pdf` (a typeset
document), all rendered from one list of blocks so the three say the same thing.

The report is `SECTIONS`: functions of a `ReportContext` that each return their blocks
(`Heading`, `Para`, `TableBlock`, `FigureBlock` of `aoibench.report.render`). Adding a section
is writing one such function and adding it to the list.
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from aoibench import __version__
from aoibench.fileio import atomic_write_bytes, atomic_write_text, atomic_write_with
from aoibench.problem import InputError
from aoibench.report import figures as F
from aoibench.report.data import (
    RANKING_RULE,
    Results,
    certified_gaps,
    comparison,
    load_results,
    overloaded_cells,
    ranking,
)
from aoibench.report.render import (
    Block,
    FigureBlock,
    Heading,
    Para,
    TableBlock,
    render_html,
    render_markdown,
    render_pdf,
)
from aoibench.report.verdict import check_claims, verdict_lines
from aoibench.safepath import safe_join
from aoibench.solvers.base import NO_PLAN_STATUSES

__all__ = ["SECTIONS", "Block", "FigureBlock", "Heading", "Para", "ReportContext", "TableBlock",
           "build_blocks", "make_report"]


@dataclass(frozen=True, eq=False)
class ReportContext:
    """What every section reads: the results, the per-(instance, solver) comparison and the
    ranking, computed once."""

    res: Results
    comp: pd.DataFrame
    rank: pd.DataFrame
    maps: list[str] | None = None


def _fmt(x: object, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if isinstance(x, float):
        return f"{x:.{digits}g}" if abs(x) >= 1e4 else f"{x:.{digits}f}"
    return str(x)


def _comparison_table(comp: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for _, r in comp.iterrows():
        aoi = ("—" if math.isnan(r["weighted_aoi"]) else
               f"{r['weighted_aoi']:.2f} ± {r['weighted_aoi_std']:.2f}")
        rows.append({
            "instance": r["instance"], "solver": r["solver"], "seeds": str(r["seeds"]),
            "weighted AoI (± std)": aoi, "final energy": _fmt(r["mean_final_energy"], 1),
            "wall s": _fmt(r["wall_s"], 2), "limit s": _fmt(r["time_limit_s"], 0),
            "status": r["status"], "÷ bound": _fmt(r["ratio_lb"], 3),
            "÷ best": _fmt(r["ratio_best"], 3), "gap": _fmt(r["gap"], 3),
        })
    return pd.DataFrame(rows)


def _split_bullets(lines: list[str]) -> list[list[str]]:
    head = [x for x in lines if not x.startswith("- ")]
    bullets = [x for x in lines if x.startswith("- ")]
    return [part for part in (head, bullets) if part]


def title_section(ctx: ReportContext) -> list[Block]:
    return [Heading("aoibench report", 1)]


def summary_section(ctx: ReportContext) -> list[Block]:
    res, t = ctx.res, ctx.res.table
    counts = t["status"].value_counts().to_dict()
    limits = sorted({_fmt(x, 0) for x in t["time_limit_s"]})
    return [
        Heading("Results"),
        Para(f"Results `{res.root}`: {t['instance'].nunique()} instances, "
             f"{t['solver'].nunique()} solvers, {len(t)} cells "
             f"({', '.join(f'{k}: {v}' for k, v in sorted(counts.items()))}); "
             f"time limit per cell {', '.join(limits)} s; aoibench {__version__}. "
             "Every score is the harness's re-simulation of the solver's plan."),
        Para(timing_contract_text(t)),
        *load_note(res),
    ]


#: What a cell's clock counts, stated in every report (docs/harness.md, "The timing contract").
TIMING_CONTRACT = (
    "Timing contract: a cell's clock (its wall time, and the budget its solver holds to) runs "
    "from the call of the solver's `solve()` on a warm worker to its return. Each solver's "
    "instance-independent warm-up (importing torch, OR-Tools or Pyomo, loading a shipped "
    "checkpoint, a first optimizer step) ran once per worker before any clock and is charged "
    "to no cell; everything that sees the instance is charged.")


def timing_contract_text(t: pd.DataFrame) -> str:
    """The contract, with each solver's warm-up seconds (the largest over its workers) where
    they were measurable."""
    if "warmup_s" not in t.columns:
        return TIMING_CONTRACT + " (These results predate the contract's warm-up record.)"
    warm = pd.to_numeric(t["warmup_s"], errors="coerce").groupby(t["solver"]).max().dropna()
    warm = warm[warm >= 0.01].sort_values(ascending=False)
    if not len(warm):
        return TIMING_CONTRACT + " No solver here needed a warm-up of 0.01 s or more."
    return TIMING_CONTRACT + " Warm-up per worker: " + ", ".join(
        f"{s} {v:.2f} s" for s, v in warm.items()) + "."


#: Most cells a load note names (the rest are counted).
LOAD_NOTE_MAX = 10


def load_note(res: Results) -> list[Block]:
    """A short note naming the cells that ran with the machine's load above its cores (at the
    cell's start or end): their wall-clock budget was shared, so a budget-limited solver got
    less CPU than its budget says. Nothing when every cell ran within the cores."""
    hot = overloaded_cells(res.table, res.cpu_count)
    if not len(hot):
        return []
    cores = "/".join(str(int(c)) for c in sorted(set(hot["cores"])))
    names = [f"{r['instance']} / {r['solver']} / seed {r['seed']} (load "
             f"{_fmt(float(r['load_start']), 2)} → {_fmt(float(r['load_end']), 2)})"
             for _, r in hot.head(LOAD_NOTE_MAX).iterrows()]
    more = f" and {len(hot) - LOAD_NOTE_MAX} more" if len(hot) > LOAD_NOTE_MAX else ""
    return [Para(f"**Load:** {len(hot)} of {len(res.table)} cells ran with the machine's "
                 f"1-minute load average above the {cores} cores at their start or end: their "
                 f"wall-clock budgets were shared with other work ({'; '.join(names)}{more}). "
                 "Rerun them on a quieter machine (or with fewer --jobs) for budget-faithful "
                 "numbers.")]


def certified_gap_section(ctx: ReportContext) -> list[Block]:
    """Per instance: the best plan found against the best lower bound (the one the run stored,
    its budget named)."""
    gaps = certified_gaps(ctx.res)
    if not gaps:
        if ctx.res.lower_bound:  # bounds, but no plan to hold against them
            return []
        why = ("the run was made with `--bound off`: no lower bound was computed and no plan "
               "was checked against one" if ctx.res.bound_off else
               "no lower bound is stored in the results folder"
               + (f" ({ctx.res.lower_bound_note})" if ctx.res.lower_bound_note else ""))
        return [Heading("Certified gaps"),
                Para(f"No certified gap was computed: {why}. The comparison's ÷ bound column "
                     "is empty for that reason, not because a bound failed.")]
    ok = ctx.res.ok()
    best = ok.loc[ok.groupby("instance")["weighted_aoi"].idxmin()].set_index("instance")
    names = [n for n in ctx.res.table["instance"].drop_duplicates() if n in gaps]
    cut = ctx.res.bound_cut or {}
    table = pd.DataFrame({
        "instance": names,
        "best plan (solver)": [f"{best.loc[n, 'weighted_aoi']:.2f} ({best.loc[n, 'solver']})"
                               for n in names],
        "best bound": [f"{ctx.res.weighted_bound(n):.2f}" for n in names],
        "certified gap": [f"{gaps[n]:.3f}" + (" (cut)" if n in cut else "") for n in names],
    })
    worst = max(gaps.values())
    note = ctx.res.lower_bound_note
    blocks: list[Block] = [
        Heading("Certified gaps"),
        Para("Best plan found (weighted AoI) ÷ the best proven lower bound of the instance: "
             "the optimum lies between the two, so a gap of g means no solver can beat the best "
             f"plan by more than a factor g. Worst here: {worst:.3f}."
             + (f" Lower bound: {note}." if note else "")),
        TableBlock(table)]
    if cut:
        blocks.append(cut_bounds_para(cut))
    return blocks


def cut_bounds_para(cut: dict[str, str]) -> Para:
    """The instances whose bound fell short of its budget, each with how (a gap over such a
    bound overstates the distance to the optimum)."""
    return Para(f"**Bounds cut before their budget** ({len(cut)}): "
                + "; ".join(f"{n}: {why}" for n, why in cut.items())
                + ". A gap over such a bound is looser than the budget gives (rerun with fewer "
                "--jobs or a quieter machine, or `aoibench bound` on the instance).")


def verdict_section(ctx: ReportContext) -> list[Block]:
    """The verdict on the paper's claims; nothing when the results hold no paper-setting
    instance (a report says what its run holds, not what it lacks)."""
    if not F.select(ctx.res, lambda i: True):
        return []
    lines = verdict_lines(check_claims(ctx.res), ctx.res)
    return [Heading("Verdict on the paper's headline claims"),
            *[Para("\n".join(part)) for part in _split_bullets(lines)]]


def ranking_table(rank: pd.DataFrame) -> pd.DataFrame:
    """The ranked solvers (those that apply somewhere), formatted."""
    r = rank[rank["applies"].astype(bool)]
    return pd.DataFrame({
        "solver": r["solver"], "mean rank": [f"{x:.2f}" for x in r["mean_rank"]],
        "wins": [str(int(x)) for x in r["wins"]],
        "ranked on": [str(int(x)) for x in r["instances"]],
        "no plan": [str(int(x)) for x in r["failed"]],
        "n/a cells": [str(int(x)) for x in r["na_cells"]],
    })


def ranking_section(ctx: ReportContext) -> list[Block]:
    rank = ctx.rank
    blocks: list[Block] = [
        Heading("Ranking"),
        Para("**Ranking rule** (the same in every ranking of this report: this table, the "
             "ranking per time limit and the performance profile): " + RANKING_RULE
             + " *n/a cells* = its cells on instances it does not apply to."
             + (" The time limits are pooled here (a solver's mean AoI over all its cells with "
                "a plan); the ranking per time limit, in the first section, ranks each limit "
                "apart." if ctx.res.table["time_limit_s"].nunique(dropna=False) > 1 else "")),
    ]
    table = ranking_table(rank)
    blocks.append(TableBlock(table) if len(table) else
                  Para("*No solver applies to any of these instances.*"))
    apart = rank[~rank["applies"].astype(bool)]
    if len(apart):
        blocks.append(Para("Not ranked, because they apply to none of these instances:"))
        blocks.append(TableBlock(pd.DataFrame({
            "solver": apart["solver"], "n/a cells": [str(int(x)) for x in apart["na_cells"]],
            "reason (first n/a message)": apart["reason"].str.slice(0, 200),
        })))
    prof = F.performance_profile(ctx.comp, ctx.res)
    if prof is not None:
        blocks.append(FigureBlock(
            "performance_profile",
            "Dolan–Moré performance profile of weighted AoI, by the ranking rule above: the share "
            "of the instances where a solver applies on which its weighted AoI is within a factor "
            "τ of the best solver's there (higher and further left is better); an instance "
            "where it applies but has no plan stays in the share's denominator and is within "
            "no factor τ, as it ranks last in the table. The legend gives each solver's "
            "instance count and failures; a solver that applies nowhere is listed, not drawn.",
            prof))
    return blocks


def paper_figures_section(ctx: ReportContext) -> list[Block]:
    """The paper's figures these results hold instances for; nothing when they hold none."""
    drawn = [(name, caption, fig) for name, caption, fig in F.paper_figures(ctx.res)
             if fig is not None]
    if not drawn:
        return []
    blocks: list[Block] = [
        Heading("The paper's figures, reproduced"),
        Para("Instances are matched to figures by content (11×11 grid of 100 m, T = 60, and "
             "each figure's directions, UAVs, devices and radius). Every solver is drawn; the "
             "random walks are the black reference lines, the DQN is red, the lower bound grey "
             "dotted."),
    ]
    for name, caption, fig in drawn:
        blocks.append(FigureBlock(name, caption, fig))
    return blocks


def energy_section(ctx: ReportContext) -> list[Block]:
    scat = F.energy_scatter(ctx.comp, ctx.res)
    if scat is None:
        return []
    return [Heading("AoI vs energy"),
            FigureBlock("aoi_vs_energy", "Weighted AoI (lower is better) against the mean "
                        "final battery (higher is better), one point per instance and solver, "
                        "one panel per instance set.", scat)]


def maps_section(ctx: ReportContext) -> list[Block]:
    blocks: list[Block] = [Heading("Trajectory maps")]
    for name in ctx.maps or F.choose_map_instances(ctx.res):
        fig = F.trajectory_map(ctx.res, name)
        if fig is not None:
            blocks.append(FigureBlock(
                f"map_{re.sub(r'[^A-Za-z0-9_.-]', '_', name)}",
                f"Plans on {name}, re-simulated (lowest seed per solver): grid, depots "
                "(green squares), BS (star), devices with their coverage circles to scale, "
                "each UAV's path coloured by slot, switches to returning (x) and landings (v).",
                fig))
    return blocks


def comparison_section(ctx: ReportContext) -> list[Block]:
    note = ctx.res.lower_bound_note
    return [
        Heading("Comparison per instance and solver"),
        Para("Weighted AoI over seeds (± population std), mean final battery (quanta), mean "
             "solver wall time, the time limit it ran under, statuses, the ratio to the "
             "instance's lower bound and to the best plan found, and the solver's own "
             "MILP/CP-SAT gap where it reports one." + (f" Lower bound: {note}." if note else "")),
        TableBlock(_comparison_table(ctx.comp)),
    ]


def stats_section(ctx: ReportContext) -> list[Block]:
    from aoibench.report.stats import stats_section as section  # IQM, 95% CIs, P(improvement)

    sec = section(ctx.res.table)
    return [Heading(sec.title), *(
        TableBlock(p) if isinstance(p, pd.DataFrame) else Para(p) if isinstance(p, str)
        else FigureBlock(p.name, p.caption, p.fig) for p in sec.parts)]


def failures_section(ctx: ReportContext) -> list[Block]:
    t = ctx.res.table
    failed = t[t["status"].isin(NO_PLAN_STATUSES)]
    if not len(failed):
        return []
    return [Heading("Cells without a plan"), TableBlock(pd.DataFrame({
        "instance": failed["instance"], "solver": failed["solver"],
        "seed": failed["seed"].astype(str), "status": failed["status"],
        "message": failed["message"].str.slice(0, 160),
    }))]


def drl_vs_classical_section(ctx: ReportContext) -> list[Block]:
    """First the question the suite exists for: DRL against classical, at equal budgets; under
    its headline table, each solver's distance to the bound."""
    from aoibench.report.anytime import report_blocks

    blocks = report_blocks(ctx.res)
    at = next((i + 1 for i, b in enumerate(blocks) if isinstance(b, TableBlock)),
              min(len(blocks), 3))
    return (blocks[:at] + bound_summary_blocks(ctx.res) + library_gap_blocks(ctx.res)
            + blocks[at:])


def library_gap_blocks(res: Results) -> list[Block]:
    """The gap to the reference library's best-known plans and bounds per solver, where the
    run's instances are in the library (nothing otherwise). The entries are loaded, and their
    plans re-simulated, here: a report never trusts a gap stored in the table."""
    from aoibench.library.tables import add_gaps, gap_summary

    ok = res.ok()
    if ok.empty:
        return []
    summ = gap_summary(add_gaps(ok.drop(columns=[c for c in ("library_set", "best_known",
                                                              "gap_best_pct", "gap_bound_pct")
                                                 if c in ok])))
    if summ.empty:
        return []
    sets = sorted(set(add_gaps(ok[["instance_hash", "weighted_aoi"]])["library_set"]) - {""})
    several = summ["time_limit_s"].nunique(dropna=False) > 1
    budget = {"time limit": ["no limit" if b is None or pd.isna(b) else f"{b:g} s"
                             for b in summ["time_limit_s"]]} if several else {}
    table = pd.DataFrame({
        **budget, "solver": summ["solver"], "family": [res.family(x) for x in summ["solver"]],
        "mean gap to best-known": [f"{x:.2f}%" for x in summ["mean_gap_best_pct"]],
        "max": [f"{x:.2f}%" for x in summ["max_gap_best_pct"]],
        "within 1%": [f"{100 * x:.0f}%" for x in summ["within_1pct"]],
        "mean gap to bound": [f"{x:.2f}%" for x in summ["mean_gap_bound_pct"]],
        "instances": summ["instances"],
    })
    return [Para("**Gap to the reference library** (set "
                 + ", ".join(f"`{x}`" for x in sets) + "; docs/library.md): 100 (weighted AoI "
                 "÷ best-known − 1) per instance, averaged over the solver's instances in the "
                 "library, and the same to the library's certified bound. A negative gap is a "
                 "plan better than the best-known one: `aoibench library improve SET --from "
                 "RESULTS` records it."), TableBlock(table)]


def bound_summary(res: Results) -> pd.DataFrame:
    """Per solver (and time limit, when there are several), over its cells with a plan and a
    bound: weighted AoI ÷ the instance's bound, its mean, median and max, the cells and
    instances, and how many of those cells' bounds were cut before their budget."""
    cols = ["solver", "budget", "cells", "instances", "mean", "median", "max", "cut"]
    ok = res.ok()
    if ok.empty:
        return pd.DataFrame(columns=cols)
    stored = ok["instance"].map(res.weighted_bound).astype(float)
    bound = (pd.to_numeric(ok["best_bound"], errors="coerce").fillna(stored)
             if "best_bound" in ok else stored)
    ratio = ok["weighted_aoi"] / bound.where(bound > 0)
    cut = ok["instance"].isin(list((res.bound_cut or {}).keys()))
    t = ok.assign(ratio=ratio, cut=cut, budget=ok["time_limit_s"].fillna(math.inf))
    t = t[t["ratio"].notna()]
    rows = []
    for (solver, budget), g in t.groupby(["solver", "budget"], sort=False):
        rows.append({"solver": solver, "budget": budget, "cells": len(g),
                     "instances": g["instance"].nunique(), "mean": g["ratio"].mean(),
                     "median": g["ratio"].median(), "max": g["ratio"].max(),
                     "cut": int(g["cut"].sum())})
    return pd.DataFrame(rows, columns=cols).sort_values(["budget", "mean"], kind="stable")


def bound_summary_blocks(res: Results) -> list[Block]:
    """The distance to the bound per solver, a table (nothing when no row has a bound)."""
    summ = bound_summary(res)
    if summ.empty:
        return []
    several = summ["budget"].nunique() > 1
    budget = {"time limit": ["no limit" if math.isinf(b) else f"{b:g} s"
                             for b in summ["budget"]]} if several else {}
    table = pd.DataFrame({
        **budget, "solver": summ["solver"], "family": [res.family(s) for s in summ["solver"]],
        "mean ÷ bound": [f"{x:.3f}" for x in summ["mean"]],
        "median": [f"{x:.3f}" for x in summ["median"]],
        "max": [f"{x:.3f}" for x in summ["max"]],
        "cells (instances)": [f"{c} ({i})" for c, i in zip(summ["cells"], summ["instances"],
                                                            strict=True)],
    })
    n_cut = int(summ["cut"].sum())
    cut = (f" {n_cut} of these cells are on an instance whose bound was cut before its budget "
           "(see *Certified gaps*): their ratios overstate the distance to the optimum."
           if n_cut else "")
    return [Para("**Distance to the lower bound** per solver: weighted AoI ÷ the instance's "
                 "proven lower bound over its cells with a plan (1 = optimal; the optimum "
                 "lies between 1 and the ratio)." + cut), TableBlock(table)]


#: The report, in order. A new section: one function of the context returning blocks, one line.
SECTIONS: list[Callable[[ReportContext], list[Block]]] = [
    title_section,
    drl_vs_classical_section,
    summary_section,
    verdict_section,
    ranking_section,
    certified_gap_section,
    paper_figures_section,
    energy_section,
    maps_section,
    stats_section,
    comparison_section,
    failures_section,
]


def build_blocks(res: Results, maps: list[str] | None = None) -> list[Block]:
    """Every section's blocks, in order; InputError for a map of an unknown instance."""
    for name in maps or []:
        if name not in res.instances:
            raise InputError(f"no instance {name!r} in these results", field="--maps")
    comp = comparison(res)
    ctx = ReportContext(res, comp, ranking(comp), maps)
    return [b for section in SECTIONS for b in section(ctx)]


def make_report(results: Path, dest: Path, *, maps: list[str] | None = None) -> list[Path]:
    """Write report.md (+ figures/*.png), report.html and report.pdf; return their paths."""
    import matplotlib.pyplot as plt

    res = load_results(Path(results))
    blocks = build_blocks(res, maps)  # bad input is refused before anything is written
    dest = Path(dest)
    fig_dir = dest / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    try:
        for b in blocks:
            if isinstance(b, FigureBlock):
                buf = io.BytesIO()
                b.fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
                b.png = buf.getvalue()
                atomic_write_bytes(safe_join(fig_dir, f"{b.name}.png"), b.png)
        md, page, pdf = dest / "report.md", dest / "report.html", dest / "report.pdf"
        atomic_write_text(md, render_markdown(blocks, "figures"))
        atomic_write_text(page, render_html(blocks))
        atomic_write_with(pdf, lambda tmp: render_pdf(blocks, tmp))
    finally:
        for b in blocks:
            if isinstance(b, FigureBlock):
                plt.close(b.fig)
    return [md, page, pdf]
