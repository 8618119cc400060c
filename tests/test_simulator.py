"""The rules of docs/problem.md §4 on hand-computed cases."""

import numpy as np
import pytest

from aoibench.problem import LANDED, RETURNING, evaluate, initial_state, make_plan, step
from aoibench.problem.scoring import simulate_plan

LOWBAT = {"energy": {"battery_j": 1000, "quanta": 20}}  # 20 quanta, still 3 fly / 5 hover


def test_reserve_and_home(make_instance):
    inst = make_instance(grid={"size": 7}, **LOWBAT)
    t = inst.tables
    centre = inst.cell_index((3, 3))
    assert t.home[centre] == 3  # Chebyshev distance to every corner
    assert t.nearest_depot[centre] == 0  # tie between four depots -> lowest index
    assert t.reserve[centre] == 9
    inst5 = make_instance(name="five", grid={"size": 7}, directions=5)
    assert inst5.tables.home[centre] == 6  # Manhattan for 5 directions


def test_safety_switch_on_the_exact_slot_then_return_and_land(make_instance):
    # 7x7, 9 directions, 20 quanta: NE, NE, NE to the centre (e = 11), then a hover would
    # leave 6 < reserve(centre) = 9: the switch happens in slot 4, not before.
    inst = make_instance(grid={"size": 7}, horizon=9, devices={"cells": [[6, 3]]}, **LOWBAT)
    moves = [[5], [5], [5], [0], [0], [0], [0], [0], [0]]
    plan = make_plan(inst, "hand", moves, [[0]] * 9)
    traj = simulate_plan(inst, plan)
    switched = traj.switched[0, :, 0]
    assert switched.tolist() == [False, False, False, True] + [False] * 5
    # Slot 4 flies the lowest-numbered move that lowers home: NE (5) towards (6, 6).
    assert traj.applied_move[0, 3:6, 0].tolist() == [5, 5, 5]
    cells = [inst.cell_of(k) for k in traj.pos[0, :, 0]]
    assert cells[:7] == [(0, 0), (1, 1), (2, 2), (3, 3), (4, 4), (5, 5), (6, 6)]
    assert traj.energy[0, :7, 0].tolist() == [20, 17, 14, 11, 8, 5, 2]
    # A returning UAV standing on a depot at the start of slot 7 lands: nothing after that.
    assert traj.mode[0, 6, 0] == RETURNING
    assert traj.mode[0, 7:, 0].tolist() == [LANDED] * 3
    assert traj.energy[0, 7:, 0].tolist() == [2, 2, 2]
    score = evaluate(inst, plan)
    assert score.overrides == 1
    assert score.final_energy == [2]


def test_switch_on_a_depot_lands_in_the_same_slot(make_instance):
    inst = make_instance(grid={"size": 3}, horizon=4, energy={"battery_j": 500, "quanta": 10})
    # hover (5) leaves 5, hover again leaves 0 >= reserve 0, third hover would leave -5
    plan = make_plan(inst, "hand", [[0]] * 4, [[0]] * 4)
    traj = simulate_plan(inst, plan)
    assert traj.energy[0, :, 0].tolist() == [10, 5, 0, 0, 0]
    assert traj.mode[0, :, 0].tolist() == [0, 0, 0, LANDED, LANDED]
    assert traj.switched[0, :, 0].tolist() == [False, False, True, False]


def test_border_clipping_is_charged_as_hovering(make_instance):
    inst = make_instance(grid={"size": 3}, horizon=2)
    plan = make_plan(inst, "hand", [[4], [3]], [[0], [0]])  # W from (0,0) hits the border
    traj = simulate_plan(inst, plan)
    assert traj.pos[0, :, 0].tolist() == [0, 0, 1]
    assert traj.energy[0, :, 0].tolist() == [200, 195, 192]
    assert evaluate(inst, plan).clipped == 1


def test_two_uavs_on_one_device_deliver_once_and_both_pay(make_instance):
    # A noisy channel makes the relay energy visible in the quanta.
    inst = make_instance(
        grid={"size": 3},
        horizon=2,
        uav={"count": 2, "start_depots": [0, 0]},
        devices={"cells": [[1, 1], [2, 1]], "coverage_radius_m": 5000.0},
        radio={"noise_dbm": -40},
    )
    t = inst.tables
    c0 = inst.cell_index((0, 0))
    assert t.cost[c0, 0, 1] > t.cost[c0, 0, 0]  # the relay costs at least one quantum here
    state = initial_state(inst, 1)
    new, info = step(inst, state, np.array([[0, 0]]), np.array([[1, 1]]))
    assert info.delivered.tolist() == [[True, False]]
    assert new.age.tolist() == [[1, 2]]
    assert new.energy.tolist() == [[200 - t.cost[c0, 0, 1]] * 2]
    assert not info.out_of_coverage.any()


def test_schedule_outside_coverage_delivers_nothing(make_instance):
    inst = make_instance(grid={"size": 5}, horizon=3, devices={"cells": [[4, 4]],
                         "coverage_radius_m": 150.0})
    plan = make_plan(inst, "hand", [[5], [5], [5]], [[1], [1], [1]])
    traj = simulate_plan(inst, plan)
    # from (0,0), (1,1): out of range; from (2,2): sqrt(2)*200 > 150 -> still out
    assert traj.out_of_coverage[0, :, 0].tolist() == [True, True, True]
    assert traj.age[0, :, 0].tolist() == [1, 2, 3, 4]


def test_delivery_uses_the_cell_before_the_move(make_instance):
    inst = make_instance(grid={"size": 5}, horizon=2, devices={"cells": [[1, 0]],
                         "coverage_radius_m": 50.0})
    # slot 1 at (0,0) moving E: not covered from (0,0); slot 2 at (1,0): covered
    plan = make_plan(inst, "hand", [[3], [0]], [[1], [1]])
    traj = simulate_plan(inst, plan)
    assert traj.delivered[0, :, 0].tolist() == [False, True]


def test_aoi_cap(make_instance):
    inst = make_instance(grid={"size": 3}, horizon=40, aoi_max=30,
                         devices={"cells": [[2, 2]], "coverage_radius_m": 0.0},
                         energy={"battery_j": 10000, "quanta": 1000})
    plan = make_plan(inst, "hand", [[0]] * 40, [[0]] * 40)
    score = evaluate(inst, plan)
    assert score.aoi_trace == [float(min(t, 30)) for t in range(1, 41)]
    assert score.weighted_aoi == pytest.approx((sum(range(1, 31)) + 10 * 30) / 40)


def test_weights_in_the_objective(make_instance):
    inst = make_instance(grid={"size": 3}, horizon=3,
                         devices={"cells": [[1, 1], [2, 2]], "weights": [2.0, 0.5]})
    plan = make_plan(inst, "hand", [[0]] * 3, [[1]] * 3)  # device 1 every slot
    s = evaluate(inst, plan)
    # A1 = 1,1,1 ; A2 = 1,2,3 -> (2*3 + 0.5*6) / 3
    assert s.weighted_aoi == pytest.approx((2 * 3 + 0.5 * 6) / 3)
    assert s.mean_aoi == pytest.approx(s.weighted_aoi / 2.5)


@pytest.mark.parametrize("data", [
    {"grid": {"size": 6}, "uav": {"count": 2}, "devices": {"count": 4, "weights": [1, 2, 3, 4]},
     **LOWBAT},
    {"grid": {"size": 9}, "directions": 5, "uav": {"count": 3}, "devices": {"count": 7}},
])
def test_weighted_aoi_batch_equals_evaluate_bit_for_bit(make_instance, data):
    from aoibench.problem import weighted_aoi_batch

    inst = make_instance(**data)
    rng = np.random.default_rng(3)
    shape = (33, inst.horizon, inst.n_uav)
    moves = rng.integers(0, inst.directions, size=shape)
    sched = rng.integers(0, inst.n_devices + 1, size=shape)
    got = weighted_aoi_batch(inst, moves, sched)
    want = [evaluate(inst, make_plan(inst, "t", moves[b], sched[b])).weighted_aoi
            for b in range(shape[0])]
    assert got.tolist() == want  # exactly: the same steps and the same sum
    assert len(set(want)) > 1  # the plans differ, so the test could fail
