"""The 8 symmetries of a square grid (the dihedral group D4), applied to instances and plans.

A map g sends cell (i, j) of an n x n grid to another cell; it is a rotation or a reflection
about the grid's centre, where the base station stands, so it keeps every horizontal distance
(coverage, relay energy) and both move metrics. `map_instance(inst, g)` moves the depots, the
devices and hence the start cells together; depots and devices keep their order, so a plan's
schedule (device numbers) needs no change and only its moves are permuted (`move_permutation`).

Not every plan keeps its score under g: the safety rule's return move is the lowest-numbered
move that brings a UAV closer home, and the numbering is not symmetric, so a plan of the mapped
instance in which the battery forces a return can fly another way home once mapped back. The
mapped-back plan is a valid plan of the original instance all the same, and whoever uses these
maps (the `ppo-general` solver's symmetry search) re-simulates it on the original.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from aoibench.problem.instance import MOVE_DELTAS, Instance

#: g as a 2x2 integer matrix acting on offsets (di, dj) from the centre: identity, the three
#: rotations, then the four reflections (x, y, main and anti diagonal).
MAPS = (
    ((1, 0), (0, 1)), ((0, -1), (1, 0)), ((-1, 0), (0, -1)), ((0, 1), (-1, 0)),
    ((-1, 0), (0, 1)), ((1, 0), (0, -1)), ((0, 1), (1, 0)), ((0, -1), (-1, 0)),
)


def map_cell(n: int, g: int, cell: tuple[int, int]) -> tuple[int, int]:
    """Cell (i, j) of an n x n grid under map g."""
    (a, b), (c, d) = MAPS[g]
    x, y = 2 * cell[0] - (n - 1), 2 * cell[1] - (n - 1)  # doubled offsets: exact for even n
    x2, y2 = a * x + b * y, c * x + d * y
    return ((x2 + n - 1) // 2, (y2 + n - 1) // 2)


def move_permutation(g: int) -> np.ndarray:
    """[9] p with p[v] = the move that map g makes of move v (a permutation of 0..8 that keeps
    0..4, the 5-direction moves, among themselves)."""
    (a, b), (c, d) = MAPS[g]
    index = {delta: v for v, delta in enumerate(MOVE_DELTAS)}
    return np.array([index[(a * di + b * dj, c * di + d * dj)] for di, dj in MOVE_DELTAS])


def inverse(g: int) -> int:
    """The map that undoes g."""
    m = np.array(MAPS[g])
    inv = np.round(np.linalg.inv(m)).astype(int)
    return MAPS.index(tuple(tuple(int(x) for x in row) for row in inv))


def map_instance(inst: Instance, g: int) -> Instance:
    """The instance seen through map g (name suffixed `.g<k>`; identity returns `inst`)."""
    if g == 0:
        return inst
    n = inst.n
    return replace(
        inst,
        name=f"{inst.name[:120]}.g{g}",
        depots=tuple(map_cell(n, g, c) for c in inst.depots),
        device_cells=tuple(map_cell(n, g, c) for c in inst.device_cells),
        source=None,
    )


def map_moves(moves: np.ndarray, g: int) -> np.ndarray:
    """Moves (any shape) of a plan under map g."""
    return move_permutation(g)[np.asarray(moves, dtype=np.int64)]


def unmap_moves(moves: np.ndarray, g: int) -> np.ndarray:
    """Moves of a plan of `map_instance(inst, g)` as moves of `inst`."""
    return map_moves(moves, inverse(g))
