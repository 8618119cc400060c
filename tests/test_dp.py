"""The exact DP: agrees with brute force over every plan, refuses big instances clearly."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from aoibench.problem import evaluate, load_instance, simulate_batch
from aoibench.solvers.base import NotApplicable
from aoibench.solvers.dp import DynamicProgramming
from aoibench.solvers.testing import check_solver
from tests.conftest import ROOT

TINY = ROOT / "instances" / "tiny"
PAPER = ROOT / "instances" / "paper" / "fig3-9dir-u1-d5.yaml"


def test_dp_matches_brute_force_over_all_plans(make_instance) -> None:
    # 10 single actions, 4 slots: all 10^4 open-loop plans simulated at once.
    inst = make_instance(
        grid={"size": 3, "cell_m": 100}, horizon=4, directions=5, uav={"count": 1},
        devices={"cells": [[2, 1]], "coverage_radius_m": 100},
        energy={"battery_j": 1000, "quanta": 12},
    )
    acts = [(v, w) for v in range(5) for w in range(2)]
    plans = np.array(list(itertools.product(range(len(acts)), repeat=inst.horizon)))
    moves = np.array([[acts[a][0] for a in p] for p in plans])[:, :, None]
    sched = np.array([[acts[a][1] for a in p] for p in plans])[:, :, None]
    best = simulate_batch(inst, moves, sched).weighted_age.sum(axis=1).min() / inst.horizon
    res = DynamicProgramming().solve(inst)
    assert res.status == "optimal"
    assert res.meta["objective"] == pytest.approx(best, abs=1e-12)
    assert evaluate(inst, res.plan).weighted_aoi == pytest.approx(best, abs=1e-12)


def test_dp_refuses_paper_instance_at_once() -> None:
    inst = load_instance(PAPER)
    solver = DynamicProgramming()
    reason = solver.applicable(inst)
    assert reason is not None and "max_bound=1e+08" in reason and "upper bound" in reason
    with pytest.raises(NotApplicable, match=r"upper bound [0-9.e+]+ .*max_bound"):
        solver.solve(inst)


def test_dp_refuses_when_a_layer_is_over_max_states() -> None:
    inst = load_instance(TINY / "tiny-3x3-u1-d2-5dir.yaml")
    with pytest.raises(NotApplicable, match=r"has \d+ reachable states, over the limit "
                                            r"max_states=20"):
        DynamicProgramming(max_states=20).solve(inst)


def test_dp_conforms_and_is_deterministic() -> None:
    inst = load_instance(TINY / "tiny-4x4-u1-d2-9dir-r150.yaml")
    res = check_solver(DynamicProgramming(), inst)
    assert res is not None and res.status == "optimal"


def test_dp_out_of_time_says_so_and_returns_no_plan() -> None:
    inst = load_instance(TINY / "tiny-5x5-u1-d3-9dir-w.yaml")
    with pytest.raises(NotApplicable, match="time limit of 0 s"):
        DynamicProgramming().solve(inst, time_limit_s=0.0)
