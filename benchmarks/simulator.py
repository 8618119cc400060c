"""Simulator speed: UAV-slot steps per second of the single-plan path and of the batched path.

Both paths are the same code (`aoibench.problem.simulator.step`): the single path steps one copy
per call, the batched path thousands. Run: `.venv/bin/python benchmarks/simulator.py [--json]`.
The output records the 1-minute load average at the start and at the end beside the rates;
above a load of 1.5 the script refuses to run unless `--allow-load` is given (then it says so).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from common import add_allow_load, load_line, start_guard  # noqa: E402

from aoibench.problem import load_instance, simulate_batch  # noqa: E402


def rate(inst, batch: int, min_seconds: float, rng: np.random.Generator) -> float:
    """UAV-slots per second simulating random plans of `batch` copies."""
    t, u = inst.horizon, inst.n_uav
    moves = rng.integers(0, inst.directions, size=(batch, t, u))
    sched = rng.integers(0, inst.n_devices + 1, size=(batch, t, u))
    simulate_batch(inst, moves, sched)  # warm-up
    done, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < min_seconds:
        simulate_batch(inst, moves, sched)
        done += batch * t * u
    return done / elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--instance", default=str(ROOT / "instances/paper/fig3-9dir-u2-d5.yaml"))
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--json", action="store_true")
    add_allow_load(ap)
    args = ap.parse_args()
    inst = load_instance(args.instance)
    rng = np.random.default_rng(0)
    start = start_guard(args)
    single = rate(inst, 1, args.seconds, rng)
    batched = rate(inst, args.batch, args.seconds, rng)
    loads = [start, os.getloadavg()[0]]
    res = {
        "instance": inst.name,
        "uavs": inst.n_uav,
        "horizon": inst.horizon,
        "batch": args.batch,
        "single_uav_slots_per_s": single,
        "batched_uav_slots_per_s": batched,
        "speedup": batched / single,
        "load_1m_start": round(loads[0], 2),
        "load_1m_end": round(loads[1], 2),
        "allow_load": args.allow_load,
    }
    if args.json:
        print(json.dumps(res))
    else:
        print(f"instance {inst.name} (U={inst.n_uav}, T={inst.horizon})")
        print(f"single plan : {single:14,.0f} UAV-slots/s")
        print(f"batch {args.batch:5d}  : {batched:14,.0f} UAV-slots/s")
        print(f"speedup     : {batched / single:14.1f}x")
        print(load_line(loads, args.allow_load))


if __name__ == "__main__":
    main()
