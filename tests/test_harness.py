"""The campaign harness through the real `aoibench run`: isolation of misbehaving solvers,
resume after SIGKILL, cache keys, dry runs and bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from tests.conftest import ROOT, write_instance

PLUGINS = ROOT / "tests" / "plugins"
sys.path.insert(0, str(PLUGINS))
from aoibench_test_solvers import TARGETS  # noqa: E402

REQUIRED = [
    "instance", "solver", "seed", "status", "weighted_aoi", "mean_aoi", "mean_final_energy",
    "wall_s", "time_limit_s", "instance_hash", "peak_aoi", "never_delivered", "stale_share",
    "bound", "gap", "message",
]


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["AOIBENCH_EXTRA_SOLVERS"] = ",".join(f"{k}={v}" for k, v in TARGETS.items())
    e["PYTHONPATH"] = os.pathsep.join([str(PLUGINS), str(ROOT), e.get("PYTHONPATH", "")])
    return e


def aoibench(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "aoibench", *args], capture_output=True,
                          text=True, env=env(), timeout=300)
    if check and proc.returncode != 0:
        raise AssertionError(f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture
def small(tmp_path: Path) -> list[Path]:
    return [
        write_instance(tmp_path, {"grid": {"size": 5}, "horizon": 12,
                                  "devices": {"count": 3, "seed": 1}}, "small-a"),
        write_instance(tmp_path, {"grid": {"size": 4}, "horizon": 10, "directions": 5,
                                  "uav": {"count": 2}, "devices": {"count": 2}}, "small-b"),
    ]


def test_misbehaving_solvers_are_recorded_and_the_rest_completes(tmp_path, small):
    out = tmp_path / "out"
    solvers = ("random-walk,test-raises,test-sleeps,test-kills-itself,test-eats-memory,"
               "test-not-applicable,test-lying-trace,test-bare-trace")
    proc = aoibench("run", *map(str, small), "--solvers", solvers, "--seeds", "2",
                    "--time-limit", "1", "--grace", "1", "--memory-limit", "1024", "--jobs", "2",
                    "--out", str(out), "--no-report")
    df = pd.read_parquet(out / "results.parquet")
    assert set(REQUIRED) <= set(df.columns)
    assert set(df.columns) == set(pd.read_csv(out / "results.csv").columns)
    by = {(r.instance, r.solver, r.seed): r for r in df.itertuples()}
    for inst in ("small-a", "small-b"):
        for seed in (0, 1):  # random-walk uses its seed: both seeds ran and scored
            r = by[(inst, "random-walk", seed)]
            assert r.status == "feasible" and r.weighted_aoi > 0 and r.time_limit_s == 1.0
            # the cell process's own peak memory, far below the 1024 MB limit
            assert 1 < r.peak_rss_mib < 1024
        # uses_seed is False for the misbehaving ones: seed 0 only
        assert (inst, "test-sleeps", 1) not in by
        assert by[(inst, "test-raises", 0)].status == "error"
        assert "this solver always fails" in by[(inst, "test-raises", 0)].message
        # killed at the deadline, no plan: `overtime` (`timeout` always carries a plan)
        assert by[(inst, "test-sleeps", 0)].status == "overtime"
        assert "killed after" in by[(inst, "test-sleeps", 0)].message
        # a curve better than the plans behind it is caught, naming the point
        assert by[(inst, "test-lying-trace", 0)].status == "error"
        assert "anytime point 0" in by[(inst, "test-lying-trace", 0)].message
        # bare scores: the plan is kept, the points are dropped, the run warns
        assert by[(inst, "test-bare-trace", 0)].status == "feasible"
        assert by[(inst, "test-kills-itself", 0)].status == "killed"
        assert "SIGKILL" in by[(inst, "test-kills-itself", 0)].message
        assert by[(inst, "test-eats-memory", 0)].status == "killed"
        assert "out of memory" in by[(inst, "test-eats-memory", 0)].message
        assert by[(inst, "test-not-applicable", 0)].status == "n/a"
        assert "only for instances" in by[(inst, "test-not-applicable", 0)].message
    # Every cell has its file, with the plan of those that have one.
    cells = [json.loads(p.read_text()) for p in (out / "cells").glob("*.json")]
    assert len(cells) == len(df) == 2 * (2 + 2 + 1 + 1 + 1 + 1 + 1 + 1)
    for c in cells:
        assert ("plan" in c) == (c["status"] == "feasible")
        assert c["version"] and c["instance_hash"] and "config" in c
        assert (len(c["anytime_plan"]) == len(c["anytime"])) if "plan" in c else \
            "anytime" not in c
    assert len(list((out / "plans").glob("*.json"))) == 6
    assert "anytime point(s) without a plan dropped" in proc.stderr
    # one bound per instance, stored by the run under its hash and budget
    from aoibench.harness.lowerbound import RUN_BOUND  # the suite's (conftest: AOIBENCH_BOUND)

    assert len(list((out / "bounds").glob(f"*__{RUN_BOUND.tag}.json"))) == 2


def _table(out: Path) -> pd.DataFrame:
    from aoibench.harness.table import MEASURED_COLUMNS

    return pd.read_parquet(out / "results.parquet").drop(columns=list(MEASURED_COLUMNS))


@pytest.mark.slow  # the fast tier: one process test per file (misbehaving solvers, above)
def test_a_killed_run_resumes_with_exactly_the_missing_cells(tmp_path, small):
    """The fast tier's resume: one instance, four slow cells one at a time, SIGKILL once one is
    stored; the rerun runs exactly the others (the slow test below: two instances, the torn
    plan copies, a clean run to compare with, dry runs)."""
    args = [str(small[0]), "--solvers", "test-slow-walk", "--seeds", "4", "--time-limit", "30",
            "--jobs", "1", "--no-report"]
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "aoibench", "run", *args, "--out", str(out)],
                            env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not list((out / "cells").glob("*.json")):
        assert time.monotonic() < deadline and proc.poll() is None, "run ended too early"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = {p.stem for p in (out / "cells").glob("*.json")}
    assert 1 <= len(done_before) < 4
    aoibench("run", *args, "--out", str(out))
    run = json.loads((out / "run.json").read_text())
    assert set(run["cached"]) == done_before and len(run["keys"]) == 4
    assert set(run["ran"]) == set(run["keys"]) - done_before
    assert len(pd.read_parquet(out / "results.parquet")) == 4


@pytest.mark.slow  # the smaller resume above, and more
def test_sigkill_then_restart_runs_exactly_the_missing_cells(tmp_path, small):
    args = [*map(str, small), "--solvers", "test-slow-walk,random-walk", "--seeds", "2",
            "--time-limit", "30", "--jobs", "2", "--no-report"]
    out = tmp_path / "interrupted"
    proc = subprocess.Popen([sys.executable, "-m", "aoibench", "run", *args, "--out", str(out)],
                            env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(list((out / "cells").glob("*.json"))) < 2:
        assert time.monotonic() < deadline and proc.poll() is None, "run ended too early"
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = {p.stem for p in (out / "cells").glob("*.json")}
    total = 2 * 2 * 2
    assert 2 <= len(done_before) < total
    # plan files are unsynced copies of their cells' plans: one lost, one torn by the crash
    copies = sorted((out / "plans").glob("*.json"))
    assert copies
    copies[0].write_text("{")
    copies[-1].unlink()

    aoibench("run", *args, "--out", str(out))
    for c in copies:  # written again from their cells, which did not run again
        assert json.loads(c.read_text())["format"] == "aoibench-plan/1"
    run = json.loads((out / "run.json").read_text())
    assert set(run["cached"]) == done_before
    assert len(run["ran"]) == total - len(done_before)
    assert set(run["ran"]).isdisjoint(done_before)
    assert set(run["ran"]) | done_before == set(run["keys"])

    clean = tmp_path / "clean"
    aoibench("run", *args, "--out", str(clean))
    pd.testing.assert_frame_equal(_table(out), _table(clean))

    # A third run finds everything cached; --force would redo all of it.
    dry = aoibench("run", *args, "--out", str(out), "--dry-run").stdout
    assert f"0 to run, {total} cached" in dry
    dry = aoibench("run", *args, "--out", str(out), "--dry-run", "--force").stdout
    assert f"{total} to run, 0 cached" in dry


def test_a_solver_option_or_limit_is_part_of_the_key(small):
    """In process (the fast tier's cache keys; the slow test below goes through dry runs)."""
    from aoibench.harness.cells import load_sources, plan_cells

    insts = load_sources(small)
    keys = [{c.key for c in plan_cells(insts, ["tour"], seeds=1, time_limit_s=limit,
                                       options=opts)}
            for opts, limit in (({}, 5.0), ({"tour": {"span_cost": 101}}, 5.0), ({}, 6.0))]
    assert len(keys[0]) == 2 and keys[0].isdisjoint(keys[1]) and keys[0].isdisjoint(keys[2])
    again = {c.key for c in plan_cells(load_sources(small), ["tour"], seeds=1, time_limit_s=5.0)}
    assert again == keys[0]  # the same cells, the same keys


@pytest.mark.slow  # the fast tier: the keys in process above
def test_changed_instance_or_limit_gets_new_keys(tmp_path, small):
    out = tmp_path / "out"
    base = ["--solvers", "random-walk", "--time-limit", "5", "--out", str(out)]
    aoibench("run", *map(str, small), *base, "--no-report")
    assert "0 to run, 2 cached" in aoibench("run", *map(str, small), *base, "--dry-run").stdout
    write_instance(small[0].parent, {"grid": {"size": 5}, "horizon": 13,
                                     "devices": {"count": 3, "seed": 1}}, "small-a")
    dry = aoibench("run", *map(str, small), *base, "--dry-run").stdout
    assert "1 to run, 1 cached" in dry
    rows = [line.split() for line in dry.splitlines()]
    assert [r[1] for r in rows if r[-2:] == ["to", "run"]] == ["small-a"]
    other_limit = ["--solvers", "random-walk", "--time-limit", "6", "--out", str(out)]
    assert "2 to run, 0 cached" in aoibench("run", *map(str, small), *other_limit,
                                            "--dry-run").stdout
    # A solver option is part of the key too.
    from aoibench.harness.cells import load_sources, plan_cells

    insts = load_sources(small)
    keys = [{c.key for c in plan_cells(insts, ["tour"], seeds=1, time_limit_s=5.0,
                                       options=opts)}
            for opts in ({}, {"tour": {"span_cost": 101}})]
    assert keys[0].isdisjoint(keys[1]) and len(keys[0]) == 2
    # The dry run wrote nothing.
    assert len(list((out / "cells").glob("*.json"))) == 2


BAD_OPTIONS = [
    (["--solvers", "no-such-solver"], "--solver"),
    (["--seeds", "0"], "--seeds"),
    (["--executor", "spark"], "--executor"),
    (["--time-limit", "-1"], "--time-limit"),
]


@pytest.mark.slow  # the fast tier: `run` refuses bad input writing nothing (tests/test_paths.py)
@pytest.mark.parametrize(("extra", "needle"), BAD_OPTIONS)
def test_bad_options_exit_2_before_anything_runs(tmp_path, small, extra, needle):
    out = tmp_path / "out"
    proc = aoibench("run", str(small[0]), "--out", str(out), *extra, check=False)
    assert proc.returncode == 2, proc.stderr
    assert needle in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


@pytest.mark.slow  # the fast tier: tests/test_cli.py
def test_bad_instance_file_exit_2_names_file_and_field(tmp_path, small):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\ndirections: 7\n")
    out = tmp_path / "out"
    proc = aoibench("run", str(small[0]), str(bad), "--solvers", "random-walk", "--out",
                    str(out), check=False)
    assert proc.returncode == 2
    assert "bad.yaml" in proc.stderr and "directions" in proc.stderr
    assert not out.exists()
