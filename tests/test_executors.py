"""`--executor local` and `--executor ray` (a real local Ray) give the same table.

A local Ray starts in seconds of CPU (about 10 s of wall time on the 2-core machine), so the
real ones are in the slow tier (CI runs it; the two-node cluster: tests/test_ray_cluster.py);
the fast tier drives `run_ray` with a stand-in for Ray's API in this process."""

from __future__ import annotations

import subprocess
import sys

import pandas as pd
import pytest

from aoibench.harness.table import MEASURED_COLUMNS
from tests.conftest import write_instance


class FakeRay:
    """What `executors.run_ray` calls of Ray, in this process: a task runs when submitted (the
    cell still in a process of its own, by run_isolated); a task of a cell in `lost` raises,
    as one whose worker or node died."""

    def __init__(self, lost: set[str]) -> None:
        self.lost, self.inited, self.shut = lost, None, False
        self.results: dict[int, tuple[bool, object]] = {}
        self.options: dict = {}

    def is_initialized(self) -> bool:
        return self.inited is not None

    def init(self, **kwargs) -> None:
        self.inited = kwargs

    def shutdown(self) -> None:
        self.shut = True

    def cluster_resources(self) -> dict:
        return {"CPU": 2.0}

    def remote(self, **options):
        self.options = options

        def wrap(fn):
            fake = self

            class Task:
                @staticmethod
                def remote(spec, **kwargs):
                    ref = len(fake.results)
                    if spec["key"] in fake.lost:
                        fake.results[ref] = (False, RuntimeError("the node died"))
                    else:
                        fake.results[ref] = (True, fn(spec, **kwargs))
                    return ref

            return Task

        return wrap

    def wait(self, refs, num_returns=1, timeout=None):
        return refs[:num_returns], refs[num_returns:]

    def get(self, ref):
        ok, value = self.results[ref]
        if not ok:
            raise value
        return value

    def cancel(self, ref, force=False) -> None:
        pass


def test_run_ray_gives_the_local_rows_and_a_lost_task_is_a_killed_cell(tmp_path, monkeypatch):
    from aoibench.harness import executors
    from aoibench.harness.cells import load_sources, plan_cells

    f = write_instance(tmp_path, {"grid": {"size": 5}, "horizon": 12, "devices": {"count": 3}},
                       "ex-a")
    cells = plan_cells(load_sources([f]), ["random-walk", "random-walk-uniform"], seeds=2,
                       time_limit_s=5.0)
    measured = (*MEASURED_COLUMNS, "anytime")  # anytime: [measured s, score] pairs

    def collect(run, **kwargs) -> dict:
        rows: dict = {}
        run(cells, memory_mb=1024, grace_s=1.0, on_start=lambda spec: None,
            on_done=lambda spec, row: rows.__setitem__(spec.key, row), **kwargs)
        return rows

    local = collect(executors.run_local, jobs=2)
    lost = cells[1].key
    fake = FakeRay({lost})
    monkeypatch.setattr(executors, "require_ray", lambda: fake)
    ray = collect(executors.run_ray, jobs=2, address=None)
    assert fake.inited == {"num_cpus": 2, "include_dashboard": False, "log_to_driver": False}
    assert fake.options["max_retries"] == executors.MAX_RAY_RETRIES and fake.shut
    assert set(ray) == set(local) and len(local) == 4
    assert ray[lost].status == "killed" and "the node died" in ray[lost].message
    for key, row in local.items():
        assert row["status"] == "feasible"
        if key != lost:
            assert {k: v for k, v in ray[key].items() if k not in measured} == \
                {k: v for k, v in row.items() if k not in measured}
            assert [s for _, s in ray[key]["anytime"]] == [s for _, s in row["anytime"]]


@pytest.mark.slow  # the fast tier: run_ray with a stand-in for Ray (above)
def test_local_and_ray_executors_give_equal_tables(tmp_path):
    pytest.importorskip("ray")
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
    pytest.importorskip("ray")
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
