"""The report's figures (matplotlib, Agg). Each function returns a Figure, or None when the
results hold nothing to draw for it.

Paper figures are keyed on instance contents, not file names: the paper's setting is an 11x11
grid of 100 m cells with T = 60; Figs. 2/3/7 use D = 5 at the radio model's radius, Fig. 5 the
9-direction model over D, Fig. 6 the 5-direction model with 8 devices over the radius.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from aoibench.problem import LANDED, Instance, validate_plan  # noqa: E402
from aoibench.problem.scoring import simulate_plan  # noqa: E402
from aoibench.report.data import (  # noqa: E402
    DQN,
    RANDOM_WALKS,
    Results,
    applies,
    plan_of,
    traces,
)

DEFAULT_RADIUS_M = 978.64  # docs/problem.md §3: the radio model's radius at 3 mW


# ---------------------------------------------------------------------------------------------
# Which instances belong to which paper figure


def is_paper_setting(inst: Instance) -> bool:
    return inst.n == 11 and abs(inst.cell_m - 100) < 1e-9 and inst.horizon == 60


def default_radius(inst: Instance) -> bool:
    return all(abs(r - DEFAULT_RADIUS_M) < 0.5 for r in inst.coverage_radius_m)


def select(res: Results, pred: Callable[[Instance], bool]) -> list[str]:
    return [name for name, inst in res.instances.items() if is_paper_setting(inst) and pred(inst)]


# ---------------------------------------------------------------------------------------------
# Styles: the random walks are the black reference lines, the DQN stands out in red


def style(solver: str, others: list[str]) -> dict:
    if solver == RANDOM_WALKS[0]:
        return {"color": "black", "lw": 2.0, "ls": "-"}
    if solver == RANDOM_WALKS[1]:
        return {"color": "black", "lw": 1.6, "ls": "--"}
    if solver == DQN:
        return {"color": "tab:red", "lw": 2.2, "ls": "-"}
    palette = [c for c in plt.get_cmap("tab10").colors if c != plt.get_cmap("tab10").colors[3]]
    idx = others.index(solver) if solver in others else 0
    return {"color": palette[idx % len(palette)], "lw": 1.3, "ls": "-"}


def _others(res: Results) -> list[str]:
    return [s for s in res.solvers if s not in RANDOM_WALKS and s != DQN]


def _panels(n: int, width: float = 5.2, height: float = 3.8) -> tuple[Figure, list]:
    fig, axes = plt.subplots(1, n, figsize=(width * n + 1.6, height), squeeze=False,
                             layout="constrained")
    return fig, list(axes[0])


def figure_legend(fig: Figure, axes, where: str = "right", **kw) -> None:
    """One legend for the whole figure, outside every axes (constrained layout makes room for
    it), so that it never covers data: the labels of all panels, each once."""
    handles: dict[str, object] = {}
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    if handles:
        loc = "outside right upper" if where == "right" else "outside lower center"
        fig.legend(list(handles.values()), list(handles), loc=loc, fontsize=7,
                   frameon=False, **kw)


def _lb_line(ax, res: Results, names: list[str], label: str = "lower bound") -> None:
    lbs = [res.lower_bound[n] for n in names if n in res.lower_bound]
    if lbs:
        ax.axhline(float(np.mean(lbs)), color="grey", ls=":", lw=1.5, label=label)


# ---------------------------------------------------------------------------------------------
# Paper figures


def trace_figure(res: Results, title: str, field: str, panels: list[tuple[str, list[str]]],
                 ylabel: str, bound: bool) -> Figure | None:
    """Mean of a per-slot trace over seeds per solver, one panel per setting."""
    panels = [(lab, names) for lab, names in panels if names]
    if not panels:
        return None
    fig, axes = _panels(len(panels))
    others = _others(res)
    for ax, (label, names) in zip(axes, panels, strict=True):
        tr = traces(res, names, field)
        for solver in res.solvers:
            if solver in tr:
                y = tr[solver]
                ax.plot(np.arange(1, len(y) + 1), y, label=solver, **style(solver, others))
        if bound:
            _lb_line(ax, res, names, "lower bound (time average)")
        shown = ", ".join(names[:3]) + (f" +{len(names) - 3}" if len(names) > 3 else "")
        ax.set_title(f"{label}  ({shown})", fontsize=8)
        ax.set_xlabel("slot t")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    figure_legend(fig, axes)
    fig.suptitle(title)
    return fig


def sweep_figure(res: Results, title: str, panels: list[tuple[str, list[str]]],
                 x_of: Callable[[Instance], float], xlabel: str) -> Figure | None:
    """mean_aoi (mean over seeds, and over instances at the same x) against an instance
    parameter, one line per solver, the lower bound as a grey dotted line; below, the same
    relative to the random walk (1 = as good as the random walk), so gains read at a glance."""
    panels = [(lab, names) for lab, names in panels if names]
    if not panels:
        return None
    fig, grid = plt.subplots(2, len(panels), figsize=(5.2 * len(panels) + 1.6, 6.4),
                             squeeze=False, sharex="col", gridspec_kw={"height_ratios": [3, 2]},
                             layout="constrained")
    others = _others(res)
    ok = res.ok()
    for k, (label, names) in enumerate(panels):
        ax, rel = grid[0][k], grid[1][k]
        xs = {n: x_of(res.instances[n]) for n in names}
        sub = ok[ok["instance"].isin(names)].copy()
        sub["x"] = sub["instance"].map(xs)
        curves = {}
        for solver in res.solvers:
            g = sub[sub["solver"] == solver].groupby("x")["mean_aoi"].mean()
            if len(g):
                curves[solver] = g
                ax.plot(g.index, g.values, marker="o", ms=3, label=solver,
                        **style(solver, others))
        lb = {}
        for n in names:
            if n in res.lower_bound:
                lb.setdefault(xs[n], []).append(res.lower_bound[n])
        if lb:
            xk = sorted(lb)
            curves["lower bound"] = pd.Series([np.mean(lb[x]) for x in xk], index=xk)
            ax.plot(xk, curves["lower bound"].values, color="grey", ls=":", lw=1.5,
                    label="lower bound")
        ref = curves.get(RANDOM_WALKS[0])
        if ref is not None:
            for solver, g in curves.items():
                ratio = (g / ref).dropna()
                st = ({"color": "grey", "ls": ":", "lw": 1.5} if solver == "lower bound"
                      else style(solver, others))
                rel.plot(ratio.index, ratio.values, marker="o", ms=2, **st)
            rel.axhline(1.0, color="black", lw=0.8)
            rel.set_ylabel(f"÷ {RANDOM_WALKS[0]}")
        else:
            rel.text(0.5, 0.5, f"{RANDOM_WALKS[0]} not run", ha="center", va="center",
                     transform=rel.transAxes)
        rel.grid(alpha=0.3)
        rel.set_xlabel(xlabel)
        ax.set_title(label, fontsize=9)
        ax.set_ylabel("average AoI (mean_aoi)")
        ax.grid(alpha=0.3)
    figure_legend(fig, grid[0])
    fig.suptitle(title)
    return fig


def paper_figures(res: Results) -> list[tuple[str, str, Figure | None]]:
    """(name, caption, figure or None) for Figs. 2, 3, 5, 6 and 7."""

    def base(dirs: int, u: int) -> Callable[[Instance], bool]:
        return lambda i: (i.directions == dirs and i.n_uav == u and i.n_devices == 5
                          and default_radius(i))

    out = []
    for fig_no, dirs in ((2, 5), (3, 9)):
        panels = [(f"{dirs} directions, U = {u}", select(res, base(dirs, u))) for u in (1, 2)]
        out.append((
            f"fig{fig_no}",
            f"Fig. {fig_no}: mean AoI vs slot, {dirs}-direction model, D = 5, U = 1 and 2 "
            "(mean over seeds). Black: random walk (solid: max-age schedule, dashed: uniform "
            "schedule); red: DQN; grey dotted: the lower bound on the time-averaged AoI.",
            trace_figure(res, f"Fig. {fig_no} — mean AoI vs slot ({dirs} directions)",
                         "aoi_trace", panels, "mean AoI over devices", bound=True),
        ))
    fig5 = [(f"9 directions, U = {u}",
             select(res, lambda i, u=u: i.directions == 9 and i.n_uav == u and default_radius(i)))
            for u in (1, 2)]
    out.append((
        "fig5",
        "Fig. 5: average AoI over the episode vs number of devices D, 9-direction model, "
        "U = 1 and 2.",
        sweep_figure(res, "Fig. 5 — average AoI vs number of devices", fig5,
                     lambda i: i.n_devices, "number of devices D"),
    ))
    fig6 = [(f"5 directions, U = {u}, D = 8",
             select(res, lambda i, u=u: i.directions == 5 and i.n_uav == u and i.n_devices == 8))
            for u in (1, 2)]
    out.append((
        "fig6",
        "Fig. 6: average AoI vs coverage radius (set through the transmit power), 5-direction "
        "model, 8 devices.",
        sweep_figure(res, "Fig. 6 — average AoI vs coverage radius", fig6,
                     lambda i: float(np.mean(i.coverage_radius_m)), "coverage radius R (m)"),
    ))
    panels7 = [(f"{d} directions, U = 2", select(res, base(d, 2))) for d in (5, 9)]
    out.append((
        "fig7",
        "Fig. 7: mean battery level (quanta, mean over UAVs and seeds) vs slot, 2 UAVs, "
        "5 devices, 5 and 9 directions.",
        trace_figure(res, "Fig. 7 — battery level vs slot", "energy_trace", panels7,
                     "battery level (quanta)", bound=False),
    ))
    return out


# ---------------------------------------------------------------------------------------------
# Cross-instance comparisons


def performance_profile(comp, res: Results) -> Figure | None:
    """Dolan–Moré profile under `RANKING_RULE`: over the instances where each solver applies,
    the share on which its weighted AoI is within a factor tau of the best solver's there; an
    instance where it applies but has no plan stays in the share and is within no factor (the
    rule ranks it last). The legend gives the instance count of a solver that does not apply
    everywhere and its failures; one that applies nowhere is listed there but not drawn."""
    pivot = comp.pivot_table(index="instance", columns="solver", values="weighted_aoi",
                             aggfunc="mean", dropna=False)
    if pivot.empty:
        return None
    where = comp.assign(applies=applies(comp)).pivot_table(
        index="instance", columns="solver", values="applies", aggfunc="any", fill_value=False)
    cols = [s for s in res.solvers if s in pivot.columns]
    pivot, where = pivot.reindex(columns=cols), where.reindex(index=pivot.index, columns=cols)
    # A failure is +inf, as in the ranking: in the denominator, never within a factor tau.
    ratio = pivot.div(pivot.min(axis=1), axis=0).fillna(np.inf)
    finite = ratio.replace(np.inf, np.nan).max().max()
    top = max(1.05, float(finite) * 1.1 if not math.isnan(finite) else 2.0)
    taus = np.concatenate([[1.0], np.geomspace(1.0, top, 200)])
    fig, ax = plt.subplots(figsize=(8.0, 4.2), layout="constrained")
    others = _others(res)
    n = len(ratio)
    for solver in cols:
        mask = where[solver].fillna(False).astype(bool).to_numpy()
        k = int(mask.sum())
        if k == 0:
            ax.plot([], [], color="none", label=f"{solver}: n/a on all {n}, not ranked")
            continue
        r = ratio[solver].to_numpy()[mask]
        rho = [(r <= t + 1e-12).mean() for t in taus]
        failed = int(np.isinf(r).sum())
        notes = ([f"{k} of {n}; {n - k} n/a"] if k < n else []) + (
            [f"{failed} of {k} without a plan"] if failed else [])
        label = solver + (f" ({'; '.join(notes)})" if notes else "")
        ax.step(taus, rho, where="post", label=label, **style(solver, others))
    ax.set_xscale("log", base=2)
    ax.set_xlabel("τ (weighted AoI within a factor τ of the best)")
    ax.set_ylabel("share of the instances where it applies")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"Performance profile of weighted AoI over {n} instances")
    ax.grid(alpha=0.3)
    figure_legend(fig, ax)
    return fig


def energy_scatter(comp, res: Results) -> Figure | None:
    """weighted AoI against mean_final_energy, one point per (instance, solver), per set."""
    ok = comp[comp["weighted_aoi"].notna()]
    fams = list(dict.fromkeys(ok["set"]))
    if not fams:
        return None
    ncol = min(4, len(fams))
    nrow = math.ceil(len(fams) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.3 * ncol + 1.6, 3.6 * nrow), squeeze=False,
                             layout="constrained")
    others = _others(res)
    for k, fam in enumerate(fams):
        ax = axes[k // ncol][k % ncol]
        g = ok[ok["set"] == fam]
        for solver in res.solvers:
            s = g[g["solver"] == solver]
            if len(s):
                st = style(solver, others)
                ax.scatter(s["mean_final_energy"], s["weighted_aoi"], s=18, color=st["color"],
                           marker="s" if solver in RANDOM_WALKS else "o", label=solver,
                           alpha=0.8)
        ax.set_title(f"{fam} ({g['instance'].nunique()} instances)", fontsize=9)
        ax.set_xlabel("mean final energy (quanta) →better")
        ax.set_ylabel("weighted AoI ←better")
        ax.grid(alpha=0.3)
    for k in range(len(fams), nrow * ncol):
        axes[k // ncol][k % ncol].axis("off")
    figure_legend(fig, axes)
    fig.suptitle("Weighted AoI vs remaining energy per instance set")
    return fig


# ---------------------------------------------------------------------------------------------
# Trajectory maps


def choose_map_instances(res: Results, limit: int = 4) -> list[str]:
    """One instance per set (the one with most UAVs, then devices), up to `limit`."""
    picked: dict[str, str] = {}
    ok = res.ok()
    for name in ok["instance"].unique():
        inst = res.instances.get(name)
        if inst is None:
            continue
        fam = ok.loc[ok["instance"] == name, "set"].iloc[0]
        cur = picked.get(fam)
        if cur is None or (inst.n_uav, inst.n_devices) > (res.instances[cur].n_uav,
                                                          res.instances[cur].n_devices):
            picked[fam] = name
    return list(picked.values())[:limit]


def _draw_world(ax, inst: Instance) -> None:
    t = inst.tables
    half = inst.n * inst.cell_m / 2
    for k in range(inst.n + 1):
        z = -half + k * inst.cell_m
        ax.plot([z, z], [-half, half], color="0.88", lw=0.5, zorder=0)
        ax.plot([-half, half], [z, z], color="0.88", lw=0.5, zorder=0)
    dep = t.cell_xy[t.depot_cell]
    ax.scatter(dep[:, 0], dep[:, 1], marker="s", s=60, color="tab:green", label="depot",
               zorder=3)
    ax.scatter([0], [0], marker="*", s=140, color="gold", edgecolor="k", label="BS", zorder=4)
    dev = t.cell_xy[t.device_cell]
    ax.scatter(dev[:, 0], dev[:, 1], marker="D", s=25, color="tab:blue", label="device",
               zorder=3)
    for (x, y), r in zip(dev, inst.coverage_radius_m, strict=True):
        ax.add_patch(plt.Circle((x, y), r, fill=False, color="tab:blue", alpha=0.25, lw=0.8))
    ax.set_xlim(-half - 0.2 * inst.cell_m, half + 0.2 * inst.cell_m)
    ax.set_ylim(-half - 0.2 * inst.cell_m, half + 0.2 * inst.cell_m)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)


def trajectory_map(res: Results, name: str) -> Figure | None:
    """Every solver's plan on one instance (lowest seed with a plan), re-simulated: paths
    coloured by time, switches to returning (x) and landings (v) marked."""
    inst = res.instances.get(name)
    if inst is None:
        return None
    plans = [(s, plan_of(res, name, s)) for s in res.solvers]
    plans = [(s, p) for s, p in plans if p is not None]
    if not plans:
        return None
    ncol = min(4, len(plans))
    nrow = math.ceil(len(plans) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.9 * ncol + 1.0, 3.9 * nrow + 0.6),
                             squeeze=False, layout="constrained")
    xy = inst.tables.cell_xy
    norm = plt.Normalize(0, inst.horizon)
    for k, (solver, pj) in enumerate(plans):
        ax = axes[k // ncol][k % ncol]
        _draw_world(ax, inst)
        traj = simulate_plan(inst, validate_plan(inst, pj, source=f"<{solver} plan>"))
        for u in range(inst.n_uav):
            # Small per-UAV offset so that overlapping paths stay visible.
            off = (u - (inst.n_uav - 1) / 2) * 0.08 * inst.cell_m
            p = xy[traj.pos[0, :, u]] + off
            segs = np.stack([p[:-1], p[1:]], axis=1)
            lc = LineCollection(segs, cmap="viridis", norm=norm, lw=1.8, zorder=5)
            lc.set_array(np.arange(inst.horizon))
            ax.add_collection(lc)
            ax.scatter(*p[0], marker="o", s=30, color="k", zorder=6)
            sw = np.nonzero(traj.switched[0, :, u])[0]
            if len(sw):
                ax.scatter(p[sw, 0], p[sw, 1], marker="x", s=45, color="tab:red", zorder=7,
                           label="returns" if u == 0 else None)
            land = np.nonzero(traj.mode[0, :, u] == LANDED)[0]
            if len(land):
                ax.scatter(*p[land[0]], marker="v", s=70, color="tab:red", edgecolor="k",
                           zorder=7, label="lands" if u == 0 else None)
        row = res.ok()
        sc = row[(row["instance"] == name) & (row["solver"] == solver)]["weighted_aoi"].mean()
        ax.set_title(f"{solver}\nweighted AoI {sc:.2f}", fontsize=8)
    for k in range(len(plans), nrow * ncol):
        axes[k // ncol][k % ncol].axis("off")
    figure_legend(fig, axes, where="below", ncol=6)
    sm = plt.cm.ScalarMappable(norm=norm, cmap="viridis")
    fig.colorbar(sm, ax=[a for row_ in axes for a in row_], shrink=0.6, label="slot")
    fig.suptitle(f"Trajectories on {name} (U={inst.n_uav}, D={inst.n_devices}, "
                 f"{inst.directions} directions)", fontsize=10)
    return fig
