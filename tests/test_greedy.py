"""greedy-max-age and its Kadota variants: conformance, flying over hovering, distinct targets,
and a planned return that leaves the safety rule nothing to do but land the UAV."""

import numpy as np
import pytest

from aoibench.problem import initial_state, load_instance
from aoibench.problem.geometry import cell_distance
from aoibench.problem.scoring import simulate_plan
from aoibench.solvers.greedy import GreedyMaxAge, MaxWeight, Whittle, grid_tables, pick_targets
from aoibench.solvers.testing import check_solver

from .conftest import ROOT


@pytest.mark.parametrize("cls", [GreedyMaxAge, MaxWeight, Whittle])
def test_conformance(cls, make_instance):
    inst = make_instance(grid={"size": 5}, horizon=12, uav={"count": 2},
                         devices={"count": 3, "weights": [1.0, 3.0, 0.5],
                                  "coverage_radius_m": 150.0})
    assert check_solver(cls, inst) is not None


def test_grid_distances_follow_the_move_model(make_instance):
    for dirs, far in ((9, 4), (5, 8)):  # Chebyshev vs Manhattan corner to corner on 5x5
        inst = make_instance(name=f"d{dirs}", grid={"size": 5}, directions=dirs,
                             devices={"cells": [[2, 2]], "coverage_radius_m": 100.0})
        gt = grid_tables(inst)
        assert cell_distance(inst, 0, 24) == far
        # the cover set of (2, 2) at 100 m is the plus shape: (1, 2) is one move from (0, 2)
        assert gt.to_cover[inst.cell_index((0, 2)), 0] == 1
        assert gt.to_cover[inst.cell_index((2, 2)), 0] == 0


def test_flies_rather_than_hovers_while_the_target_stays_covered(make_instance):
    # 150 m covers the 3x3 block around the device: the UAV can keep it covered by flying
    # between two cells of the block at 3 quanta instead of hovering at 5.
    inst = make_instance(grid={"size": 7}, horizon=30,
                         devices={"cells": [[3, 3]], "coverage_radius_m": 150.0})
    traj = simulate_plan(inst, GreedyMaxAge().solve(inst).plan)
    moves = traj.applied_move[0, :, 0]
    assert (moves != 0).all()  # never hovers
    assert (traj.energy[0, :-1, 0] - traj.energy[0, 1:, 0] == 3).all()
    covered = inst.tables.cover[traj.pos[0, :-1, 0], 0]
    arrive = int(np.argmax(covered))
    assert covered[arrive:].all()  # once there, it never leaves the cover set
    assert traj.delivered[0, arrive:, 0].all()  # and delivers in every slot


def test_hovers_when_only_one_cell_covers_the_target(make_instance):
    inst = make_instance(grid={"size": 7}, horizon=20,
                         devices={"cells": [[3, 3]], "coverage_radius_m": 0.0})
    traj = simulate_plan(inst, GreedyMaxAge().solve(inst).plan)
    device = inst.cell_index((3, 3))
    arrive = int(np.argmax(traj.pos[0, :, 0] == device))
    # It waits on the device cell up to slot T; in slot T nothing can be delivered later, so
    # it flies off (3 quanta, not 5: energy left is the secondary score).
    assert (traj.pos[0, arrive:-1, 0] == device).all()
    assert (traj.applied_move[0, arrive:-1, 0] == 0).all()
    assert traj.applied_move[0, -1, 0] != 0


def test_two_uavs_never_target_the_same_device(make_instance):
    inst = make_instance(grid={"size": 9}, horizon=40, uav={"count": 3, "start_depots": [0, 0, 0]},
                         devices={"cells": [[8, 8], [4, 4], [1, 1]], "coverage_radius_m": 0.0})
    gt = grid_tables(inst)
    state = initial_state(inst, 2)
    age = np.array([[9, 9, 2], [9, 2, 2]])
    targets = pick_targets(inst, gt, state, age.astype(float), np.zeros((2, 3), bool))
    # Copy 0: two devices tie at 9; UAV 0 takes the nearer one (1), UAV 1 the other, UAV 2
    # the last. Copy 1: UAV 0 takes device 0; the tie between 1 and 2 goes to the nearer, 2.
    assert targets.tolist() == [[1, 0, 2], [0, 2, 1]]
    excluded = np.array([[False, True, False], [False, False, False]])
    targets = pick_targets(inst, gt, state, age.astype(float), excluded)
    assert targets[0].tolist() == [0, 2, -1]  # an excluded device is nobody's target


def test_never_targets_a_device_the_battery_cannot_reach(make_instance):
    # 30 quanta: the far corner device needs 8 moves out and a reserve for 8 moves back.
    inst = make_instance(grid={"size": 9}, horizon=40, energy={"battery_j": 1500, "quanta": 30},
                         depots=[[0, 0]],
                         devices={"cells": [[8, 8], [2, 1]], "coverage_radius_m": 0.0})
    gt = grid_tables(inst)
    state = initial_state(inst, 1)
    targets = pick_targets(inst, gt, state, np.array([[30.0, 1.0]]), np.zeros((1, 2), bool))
    assert targets.tolist() == [[1]]


@pytest.mark.parametrize("cls", [GreedyMaxAge, Whittle])
def test_low_battery_returns_home_without_the_safety_rule(cls, make_instance):
    # 60 quanta on a 13x13 grid with devices far from the depots: the battery binds long
    # before the horizon. The only override allowed is the landing on a depot at the end.
    inst = make_instance(grid={"size": 13}, horizon=60, uav={"count": 2},
                         energy={"battery_j": 3000, "quanta": 60},
                         devices={"cells": [[6, 6], [4, 9], [10, 3], [7, 1]],
                                  "coverage_radius_m": 150.0})
    traj = simulate_plan(inst, cls().solve(inst).plan)
    tb = inst.tables
    switched_at = traj.pos[0, :-1][traj.switched[0]]
    assert len(switched_at) <= inst.n_uav
    assert (tb.home[switched_at] == 0).all()  # every switch happened standing on a depot
    assert (tb.home[traj.pos[0, -1]] == 0).all()  # both UAVs ended on a depot
    assert traj.delivered[0].any(axis=0).all()  # and it still served every device


def test_beats_random_walk_on_a_hard_instance():
    from aoibench.problem import evaluate
    from aoibench.solvers.random_walk import RandomWalk

    inst = load_instance(ROOT / "instances" / "hard" / "hard-13x13-u1-d12-r150-9dir.yaml")
    greedy = evaluate(inst, GreedyMaxAge().solve(inst).plan).weighted_aoi
    walks = [evaluate(inst, RandomWalk().solve(inst, seed=s).plan).weighted_aoi for s in range(3)]
    assert greedy < min(walks)
