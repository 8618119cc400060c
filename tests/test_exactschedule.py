"""The exact schedule of fixed paths (`aoibench.solvers.exactschedule`): equal to the best of
every schedule on small instances, never worse than its warm start, its simulated score at
most its objective, refused where the paths depend on the schedule."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from aoibench.problem import parse_instance, weighted_aoi_batch
from aoibench.solvers.exactschedule import NotExact, exact_schedule, relay_free
from aoibench.solvers.registry import make_solver


def _instance(seed: int, uavs: int, horizon: int) -> dict:
    return {"name": f"exact-schedule-{seed}", "grid": {"size": 5}, "horizon": horizon,
            "directions": 9, "uav": {"count": uavs},
            "devices": {"count": 3, "seed": seed, "weights": [1, 2, 3],
                        "coverage_radius_m": 150.0}, "aoi_max": 4}


def _all_schedules(inst, moves: np.ndarray) -> float:
    """The lowest weighted AoI of `moves` over every schedule (one batch of (D+1)^(T U))."""
    t, u = moves.shape
    choices = np.array(list(itertools.product(range(inst.n_devices + 1), repeat=t * u)))
    sched = choices.reshape(-1, t, u)
    return float(weighted_aoi_batch(inst, np.broadcast_to(moves, sched.shape), sched).min())


@pytest.mark.parametrize("seed, uavs, horizon", [(0, 1, 6), (1, 1, 7), (2, 2, 4), (3, 2, 4)])
def test_it_is_the_best_of_every_schedule_of_the_paths(seed, uavs, horizon) -> None:
    inst = parse_instance(_instance(seed, uavs, horizon))
    rng = np.random.default_rng(seed)
    for _ in range(3):
        moves = rng.integers(0, 9, size=(horizon, uavs))
        r = exact_schedule(inst, moves)
        got = float(weighted_aoi_batch(inst, moves[None], r.schedule[None])[0])
        best = _all_schedules(inst, moves)
        assert r.optimal
        assert got == pytest.approx(best, abs=1e-9)
        assert r.objective == pytest.approx(best, abs=1e-7)
        assert r.dual_bound <= r.objective + 1e-7


def test_it_never_loses_to_the_rule_it_starts_from() -> None:
    # a planner's paths with its own (rule) schedule as the warm start
    inst = parse_instance({"name": "exact-schedule-rule", "grid": {"size": 9}, "horizon": 40,
                           "uav": {"count": 2}, "devices": {"count": 8, "seed": 5,
                           "weights": [1, 5, 2, 4, 3, 1, 2, 5], "coverage_radius_m": 250.0}})
    plan = make_solver("greedy-max-age").solve(inst).plan
    rule = float(weighted_aoi_batch(inst, plan.moves[None], plan.schedule[None])[0])
    r = exact_schedule(inst, plan.moves, plan.schedule, time_limit_s=20)
    got = float(weighted_aoi_batch(inst, plan.moves[None], r.schedule[None])[0])
    assert got <= rule + 1e-9
    assert got <= r.objective + 1e-9  # an ask off the MILP's path only lowers ages
    # the paths are those of the plan: the same cells under the new schedule
    from aoibench.problem import simulate_batch

    a = simulate_batch(inst, plan.moves[None], plan.schedule[None])
    b = simulate_batch(inst, plan.moves[None], r.schedule[None])
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.mode, b.mode)


def test_where_scheduling_changes_a_slots_cost_it_is_refused() -> None:
    # a long packet makes the relay energy cost quanta of its own: the battery, so the safety
    # rule and the paths, depend on the schedule
    doc = _instance(0, 1, 6) | {"radio": {"packet_bits": 2.5e7}}
    inst = parse_instance(doc)
    assert not relay_free(inst)
    with pytest.raises(NotExact, match="relay energy"):
        exact_schedule(inst, np.zeros((6, 1), dtype=np.int64))
    assert relay_free(parse_instance(_instance(0, 1, 6)))


def test_a_limit_before_any_dual_bound_says_so() -> None:
    from aoibench.solvers.exactschedule import ExactSchedule

    sched = np.zeros((2, 1), dtype=np.int64)
    assert ExactSchedule(sched, 10.0, 0.0, False, 1.0).status() == "feasible, no dual bound yet"
    assert ExactSchedule(sched, 10.0, 8.0, False, 1.0).status() == "feasible, gap 25.00%"
    assert ExactSchedule(sched, 10.0, 10.0, True, 1.0).status() == "optimal"
