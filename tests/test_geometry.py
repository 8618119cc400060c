"""The closed-form cover distances equal a brute-force minimum over all cells."""

from __future__ import annotations

import numpy as np
import pytest

from aoibench.problem import parse_instance
from aoibench.problem.geometry import cover_geometry, move_metric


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
