"""The pair bound (`aoibench.problem.pairbound`): valid against the DP's proven optima on the
one-UAV tiny instances and on generated ones (short batteries, sparse coverage), its
combination at least the average of its pairs, refusals, its time limit, and the library's
`bound --method pair`."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aoibench.problem import load_instance
from aoibench.problem.bounds import fleet_bound, lower_bound
from aoibench.problem.pairbound import _combine, group_values, pair_bound
from aoibench.solvers.dp import DynamicProgramming
from tests.conftest import ROOT
from tests.test_bounds import HEAVY_DP, _generated

TINY_U1 = [p for p in sorted((ROOT / "instances" / "tiny").glob("*.yaml"))
           if "-u1-" in p.stem]


@pytest.mark.parametrize(
    "path", [pytest.param(p, id=p.stem, marks=pytest.mark.slow if p.stem in HEAVY_DP else [])
             for p in TINY_U1])
def test_pair_bound_is_at_most_the_dp_optimum_on_tiny(path) -> None:
    inst = load_instance(path)
    opt = DynamicProgramming().solve(inst).meta["objective"]
    b = pair_bound(inst, 30)
    assert b.weighted_aoi is not None and b.weighted_aoi <= opt + 1e-9
    assert lower_bound(inst, time_limit_s=5).weighted_aoi <= opt + 1e-9


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(3, 4), horizon=st.integers(4, 10), devices=st.integers(2, 3),
       seed=st.integers(0, 50), radius=st.sampled_from([0.0, 100.0, 150.0]),
       quanta=st.sampled_from([12, 20, 200]), dirs=st.sampled_from([5, 9]))
def test_pair_bound_never_exceeds_the_dp_optimum_on_generated_instances(
        n, horizon, devices, seed, radius, quanta, dirs) -> None:
    # quanta 12-20 at 3-5 a slot: the UAV must land before the horizon ends
    inst = _generated(n, horizon, 1, devices, seed, radius, quanta, dirs)
    opt = DynamicProgramming().solve(inst).meta["objective"]
    assert pair_bound(inst, 30).weighted_aoi <= opt + 1e-9


def test_two_devices_alone_give_the_dp_optimum_without_a_battery_limit() -> None:
    # with two devices, a long battery and no relay cost, the pair DP is P1 itself
    inst = _generated(4, 10, 1, 2, 3, 0.0, 200, 9)
    opt = DynamicProgramming().solve(inst).meta["objective"]
    pair = group_values(inst, np.array([[0, 1]]))[0] / inst.horizon
    assert pair == pytest.approx(opt, rel=1e-9)


def test_the_combination_is_at_least_the_pair_average_and_the_singles() -> None:
    rng = np.random.default_rng(0)
    n = 5
    singles = rng.uniform(1, 3, n)
    pairs = list(itertools.combinations(range(n), 2))
    values = [singles[a] + singles[b] + rng.uniform(0, 4) for a, b in pairs]
    got = _combine(n, singles, pairs, values)
    assert got >= sum(values) / (n - 1) - 1e-9
    assert got >= singles.sum() - 1e-9
    # no weights can beat the best matching of a 5-device instance plus one single by much:
    best = max(values[i] + values[j] + singles[next(iter(set(range(n)) - set(pairs[i])
                                                           - set(pairs[j])))]
               for i, j in itertools.combinations(range(len(pairs)), 2)
               if not set(pairs[i]) & set(pairs[j]))
    assert got >= best - 1e-9


def test_pair_bound_beats_the_fleet_bound_where_devices_lie_far_apart() -> None:
    # one UAV, three devices in three corners far apart: F averages the travel away
    inst = _generated(9, 40, 1, 3, 7, 0.0, 400, 5)
    pair = pair_bound(inst, 30).weighted_aoi
    fleet = fleet_bound(inst, time_limit_s=10)[0] / inst.horizon
    assert pair > 1.2 * fleet
    assert lower_bound(inst, time_limit_s=5).weighted_aoi >= pair - 1e-9


def test_refusals_name_why() -> None:
    two = _generated(4, 8, 2, 3, 1, 100.0, 200, 5)
    b = pair_bound(two)
    assert b.weighted_aoi is None and "2 UAVs" in b.detail
    one = _generated(4, 8, 1, 1, 1, 100.0, 200, 5)
    assert "fewer than two" in pair_bound(one).detail
    assert all(x.method != "pair-dp" for x in lower_bound(two, time_limit_s=2).bounds)


def test_a_time_limit_keeps_it_valid_and_says_it_was_cut(monkeypatch) -> None:
    import aoibench.problem.pairbound as pb

    inst = _generated(6, 20, 1, 5, 2, 100.0, 200, 9)
    full = pair_bound(inst, 60)
    monkeypatch.setattr(pb, "CHUNK_ENTRIES", 1)  # one pair a chunk, so the clock can stop it
    cut = pair_bound(inst, 1e-9)
    assert cut.budget_hit and "cut by the time limit" in cut.detail
    assert cut.weighted_aoi <= full.weighted_aoi + 1e-9
