"""Wall time and score of the heuristic planners against the random walk.

Runs every (instance, solver) cell through the harness, as a user types it:

    aoibench run FILES --solvers random-walk,greedy-max-age,max-weight,whittle,tour \\
        --seeds 5 --time-limit 60 --out OUT --no-report --jobs 2

(printed first; resumable: a second call reuses the stored cells and their recorded load,
`--force` measures them again), so each wall time is the
cell's `wall_s` under the timing contract of docs/harness.md (the `solve()` call on a warm
worker in its own forked process; warm-up once per worker, before any clock, shown beside the
figures), and each score the harness's re-simulation of the plan. It prints the wall time,
the weighted AoI, the ratio to random-walk's weighted AoI (mean over `--seeds` seeds; the
planners ignore the seed and run seed 0), overrides and mean final energy.

    .venv/bin/python benchmarks/planners.py                  # instances/hard/*.yaml
    .venv/bin/python benchmarks/planners.py FILES... --json  # one JSON object
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import (  # noqa: E402
    CONTRACT,
    add_allow_load,
    harness_command,
    harness_run,
    load_line,
    read_results,
    start_guard,
    warm_up_text,
)

ROOT = Path(__file__).resolve().parents[1]
SOLVERS = ("greedy-max-age", "max-weight", "whittle", "tour")
BASELINE = "random-walk"
PLAN = ("optimal", "feasible", "timeout")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path)
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--seeds", type=int, default=5, help="random-walk seeds to average")
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--jobs", type=int, default=2, help="cells at once (aoibench run --jobs)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "planners",
                    help="the run's results folder")
    ap.add_argument("--force", action="store_true", help="run stored cells again")
    ap.add_argument("--json", action="store_true")
    add_allow_load(ap)
    args = ap.parse_args()
    start_guard(args)
    files = args.files or sorted((ROOT / "instances" / "hard").glob("*.yaml"))
    names = [s for s in args.solvers.split(",") if s]
    run = harness_run(harness_command(files, args.out, [BASELINE, *names],
                                      time_limit=args.time_limit, jobs=args.jobs,
                                      seeds=args.seeds, force=args.force),
                      quiet=args.json, allow_load=args.allow_load)
    df = read_results(args.out)
    bad = df[~df["status"].isin(PLAN)]
    if len(bad):
        r = bad.iloc[0]
        raise SystemExit(f"{r['solver']} on {r['instance']}: {r['status']} {r['message']}")

    rows = []
    for inst, cells in df.groupby("instance", sort=False):
        base = cells[cells["solver"] == BASELINE]
        base_aoi = float(base["weighted_aoi"].mean())
        mean = {k: float(base[k].mean()) for k in ("overrides", "mean_final_energy")}
        rows.append(_row(str(inst), BASELINE, base_aoi, base_aoi, float(base["wall_s"].mean()),
                         mean))
        for name in names:
            r = cells[cells["solver"] == name].iloc[0]
            rows.append(_row(str(inst), name, float(r["weighted_aoi"]), base_aoi,
                             float(r["wall_s"]), r))

    summary = {
        n: {
            "geomean_ratio_to_random_walk": statistics.geometric_mean(
                r["ratio_to_random_walk"] for r in rows if r["solver"] == n),
            "max_wall_s": max(r["wall_s"] for r in rows if r["solver"] == n),
        }
        for n in [BASELINE, *names]
    }
    # each cell's load: that of the run that measured it (a stored cell keeps its own)
    loads = [*df["load_start"].dropna(), *df["load_end"].dropna()]
    allowed = args.allow_load or any(x is True for x in df["allow_load"])
    warm = warm_up_text(df, [run.warm_up])
    if args.json:
        print(json.dumps({"baseline": BASELINE, "baseline_seeds": args.seeds, "rows": rows,
                          "summary": summary, "command": run.shown, "warm_up": warm,
                          "load_1m": loads, "allow_load": allowed}, indent=1))
        return
    print(f"{'instance':34} {'solver':15} {'wall_s':>7} {'w_aoi':>9} {'/rw':>6} "
          f"{'overr':>5} {'energy':>6}")
    for r in rows:
        print(f"{r['instance']:34} {r['solver']:15} {r['wall_s']:7.2f} {r['weighted_aoi']:9.2f} "
              f"{r['ratio_to_random_walk']:6.3f} {r['overrides']:5g} {r['mean_final_energy']:6.1f}")
    print(f"\n{'solver':15} {'geomean /rw':>11} {'max wall_s':>10}   "
          f"(random-walk: mean of {args.seeds} seeds)")
    for n, v in summary.items():
        print(f"{n:15} {v['geomean_ratio_to_random_walk']:11.3f} {v['max_wall_s']:10.2f}")
    print(CONTRACT.format(warm=warm))
    print(load_line(loads, allowed))


def _row(inst: str, solver: str, aoi: float, base: float, wall: float, r) -> dict:
    return {
        "instance": inst,
        "solver": solver,
        "wall_s": round(wall, 4),
        "weighted_aoi": aoi,
        "random_walk_weighted_aoi": base,
        "ratio_to_random_walk": aoi / base if base else 1.0,
        "overrides": float(r["overrides"]),
        "mean_final_energy": float(r["mean_final_energy"]),
    }


if __name__ == "__main__":
    main()
