"""Equal budgets through the real `aoibench run`: `--time-limit 10,60,300` runs one cell per
budget (plan files named by budget), the report opens with DRL against classical, draws
figures/anytime.png and ranks per budget; a bad list exits 2 with nothing written."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from tests.conftest import ROOT, write_instance

# A stand-in for a DRL solver (the `dqn-` prefix puts it in the DRL family): a random walk, so
# the report's DRL-against-classical lines have something to answer with, fast.
PLUGIN = '''
from typing import ClassVar
from aoibench.solvers.random_walk import RandomWalk


class FakeDrl(RandomWalk):
    name: ClassVar[str] = "dqn-fake"
    summary: ClassVar[str] = "a random walk posing as a DRL solver"
    family: ClassVar[str] = "drl"
'''


def aoibench(tmp: Path, *args: object) -> subprocess.CompletedProcess:
    (tmp / "fake_drl.py").write_text(PLUGIN)
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(tmp), str(ROOT), e.get("PYTHONPATH", "")])
    e["AOIBENCH_EXTRA_SOLVERS"] = "dqn-fake=fake_drl:FakeDrl"
    return subprocess.run([sys.executable, "-m", "aoibench", *map(str, args)],
                          capture_output=True, text=True, env=e, timeout=300)


def test_one_cell_per_budget(tmp_path):
    """The fast tier's budgets: the cells and plan files of two budgets, no report (the slow
    test below: the report's answer per budget and its anytime figure)."""
    inst = write_instance(tmp_path, {"grid": {"size": 4}, "horizon": 10,
                                     "devices": {"count": 2, "seed": 1}}, "small")
    out = tmp_path / "out"
    proc = aoibench(tmp_path, "run", inst, "--solvers", "greedy-max-age,dqn-fake",
                    "--time-limit", "5,10", "--out", out, "--no-report")
    assert proc.returncode == 0, proc.stderr
    df = pd.read_csv(out / "results.csv")
    assert sorted(df["time_limit_s"].tolist()) == [5.0] * 2 + [10.0] * 2
    assert df.groupby(["solver", "time_limit_s"]).size().eq(1).all()
    plans = sorted(p.name for p in (out / "plans").glob("*.json"))
    assert "small__greedy-max-age__s0__t5.json" in plans
    assert "small__greedy-max-age__s0__t10.json" in plans and len(plans) == 4
    assert json.loads((out / "run.json").read_text())["time_limits_s"] == [5.0, 10.0]


@pytest.mark.slow  # the fast tier: the cells of two budgets (above)
def test_one_cell_per_budget_and_the_anytime_figure(tmp_path):
    inst = write_instance(tmp_path, {"grid": {"size": 5}, "horizon": 12,
                                     "devices": {"count": 3, "seed": 1}}, "small")
    out = tmp_path / "out"
    proc = aoibench(tmp_path, "run", inst, "--solvers", "random-walk,greedy-max-age,dqn-fake",
                    "--time-limit", "5,10", "--out", out)
    assert proc.returncode == 0, proc.stderr
    df = pd.read_csv(out / "results.csv")
    assert sorted(df["time_limit_s"].tolist()) == [5.0] * 3 + [10.0] * 3
    assert df.groupby(["solver", "time_limit_s"]).size().eq(1).all()
    plans = sorted(p.name for p in (out / "plans").glob("*.json"))
    assert "small__greedy-max-age__s0__t5.json" in plans
    assert "small__greedy-max-age__s0__t10.json" in plans and len(plans) == 6
    assert json.loads((out / "run.json").read_text())["time_limits_s"] == [5.0, 10.0]

    rep = out / "report"
    assert (rep / "figures" / "anytime.png").stat().st_size > 5000
    md = (rep / "report.md").read_text()
    head = md.splitlines()[:6]
    assert any("DRL against classical on these instances" in line for line in head), head
    # The answer is given per budget, with the numbers of the table.
    greedy = df[df["solver"] == "greedy-max-age"]["weighted_aoi"].iloc[0]
    assert f"greedy-max-age {greedy:.2f}" in md
    assert "At 5 s per cell" in md and "At 10 s per cell" in md
    for budget in ("5 s", "10 s"):
        assert re.search(rf"\|\s*{budget}\s*\|\s*greedy-max-age\s*\|", md), budget
    assert "![anytime](figures/anytime.png)" in md


@pytest.mark.slow  # bad input exits 2: tests/test_cli.py
@pytest.mark.parametrize("bad", ["10,abc", "10,-1", "0", "", "inf", "10,,20"])
def test_a_bad_time_limit_list_exits_2_with_nothing_written(tmp_path, bad):
    inst = write_instance(tmp_path, {"horizon": 10, "devices": {"count": 2}}, "inst")
    out = tmp_path / "out"
    proc = aoibench(tmp_path, "run", inst, "--solvers", "random-walk", "--time-limit", bad,
                    "--out", out)
    assert proc.returncode == 2, proc.stderr
    assert "--time-limit" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()
