"""The closed-form cover distances equal a brute-force minimum over all cells."""

from __future__ import annotations

import numpy as np
import pytest

from aoibench.problem import parse_instance
from aoibench.problem.geometry import (
    FAR,
    cell_distance,
    cover_distance,
    cover_geometry,
    distance_transform,
    fly_cost,
    move_metric,
    nearest_cover_straight,
    set_distance,
    via_home,
)


def brute(inst):
    n = inst.n
    k = np.arange(n * n)
    i, j = k % n, k // n
    m = move_metric(inst.directions, i[:, None] - i[None, :], j[:, None] - j[None, :])
    cand = np.where(inst.tables.cover[None, :, :], m[:, :, None], 10**9)
    return cand.min(axis=1), cand.argmin(axis=1)


@pytest.mark.parametrize("seed", range(24))
def test_cover_geometry_equals_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 14))
    doc = {"name": "g", "grid": {"size": n, "cell_m": float(rng.choice([100.0, 73.3]))},
           "directions": int(rng.choice([5, 9])),
           "devices": {"count": int(rng.integers(1, min(8, n * n - 4) + 1)), "seed": seed,
                       "coverage_radius_m": float(rng.uniform(0, 450))}}
    inst = parse_instance(doc)
    geo = cover_geometry(inst)
    dist, arg = brute(inst)
    assert np.array_equal(geo.dist, dist)
    assert np.array_equal(geo.nearest, arg)  # same tie rule as an argmin over all cells
    assert np.all(geo.dist[inst.tables.cover] == 0)


def test_move_metric_matches_home_table() -> None:
    for dirs in (5, 9):
        inst = parse_instance({"name": "h", "grid": {"size": 7}, "directions": dirs})
        k = np.arange(inst.n_cells)
        ij = np.stack([k % 7, k // 7], axis=1)
        dep = ij[inst.tables.depot_cell]
        m = move_metric(dirs, ij[:, None, 0] - dep[None, :, 0], ij[:, None, 1] - dep[None, :, 1])
        assert np.array_equal(m.min(axis=1), inst.tables.home)


def _random_instance(seed: int):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 13))
    n_dep = int(rng.integers(1, 4))
    cells = rng.choice(n * n, size=min(n_dep, n * n - 1), replace=False)
    doc = {"name": "g", "grid": {"size": n}, "directions": int(rng.choice([5, 9])),
           "depots": [[int(c % n), int(c // n)] for c in cells],
           "devices": {"count": int(rng.integers(1, min(6, n * n - len(cells)) + 1)),
                       "seed": seed, "coverage_radius_m": float(rng.uniform(0, 350))}}
    return parse_instance(doc), rng


def bfs_distance(inst, src: int) -> np.ndarray:
    """Plain breadth-first search over the model's moves (`Tables.move_next`, borders clip)."""
    nb = inst.tables.move_next[:, : inst.directions]
    dist = np.full(inst.n_cells, -1)
    dist[src], frontier = 0, [src]
    while frontier:
        nxt = []
        for c in frontier:
            for m in nb[c]:
                if dist[m] < 0:
                    dist[m] = dist[c] + 1
                    nxt.append(int(m))
        frontier = nxt
    return dist


@pytest.mark.parametrize("seed", range(16))
def test_closed_forms_equal_bfs_and_brute_force(seed: int) -> None:
    inst, rng = _random_instance(seed)
    nc = inst.n_cells
    bfs = np.stack([bfs_distance(inst, c) for c in range(nc)])  # [C, C]
    assert np.array_equal(cell_distance(inst, np.arange(nc)[:, None], np.arange(nc)[None, :]),
                          bfs)
    # weighted sources, some columns with a single source, some with none
    init = np.where(rng.random((nc, 4)) < 0.3, rng.integers(0, 20, (nc, 4)), FAR)
    init[:, 0] = FAR
    init[int(rng.integers(nc)), 0] = 7
    step = int(rng.integers(1, 5))
    want = (init[None, :, :] + step * bfs[:, :, None]).min(axis=1)
    want = np.where(want >= FAR, -1, want)
    got = distance_transform(inst, init, step)
    assert np.array_equal(np.where(got >= FAR, -1, got), want)
    assert np.array_equal(set_distance(inst, inst.tables.cover), cover_geometry(inst).dist)
    assert np.array_equal(cover_distance(inst), cover_geometry(inst).dist)
    assert cover_distance(inst).dtype == cover_geometry(inst).dist.dtype


@pytest.mark.parametrize("seed", range(16))
def test_via_home_equals_brute_force(seed: int) -> None:
    inst, _ = _random_instance(seed)
    tb, nc = inst.tables, inst.n_cells
    bfs = np.stack([bfs_distance(inst, c) for c in range(nc)])
    need = fly_cost(inst) * bfs + tb.reserve[None, :]  # [C, C'] fly there, keep the reserve
    want = np.stack([need[:, tb.cover[:, d]].min(axis=1) for d in range(inst.n_devices)], 1)
    assert np.array_equal(via_home(inst), want)
    assert fly_cost(inst) == tb.c_fly


@pytest.mark.parametrize("seed", range(16))
def test_nearest_straight_equals_the_brute_force_rule(seed: int) -> None:
    inst, _ = _random_instance(seed)
    n = inst.n
    cells = np.arange(n * n)
    dx = cells[None, :] % n - cells[:, None] % n
    dy = cells[None, :] // n - cells[:, None] // n
    manhattan = np.abs(dx) + np.abs(dy)
    moves = move_metric(inst.directions, dx, dy)
    key = moves + 1e-3 * manhattan  # the float key of the former ppo.nearest_cover_offsets
    want = np.stack([np.where(inst.tables.cover[None, :, d], key, np.inf).argmin(axis=1)
                     for d in range(inst.n_devices)], axis=1)
    got = nearest_cover_straight(inst)
    assert np.array_equal(got, want)
    if inst.directions == 5:
        assert np.array_equal(got, cover_geometry(inst).nearest)


@pytest.mark.parametrize("seed", range(12))
def test_drl_geometry_features_keep_their_values(seed: int) -> None:
    """features' tables (the DQN's and the PPO's) equal the all-pairs formulas they were
    defined by."""
    from aoibench.drl import features

    inst, _ = _random_instance(seed)
    n, cover = inst.n, inst.tables.cover
    cells = np.arange(n * n)
    dx = cells[None, :] % n - cells[:, None] % n  # [from, to]
    dy = cells[None, :] // n - cells[:, None] // n
    moves = move_metric(inst.directions, dx, dy)
    # ppo: a minimum with n as the "no cell" value (so Manhattan distances cap at n)
    want = np.where(cover[None, :, :], moves[:, :, None], n).min(axis=1).astype(np.float64)
    assert np.array_equal(features.capped_cover_distance(inst), want)
    key = moves + 1e-3 * (np.abs(dx) + np.abs(dy))
    best = np.stack([np.where(cover[None, :, d], key, np.inf).argmin(axis=1)
                     for d in range(inst.n_devices)], axis=1)
    off = np.stack([dx[cells[:, None], best], dy[cells[:, None], best]], axis=2) / max(n - 1, 1)
    assert np.array_equal(features.nearest_cover_offsets(inst), off)
    # features: the lowest-index argmin over all cells
    best = np.stack([np.where(cover[None, :, d], moves, 10**9).argmin(axis=1)
                     for d in range(inst.n_devices)], axis=1)
    geo = features.geometry(inst)
    assert np.array_equal(geo.dist, moves[cells[:, None], best])
    assert np.array_equal(geo.offset,
                          np.stack([dx[cells[:, None], best], dy[cells[:, None], best]], axis=2))


@pytest.mark.parametrize("seed", range(8))
def test_home_and_return_moves_follow_bfs(seed: int) -> None:
    inst, _ = _random_instance(seed)
    tb = inst.tables
    bfs = np.stack([bfs_distance(inst, c) for c in tb.depot_cell], axis=1)  # [C, depots]
    assert np.array_equal(tb.home, bfs.min(axis=1))
    assert np.array_equal(tb.nearest_depot, bfs.argmin(axis=1))
    for k in range(inst.n_cells):  # the lowest-numbered in-grid move that lowers home by one
        want = next((v for v in range(1, inst.directions) if not tb.move_clipped[k, v]
                     and tb.home[tb.move_next[k, v]] == tb.home[k] - 1), 0)
        assert tb.return_move[k] == (0 if tb.home[k] == 0 else want)
