"""The CP-SAT model: integer weight scaling, limits, conformance."""

from __future__ import annotations

import pytest

from aoibench.problem import evaluate, load_instance
from aoibench.solvers.cpsat import CpSat, weight_scale
from aoibench.solvers.testing import check_solver
from tests.conftest import ROOT

TINY = ROOT / "instances" / "tiny"


def test_weight_scale_is_the_smallest_power_of_ten() -> None:
    assert weight_scale((1.0, 3.0)) == (1, False)
    assert weight_scale((0.5, 1.25, 2.0)) == (100, False)
    assert weight_scale((0.1 + 0.2,)) == (10, False)  # 3.0000000000000004 within 1e-9
    assert weight_scale((1 / 3,)) == (10**6, True)


def test_scaled_objective_is_reported_on_the_score_scale() -> None:
    # Weights 1, 2, 0.5 are scaled by 10 inside CP-SAT; meta must undo it.
    inst = load_instance(TINY / "tiny-3x3-u1-d3-9dir-lowbat.yaml")
    res = CpSat().solve(inst, time_limit_s=60)
    assert res.status == "optimal" and res.meta["weight_scale"] == 10
    assert res.meta["objective"] == pytest.approx(evaluate(inst, res.plan).weighted_aoi)


def test_rounded_weights_are_flagged(make_instance) -> None:
    inst = make_instance(
        grid={"size": 3, "cell_m": 100}, horizon=5, directions=5,
        devices={"cells": [[1, 1], [2, 1]], "weights": [1 / 3, 1.0], "coverage_radius_m": 100},
    )
    res = CpSat().solve(inst, time_limit_s=30)
    assert res.meta["weights_rounded"] is True and "rounded" in res.meta["note"]


def test_time_limited_cpsat_reports_feasible(make_instance) -> None:
    inst = make_instance(
        grid={"size": 6, "cell_m": 100}, horizon=24, directions=9, uav={"count": 1},
        devices={"count": 5, "seed": 2, "coverage_radius_m": 150},
    )
    res = CpSat().solve(inst, time_limit_s=0.3)
    assert res.status == "feasible"
    assert res.meta["gap"] is None or res.meta["gap"] > 0
    assert evaluate(inst, res.plan).weighted_aoi <= res.meta["objective"] + 1e-9


def test_cpsat_conforms() -> None:
    inst = load_instance(TINY / "tiny-4x4-u2-d2-5dir-lowbat.yaml")
    res = check_solver(CpSat(), inst)
    assert res is not None and res.status == "optimal" and res.meta["engine"] == "cp-sat"


def test_cpsat_records_its_incumbents_in_the_anytime_trace() -> None:
    inst = load_instance(TINY / "tiny-3x3-u1-d2-5dir.yaml")
    res = CpSat(warm_start=None).solve(inst, time_limit_s=30)
    assert res.status == "optimal" and res.anytime
    scores = [s for _, s in res.anytime]
    assert scores[-1] == pytest.approx(evaluate(inst, res.plan).weighted_aoi)
    assert res.meta["bound"] <= scores[-1] + 1e-9
