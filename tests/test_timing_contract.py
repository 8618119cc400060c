"""The timing contract (docs/harness.md): a solver's instance-independent warm-up runs once per
worker before any clock and is charged to no cell; a warm-up that fails makes each of that
solver's cells an `error` while the run goes on; a cell's memory limit and peak are its own;
cells import the parent's aoibench wherever the run starts."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from aoibench.harness import isolate
from aoibench.harness.cells import load_sources, plan_cells
from tests.conftest import write_instance

AOIBENCH = Path(sys.executable).with_name("aoibench")

# A solver file whose warm-up takes 1.2 s and holds 300 MB, and whose solve reports whether
# it found the warm-up's state (the forked cell inherits it) and allocates `alloc_mb`.
WARM_SOLVER = '''
import time
import numpy as np
from aoibench.solvers.random_walk import RandomWalk
from aoibench.solvers.base import SolveResult

STATE = {}

class SlowWarm(RandomWalk):
    name = "test-slow-warm"
    summary = "a warm-up of 1.2 s holding 300 MB"
    family = "baseline"
    option_types = {"alloc_mb": int, "fail": bool}

    def warm_up(self):
        if self.options.get("fail"):
            raise RuntimeError("no licence for this solver")
        time.sleep(1.2)
        STATE["held"] = np.ones(300 * 2**20 // 8)  # resident: 300 MB in the server
        STATE["warm"] = True

    def solve(self, inst, *, seed=0, time_limit_s=None):
        res = RandomWalk().solve(inst, seed=seed, time_limit_s=time_limit_s)
        hog = np.ones(int(self.options.get("alloc_mb", 0)) * 2**20 // 8)
        return SolveResult(res.plan, res.status, {"warm": bool(STATE.get("warm")),
                                                  "hog": int(hog.size)})
'''


def _cells(tmp_path: Path, solver_file: Path, config: dict, n: int = 2,
           limit: float = 1.0) -> list[dict]:
    from aoibench.solvers.registry import load_solver_file

    files = [write_instance(tmp_path, {"grid": {"size": 4}, "horizon": 10,
                                       "devices": {"count": 2, "seed": i}}, f"w{i}")
             for i in range(n)]
    name = load_solver_file(solver_file).name
    cells = plan_cells(load_sources(files), [name], seeds=1, time_limit_s=limit,
                       options={name: config})
    source = {"path": str(solver_file), "source": solver_file.read_text()}
    return [{**c.to_json(), "solver_file": source} for c in cells]


@pytest.fixture
def solver_file(tmp_path: Path) -> Path:
    p = tmp_path / "slow_warm.py"
    p.write_text(WARM_SOLVER)
    return p


def test_warm_up_runs_once_per_worker_before_any_clock(tmp_path, solver_file) -> None:
    cells = _cells(tmp_path, solver_file, {"alloc_mb": 40})
    rows = [isolate.run_isolated(c, memory_mb=256, grace_s=1) for c in cells]
    for row in rows:
        assert row["status"] == "feasible", row.get("message")
        assert row["meta"]["warm"] is True  # the cell inherited what the warm-up loaded
        assert row["wall_s"] < 1.0  # the 1.2 s warm-up is no cell's time
        assert row["warmup_s"] >= 1.2  # ... and is reported beside it
        # its own memory: the 300 MB the server holds neither count in its peak nor eat
        # its 256 MB limit, under which it allocated 40 MB
        assert 40 <= row["peak_rss_mib"] < 200
    # once per worker: the second cell found the solver warm (the same warm-up's seconds)
    assert rows[0]["warmup_s"] == rows[1]["warmup_s"]


def test_a_warm_up_that_raises_fails_each_of_its_cells_and_the_run_goes_on(
        tmp_path, solver_file) -> None:
    files = [write_instance(tmp_path, {"grid": {"size": 4}, "horizon": 10,
                                       "devices": {"count": 2, "seed": i}}, f"r{i}")
             for i in range(2)]
    out = tmp_path / "out"
    proc = subprocess.run(
        [str(AOIBENCH), "run", *map(str, files), "--solver-file", str(solver_file),
         "--solvers", "test-slow-warm,random-walk", "--option", "test-slow-warm.fail=true",
         "--time-limit", "1", "--out", str(out), "--no-report", "--bound", "off"],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "test-slow-warm" in proc.stderr and "failed" in proc.stderr  # the warm-up line
    rows = [json.loads(p.read_text()) for p in (out / "cells").glob("*.json")]
    by_solver: dict[str, list[dict]] = {}
    for r in rows:
        by_solver.setdefault(r["solver"], []).append(r)
    assert [r["status"] for r in by_solver["test-slow-warm"]] == ["error", "error"]
    assert all("no licence for this solver" in r["message"]
               for r in by_solver["test-slow-warm"])
    assert [r["status"] for r in by_solver["random-walk"]] == ["feasible", "feasible"]
    manifest = json.loads((out / "run.json").read_text())
    assert "no licence" in manifest["warm_up"]["test-slow-warm"]["error"]


def test_spawned_cells_warm_up_outside_the_solve_clock(tmp_path, solver_file,
                                                       monkeypatch) -> None:
    monkeypatch.setenv(isolate.FORKSERVER_ENV, "0")
    (cell,) = _cells(tmp_path, solver_file, {}, n=1)
    row = isolate.run_isolated(cell, memory_mb=2048, grace_s=1)
    assert row["status"] == "feasible" and row["meta"]["warm"] is True
    assert row["wall_s"] < 1.0 and row["warmup_s"] >= 1.2


def test_cells_import_the_parents_aoibench_wherever_the_run_starts(tmp_path) -> None:
    # A folder holding another aoibench tree: `python -m` would put it first on the cells'
    # sys.path, and they would run its code under the keys of the parent's.
    other = tmp_path / "elsewhere" / "aoibench"
    other.mkdir(parents=True)
    (other / "__init__.py").write_text("raise ImportError('the other aoibench tree')\n")
    f = write_instance(tmp_path, {"grid": {"size": 4}, "horizon": 10,
                                  "devices": {"count": 2, "seed": 1}}, "here")
    for forkserver in ("1", "0"):
        proc = subprocess.run(
            [str(AOIBENCH), "solve", str(f), "--solver", "greedy-max-age", "--json"],
            cwd=other.parent, capture_output=True, text=True, timeout=120,
            env={**__import__("os").environ, isolate.FORKSERVER_ENV: forkserver})
        assert proc.returncode == 0, proc.stderr
        row = json.loads(proc.stdout)
        assert row["status"] == "feasible", row.get("message")
