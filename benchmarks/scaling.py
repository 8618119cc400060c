"""Scaling study: each solver's wall time, peak memory and quality against the size of the
instance, where each stops applying, and the simulator's UAV-slots/s on every rung.

A ladder of instances from `aoibench generate` grows every dimension together, from 5x5 / 1 UAV
/ 3 devices / T 20 to 101x101 / 16 UAVs / 500 devices / T 600, plus a 201x201 / 32 UAVs / 2,000
devices / T 1,000 rung for the simulator, the random walk and the greedy family. Every rung
spreads its depots over the area (`--depots spread`: one per block, so no UAV starts far from
its part of the grid), gives a battery of 4·T quanta (a UAV can cross the area and back many
times; hovering the whole horizon, 5 quanta a slot, cannot), a 250 m coverage radius, weights
1..5 and 9 directions. Each solver runs once per rung through the harness (`aoibench run`, one
cell at a time, every plan re-simulated, the run's bound stored per instance): the cell's wall
time and its process's peak RSS (`peak_rss_mib`) against the work n²·U·T·D on log-log axes,
with the slope fitted over the rungs where the solver answered before its limit (an anytime
solver that uses its whole budget has no size slope to fit), and its weighted AoI against the
best plan of the rung, the random walk and the bound.

    .venv/bin/python benchmarks/scaling.py                  # run (resumable), then the report
    .venv/bin/python benchmarks/scaling.py --skip-run       # redraw from results/scaling
    .venv/bin/python benchmarks/scaling.py --rungs 5,11 --report /tmp/s   # a quick look

Refuses to start above a load average of 1.5 unless `--allow-load` (the report then says so).
Writes reports/scaling/README.md, scaling.png, scaling.csv and simulator.csv.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import add_allow_load, load_line, start_guard  # noqa: E402

from aoibench.fileio import atomic_write_text  # noqa: E402
from aoibench.problem.generate import GenSpec, write_instances  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SOLVERS = ("random-walk", "greedy-max-age", "max-weight", "whittle", "tour", "lns", "dp", "milp",
           "cpsat", "dqn", "ppo", "ppo-general")
#: The solvers of the 201x201 rung (issue 16: the simulator, the random walk, the greedy family).
BIG_SOLVERS = ("random-walk", "greedy-max-age", "max-weight", "whittle")
#: (grid side, UAVs, devices, horizon) of each rung; the last one runs BIG_SOLVERS only.
LADDER = ((5, 1, 3, 20), (11, 2, 10, 60), (21, 3, 25, 100), (31, 4, 50, 150),
          (51, 8, 100, 300), (71, 12, 250, 450), (101, 16, 500, 600), (201, 32, 2000, 1000))
BIG_GRID = 201
RUNS = ("ladder", "big")  # results folders under --out: the rungs, and the 201x201 rung
TRAJECTORY_BYTES = 2 << 30  # the simulator's full-trajectory batch is the largest within 2 GiB
BOUND_BUDGET = "60,3000"  # AOIBENCH_BOUND of the run: seconds, subgradient steps


def ladder_specs(grids: set[int] | None = None) -> list[GenSpec]:
    return [GenSpec(grid=n, uavs=u, devices=d, radius_m=250.0, horizon=t, directions=9,
                    battery=4 * t, weights="random", seed=0, depots="spread")
            for n, u, d, t in LADDER if grids is None or n in grids]


def work(s: GenSpec) -> int:
    """The x axis: n²·U·T·D (cells x UAVs x slots x devices)."""
    return s.grid ** 2 * s.uavs * s.horizon * s.devices


class LoadSampler:
    """The 1-minute load average every 15 s while the run goes on (the figures' conditions)."""

    def __init__(self) -> None:
        self.values = [os.getloadavg()[0]]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        while not self._stop.wait(15.0):
            self.values.append(os.getloadavg()[0])

    def __enter__(self) -> LoadSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.values.append(os.getloadavg()[0])


def run_cells(files: list[Path], solvers: tuple[str, ...], out: Path, time_limit: float) -> None:
    """The solvers on the rungs through the harness, one cell at a time (resumable: cached
    cells are kept), under the cells' 8 GB memory limit."""
    cmd = [sys.executable, "-m", "aoibench", "run", *map(str, files), "--solvers",
           ",".join(solvers), "--time-limit", f"{time_limit:g}", "--grace", "10",
           "--memory-limit", "8192", "--jobs", "1", "--no-report", "--out", str(out)]
    print(" ".join(cmd), flush=True)
    env = {**os.environ, "AOIBENCH_BOUND": BOUND_BUDGET}
    subprocess.run(cmd, check=True, cwd=ROOT, env=env)


def sim_rates(spec: GenSpec, path: Path, seconds: float) -> dict[str, float]:
    """UAV-slots/s of the simulator on random plans: one plan and the largest full-trajectory
    batch within 2 GiB (at most 256; `simulate_batch`), and 256 plans scored without keeping
    the trajectory (`weighted_aoi_batch`). Both go through the same `step`."""
    from aoibench.problem import load_instance, simulate_batch, weighted_aoi_batch

    inst = load_instance(path)
    inst.tables  # noqa: B018 (built once, outside the clock)
    rng = np.random.default_rng(0)
    # per copy: the stacked states and events, and the list they are stacked from
    per_copy = 2 * (spec.horizon + 1) * (9 * spec.devices + 40 * spec.uavs)
    traj_batch = int(max(1, min(256, TRAJECTORY_BYTES // per_copy)))

    def rate(fn, batch: int) -> float:
        t, u = inst.horizon, inst.n_uav
        moves = rng.integers(0, inst.directions, size=(batch, t, u))
        sched = rng.integers(0, inst.n_devices + 1, size=(batch, t, u))
        fn(inst, moves[:1], sched[:1])  # warm-up
        done, t0 = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - t0) < seconds or done == 0:
            fn(inst, moves, sched)
            done += batch * t * u
        return done / elapsed

    return {"single": rate(simulate_batch, 1), "trajectory_batch": traj_batch,
            "trajectory": rate(simulate_batch, traj_batch),
            "scores_256": rate(weighted_aoi_batch, 256)}


def table(out: Path, specs: list[GenSpec]) -> pd.DataFrame:
    """The cells of both runs (each run's table holds its own cells), with the ratios."""
    t = pd.concat([pd.read_parquet(out / part / "results.parquet") for part in RUNS
                   if (out / part / "results.parquet").exists()], ignore_index=True)
    by_name = {s.name: s for s in specs}
    t = t[t["instance"].isin(by_name)].copy()
    t["work"] = t["instance"].map(lambda n: work(by_name[n]))
    t["rung"] = t["instance"].map(lambda n: f"{by_name[n].grid}²·U{by_name[n].uavs}"
                                            f"·D{by_name[n].devices}·T{by_name[n].horizon}")
    has = t["weighted_aoi"].notna()
    best = t[has].groupby("instance")["weighted_aoi"].min()
    rw = t[has & (t["solver"] == "random-walk")].groupby("instance")["weighted_aoi"].min()
    bound = t.groupby("instance")["best_bound"].max()
    t["vs_best"] = t["weighted_aoi"] / t["instance"].map(best)
    t["vs_random_walk"] = t["weighted_aoi"] / t["instance"].map(rw)
    t["vs_bound"] = t["weighted_aoi"] / t["instance"].map(bound)
    cols = ["rung", "instance", "work", "grid", "n_uav", "n_devices", "horizon", "solver",
            "status", "wall_s", "time_limit_s", "peak_rss_mib", "weighted_aoi", "vs_best",
            "vs_random_walk", "vs_bound", "best_bound", "bound_budget", "message"]
    return t[cols].sort_values(["work", "solver"]).reset_index(drop=True)


MIN_WALL_S = 0.05  # below it a wall time is the process's floor, not the solver's growth


def slopes(t: pd.DataFrame, column: str) -> dict[str, float]:
    """Per solver, the log-log slope of `column` against the work over the rungs where it
    answered with a plan (for the wall time: before 60% of its limit) above the measurement's
    floor (wall at least MIN_WALL_S; peak RSS at least twice the smallest cell's, the bare
    forked process): at least three rungs, else no slope."""
    floor = {"wall_s": MIN_WALL_S, "peak_rss_mib": 2 * float(t["peak_rss_mib"].min())}[column]
    out = {}
    for s, g in t.groupby("solver", sort=False):
        early = (g["wall_s"] < 0.6 * g["time_limit_s"]) if column == "wall_s" else True
        ok = g[g["weighted_aoi"].notna() & early & (g[column] >= floor)]
        if len(ok) >= 3:
            out[s] = float(np.polyfit(np.log(ok["work"].astype(float)),
                                      np.log(ok[column].astype(float)), 1)[0])
    return out


STATUS_MARK = {"n/a": ("s", "n/a: does not apply"), "timeout": ("X", "timeout: cut at its limit"),
               "overtime": ("P", "overtime: killed at the deadline"),
               "killed": ("v", "killed: memory / crash"), "error": ("D", "error")}


def figure(t: pd.DataFrame, sim: pd.DataFrame, path: Path, time_limit: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(15, 16))
    (wall, rss), (score, gap), (where, thr) = axes
    solvers = list(dict.fromkeys(t["solver"]))
    works = sorted(t["work"].unique())
    rung_of = dict(zip(t["work"], t["rung"], strict=False))
    sw, sr = slopes(t, "wall_s"), slopes(t, "peak_rss_mib")
    cmap = plt.get_cmap("tab20")
    for k, s in enumerate(solvers):
        g = t[t["solver"] == s].sort_values("work")
        ok = g[g["weighted_aoi"].notna()]
        c = cmap(k % 20)
        lw = f" (slope {sw[s]:.2f})" if s in sw else ""
        lr = f" (slope {sr[s]:.2f})" if s in sr else ""
        wall.plot(ok["work"], ok["wall_s"].clip(lower=1e-3), "o-", color=c, label=s + lw)
        bad = g[g["weighted_aoi"].isna()]
        wall.scatter(bad["work"], bad["wall_s"].clip(lower=1e-3), marker="x", color=c)
        m = g[g["peak_rss_mib"].notna()]
        rss.plot(m["work"], m["peak_rss_mib"], "o-", color=c, label=s + lr)
        score.plot(ok["work"], ok["vs_best"], "o-", color=c, label=s)
        for _, r in g.iterrows():
            mk = "o" if pd.notna(r["weighted_aoi"]) else STATUS_MARK.get(r["status"], ("$?$",))[0]
            where.scatter([works.index(r["work"])], [k], marker=mk, s=70, color=c)
    wall.axhline(time_limit, color="grey", ls=":", lw=1)
    wall.set(xscale="log", yscale="log", xlabel="work n²·U·T·D", ylabel="wall s",
             title=f"wall time (limit {time_limit:g} s dotted; x: no plan)")
    rss.set(xscale="log", yscale="log", xlabel="work n²·U·T·D", ylabel="peak RSS MiB",
            title="peak memory of the cell's process (aoibench preloaded)")
    score.set(xscale="log", xlabel="work n²·U·T·D", yscale="log",
              ylabel="weighted AoI ÷ best plan on that rung (1 = best)",
              title="quality (cells with a plan)")
    for ax in (wall, rss, score):
        ax.legend(fontsize=7, ncol=2)
    per = rung_quality(t)
    x = per["work"].astype(float)
    gap.plot(x, per["best_vs_bound"], "o-", label="best plan ÷ bound (≥ 1)")
    gap.plot(x, per["random_walk_vs_best"], "s-", label="random walk ÷ best plan")
    gap.set(xscale="log", xlabel="work n²·U·T·D", ylabel="ratio",
            title="per rung: the best plan against the bound and the random walk")
    gap.legend(fontsize=8)
    where.set(yticks=range(len(solvers)), yticklabels=solvers, xticks=range(len(works)),
              xticklabels=[rung_of[w].replace("·", "\n") for w in works],
              title="where each solver applies (o: plan)", xlim=(-0.5, len(works) - 0.5))
    where.tick_params(axis="x", labelsize=7)
    for mk, label in [("o", "plan"), *STATUS_MARK.values()]:
        where.scatter([], [], marker=mk, color="grey", label=label)
    where.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    thr.plot(sim["work"], sim["single"], "o-", label="one plan")
    thr.plot(sim["work"], sim["trajectory"], "s-", label="full trajectory, batch ≤ 256 in 2 GiB")
    thr.plot(sim["work"], sim["scores_256"], "^-", label="scores only, batch 256")
    thr.axhline(1e6, color="grey", ls=":", lw=1)
    thr.set(xscale="log", yscale="log", xlabel="work n²·U·T·D", ylabel="UAV-slots / s",
            title="simulator throughput (random plans; dotted: 1 M)")
    thr.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def rung_quality(t: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for _, g in t.groupby("instance", sort=False):
        ok = g[g["weighted_aoi"].notna()]
        if not len(ok):
            continue
        b = ok.loc[ok["weighted_aoi"].idxmin()]
        rw = ok[ok["solver"] == "random-walk"]["weighted_aoi"]
        bound = g["best_bound"].max()
        budgets = sorted({x for x in g["bound_budget"] if x})
        rows.append({"rung": b["rung"], "work": b["work"], "best solver": b["solver"],
                     "best weighted AoI": round(float(b["weighted_aoi"]), 2),
                     "random_walk_vs_best": (float(rw.min() / b["weighted_aoi"])
                                             if len(rw) else np.nan),
                     "bound": round(float(bound), 2) if pd.notna(bound) else np.nan,
                     "best_vs_bound": (float(b["weighted_aoi"] / bound)
                                       if pd.notna(bound) and bound > 0 else np.nan),
                     "bound budget": ", ".join(budgets)})
    return pd.DataFrame(rows)


def limits(t: pd.DataFrame) -> list[str]:
    """Per solver: the largest rung it gave a plan on and the first one it did not."""
    lines = []
    for s, g in t.groupby("solver", sort=False):
        g = g.sort_values("work")
        ok = g[g["weighted_aoi"].notna()]
        bad = g[g["weighted_aoi"].isna()]
        last = ok["rung"].iloc[-1] if len(ok) else "none"
        if len(bad):
            r = bad.iloc[0]
            why = (f"without a plan on {', '.join(bad['rung'])}; first: {r['status']}: "
                   f"{r['message'][:110]}")
        else:
            why = "a plan on every rung it ran"
        cut = g[g["status"] == "timeout"]
        if len(cut):
            why += f"; cut at its limit with a plan on {', '.join(cut['rung'])}"
        lines.append(f"- **{s}**: largest with a plan {last}; {why}")
    return lines


def _md(df: pd.DataFrame) -> str:
    cols = list(df.columns)
    rows = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    rows += ["| " + " | ".join(str(v).replace("|", "/") for v in r) + " |"
             for r in df.itertuples(index=False)]
    return "\n".join(rows)


def readme(t: pd.DataFrame, sim: pd.DataFrame, time_limit: float, took_s: float | None,
           loads: list[float], allowed: bool) -> str:
    def cell(r: pd.Series) -> str:
        rss = f", {r['peak_rss_mib']:.0f} MiB" if pd.notna(r["peak_rss_mib"]) else ""
        what = f"{r['vs_best']:.3f}" if pd.notna(r["vs_best"]) else r["status"]
        if pd.notna(r["vs_best"]) and r["status"] == "timeout":
            what += " (cut)"
        return f"{what} ({r['wall_s']:.1f} s{rss})"

    cells = (t.assign(cell=t.apply(cell, axis=1))
             .pivot(index="rung", columns="solver", values="cell")
             .reindex(list(dict.fromkeys(t["rung"]))).reset_index().fillna("–"))
    per = rung_quality(t)
    perq = per.assign(
        random_walk_vs_best=per["random_walk_vs_best"].map("{:.3f}".format),
        best_vs_bound=per["best_vs_bound"].map(lambda x: "–" if pd.isna(x) else f"{x:.3f}"),
    ).rename(columns={"random_walk_vs_best": "random walk ÷ best",
                      "best_vs_bound": "best ÷ bound"}).drop(columns=["work"])
    sw, sr = slopes(t, "wall_s"), slopes(t, "peak_rss_mib")
    slope_rows = pd.DataFrame([{"solver": s, "wall-time slope": f"{sw[s]:.2f}" if s in sw else "–",
                                "peak-RSS slope": f"{sr[s]:.2f}" if s in sr else "–"}
                               for s in dict.fromkeys(t["solver"])])
    simt = sim.assign(**{c: sim[c].map("{:,.0f}".format)
                         for c in ("single", "trajectory", "scores_256")})
    simt = simt[["rung", "work", "single", "trajectory_batch", "trajectory", "scores_256"]].rename(
        columns={"single": "one plan", "trajectory_batch": "batch (trajectory)",
                 "trajectory": "full trajectory", "scores_256": "scores only, batch 256"})
    rungs = ", ".join(f"{n}x{n}/U{u}/D{d}/T{h}" for n, u, d, h in LADDER)
    took = f" The run took {took_s / 60:.1f} min of wall time." if took_s else ""
    return "\n\n".join([
        "# Scaling: cost and quality against instance size",
        f"Regenerate: `.venv/bin/python benchmarks/scaling.py` (instances from `aoibench "
        f"generate --depots spread --weights random --battery 4T`, cells through `aoibench run "
        f"--time-limit {time_limit:g} --grace 10 --memory-limit 8192 --jobs 1`, one seed, the "
        f"run's bound at AOIBENCH_BOUND={BOUND_BUDGET} (seconds, steps)).{took} Rungs "
        f"(grid/UAVs/devices/horizon; radius 250 m, a battery of 4·T quanta, depots spread "
        f"over the area, 9 directions): {rungs}; the {BIG_GRID}x{BIG_GRID} rung runs "
        f"{', '.join(BIG_SOLVERS)} only. Work on the x axes is n²·U·T·D. One cell at a time, "
        f"one core per solve. " + load_line(loads, allowed),
        "The load above 1 is the run's own: each instance's bound is computed in a child "
        "beside the cell. Best is the best plan any solver found on that rung (the exact "
        "solvers `dp`, `milp` and `cpsat` are compared where they apply, on the tiny "
        "instances: reports/tiny). `dqn` and `ppo` train on the "
        f"instance within the cell's {time_limit:g} s (what that budget buys, not what they "
        "can reach); `ppo-general` is the shipped policy trained on small instances "
        "(`uav-mixed`), never on these.",
        "![scaling](scaling.png)",
        "## Per rung: the best plan against the bound and the random walk",
        _md(perq),
        "## Where each solver stops applying",
        "\n".join(limits(t)),
        "## Weighted AoI ÷ best plan on the rung (1 = best), wall time and peak RSS",
        _md(cells),
        "## Fitted log-log slopes against n²·U·T·D",
        "Over the rungs where the solver answered with a plan (for the wall time: before 60% "
        f"of its limit) above the measurement's floor (wall time at least {MIN_WALL_S:g} s, "
        "peak RSS at least twice the smallest cell's: the bare forked process); three rungs "
        "at least. "
        "An anytime solver that spends its budget has no wall-time slope. The planners' "
        "work per slot is O(U·D) after O(n²·D) geometry, so against n²·U·T·D their slope is "
        "below 1.",
        _md(slope_rows),
        "## Simulator throughput (random plans, UAV-slots/s, one core)",
        "`simulate_batch` keeps every state (memory O(B·T·D): the batch is the largest "
        "within 2 GiB, at most 256); `weighted_aoi_batch` scores the same steps without "
        "keeping them.",
        _md(simt),
        "Raw cells: `scaling.csv`; simulator rates: `simulator.csv`.",
    ]) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "scaling")
    ap.add_argument("--report", type=Path, default=ROOT / "reports" / "scaling")
    ap.add_argument("--time-limit", type=float, default=30.0)
    ap.add_argument("--rungs", default=None, help="grid sides of the rungs to run (comma list)")
    ap.add_argument("--sim-seconds", type=float, default=2.0)
    ap.add_argument("--skip-run", action="store_true", help="redraw from an earlier run")
    add_allow_load(ap)
    args = ap.parse_args()
    grids = {int(x) for x in args.rungs.split(",")} if args.rungs else None
    specs = ladder_specs(grids)
    files = write_instances(specs, args.out / "instances")
    took_file, load_file = args.out / "scaling-run-seconds.txt", args.out / "scaling-load.txt"
    if not args.skip_run:
        start_guard(args)
        t0 = time.perf_counter()
        with LoadSampler() as sampler:
            small = [f for s, f in zip(specs, files, strict=True) if s.grid != BIG_GRID]
            big = [f for s, f in zip(specs, files, strict=True) if s.grid == BIG_GRID]
            if small:
                run_cells(small, SOLVERS, args.out / RUNS[0], args.time_limit)
            if big:
                run_cells(big, BIG_SOLVERS, args.out / RUNS[1], args.time_limit)
            sim = pd.DataFrame([{"rung": f"{s.grid}²·U{s.uavs}·D{s.devices}·T{s.horizon}",
                                 "work": work(s), **sim_rates(s, f, args.sim_seconds)}
                                for s, f in zip(specs, files, strict=True)])
        atomic_write_text(took_file, f"{time.perf_counter() - t0:.1f}\n")
        atomic_write_text(load_file, " ".join(f"{x:.2f}" for x in sampler.values)
                          + f"\n{args.allow_load}\n")
        sim.to_csv(args.out / "simulator.csv", index=False)
    took = float(took_file.read_text()) if took_file.exists() else None
    load_text = load_file.read_text().split("\n") if load_file.exists() else ["", "False"]
    loads = [float(x) for x in load_text[0].split()]
    sim = pd.read_csv(args.out / "simulator.csv")
    sim = sim[sim["work"].isin({work(s) for s in specs})]
    t = table(args.out, specs)
    args.report.mkdir(parents=True, exist_ok=True)
    t.to_csv(args.report / "scaling.csv", index=False)
    sim.to_csv(args.report / "simulator.csv", index=False)
    figure(t, sim, args.report / "scaling.png", args.time_limit)
    atomic_write_text(args.report / "README.md",
                      readme(t, sim, args.time_limit, took, loads, load_text[1] == "True"))
    print(f"wrote {args.report}/README.md, scaling.png, scaling.csv, simulator.csv")


if __name__ == "__main__":
    main()
