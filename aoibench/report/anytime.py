"""Equal budgets in the report: DRL against classical planners, the ranking per time limit, and
the anytime figure (weighted AoI ÷ best known against wall seconds) from the cells' `anytime`
traces (`[wall_s, weighted_aoi]` pairs: DRL learning curves, MILP / CP-SAT / LNS incumbents,
one point for a one-shot planner)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from aoibench.report.data import (
    NOT_APPLICABLE,
    Results,
    rank_instances,
)


def best_known(res: Results) -> dict[str, float]:
    """Per instance, the lowest weighted AoI of any plan in the results (every budget)."""
    ok = res.ok()
    return ok.groupby("instance")["weighted_aoi"].min().to_dict()


def _per_budget(res: Results) -> pd.DataFrame:
    """Mean weighted AoI over seeds per (budget, instance, solver), cells with a plan only."""
    ok = res.ok().copy()
    ok["budget"] = ok["time_limit_s"].fillna(math.inf)
    return ok.groupby(["budget", "instance", "solver"], as_index=False)["weighted_aoi"].mean()


def _budget_cells(res: Results) -> pd.DataFrame:
    """One row per (budget, instance, solver) of every cell: weighted_aoi over its seeds with a
    plan (NaN: none), seeds, na_cells and applies (not every cell `n/a`)."""
    t = res.table.assign(budget=res.table["time_limit_s"].fillna(math.inf),
                         na=res.table["status"] == NOT_APPLICABLE)
    cells = t.groupby(["budget", "instance", "solver"], as_index=False, sort=False).agg(
        weighted_aoi=("weighted_aoi", "mean"), seeds=("status", "size"), na_cells=("na", "sum"))
    return cells.assign(applies=cells["na_cells"] < cells["seeds"])


def budget_ranking(res: Results) -> pd.DataFrame:
    """Per time limit, `RANKING_RULE` (the overall ranking's rule) over the cells of that
    limit: each solver's mean rank over the instances where it applies (a failure there ranks
    last), its wins, how many instances it is ranked on and on how many of those it has no
    plan. A solver that applies to no instance at a limit has no row for it."""
    cols = ["budget", "solver", "mean_rank", "wins", "instances", "failed"]
    rows = []
    for budget, g in _budget_cells(res).groupby("budget"):
        ranks = rank_instances(g)
        for solver, s in ranks.groupby("solver", sort=False):
            rows.append({"budget": budget, "solver": solver, "mean_rank": s["rank"].mean(),
                         "wins": int(s["win"].sum()), "instances": len(s),
                         "failed": int(s["failed"].sum())})
    out = pd.DataFrame(rows, columns=cols)
    return out.sort_values(["budget", "mean_rank", "wins"], ascending=[True, True, False],
                           kind="stable")


def _budget_text(budget: float) -> str:
    return "no limit" if math.isinf(budget) else f"{budget:g} s"


#: The meta keys by which a solver declares training done before any cell, once, over a
#: distribution (docs/plugins.md, "Offline training"): wall seconds, environment transitions,
#: the distribution's name and the hardware it trained on. The report states them apart from
#: the cell's budget ("trained offline X s over DIST; Y s per instance at inference").
OFFLINE_KEYS = ("offline_train_wall_s", "offline_env_steps", "offline_distribution",
                "offline_hardware")


def offline_training(meta: dict[str, Any]) -> dict[str, Any] | None:
    """The offline training a cell's meta declares (OFFLINE_KEYS), None when it declares
    none. `ppo-general`'s own keys (`pretrained`, `checkpoint_train_s`,
    `checkpoint_env_steps`, `distribution`) are read as the same, and so are `train_wall_s`
    / `train_env_steps` beside `pretrained`: a pretrained policy trained on no instance."""
    if any(meta.get(k) is not None for k in OFFLINE_KEYS):
        return {k: meta.get(k) for k in OFFLINE_KEYS}
    if not meta.get("pretrained"):
        return None
    wall = meta.get("checkpoint_train_s", meta.get("train_wall_s"))
    steps = meta.get("checkpoint_env_steps", meta.get("train_env_steps"))
    dist = meta.get("distribution")
    return {"offline_train_wall_s": wall, "offline_env_steps": steps,
            "offline_distribution": dist if isinstance(dist, str) else None,
            "offline_hardware": meta.get("hardware")}


def _seconds(x: float) -> str:
    return f"{x / 60:.0f} min" if x >= 600 else f"{x:.1f} s"


def offline_text(off: dict[str, Any], inference_s: list[float]) -> str:
    """"trained offline X over DIST (N transitions, on HW); Y s per instance at inference"."""
    wall = off.get("offline_train_wall_s")
    steps = off.get("offline_env_steps")
    dist = off.get("offline_distribution")
    hw = off.get("offline_hardware")
    text = "no training on the instance: trained offline"
    text += f" {_seconds(float(wall))}" if wall is not None else ""
    text += f" over {dist}" if dist else " over a distribution"
    extra = ([f"{int(steps):,} transitions"] if steps is not None else []) + (
        [f"on {hw}"] if hw else [])
    text += f" ({', '.join(extra)})" if extra else ""
    if inference_s:
        text += f"; {float(np.median(inference_s)):.2f} s per instance at inference (median)"
    return text


def _drl_budget(res: Results, solver: str, budget: float) -> str:
    """What a DRL solver trained for at a time limit: per cell, seconds and transitions from
    its cells' meta; trained offline (OFFLINE_KEYS), that training and the inference time,
    apart from the cell's budget."""
    t = res.ok()
    rows = t[(t["solver"] == solver) & (t["time_limit_s"].fillna(math.inf) == budget)]
    walls, steps, cached = [], [], 0
    offline: dict[str, tuple[dict[str, Any], list[float]]] = {}
    for k, wall in zip(rows["key"], rows["wall_s"], strict=True):
        meta = (res.cells.get(k) or {}).get("meta") or {}
        off = offline_training(meta)
        if off is not None:  # trained once before any cell, not on this instance
            entry = offline.setdefault(repr(sorted(off.items(), key=str)), (off, []))
            entry[1].append(float(wall))
            continue
        if meta.get("train_wall_s") is not None:
            walls.append(float(meta["train_wall_s"]))
        if meta.get("train_env_steps") is not None:
            steps.append(int(meta["train_env_steps"]))
        cached += bool(meta.get("cached"))
    parts = [f"time limit {_budget_text(budget)}"]
    if walls:
        parts.append(f"trained on each instance {np.median(walls):.1f} s")
    if steps:
        parts.append(f"{int(np.median(steps)):,} transitions (median per cell)")
    if cached:
        parts.append(f"{cached} cell(s) from the DQN cache")
    for off, inference in offline.values():
        parts.append(offline_text(off, inference))
    return ", ".join(parts)


def _families(res: Results) -> tuple[list[str], list[str], list[str]]:
    """DRL, classical and hybrid solvers with a plan somewhere (random walks are none)."""
    have = set(res.ok()["solver"])
    return (sorted(s for s in have if res.family(s) == "drl"),
            sorted(s for s in have if res.family(s) == "classical"),
            sorted(s for s in have if res.family(s) == "hybrid"))


def drl_vs_classical_table(res: Results) -> pd.DataFrame:
    """Per time limit and instance where both have a plan: the best DRL solver and the best
    classical planner (mean weighted AoI over seeds) and ratio = best DRL ÷ best classical.
    Columns budget, instance, drl, drl_aoi, classical, classical_aoi, ratio (numbers)."""
    cols = ["budget", "instance", "drl", "drl_aoi", "classical", "classical_aoi", "ratio"]
    drl, classical, _ = _families(res)
    rows = []
    for (budget, inst), h in _per_budget(res).groupby(["budget", "instance"], sort=False):
        d, c = h[h["solver"].isin(drl)], h[h["solver"].isin(classical)]
        if d.empty or c.empty:
            continue
        bd, bc = d.loc[d["weighted_aoi"].idxmin()], c.loc[c["weighted_aoi"].idxmin()]
        ratio = bd["weighted_aoi"] / bc["weighted_aoi"] if bc["weighted_aoi"] > 0 else math.nan
        rows.append({"budget": budget, "instance": inst, "drl": bd["solver"],
                     "drl_aoi": float(bd["weighted_aoi"]), "classical": bc["solver"],
                     "classical_aoi": float(bc["weighted_aoi"]), "ratio": float(ratio)})
    out = pd.DataFrame(rows, columns=cols)
    return out.sort_values("budget", kind="stable").reset_index(drop=True)


def drl_vs_classical(res: Results, table: pd.DataFrame | None = None) -> list[str]:
    """The report's opening lines, summarising `drl_vs_classical_table`: which solvers count
    as DRL and as classical, then per time limit on how many instances the best DRL solver
    beats the best classical planner, the median ratio and what the DRL solvers trained for."""
    drl, classical, hybrids = _families(res)
    if not drl or not classical:
        missing = "DRL solver" if not drl else "classical planner"
        return [f"**DRL against classical:** not answered — these results hold no {missing} "
                "with a plan."]
    table = drl_vs_classical_table(res) if table is None else table
    lines = [f"**DRL against classical on these instances** (DRL: {', '.join(drl)}; classical: "
             f"{', '.join(classical)}; weighted AoI, lower is better, mean over seeds; ratio = "
             "best DRL ÷ best classical; per instance in the table below):"]
    for budget, g in table.groupby("budget"):
        wins = int((g["drl_aoi"] < g["classical_aoi"]).sum())
        trained = "; ".join(f"{s}: {_drl_budget(res, s, budget)}" for s in drl)
        lines.append(f"- At {_budget_text(budget)} per cell, DRL beats the best classical planner "
                     f"on {wins} of {len(g)} instances (median ratio "
                     f"{np.nanmedian(g['ratio']):.2f}). Budgets — {trained}.")
    if table.empty:
        lines.append("- No instance has a plan of both a DRL solver and a classical planner at "
                     "the same time limit.")
    if hybrids:
        lines.append("- Not counted as DRL, since a planner is in their loop: "
                     f"{', '.join(hybrids)} (their rows are in the tables below).")
    return lines


def _traces(res: Results) -> list[dict[str, Any]]:
    """One entry per cell with a plan: set, instance, solver, its trace normalised by the
    instance's best known weighted AoI."""
    best = best_known(res)
    out = []
    for _, row in res.ok().iterrows():
        b = best.get(row["instance"])
        cell = res.cells.get(row["key"]) or {}
        trace = cell.get("anytime") or [[row["wall_s"], row["weighted_aoi"]]]
        pts = np.asarray([p for p in trace if p[0] is not None and p[1] is not None], float)
        if not b or b <= 0 or pts.size == 0:
            continue
        pts[:, 0] = np.maximum(pts[:, 0], 1e-2)  # log axis: a one-shot plan at ~0 s
        out.append({"set": row["set"], "instance": row["instance"],
                    "solver": row["solver"], "xy": np.column_stack([pts[:, 0], pts[:, 1] / b])})
    return out


def anytime_figure(res: Results):
    """Per instance set, each solver's weighted AoI ÷ best known against wall seconds (log
    axis): a step curve per cell for multi-point traces (DRL learning curves, incumbents), a
    point for one-shot planners. None when no cell has a plan."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    from aoibench.report.figures import _others, style

    tr = _traces(res)
    if not tr:
        return None
    sets = list(dict.fromkeys(t["set"] for t in tr))
    fig, axes = plt.subplots(1, len(sets), figsize=(5.2 * len(sets), 4.0), squeeze=False,
                             sharex=True)
    others = _others(res)
    solvers = list(dict.fromkeys(t["solver"] for t in tr))
    markers = "osD^vPX<>*"  # one per solver, so that solvers drawn in one colour differ
    labelled: set[str] = set()
    for ax, name in zip(axes[0], sets, strict=True):
        for t in (t for t in tr if t["set"] == name):
            st = style(t["solver"], others)
            mk = markers[solvers.index(t["solver"]) % len(markers)]
            label = t["solver"] if t["solver"] not in labelled else None
            labelled.add(t["solver"])
            x, y = t["xy"][:, 0], t["xy"][:, 1]
            if len(x) > 1:
                ax.step(x, y, where="post", color=st["color"], ls=st["ls"], lw=1.2, alpha=0.8,
                        label=label)
                ax.plot(x[-1:], y[-1:], mk, color=st["color"], ms=4)
            else:
                ax.plot(x, y, mk, color=st["color"], ms=6, alpha=0.85, label=label,
                        mfc="none" if st["ls"] != "-" else st["color"])
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.axhline(1.0, color="grey", lw=0.8, ls=":")
        ax.set_title(f"set {name}")
        ax.set_xlabel("wall seconds since the solve started (log)")
        ax.set_ylabel("weighted AoI ÷ best known")
        ax.grid(alpha=0.3, which="both")
    handles, labels = [], []
    for ax in axes[0]:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    # Legend beside the panels, never over the data.
    fig.legend(handles, labels, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8)
    fig.tight_layout()
    return fig


def report_blocks(res: Results) -> list:
    """The report's first section: DRL against classical (the summary, then the table per
    instance), the anytime figure, the ranking per time limit (blocks of
    `aoibench.report.render`)."""
    from aoibench.report.render import FigureBlock, Heading, Para, TableBlock

    table = drl_vs_classical_table(res)
    lines = drl_vs_classical(res, table)
    blocks: list = [Heading("DRL against classical"), Para(lines[0])]
    if lines[1:]:
        blocks.append(Para("\n".join(lines[1:])))
    if len(table):
        several = table["budget"].nunique() > 1
        cols = {"time limit": [_budget_text(b) for b in table["budget"]]} if several else {}
        blocks.append(TableBlock(pd.DataFrame({
            **cols, "instance": table["instance"],
            "best DRL": [f"{s} {x:.2f}" for s, x in zip(table["drl"], table["drl_aoi"],
                                                        strict=True)],
            "best classical": [f"{s} {x:.2f}" for s, x in zip(table["classical"],
                                                              table["classical_aoi"],
                                                              strict=True)],
            "ratio": ["—" if math.isnan(x) else f"{x:.2f}" for x in table["ratio"]],
        })))
    fig = anytime_figure(res)
    if fig is not None:
        blocks.append(FigureBlock(
            "anytime",
            "Weighted AoI ÷ best known plan of the instance against wall seconds (log axis), one "
            "panel per instance set: a step curve per cell for solvers that improve over time "
            "(DRL learning curves, MILP / CP-SAT / LNS incumbents), a point for one-shot "
            "planners; every point is a re-simulated plan's score.", fig))
    rank = budget_ranking(res)
    if len(rank):
        # the rule itself is printed once, in the section *Ranking*
        blocks.append(Para("Ranking per time limit: the ranking rule (stated in the section "
                           "*Ranking*), applied to the cells of each time limit."))
        blocks.append(TableBlock(pd.DataFrame({
            "time limit": [_budget_text(b) for b in rank["budget"]],
            "solver": rank["solver"], "mean rank": [f"{x:.2f}" for x in rank["mean_rank"]],
            "wins": rank["wins"].astype(str), "ranked on": rank["instances"].astype(str),
            "no plan": rank["failed"].astype(str),
        })))
        unranked = _unranked(res, rank)
        if unranked:
            blocks.append(Para("Not ranked at a time limit, since they apply to none of its "
                               "instances: " + "; ".join(unranked) + "."))
    return blocks


def _unranked(res: Results, rank: pd.DataFrame) -> list[str]:
    """Solvers that apply to no instance at a time limit, with their statuses."""
    t = res.table.assign(budget=res.table["time_limit_s"].fillna(math.inf))
    out = []
    for budget, g in t.groupby("budget"):
        ranked = set(rank.loc[rank["budget"] == budget, "solver"])
        for solver, h in g.groupby("solver", sort=False):
            if solver not in ranked:
                counts = h["status"].value_counts()
                out.append(f"{solver} at {_budget_text(budget)} ("
                           + ", ".join(f"{s}×{n}" for s, n in counts.items()) + ")")
    return out
