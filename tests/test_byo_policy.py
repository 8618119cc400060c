"""The bring-your-own-policy example (docs/plugins.md §8): a MaskablePPO trained over a
distribution's train split, wrapped as a `--solver-file` solver whose checkpoint is an
`input_files()` input, checked, and run beside the planners."""

from __future__ import annotations

import os
import subprocess
import sys

import pandas as pd
import pytest

from tests.conftest import ROOT

HERE = ROOT / "examples" / "bring-your-own-policy"


def test_a_trained_policy_is_a_solver(tmp_path):
    """Fast: train one second, then the solver file's class passes the in-process check on a
    test instance, declares its checkpoint and reports its offline training."""
    pytest.importorskip("sb3_contrib")
    from aoibench.problem.distribution import load_distribution
    from aoibench.solvers import check_solver
    from aoibench.solvers.registry import load_solver_file

    proc = subprocess.run([sys.executable, str(HERE / "train.py"), "--seconds", "1", "--out",
                           str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    cls = load_solver_file(HERE / "byo_policy.py")
    ckpt = str(tmp_path / "policy.zip")
    assert cls.family == "drl" and cls.input_files({"checkpoint": ckpt}) == [tmp_path /
                                                                            "policy.zip"]
    inst = load_distribution(HERE / "small.yaml").instance("test", 0)
    solver = cls(checkpoint=ckpt)
    solver.warm_up()
    check_solver(solver, inst, time_limit_s=5)
    meta = solver.solve(inst).meta
    assert meta["offline_train_wall_s"] >= 1 and meta["offline_env_steps"] > 0
    assert meta["offline_distribution"].startswith("byo-small train split")
    # a fixed-shape policy does not apply elsewhere, and says why
    other = load_distribution(ROOT / "aoibench" / "distributions" / "uav-mixed.yaml")
    assert "trained for" in solver.applicable(other.instance("test", 0))


@pytest.mark.slow
def test_the_example_runs_end_to_end(tmp_path):
    """The docs' commands as they are (run.sh): train, check, run beside two planners."""
    pytest.importorskip("sb3_contrib")
    env = {**os.environ, "PYTHON": sys.executable}
    proc = subprocess.run(["bash", str(HERE / "run.sh"), str(tmp_path / "byo"), "5"],
                          capture_output=True, text=True, timeout=900, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "byo-ppo: every check passed on 4 instance(s)" in proc.stdout
    t = pd.read_csv(tmp_path / "byo" / "results" / "results.csv")
    mine = t[t["solver"] == "byo-ppo"]
    assert len(mine) == 4 and set(mine["status"]) == {"feasible"}
    assert set(mine["family"]) == {"drl"}
    md = (tmp_path / "byo" / "results" / "report" / "report.md").read_text()
    assert "DRL: byo-ppo; classical: greedy-max-age, tour" in md
    assert "trained offline" in md and "over byo-small train split" in md
