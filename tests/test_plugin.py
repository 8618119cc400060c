"""The example plugin package installs (offline) and runs through the real `aoibench run`."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pandas as pd
import pytest

from tests.conftest import ROOT, write_instance

EXAMPLE = ROOT / "examples" / "aoibench-plugin-example"


def test_the_example_entry_point_is_found_and_its_solver_conforms(tmp_path, monkeypatch):
    """The fast tier's plugin test, in process: the example's entry point as its pyproject.toml
    declares it, found as an installed package's would be, and its solver through check_solver
    (the slow test below builds and installs it with pip and runs it through `aoibench run`)."""
    import tomllib
    from importlib.metadata import EntryPoint

    from aoibench.problem import load_instance
    from aoibench.solvers import check_solver, get_solver, registry, solver_names

    meta = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())
    ((name, value),) = meta["project"]["entry-points"][registry.ENTRY_POINT_GROUP].items()
    monkeypatch.syspath_prepend(str(EXAMPLE))
    monkeypatch.setattr(registry, "entry_points", lambda group: [
        EntryPoint(name=name, value=value, group=group)])
    assert name == "chase-oldest" and name in solver_names()
    inst = load_instance(write_instance(tmp_path, {"grid": {"size": 5}, "horizon": 15,
                                                   "devices": {"count": 3}}, "plug"))
    res = check_solver(get_solver(name)(), inst, time_limit_s=5.0)
    assert res is not None and res.plan.solver == name


# Slow (a pip build and install, then two commands: seconds of CPU); the fast tier: the
# entry point in process (above).
@pytest.mark.slow
def test_example_plugin_installs_and_runs_through_aoibench_run(tmp_path):
    # Build from a copy so that the build leaves nothing in the repository, and install into
    # a target folder on PYTHONPATH so the test environment itself is left as it was.
    src = tmp_path / "src"
    shutil.copytree(EXAMPLE, src, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    target = tmp_path / "site"
    pip = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation",
         "--no-index", "--disable-pip-version-check", "--target", str(target), str(src)],
        capture_output=True, text=True, timeout=300,
    )
    assert pip.returncode == 0, pip.stderr
    assert list(target.glob("aoibench_plugin_example-*.dist-info"))

    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(target), str(ROOT)]))
    listed = subprocess.run([sys.executable, "-m", "aoibench", "solvers"], capture_output=True,
                            text=True, env=env, timeout=120)
    assert listed.returncode == 0 and "chase-oldest" in listed.stdout

    inst = write_instance(tmp_path, {"grid": {"size": 5}, "horizon": 15,
                                     "devices": {"count": 3}}, "plug")
    out = tmp_path / "out"
    run = subprocess.run(
        [sys.executable, "-m", "aoibench", "run", str(inst), "--solvers",
         "random-walk,chase-oldest", "--seeds", "2", "--out", str(out), "--no-report"],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert run.returncode == 0, run.stderr
    df = pd.read_parquet(out / "results.parquet")
    mine = df[df["solver"] == "chase-oldest"]
    # Deterministic (uses_seed False): one cell, seed 0, scored by the harness.
    assert list(mine["seed"]) == [0]
    assert mine["status"].iloc[0] == "feasible" and mine["mean_aoi"].iloc[0] >= 1.0
    assert len(df[df["solver"] == "random-walk"]) == 2
