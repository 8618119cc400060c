"""ppo-general on the city-scale rungs against random-walk and greedy-max-age (issue 16 item 4).

Each cell runs in a fresh process (peak RSS is that cell's) on an instance built as
`planner_speed.py` builds it (`instance_doc`: 16 depots on a 4 x 4 lattice, a battery of 4n or
8n quanta), with the device placement seed `--device-seeds` and, with `--variant five`, five
depots (quadrant centres and the centre), weights 1 and a battery of 6 T quanta (no UAV lands:
the horizon, not the battery, bounds the plan; more UAVs than depots, so packs leave each
depot). random-walk is scored on seeds 0..3 (mean and best). Prints weighted AoI, wall s,
peak MiB and status per cell, and the load average (refuses to start above 1.5 unless
`--allow-load`, which the output then states).

    .venv/bin/python benchmarks/drl_scale.py --sizes 101x101-9 --limits 10,30,60
    .venv/bin/python benchmarks/drl_scale.py --variant five --device-seeds 0,1 --limits 30
    .venv/bin/python benchmarks/drl_scale.py --code /path/to/other/checkout   # before / after

`--option KEY=VALUE` (repeatable, JSON values) goes to ppo-general, e.g. `candidates=0`.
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from common import add_allow_load, print_rows_end, start_guard  # noqa: E402


def build(size: str, variant: str, device_seed: int) -> Any:
    """The instance of one cell (module docstring)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from planner_speed import SIZES, instance_doc

    from aoibench.problem import parse_instance

    n, uavs, devices, horizon, dirs = SIZES[size]
    doc = instance_doc(n, uavs, devices, horizon, dirs)
    doc["devices"]["seed"] = device_seed
    doc["name"] += f"-s{device_seed}"
    if variant == "five":
        a, m, b = n // 4, n // 2, 3 * n // 4
        doc["name"] += "-five"
        doc["depots"] = [[a, a], [b, a], [m, m], [a, b], [b, b]]
        doc["devices"]["weights"] = [1] * devices
        doc["energy"] = {"battery_j": 50.0 * 6 * horizon, "quanta": 6 * horizon}
    return parse_instance(doc)


def one(size: str, variant: str, device_seed: int, solver: str, limit: float | None,
        options: dict[str, Any]) -> dict[str, Any]:
    """Solve one cell in this process."""
    from aoibench.problem import evaluate
    from aoibench.solvers.registry import make_solver

    inst = build(size, variant, device_seed)
    inst.tables  # noqa: B018 (built before the clock, as planner_speed.py does)
    seeds = range(4) if solver == "random-walk" else [0]
    scores, walls, res = [], [], None
    for seed in seeds:
        t = time.perf_counter()
        res = make_solver(solver, **(options if solver == "ppo-general" else {})).solve(
            inst, seed=seed, time_limit_s=limit)
        walls.append(time.perf_counter() - t)
        scores.append(float(evaluate(inst, res.plan).weighted_aoi))
    assert res is not None
    keep = ("rounds", "candidates", "sequential", "stopped_at_slot")
    return {"size": size, "variant": variant, "device_seed": device_seed, "solver": solver,
            "limit_s": limit, "weighted_aoi": sum(scores) / len(scores),
            "best": min(scores), "wall_s": max(walls), "status": res.status,
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "meta": {k: res.meta[k] for k in keep if k in res.meta}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="101x101-9,101x101-5")
    ap.add_argument("--variant", default="lattice", choices=("lattice", "five"))
    ap.add_argument("--device-seeds", default="0")
    ap.add_argument("--limits", default="30", help="ppo-general time limits, s")
    ap.add_argument("--solvers", default="ppo-general,random-walk,greedy-max-age")
    ap.add_argument("--option", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--code", type=Path, default=ROOT, help="checkout whose aoibench runs")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    add_allow_load(ap)
    args = ap.parse_args()
    options = {k: json.loads(v) for k, v in (o.split("=", 1) for o in args.option)}
    if args.one:
        cell = json.loads(args.one)
        print(json.dumps(one(**cell, options=options)))
        return
    start = start_guard(args)
    env = {**os.environ, "PYTHONPATH": str(args.code.resolve())}
    rows = []
    for size in args.sizes.split(","):
        for seed in map(int, args.device_seeds.split(",")):
            for solver in args.solvers.split(","):
                limits = args.limits.split(",") if solver == "ppo-general" else ["30"]
                for limit in map(float, limits):
                    cell = {"size": size, "variant": args.variant, "device_seed": seed,
                            "solver": solver, "limit": limit}
                    cmd = [sys.executable, __file__, "--one", json.dumps(cell),
                           *(f"--option={o}" for o in args.option)]
                    out = subprocess.run(cmd, check=True, capture_output=True, text=True,
                                         env=env)
                    row = json.loads(out.stdout.splitlines()[-1])
                    rows.append(row)
                    if not args.json:
                        print(f"{size:10} {args.variant:7} s{seed} {solver:15} "
                              f"limit {limit:4.0f}  w_aoi {row['weighted_aoi']:9.1f} "
                              f"(best {row['best']:9.1f})  wall {row['wall_s']:6.2f} s  "
                              f"peak {row['peak_rss_mib']:7.1f} MiB  {row['status']:8} "
                              f"{json.dumps(row['meta'])}", flush=True)
    print_rows_end(rows, start, args.allow_load, args.json)


if __name__ == "__main__":
    main()
