"""Statistics over seeds, after Agarwal et al. (2021), "Deep RL at the edge of the statistical
precipice" (the rliable library): the interquartile mean (IQM) of each solver's normalised
score with a 95% stratified bootstrap confidence interval, and the probability that each DRL
solver beats each classical planner.

Orientation. The normalised score of a cell is its weighted AoI ÷ the best weighted AoI any
cell found on that instance ("best known"): 1 is the best known plan and **lower is better**;
the IQM is reported on that scale as it is. The probability of improvement P(X beats Y) is the
probability that a run of X has a *lower* normalised score than a run of Y on the same
instance (ties count half), averaged over instances: rliable's `probability_of_improvement`
on the negated scores.

Method. The IQM is the 25%-trimmed mean of all (seed, instance) scores of a solver
(`rliable.metrics.aggregate_iqm`). Its interval is rliable's percentile stratified bootstrap:
each resample draws, within every instance (the strata), as many seeds with replacement as the
solver ran there. The interval on P(X beats Y) resamples X's and Y's seeds independently within
each instance (rliable's `StratifiedIndependentBootstrap`). Both are computed here with a
seeded `numpy.random.Generator` because rliable's bootstrap draws from numpy's global random
state (`np.random.choice`), which would make a report change from one build to the next (and
`rliable.library` imports `arch`, whose 7.2 release fails to import under pandas 3);
`tests/test_stats.py` checks the point estimates against `rliable.metrics` and the intervals
against a bootstrap written out as loops.

A solver whose plan does not depend on its seed runs once per instance (the harness runs seed
0 only), so over seeds its interval has zero width. A solver enters an instance's stratum only
where every one of its cells there has a plan; the `instances` column says how many that is.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.stats import trim_mean

from aoibench.report.data import is_drl, solver_family, stored_families

MIN_SEEDS = 3
CONFIDENCE = 0.95
#: Cap on reps x runs of one bootstrap, so a large campaign's report stays quick.
MAX_DRAWS = 20_000_000


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its 95% interval."""

    point: float
    lo: float
    hi: float


@dataclass(frozen=True)
class StatsFigure:
    """A figure of the section: file name (no suffix), caption, matplotlib Figure."""

    name: str
    caption: str
    fig: object


@dataclass(frozen=True)
class Section:
    """What the report shows: a title and its parts (paragraphs as Markdown text, tables as
    DataFrames of strings), in order."""

    title: str
    parts: list[str | pd.DataFrame | StatsFigure] = field(default_factory=list)


def seeds_of(table: pd.DataFrame) -> int:
    """The most seeds any (instance, solver, budget) ran."""
    if table.empty:
        return 0
    return int(table.groupby(["instance", "solver", "time_limit_s"], dropna=False)["seed"]
               .nunique().max())


def normalised(table: pd.DataFrame) -> pd.DataFrame:
    """Rows with a score, plus `normalised` = weighted_aoi ÷ the instance's best known and
    `label` (the solver id, with its budget when the table holds several budgets)."""
    ok = table[table["weighted_aoi"].notna()].copy()
    best = ok.groupby("instance")["weighted_aoi"].min()
    best = best[best > 0]
    ok = ok[ok["instance"].isin(best.index)]
    ok["normalised"] = ok["weighted_aoi"] / ok["instance"].map(best)
    several = table["time_limit_s"].nunique(dropna=False) > 1
    ok["label"] = [f"{s} @ {t:g} s" if several else s
                   for s, t in zip(ok["solver"], ok["time_limit_s"], strict=True)]
    return ok


def score_sets(table: pd.DataFrame) -> dict[str, dict[str, np.ndarray]]:
    """label -> instance -> normalised scores of its seeds, only where every cell of that
    (label, instance) has a plan."""
    ok = normalised(table)
    several = table["time_limit_s"].nunique(dropna=False) > 1
    cells = table.assign(label=[f"{s} @ {t:g} s" if several else s for s, t in
                                zip(table["solver"], table["time_limit_s"], strict=True)])
    n_cells = cells.groupby(["label", "instance"]).size()
    out: dict[str, dict[str, np.ndarray]] = {}
    for (label, inst), g in ok.groupby(["label", "instance"], sort=False):
        if len(g) == n_cells[(label, inst)]:
            out.setdefault(label, {})[inst] = g.sort_values("seed")["normalised"].to_numpy(float)
    return out


def _percentiles(samples: np.ndarray) -> tuple[float, float]:
    a = (1 - CONFIDENCE) / 2 * 100
    lo, hi = np.percentile(samples, [a, 100 - a])
    return float(lo), float(hi)


def iqm(strata: list[np.ndarray]) -> float:
    """Interquartile mean of every score of every stratum (rliable's aggregate_iqm)."""
    return float(trim_mean(np.concatenate(strata), proportiontocut=0.25, axis=None))


def iqm_interval(strata: list[np.ndarray], *, reps: int = 10_000, seed: int = 0) -> Estimate:
    """IQM with its 95% percentile stratified bootstrap interval (strata = instances)."""
    rng = np.random.default_rng(seed)
    reps = max(200, min(reps, MAX_DRAWS // max(1, sum(len(x) for x in strata))))
    draws = [x[rng.integers(0, len(x), size=(reps, len(x)))] for x in strata]
    boot = trim_mean(np.concatenate(draws, axis=1), proportiontocut=0.25, axis=1)
    return Estimate(iqm(strata), *_percentiles(boot))


def _beats(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(a run of x is lower than a run of y), ties half, over the last two axes' pairs."""
    diff = y[..., None, :] - x[..., :, None]
    return (np.sign(diff) + 1).mean(axis=(-2, -1)) / 2


def probability_of_improvement(x: list[np.ndarray], y: list[np.ndarray]) -> float:
    """P(X beats Y): per instance P(x < y) + P(x = y) / 2, averaged over instances."""
    return float(np.mean([_beats(a, b) for a, b in zip(x, y, strict=True)]))


def improvement_interval(x: list[np.ndarray], y: list[np.ndarray], *, reps: int = 2000,
                         seed: int = 0) -> Estimate:
    """P(X beats Y) with its 95% interval: seeds of X and of Y resampled independently
    within each instance."""
    rng = np.random.default_rng(seed)
    per_task = []
    for a, b in zip(x, y, strict=True):
        ra = a[rng.integers(0, len(a), size=(reps, len(a)))]
        rb = b[rng.integers(0, len(b), size=(reps, len(b)))]
        per_task.append(_beats(ra, rb))
    boot = np.mean(per_task, axis=0)
    return Estimate(probability_of_improvement(x, y), *_percentiles(boot))


def iqm_table(sets: dict[str, dict[str, np.ndarray]], n_instances: int,
              reps: int = 10_000, families: dict[str, str] | None = None) -> pd.DataFrame:
    """One row per solver label: IQM, 95% CI, runs, instances (numbers, not strings)."""
    rows = []
    for label, by_inst in sets.items():
        est = iqm_interval(list(by_inst.values()), reps=reps)
        # The solver's family (classical, baseline, hybrid, or unset / unknown for a plugin
        # that does not say), never "classical" by default.
        fam = solver_family(label.split(" @ ")[0], families)
        rows.append({"solver": label, "kind": "DRL" if fam == "drl" else fam,
                     "iqm": est.point, "lo": est.lo, "hi": est.hi,
                     "runs": sum(len(v) for v in by_inst.values()),
                     "instances": len(by_inst), "of": n_instances})
    return pd.DataFrame(rows, columns=["solver", "kind", "iqm", "lo", "hi", "runs",
                                       "instances", "of"]).sort_values("iqm", kind="stable")


def improvement_table(sets: dict[str, dict[str, np.ndarray]], reps: int = 2000,
                      families: dict[str, str] | None = None) -> pd.DataFrame:
    """One row per (DRL solver, classical planner) with instances in common."""
    drl = [s for s in sets if is_drl(s.split(" @ ")[0], families)]
    classical = [s for s in sets if s not in drl]
    rows = []
    for x in drl:
        for y in classical:
            common = [i for i in sets[x] if i in sets[y]]
            if not common:
                continue
            est = improvement_interval([sets[x][i] for i in common],
                                       [sets[y][i] for i in common], reps=reps)
            rows.append({"drl": x, "classical": y, "p": est.point, "lo": est.lo,
                         "hi": est.hi, "instances": len(common)})
    return pd.DataFrame(rows, columns=["drl", "classical", "p", "lo", "hi", "instances"])


def _ci(lo: float, hi: float) -> str:
    return f"[{lo:.3f}, {hi:.3f}]"


def stats_section(table: pd.DataFrame, *, min_seeds: int = MIN_SEEDS) -> Section:
    """The report's statistics section; with fewer than `min_seeds` seeds, why it is absent."""
    title = "Statistics over seeds: IQM and probability of improvement (95% intervals)"
    seeds = seeds_of(table)
    if seeds < min_seeds:
        return Section(title, [
            f"Not computed: the IQM with 95% stratified bootstrap intervals and the "
            f"probability of improvement need {min_seeds} or more seeds per solver and "
            f"these results have {seeds} (run with `--seeds {min_seeds}` or more). The "
            "comparison table gives mean ± std."])
    sets = score_sets(table)
    n_inst = int(table["instance"].nunique())
    families = stored_families(table)  # the rows' own, so no registry is needed
    iq = iqm_table(sets, n_inst, families=families)
    limits = ", ".join(f"{x:g}" for x in sorted(table["time_limit_s"].dropna().unique()))
    parts: list[str | pd.DataFrame | StatsFigure] = [
        f"Up to {seeds} seeds per solver on {n_inst} instances, each cell (DRL training "
        f"included) within its time limit of {limits or 'none'} s. **Normalised score** = "
        "weighted AoI ÷ the best weighted AoI any cell found on that instance, so 1 is the "
        "best known plan and **lower is better**. **IQM** = interquartile mean (the mean of "
        "the middle 50%) of all of a solver's (seed, instance) scores; **95% CI** = percentile "
        "stratified bootstrap over seeds within each instance (Agarwal et al. 2021, rliable's "
        "method, up to 10,000 resamples). Solvers that ignore their seed ran once per instance, so "
        "their interval is zero-width. A solver counts on an instance only where all its "
        "cells there have a plan (`instances` column).",
        pd.DataFrame({
            "solver": iq["solver"], "kind": iq["kind"],
            "IQM normalised score": [f"{v:.3f}" for v in iq["iqm"]],
            "95% CI": [_ci(a, b) for a, b in zip(iq["lo"], iq["hi"], strict=True)],
            "runs": iq["runs"].astype(str),
            "instances": [f"{a}/{b}" for a, b in zip(iq["instances"], iq["of"], strict=True)],
        }),
    ]
    parts.append(StatsFigure(
        "iqm", "IQM of the normalised score (weighted AoI ÷ best known; lower is better) with "
        "its 95% stratified bootstrap interval, per solver.", iqm_figure(iq)))
    imp = improvement_table(sets, families=families)
    if imp.empty:
        parts.append("Probability of improvement: not computed — the results need a DRL "
                     "solver (dqn, ppo, or one under `aoibench.drl`) and a classical planner "
                     "with plans on a common instance.")
        return Section(title, parts)
    parts.append(
        "**Probability of improvement** P(DRL beats classical): the probability that a run of "
        "the DRL solver has a lower normalised score than a run of the classical planner on "
        "the same instance (ties count half), averaged over the instances where both have "
        "plans, with its 95% stratified bootstrap CI (2,000 resamples). Above 0.5 the DRL "
        "solver tends to win; 1.0 means it wins every pairing.")
    parts.append(pd.DataFrame({
        "DRL": imp["drl"], "classical": imp["classical"],
        "P(DRL beats classical)": [f"{v:.3f}" for v in imp["p"]],
        "95% CI": [_ci(a, b) for a, b in zip(imp["lo"], imp["hi"], strict=True)],
        "instances": imp["instances"].astype(str),
    }))
    return Section(title, parts)


def iqm_figure(iq: pd.DataFrame) -> object:
    """Horizontal interval plot of `iqm_table`'s rows (rliable's style), best at the top."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 0.45 * len(iq) + 1.2))
    ax = fig.add_subplot()
    y = np.arange(len(iq))[::-1]
    colors = ["tab:red" if k == "DRL" else "tab:blue" for k in iq["kind"]]
    ax.hlines(y, iq["lo"], iq["hi"], colors=colors, linewidth=6, alpha=0.5)
    ax.scatter(iq["iqm"], y, color=colors, zorder=3, marker="|", s=200)
    ax.set_yticks(y, iq["solver"])
    ax.axvline(1.0, color="grey", linestyle=":", linewidth=1)
    ax.set_xlabel("IQM of weighted AoI ÷ best known (lower is better; red: DRL)")
    fig.tight_layout()
    return fig
