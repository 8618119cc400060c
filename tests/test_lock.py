"""One run per output folder (issue 12): the run lock, `--wait`, stale locks, and two real
`aoibench run` commands started together on one folder."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import yaml

from aoibench.harness.lock import LOCK_NAME, lock_path, read_holder, run_lock
from aoibench.problem import InputError
from tests.conftest import ROOT

PLUGINS = ROOT / "tests" / "plugins"
sys.path.insert(0, str(PLUGINS))
from aoibench_lock_solvers import LOG_ENV, TARGET  # noqa: E402

SOLVER = TARGET.split("=")[0]


# ---------------------------------------------------------------------------------------------
# The lock itself


def test_a_held_lock_is_refused_naming_its_holder(tmp_path):
    with run_lock(tmp_path) as me:
        assert read_holder(tmp_path)["pid"] == os.getpid()
        with pytest.raises(InputError) as exc:
            with run_lock(tmp_path):
                pass
    msg = str(exc.value)
    assert f"pid {os.getpid()}" in msg and socket.gethostname() in msg and me["started"] in msg
    assert "--wait" in msg
    assert read_holder(tmp_path) == {}  # released while alive: the file is emptied
    with run_lock(tmp_path):  # and free again
        pass


def test_wait_blocks_until_the_holder_lets_go(tmp_path):
    held, release = threading.Event(), threading.Event()

    def holder() -> None:
        with run_lock(tmp_path):
            held.set()
            release.wait(10)

    t = threading.Thread(target=holder)
    t.start()
    assert held.wait(10)
    notes: list[str] = []
    threading.Timer(0.5, release.set).start()
    t0 = time.monotonic()
    with run_lock(tmp_path, wait=True, notify=notes.append):
        waited = time.monotonic() - t0
        assert release.is_set()  # got it only after the holder was told to let go
    t.join()
    assert waited >= 0.4
    assert len(notes) == 1 and notes[0].startswith("waiting") and f"pid {os.getpid()}" in notes[0]


def test_the_lock_of_a_killed_run_is_taken_over(tmp_path):
    code = ("import os, sys; from pathlib import Path; from aoibench.harness.lock import run_lock\n"
            "with run_lock(Path(sys.argv[1])):\n    os.kill(os.getpid(), 9)\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], env=_env())
    assert proc.wait(timeout=60) == -signal.SIGKILL
    dead = read_holder(tmp_path)
    assert dead["pid"] == proc.pid  # the file still names the dead holder
    notes: list[str] = []
    with run_lock(tmp_path, notify=notes.append) as me:
        assert me["pid"] == os.getpid()
    assert len(notes) == 1 and "taking over" in notes[0] and f"pid {dead['pid']}" in notes[0]


def test_a_symlink_planted_as_the_lock_file_is_not_followed(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / LOCK_NAME).symlink_to(victim)
    with pytest.raises(InputError, match="cannot open the run lock"):
        with run_lock(out):
            pass
    assert victim.read_text() == "keep me\n"


# ---------------------------------------------------------------------------------------------
# Through `aoibench run`


def _env(log: Path | None = None) -> dict[str, str]:
    e = dict(os.environ)
    e["AOIBENCH_EXTRA_SOLVERS"] = TARGET
    e["PYTHONPATH"] = os.pathsep.join([str(PLUGINS), str(ROOT), e.get("PYTHONPATH", "")])
    if log is not None:
        e[LOG_ENV] = str(log)
    return e


def _run_cmd(inst: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "aoibench", "run", str(inst), "--solvers", SOLVER,
            "--seeds", "4", "--out", str(out), "--no-report", "--time-limit", "30", *extra]


@pytest.fixture
def inst(tmp_path: Path) -> Path:
    f = tmp_path / "inst.yaml"
    f.write_text(yaml.safe_dump({"name": "inst", "grid": {"size": 3}, "horizon": 4,
                                 "devices": {"count": 1}}))
    return f


def test_run_on_a_locked_folder_exits_2_naming_the_holder_and_writes_no_cell(tmp_path, inst):
    out = tmp_path / "out"
    with run_lock(out):
        proc = subprocess.run(_run_cmd(inst, out), capture_output=True, text=True,
                              env=_env(tmp_path / "log"), timeout=120)
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.replace("\n", "")
    assert f"pid {os.getpid()}" in err and socket.gethostname() in err
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]  # no cells, no run.json
    assert not (tmp_path / "log").exists()  # no cell ran


def _together(cmds: list[list[str]], log: Path) -> list[subprocess.CompletedProcess]:
    procs = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=_env(log)) for c in cmds]
    results = []
    for p in procs:
        out, err = p.communicate(timeout=300)
        results.append(subprocess.CompletedProcess(p.args, p.returncode, out, err))
    return results


def _solves(log: Path) -> Counter:
    return Counter(tuple(line.split()[:2]) for line in log.read_text().splitlines())


@pytest.mark.slow  # the fast tier: the lock in process, a locked folder refused
def test_two_runs_together_one_waits_and_no_cell_runs_twice(tmp_path, inst):
    out, log = tmp_path / "out", tmp_path / "log"
    a, b = _together([_run_cmd(inst, out, "--wait"), _run_cmd(inst, out, "--wait")], log)
    for p in (a, b):
        assert p.returncode == 0, p.stderr
        assert "internal error" not in p.stderr
    solves = _solves(log)
    assert sorted(solves) == [("inst", str(s)) for s in range(4)]
    assert set(solves.values()) == {1}, solves  # every cell solved once, by one of the two
    assert "waiting" in a.stderr + b.stderr  # they overlapped: one waited for the other
    ran = json.loads((out / "run.json").read_text())
    assert len(ran["keys"]) == 4 and ran["finished"]
    assert read_holder(out) == {} and lock_path(out).exists()


@pytest.mark.slow  # the fast tier: a locked folder exits 2 (above), two runs with --wait
def test_two_runs_together_without_wait_one_exits_2(tmp_path, inst):
    out, log = tmp_path / "out", tmp_path / "log"
    a, b = _together([_run_cmd(inst, out), _run_cmd(inst, out)], log)
    codes = sorted([a.returncode, b.returncode])
    for p in (a, b):
        assert "internal error" not in p.stderr, p.stderr
    assert codes in ([0, 2], [0, 0]), (a.stderr, b.stderr)
    if codes == [0, 2]:
        loser = a if a.returncode == 2 else b
        assert "in use by pid" in loser.stderr.replace("\n", "")
    assert set(_solves(log).values()) == {1}  # whatever the timing, no cell ran twice
    assert len(_solves(log)) == 4
