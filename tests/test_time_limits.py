"""The closed-loop planners keep to their time limit: given 0.5 s on an instance they cannot
finish in that time, they return a valid plan within it (generous bound: this is no timing
benchmark), with status `timeout` and the slot at which they stopped planning."""

import time

import pytest

from aoibench.problem import evaluate, parse_instance
from aoibench.solvers.registry import make_solver
from tests.conftest import slow_except

LIMIT_S = 0.5


@pytest.fixture(scope="module")
def big():
    inst = parse_instance({
        "name": "big", "grid": {"size": 61}, "horizon": 3000, "directions": 9,
        "uav": {"count": 8}, "depots": [[15, 15], [45, 15], [15, 45], [45, 45]],
        "devices": {"count": 200, "seed": 0, "coverage_radius_m": 250.0},
        "energy": {"battery_j": 12500.0, "quanta": 250}})
    inst.tables  # noqa: B018 (the instance's own tables are every consumer's, built before)
    return inst


# The fast tier: tour (the planner with the most work per slot); the slow tier: all four.
@pytest.mark.parametrize("solver", slow_except(["greedy-max-age", "max-weight", "whittle", "tour"],
                                               "tour"))
def test_returns_within_its_limit(big, solver):
    t0 = time.perf_counter()
    res = make_solver(solver).solve(big, seed=0, time_limit_s=LIMIT_S)
    wall = time.perf_counter() - t0
    assert wall < LIMIT_S + 1.0, f"{solver} took {wall:.2f} s on a {LIMIT_S} s limit"
    assert res.status == "timeout"
    assert 1 <= res.meta["stopped_at_slot"] <= big.horizon
    assert res.plan.moves.shape == (big.horizon, big.n_uav)
    assert evaluate(big, res.plan).weighted_aoi > 0


def test_without_a_limit_nothing_times_out(make_instance):
    inst = make_instance(grid={"size": 9}, horizon=40, uav={"count": 2},
                         devices={"count": 4, "coverage_radius_m": 150.0})
    for solver in ("greedy-max-age", "tour"):
        res = make_solver(solver).solve(inst, seed=0)
        assert res.status == "feasible" and "stopped_at_slot" not in res.meta


@pytest.mark.slow  # the fast tier: lns at its limit in tests/test_lns.py
def test_lns_stops_at_its_limit_on_a_big_grid():
    inst = parse_instance({
        "name": "lns-big", "grid": {"size": 41}, "horizon": 400, "uav": {"count": 4},
        "depots": [[10, 10], [30, 10], [10, 30], [30, 30]],
        "devices": {"count": 60, "seed": 0, "coverage_radius_m": 250.0},
        "energy": {"battery_j": 10000.0, "quanta": 200}})
    inst.tables  # noqa: B018
    t0 = time.perf_counter()
    res = make_solver("lns").solve(inst, seed=0, time_limit_s=3.0)
    wall = time.perf_counter() - t0
    assert wall < 3.0 + 2.0, f"lns took {wall:.2f} s on a 3 s limit"
    assert res.meta["max_window"] >= 1 and res.meta["stopped"] == "time limit"
