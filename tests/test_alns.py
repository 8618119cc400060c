"""`alns`: valid plans the harness re-simulates, never worse than its start, within its time
limit by the harness's rule, the same plan for a seed and an iteration cap, bad options
refused."""

from __future__ import annotations

import time

import numpy as np
import pytest

from aoibench.harness.cell import solve_cell
from aoibench.problem import InputError, evaluate, load_instance, parse_instance
from aoibench.solvers.alns import Alns, greedy_starts, play
from aoibench.solvers.registry import make_solver
from aoibench.solvers.testing import allowed_wall_s, check_solver
from tests.conftest import ROOT

HARD = ROOT / "instances" / "hard" / "hard-11x11-u2-d10-r150-5dir.yaml"
SMALL = {"name": "alns-small", "grid": {"size": 7}, "horizon": 30, "uav": {"count": 2},
         "devices": {"count": 6, "seed": 3, "weights": [1, 2, 3, 1, 2, 5],
                     "coverage_radius_m": 150.0},
         "energy": {"battery_j": 3000, "quanta": 60}}


def test_alns_passes_the_conformance_check_within_its_limit() -> None:
    inst = parse_instance(SMALL)
    t0 = time.perf_counter()
    res = check_solver(Alns(), inst, seed=0, time_limit_s=1.5)
    wall = time.perf_counter() - t0
    assert res is not None and res.status == "feasible"
    assert wall <= allowed_wall_s(1.5)  # the harness's overrun rule, not a tight timing
    meta = res.meta
    assert meta["iterations"] >= 1 and meta["stopped"] == "time limit"
    assert set(meta["operators"]) == {"detour", "detour-cell", "pair", "shift", "regreedy"}


def test_alns_is_never_worse_than_its_start_and_its_trace_only_improves() -> None:
    inst = parse_instance(SMALL)
    res = Alns(max_iters=40).solve(inst, seed=1, time_limit_s=20.0)
    score = evaluate(inst, res.plan).weighted_aoi
    assert score <= res.meta["start_weighted_aoi"] + 1e-9
    trace = res.anytime
    assert trace[0][1] == pytest.approx(res.meta["start_weighted_aoi"])
    assert all(b[1] < a[1] for a, b in zip(trace, trace[1:], strict=False))
    assert trace[-1][1] == pytest.approx(score)
    assert res.meta["stopped"] == "max_iters" and res.meta["iterations"] == 40


def test_alns_is_deterministic_for_a_seed_and_an_iteration_cap() -> None:
    inst = parse_instance(SMALL)
    a = Alns(max_iters=25, batch=8).solve(inst, seed=7, time_limit_s=30.0).plan
    b = Alns(max_iters=25, batch=8).solve(inst, seed=7, time_limit_s=30.0).plan
    assert np.array_equal(a.moves, b.moves) and np.array_equal(a.schedule, b.schedule)


def test_the_batched_scores_are_the_simulators() -> None:
    # `play` (the search's scorer) adds up the same `step` as `evaluate`: its sum for a copy
    # is T times the weighted AoI of the plan it returns
    from aoibench.problem import initial_state, make_plan

    inst = parse_instance(SMALL)
    rng = np.random.default_rng(0)
    moves = rng.integers(0, inst.directions, size=(5, inst.horizon, inst.n_uav))
    total, applied, sched, _ = play(inst, initial_state(inst, 5), moves)
    for k in range(5):
        plan = make_plan(inst, "alns", applied[k], sched[k])
        assert evaluate(inst, plan).weighted_aoi == pytest.approx(total[k] / inst.horizon)
    best, tot, _ = greedy_starts(inst, 6, rng, time.perf_counter() + 60)
    plan = make_plan(inst, "alns", best, play(inst, initial_state(inst, 1), best[None])[2][0])
    assert evaluate(inst, plan).weighted_aoi == pytest.approx(tot / inst.horizon)


def test_an_alns_cell_is_resimulated_by_the_harness() -> None:
    inst = load_instance(HARD)
    row = solve_cell(inst, "alns", time_limit_s=1.5)
    assert row["status"] == "feasible"
    assert row["anytime"][-1][1] == pytest.approx(row["weighted_aoi"])
    assert row["wall_s"] <= allowed_wall_s(1.5)


@pytest.mark.slow  # a 4 s limit
def test_alns_beats_the_heuristics_on_a_hard_instance() -> None:
    inst = load_instance(HARD)
    heur = {n: evaluate(inst, make_solver(n).solve(inst).plan).weighted_aoi
            for n in ("greedy-max-age", "max-weight", "whittle", "tour")}
    t0 = time.perf_counter()
    res = Alns().solve(inst, seed=0, time_limit_s=4.0)
    assert time.perf_counter() - t0 <= allowed_wall_s(4.0)
    assert evaluate(inst, res.plan).weighted_aoi < min(heur.values())


@pytest.mark.parametrize("options, field", [
    ({"batch": "12"}, "--option alns.batch"),
    ({"windows": 3}, "--option alns.windows"),
    ({"batch": 0}, "--option alns.batch"),
    ({"window": 1}, "--option alns.window"),
    ({"start_share": 1.5}, "--option alns.start_share"),
    ({"max_iters": -1}, "--option alns.max_iters"),
])
def test_bad_options_are_input_errors(options, field) -> None:
    with pytest.raises(InputError) as exc:
        Alns.check_options(options)
        Alns(**options)
    assert exc.value.field == field


@pytest.mark.slow  # a big grid at a 2 s limit; the fast tier: the cell above
def test_alns_stops_within_the_harness_rule_on_a_big_grid() -> None:
    inst = parse_instance({
        "name": "alns-big", "grid": {"size": 41}, "horizon": 400, "uav": {"count": 4},
        "depots": [[10, 10], [30, 10], [10, 30], [30, 30]],
        "devices": {"count": 60, "seed": 0, "coverage_radius_m": 250.0},
        "energy": {"battery_j": 10000.0, "quanta": 200}})
    inst.tables  # noqa: B018
    t0 = time.perf_counter()
    res = Alns().solve(inst, seed=0, time_limit_s=2.0)
    wall = time.perf_counter() - t0
    assert wall <= allowed_wall_s(2.0), f"alns took {wall:.2f} s on a 2 s limit"
    assert evaluate(inst, res.plan).weighted_aoi <= res.meta["start_weighted_aoi"] + 1e-9


def test_alns_ends_with_the_exact_schedule_of_its_paths() -> None:
    inst = parse_instance(SMALL)
    on = Alns(max_iters=30).solve(inst, seed=2, time_limit_s=10.0)
    off = Alns(max_iters=30, exact_share=0).solve(inst, seed=2, time_limit_s=10.0)
    # its schedule is never worse than the rule's on the same paths
    from aoibench.problem import initial_state

    rule, _, _, _ = play(inst, initial_state(inst, 1), on.plan.moves[None])
    assert evaluate(inst, on.plan).weighted_aoi <= rule[0] / inst.horizon + 1e-9
    assert on.meta["exact_schedule"].startswith("optimal") and off.meta["exact_schedule"] == "off"
    short = Alns(max_iters=5).solve(inst, seed=2, time_limit_s=1.0)
    assert short.meta["exact_schedule"].startswith("not tried")  # 0.1 s: under EXACT_MIN_S
    with pytest.raises(InputError):
        Alns(exact_share=1.0)
