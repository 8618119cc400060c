"""The pair bound (method "pair-dp"): one UAV, every pair of devices solved exactly.

With one UAV, the fleet bound's relaxation F lets the UAV be "half at device a, half at device
b" (its Lagrangian dual is an LP over convex combinations of paths), so on instances with few
devices far apart it ignores the time the UAV needs to fly between them, and the best plans
stay 2-3x above it. This bound keeps that travel exactly, for two devices at a time.

Setting (U = 1). For a set G of devices let S_d = sum_{t=1..T} A_d(t) in a plan, and
PB(G) = min over single-UAV plans of sum_{d in G} theta_d S_d, where a plan is any walk on the
grid (allowed moves; a clipped move stays) that stands on cell c in slot t only where
relaxation F allows it (arrival[c] <= t <= last_active[c], `bounds.fleet_data`), delivers at
most one device of G per slot, from a cell covering it, in slots t <= last_deliver[c] and
t <= T-1, and may stop (land) at any slot, after which it delivers nothing; ages follow P1
(A_d(1) = 1, 1 after a delivery, else min(A_max, A + 1)).

Validity. Every plan of P1 gives such a walk with the same ages: its simulated trajectory
satisfies F's masks (the module docstring of `aoibench.problem.bounds` argues each: (a) every
slot costs at least c_min, (b) an active UAV on c keeps reserve(c)), the UAV schedules one
device per slot and delivers from its cell before the move, and a landed UAV delivers nothing;
dropping the devices outside G only removes choices that do not enter the sum. So
sum_{d in G} theta_d S_d >= PB(G) in every plan, the optimal one included. For weights y_G >= 0
with sum_{G containing d} y_G <= 1 for every device d,

    T opt(P1) = sum_d theta_d S_d >= sum_d theta_d S_d sum_{G containing d} y_G
              = sum_G y_G sum_{d in G} theta_d S_d >= sum_G y_G PB(G)

(theta_d S_d >= 0). The bound is the largest such combination of the singles and pairs
computed (a fractional matching LP, solved by HiGHS through scipy; the weights it returns are
clipped to >= 0 and scaled down until every device's sum is <= 1, so the value is that of a
feasible combination whatever the LP's tolerance). With every pair and y = 1/(D-1) it is the
average of the pair values; the LP can only do better.

Computation. PB(G) is a backward DP over (cell, the ages of G) for |G| <= 2: C A^2 states per
slot (A = min(A_max, T)), the pairs of a chunk stacked on a leading axis so that each slot is a
few numpy operations; a landed UAV's remaining sum is closed-form. The pairs are taken in order
of promise (cover sets far apart, heavy devices first), and under a time limit the LP combines
the pairs done so far with all the singles: a smaller, equally valid bound. It is refused for
U != 1 (two UAVs could each sit on one device of a pair: the pair values say nothing) and when
one pair's state exceeds PAIR_MAX_STATES.
"""

from __future__ import annotations

import itertools
import time

import numpy as np

from aoibench.problem.bounds import BoundValue, FleetData, fleet_data
from aoibench.problem.geometry import cover_distance
from aoibench.problem.instance import Instance

#: Most states (cells x ages^2) of one pair's DP; above it the bound is refused.
PAIR_MAX_STATES = 4_000_000
#: Most entries of one stacked array of pairs (a chunk of pairs is solved together).
CHUNK_ENTRIES = 8_000_000
DEFAULT_PAIR_S = 30.0


def _landed_table(horizon: int, ages: int, aoi_max: int) -> np.ndarray:
    """rest[t, i] = sum_{s=0..T-t} min(i + 1 + s, A_max): the remaining age sum from slot t of
    a device of age i + 1 that is never delivered again (t = 1..T; row 0 unused)."""
    s = np.arange(horizon)
    per = np.minimum(np.arange(1, ages + 1)[:, None] + s[None, :], aoi_max)  # [A, T]
    csum = np.concatenate([np.zeros((ages, 1)), np.cumsum(per, axis=1)], axis=1)  # [A, T+1]
    t = np.arange(horizon + 1)
    n = np.clip(horizon - t + 1, 0, horizon)  # slots t..T
    return csum[:, n].T  # [T+1, A]


def group_values(inst: Instance, groups: np.ndarray, fd: FleetData | None = None
                 ) -> np.ndarray:
    """PB(G) * 1 (sum scale, not divided by T) for each row of `groups` ([P, k] device
    indices, k = 1 or 2): the exact DP of the module docstring, all rows stacked."""
    fd = fleet_data(inst) if fd is None else fd
    horizon, amax = inst.horizon, inst.aoi_max
    groups = np.asarray(groups, dtype=np.int64)
    p, k = groups.shape
    a = min(amax, horizon)
    theta = np.asarray(inst.weights, dtype=np.float64)[groups]  # [P, k]
    cover = np.asarray(inst.tables.cover)[:, groups]  # [C, P, k]
    cover = np.moveaxis(cover, 0, 1)  # [P, C, k]
    nc = cover.shape[1]
    inc = np.minimum(np.arange(a) + 1, a - 1)  # age index after a slot with no delivery
    ages = np.arange(1, a + 1, dtype=np.float64)
    rest = _landed_table(horizon, a, amax)  # [T+1, A]
    lead = (p, 1)  # broadcast over cells

    def per_age(vec: np.ndarray) -> np.ndarray:  # sum_j theta_j vec[age_j] -> [P, 1, A..]
        out = np.zeros((p, 1) + (a,) * k)
        for j in range(k):
            shape = [p, 1] + [1] * k
            shape[2 + j] = a
            out = out + (theta[:, j, None] * vec[None, :]).reshape(shape)
        return out

    cost = per_age(ages)
    start = int(fd.starts[0])
    value = np.zeros((p, nc) + (a,) * k)  # V_{T+1} = 0
    mv = fd.move_next
    for t in range(horizon, 0, -1):
        landed = per_age(rest[t])
        active = (fd.arrival[0] <= t) & (t <= fd.last_active)  # [C]
        best_next = value[:, mv[:, 0]]
        for v in range(1, mv.shape[1]):
            np.minimum(best_next, value[:, mv[:, v]], out=best_next)
        # no delivery: every age of the group grows
        none = best_next
        for j in range(k):
            none = np.take(none, inc, axis=2 + j)
        best = none
        can = active & (t <= fd.last_deliver) & (t <= horizon - 1)  # [C]
        for j in range(k):  # deliver device j of the group: its age restarts at 1
            got = best_next
            for i in range(k):
                got = np.take(got, np.zeros(a, dtype=np.int64) if i == j else inc, axis=2 + i)
            ok = (can[None, :] & cover[:, :, j]).reshape(lead[:1] + (nc,) + (1,) * k)
            best = np.where(ok, np.minimum(best, got), best)
        now = np.minimum(cost + best, landed)  # landing (stopping) is always allowed
        value = np.where(active.reshape((1, nc) + (1,) * k), now, landed)
    return value[(slice(None), start) + (0,) * k]


def _pair_order(inst: Instance, pairs: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Pairs whose cover sets lie far apart and whose devices weigh most first (where the
    travel the pair bound keeps costs the most)."""
    dist = np.asarray(cover_distance(inst), dtype=np.int64)  # [C, D]
    cover = np.asarray(inst.tables.cover)
    theta = np.asarray(inst.weights, dtype=np.float64)
    far = {(x, y): int(dist[cover[:, y], x].min(initial=0)) for x, y in pairs}
    return sorted(pairs, key=lambda q: (-far[q] * min(theta[q[0]], theta[q[1]]), q))


def _combine(n: int, singles: np.ndarray, pairs: list[tuple[int, int]],
             values: list[float]) -> float:
    """max sum y_G PB(G) over singles and pairs with sum_{G containing d} y_G <= 1 (module
    docstring), evaluated at feasible weights."""
    from scipy.optimize import linprog

    m = n + len(pairs)
    gain = np.concatenate([singles, np.asarray(values, dtype=np.float64)])
    rows = np.zeros((n, m))
    rows[np.arange(n), np.arange(n)] = 1.0
    for i, (x, y) in enumerate(pairs):
        rows[x, n + i] = rows[y, n + i] = 1.0
    res = linprog(-gain, A_ub=rows, b_ub=np.ones(n), bounds=(0, 1), method="highs")
    y = np.ones(n) if res.x is None else np.clip(res.x, 0.0, None)
    if res.x is None:
        y = np.concatenate([y, np.zeros(len(pairs))])
    scale = max(1.0, float((rows @ y).max(initial=0.0)))
    return float(gain @ (y / scale))


def pair_bound(inst: Instance, time_limit_s: float = DEFAULT_PAIR_S) -> BoundValue:
    """The pair bound of the module docstring on the weighted-AoI scale (divided by T), or
    refused (weighted_aoi None, the reason in detail)."""
    t0 = time.perf_counter()
    method = "pair-dp"
    d = inst.n_devices
    if inst.n_uav != 1:
        return BoundValue(method, None, f"refused: {inst.n_uav} UAVs (the bound needs one)", 0.0)
    if d < 2:
        return BoundValue(method, None, "refused: fewer than two devices", 0.0)
    a = min(inst.aoi_max, inst.horizon)
    states = inst.n_cells * a * a
    if states > PAIR_MAX_STATES:
        return BoundValue(method, None, f"refused: {states} states per pair (limit "
                          f"{PAIR_MAX_STATES})", 0.0)
    fd = fleet_data(inst)
    singles = group_values(inst, np.arange(d)[:, None], fd)
    order = _pair_order(inst, list(itertools.combinations(range(d), 2)))
    chunk = max(1, CHUNK_ENTRIES // states)
    done: list[tuple[int, int]] = []
    values: list[float] = []
    slowest = 0.0
    for i in range(0, len(order), chunk):
        now = time.perf_counter() - t0
        if now + 1.5 * slowest > time_limit_s:
            break
        part = order[i: i + chunk]
        t1 = time.perf_counter()
        values += [float(v) for v in group_values(inst, np.array(part), fd)]
        done += part
        slowest = max(slowest, time.perf_counter() - t1)
    value = _combine(d, singles, done, values) / inst.horizon
    cut = len(done) < len(order)
    detail = (f"{len(done)} of {len(order)} pairs and {d} singles, fractional-matching "
              f"combination{' (cut by the time limit)' if cut else ''}")
    return BoundValue(method, value, detail, round(time.perf_counter() - t0, 3), budget_hit=cut)
