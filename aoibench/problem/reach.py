"""Devices no UAV can ever serve: their cover set lies beyond every UAV's battery or horizon.

A generated instance (random devices on a large grid, a few depots) can place a device so far
from every depot that no plan serves it; its age then grows for the whole horizon whatever a
solver does. `aoibench validate` says so (a warning: the instance is still valid).

The test is a necessary condition for serving d, so a device it names is certainly unservable
(it may miss some that are). A UAV starts FLYING at its start cell p with `quanta`; each move
costs at least `fly_min` quanta (the cheapest flying slot without a transmission), and the
simulator turns a flying UAV home before a move that would leave it under the reserve of the
cell it reaches (`Tables.reserve` = home moves x `c_fly`). A UAV serves d only over a cell c of
d's cover set S_d, reached after at least dist(p, S_d) moves, so it needs

    quanta - dist(p, S_d) * fly_min >= reserve[c] >= c_fly * min_{c in S_d} home[c],

and dist(p, S_d) < T (it must get there within the horizon). A returning UAV only passes cells
nearer home than one it reached flying, where the same bound holds. The distances are those of
`aoibench.problem.geometry` (the fewest moves to a cover set, by rows), computed for the start
and depot cells only: O((U + depots) * n * D), no [C, D] table, so it is cheap on any grid.
"""

from __future__ import annotations

import numpy as np

from aoibench.problem.geometry import move_metric, row_intervals
from aoibench.problem.instance import Instance

UNREACHABLE = np.iinfo(np.int64).max  # distance to the cover set of a device no cell covers


def cover_distance_from(inst: Instance, cells: np.ndarray) -> np.ndarray:
    """[len(cells), D] fewest moves from each given cell to each device's cover set (equal to
    `cover_geometry(inst).dist[cells]`; UNREACHABLE where no cell covers the device)."""
    n = inst.n
    cells = np.asarray(cells, dtype=np.int64)
    lo, hi = row_intervals(inst)  # [n rows, D]
    ci, cj = cells % n, cells // n
    has = lo <= hi  # [n, D]
    gap = np.maximum(np.maximum(lo[None] - ci[:, None, None], 0), ci[:, None, None] - hi[None])
    dj = np.abs(np.arange(n)[None, :, None] - cj[:, None, None])  # [P, n, 1]
    dist = move_metric(inst.directions, gap, dj).astype(np.int64)  # [P, n rows, D]
    return np.where(has[None], dist, UNREACHABLE).min(axis=1)


def unreachable_devices(inst: Instance) -> list[tuple[int, str]]:
    """(device index, why) for every device no UAV can serve (module docstring), in order."""
    if inst.n_devices == 0:
        return []
    tb = inst.tables
    start = np.unique(tb.start_cell)
    out_dist = cover_distance_from(inst, start)  # [P, D] from each start cell
    home = cover_distance_from(inst, tb.depot_cell).min(axis=0)  # [D] min home over S_d
    fly_min = int(tb.cost[:, 1, 0].min())
    need = np.where(out_dist == UNREACHABLE, np.inf,
                    out_dist.astype(np.float64) * fly_min
                    + tb.c_fly * np.where(home == UNREACHABLE, 0, home)[None, :])
    near = out_dist.min(axis=0)  # [D] moves from the nearest start cell
    found = []
    for d in range(inst.n_devices):
        cell = inst.device_cells[d]
        if near[d] == UNREACHABLE:
            found.append((d, f"device {d} at {tuple(cell)}: no cell covers it"))
        elif need[:, d].min() > inst.quanta:
            found.append((d, f"device {d} at {tuple(cell)}: unreachable, its nearest covering "
                             f"cell is {int(near[d])} moves from the nearest start depot and a "
                             f"UAV needs >= {int(need[:, d].min())} quanta to get there and back "
                             f"(battery {inst.quanta})"))
        elif near[d] > inst.horizon:
            found.append((d, f"device {d} at {tuple(cell)}: unreachable, its nearest covering "
                             f"cell is {int(near[d])} moves from the nearest start depot, "
                             f"beyond the horizon T={inst.horizon}"))
    return found
