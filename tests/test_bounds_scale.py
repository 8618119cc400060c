"""The bounds at scale: the shared segment DP against a plain quadratic one, F's threshold /
arrival-slot data against the dense masks it replaces, F seeded from R never below R, a
mid-size bound within its budget, and milp/cpsat applicability from `model_size`."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from aoibench.problem import bounds as B
from aoibench.problem import evaluate, load_instance
from aoibench.solvers.registry import make_solver
from tests.conftest import ROOT

TINY = sorted((ROOT / "instances" / "tiny").glob("*.yaml"))


def _reference_segment_dp(theta, cost, seg, horizon):
    """The quadratic DP the module used before (every segment length explicit)."""
    d = len(theta)
    tf = theta[:, None] * seg[None, :]
    g = np.empty((d, horizon))
    for s in range(horizon - 1, -1, -1):
        stop = tf[:, horizon - s]
        if s + 1 <= horizon - 1:
            cand = tf[:, 1: horizon - s] + cost[:, s + 1: horizon] + g[:, s + 1: horizon]
            g[:, s] = np.minimum(cand.min(axis=1), stop)
        else:
            g[:, s] = stop
    return g[:, 0]


@pytest.mark.parametrize("horizon, amax", [(12, 30), (40, 5), (60, 7), (25, 1), (30, 30)])
def test_segment_dp_matches_the_quadratic_dp(horizon, amax) -> None:
    rng = np.random.default_rng(horizon * 31 + amax)
    theta = rng.uniform(0.5, 4.0, 6)
    cost = rng.uniform(0.0, 3 * amax, (6, horizon))
    cost[rng.uniform(size=cost.shape) < 0.3] = np.inf  # slots where no delivery is possible
    seg = B._segment_cost(horizon, amax)
    g0, x = B._segment_dp(theta, cost, seg, horizon, amax)
    np.testing.assert_allclose(g0, _reference_segment_dp(theta, cost, seg, horizon),
                               rtol=1e-12, atol=1e-9)
    # x is a minimiser: its deliveries, priced, give g0
    for r in range(6):
        slots = np.flatnonzero(x[r])
        assert x[r, 0] == 0 and np.isfinite(cost[r, slots]).all()
        ages = B._schedule_value(theta[r: r + 1], x[r: r + 1], amax)
        assert ages + cost[r, slots].sum() == pytest.approx(g0[r], rel=1e-12, abs=1e-9)


def _dense_masks(inst):
    """F's masks as the module built them before: [T+1, C] and [U, T+1, C] arrays."""
    tb = inst.tables
    horizon, nc = inst.horizon, inst.n_cells
    battery, cmin = int(inst.quanta), int(tb.cost.min())
    t = np.arange(horizon + 1)[:, None]
    active = (battery - cmin * (t - 1) >= tb.reserve[None, :]) & (t >= 1)
    after = tb.c_fly * np.maximum(tb.home - 1, 0)
    deliver = active & (battery - cmin * t >= after[None, :]) & (t <= horizon - 1)
    move_next = np.asarray(tb.move_next[:, : inst.directions])
    reach = np.zeros((inst.n_uav, horizon + 1, nc), dtype=bool)
    for u in range(inst.n_uav):
        layer = np.zeros(nc, dtype=bool)
        layer[int(tb.start_cell[u])] = True
        for s in range(1, horizon + 1):
            reach[u, s] = layer & active[s]
            nxt = np.zeros(nc, dtype=bool)
            nxt[move_next[reach[u, s]].ravel()] = True
            layer = nxt
    can = (reach & deliver[None]).any(axis=0)
    device_ok = (can[:, :, None] & tb.cover[None, :, :]).any(axis=1).T[:, :horizon]
    device_ok[:, 0] = False
    return active, deliver, reach, device_ok


@pytest.mark.parametrize(
    "data",
    [
        {"grid": {"size": 6}, "horizon": 40, "uav": {"count": 2, "start_depots": [0, 3]},
         "devices": {"count": 4, "seed": 3, "coverage_radius_m": 150},
         "energy": {"battery_j": 1500, "quanta": 30}},
        {"grid": {"size": 7}, "horizon": 25, "directions": 5, "uav": {"count": 3},
         "devices": {"count": 5, "seed": 2, "coverage_radius_m": 100}},
        {"grid": {"size": 5}, "horizon": 60, "devices": {"count": 3, "seed": 1},
         "energy": {"battery_j": 1000, "quanta": 20}},
    ],
    ids=["low-battery-2uav", "5dir-3uav", "lands-early"],
)
def test_fleet_data_equals_the_dense_masks(make_instance, data) -> None:
    inst = make_instance(**data)
    fd = B.fleet_data(inst)
    active, deliver, reach, device_ok = _dense_masks(inst)
    t = np.arange(inst.horizon + 1)[:, None]
    assert ((t >= 1) & (t <= fd.last_active[None, :]) == active).all()
    assert ((t >= 1) & (t <= fd.last_deliver[None, :]) == deliver).all()
    for u, start in enumerate(inst.tables.start_cell):
        arr = fd.arrival[list(fd.starts).index(int(start))]
        assert ((arr[None, :] <= t) & active == reach[u]).all()
    assert (fd.device_ok == device_ok).all()


@pytest.mark.slow  # seconds; the fast tier: the data and the DPs of the fleet bound (above)
def test_fleet_seeded_from_r_is_never_below_r(make_instance) -> None:
    # 12 devices, 2 UAVs: R takes its Lagrangian; its multipliers seed F.
    inst = make_instance(grid={"size": 9}, horizon=50, uav={"count": 2},
                         devices={"count": 12, "seed": 4, "coverage_radius_m": 250})
    r, lam = B._relaxation_r(inst)
    assert lam is not None and r.detail.startswith("lagrangian")
    one = B.fleet_bound(inst, time_limit_s=30, iters=1, start=lam)[0] / inst.horizon
    assert one >= r.weighted_aoi - 1e-9
    lb = B.lower_bound(inst, time_limit_s=10)
    f = next(b for b in lb.bounds if b.method == "fleet-lagrangian")
    assert f.weighted_aoi >= r.weighted_aoi - 1e-9 and "from R's multipliers" in f.detail


@pytest.mark.slow  # the fast tier: the fleet bound seeded from R on 9x9 / 2 UAVs (above)
def test_a_mid_size_bound_returns_within_its_budget_between_r_and_a_plan(make_instance) -> None:
    inst = make_instance(grid={"size": 25}, horizon=150, uav={"count": 4},
                         devices={"count": 40, "seed": 5, "coverage_radius_m": 400})
    budget = 4.0
    t0 = time.perf_counter()
    lb = B.lower_bound(inst, time_limit_s=budget)
    elapsed = time.perf_counter() - t0
    # the instance's tables are built inside too; one step past the budget at most (loaded CI)
    assert elapsed <= 2 * budget + 2
    r, f = (next(b for b in lb.bounds if b.method == m)
            for m in ("relaxation-R", "fleet-lagrangian"))
    assert f.weighted_aoi is not None and f.weighted_aoi >= r.weighted_aoi - 1e-9
    if f.budget_hit:
        assert "budget" in f.detail
    plan = make_solver("greedy-max-age").solve(inst).plan
    assert 0 < lb.weighted_aoi <= evaluate(inst, plan).weighted_aoi + 1e-9


def test_exact_fits_does_not_overflow_at_many_devices() -> None:
    assert not B._exact_fits(500, 16, 600, 30)
    assert B._exact_fits(3, 1, 30, 30)


@pytest.mark.parametrize("path", TINY[:4] + [ROOT / "instances" / "fig3-9dir-u1-d5.yaml"],
                         ids=lambda p: p.stem)
def test_model_size_is_the_networks_variable_count(path) -> None:
    from aoibench.solvers.timeexpanded import build_network, model_size

    inst = load_instance(path)
    assert model_size(inst) == build_network(inst).n_variables()


@pytest.mark.parametrize(
    "data",
    [{"grid": {"size": 6}, "horizon": 20, "uav": {"count": 3, "start_depots": [0, 0, 2]},
      "devices": {"count": 3, "seed": 1, "coverage_radius_m": 120}},
     {"grid": {"size": 8}, "horizon": 30, "directions": 5, "uav": {"count": 2},
      "devices": {"count": 4, "seed": 2}, "energy": {"battery_j": 1500, "quanta": 30}}],
    ids=["shared-start", "5dir"],
)
def test_model_size_on_generated_instances(make_instance, data) -> None:
    from aoibench.solvers.timeexpanded import build_network, model_size

    inst = make_instance(**data)
    assert model_size(inst) == build_network(inst).n_variables()


@pytest.mark.parametrize("solver", ["milp", "cpsat"])
def test_applicability_never_builds_the_network(make_instance, monkeypatch, solver) -> None:
    from aoibench.solvers import timeexpanded

    def boom(_inst):
        raise AssertionError("applicable() built the network")

    monkeypatch.setattr(timeexpanded, "build_network", boom)
    big = make_instance(grid={"size": 41}, horizon=200, uav={"count": 4},
                        devices={"count": 40, "seed": 1})
    reason = make_solver(solver).applicable(big)
    assert reason is not None and "max_vars=150000" in reason
    small = load_instance(TINY[0])
    assert make_solver(solver).applicable(small) is None
    assert math.isfinite(timeexpanded.model_size(big))
