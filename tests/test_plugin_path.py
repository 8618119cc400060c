"""A plugin author's path through the real command line: `aoibench check` enforces the time
limit, `aoibench solve` stops a late solver, `aoibench run --fail-on` fails CI, `--solver-file`
loads a solver that is not installed (its text travels with the cell), and `family` has no
silent default."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import ROOT

PLUGINS = ROOT / "tests" / "plugins"
TINY = ROOT / "instances" / "tiny" / "tiny-3x3-u1-d2-5dir.yaml"

# A file-only solver, as a newcomer writes it; LATE sleeps past any small limit, then answers.
GOOD = '''
from typing import ClassVar
import numpy as np
from aoibench.problem import make_plan
from aoibench.solvers import Solver, SolveResult

class Hover(Solver):
    name: ClassVar[str] = "file-hover"
    summary: ClassVar[str] = "hovers and schedules device 1"
    family: ClassVar[str] = "classical"

    def solve(self, inst, *, seed=0, time_limit_s=None):
        m = np.zeros((inst.horizon, inst.n_uav), dtype=int)
        return SolveResult(make_plan(inst, self.name, m, np.ones_like(m)))
'''
LATE = GOOD.replace("file-hover", "file-late").replace(
    "    def solve(self, inst, *, seed=0, time_limit_s=None):\n",
    "    def solve(self, inst, *, seed=0, time_limit_s=None):\n"
    "        import time; time.sleep(2.5)\n")
NO_FAMILY = GOOD.replace("file-hover", "file-no-family").replace(
    '    family: ClassVar[str] = "classical"\n', "")


def env() -> dict[str, str]:
    from aoibench_test_solvers import TARGETS

    e = dict(os.environ)
    e["AOIBENCH_EXTRA_SOLVERS"] = ",".join(f"{k}={v}" for k, v in TARGETS.items())
    e["PYTHONPATH"] = os.pathsep.join([str(PLUGINS), str(ROOT), e.get("PYTHONPATH", "")])
    return e


sys.path.insert(0, str(PLUGINS))


def aoibench(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "aoibench", *map(str, args)],
                          capture_output=True, text=True, env=env(), timeout=300)


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


@pytest.fixture
def file_registry() -> Iterator[None]:
    """Solvers registered from files in this process are dropped after the test."""
    from aoibench.solvers import registry

    before = dict(registry._FILE_SOLVERS)
    yield
    registry._FILE_SOLVERS.clear()
    registry._FILE_SOLVERS.update(before)


def test_check_passes_a_good_solver_file(tmp_path: Path) -> None:
    proc = aoibench("check", "--solver-file", write(tmp_path, "good.py", GOOD), TINY)
    assert proc.returncode == 0, proc.stderr
    assert "file-hover: every check passed on 1 instance(s)" in proc.stdout
    assert "deterministic, the same seed gives the same plan" in proc.stdout


@pytest.mark.slow  # the fast tier's time limit: test_harness.py (overtime), test_forkserver.py
def test_check_fails_a_solver_that_sleeps_past_its_limit(tmp_path: Path) -> None:
    # test-sleeps never returns: it is stopped at the deadline and fails.
    proc = aoibench("check", "test-sleeps", TINY, "--time-limit", "0.5", "--grace", "1")
    assert proc.returncode == 1
    assert "overtime" in proc.stderr and "1 check(s) failed" in proc.stderr
    # file-late returns a plan, 2.5 s into a 0.5 s limit (inside the kill deadline): late.
    from aoibench.solvers.testing import allowed_wall_s

    assert allowed_wall_s(0.5) < 2.5
    proc = aoibench("check", "--solver-file", write(tmp_path, "late.py", LATE), TINY,
                    "--time-limit", "0.5", "--grace", "10")
    assert proc.returncode == 1, proc.stdout
    assert "under a time limit of 0.5 s" in proc.stderr


@pytest.mark.slow  # the fast tier: a failing cell in tests/test_harness.py
def test_check_lists_every_failure_of_a_misbehaving_solver(tmp_path: Path) -> None:
    proc = aoibench("check", "test-raises", TINY)
    assert proc.returncode == 1
    assert "error" in proc.stderr and "this solver always fails" in proc.stderr
    proc = aoibench("check", "--solver-file", write(tmp_path, "nf.py", NO_FAMILY), TINY)
    assert proc.returncode == 1 and "family 'unset'" in proc.stderr


@pytest.mark.slow  # as above
def test_solve_stops_a_late_solver() -> None:
    proc = aoibench("solve", TINY, "--solver", "test-sleeps", "--time-limit", "0.5",
                    "--grace", "0.5", "--json")
    assert proc.returncode == 1, proc.stderr
    row = json.loads(proc.stdout)
    assert row["status"] == "overtime" and row["wall_s"] < 30
    assert "time limit of 0.5 s" in row["message"]


@pytest.mark.slow  # the fast tier: `check --solver-file` (above), `run --solver-file`
# (tests/test_executors.py), the file's text in the cell (below)
def test_solve_loads_a_file_only_solver(tmp_path: Path) -> None:
    plan = tmp_path / "plan.json"
    proc = aoibench("solve", TINY, "--solver-file", write(tmp_path, "good.py", GOOD),
                    "--plan", plan, "--json")
    assert proc.returncode == 0, proc.stderr
    row = json.loads(proc.stdout)
    assert row["solver"] == "file-hover" and row["status"] == "feasible"
    assert json.loads(plan.read_text())["solver"] == "file-hover"


@pytest.mark.slow  # as the slow test below, one run
def test_run_fail_on_a_failed_cell_exits_1(tmp_path: Path) -> None:
    """The fast tier's --fail-on: one run (the slow test below: without the flag, cached cells,
    a status list that does not match)."""
    proc = aoibench("run", TINY, "--solvers", "random-walk,test-raises", "--out", tmp_path / "out",
                    "--no-report", "--fail-on", "error")
    assert proc.returncode == 1
    assert "test-raises" in proc.stderr and "1 of 2 cells" in proc.stderr


@pytest.mark.slow  # the fast tier: the one run above
def test_run_fail_on(tmp_path: Path) -> None:
    out = tmp_path / "out"
    base = ["run", TINY, "--solvers", "random-walk,test-raises", "--out", out, "--no-report"]
    proc = aoibench(*base)
    assert proc.returncode == 0, proc.stderr  # without --fail-on a failed cell is a row
    proc = aoibench(*base, "--fail-on", "error,timeout")  # the cached cells count too
    assert proc.returncode == 1
    assert "test-raises" in proc.stderr and "1 of 2 cells" in proc.stderr
    proc = aoibench(*base, "--fail-on", "timeout,killed")
    assert proc.returncode == 0, proc.stderr


@pytest.mark.slow  # the fast tier: `solve --solver-file` above, `run --solver-file` in
# tests/test_executors.py (local and Ray)
def test_run_with_a_solver_file(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = aoibench("run", TINY, "--solvers", "random-walk", "--solver-file",
                    write(tmp_path, "good.py", GOOD), "--out", out, "--no-report",
                    "--fail-on", "error,timeout,killed")
    assert proc.returncode == 0, proc.stderr
    import pandas as pd

    df = pd.read_csv(out / "results.csv")
    assert sorted(df["solver"]) == ["file-hover", "random-walk"]


BAD_INPUT = [
    (["run", TINY, "--solvers", "random-walk", "--fail-on", "error,bogus"],
     "unknown status 'bogus'"),
    (["run", TINY, "--solvers", "random-walk", "--fail-on", ","], "--fail-on"),
    (["check", "--solver-file", "NONE"], "defines no Solver subclass"),
    (["solve", TINY, "--solver-file", "TWO"], "defines 2 Solver subclasses"),
    (["run", TINY, "--solver-file", "CLASH"], "already registered"),
    (["check", "--solver-file", "BROKEN"], "does not import"),
]


@pytest.mark.slow  # bad input exits 2: tests/test_cli.py
@pytest.mark.parametrize(("args", "needle"), BAD_INPUT)
def test_bad_input_exits_2(tmp_path: Path, args: list, needle: str) -> None:
    files = {
        "NONE": "import numpy\nfrom aoibench.solvers import Solver\n",
        "TWO": "from aoibench.solvers import Solver\nclass A(Solver):\n    name = 'a-a'\n"
               "class B(Solver):\n    name = 'b-b'\n",
        "CLASH": GOOD.replace("file-hover", "random-walk"),
        "BROKEN": "def oops(:\n",
    }
    args = [write(tmp_path, f"{a}.py", files[a]) if a in files else a for a in args]
    proc = aoibench(*args, "--out", tmp_path / "out") if args[0] == "run" else aoibench(*args)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert needle in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


def test_the_file_text_travels_with_the_cell(tmp_path: Path, file_registry: None) -> None:
    # The cell process gets the file's text in its spec, not the path: a Ray worker on another
    # node has no such file. Delete it before the cell runs.
    from aoibench.harness.cells import load_sources, plan_cells
    from aoibench.harness.isolate import run_isolated
    from aoibench.solvers.registry import load_solver_file

    path = write(tmp_path, "good.py", GOOD.replace("file-hover", "file-travels"))
    load_solver_file(path)
    (cell,) = plan_cells(load_sources([TINY]), ["file-travels"], seeds=1, time_limit_s=5.0)
    spec = cell.to_json()
    assert spec["solver_file"]["source"] == path.read_text()
    path.unlink()
    row = run_isolated(json.loads(json.dumps(spec)), memory_mb=0)
    assert row["status"] == "feasible", row.get("message")
    assert row["plan"]["solver"] == "file-travels"


@pytest.mark.slow  # runs `aoibench solvers`; the fast tier: one process test per file
def test_family_has_no_silent_default(tmp_path: Path, file_registry: None) -> None:
    from aoibench.report.data import solver_family
    from aoibench.solvers import get_solver, solver_names
    from aoibench.solvers.base import FAMILIES
    from aoibench.solvers.registry import BUILTIN, load_solver_file

    for name in BUILTIN:  # every built-in says what it is, in its own class
        assert "family" in vars(get_solver(name)), name
        assert get_solver(name).family in FAMILIES
    cls = load_solver_file(write(tmp_path, "nf.py", NO_FAMILY))
    assert cls.name in solver_names()
    assert solver_family(cls.name) == "unset"  # the report's grouping: never classical
    assert solver_family("not-a-solver") == "unknown"
    proc = aoibench("solvers", "--solver-file", tmp_path / "nf.py")
    assert proc.returncode == 0, proc.stderr
    (line,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("file-no-family")]
    assert line.split()[1] == "unset"
    (line,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("greedy-max-age ")]
    assert line.split()[1] == "classical"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["random-walk", "random-walk-uniform", "greedy-max-age",
                                  "max-weight", "whittle", "tour", "dp", "milp", "cpsat", "lns",
                                  "dqn", "ppo", "dqn-demo"])
def test_every_builtin_passes_aoibench_check(name: str) -> None:
    # The command-line check at its defaults (3 small instances, 5 s, isolated): what a plugin
    # author is held to, the built-ins are too (dp failed it before it checked the time inside
    # a slot's expansion).
    proc = aoibench("check", name)
    assert proc.returncode == 0, proc.stdout + proc.stderr
