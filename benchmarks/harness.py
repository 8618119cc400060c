"""Harness overhead: cells per second of isolated cells (one process each) against the same
cells solved in-process, for the local executor with 1 and 2 jobs (and Ray with --ray).

    .venv/bin/python benchmarks/harness.py [--cells 16] [--ray] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from aoibench.harness.cell import solve_cell
from aoibench.harness.cells import load_sources, plan_cells
from aoibench.harness.executors import run_local, run_ray

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cells", type=int, default=16)
    ap.add_argument("--ray", action="store_true", help="also time the ray executor")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "bench.yaml"
        f.write_text("name: bench\nhorizon: 60\ndevices: {count: 5}\n")
        insts = load_sources([f])
        cells = plan_cells(insts, ["random-walk"], seeds=args.cells, time_limit_s=60.0)
        inst = insts[0][0]

        t0 = time.perf_counter()
        for c in cells:
            solve_cell(inst, c.solver, seed=c.seed, time_limit_s=c.time_limit_s)
        results = {"in_process_cells_per_s": len(cells) / (time.perf_counter() - t0)}

        def nothing(*_a: object) -> None:
            return None

        for jobs in (1, 2):
            t0 = time.perf_counter()
            run_local(cells, jobs=jobs, memory_mb=8192, grace_s=10, on_start=nothing,
                      on_done=nothing)
            results[f"local_jobs{jobs}_cells_per_s"] = len(cells) / (time.perf_counter() - t0)
        if args.ray:
            t0 = time.perf_counter()
            run_ray(cells, jobs=2, address=None, memory_mb=8192, grace_s=10,
                    on_start=nothing, on_done=nothing)
            results["ray_local2_cells_per_s_incl_startup"] = (
                len(cells) / (time.perf_counter() - t0))
    results["isolation_overhead_s_per_cell"] = (
        1 / results["local_jobs1_cells_per_s"] - 1 / results["in_process_cells_per_s"])
    if args.json:
        print(json.dumps(results))
    else:
        for k, v in results.items():
            print(f"{k:40s} {v:8.3f}")


if __name__ == "__main__":
    main()
