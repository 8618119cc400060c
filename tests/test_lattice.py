"""The score lattice (`aoibench.problem.lattice`) and the library's `certify`: a bound rounded
up stays below every exact optimum, a rounded bound that reaches a plan proves it optimal,
float noise never rounds past an integer, non-integer weights round nothing, and certifying a
set twice writes no byte."""

from __future__ import annotations

from dataclasses import replace

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aoibench.library import load_set, save_set
from aoibench.library.improve import certify, merge_cells, new_set
from aoibench.library.store import Bound
from aoibench.problem import load_instance, parse_instance
from aoibench.problem.bounds import lower_bound
from aoibench.problem.lattice import closes, integral_weights, round_up
from aoibench.solvers.dp import DynamicProgramming
from tests.conftest import ROOT
from tests.test_bounds import _generated
from tests.test_library import cell_of, cli

TINY = sorted((ROOT / "instances" / "tiny").glob("*.yaml"))


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(3, 4), horizon=st.integers(4, 10), uavs=st.integers(1, 2),
       devices=st.integers(1, 3), seed=st.integers(0, 50),
       radius=st.sampled_from([0.0, 100.0, 150.0]), quanta=st.sampled_from([12, 20, 200]))
def test_a_rounded_bound_never_passes_the_dp_optimum(n, horizon, uavs, devices, seed, radius,
                                                     quanta) -> None:
    # two UAVs: at most 5 slots, where the DP stays under a second (at 9 slots, 3x3 cells and
    # 200 quanta it stores 55M transitions and is refused after minutes)
    horizon = min(horizon, 5) if uavs == 2 else horizon
    inst = _generated(n, horizon, uavs, devices, seed, radius, quanta, 5)  # integer weights
    assert integral_weights(inst)
    opt = DynamicProgramming().solve(inst).meta["objective"]
    lb = lower_bound(inst, time_limit_s=0.5).weighted_aoi
    assert lb <= round_up(inst, lb) <= opt + 1e-9
    assert (opt * inst.horizon) == pytest.approx(round(opt * inst.horizon), abs=1e-9)


def test_float_noise_never_rounds_past_an_integer() -> None:
    inst = _generated(3, 8, 1, 2, 1, 100.0, 200, 5)
    t = inst.horizon
    assert round_up(inst, 5 / t) == 5 / t
    nudged = 5 / t + 1e-13  # arithmetic nudged a bound of 5 / t above it: not rounded to 6
    assert round_up(inst, nudged) == nudged
    assert round_up(inst, 5 / t - 1e-13) == 5 / t
    assert round_up(inst, 5.2 / t) == pytest.approx(6 / t, rel=1e-15)
    assert closes(inst, 4.5 / t, 5 / t) and not closes(inst, 3.9 / t, 5 / t)


def test_non_integer_weights_round_nothing() -> None:
    inst = parse_instance({"grid": {"size": 3}, "horizon": 6, "devices": {
        "count": 2, "seed": 0, "weights": [1.5, 1.0]}}, source="<test>", default_name="w")
    assert not integral_weights(inst)
    assert round_up(inst, 0.31) == 0.31 and not closes(inst, 0.99999, 1.0)


def test_certify_proves_where_the_rounded_bound_meets_the_plan_and_is_idempotent(tmp_path):
    insts = [load_instance(f) for f in TINY]
    insts = [i for i in insts if integral_weights(i)][:3]
    d = tmp_path / "lib"
    d.mkdir()
    save_set(new_set("mini", "three tiny instances", insts), d)
    s = load_set("mini", d)
    s, _ = merge_cells(s, [cell_of(e.instance, "dp") for e in s.entries], {})
    # forget the proofs, keep bounds just below the optimum and one far below
    raw = []
    for k, e in enumerate(s.entries):
        opt = e.best.weighted_aoi
        low = opt - (0.4 if k < 2 else 2.5) / e.instance.horizon
        raw.append(replace(e, proven_optimal=False, bound=Bound(low, "test", 1.0, {}, "t")))
    s = s.with_entries(raw)
    got, changes = certify(s)
    e0, e1, e2 = got.entries
    assert e0.proven_optimal and e1.proven_optimal and not e2.proven_optimal
    assert e0.bound.weighted_aoi == e0.best.weighted_aoi and "rounded up" in e0.bound.detail[
        "lattice"]
    t = e2.instance.horizon
    assert e2.bound.weighted_aoi == pytest.approx(e2.best.weighted_aoi - 2 / t, rel=1e-12)
    assert {c.what for c in changes} == {"proven", "bound"}
    assert save_set(got, d)  # the checks on save hold: every proof's bound meets its plan
    again, more = certify(load_set("mini", d))
    assert more == [] and not save_set(again, d)  # certified twice: no byte written
    r = cli("library", "certify", "mini", "--library-dir", d)
    assert r.returncode == 0 and "unchanged (no byte written)" in r.stdout
    r = cli("library", "certify", "nope", "--library-dir", d)
    assert r.returncode == 2 and "mini" in r.stderr
