"""Solve times of the exact planners (dp, milp with HiGHS, cpsat) on the tiny instances.

    .venv/bin/python benchmarks/exact.py            # table
    .venv/bin/python benchmarks/exact.py --json     # one JSON object per line
    .venv/bin/python benchmarks/exact.py --instances 'instances/tiny/*u1*.yaml' --repeat 3

Each time is the wall time of `solver.solve` (model building included, best of --repeat).
The report uses it to compare HiGHS and CP-SAT as engines on the same model. Each row records
the 1-minute load average after its solves (`load_1m`), and the table ends with the load it was
measured under; above a load of 1.5 the script refuses to run unless `--allow-load` is given
(then the output says so).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import add_allow_load, load_line, start_guard  # noqa: E402

from aoibench.problem import evaluate, load_instance  # noqa: E402
from aoibench.problem.bounds import lower_bound  # noqa: E402
from aoibench.solvers.base import NotApplicable  # noqa: E402
from aoibench.solvers.registry import make_solver  # noqa: E402

SOLVERS = ("dp", "milp", "cpsat")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", default="instances/tiny/*.yaml")
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--time-limit", type=float, default=120.0)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    add_allow_load(ap)
    args = ap.parse_args()
    start_guard(args)
    rows = []
    for path in sorted(glob.glob(args.instances)):
        inst = load_instance(path)
        lb = lower_bound(inst).weighted_aoi
        for name in args.solvers.split(","):
            best, res, msg = float("inf"), None, ""
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                try:
                    res = make_solver(name).solve(inst, time_limit_s=args.time_limit)
                except NotApplicable as exc:
                    msg = str(exc)
                    break
                best = min(best, time.perf_counter() - t0)
            row = {"instance": inst.name, "solver": name, "lower_bound": lb}
            if res is None:
                row.update(status="n/a", message=msg)
            else:
                row.update(
                    status=res.status, wall_s=best,
                    weighted_aoi=evaluate(inst, res.plan).weighted_aoi,
                    objective=res.meta.get("objective"), gap=res.meta.get("gap"),
                    n_vars=res.meta.get("n_vars"), states=res.meta.get("states"),
                )
            row.update(load_1m=round(os.getloadavg()[0], 2), allow_load=args.allow_load)
            rows.append(row)
            if args.json:
                print(json.dumps(row), flush=True)
    if args.json:
        return
    print(f"{'instance':30s} {'solver':6s} {'status':8s} {'wall_s':>8s} {'weighted_aoi':>12s} "
          f"{'bound':>8s} {'size':>8s} {'load':>5s}")
    for r in rows:
        size = r.get("n_vars") or r.get("states") or ""
        wall = f"{r['wall_s']:8.2f}" if "wall_s" in r else f"{'-':>8s}"
        aoi = f"{r['weighted_aoi']:12.4f}" if "weighted_aoi" in r else f"{'-':>12s}"
        print(f"{r['instance']:30s} {r['solver']:6s} {r['status']:8s} {wall} {aoi} "
              f"{r['lower_bound']:8.4f} {size!s:>8s} {r['load_1m']:5.2f}")
    print(load_line([r["load_1m"] for r in rows], args.allow_load))


if __name__ == "__main__":
    main()
