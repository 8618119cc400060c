"""`--executor local` and `--executor ray` (a real local Ray) give the same table."""

from __future__ import annotations

import subprocess
import sys

import pandas as pd
import pytest

from aoibench.harness.table import MEASURED_COLUMNS
from tests.conftest import write_instance

pytest.importorskip("ray")


def test_local_and_ray_executors_give_equal_tables(tmp_path):
    # A solver from a file that is not installed anywhere: Ray tasks get its text in the cell.
    from tests.test_plugin_path import GOOD

    solver_file = tmp_path / "good.py"
    solver_file.write_text(GOOD, encoding="utf-8")
    files = [
        str(write_instance(tmp_path, {"grid": {"size": 5}, "horizon": 12,
                                      "devices": {"count": 3}}, "ex-a")),
    ]
    tables = {}
    for executor in ("local", "ray"):
        out = tmp_path / executor
        proc = subprocess.run(
            [sys.executable, "-m", "aoibench", "run", *files, "--solvers",
             "random-walk,random-walk-uniform", "--seeds", "2", "--jobs", "2", "--executor",
             executor, "--out", str(out), "--no-report", "--solver-file", str(solver_file)],
            capture_output=True, text=True, timeout=300,
        )
        assert proc.returncode == 0, proc.stderr
        tables[executor] = pd.read_parquet(out / "results.parquet").drop(
            columns=list(MEASURED_COLUMNS))  # measured, not computed
    assert len(tables["local"]) == 2 * 2 + 1  # the file's solver is deterministic: seed 0
    assert "file-hover" in set(tables["local"]["solver"])
    assert (tables["local"]["status"] == "feasible").all()
    pd.testing.assert_frame_equal(tables["local"], tables["ray"])


@pytest.mark.slow
def test_ray_executor_isolates_a_failing_cell(tmp_path):
    """A cell that kills its own process inside a Ray task is recorded; the task pool lives."""
    import os

    from tests.conftest import ROOT

    plugins = ROOT / "tests" / "plugins"
    env = dict(os.environ)
    env["AOIBENCH_EXTRA_SOLVERS"] = "test-kills-itself=aoibench_test_solvers:KillsItself"
    env["PYTHONPATH"] = os.pathsep.join([str(plugins), str(ROOT)])
    f = str(write_instance(tmp_path, {"grid": {"size": 4}, "horizon": 8,
                                      "devices": {"count": 2}}, "ex-c"))
    out = tmp_path / "ray"
    proc = subprocess.run(
        [sys.executable, "-m", "aoibench", "run", f, "--solvers",
         "test-kills-itself,random-walk", "--executor", "ray", "--out", str(out),
         "--no-report"], capture_output=True, text=True, timeout=300, env=env,
    )
    assert proc.returncode == 0, proc.stderr
    df = pd.read_parquet(out / "results.parquet").set_index("solver")
    assert df.loc["test-kills-itself", "status"] == "killed"
    assert df.loc["random-walk", "status"] == "feasible"
