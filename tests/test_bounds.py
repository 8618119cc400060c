"""The AoI lower bound: valid against the exact optimum, exact DP vs Lagrangian, CLI."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from aoibench.problem import evaluate, load_instance
from aoibench.problem.bounds import (
    exact_relaxation,
    kadota_bound,
    lagrangian_bound,
    lower_bound,
)
from aoibench.solvers.dp import DynamicProgramming
from aoibench.solvers.milp import Milp
from aoibench.solvers.registry import make_solver
from tests.conftest import ROOT

TINY = sorted((ROOT / "instances" / "tiny").glob("*.yaml"))
HEAVY_DP = {"tiny-3x3-u2-d2-9dir-lowbat", "tiny-3x3-u2-d3-5dir-r100", "tiny-5x5-u1-d3-9dir-w"}


# The heavy ones are slow, and part of CI's budget: exactness is never skipped.
SLOW_CI = [pytest.mark.slow, pytest.mark.ci]


@pytest.mark.parametrize(
    "path",
    [pytest.param(p, id=p.stem, marks=SLOW_CI if p.stem in HEAVY_DP else []) for p in TINY],
)
def test_bound_is_at_most_the_dp_optimum(path) -> None:
    inst = load_instance(path)
    opt = DynamicProgramming().solve(inst).meta["objective"]
    assert lower_bound(inst).weighted_aoi <= opt + 1e-9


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
    assert set(methods) == {"relaxation-R", "fleet-lagrangian"}
    assert data["best"]["weighted_aoi"] == max(b["weighted_aoi"] for b in data["bounds"])


def test_cell_records_the_bound_and_its_certified_gap() -> None:
    from aoibench.harness.cell import solve_cell

    inst = load_instance(TINY[0])
    row = solve_cell(inst, "greedy-max-age")
    assert row["status"] == "feasible"
    assert row["best_bound"] == pytest.approx(lower_bound(inst, time_limit_s=20).weighted_aoi)
    assert row["certified_gap"] == pytest.approx(row["weighted_aoi"] / row["best_bound"])
    assert row["certified_gap"] >= 1.0


def test_cell_with_a_bound_above_the_plan_is_an_internal_error(monkeypatch) -> None:
    from aoibench.harness import cell

    inst = load_instance(TINY[0])
    monkeypatch.setitem(cell._BOUNDS, inst.hash, 1e9)
    row = cell.solve_cell(inst, "greedy-max-age")
    assert row["status"] == "error"
    assert "lower bound" in row["message"] and "internal error" in row["message"]
