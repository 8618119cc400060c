"""Stored plan hashes of the closed-loop planners: the plans a geometry or speed change must
leave untouched.

`python -m tests.plan_hashes` (from the repository root) solves every `instances/**/*.yaml`
with each of `SOLVERS` (seed 0, no time limit) and writes the sha256 of each plan's moves and
schedule to `tests/data/plan_hashes.json`; `tests/test_plan_hashes.py` recomputes and compares.
Regenerate only for a change that is meant to alter the plans, and say so in the commit.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from aoibench.problem import load_instance
from aoibench.solvers.registry import make_solver

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "data" / "plan_hashes.json"
SOLVERS = ("greedy-max-age", "max-weight", "whittle", "tour")


def instance_files() -> list[Path]:
    return sorted((ROOT / "instances").rglob("*.yaml"))


def key(path: Path) -> str:
    return path.relative_to(ROOT / "instances").as_posix()


def plan_hash(moves: np.ndarray, schedule: np.ndarray) -> str:
    """sha256 of the plan's actions alone (int64 moves then schedule, C order, with shape)."""
    h = hashlib.sha256()
    for a in (moves, schedule):
        a = np.ascontiguousarray(a, dtype=np.int64)
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def solve_hash(solver: str, path: Path) -> str:
    inst = load_instance(path)
    plan = make_solver(solver).solve(inst, seed=0).plan
    return plan_hash(plan.moves, plan.schedule)


def compute() -> dict[str, dict[str, str]]:
    return {s: {key(p): solve_hash(s, p) for p in instance_files()} for s in SOLVERS}


def main() -> int:
    FIXTURE.parent.mkdir(parents=True, exist_ok=True)
    FIXTURE.write_text(json.dumps(compute(), indent=1, sort_keys=True) + "\n")
    print(f"wrote {FIXTURE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
