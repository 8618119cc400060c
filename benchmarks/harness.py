"""Harness throughput: where an isolated cell's time goes, and campaigns end to end.

The script refuses to start above a 1-minute load average of 1.5 unless `--allow-load` is
given (`common.machine_load`); each part records the load before and after it, and the output
ends with the load sentence of `common.load_line`.

Parts (each prints its figures with the machine's load average, `os.getloadavg()`):

- `cells`: cells per second of the same cheap cells solved in-process (`solve_cell`), in a
  spawned Python process each (`AOIBENCH_FORKSERVER=0`, the old way) and forked by the cell
  server (the default), with `run_isolated` one at a time; and the parts of one cell: Python
  start-up and imports, the instance load, the bound of its instance.
- `campaign`: `aoibench run FILES --solvers random-walk --seeds 4 --jobs 1 --no-report` over
  `--instances` generated small instances (bounds, cell and plan files and the table
  included), timed from the outside as a user runs it (`--jobs` sets its jobs); then
  `--seeds 8` into the same folder, whose 200 new cells find their instances' bounds stored.
- `ray` (with `--ray`): a campaign of `--ray-cells` cells or more (generated instances x
  random-walk, random-walk-uniform x seeds) on `--executor ray --jobs N`, Ray's start-up
  included.

    .venv/bin/python benchmarks/harness.py [--cells 16] [--instances 50] [--jobs 1] [--ray]
        [--ray-cells 2000] [--json] [--parts cells,campaign,ray] [--allow-load]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from common import add_allow_load, load_line, start_guard  # noqa: E402


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def generate(folder: Path, count: int) -> list[Path]:
    """`count` small instances (5x5 and 7x7 grids, 1-2 UAVs, 3-5 devices, T = 30)."""
    per = max(1, -(-count // 16))  # 16 combinations, `per` device placements each
    subprocess.run(
        [sys.executable, "-m", "aoibench", "generate", "--out", str(folder), "--grid", "5,7",
         "--uavs", "1,2", "--devices", "3,5", "--radius", "150", "--horizon", "30",
         "--directions", "5,9", "--seeds", str(per)],
        check=True, capture_output=True)
    return sorted(folder.glob("*.yaml"))[:count]


def part_cells(n: int, tmp: Path) -> dict:
    from aoibench.harness import isolate
    from aoibench.harness.cell import solve_cell
    from aoibench.harness.cells import load_sources, plan_cells
    from aoibench.problem.bounds import lower_bound

    f = tmp / "bench.yaml"
    f.write_text("name: bench\nhorizon: 60\ndevices: {count: 5}\n")
    insts = load_sources([f])
    cells = plan_cells(insts, ["random-walk"], seeds=n, time_limit_s=60.0)
    inst, src = insts[0]
    out: dict = {"load_before": load()}

    t0 = time.perf_counter()
    for c in cells:
        solve_cell(inst, c.solver, seed=c.seed, time_limit_s=c.time_limit_s, bound_check=False)
    out["in_process_cells_per_s"] = n / (time.perf_counter() - t0)

    os.environ[isolate.FORKSERVER_ENV] = "0"
    t0 = time.perf_counter()
    for c in cells:
        isolate.run_isolated(c.to_json())
    out["spawned_cells_per_s"] = n / (time.perf_counter() - t0)
    del os.environ[isolate.FORKSERVER_ENV]

    t0 = time.perf_counter()
    isolate.run_isolated(cells[0].to_json())  # starts the server
    out["forkserver_start_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    for c in cells:
        isolate.run_isolated(c.to_json())
    out["forked_cells_per_s"] = n / (time.perf_counter() - t0)

    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import aoibench.harness.cell, "
                    "aoibench.solvers.random_walk"], check=True)
    out["python_start_and_imports_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(10):
        src.load()
    out["instance_load_s"] = (time.perf_counter() - t0) / 10
    t0 = time.perf_counter()
    lower_bound(inst, time_limit_s=10, steps=100)
    out["instance_bound_s"] = time.perf_counter() - t0
    out["load_after"] = load()
    return out


def part_campaign(count: int, tmp: Path, jobs: int = 1) -> dict:
    """The campaign from an empty folder (every instance's bound computed and stored), then
    4 more seeds of it into the same folder: the bounds are stored by then, the first 4
    seeds' cells cached, so the second figure is what the cells, writes and table cost."""
    files = generate(tmp / "campaign", count)
    res = tmp / "campaign-out"
    shutil.rmtree(res, ignore_errors=True)
    shutil.rmtree(tmp / "bound-cache", ignore_errors=True)
    # an empty bound cache of its own: the first campaign computes every bound, as it says
    env = {**os.environ, "AOIBENCH_CACHE": str(tmp / "bound-cache")}
    before = load()

    def campaign(seeds: int) -> float:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "aoibench", "run", *map(str, files), "--solvers",
                        "random-walk", "--seeds", str(seeds), "--jobs", str(jobs),
                        "--time-limit", "10", "--out", str(res), "--no-report"], check=True,
                       capture_output=True, env=env)
        return time.perf_counter() - t0

    wall = campaign(4)
    cells = len(list((res / "cells").glob("*.json")))
    warm = campaign(8)
    more = len(list((res / "cells").glob("*.json"))) - cells
    return {"instances": len(files), "cells": cells, "jobs": jobs, "wall_s": wall,
            "cells_per_s": cells / wall, "bounds_stored_new_cells": more,
            "bounds_stored_wall_s": warm, "bounds_stored_cells_per_s": more / warm,
            "load_before": before, "load_after": load()}


def part_ray(min_cells: int, jobs: int, tmp: Path) -> dict:
    seeds = 20
    count = max(1, -(-min_cells // (2 * seeds)))
    files = generate(tmp / "ray", count)
    res = tmp / "ray-out"
    shutil.rmtree(res, ignore_errors=True)
    before = load()
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "aoibench", "run", *map(str, files), "--solvers",
                    "random-walk,random-walk-uniform", "--seeds", str(seeds), "--executor",
                    "ray", "--jobs", str(jobs), "--time-limit", "10", "--out", str(res),
                    "--no-report"], check=True, capture_output=True)
    wall = time.perf_counter() - t0
    cells = len(list((res / "cells").glob("*.json")))
    return {"instances": len(files), "cells": cells, "jobs": jobs, "wall_s": wall,
            "cells_per_s": cells / wall, "load_before": before, "load_after": load()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=16, help="cells of the `cells` part")
    ap.add_argument("--instances", type=int, default=50, help="instances of the campaign")
    ap.add_argument("--jobs", type=int, default=1, help="--jobs of the campaign")
    ap.add_argument("--ray", action="store_true", help="also run the ray campaign")
    ap.add_argument("--ray-cells", type=int, default=2000)
    ap.add_argument("--ray-jobs", type=int, default=2)
    ap.add_argument("--parts", default="cells,campaign")
    ap.add_argument("--json", action="store_true")
    add_allow_load(ap)
    args = ap.parse_args()
    start = start_guard(args)
    parts = set(args.parts.split(",")) | ({"ray"} if args.ray else set())
    results: dict = {"cpus": os.cpu_count(), "load_1m_start": start,
                     "allow_load": args.allow_load}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        if "cells" in parts:
            results["cells"] = part_cells(args.cells, tmp)
        if "campaign" in parts:
            results["campaign"] = part_campaign(args.instances, tmp, args.jobs)
        if "ray" in parts:
            results["ray"] = part_ray(args.ray_cells, args.ray_jobs, tmp)
    loads = [start, os.getloadavg()[0]]
    results["load_1m_end"] = loads[-1]
    if args.json:
        print(json.dumps(results, indent=1))
        return
    for part, vals in results.items():
        if not isinstance(vals, dict):
            print(f"{part:14s} {vals:.2f}" if isinstance(vals, float) else f"{part:14s} {vals}")
            continue
        for k, v in vals.items():
            print(f"{part:10s} {k:30s} {v:10.3f}" if isinstance(v, float)
                  else f"{part:10s} {k:30s} {v}")
    print(load_line(loads, args.allow_load))


if __name__ == "__main__":
    main()
