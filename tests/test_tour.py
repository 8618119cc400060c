"""The OR-Tools tour planner: conformance, stops that really cover their devices, routes that
visit every stop once, every device served on a small radius, and a planned return."""

import numpy as np

from aoibench.problem import evaluate, load_instance
from aoibench.problem.scoring import simulate_plan
from aoibench.solvers.greedy import grid_tables
from aoibench.solvers.random_walk import RandomWalk
from aoibench.solvers.testing import check_solver
from aoibench.solvers.tour import Tour, cover_stops, route_stops, split_stops

from .conftest import ROOT

SMALL_RADIUS = dict(grid={"size": 9}, horizon=60, uav={"count": 2},
                    devices={"count": 8, "seed": 3, "coverage_radius_m": 100.0})


def test_conformance(make_instance):
    inst = make_instance(grid={"size": 5}, horizon=12, uav={"count": 2},
                         devices={"count": 3, "coverage_radius_m": 150.0})
    res = check_solver(Tour, inst)
    assert res is not None and res.meta["stops"] >= 2


def test_stops_cover_their_devices_and_each_device_once(make_instance):
    inst = make_instance(**SMALL_RADIUS)
    stops = cover_stops(inst)
    served = sorted(d for s in stops for d in s.devices)
    assert served == list(range(inst.n_devices))
    for s in stops:
        assert inst.tables.cover[s.cell, list(s.devices)].all()


def test_one_big_stop_is_split_so_no_uav_idles(make_instance):
    inst = make_instance(grid={"size": 5}, horizon=20, uav={"count": 3},
                         devices={"count": 4, "coverage_radius_m": 5000.0})
    stops = cover_stops(inst)
    assert len(stops) == 1  # one cell covers everything
    split = split_stops(stops, inst.n_uav)
    assert len(split) == 3 and sorted(d for s in split for d in s.devices) == [0, 1, 2, 3]
    routes, _ = route_stops(inst, grid_tables(inst), split, search_s=1.0,
                            metaheuristic="greedy-descent", span_cost=100)
    assert all(routes)  # every UAV got a stop
    traj = simulate_plan(inst, Tour().solve(inst).plan)
    assert (traj.schedule[0] != 0).any(axis=0).all()  # and every UAV delivers


def test_routes_visit_every_stop_once(make_instance):
    inst = make_instance(**SMALL_RADIUS)
    stops = split_stops(cover_stops(inst), inst.n_uav)
    routes, meta = route_stops(inst, grid_tables(inst), stops, search_s=1.0,
                               metaheuristic="greedy-descent", span_cost=100)
    assert meta["routing"] == "or-tools"
    assert sorted(k for r in routes for k in r) == list(range(len(stops)))


def test_small_radius_every_device_is_delivered(make_instance):
    inst = make_instance(**SMALL_RADIUS)
    traj = simulate_plan(inst, Tour().solve(inst).plan)
    assert traj.delivered[0].any(axis=0).all()
    assert traj.out_of_coverage[0].sum() == 0


def test_low_battery_returns_home_without_the_safety_rule(make_instance):
    inst = make_instance(grid={"size": 13}, horizon=60, uav={"count": 2},
                         energy={"battery_j": 3000, "quanta": 60},
                         devices={"cells": [[6, 6], [4, 9], [10, 3], [7, 1]],
                                  "coverage_radius_m": 150.0})
    traj = simulate_plan(inst, Tour().solve(inst).plan)
    switched_at = traj.pos[0, :-1][traj.switched[0]]
    assert len(switched_at) <= inst.n_uav
    assert (inst.tables.home[switched_at] == 0).all()  # only landings, on a depot
    assert (inst.tables.home[traj.pos[0, -1]] == 0).all()


def test_beats_random_walk_on_a_hard_instance():
    inst = load_instance(ROOT / "instances" / "hard" / "hard-11x11-u2-d10-r150-5dir.yaml")
    tour = evaluate(inst, Tour().solve(inst).plan).weighted_aoi
    walks = [evaluate(inst, RandomWalk().solve(inst, seed=s).plan).weighted_aoi for s in range(3)]
    assert tour < min(walks)
    assert np.isfinite(tour)
