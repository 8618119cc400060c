"""`benchmarks/bound_dual.py --cuts`: the bracket [best L, master] of the dual of relaxation F
plus the window cuts, checked against dp's optima where the cuts bind (devices on single
cells, far apart for their horizon)."""

from __future__ import annotations

import sys

import pytest

from aoibench.library.store import BestPlan, Entry
from aoibench.problem import evaluate
from aoibench.problem.windowbound import make_cuts
from aoibench.solvers.dp import DynamicProgramming
from tests.conftest import ROOT
from tests.test_bounds import _generated

sys.path.insert(0, str(ROOT / "benchmarks"))
from bound_dual import dual_interval, window_interval  # noqa: E402

# (grid, horizon, UAVs, devices, seed, radius, battery, directions)
CASES = [(4, 10, 1, 3, 3, 0.0, 200, 5), (5, 10, 1, 3, 1, 0.0, 200, 5)]


@pytest.mark.parametrize("case", CASES, ids=str)
def test_window_bracket_holds_the_optimum_and_closes(case):
    inst = _generated(*case)
    assert make_cuts(inst).size > 0
    plan = DynamicProgramming().solve(inst).plan
    opt = evaluate(inst, plan).weighted_aoi
    r = window_interval(Entry(inst, best=BestPlan(opt, plan.moves, plan.schedule, "dp")),
                        cg_seconds=20.0, fleet_seconds=0.5)
    assert r["cut_rows"] > 0  # the master needed cut rows: their path is exercised
    assert r["dual_lb"] <= opt + 1e-9  # a valid bound (weak duality)
    assert r["dual_lb"] >= r["subgradient"] - 1e-9  # it starts from F's ascent
    assert r["master"] <= opt + 1e-9  # the optimal plan is one of the master's points
    assert r["complete"]  # small: the master is solved and every cut separated
    assert r["dual_lb"] == pytest.approx(r["master"], rel=1e-5)


def test_fleet_bracket_holds_the_optimum():
    inst = _generated(*CASES[0])
    opt = evaluate(inst, DynamicProgramming().solve(inst).plan).weighted_aoi
    r = dual_interval(inst, cg_seconds=5.0)
    assert r["subgradient"] <= r["dual_lb"] + 1e-9 <= opt + 2e-9
    assert r["dual_lb"] <= r["master"] + 1e-6  # the master's LP is >= every L_F
    # F alone is weaker than F plus the cuts here: the cuts are what bind
    w = window_interval(Entry(inst), cg_seconds=5.0, fleet_seconds=0.5)
    assert w["dual_lb"] > r["master"] + 1e-6
