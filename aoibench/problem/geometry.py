"""Grid geometry without all-pairs tables: the move metric and the distance to cover sets.

On this grid every move changes a UAV's column and row by at most one (docs/problem.md §2) and
there are no obstacles, so the fewest moves between two cells has a closed form:
Chebyshev `max(|di|, |dj|)` with 9 directions and Manhattan `|di| + |dj|` with 5. That is
`move_metric`, the one place the metric is written.

The distance from a cell to a device's cover set S_d (the cells whose UAV covers d) is
`min_{(i', j') in S_d} metric(i - i', j - j')`. Both metrics are monotone in each coordinate
gap, so the minimum splits by rows: for each row j' that holds cells of S_d, the covered
columns form one interval [lo, hi] (coverage is a disc: the horizontal distance grows with
|i - i_d| on each side), the nearest column gap from i is `max(lo - i, 0, i - hi)`, and

    dist(c, S_d) = min over rows j' of S_d of metric(gap_j'(i), |j - j'|).

That is O(C) work per row of S_d, never a [C, C] array: `cover_geometry` costs
O(C * sum_d rows(S_d)) time and O(C * D) memory. Its `nearest` is the cell that attains the
minimum with the lowest cell index k = j * n + i among ties (the tie rule of an argmin over
all cells), so a planner can steer to it; `nearest_cover_straight` breaks ties by the
straighter path first (the rule of the PPO features). The tables are derived from
`Instance.tables.cover`, so they follow whatever coverage the instance defines.

Distances from weighted sources (`distance_transform`): `min_c' init[c'] + step * metric(c, c')`
for any source values, by the two raster passes of a chamfer distance transform over the grid,
O(C) per column of `init` and vectorised over columns. It gives the energy-aware tables:
`via_home` [C, D], the quanta to reach a cell covering d and still hold the reserve the safety
rule demands there (sources: the cover cells, weighted by their reserve), `set_distance`, the
fewest moves to any cell set (a tour stop's cells), and `cover_distance`, the distances of
`cover_geometry` without the nearest cells, in O(C * D).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # only annotations: instance.py imports move_metric from here
    from aoibench.problem.instance import Instance


def move_metric(directions: int, di: np.ndarray, dj: np.ndarray) -> np.ndarray:
    """Fewest moves for column and row gaps (di, dj): Chebyshev with 9 directions, Manhattan
    with 5 (docs/problem.md §2; the same metric as `Tables.home`)."""
    di, dj = np.abs(di), np.abs(dj)
    return np.maximum(di, dj) if directions == 9 else di + dj


@dataclass(frozen=True, eq=False)
class CoverGeometry:
    """Distances from every cell to every device's cover set (cells k = j * n + i)."""

    dist: np.ndarray  # [C, D] int32 fewest moves from c to a cell covering d (0: c covers d)
    nearest: np.ndarray  # [C, D] int32 that cell (lowest k among ties)
    cell_ij: np.ndarray  # [C, 2] int64 (column, row) of every cell


def row_intervals(inst: Instance) -> tuple[np.ndarray, np.ndarray]:
    """[n, D] first and last covered column of each row per device (lo > hi: none in that row).
    Raises AssertionError if a row's covered cells are not one interval (coverage is a disc,
    so they always are)."""
    n, d = inst.n, inst.n_devices
    cov = np.asarray(inst.tables.cover).reshape(n, n, d)  # [row j, column i, D]
    any_ = cov.any(axis=1)  # [n, D]
    lo = np.where(any_, cov.argmax(axis=1), n)
    hi = np.where(any_, n - 1 - cov[:, ::-1, :].argmax(axis=1), -1)
    count = cov.sum(axis=1)
    assert np.all(np.where(any_, hi - lo + 1, 0) == count), "cover rows must be intervals"
    return lo, hi


@lru_cache(maxsize=16)
def _cover_geometry(inst: Instance) -> CoverGeometry:
    n, d, nc = inst.n, inst.n_devices, inst.n_cells
    lo, hi = row_intervals(inst)
    col = np.arange(n)
    best = np.full((n, n, d), np.iinfo(np.int32).max, dtype=np.int64)  # [row j, column i, D]
    best_cell = np.zeros((n, n, d), dtype=np.int64)
    rows_j = np.arange(n)[:, None]
    for jr in range(n):  # rows in ascending order: a strict improvement keeps the lowest row
        devs = np.nonzero(lo[jr] <= hi[jr])[0]
        if not len(devs):
            continue
        a, b = lo[jr, devs], hi[jr, devs]  # [d']
        gap = np.maximum(np.maximum(a[None, :] - col[:, None], 0), col[:, None] - b[None, :])
        dj = np.abs(rows_j - jr)[:, :, None]  # [n_rows, 1, 1]
        dist = move_metric(inst.directions, gap[None, :, :], dj)  # [n_rows, n_cols, d']
        # Lowest column in [a, b] attaining the distance: the clamp of i into [a, b] for
        # Manhattan (unique) and for Chebyshev when the column gap dominates; when the row gap
        # dominates every column within it of i ties, and the leftmost is max(a, i - dj).
        clamp = np.clip(col[:, None], a[None, :], b[None, :])[None, :, :]
        if inst.directions == 9:
            left = np.maximum(a[None, None, :], col[None, :, None] - dj)
            left = np.minimum(left, b[None, None, :])
            pick = np.where(gap[None, :, :] >= dj, clamp, left)
        else:
            pick = np.broadcast_to(clamp, dist.shape)
        cur = best[:, :, devs]
        better = dist < cur
        best[:, :, devs] = np.where(better, dist, cur)
        best_cell[:, :, devs] = np.where(better, jr * n + pick, best_cell[:, :, devs])
    k = np.arange(nc)
    ij = np.stack([k % n, k // n], axis=1)
    out = CoverGeometry(dist=best.reshape(nc, d).astype(np.int32),
                        nearest=best_cell.reshape(nc, d).astype(np.int32), cell_ij=ij)
    for arr in (out.dist, out.nearest, out.cell_ij):
        arr.setflags(write=False)
    return out


def cover_geometry(inst: Instance) -> CoverGeometry:
    """The (cached) `CoverGeometry` of an instance (module docstring)."""
    return _cover_geometry(inst)


def cover_distance(inst: Instance) -> np.ndarray:
    """[C, D] fewest moves from each cell to the nearest cell covering each device (equal to
    `cover_geometry(inst).dist`, int32, read-only; cached). Computed by `distance_transform`,
    O(C) per device: a planner that needs no nearest cell does not pay for the row scan."""
    return _cover_distance(inst)


# ---------------------------------------------------------------------------------------------
# Distances from weighted sources

#: "Not a source" in `distance_transform`'s input: far above any reachable value, and far
#: enough below the int64 limit that adding step * (moves across the grid) cannot overflow.
FAR = np.int64(1) << 50


def cell_distance(inst: Instance, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Fewest moves between cells a and b (cell indices, broadcast against each other)."""
    n = inst.n
    a, b = np.asarray(a), np.asarray(b)
    return move_metric(inst.directions, a % n - b % n, a // n - b // n)


def distance_transform(inst: Instance, init: np.ndarray, step: int = 1) -> np.ndarray:
    """[C, K] `min over c' of init[c', k] + step * moves(c, c')` for source values `init`
    [C, K] (int; `FAR` where c' is no source of column k).

    Two raster passes, each min-plus linear so that sources combine by a minimum: the forward
    pass (rows j ascending) carries values to the next row (straight, and with 9 directions
    also diagonally) and then rightwards along the row; the backward pass does the mirror
    image (rows descending, then leftwards). From any source s to any cell p there is a
    shortest path made of forward moves followed by backward ones (e.g. below-left with
    |di| > dj: the diagonals down-left, then the leftward moves in p's row), so the two passes
    are exact for both move models. Each row costs O(n K) numpy work: O(C K) in all.
    """
    n, nine = inst.n, inst.directions == 9
    k = init.shape[1]
    out = np.array(init, dtype=np.int64).reshape(n, n, k)  # [row j, column i, K]
    ramp = (step * np.arange(n, dtype=np.int64))[:, None]  # [n, 1]

    def carry(row: np.ndarray, src: np.ndarray) -> None:
        """row = min(row, src + step), with the diagonal neighbours of src too (9 dirs)."""
        np.minimum(row, src + step, out=row)
        if nine:
            np.minimum(row[1:], src[:-1] + step, out=row[1:])
            np.minimum(row[:-1], src[1:] + step, out=row[:-1])

    for j in range(n):  # forward: down, then rightwards (a running minimum of v - step*i)
        if j:
            carry(out[j], out[j - 1])
        out[j] = np.minimum.accumulate(out[j] - ramp, axis=0) + ramp
    for j in range(n - 1, -1, -1):  # backward: up, then leftwards
        if j < n - 1:
            carry(out[j], out[j + 1])
        out[j] = (np.minimum.accumulate((out[j] + ramp)[::-1], axis=0)[::-1]) - ramp
    return out.reshape(n * n, k)


def set_distance(inst: Instance, cells: np.ndarray) -> np.ndarray:
    """[C, K] fewest moves from every cell to the cell set `cells[:, k]` ([C, K] bool, each
    column non-empty), in O(C) per set."""
    return distance_transform(inst, np.where(cells, 0, FAR))


@lru_cache(maxsize=16)
def _cover_distance(inst: Instance) -> np.ndarray:
    top = np.iinfo(np.int32).max  # cover_geometry's value for a device no cell covers
    out = np.minimum(set_distance(inst, inst.tables.cover), top).astype(np.int32)
    out.setflags(write=False)
    return out


def fly_cost(inst: Instance) -> int:
    """Worst quanta of one flying slot, schedule included (the price of a move in
    `via_home`; it equals `Tables.c_fly`)."""
    return int(inst.tables.cost[:, 1, :].max())


@lru_cache(maxsize=16)
def _via_home(inst: Instance) -> np.ndarray:
    tb = inst.tables
    src = np.where(tb.cover, tb.reserve[:, None], FAR)  # arrive at a cover cell with its reserve
    out = distance_transform(inst, src, fly_cost(inst))
    out.setflags(write=False)
    return out


def via_home(inst: Instance) -> np.ndarray:
    """[C, D] (cached) quanta a UAV at c needs to fly to a cell c' covering d and still hold
    the reserve there: `min over c' covering d of fly_cost * moves(c, c') + reserve(c')`.
    A device with `via_home[c, d] <= energy` can be served without tripping the safety rule."""
    return _via_home(inst)


# ---------------------------------------------------------------------------------------------
# The straightest nearest cover cell


@lru_cache(maxsize=16)
def _nearest_straight(inst: Instance) -> np.ndarray:
    n, d, nc = inst.n, inst.n_devices, inst.n_cells
    lo, hi = row_intervals(inst)
    col = np.arange(n)
    big = np.iinfo(np.int64).max
    best = np.full((n, n, d), big, dtype=np.int64)  # [row j, column i, D] fewest moves
    best_m = np.full((n, n, d), big, dtype=np.int64)  # and the Manhattan length of that cell
    best_cell = np.full((n, n, d), -1, dtype=np.int64)
    rows_j = np.arange(n)[:, None, None]
    for jr in range(n):  # rows ascending: only a strict improvement replaces a lower row
        devs = np.nonzero(lo[jr] <= hi[jr])[0]
        if not len(devs):
            continue
        a, b = lo[jr, devs], hi[jr, devs]
        # In one row the clamp of i into [a, b] is the unique cell of least column gap, so
        # it is the row's best by moves and by Manhattan length alike.
        pick = np.clip(col[:, None], a[None, :], b[None, :])  # [n_cols, d']
        gap = np.abs(pick - col[:, None])[None, :, :]
        dj = np.abs(rows_j - jr)
        moves = move_metric(inst.directions, gap, dj)  # [n_rows, n_cols, d']
        manh = gap + dj
        cur, cur_m = best[:, :, devs], best_m[:, :, devs]
        better = (moves < cur) | ((moves == cur) & (manh < cur_m))
        best[:, :, devs] = np.where(better, moves, cur)
        best_m[:, :, devs] = np.where(better, manh, cur_m)
        best_cell[:, :, devs] = np.where(better, jr * n + pick[None, :, :], best_cell[:, :, devs])
    out = best_cell.reshape(nc, d).astype(np.int32)
    out.setflags(write=False)
    return out


def nearest_cover_straight(inst: Instance) -> np.ndarray:
    """[C, D] (cached) a nearest cell covering d by fewest moves, ties to the smaller
    Manhattan length (the straighter path), then the lowest cell index; -1 where no cell
    covers d. The rule of `drl.features.nearest_cover_offsets`; with 5 directions it is
    `cover_geometry(inst).nearest`. O(C * sum_d rows(S_d)) by the row decomposition."""
    return _nearest_straight(inst)
