"""Solve times of the exact planners (dp, milp with HiGHS, cpsat) on the tiny instances.

    .venv/bin/python benchmarks/exact.py            # table
    .venv/bin/python benchmarks/exact.py --json     # one JSON object per line
    .venv/bin/python benchmarks/exact.py --instances 'instances/tiny/*u1*.yaml' --repeat 3

The cells run through the harness, as a user types it (printed first):

    aoibench run FILES --solvers dp,milp,cpsat --time-limit 120 --out OUT/r1 --no-report \\
        --jobs 1

so each time is the cell's `wall_s` under the timing contract of docs/harness.md: the
`solve()` call on a warm worker in its own forked process (model building included; imports
and other instance-independent warm-up once per worker before any clock, shown beside the
figures). `--repeat K` issues K such runs (OUT/r1 .. OUT/rK) and keeps each cell's best
time; runs are resumable, so a second call reuses the stored cells. One cell at a time by
default (`--jobs`): these times compare HiGHS and CP-SAT as engines on the same model. Each row
records the 1-minute load average after the run that measured it (`load_1m`: a cell an
earlier call stored keeps that call's; `--force` measures every cell again), and the table
ends with the load it was measured under; above a load of 1.5 the script refuses to run
unless `--allow-load` is given (then the output says so).
"""

from __future__ import annotations

import argparse
import glob
import json
import math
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

from aoibench.problem import load_instance  # noqa: E402
from aoibench.problem.bounds import lower_bound  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SOLVERS = ("dp", "milp", "cpsat")
PLAN = ("optimal", "feasible", "timeout")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", default="instances/tiny/*.yaml")
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--time-limit", type=float, default=120.0)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=1, help="cells at once (aoibench run --jobs)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "exact",
                    help="results folder of the runs (OUT/r1 .. OUT/rK)")
    ap.add_argument("--force", action="store_true", help="run stored cells again")
    ap.add_argument("--json", action="store_true")
    add_allow_load(ap)
    args = ap.parse_args()
    start_guard(args)
    files = [Path(p) for p in sorted(glob.glob(args.instances)
                                     or glob.glob(str(ROOT / args.instances)))]
    if not files:
        raise SystemExit(f"no instance matches {args.instances}")
    names = [s for s in args.solvers.split(",") if s]
    runs, frames = [], []
    for k in range(1, max(1, args.repeat) + 1):
        out = args.out / f"r{k}"
        runs.append(harness_run(harness_command(files, out, names, time_limit=args.time_limit,
                                                jobs=args.jobs, force=args.force),
                                quiet=args.json, allow_load=args.allow_load))
        df = read_results(out, ("n_vars", "states"))
        frames.append(df.assign(load_1m=df["load_end"]))
    bounds = {(inst := load_instance(f)).name: lower_bound(inst).weighted_aoi for f in files}

    rows = []
    for _, r in frames[0].iterrows():
        row = {"instance": r["instance"], "solver": r["solver"],
               "lower_bound": bounds.get(r["instance"])}
        if r["status"] not in PLAN:
            row.update(status=r["status"], message=r["message"])
        else:
            same = [f[(f["instance"] == r["instance"]) & (f["solver"] == r["solver"])].iloc[0]
                    for f in frames]
            best = min(same, key=lambda x: x["wall_s"])
            row.update(status=r["status"], wall_s=float(best["wall_s"]),
                       weighted_aoi=float(r["weighted_aoi"]), objective=_num(r["objective"]),
                       gap=_num(r["gap"]), n_vars=_num(r["n_vars"]), states=_num(r["states"]))
        loads = [f[(f["instance"] == r["instance"]) & (f["solver"] == r["solver"])]["load_1m"]
                 .iloc[0] for f in frames]
        loads = [float(x) for x in loads if x is not None and x == x]
        row.update(load_1m=round(max(loads), 2) if loads else None,
                   allow_load=bool(r["allow_load"]) if r["allow_load"] is not None
                   else args.allow_load)
        rows.append(row)
    warm = warm_up_text(frames[0], [run.warm_up for run in runs])
    if args.json:
        for row in rows:
            print(json.dumps(row), flush=True)
        return
    print(f"{'instance':30s} {'solver':6s} {'status':8s} {'wall_s':>8s} {'weighted_aoi':>12s} "
          f"{'bound':>8s} {'size':>8s} {'load':>5s}")
    for r in rows:
        size = r.get("n_vars") or r.get("states") or ""
        size = f"{size:g}" if isinstance(size, float) else size
        wall = f"{r['wall_s']:8.2f}" if "wall_s" in r else f"{'-':>8s}"
        aoi = f"{r['weighted_aoi']:12.4f}" if "weighted_aoi" in r else f"{'-':>12s}"
        load = f"{r['load_1m']:5.2f}" if r["load_1m"] is not None else f"{'-':>5s}"
        print(f"{r['instance']:30s} {r['solver']:6s} {r['status']:8s} {wall} {aoi} "
              f"{r['lower_bound']:8.4f} {size!s:>8s} {load}")
    print(CONTRACT.format(warm=warm))
    print(load_line([r["load_1m"] for r in rows if r["load_1m"] is not None], args.allow_load))


def _num(v: object) -> float | None:
    try:
        x = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return None if math.isnan(x) else x


if __name__ == "__main__":
    main()
