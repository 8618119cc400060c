"""`aoibench run --executor ray --address` on a real two-node Ray cluster on this machine: the
second node dies in the middle of the run, and the table still equals a local run's.

The cluster is started with `ray start --head` and `ray start --address`, each with its own
`--temp-dir` and in its own session (`--block`, `start_new_session`), so the test can kill
exactly one node (every process of that session and their children, as a machine dying would)
and tear everything down by session id. It never calls `ray stop --force`, which stops every
Ray process of the user on the machine, other people's clusters included. Token
authentication stays on: the test makes its own token and points `RAY_AUTH_TOKEN_PATH` at it.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import pytest

from aoibench.solvers.greedy import GreedyMaxAge
from tests.conftest import ROOT, write_instance

RAY = Path(sys.executable).with_name("ray")
SOLVERS = "test-slow-greedy,random-walk,whittle"
KEY = ["instance", "solver", "seed"]

# The slow tier (CI runs it: .ci/run); the fast tier has a local Ray (tests/test_executors.py).
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not RAY.exists(), reason="no ray command in this venv")]


class SlowGreedy(GreedyMaxAge):
    """greedy-max-age after a 3 s pause, so that a cell is running when the node dies."""

    name = "test-slow-greedy"

    def solve(self, inst, *, seed=0, time_limit_s=None):  # noqa: ANN001, ANN201
        time.sleep(3)
        return super().solve(inst, seed=seed, time_limit_s=time_limit_s)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _session(sid: int) -> list[int]:
    """Every process in session `sid` and all their descendants (whatever session they are
    in: a cell's solver process starts a session of its own)."""
    procs: dict[int, tuple[int, int]] = {}  # pid -> (ppid, sid)
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text().rsplit(")", 1)[1].split()
                procs[int(d.name)] = (int(stat[1]), int(stat[3]))
            except (OSError, IndexError, ValueError):
                continue
    found = {p for p, (_, s) in procs.items() if s == sid}
    grew = True
    while grew:
        more = {p for p, (pp, _) in procs.items() if pp in found and p not in found}
        found |= more
        grew = bool(more)
    return sorted(found)


def _kill_session(proc: subprocess.Popen) -> None:
    for pid in _session(proc.pid):
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        pass


def _cmdlines(pids: list[int]) -> list[str]:
    out = []
    for p in pids:
        try:
            out.append(Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ").decode())
        except OSError:
            pass
    return out


def _wait_for_nodes(address: str, n: int, env: dict[str, str], timeout: float) -> None:
    script = ("import time, ray\n"
              f"ray.init(address={address!r}, log_to_driver=False)\n"
              f"end = time.time() + {timeout}\n"
              f"while sum(x['Alive'] for x in ray.nodes()) < {n}:\n"
              "    assert time.time() < end, ray.nodes()\n"
              "    time.sleep(0.5)\n")
    subprocess.run([sys.executable, "-c", script], env=env, check=True, timeout=timeout + 30,
                   capture_output=True)


def _table(out: Path) -> pd.DataFrame:
    t = pd.read_parquet(out / "results.parquet")
    return t[[*KEY, "status", "weighted_aoi"]].sort_values(KEY).reset_index(drop=True)


def test_killing_a_node_mid_run_loses_no_cell(tmp_path: Path) -> None:
    files = [str(write_instance(tmp_path, {"grid": {"size": 5}, "horizon": 15, "devices": {
        "count": 3, "seed": k, "coverage_radius_m": 150}}, f"rc-{k}")) for k in range(3)]
    run = [sys.executable, "-m", "aoibench", "run", *files, "--solvers", SOLVERS, "--seeds", "2",
           "--time-limit", "10", "--grace", "5", "--no-report"]
    temp = [tempfile.mkdtemp(prefix="aoiray-", dir="/tmp") for _ in range(2)]  # short: sockets
    token = Path(temp[0]) / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    env = dict(os.environ, PYTHONPATH=str(ROOT), RAY_USAGE_STATS_ENABLED="0",
               RAY_AUTH_TOKEN_PATH=str(token),
               AOIBENCH_EXTRA_SOLVERS="test-slow-greedy=tests.test_ray_cluster:SlowGreedy",
               # A dead node is noticed in seconds rather than Ray's default ~30 s.
               RAY_health_check_period_ms="1000", RAY_health_check_timeout_ms="1000",
               RAY_health_check_failure_threshold="3")
    port = _free_port()
    address = f"127.0.0.1:{port}"

    def node_args() -> list[str]:
        """One CPU, loopback, blocking, and free ports of its own for every agent."""
        ports = ("node-manager", "object-manager", "metrics-export", "runtime-env-agent",
                 "dashboard-agent-grpc", "dashboard-agent-listen")
        return ["--num-cpus=1", "--node-ip-address=127.0.0.1", "--block",
                *(f"--{p}-port={_free_port()}" for p in ports)]

    nodes: list[subprocess.Popen] = []
    try:
        logs = [open(Path(t) / "start.log", "wb") for t in temp]  # noqa: SIM115
        nodes.append(subprocess.Popen(
            [str(RAY), "start", "--head", f"--port={port}", f"--temp-dir={temp[0]}",
             "--include-dashboard=false", f"--ray-client-server-port={_free_port()}",
             *node_args()],
            env=env, start_new_session=True, stdout=logs[0], stderr=subprocess.STDOUT))
        # The local reference run, while the head starts.
        local = subprocess.run([*run, "--jobs", "2", "--out", str(tmp_path / "local")], env=env,
                               capture_output=True, text=True, timeout=180)
        assert local.returncode == 0, local.stderr
        nodes.append(subprocess.Popen(
            [str(RAY), "start", f"--address={address}", f"--temp-dir={temp[1]}", *node_args()],
            env=env, start_new_session=True, stdout=logs[1], stderr=subprocess.STDOUT))
        _wait_for_nodes(address, 2, env, timeout=60)

        out = tmp_path / "ray"
        job = subprocess.Popen([*run, "--executor", "ray", "--address", address, "--out",
                                str(out)], env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
        # Kill node 2 while it runs a cell and some cells are done.
        end, hit = time.time() + 90, []
        while time.time() < end and job.poll() is None:
            done = len(list((out / "cells").glob("*.json"))) if (out / "cells").exists() else 0
            hit = [c for c in _cmdlines(_session(nodes[1].pid)) if "aoibench.harness" in c]
            if done >= 2 and hit:
                break
            time.sleep(0.2)
        assert hit, "node 2 never ran a cell"
        _kill_session(nodes[1])
        stdout, stderr = job.communicate(timeout=180)
        assert job.returncode == 0, stderr
    finally:
        for node in reversed(nodes):
            _kill_session(node)
        for t in temp:
            shutil.rmtree(t, ignore_errors=True)

    ray_t, local_t = _table(out), _table(tmp_path / "local")
    assert len(local_t) == 3 * (1 + 2 + 1) and set(local_t["status"]) == {"feasible"}
    pd.testing.assert_frame_equal(ray_t, local_t)
