"""Seconds and peak memory of the closed-loop planners on large grids (issue 16 targets).

Builds, with `aoibench.problem.parse_instance`, the instances below (depots spread over the
area as a list, a battery that lets a UAV cross the grid at the default per-slot costs), and
solves each with every planner in a fresh process, printing the solve's wall seconds (the
geometry tables included; the instance's own `Tables` are built before the clock starts and
reported apart) and the process's peak RSS.

    .venv/bin/python benchmarks/planner_speed.py                   # all sizes, 4 planners
    .venv/bin/python benchmarks/planner_speed.py --sizes 51x51-9 --solvers tour --json

Targets: <= 1 s on 51x51 / U 8 / D 100 / T 300; <= 10 s and <= 2 GB on 101x101 / U 16 /
D 500 / T 600 (5 and 9 directions). Refuses to start above a load average of 1.5 unless
`--allow-load` (the output then says so) and prints the load beside the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import add_allow_load, print_rows_end, start_guard  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SOLVERS = ("greedy-max-age", "max-weight", "whittle", "tour")
#: name -> (grid side, UAVs, devices, horizon, directions)
SIZES = {
    "51x51-9": (51, 8, 100, 300, 9),
    "51x51-5": (51, 8, 100, 300, 5),
    "101x101-9": (101, 16, 500, 600, 9),
    "101x101-5": (101, 16, 500, 600, 5),
}


def instance_doc(n: int, uavs: int, devices: int, horizon: int, directions: int
                 ) -> dict[str, Any]:
    """A grid of n x n 100 m cells with a depot every ~n/4 cells each way (a list) and a
    battery of (4 n) quanta at the default 50 J a quantum: enough to cross the grid and
    come back at 3 quanta a move (5 directions: corner to corner is 2(n - 1) moves)."""
    step = max(1, (n - 1) // 4)
    ticks = list(range(step // 2, n, step))
    depots = [[i, j] for j in ticks for i in ticks]
    quanta = 4 * n if directions == 9 else 8 * n
    return {"name": f"speed-{n}x{n}-u{uavs}-d{devices}-t{horizon}-{directions}dir",
            "grid": {"size": n, "cell_m": 100}, "horizon": horizon, "directions": directions,
            "uav": {"count": uavs}, "depots": depots,
            "devices": {"count": devices, "seed": 0, "coverage_radius_m": 250.0,
                        "weights": [1 + (k % 5) for k in range(devices)]},
            "energy": {"battery_j": 50.0 * quanta, "quanta": quanta}}


def one(size: str, solver: str, time_limit: float | None) -> dict[str, Any]:
    """Solve in this process (a fresh one per cell, so peak RSS is this cell's)."""
    from aoibench.problem import evaluate, parse_instance
    from aoibench.solvers.registry import make_solver

    t0 = time.perf_counter()
    inst = parse_instance(instance_doc(*SIZES[size]))
    inst.tables  # noqa: B018 (built before the clock: every consumer shares them)
    t1 = time.perf_counter()
    res = make_solver(solver).solve(inst, seed=0, time_limit_s=time_limit)
    t2 = time.perf_counter()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB -> MiB on Linux
    return {"size": size, "solver": solver, "tables_s": round(t1 - t0, 3),
            "solve_s": round(t2 - t1, 3), "peak_rss_mib": round(peak, 1),
            "status": res.status, "weighted_aoi": float(evaluate(inst, res.plan).weighted_aoi),
            "meta": {k: res.meta[k] for k in ("stopped_at_slot",) if k in res.meta}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default=",".join(SIZES))
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--time-limit", type=float, default=None)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--one", nargs=2, metavar=("SIZE", "SOLVER"), help=argparse.SUPPRESS)
    add_allow_load(ap)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(*args.one, args.time_limit)))
        return
    start = start_guard(args)
    rows = []
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for size in args.sizes.split(","):
        for solver in args.solvers.split(","):
            cmd = [sys.executable, __file__, "--one", size, solver]
            if args.time_limit is not None:
                cmd += ["--time-limit", str(args.time_limit)]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
            row = json.loads(out.stdout.splitlines()[-1])
            rows.append(row)
            if not args.json:
                print(f"{row['size']:10} {row['solver']:15} tables {row['tables_s']:6.2f} s  "
                      f"solve {row['solve_s']:7.2f} s  peak {row['peak_rss_mib']:7.1f} MiB  "
                      f"{row['status']:8} w_aoi {row['weighted_aoi']:9.2f}", flush=True)
    print_rows_end(rows, start, args.allow_load, args.json)


if __name__ == "__main__":
    main()
