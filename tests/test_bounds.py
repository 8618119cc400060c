"""The AoI lower bounds (relaxation R, the fleet bound): valid against exact optima on tiny and
generated instances and against every plan found on the hard ones; budgets, refusals, CLI,
and the harness check of every cell."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aoibench.problem import evaluate, load_instance
from aoibench.problem.bounds import (
    exact_relaxation,
    kadota_bound,
    lagrangian_bound,
    lower_bound,
)
from aoibench.problem.instance import parse_instance
from aoibench.solvers.dp import DynamicProgramming
from aoibench.solvers.milp import Milp
from aoibench.solvers.registry import make_solver
from tests.conftest import ROOT

TINY = sorted((ROOT / "instances" / "tiny").glob("*.yaml"))
HEAVY_DP = {"tiny-3x3-u2-d2-9dir-lowbat", "tiny-3x3-u2-d3-5dir-r100", "tiny-5x5-u1-d3-9dir-w"}


# The heavy ones are slow (CI runs the slow tier too): exactness is never skipped.
@pytest.mark.parametrize(
    "path",
    [pytest.param(p, id=p.stem, marks=pytest.mark.slow if p.stem in HEAVY_DP else [])
     for p in TINY],
)
def test_bound_is_at_most_the_dp_optimum(path) -> None:
    inst = load_instance(path)
    opt = DynamicProgramming().solve(inst).meta["objective"]
    assert lower_bound(inst).weighted_aoi <= opt + 1e-9


@pytest.mark.slow  # the fast tier has the light ones against the DP
@pytest.mark.parametrize("path", [p for p in TINY if p.stem in HEAVY_DP], ids=lambda p: p.stem)
def test_bound_is_at_most_the_milp_optimum_on_the_heavy_ones(path) -> None:
    # Same check without the slow DP: the MILP's optimum equals the DP's (agreement test).
    inst = load_instance(path)
    res = Milp().solve(inst, time_limit_s=60)
    assert res.status == "optimal"
    assert lower_bound(inst).weighted_aoi <= res.meta["objective"] + 1e-9


@pytest.mark.parametrize("d, u, horizon, amax", [(4, 1, 20, 30), (5, 2, 12, 30), (4, 1, 30, 6)])
def test_lagrangian_never_exceeds_the_exact_relaxation(d, u, horizon, amax) -> None:
    theta = np.random.default_rng(d * 100 + horizon).uniform(0.5, 3.0, d)
    exact = exact_relaxation(theta, u, horizon, amax)
    lagr, _ = lagrangian_bound(theta, u, horizon, amax)
    assert lagr <= exact + 1e-9
    assert lagr >= 0.9 * exact  # and it is not a trivial bound


def test_exact_relaxation_of_one_device_one_uav() -> None:
    # One device, one UAV: deliver every slot, so A(t) = 1 for every t.
    assert exact_relaxation(np.array([2.0]), 1, 7, 30) == pytest.approx(14.0)


@pytest.mark.slow  # the bound at scale: tests/test_bounds_scale.py in the fast tier
def test_large_instance_uses_a_valid_lagrangian_bound(make_instance) -> None:
    inst = make_instance(
        grid={"size": 11, "cell_m": 100}, horizon=120, uav={"count": 4},
        devices={"count": 30, "seed": 1, "weights": [1.0 + (k % 4) for k in range(30)]},
    )
    lb = lower_bound(inst, time_limit_s=10)
    r = next(b for b in lb.bounds if b.method == "relaxation-R")
    assert r.detail.startswith("lagrangian") and not r.exact
    assert lb.kadota_steady_state == pytest.approx(kadota_bound(np.array(inst.weights), 4))
    greedy = evaluate(inst, make_solver("greedy-max-age").solve(inst).plan).weighted_aoi
    assert 0 < lb.weighted_aoi <= greedy
    assert lb.weighted_aoi == max(b.weighted_aoi for b in lb.bounds)


def test_bound_command_prints_both_numbers(aoibench_cmd) -> None:
    path = TINY[0]
    out = subprocess.run([*aoibench_cmd, "bound", str(path), "--json"], capture_output=True,
                         text=True, check=True).stdout
    data = json.loads(out)
    assert data["instance"] == path.stem
    assert data["weighted_aoi"] == pytest.approx(lower_bound(load_instance(path)).weighted_aoi)
    assert data["kadota_steady_state"] > 0 and data["method"]
    methods = {b["method"]: b for b in data["bounds"]}
    one_uav = load_instance(path).n_uav == 1  # then the pair bound runs too
    assert set(methods) == {"relaxation-R", "fleet-lagrangian"} | ({"pair-dp"} if one_uav
                                                                   else set())
    assert data["best"]["weighted_aoi"] == max(b["weighted_aoi"] for b in data["bounds"])


def test_cell_records_the_bound_and_its_certified_gap() -> None:
    from aoibench.harness.cell import solve_cell

    inst = load_instance(TINY[0])
    row = solve_cell(inst, "greedy-max-age")
    assert row["status"] == "feasible"
    assert row["best_bound"] == pytest.approx(lower_bound(inst, time_limit_s=20).weighted_aoi)
    from aoibench.harness.lowerbound import RUN_BOUND  # the suite's (conftest: AOIBENCH_BOUND)

    assert row["bound_budget"] == RUN_BOUND.to_json()
    assert row["certified_gap"] == pytest.approx(row["weighted_aoi"] / row["best_bound"])
    assert row["certified_gap"] >= 1.0


def test_cell_with_a_bound_above_the_plan_is_an_internal_error(monkeypatch) -> None:
    from dataclasses import replace

    from aoibench.harness import cell
    from aoibench.harness.lowerbound import BoundBook, compute_bound

    inst = load_instance(TINY[0])
    book = BoundBook(None)
    book.put(replace(compute_bound(inst), weighted_aoi=1e9))
    monkeypatch.setattr(cell, "_BOOK", book)
    row = cell.solve_cell(inst, "greedy-max-age")
    assert row["status"] == "error" and "plan" not in row
    assert "lower bound" in row["message"] and "internal error" in row["message"]


def test_a_stored_bound_recomputes_from_its_steps_without_a_clock() -> None:
    from aoibench.harness.lowerbound import BoundBudget, compute_bound, recompute

    for path in TINY[:3]:
        inst = load_instance(path)
        for budget in (BoundBudget(20.0, 3000), BoundBudget(20.0, 7), BoundBudget(0.01, 3000)):
            b = compute_bound(inst, budget)
            assert b.fleet_steps <= budget.iters
            assert recompute(inst, b) == b.weighted_aoi


# --- validity on generated instances: short batteries, sparse coverage, 2 UAVs -------------



def _generated(n: int, horizon: int, uavs: int, devices: int, seed: int, radius: float | None,
               quanta: int, dirs: int):
    dev: dict = {"count": devices, "seed": seed, "weights": [1.0 + (seed + k) % 3
                                                               for k in range(devices)]}
    if radius is not None:
        dev["coverage_radius_m"] = radius
    return parse_instance(
        {"grid": {"size": n}, "horizon": horizon, "directions": dirs, "uav": {"count": uavs},
         "devices": dev, "energy": {"battery_j": 50.0 * quanta, "quanta": quanta}},
        source="<hypothesis>", default_name="gen")


SMALL = dict(
    n=st.integers(3, 4), horizon=st.integers(4, 12), devices=st.integers(1, 3),
    seed=st.integers(0, 50), radius=st.sampled_from([None, 0.0, 100.0, 150.0]),
    quanta=st.sampled_from([12, 20, 30, 200]), dirs=st.sampled_from([5, 9]),
)


@pytest.mark.slow  # the fast tier: the tiny instances against the DP, above
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(**SMALL)
def test_bound_never_exceeds_the_dp_optimum_on_generated_instances(
        n, horizon, devices, seed, radius, quanta, dirs) -> None:
    # quanta 12-30 at 3-5 quanta a slot: the UAV must land before the horizon ends
    inst = _generated(n, horizon, 1, devices, seed, radius, quanta, dirs)
    opt = DynamicProgramming().solve(inst).meta["objective"]
    lb = lower_bound(inst, time_limit_s=10)
    assert all(b.weighted_aoi <= opt + 1e-9 for b in lb.bounds if b.weighted_aoi is not None)


@pytest.mark.slow
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.just(3), horizon=st.integers(4, 8), devices=st.integers(1, 3),
       seed=st.integers(0, 50), radius=st.sampled_from([0.0, 100.0, None]),
       quanta=st.sampled_from([12, 20, 200]), dirs=st.sampled_from([5, 9]))
def test_bound_never_exceeds_the_exact_optimum_with_two_uavs(
        n, horizon, devices, seed, radius, quanta, dirs) -> None:
    inst = _generated(n, horizon, 2, devices, seed, radius, quanta, dirs)
    res = Milp(warm_start=None).solve(inst, time_limit_s=60)
    assert res.status == "optimal"
    assert lower_bound(inst, time_limit_s=10).weighted_aoi <= res.meta["objective"] + 1e-9


HARD = sorted((ROOT / "instances" / "hard").glob("*.yaml"))


@pytest.mark.slow
@pytest.mark.parametrize("path", HARD, ids=lambda p: p.stem)
def test_bound_is_below_every_plan_found_on_the_hard_instances(path) -> None:
    inst = load_instance(path)
    lb = lower_bound(inst, time_limit_s=15).weighted_aoi
    for name, seed in (("greedy-max-age", 0), ("tour", 0), ("random-walk", 0), ("random-walk", 1)):
        plan = make_solver(name).solve(inst, seed=seed).plan
        assert lb <= evaluate(inst, plan).weighted_aoi + 1e-9, name


@pytest.mark.slow  # a hard instance (seconds); the fast tier: the tiny ones
def test_a_bound_cut_by_its_budget_says_so_and_stays_valid() -> None:
    inst = load_instance(HARD[0])
    lb = lower_bound(inst, time_limit_s=0.6)
    fleet = next(b for b in lb.bounds if b.method == "fleet-lagrangian")
    assert fleet.budget_hit and "budget" in fleet.detail
    greedy = evaluate(inst, make_solver("greedy-max-age").solve(inst).plan).weighted_aoi
    assert 0 < lb.weighted_aoi <= greedy


def test_a_method_refused_for_size_names_the_method_and_the_limit(monkeypatch) -> None:
    from aoibench.problem import bounds

    monkeypatch.setattr(bounds, "FLEET_MAX_ENTRIES", 10)
    lb = lower_bound(load_instance(TINY[0]), pair_s=0)  # R and F alone
    fleet = next(b for b in lb.bounds if b.method == "fleet-lagrangian")
    assert fleet.weighted_aoi is None and "FLEET_MAX_ENTRIES = 10" in fleet.detail
    assert lb.method.startswith("relaxation-R")


@pytest.mark.slow  # seconds of DP; the fast tier: the tiny ones against the DP
def test_fleet_bound_sees_the_battery(make_instance) -> None:
    # One UAV, 24 quanta (about 8 slots of flight) on a horizon of 30: relaxation R lets it
    # deliver in every slot; the fleet bound knows it lands by slot ~8 and ages then climb.
    inst = make_instance(grid={"size": 4}, horizon=30, devices={"count": 3, "seed": 2},
                         energy={"battery_j": 1200, "quanta": 24})
    lb = lower_bound(inst, time_limit_s=10)
    r, f = (next(b for b in lb.bounds if b.method == m)
            for m in ("relaxation-R", "fleet-lagrangian"))
    assert f.weighted_aoi > 3 * r.weighted_aoi
    opt = DynamicProgramming().solve(inst).meta["objective"]
    assert opt - 0.01 <= f.weighted_aoi <= opt + 1e-9  # here the fleet bound is nearly exact


@pytest.mark.slow  # bad input exits 2: tests/test_cli.py
def test_bound_command_refuses_a_bad_budget(aoibench_cmd) -> None:
    proc = subprocess.run([*aoibench_cmd, "bound", str(TINY[0]), "--time-limit", "0"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "--time-limit" in proc.stderr + proc.stdout


@pytest.mark.parametrize("every", [False, pytest.param(True, marks=pytest.mark.slow)],
                         ids=["three", "every"])
def test_batched_bounds_are_the_bounds_one_by_one(make_instance, every) -> None:
    """compute_bounds steps small instances together (bounds.fleet_bounds, relaxation_r_values):
    every value, step count and method is compute_bound's exactly (the stored bounds of a
    batch recompute one by one in `aoibench verify`). The fast tier batches two tiny ones and
    one without devices; the slow tier every tiny one and three generated ones."""
    from dataclasses import replace

    from aoibench.harness.lowerbound import BoundBudget, compute_bound, compute_bounds
    from aoibench.problem.bounds import relaxation_r, relaxation_r_values

    insts = [load_instance(p) for p in (TINY if every else TINY[:2])]
    insts += [
        make_instance(name="many", grid={"size": 5}, horizon=24, directions=9,
                      uav={"count": 2}, devices={"count": 11, "seed": 3}),
        make_instance(name="short", grid={"size": 6}, horizon=30, directions=5,
                      uav={"count": 1}, devices={"count": 6, "seed": 1},
                      energy={"battery_j": 2500.0, "quanta": 50}),
    ] if every else []
    insts.append(make_instance(name="none", grid={"size": 4}, horizon=12, devices={"count": 0}))
    budget = BoundBudget(1e6, 400)  # no clock cut: the steps decide
    batched = compute_bounds(insts, budget)
    for inst, b in zip(insts, batched, strict=True):
        one = compute_bound(inst, budget)
        assert replace(b, seconds=0.0) == replace(one, seconds=0.0), inst.name
    assert relaxation_r_values(insts) == [float(relaxation_r(i).weighted_aoi or 0.0)
                                          for i in insts]
