"""Solve times of the exact planners (dp, milp with HiGHS, cpsat) on the tiny instances.

    .venv/bin/python benchmarks/exact.py            # table
    .venv/bin/python benchmarks/exact.py --json     # one JSON object per line
    .venv/bin/python benchmarks/exact.py --instances 'instances/tiny/*u1*.yaml' --repeat 3

Each time is the wall time of `solver.solve` (model building included, best of --repeat).
The report uses it to compare HiGHS and CP-SAT as engines on the same model.
"""

from __future__ import annotations

import argparse
import glob
import json
import time

from aoibench.problem import evaluate, load_instance
from aoibench.problem.bounds import lower_bound
from aoibench.solvers.base import NotApplicable
from aoibench.solvers.registry import make_solver

SOLVERS = ("dp", "milp", "cpsat")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", default="instances/tiny/*.yaml")
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--time-limit", type=float, default=120.0)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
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
            rows.append(row)
            if args.json:
                print(json.dumps(row), flush=True)
    if args.json:
        return
    print(f"{'instance':30s} {'solver':6s} {'status':8s} {'wall_s':>8s} {'weighted_aoi':>12s} "
          f"{'bound':>8s} {'size':>8s}")
    for r in rows:
        size = r.get("n_vars") or r.get("states") or ""
        wall = f"{r['wall_s']:8.2f}" if "wall_s" in r else f"{'-':>8s}"
        aoi = f"{r['weighted_aoi']:12.4f}" if "weighted_aoi" in r else f"{'-':>12s}"
        print(f"{r['instance']:30s} {r['solver']:6s} {r['status']:8s} {wall} {aoi} "
              f"{r['lower_bound']:8.4f} {size!s:>8s}")


if __name__ == "__main__":
    main()
