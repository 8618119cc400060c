"""The cell forkserver (`aoibench.harness.isolate`): every failure status of the spawned cell
process (raise, hang, SIGKILL, out of memory), the same rows as a spawned process, a dead server
restarted, cells that exit when their server dies, and bound jobs beside the cells."""

from __future__ import annotations

import os
import signal
import sys
import time

import pytest

from aoibench.harness import isolate
from aoibench.harness.cells import load_sources, plan_cells
from tests.conftest import ROOT, write_instance

PLUGINS = ROOT / "tests" / "plugins"
sys.path.insert(0, str(PLUGINS))
from aoibench_test_solvers import TARGETS  # noqa: E402


@pytest.fixture
def plugins(monkeypatch):
    """Register the misbehaving solvers for the cell processes (the server restarts for the
    new environment)."""
    monkeypatch.setenv("AOIBENCH_EXTRA_SOLVERS", ",".join(f"{k}={v}" for k, v in TARGETS.items()))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        [str(PLUGINS), str(ROOT), os.environ.get("PYTHONPATH", "")]))
    yield
    # the next test's environment differs: its server is a new one


def _cell(tmp_path, solver: str, limit: float = 2.0, seed: int = 0) -> dict:
    f = write_instance(tmp_path, {"grid": {"size": 4}, "horizon": 10,
                                  "devices": {"count": 2, "seed": 1}}, "fs")
    (spec,) = [c for c in plan_cells(load_sources([f]), [solver], seeds=seed + 1,
                                     time_limit_s=limit) if c.seed == seed]
    return spec.to_json()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purpose
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


# The fast tier: the fork server (what every run uses); spawned cells: the next test, and here
# in the slow tier.
@pytest.mark.parametrize("forked", [True, pytest.param(False, marks=pytest.mark.slow)],
                         ids=["forkserver", "spawned"])
def test_every_failure_becomes_its_status(tmp_path, plugins, monkeypatch, forked) -> None:
    if not forked:
        monkeypatch.setenv(isolate.FORKSERVER_ENV, "0")
    run = isolate.run_isolated
    ok = run(_cell(tmp_path, "random-walk"), memory_mb=1024, grace_s=1)
    assert ok["status"] == "feasible" and ok["weighted_aoi"] > 0 and "plan" in ok
    raised = run(_cell(tmp_path, "test-raises"), memory_mb=1024, grace_s=1)
    assert raised["status"] == "error" and "this solver always fails" in raised["message"]
    t0 = time.perf_counter()
    hung = run(_cell(tmp_path, "test-sleeps", limit=0.5), memory_mb=1024, grace_s=0.5)
    assert hung["status"] == "timeout" and "killed after" in hung["message"]
    assert time.perf_counter() - t0 < 30
    killed = run(_cell(tmp_path, "test-kills-itself"), memory_mb=1024, grace_s=1)
    assert killed["status"] == "killed" and "SIGKILL" in killed["message"]
    oom = run(_cell(tmp_path, "test-eats-memory"), memory_mb=1024, grace_s=1)
    assert oom["status"] == "killed" and "out of memory" in oom["message"]
    if forked:
        assert isolate._SERVER is not None and isolate._SERVER.alive()


@pytest.mark.slow  # the fast tier: the fork server's rows
def test_forked_and_spawned_rows_are_the_same(tmp_path, monkeypatch) -> None:
    spec = _cell(tmp_path, "random-walk", seed=1)
    forked = isolate.run_isolated(spec)
    monkeypatch.setenv(isolate.FORKSERVER_ENV, "0")
    spawned = isolate.run_isolated(spec)
    for row in (forked, spawned):
        row.pop("wall_s")
        row.pop("warmup_s")  # the worker's, not the cell's
        # the cell's own peak: what it grew past what it inherited at its start
        assert 0 <= row.pop("peak_rss_mib") < 200
        row["anytime"] = [p[1:] for p in row["anytime"]]  # the trace's times are wall times
    assert forked == spawned


def _sleeping_cell(tmp_path):
    """A server for this environment and a `test-sleeps` cell running on it in a thread:
    (server, thread, the dict its row lands in, the cell's pid)."""
    import threading

    isolate.run_isolated(_cell(tmp_path, "random-walk"))
    server = isolate._SERVER
    assert server is not None
    result: dict = {}
    th = threading.Thread(target=lambda: result.update(
        isolate.run_isolated(_cell(tmp_path, "test-sleeps", limit=60), grace_s=5)))
    th.start()
    deadline = time.monotonic() + 30
    while not server.pending or next(iter(server.pending.values())).pid is None:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    return server, th, result, next(iter(server.pending.values())).pid


@pytest.mark.slow  # the fast tier: every failure of a cell in the server (above)
def test_a_dead_server_loses_its_running_cell_and_is_restarted(tmp_path, plugins) -> None:
    server, th, result, child = _sleeping_cell(tmp_path)
    os.kill(server.proc.pid, signal.SIGKILL)
    th.join(30)
    assert result["status"] == "killed" and "cell server died" in result["message"]
    deadline = time.monotonic() + 10  # the orphaned cell notices (parent watcher) and exits
    while _alive(child):
        assert time.monotonic() < deadline, "the cell outlived its server"
        time.sleep(0.1)
    again = isolate.run_isolated(_cell(tmp_path, "random-walk"))
    assert again["status"] == "feasible"
    assert isolate._SERVER is not server and isolate._SERVER.alive()


@pytest.mark.slow  # the fast tier: a dead server (above)
def test_closing_the_pipe_ends_the_server_and_its_cells(tmp_path, plugins) -> None:
    server, th, result, child = _sleeping_cell(tmp_path)
    server.close()  # what the parent's exit does: the server kills its cells and exits
    th.join(30)
    assert server.proc.poll() is not None and not _alive(child)
    assert result["status"] in ("killed", "error")


def test_a_bound_job_gives_the_in_process_bound(tmp_path) -> None:
    from aoibench.harness.lowerbound import RUN_BOUND, compute_bound

    f = ROOT / "instances" / "tiny" / "tiny-3x3-u1-d2-5dir.yaml"
    ((inst, src),) = load_sources([f])
    bound = isolate.bound_isolated(src.to_json(), budget=RUN_BOUND)
    assert bound is not None and bound.instance_hash == inst.hash
    assert bound.weighted_aoi == pytest.approx(compute_bound(inst, RUN_BOUND).weighted_aoi,
                                               rel=1e-12)


def test_a_spawned_cell_peak_is_not_its_parents(tmp_path) -> None:
    """Linux carries a process's peak RSS across exec (`ru_maxrss`): a cell spawned by a large
    parent (here 600 MB touched, then freed) must report its own peak (VmHWM of its new
    address space), not the parent's."""
    import json
    import subprocess

    spec = _cell(tmp_path, "random-walk", seed=1)
    code = (
        "import json, os, sys, numpy as np\n"
        "a = np.ones(75_000_000); a[:] = 2; del a\n"
        f"os.environ[{isolate.FORKSERVER_ENV!r}] = '0'\n"
        "from aoibench.harness import isolate\n"
        "print(json.dumps(isolate.run_isolated(json.loads(sys.argv[1]))['peak_rss_mib']))\n")
    r = subprocess.run([sys.executable, "-c", code, json.dumps(spec)], capture_output=True,
                       text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert 0 <= json.loads(r.stdout.strip().splitlines()[-1]) < 200
