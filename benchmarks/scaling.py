"""Scaling study: each solver's wall time and normalised score against instance size, where
each stops applying, and the simulator's UAV-slots/s at those sizes.

A ladder of instances from `aoibench generate` (radius 250 m, default battery, 9 directions)
grows every dimension together, from 5x5 / 1 UAV / 3 devices / T=20 up to 51x51 / 8 UAVs /
100 devices / T=300. Each solver runs once per rung through the harness (`aoibench run`, every
plan re-simulated) with a short budget; a cell without a plan is drawn at the top of its panel
with its status (n/a: the solver does not apply; timeout / killed: it ran past the budget or
out of memory). Size is `n^2 x U x T` (cells x UAVs x slots), a log axis.

    nice .venv/bin/python benchmarks/scaling.py                 # run, then write the report
    nice .venv/bin/python benchmarks/scaling.py --skip-run      # redraw from results/scaling

Writes reports/scaling/README.md, scaling.png and scaling.csv.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from simulator import rate  # benchmarks/simulator.py: the same throughput loop

from aoibench.fileio import atomic_write_text
from aoibench.problem import load_instance
from aoibench.problem.generate import GenSpec, write_instances

ROOT = Path(__file__).resolve().parents[1]
SOLVERS = "random-walk,greedy-max-age,max-weight,whittle,tour,dp,milp,cpsat,dqn"
#: (grid side, UAVs, devices, horizon) of each rung.
LADDER = ((5, 1, 3, 20), (11, 2, 10, 60), (21, 3, 25, 100), (31, 4, 50, 150),
          (41, 6, 75, 200), (51, 8, 100, 300))


def ladder_specs() -> list[GenSpec]:
    return [GenSpec(grid=n, uavs=u, devices=d, radius_m=250.0, horizon=t, directions=9,
                    battery=200, weights="1", seed=0) for n, u, d, t in LADDER]


def run_cells(files: list[Path], out: Path, time_limit: float, jobs: int) -> None:
    """Every solver on every rung through the harness (resumable: cached cells are kept)."""
    cmd = [sys.executable, "-m", "aoibench", "run", *map(str, files), "--solvers", SOLVERS,
           "--time-limit", f"{time_limit:g}", "--grace", "10", "--memory-limit", "4096",
           "--jobs", str(jobs), "--no-report", "--out", str(out)]
    print(" ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)


def sim_rate(path: Path, seconds: float) -> tuple[float, float]:
    """UAV-slots/s of the simulator on random plans: one copy, and a batch of 256 copies."""
    inst = load_instance(path)
    rng = np.random.default_rng(0)
    return rate(inst, 1, seconds, rng), rate(inst, 256, seconds, rng)


def table(out: Path, specs: list[GenSpec]) -> pd.DataFrame:
    t = pd.read_parquet(out / "results.parquet")
    size = {s.name: s.grid ** 2 * s.uavs * s.horizon for s in specs}
    t = t[t["instance"].isin(size)].copy()
    t["size"] = t["instance"].map(size)
    best = t[t["weighted_aoi"].notna()].groupby("instance")["weighted_aoi"].min()
    t["normalised"] = t["weighted_aoi"] / t["instance"].map(best)
    cols = ["instance", "size", "grid", "n_uav", "n_devices", "horizon", "solver", "seed",
            "status", "wall_s", "time_limit_s", "weighted_aoi", "normalised", "message"]
    return t[cols].sort_values(["size", "solver"]).reset_index(drop=True)


STATUS_MARK = {"n/a": ("s", "n/a: does not apply"), "timeout": ("X", "timeout: past budget"),
               "killed": ("v", "killed: memory / crash"), "error": ("D", "error")}


def figure(t: pd.DataFrame, sim: pd.DataFrame, path: Path, time_limit: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(14, 10))
    (wall, score), (where, thr) = axes
    solvers = list(dict.fromkeys(t["solver"]))
    sizes = sorted(t["size"].unique())
    cmap = plt.get_cmap("tab10")
    for k, s in enumerate(solvers):
        g = t[t["solver"] == s].sort_values("size")
        ok = g[g["weighted_aoi"].notna()]
        c = cmap(k % 10)
        wall.plot(ok["size"], ok["wall_s"].clip(lower=1e-3), "o-", color=c, label=s)
        bad = g[g["weighted_aoi"].isna()]
        wall.scatter(bad["size"], bad["wall_s"].clip(lower=1e-3), marker="x", color=c)
        score.plot(ok["size"], ok["normalised"], "o-", color=c, label=s)
        for _, r in g.iterrows():
            m = "o" if pd.notna(r["weighted_aoi"]) else STATUS_MARK.get(r["status"], ("$?$",))[0]
            where.scatter([sizes.index(r["size"])], [k], marker=m, s=70, color=c)
    wall.set(xscale="log", yscale="log", xlabel="size n²·U·T", ylabel="wall s",
             title=f"solver wall time (budget {time_limit:g} s per cell; x: no plan)")
    wall.legend(fontsize=7)
    score.set(xscale="log", yscale="log", xlabel="size n²·U·T",
              ylabel="weighted AoI ÷ best known on that rung (1 = best)",
              title="normalised score (cells with a plan)")
    where.set(yticks=range(len(solvers)), yticklabels=solvers, xticks=range(len(sizes)),
              xticklabels=[f"{n}²·U{u}\nT{h}" for n, u, _, h in LADDER[:len(sizes)]],
              title="where each solver applies (o: plan)", xlim=(-0.5, len(sizes) - 0.5))
    for m, label in [("o", "plan"), *STATUS_MARK.values()]:
        where.scatter([], [], marker=m, color="grey", label=label)
    where.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    thr.plot(sim["size"], sim["single"], "o-", label="one plan")
    thr.plot(sim["size"], sim["batched"], "s-", label="batch of 256")
    thr.set(xscale="log", yscale="log", xlabel="size n²·U·T", ylabel="UAV-slots / s",
            title="simulator throughput (random plans)")
    thr.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def limits(t: pd.DataFrame) -> list[str]:
    """Per solver: the largest rung it gave a plan on and the first one it did not."""
    lines = []
    for s, g in t.groupby("solver", sort=False):
        g = g.sort_values("size")
        ok = g[g["weighted_aoi"].notna()]
        bad = g[g["weighted_aoi"].isna()]
        last = ok["instance"].iloc[-1] if len(ok) else "none"
        if len(bad):
            r = bad.iloc[0]
            why = f"first without a plan: `{r['instance']}` ({r['status']}: {r['message'][:90]})"
        else:
            why = "a plan on every rung"
        lines.append(f"- **{s}**: largest with a plan `{last}`; {why}")
    return lines


def _md(df: pd.DataFrame) -> str:
    cols = list(df.columns)
    rows = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    rows += ["| " + " | ".join(str(v).replace("|", "/") for v in r) + " |"
             for r in df.itertuples(index=False)]
    return "\n".join(rows)


def readme(t: pd.DataFrame, sim: pd.DataFrame, time_limit: float, took_s: float | None) -> str:
    def cell(r: pd.Series) -> str:
        what = f"{r['normalised']:.3f}" if pd.notna(r["normalised"]) else r["status"]
        return f"{what} ({r['wall_s']:.1f} s)"

    cells = (t.assign(cell=t.apply(cell, axis=1))
             .pivot(index="instance", columns="solver", values="cell")
             .reindex(list(dict.fromkeys(t["instance"]))).reset_index())
    simt = sim.assign(single=sim["single"].map("{:,.0f}".format),
                      batched=sim["batched"].map("{:,.0f}".format))
    rungs = ", ".join(f"{n}x{n}/U{u}/D{d}/T{h}" for n, u, d, h in LADDER)
    took = f" The run took {took_s / 60:.1f} min of wall time." if took_s else ""
    return "\n\n".join([
        "# Scaling: cost and quality against instance size",
        f"Regenerate: `nice .venv/bin/python benchmarks/scaling.py` (instances from "
        f"`aoibench.problem.generate`, cells through `aoibench run --time-limit "
        f"{time_limit:g} --grace 10 --memory-limit 4096`, one seed each).{took} Rungs "
        f"(grid/UAVs/devices/horizon, radius 250 m, 200-quanta battery, 9 directions): "
        f"{rungs}. Size on the x axes is n²·U·T. The machine is 2 cores shared with other "
        "work, so wall times (and the simulator rates) are upper and lower figures "
        "respectively. Best known is the best plan any solver found on that rung: where only "
        "the random walk has a plan (the largest rung) it scores 1 by definition. DQN trains "
        "within the cell budget only: its "
        f"score is what {time_limit:g} s of training buys, not what it can reach.",
        "![scaling](scaling.png)",
        "## Where each solver stops applying",
        "\n".join(limits(t)),
        "## Normalised score (weighted AoI ÷ best plan found on that rung; 1 = best) and "
        "wall time",
        _md(cells),
        "## Simulator throughput (random plans, `simulate_batch`)",
        _md(simt[["instance", "size", "single", "batched"]].rename(
            columns={"single": "UAV-slots/s, one plan",
                     "batched": "UAV-slots/s, batch of 256"})),
        "Raw cells: `scaling.csv`.",
    ]) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "scaling")
    ap.add_argument("--report", type=Path, default=ROOT / "reports" / "scaling")
    ap.add_argument("--time-limit", type=float, default=20.0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--sim-seconds", type=float, default=1.0)
    ap.add_argument("--skip-run", action="store_true", help="redraw from an earlier run")
    args = ap.parse_args()
    specs = ladder_specs()
    files = write_instances(specs, args.out / "instances")
    t0 = time.perf_counter()
    if not args.skip_run:
        run_cells(files, args.out, args.time_limit, args.jobs)
    took_file = args.out / "scaling-run-seconds.txt"
    if not args.skip_run:
        atomic_write_text(took_file, f"{time.perf_counter() - t0:.1f}\n")
    took = float(took_file.read_text()) if took_file.exists() else None
    t = table(args.out, specs)
    sim = pd.DataFrame([
        {"instance": s.name, "size": s.grid ** 2 * s.uavs * s.horizon,
         **dict(zip(("single", "batched"), sim_rate(f, args.sim_seconds), strict=True))}
        for s, f in zip(specs, files, strict=True)])
    args.report.mkdir(parents=True, exist_ok=True)
    t.to_csv(args.report / "scaling.csv", index=False)
    sim.to_csv(args.report / "simulator.csv", index=False)
    figure(t, sim, args.report / "scaling.png", args.time_limit)
    atomic_write_text(args.report / "README.md", readme(t, sim, args.time_limit, took))
    print(f"wrote {args.report}/README.md, scaling.png, scaling.csv, simulator.csv")


if __name__ == "__main__":
    main()
