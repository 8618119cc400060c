"""Wall time and score of the heuristic planners against the random walk.

For every instance and solver it runs one solve through the harness cell (`solve_cell`, which
re-simulates the plan to score it) and prints the wall time, the weighted AoI, the ratio to
random-walk's weighted AoI (mean over `--seeds` seeds), overrides and mean final energy.

    .venv/bin/python benchmarks/planners.py                  # instances/hard/*.yaml
    .venv/bin/python benchmarks/planners.py FILES... --json  # one JSON object
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import add_allow_load, load_line, start_guard  # noqa: E402

from aoibench.harness.cell import solve_cell  # noqa: E402
from aoibench.problem import load_instance  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SOLVERS = ("greedy-max-age", "max-weight", "whittle", "tour")
BASELINE = "random-walk"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path)
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--seeds", type=int, default=5, help="random-walk seeds to average")
    ap.add_argument("--time-limit", type=float, default=None)
    ap.add_argument("--json", action="store_true")
    add_allow_load(ap)
    args = ap.parse_args()
    start = start_guard(args)
    files = args.files or sorted((ROOT / "instances" / "hard").glob("*.yaml"))

    rows = []
    for f in files:
        inst = load_instance(f)
        base = [solve_cell(inst, BASELINE, seed=s) for s in range(args.seeds)]
        base_aoi = statistics.mean(r["weighted_aoi"] for r in base)
        mean = {k: statistics.mean(r[k] for r in base) for k in ("overrides", "mean_final_energy")}
        rows.append(_row(inst.name, BASELINE, base_aoi, base_aoi,
                         statistics.mean(r["wall_s"] for r in base), mean))
        for name in args.solvers.split(","):
            r = solve_cell(inst, name, time_limit_s=args.time_limit)
            if r["status"] not in ("optimal", "feasible", "timeout"):
                raise SystemExit(f"{name} on {inst.name}: {r['status']} {r['message']}")
            rows.append(_row(inst.name, name, r["weighted_aoi"], base_aoi, r["wall_s"], r))

    names = [BASELINE, *args.solvers.split(",")]
    summary = {
        n: {
            "geomean_ratio_to_random_walk": statistics.geometric_mean(
                r["ratio_to_random_walk"] for r in rows if r["solver"] == n),
            "max_wall_s": max(r["wall_s"] for r in rows if r["solver"] == n),
        }
        for n in names
    }
    loads = [start, os.getloadavg()[0]]
    if args.json:
        print(json.dumps({"baseline": BASELINE, "baseline_seeds": args.seeds, "rows": rows,
                          "summary": summary, "load_1m": loads, "allow_load": args.allow_load},
                         indent=1))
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
    print(load_line(loads, args.allow_load))


def _row(inst: str, solver: str, aoi: float, base: float, wall: float, r: dict) -> dict:
    return {
        "instance": inst,
        "solver": solver,
        "wall_s": round(wall, 4),
        "weighted_aoi": aoi,
        "random_walk_weighted_aoi": base,
        "ratio_to_random_walk": aoi / base if base else 1.0,
        "overrides": r["overrides"],
        "mean_final_energy": r["mean_final_energy"],
    }


if __name__ == "__main__":
    main()
