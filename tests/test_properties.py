"""Property tests (hypothesis): random instances and random plans."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aoibench.problem import LANDED, evaluate, make_plan, parse_instance, simulate_batch


@st.composite
def instances_and_plans(draw):
    n = draw(st.integers(2, 6))
    dirs = draw(st.sampled_from([5, 9]))
    u = draw(st.integers(1, 3))
    d = draw(st.integers(0, min(4, n * n - 4 if n > 1 else 0)))
    t = draw(st.integers(1, 25))
    quanta = draw(st.integers(1, 60))
    data = {
        "name": "prop",
        "grid": {"size": n, "cell_m": draw(st.sampled_from([50.0, 100.0, 250.0]))},
        "horizon": t,
        "directions": dirs,
        "uav": {"count": u},
        "devices": {
            "count": d,
            "seed": draw(st.integers(0, 1000)),
            "coverage_radius_m": draw(st.sampled_from([0.0, 120.0, 300.0, 2000.0])),
            "weights": [draw(st.sampled_from([0.5, 1.0, 2.0])) for _ in range(d)] or 1.0,
        },
        "energy": {"battery_j": 50.0 * quanta, "quanta": quanta},
        "aoi_max": draw(st.integers(1, 30)),
    }
    inst = parse_instance(data)
    b = draw(st.integers(1, 4))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    moves = rng.integers(0, dirs, size=(b, t, u))
    sched = rng.integers(0, d + 1, size=(b, t, u))
    return inst, moves, sched


COMMON = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@COMMON
@given(instances_and_plans())
def test_battery_never_below_zero_and_ages_in_range(case):
    inst, moves, sched = case
    traj = simulate_batch(inst, moves, sched)
    assert (traj.energy >= 0).all()
    assert (traj.age >= 1).all() and (traj.age <= inst.aoi_max).all()
    # landing is absorbing and a landed UAV spends nothing
    landed = traj.mode == LANDED
    assert (landed[:, 1:] >= landed[:, :-1]).all()
    spent = traj.energy[:, :-1] - traj.energy[:, 1:]
    assert (spent[landed[:, :-1]] == 0).all()


@COMMON
@given(instances_and_plans())
def test_batched_equals_single(case):
    inst, moves, sched = case
    traj = simulate_batch(inst, moves, sched)
    for b in range(moves.shape[0]):
        one = simulate_batch(inst, moves[b : b + 1], sched[b : b + 1])
        for name in ("pos", "energy", "mode", "age", "delivered", "switched", "clipped"):
            assert np.array_equal(getattr(one, name)[0], getattr(traj, name)[b]), name


@COMMON
@given(instances_and_plans())
def test_score_is_deterministic(case):
    inst, moves, sched = case
    plan = make_plan(inst, "prop", moves[0], sched[0])
    assert evaluate(inst, plan) == evaluate(inst, plan)


@COMMON
@given(instances_and_plans())
def test_reserve_invariant_holds_for_flying_uavs(case):
    """A flying UAV always keeps the energy to reach a depot (the point of P1b)."""
    inst, moves, sched = case
    traj = simulate_batch(inst, moves, sched)
    reserve = inst.tables.reserve[traj.pos]
    flying = traj.mode == 0
    assert (traj.energy[flying] >= reserve[flying]).all()
