"""The shared anytime-trace format: `[wall_s, weighted_aoi]` pairs in every cell."""

from __future__ import annotations

import numpy as np
import pytest

from aoibench.harness.cell import solve_cell
from aoibench.problem import evaluate, make_plan
from aoibench.problem.anytime import AnytimeTrace, check_trace


def test_trace_records_resimulated_scores(make_instance) -> None:
    inst = make_instance(horizon=8)
    tr = AnytimeTrace(inst, "test")
    moves = np.zeros((inst.horizon, inst.n_uav), dtype=int)
    sched = np.ones((inst.horizon, inst.n_uav), dtype=int)
    s = tr.record_plan(moves, sched)
    assert s == evaluate(inst, make_plan(inst, "test", moves, sched)).weighted_aoi
    (w, v), = tr.points()
    assert w >= 0 and v == s


def test_one_shot_cell_has_one_point_equal_to_its_score(make_instance) -> None:
    inst = make_instance(horizon=10)
    row = solve_cell(inst, "greedy-max-age")
    assert len(row["anytime"]) == 1
    assert row["anytime"][0][1] == row["weighted_aoi"]
    assert row["anytime"][0][0] == pytest.approx(row["wall_s"], abs=1e-3)


@pytest.mark.parametrize("bad", [[[1.0]], [[2.0, 1.0], [1.0, 1.0]], [[0.0, float("nan")]],
                                 [[-1.0, 3.0]]])
def test_malformed_traces_are_refused(bad) -> None:
    with pytest.raises(ValueError):
        check_trace(bad)
