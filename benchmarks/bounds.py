"""Certified gaps: every lower bound against the best classical plan, per instance.

For every instance it computes each bound of `aoibench.problem.bounds` (value, method, seconds),
runs the classical planners through the harness cell (`solve_cell` re-simulates every plan),
and prints the best plan, best plan / best bound (the certified gap) and the wall times.

    .venv/bin/python benchmarks/bounds.py                        # instances/hard/*.yaml
    .venv/bin/python benchmarks/bounds.py --variants 2 --json    # + 2 device seeds per file
    .venv/bin/python benchmarks/bounds.py FILES... --solvers tour,lns --solver-time-limit 120
    .venv/bin/python benchmarks/bounds.py --scale [--scale-solvers greedy-max-age]
    .venv/bin/python benchmarks/bounds.py --exact [FILES...]     # bound / proven optimum

`--exact`: on instances dp proves (default instances/tiny), every bound (relaxation R, the
fleet bound, the pair bound and the coupled pair bound with one UAV, the window bound) divided
by dp's optimum, per instance and on mean: how tight each is where the optimum is known. A
quality figure: the bounds are computed to their stopping rules well inside
`--bound-time-limit` there.

`--scale`: the bounds at scale, on 51 x 51 / U8 / D100 / T300 within 60 s and 101 x 101 / U16 /
D500 / T600 within 300 s (default radio, battery and depots): wall time, relaxation R, the
fleet bound (and whether its budget cut it), peak memory, the machine's load average, and the
best plan of `--scale-solvers` for the bound <= plan check. Each instance runs in a fresh
process, so the peak memory is its own.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import add_allow_load, load_line, start_guard  # noqa: E402

from aoibench.harness.cell import solve_cell  # noqa: E402
from aoibench.problem import load_instance  # noqa: E402
from aoibench.problem.bounds import lower_bound

ROOT = Path(__file__).resolve().parents[1]
SOLVERS = ("greedy-max-age", "max-weight", "whittle", "tour", "random-walk")
VARIANT_DIR = Path("/tmp/aoibench-bound-variants")


def variants(files: list[Path], count: int) -> list[Path]:
    """Copies of each file with devices.seed replaced by 101.. (same grid, fleet, radius)."""
    VARIANT_DIR.mkdir(parents=True, exist_ok=True)
    out = []
    for f in files:
        doc = yaml.safe_load(f.read_text(encoding="utf-8"))
        for k in range(count):
            seed = 101 + k
            doc["devices"]["seed"] = seed
            doc["name"] = f"{f.stem}-s{seed}"
            path = VARIANT_DIR / f"{doc['name']}.yaml"
            path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
            out.append(path)
    return out


def measure(path: Path, solvers: list[str], solver_limit: float, bound_limit: float) -> dict:
    inst = load_instance(path)
    plans = {}
    for name in solvers:
        r = solve_cell(inst, name, time_limit_s=solver_limit)
        if r.get("weighted_aoi") is not None:
            plans[name] = (float(r["weighted_aoi"]), float(r["wall_s"]), r["status"])
    best_name = min(plans, key=lambda n: plans[n][0])
    t0 = time.perf_counter()
    lb = lower_bound(inst, time_limit_s=bound_limit, target=plans[best_name][0])
    return {
        "instance": inst.name,
        "bounds": [b.__dict__ for b in lb.bounds],
        "best_bound": lb.weighted_aoi,
        "bound_s": round(time.perf_counter() - t0, 2),
        "plans": {n: {"weighted_aoi": v, "wall_s": w, "status": s}
                  for n, (v, w, s) in plans.items()},
        "best_plan": plans[best_name][0],
        "best_solver": best_name,
        "ratio": plans[best_name][0] / lb.weighted_aoi if lb.weighted_aoi > 0 else None,
    }


#: (instance, bound budget, default planners for the bound <= plan check: greedy-max-age takes
#: ~1.5 min at 51 x 51 on the loaded 2-core machine and much longer at 101 x 101).
SCALE = (
    ({"name": "scale-51x51-u8-d100-t300", "grid": {"size": 51}, "horizon": 300,
      "uav": {"count": 8}, "devices": {"count": 100, "seed": 1}}, 60.0,
     "greedy-max-age,random-walk"),
    ({"name": "scale-101x101-u16-d500-t600", "grid": {"size": 101}, "horizon": 600,
      "uav": {"count": 16}, "devices": {"count": 500, "seed": 1}}, 300.0, "random-walk"),
)

_SCALE_CHILD = """
import json, os, resource, sys, time
from aoibench.problem import evaluate, load_instance
from aoibench.problem.bounds import lower_bound
from aoibench.solvers.registry import make_solver
path, budget, solvers = sys.argv[1], float(sys.argv[2]), sys.argv[3]
inst = load_instance(path)
inst.tables
load = " ".join(f"{x:.2f}" for x in os.getloadavg())
t0 = time.perf_counter()
lb = lower_bound(inst, time_limit_s=budget)
wall = time.perf_counter() - t0
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024
plans = {}
for name in filter(None, solvers.split(",")):
    t1 = time.perf_counter()
    plan = make_solver(name).solve(inst, seed=0, time_limit_s=budget).plan
    plans[name] = [evaluate(inst, plan).weighted_aoi, time.perf_counter() - t1]
print(json.dumps({"instance": inst.name, "budget_s": budget, "bound_s": wall,
                  "best_bound": lb.weighted_aoi, "method": lb.method,
                  "bounds": [[b.method, b.weighted_aoi, b.detail, b.seconds, b.budget_hit]
                             for b in lb.bounds],
                  "maxrss_mb_bound": rss, "plans": plans, "load_before": load,
                  "load_after": " ".join(f"{x:.2f}" for x in os.getloadavg())}))
"""


def scale(solvers: str | None, as_json: bool) -> None:
    import subprocess
    import tempfile

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for doc, budget, default in SCALE:
            f = Path(tmp) / f"{doc['name']}.yaml"
            f.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
            out = subprocess.run([sys.executable, "-c", _SCALE_CHILD, str(f), str(budget),
                                  default if solvers is None else solvers], check=True,
                                 capture_output=True, text=True).stdout
            row = json.loads(out.strip().splitlines()[-1])
            rows.append(row)
            if not as_json:
                r, fl = row["bounds"]
                plans = "  ".join(f"{n}={v:.1f} ({w:.0f}s)" for n, (v, w) in row["plans"].items())
                print(f"{row['instance']}: bound {row['best_bound']:.2f} in "
                      f"{row['bound_s']:.1f} s (budget {budget:g} s; load {row['load_before']})"
                      f"\n    relaxation-R {r[1]:.2f} ({r[3]:.1f} s)  fleet {fl[1]:.2f} "
                      f"({fl[3]:.1f} s{', cut by its budget' if fl[4] else ''}: {fl[2]})"
                      f"\n    peak memory {row['maxrss_mb_bound']} MB  plans: {plans or '-'}",
                      flush=True)
    if as_json:
        print(json.dumps(rows, indent=1))


def exact_ratios(files: list[Path], bound_limit: float) -> None:
    from aoibench.problem.coupledbound import coupled_bound
    from aoibench.problem.windowbound import window_bound
    from aoibench.solvers.dp import DynamicProgramming

    per: dict[str, list[float]] = {}
    for f in files:
        inst = load_instance(f)
        opt = DynamicProgramming().solve(inst).meta["objective"]
        lb = lower_bound(inst, time_limit_s=bound_limit)
        bounds = [*lb.bounds, window_bound(inst, time_limit_s=bound_limit)]
        if inst.n_uav == 1:
            bounds.append(coupled_bound(inst, time_limit_s=bound_limit))
        cells = []
        for b in bounds:
            if b.weighted_aoi is None:
                continue
            assert b.weighted_aoi <= opt + 1e-9, (f.name, b)  # a bound above the optimum: a bug
            ratio = b.weighted_aoi / opt if opt > 0 else 1.0
            per.setdefault(b.method, []).append(ratio)
            cells.append(f"{b.method} {ratio:.3f}")
        best = max(b.weighted_aoi for b in bounds if b.weighted_aoi is not None)
        per.setdefault("best", []).append(best / opt if opt > 0 else 1.0)
        print(f"{inst.name:34s} opt {opt:8.3f}  " + "  ".join(cells), flush=True)
    for method, ratios in per.items():
        print(f"mean bound / optimum, {method}: {statistics.fmean(ratios):.3f} "
              f"(min {min(ratios):.3f}, {len(ratios)} instances)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path)
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--solver-time-limit", type=float, default=120.0)
    ap.add_argument("--bound-time-limit", type=float, default=60.0)
    ap.add_argument("--variants", type=int, default=0, help="extra device seeds per file")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--scale", action="store_true", help="the bounds at scale (see above)")
    ap.add_argument("--exact", action="store_true", help="bounds / dp's optimum (see above)")
    ap.add_argument("--scale-solvers", default=None,
                    help="planners whose plans check the scale bounds ('' for none; default "
                         "greedy-max-age and random-walk at 51 x 51, random-walk at 101 x 101)")
    add_allow_load(ap)
    args = ap.parse_args()
    start = start_guard(args)
    if args.scale:
        scale(args.scale_solvers, args.json)
        print(load_line([start, os.getloadavg()[0]], args.allow_load),
              file=sys.stderr if args.json else sys.stdout)
        return
    if args.exact:
        exact_ratios(args.files or sorted((ROOT / "instances" / "tiny").glob("*.yaml")),
                     min(args.bound_time_limit, 10.0))
        return
    files = args.files or sorted((ROOT / "instances" / "hard").glob("*.yaml"))
    files = files + variants(files, args.variants)
    rows = []
    for f in files:
        row = measure(f, args.solvers.split(","), args.solver_time_limit, args.bound_time_limit)
        rows.append(row)
        if not args.json:
            per = "  ".join(
                f"{b['method']}={b['weighted_aoi']:.1f} ({b['seconds']:.0f}s"
                f"{', cut' if b['budget_hit'] else ''})" if b["weighted_aoi"] is not None
                else f"{b['method']}=refused" for b in row["bounds"])
            plans = "  ".join(f"{n}={p['weighted_aoi']:.1f} ({p['wall_s']:.0f}s)"
                              for n, p in row["plans"].items())
            print(f"{row['instance']:32s} {per}\n    {plans}\n    best plan "
                  f"{row['best_plan']:.1f} ({row['best_solver']})  ratio {row['ratio']:.3f}",
                  flush=True)
    ratios = [r["ratio"] for r in rows if r["ratio"]]
    summary = {"max_ratio": max(ratios), "geomean_ratio": statistics.geometric_mean(ratios)}
    loads = [start, os.getloadavg()[0]]
    if args.json:
        print(json.dumps({"rows": rows, "summary": summary, "load_1m": loads,
                          "allow_load": args.allow_load}, indent=1))
    else:
        print(f"max ratio {summary['max_ratio']:.3f}, geomean {summary['geomean_ratio']:.3f}")
        print(load_line(loads, args.allow_load))


if __name__ == "__main__":
    main()
