"""The window bound (`aoibench.problem.windowbound`): its cuts hold on every simulated plan,
it never exceeds an exact optimum, it starts where the fleet bound stops, and it sees travel
that the fleet bound averages away."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aoibench.problem import evaluate, load_instance
from aoibench.problem.bounds import _relaxation_r, relaxation_f
from aoibench.problem.instance import parse_instance
from aoibench.problem.simulator import simulate_batch
from aoibench.problem.windowbound import (
    Cuts,
    device_distance,
    distinct_cap,
    make_cuts,
    window_bound,
)
from aoibench.solvers.dp import DynamicProgramming
from aoibench.solvers.milp import Milp
from aoibench.solvers.registry import make_solver
from tests.conftest import ROOT

TINY = sorted((ROOT / "instances" / "tiny").glob("*.yaml"))
HARD = sorted((ROOT / "instances" / "hard").glob("*.yaml"))
LIGHT_DP = [p for p in TINY if p.stem not in {"tiny-3x3-u2-d2-9dir-lowbat",
                                              "tiny-3x3-u2-d3-5dir-r100", "tiny-5x5-u1-d3-9dir-w"}]


def _sparse(n: int, horizon: int, uavs: int, devices: int, seed: int, radius: float = 0.0,
            quanta: int = 400, dirs: int = 5):
    """Devices covered from their own cell only (radius 0): far apart cover sets."""
    return parse_instance(
        {"grid": {"size": n}, "horizon": horizon, "directions": dirs, "uav": {"count": uavs},
         "devices": {"count": devices, "seed": seed, "coverage_radius_m": radius,
                     "weights": [1.0 + (seed + k) % 3 for k in range(devices)]},
         "energy": {"battery_j": 50.0 * quanta, "quanta": quanta}},
        source="<test>", default_name="sparse")


def _cut_lhs(cuts: Cuts, delivered: np.ndarray) -> np.ndarray:
    """[B, K, T+1] sum_{d in Q_k} y_{d,W} of simulated deliveries [B, T, D] (slot t = column
    t-1) for every window start a, 0 where cut k has no window at a."""
    b, horizon, _ = delivered.shape
    x = np.zeros((b, delivered.shape[2], horizon + 1))
    x[:, :, 1:] = delivered.transpose(0, 2, 1)
    cs = np.concatenate([np.zeros(x.shape[:2] + (1,)), np.cumsum(x, axis=2)], axis=2)
    out = np.zeros((b, cuts.size, horizon + 1))
    for k in range(cuts.size):
        w = int(cuts.width[k])
        a = np.arange(1, horizon - w + 1)  # windows a..a+w-1 within 1..T-1
        q = np.flatnonzero(cuts.member[k])
        out[:, k, a] = (cs[:, q][:, :, a + w] - cs[:, q][:, :, a] > 0).sum(axis=1)
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_cut_holds_on_random_and_planned_plans(seed) -> None:
    # Random walks with random schedules deliver whenever they happen to cover a device: the
    # plans a cut with a wrong distance or a wrong cap would fail first. Planners add plans
    # that deliver on purpose.
    rng = np.random.default_rng(seed)
    inst = _sparse(7, 40, 2, 7, seed, radius=100.0, dirs=[5, 9][seed % 2])
    cuts = make_cuts(inst)
    assert cuts.size > 0
    moves = rng.integers(0, inst.directions, size=(256, inst.horizon, inst.n_uav))
    sched = rng.integers(0, inst.n_devices, size=(256, inst.horizon, inst.n_uav))
    plans = [make_solver(name).solve(inst, seed=seed).plan
             for name in ("greedy-max-age", "tour", "random-walk")]
    moves = np.concatenate([moves, np.stack([p.moves for p in plans])])
    sched = np.concatenate([sched, np.stack([p.schedule for p in plans])])
    traj = simulate_batch(inst, moves, sched)
    assert traj.delivered.sum() > 0
    lhs = _cut_lhs(cuts, traj.delivered)
    rhs = inst.n_uav * cuts.cap[None, :, None]
    assert (lhs <= rhs).all()
    assert (lhs == rhs).any()  # some plan meets a cut with equality: the caps are not loose


def test_distinct_cap_counts_the_gaps_a_walk_must_fly() -> None:
    # three devices on a line 3 moves apart: two fit in 4 slots, three need 7
    delta = np.array([[0, 3, 6], [3, 0, 3], [6, 3, 0]])
    q = np.arange(3)
    assert [distinct_cap(delta, q, w) for w in (1, 3, 4, 6, 7, 20)] == [1, 1, 2, 2, 3, 3]


def test_device_distance_is_symmetric_and_zero_where_cover_sets_meet() -> None:
    inst = _sparse(6, 20, 1, 5, 3, radius=0.0)
    delta = device_distance(inst)
    assert (delta == delta.T).all() and (np.diag(delta) == 0).all()
    cells = [int(np.flatnonzero(np.asarray(inst.tables.cover)[:, d])[0])
             for d in range(inst.n_devices)]
    n = inst.n
    for a in range(inst.n_devices):  # 5 directions, radius 0: the Manhattan distance
        for b in range(inst.n_devices):
            ca, cb = cells[a], cells[b]
            assert delta[a, b] == abs(ca % n - cb % n) + abs(ca // n - cb // n)


@pytest.mark.parametrize("path", LIGHT_DP, ids=lambda p: p.stem)
def test_window_bound_is_at_most_the_dp_optimum(path) -> None:
    inst = load_instance(path)
    opt = DynamicProgramming().solve(inst).meta["objective"]
    assert window_bound(inst, time_limit_s=3).weighted_aoi <= opt + 1e-9


@pytest.mark.slow
@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(3, 4), horizon=st.integers(4, 12), devices=st.integers(1, 3),
       seed=st.integers(0, 50), radius=st.sampled_from([0.0, 100.0, 150.0]),
       quanta=st.sampled_from([12, 20, 200]), dirs=st.sampled_from([5, 9]))
def test_window_bound_never_exceeds_the_dp_optimum_on_generated_instances(
        n, horizon, devices, seed, radius, quanta, dirs) -> None:
    inst = _sparse(n, horizon, 1, devices, seed, radius, quanta, dirs)
    opt = DynamicProgramming().solve(inst).meta["objective"]
    assert window_bound(inst, time_limit_s=3).weighted_aoi <= opt + 1e-9


@pytest.mark.slow
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(horizon=st.integers(5, 9), devices=st.integers(3, 4), seed=st.integers(0, 50),
       radius=st.sampled_from([0.0, 100.0]), dirs=st.sampled_from([5, 9]))
def test_window_bound_never_exceeds_the_exact_optimum_with_two_uavs(
        horizon, devices, seed, radius, dirs) -> None:
    inst = _sparse(4, horizon, 2, devices, seed, radius, 200, dirs)
    res = Milp(warm_start=None).solve(inst, time_limit_s=60)
    assert res.status == "optimal"
    assert window_bound(inst, time_limit_s=3).weighted_aoi <= res.meta["objective"] + 1e-9


def test_window_bound_starts_where_the_fleet_bound_stops() -> None:
    # Its first phase is F's ascent step for step: with no cut that can bind (one UAV per
    # device group, cover sets that meet) it returns F's value exactly; with cuts, the joint
    # ascent starts at F's best multipliers, so it is never below F of the same steps.
    dense = _sparse(4, 20, 2, 3, 1, radius=400.0)
    assert make_cuts(dense).size == 0
    r, lam = _relaxation_r(dense)
    f = relaxation_f(dense, time_limit_s=60, start=lam, steps=80)
    w = window_bound(dense, time_limit_s=60, fleet_steps=80)
    assert w.weighted_aoi == max(r.weighted_aoi, f.weighted_aoi)  # both are in it
    assert w.detail.startswith("80 fleet steps, then 0 steps")
    inst = _sparse(9, 40, 2, 6, 4)
    _, lam = _relaxation_r(inst)
    f = relaxation_f(inst, time_limit_s=60, start=lam, steps=150)
    w = window_bound(inst, time_limit_s=60, fleet_steps=150, steps=200)
    assert make_cuts(inst).size > 0 and w.weighted_aoi >= f.weighted_aoi


def test_window_bound_sees_the_travel_the_fleet_bound_averages_away() -> None:
    # Two UAVs, six devices far apart on a 9x9 grid: F lets each UAV time-share between cover
    # sets with no travel; the cuts do not.
    inst = _sparse(9, 40, 2, 6, 4)
    _, lam = _relaxation_r(inst)
    f = relaxation_f(inst, time_limit_s=60, start=lam, steps=400)
    w = window_bound(inst, time_limit_s=60, fleet_steps=400, steps=600)
    plan = evaluate(inst, make_solver("tour").solve(inst).plan).weighted_aoi
    assert w.weighted_aoi <= plan
    assert w.weighted_aoi > 1.2 * f.weighted_aoi, (w, f)


@pytest.mark.slow
@pytest.mark.parametrize("path", HARD, ids=lambda p: p.stem)
def test_window_bound_is_below_every_plan_found_on_the_hard_instances(path) -> None:
    inst = load_instance(path)
    lb = window_bound(inst, time_limit_s=5).weighted_aoi
    for name, seed in (("greedy-max-age", 0), ("tour", 0), ("random-walk", 1)):
        plan = make_solver(name).solve(inst, seed=seed).plan
        assert lb <= evaluate(inst, plan).weighted_aoi + 1e-9, name


def test_a_window_bound_too_large_is_refused_with_its_limit(monkeypatch) -> None:
    from aoibench.problem import windowbound

    monkeypatch.setattr(windowbound, "CREDIT_MAX_ENTRIES", 10)
    b = window_bound(load_instance(TINY[0]), time_limit_s=1)
    assert b.weighted_aoi is None and "CREDIT_MAX_ENTRIES = 10" in b.detail


def test_bound_command_adds_the_window_bound(tmp_path, aoibench_cmd) -> None:
    import json
    import subprocess

    from tests.conftest import write_instance

    path = write_instance(tmp_path, {
        "grid": {"size": 9}, "horizon": 40, "directions": 5, "uav": {"count": 2},
        "devices": {"count": 6, "seed": 4, "coverage_radius_m": 0.0},
        "energy": {"battery_j": 20000.0, "quanta": 400}}, "sparse")
    out = subprocess.run([*aoibench_cmd, "bound", str(path), "--json", "--window",
                          "--time-limit", "3"], capture_output=True, text=True, check=True)
    data = json.loads(out.stdout)
    methods = {b["method"]: b["weighted_aoi"] for b in data["bounds"]}
    assert set(methods) == {"relaxation-R", "fleet-lagrangian", "fleet-window"}
    assert data["weighted_aoi"] == max(methods.values()) == methods["fleet-window"]
    assert data["method"].startswith("fleet-window")
