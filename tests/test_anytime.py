"""The shared anytime-trace format: `[wall_s, weighted_aoi]` pairs in every cell."""

from __future__ import annotations

import numpy as np
import pytest

from aoibench.harness.cell import solve_cell
from aoibench.problem import evaluate, make_plan
from aoibench.problem.anytime import AnytimePoint, AnytimeTrace, check_trace, trace_problem
from tests.conftest import ROOT

PLUGINS = ROOT / "tests" / "plugins"


@pytest.fixture
def plugins(monkeypatch):
    import sys

    monkeypatch.syspath_prepend(str(PLUGINS))
    sys.modules.pop("aoibench_test_solvers", None)
    from aoibench_test_solvers import TARGETS

    monkeypatch.setenv("AOIBENCH_EXTRA_SOLVERS", ",".join(f"{k}={v}" for k, v in TARGETS.items()))


def test_trace_records_resimulated_scores(make_instance) -> None:
    inst = make_instance(horizon=8)
    tr = AnytimeTrace(inst, "test")
    moves = np.zeros((inst.horizon, inst.n_uav), dtype=int)
    sched = np.ones((inst.horizon, inst.n_uav), dtype=int)
    s = tr.record_plan(moves, sched)
    assert s == evaluate(inst, make_plan(inst, "test", moves, sched)).weighted_aoi
    (p,) = tr.points()
    assert isinstance(p, AnytimePoint) and p.wall_s >= 0 and p.weighted_aoi == s
    assert np.array_equal(p.moves, moves) and np.array_equal(p.schedule, sched)


def test_one_shot_cell_has_one_point_equal_to_its_score(make_instance) -> None:
    inst = make_instance(horizon=10)
    row = solve_cell(inst, "greedy-max-age")
    assert len(row["anytime"]) == 1
    assert row["anytime"][0][1] == row["weighted_aoi"]
    assert row["anytime"][0][0] == pytest.approx(row["wall_s"], abs=1e-3)
    # its plan is kept with the point: the final plan
    assert row["anytime_plan"] == [0]
    assert row["anytime_plans"][0]["moves"] == row["plan"]["moves"]


@pytest.mark.parametrize("bad", [[[1.0]], [[2.0, 1.0], [1.0, 1.0]], [[0.0, float("nan")]],
                                 [[-1.0, 3.0]]])
def test_malformed_traces_are_refused(bad) -> None:
    with pytest.raises(ValueError):
        check_trace(bad)


def test_every_point_is_resimulated_and_kept_with_its_plan(make_instance) -> None:
    inst = make_instance(horizon=12, devices={"count": 3, "seed": 2})
    row = solve_cell(inst, "lns", time_limit_s=1.0, options={"window": 4})
    assert row["status"] == "feasible"
    assert len(row["anytime_plan"]) == len(row["anytime"]) >= 2
    for (_, score), idx in zip(row["anytime"], row["anytime_plan"], strict=True):
        p = row["anytime_plans"][idx]
        assert score == evaluate(inst, make_plan(inst, "lns", p["moves"], p["schedule"])
                                 ).weighted_aoi
    plan = make_plan(inst, "lns", row["plan"]["moves"], row["plan"]["schedule"])
    assert trace_problem(inst, row, plan) is None
    # a stored point edited after the fact is caught (what `aoibench verify` runs)
    row["anytime"][0][1] *= 0.5
    assert "anytime point 0" in trace_problem(inst, row, plan)


def test_a_lying_trace_makes_the_cell_an_error_naming_the_point(make_instance, plugins
                                                                ) -> None:
    inst = make_instance(horizon=10)
    row = solve_cell(inst, "test-lying-trace")
    assert row["status"] == "error"
    assert "anytime point 0" in row["message"] and "re-simulates to" in row["message"]
    assert "plan" not in row and "weighted_aoi" not in row


def test_bare_score_points_are_dropped_with_a_warning(make_instance, plugins) -> None:
    inst = make_instance(horizon=10)
    row = solve_cell(inst, "test-bare-trace")
    assert row["status"] == "feasible"
    assert len(row["anytime"]) == 1 and row["anytime"][0][1] == row["weighted_aoi"]
    (warning,) = row["warnings"]
    assert "2 anytime point(s) without a plan dropped" in warning
