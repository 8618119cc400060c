"""The Pyomo + HiGHS integer program: landing and reserve, limits, size refusal."""

from __future__ import annotations

import numpy as np
import pytest

from aoibench.problem import evaluate, extra_metrics, load_instance
from aoibench.problem.scoring import simulate_plan
from aoibench.solvers.base import NotApplicable
from aoibench.solvers.milp import Milp
from aoibench.solvers.registry import make_solver
from aoibench.solvers.testing import check_solver
from aoibench.solvers.timeexpanded import build_network, solution_from_plan
from tests.conftest import ROOT

TINY = ROOT / "instances" / "tiny"


@pytest.mark.slow  # the fast tier: a low-battery instance in tests/test_exact_agreement.py
def test_low_battery_optimum_lands_and_never_needs_a_forced_return() -> None:
    # With 20 quanta the UAV must land; the model's landing is a hover on the depot that the
    # simulator turns into a landing, so every override must happen on a depot.
    inst = load_instance(TINY / "tiny-3x3-u1-d3-9dir-lowbat.yaml")
    res = Milp().solve(inst, time_limit_s=60)
    assert res.status == "optimal"
    tr = simulate_plan(inst, res.plan)
    assert extra_metrics(inst, tr)["landed_at_slot"][0] is not None
    home = inst.tables.home
    switched = np.argwhere(tr.switched[0])
    assert len(switched) > 0
    for t, u in switched:
        assert home[tr.pos[0, t, u]] == 0, "the model relied on a forced return"
    assert evaluate(inst, res.plan).weighted_aoi == pytest.approx(res.meta["objective"])


def test_warm_start_solution_of_any_plan_satisfies_reserve_and_battery() -> None:
    # A plan the safety rule overrides (random walk on a low battery) maps into the model.
    inst = load_instance(TINY / "tiny-5x5-u1-d2-5dir-lowbat.yaml")
    plan = make_solver("random-walk").solve(inst, seed=3).plan
    net = build_network(inst)
    val = solution_from_plan(inst, net, plan)
    for (u, c, t), _ in val["x"].items():
        if t >= 2:
            assert val["e"][(u, t)] >= net.reserve[c]
    assert all(0 <= e <= net.battery for e in val["e"].values())
    objective = sum(net.weights[d] * k for (d, _, k) in val["a"]) / inst.horizon
    assert objective == pytest.approx(evaluate(inst, plan).weighted_aoi)


def test_time_limited_milp_reports_feasible_with_gap(make_instance) -> None:
    inst = make_instance(
        grid={"size": 6, "cell_m": 100}, horizon=24, directions=9, uav={"count": 1},
        devices={"count": 5, "seed": 2, "coverage_radius_m": 150},
    )
    # Stopped at its limit it is never `optimal`: `feasible` with a gap, or, on a machine
    # slow enough that the model's translation into HiGHS would not fit in 1 s, `timeout`
    # with its warm start (tested below)
    res = Milp().solve(inst, time_limit_s=1.0)
    assert res.status in ("feasible", "timeout")
    assert res.meta["gap"] is None or res.meta["gap"] > 0
    score = evaluate(inst, res.plan).weighted_aoi
    assert score <= res.meta["objective"] + 1e-9
    if res.meta["bound"] is not None:
        assert res.meta["bound"] <= res.meta["objective"] + 1e-9


def test_milp_that_cannot_start_highs_in_its_limit_says_so(make_instance) -> None:
    inst = make_instance(
        grid={"size": 6, "cell_m": 100}, horizon=24, directions=9, uav={"count": 1},
        devices={"count": 5, "seed": 2, "coverage_radius_m": 150},
    )
    res = Milp().solve(inst, time_limit_s=0.05)
    assert res.status == "timeout" and "HiGHS did not run" in res.meta["message"]
    assert res.meta["incumbent"] == "warm start (greedy-max-age)"
    assert evaluate(inst, res.plan).weighted_aoi == pytest.approx(res.meta["objective"])


def test_milp_refuses_a_model_over_its_size_limit() -> None:
    inst = load_instance(TINY / "tiny-3x3-u1-d2-5dir.yaml")
    solver = Milp(max_vars=100)
    assert "max_vars=100" in (solver.applicable(inst) or "")
    with pytest.raises(NotApplicable, match=r"about \d+ variables"):
        solver.solve(inst)


def test_milp_conforms() -> None:
    inst = load_instance(TINY / "tiny-3x3-u2-d3-5dir-r100.yaml")
    res = check_solver(Milp(), inst)
    assert res is not None and res.status == "optimal" and res.meta["engine"] == "highs"


@pytest.mark.slow  # the fast tier runs the root bound (the default) in the time-limited test
def test_milp_root_bound_is_the_better_of_highs_and_the_fleet_bound(make_instance) -> None:
    inst = make_instance(
        grid={"size": 6, "cell_m": 100}, horizon=30, directions=9, uav={"count": 1},
        devices={"count": 5, "seed": 2, "coverage_radius_m": 150},
        energy={"battery_j": 2000, "quanta": 40},
    )
    res = Milp().solve(inst, time_limit_s=3.0)
    meta = res.meta
    assert meta["problem_bound"] is not None and meta["bound_source"]
    assert meta["bound"] >= max(meta["problem_bound"], meta["engine_bound"] or 0.0) - 1e-9 or (
        res.status == "optimal")
    assert meta["bound"] <= evaluate(inst, res.plan).weighted_aoi + 1e-9
    plain = Milp(root_bound=False).solve(inst, time_limit_s=1.0).meta
    assert "problem_bound" not in plain and plain["bound_source"] == "highs"


def test_milp_options_are_typed() -> None:
    from aoibench.problem import InputError

    with pytest.raises(InputError, match="root_bound"):
        Milp.check_options({"root_bound": "yes"})
