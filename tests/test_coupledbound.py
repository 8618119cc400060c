"""The coupled pair bound (`aoibench.problem.coupledbound`): never above the DP's proven optima
(tiny one-UAV instances and generated ones), exactly the pair bound before its first step and
never below it after, tighter where devices lie far apart, its slot prices binding where every
cell covers every device, its walks real walks, its fast neighbour minimum the gathers' own,
refusals, its clock, the CLI and the library method."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aoibench.problem import load_instance
from aoibench.problem.bounds import fleet_data
from aoibench.problem.coupledbound import (
    _best_next,
    _grid_shifts,
    choose_groups,
    coupled_bound,
    master_dp,
    walk_dp,
)
from aoibench.problem.pairbound import pair_bound
from aoibench.solvers.dp import DynamicProgramming
from tests.conftest import ROOT, write_instance
from tests.test_bounds import HEAVY_DP, _generated

TINY_U1 = [p for p in sorted((ROOT / "instances" / "tiny").glob("*.yaml")) if "-u1-" in p.stem]


@pytest.mark.parametrize(
    "path", [pytest.param(p, id=p.stem, marks=pytest.mark.slow if p.stem in HEAVY_DP else [])
             for p in TINY_U1])
def test_coupled_bound_is_at_most_the_dp_optimum_on_tiny(path) -> None:
    inst = load_instance(path)
    opt = DynamicProgramming().solve(inst).meta["objective"]
    b = coupled_bound(inst, 30, steps=40)
    assert b.weighted_aoi is not None and b.weighted_aoi <= opt + 1e-9


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(3, 4), horizon=st.integers(4, 10), devices=st.integers(2, 3),
       seed=st.integers(0, 50), radius=st.sampled_from([0.0, 100.0, 150.0]),
       quanta=st.sampled_from([12, 20, 200]), dirs=st.sampled_from([5, 9]))
def test_coupled_bound_never_exceeds_the_dp_optimum_on_generated_instances(
        n, horizon, devices, seed, radius, quanta, dirs) -> None:
    # quanta 12-20 at 3-5 a slot: the UAV must land before the horizon ends
    inst = _generated(n, horizon, 1, devices, seed, radius, quanta, dirs)
    opt = DynamicProgramming().solve(inst).meta["objective"]
    assert coupled_bound(inst, 30, steps=30).weighted_aoi <= opt + 1e-9


def test_it_starts_at_the_pair_bound_and_climbs_where_devices_lie_far_apart() -> None:
    # one UAV, four devices far apart: the pairs' own walks fly between the pairs for free
    inst = _generated(7, 30, 1, 4, 3, 0.0, 400, 5)
    pair = pair_bound(inst, 30)
    assert "6 of 6 pairs" in pair.detail  # every pair valued: the same combination
    first = coupled_bound(inst, 30, steps=1)
    assert first.weighted_aoi == pytest.approx(pair.weighted_aoi, rel=1e-12)
    more = coupled_bound(inst, 120, steps=60)  # steps, not seconds: the same on any load
    assert more.weighted_aoi > 1.05 * pair.weighted_aoi  # 34.2 against 30.3 at 10 s


def test_slot_prices_keep_the_one_delivery_a_slot() -> None:
    # every cell covers every device: the pairs alone deliver to two groups in one slot
    inst = _generated(3, 10, 1, 3, 1, 1000.0, 200, 5)
    opt = DynamicProgramming().solve(inst).meta["objective"]
    cells = coupled_bound(inst, 60, steps=80, slot_prices=False).weighted_aoi
    both = coupled_bound(inst, 60, steps=80).weighted_aoi
    assert cells == pytest.approx(pair_bound(inst, 30).weighted_aoi, rel=1e-12)  # 8.6
    assert 1.1 * cells < both <= opt + 1e-9  # 10.05 against the optimum's 10.9


def test_the_groups_cover_every_device_once() -> None:
    inst = _generated(7, 30, 1, 5, 2, 100.0, 400, 9)
    groups, valued = choose_groups(inst, fleet_data(inst), 30)
    assert valued == 10
    cover = np.zeros(inst.n_devices)
    for members, y in groups:
        assert 0 < y <= 1 and len(members) in (1, 2)
        cover[list(members)] += y
    assert np.allclose(cover, 1.0)


def test_traced_walks_are_walks_and_the_master_trace_meets_its_value() -> None:
    inst = _generated(6, 20, 1, 4, 5, 100.0, 400, 5)
    fd = fleet_data(inst)
    rng = np.random.default_rng(0)
    members = np.array([[0, 1], [2, 3]])
    price = rng.normal(0, 2, (2, inst.n_cells, inst.horizon + 1))
    _values, occ, _dlv = walk_dp(inst, fd, members, np.ones((2, 2)), price)
    master = -price.sum(axis=0)
    value, occ0 = master_dp(fd, inst.horizon, master)
    assert value <= 0 and value == pytest.approx(float((master * occ0).sum()), abs=1e-9)
    for o in (*occ, occ0):
        cells = [np.flatnonzero(o[:, t]) for t in range(1, inst.horizon + 1)]
        assert all(len(c) <= 1 for c in cells)  # one place per slot
        walk = [int(c[0]) for c in cells if len(c)]
        assert all(len(c) == 1 for c in cells[: len(walk)])  # active, then landed for good
        if walk:
            assert walk[0] == int(fd.starts[0])
            assert all(b in fd.move_next[a] for a, b in zip(walk, walk[1:], strict=False))


@pytest.mark.parametrize("dirs", [5, 9])
def test_the_strided_neighbour_minimum_is_the_gathers_own(dirs) -> None:
    inst = _generated(5, 6, 1, 2, 1, 100.0, 200, dirs)
    mv = fleet_data(inst).move_next
    shifts = _grid_shifts(mv, inst.n)
    assert shifts is not None and len(shifts) == dirs
    x = np.random.default_rng(dirs).normal(size=(3, inst.n_cells, 4, 4))
    assert np.array_equal(_best_next(x, mv, shifts, inst.n), _best_next(x, mv, None, inst.n))
    odd = mv.copy()
    odd[0, 1] = inst.n_cells - 1  # no grid shift: the gathers are used
    assert _grid_shifts(odd, inst.n) is None


def test_refusals_name_why(monkeypatch) -> None:
    import aoibench.problem.coupledbound as cb

    two = _generated(4, 8, 2, 3, 1, 100.0, 200, 5)
    b = coupled_bound(two, 2)
    assert b.weighted_aoi is None and "2 UAVs" in b.detail
    one = _generated(4, 8, 1, 3, 1, 100.0, 200, 5)
    monkeypatch.setattr(cb, "PAIR_MAX_STATES", 10)
    b = coupled_bound(one, 2)
    assert b.weighted_aoi is None and "states per pair" in b.detail


def test_a_short_clock_stops_it_valid_and_says_so() -> None:
    inst = _generated(7, 30, 1, 4, 3, 0.0, 400, 5)
    full = coupled_bound(inst, 30, steps=10)
    cut = coupled_bound(inst, 0.05)
    assert cut.budget_hit and "stopped at its budget" in cut.detail
    assert 0 <= cut.weighted_aoi <= full.weighted_aoi + 1e-9


def test_bound_command_adds_the_coupled_bound(tmp_path, aoibench_cmd) -> None:
    path = write_instance(tmp_path, {
        "grid": {"size": 7}, "horizon": 30, "directions": 5, "uav": {"count": 1},
        "devices": {"count": 4, "seed": 3, "coverage_radius_m": 0.0},
        "energy": {"battery_j": 20000.0, "quanta": 400}}, "far")
    out = subprocess.run([*aoibench_cmd, "bound", str(path), "--json", "--coupled",
                          "--time-limit", "0.5"], capture_output=True, text=True, check=True)
    data = json.loads(out.stdout)
    methods = {b["method"]: b["weighted_aoi"] for b in data["bounds"]}
    assert {"pair-dp", "pair-coupled"} <= set(methods)
    assert data["weighted_aoi"] == max(v for v in methods.values() if v is not None)
