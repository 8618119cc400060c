"""The 8 grid symmetries: there and back is the identity; a mapped plan of a mapped instance
scores the same wherever the battery never forces a return."""

from __future__ import annotations

import numpy as np
import pytest

from aoibench.problem import evaluate, make_plan, parse_instance
from aoibench.problem.symmetry import (
    MAPS,
    inverse,
    map_cell,
    map_instance,
    map_moves,
    move_permutation,
    unmap_moves,
)


def instance(n: int, dirs: int, battery: int = 100_000, seed: int = 0):
    return parse_instance({
        "name": f"sym-{n}", "grid": {"size": n}, "horizon": 30, "directions": dirs,
        "uav": {"count": 2}, "energy": {"battery_j": 50.0 * battery, "quanta": battery},
        "devices": {"count": 5, "seed": seed, "weights": [1, 2, 3, 1, 2],
                    "coverage_radius_m": 150}})


@pytest.mark.parametrize("g", range(8))
@pytest.mark.parametrize("n", [4, 5])
def test_there_and_back(g: int, n: int) -> None:
    cells = [(i, j) for i in range(n) for j in range(n)]
    assert sorted(map_cell(n, g, c) for c in cells) == cells  # a bijection of the grid
    h = inverse(g)
    assert all(map_cell(n, h, map_cell(n, g, c)) == c for c in cells)
    p = move_permutation(g)
    assert sorted(p) == list(range(9)) and set(p[:5]) == set(range(5))
    moves = np.random.default_rng(g).integers(0, 9, size=(7, 2))
    assert np.array_equal(unmap_moves(map_moves(moves, g), g), moves)
    inst = instance(n, 9)
    back = map_instance(map_instance(inst, g), h)
    assert back.device_cells == inst.device_cells and back.depots == inst.depots


def test_composition_closed() -> None:
    assert len(set(MAPS)) == 8
    assert inverse(0) == 0 and all(inverse(inverse(g)) == g for g in range(8))


@pytest.mark.parametrize("dirs", [5, 9])
@pytest.mark.parametrize("g", range(1, 8))
def test_mapped_plan_scores_the_same(g: int, dirs: int) -> None:
    inst = instance(7, dirs, seed=g)
    rng = np.random.default_rng(g)
    moves = rng.integers(0, dirs, size=(inst.horizon, inst.n_uav))
    sched = rng.integers(0, inst.n_devices + 1, size=moves.shape)
    a = evaluate(inst, make_plan(inst, "x", moves, sched))
    mapped = map_instance(inst, g)
    b = evaluate(mapped, make_plan(mapped, "x", map_moves(moves, g), sched))
    assert a.overrides == 0
    assert a.weighted_aoi == pytest.approx(b.weighted_aoi, abs=1e-12)
    assert a.mean_final_energy == pytest.approx(b.mean_final_energy, abs=1e-9)
