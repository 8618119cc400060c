"""The coupled pair bound (method "pair-coupled"): one UAV, groups of devices solved exactly,
their walks tied together by Lagrangian prices on where the UAV is and on its one delivery a
slot.

Why. The pair bound (`aoibench.problem.pairbound`) solves every group G of one or two devices
exactly, but each group gets its own UAV: on the combination it returns, the walk that serves
{a, b} and the walk that serves {c, e} are different walks, so the travel between the groups
is free, and so is delivering to both groups in the same slot. Where cover sets are small and
far apart (R <= 250 m) the best plans stay 1.3-1.5x above it and above the window bound.
Here the groups' walks must agree on where the UAV is, and share its deliveries.

Setting (U = 1), as the pair bound's: W is the set of walks its DP ranges over (allowed moves,
F's masks arrival[c] <= t <= last_active[c], landing at any slot, after which the UAV is
nowhere and delivers nothing), and every plan of P1 has an image w(p) in W with the same ages
(`pairbound`'s docstring argues it). For a walk w let o(w)[c, t] = 1 when w stands on cell c
in slot t before landing, else 0. A delivery choice D along w delivers at most one device of
G per slot, from a covering cell, in slots t <= last_deliver[c] and t <= T - 1; cost_G(w, D)
is sum_{d in G} theta_d S_d under it, and delta_D(t) = 1 when D delivers in slot t.

Validity. Take groups G with weights y_G >= 0 and sum_{G containing d} y_G <= 1 for every d,
prices lambda_G[c, t] (free sign) and slot prices pi_t >= 0. For the optimal plan p, its image
w = w(p) and D_G its deliveries to the devices of G: the UAV delivers at most one device a
slot, so sum_G y_G delta_{D_G}(t) <= sum_d [d delivered in t] sum_{G containing d} y_G <= 1,
and

    T opt(P1) >= sum_G y_G cost_G(w, D_G)
              >= sum_G y_G cost_G(w, D_G) + sum_t pi_t (sum_G y_G delta_{D_G}(t) - 1)
               = sum_G [y_G cost_G(w, D_G) + lambda_G . o(w) + sum_t pi_t y_G delta_{D_G}(t)]
                 - (sum_G lambda_G) . o(w) - sum_t pi_t
              >= sum_G min_{w' in W, D'} [y_G cost_G(w', D') + lambda_G . o(w')
                                          + sum_t pi_t y_G delta_{D'}(t)]
                 + min_{w' in W} [-(sum_G lambda_G) . o(w')] - sum_t pi_t    = L(lambda, pi)

(the first line as the pair bound's: theta_d S_d >= 0 and the weights cover each device at
most once; the second adds a term <= 0; the third adds and subtracts the same number; each
min is over a set holding (w, D_G) or w). So every L(lambda, pi) is a lower bound on
T opt(P1): the ascent may stop anywhere and return the best value it saw. At lambda = 0,
pi = 0 the last two terms are 0 and L is the pair bound of the same groups and weights, so
the coupled bound is never below it. Its dual is the LP in which every group keeps a convex
combination of its own walks, all with the same occupancy and at most one delivery a slot
between them: the combination can no longer be "at {a, b} for one group and at {c, e} for
another" in the same slot, nor deliver to both.

Computation. Each group's min is the pair bound's backward DP over (cell, the ages of G) with
the price lambda_G[c, t] added to every active state on c in slot t and y_G pi_t to every
delivery in slot t; the master term is a shortest walk over (cell, slot). The groups are the
pair bound's: every pair's PB in order of promise for a share of the clock, then the
fractional matching LP over the pairs done and the singles; each device's uncovered weight
becomes a single. The prices take projected subgradient steps (o(w_G) - o(w_0) for lambda_G,
sum_G y_G delta_G(t) - 1 for pi_t, from one optimal choice of each group traced through
float32 copies of the DP's tables: a trace that is a hair off optimal only bends a step; the
values are the float64 DP's), Polyak steps towards a target (a plan's score when given).
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np

from aoibench.problem.bounds import BoundValue, FleetData, fleet_data
from aoibench.problem.instance import Instance
from aoibench.problem.pairbound import PAIR_MAX_STATES, _landed_table, _pair_order, group_values

DEFAULT_COUPLED_S = 60.0
#: Share of the clock that may go to the pairs' values (the groups' choice).
PAIR_SHARE = 0.25
#: Step rule: shrink the step by this factor after this many steps without progress.
STEP_RULE = (15, 0.8)
#: Most bytes of the float32 tables one chunk of groups keeps for the trace.
TRACE_BYTES = 1 << 30
#: Pairs' values are computed this many at a time while choosing the groups.
PAIR_CHUNK = 8


def walk_dp(inst: Instance, fd: FleetData, members: np.ndarray, theta_g: np.ndarray,
            price: np.ndarray, slot_price: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each group (row of `members`, [P, k] device indices, k = 1 or 2, weights `theta_g`
    [P, k] already times y_G) min over walks and deliveries of cost_G + price[g] . o +
    sum of slot_price[g, t] over its delivery slots t (price [P, C, T+1], slot_price [P, T+1],
    default 0): the values [P] (sum scale), and the occupancy [P, C, T+1] and delivery slots
    [P, T+1] (0/1) of one optimal choice each."""
    horizon, amax = inst.horizon, inst.aoi_max
    p, k = members.shape
    a = min(amax, horizon)
    cover = np.moveaxis(np.asarray(inst.tables.cover)[:, members], 0, 1)  # [P, C, k]
    nc = cover.shape[1]
    inc = np.minimum(np.arange(a) + 1, a - 1)  # age index after a slot with no delivery
    rest = _landed_table(horizon, a, amax)  # [T+1, A]
    ages = np.arange(1, a + 1, dtype=np.float64)
    tail = (None,) * k

    def per_age(vec: np.ndarray) -> np.ndarray:  # sum_j theta_j vec[age_j] -> [P, 1, A..]
        out = np.zeros((p, 1) + (a,) * k)
        for j in range(k):
            shape = [p, 1] + [1] * k
            shape[2 + j] = a
            out = out + (theta_g[:, j, None] * vec[None, :]).reshape(shape)
        return out

    cost = per_age(ages)
    mv = fd.move_next
    shifts = _grid_shifts(mv, inst.n)
    if slot_price is None:
        slot_price = np.zeros((p, horizon + 1))
    pay = slot_price.reshape((p, horizon + 1) + (1,) * (k + 1))  # [P, T+1, 1, 1..]
    value = np.zeros((p, nc) + (a,) * k)
    tables: list[np.ndarray | None] = [None] * (horizon + 2)
    tables[horizon + 1] = value.astype(np.float32)
    for t in range(horizon, 0, -1):
        landed = per_age(rest[t])
        active = (fd.arrival[0] <= t) & (t <= fd.last_active)  # [C]
        nxt = _best_next(value, mv, shifts, inst.n)
        best = nxt
        for j in range(k):  # no delivery: every age grows
            best = np.take(best, inc, axis=2 + j)
        can = active & (t <= fd.last_deliver) & (t <= horizon - 1)
        for j in range(k):  # deliver device j: its age restarts (index 0), the others grow
            got = nxt
            for i in range(k):
                got = got[(slice(None),) * (2 + i) + (slice(0, 1),)] if i == j else np.take(
                    got, inc, axis=2 + i)
            ok = (can[None, :] & cover[:, :, j]).reshape((p, nc) + (1,) * k)
            np.minimum(best, np.where(ok, got + pay[:, t], np.inf), out=best)  # thin: cheap
        best += cost
        best += price[:, :, t][(slice(None), slice(None)) + tail]
        np.minimum(best, landed, out=best)
        value = np.where(active.reshape((1, nc) + (1,) * k), best, landed)
        tables[t] = value.astype(np.float32)
    start = int(fd.starts[0])
    values = value[(slice(None), start) + (0,) * k].copy()
    occ = np.zeros((p, nc, horizon + 1))
    dlv = np.zeros((p, horizon + 1))
    for g in range(p):
        _trace(g, start, k, inc, fd, tables, rest, theta_g[g], cover[g], slot_price[g],
               horizon, occ[g], dlv[g])
    return values, occ, dlv


def _grid_shifts(mv: np.ndarray, n: int) -> list[tuple[int, int]] | None:
    """The moves as (di, dj) grid shifts when every one of them is "go to (i + di, j + dj),
    stay where that leaves the grid" (cells k = j n + i), else None (then gathers are used)."""
    nc = mv.shape[0]
    k = np.arange(nc)
    i, j = k % n, k // n
    out = []
    for v in range(mv.shape[1]):
        ni, nj = i[mv[:, v]], j[mv[:, v]]
        di, dj = np.unique(ni - i), np.unique(nj - j)
        step = (int(di[np.argmax(np.abs(di))]), int(dj[np.argmax(np.abs(dj))]))
        ti, tj = i + step[0], j + step[1]
        inside = (ti >= 0) & (ti < n) & (tj >= 0) & (tj < n)
        if not np.array_equal(mv[:, v], np.where(inside, tj * n + ti, k)):
            return None
        out.append(step)
    return out


def _best_next(value: np.ndarray, mv: np.ndarray, shifts: list[tuple[int, int]] | None,
               n: int) -> np.ndarray:
    """min over the moves v of value[:, mv[c, v]] for every cell c ([P, C, ...]): strided
    minima on the [P, n, n, ...] grid when the moves are grid shifts (every move set of P1 is:
    hover is (0, 0), a clipped move stays, which hover already offers), else gathers."""
    if shifts is None or (0, 0) not in shifts:
        nxt = value[:, mv[:, 0]]
        for v in range(1, mv.shape[1]):
            np.minimum(nxt, value[:, mv[:, v]], out=nxt)
        return nxt
    grid = value.reshape((value.shape[0], n, n) + value.shape[2:])  # [P, j, i, ...]
    nxt = grid.copy()
    for di, dj in shifts:
        if (di, dj) == (0, 0):
            continue
        dst = (slice(None), slice(max(0, -dj), n - max(0, dj)), slice(max(0, -di), n - max(0, di)))
        src = (slice(None), slice(max(0, dj), n - max(0, -dj)), slice(max(0, di), n - max(0, -di)))
        np.minimum(nxt[dst], grid[src], out=nxt[dst])
    return nxt.reshape(value.shape)


def _trace(g: int, start: int, k: int, inc: np.ndarray, fd: FleetData,
           tables: list[np.ndarray | None], rest: np.ndarray, theta: np.ndarray,
           cover: np.ndarray, pay: np.ndarray, horizon: int, occ: np.ndarray,
           dlv: np.ndarray) -> None:
    """Fill `occ` [C, T+1] and `dlv` [T+1] with one (near-)optimal walk of group g and its
    delivery slots, forward from the start."""
    c, ag = start, (0,) * k
    mv = fd.move_next
    for t in range(1, horizon + 1):
        if not (fd.arrival[0][c] <= t <= fd.last_active[c]):
            return
        landed = float(sum(theta[j] * rest[t][ag[j]] for j in range(k)))
        here = float(tables[t][(g, c) + ag])  # type: ignore[index]
        if landed <= here + 1e-5 * max(1.0, abs(landed)):
            return  # landing is (as good as) optimal
        occ[c, t] = 1.0
        grown = tuple(int(inc[x]) for x in ag)
        options = [(grown, 0.0, 0)]  # (ages after the slot, what the slot pays, delivered)
        if t <= fd.last_deliver[c] and t <= horizon - 1:
            options += [(grown[:j] + (0,) + grown[j + 1:], float(pay[t]), 1) for j in range(k)
                        if cover[c, j]]
        nxt = tables[t + 1]
        _, c, ag, dlv[t] = min(
            (float(nxt[(g, int(c2)) + o]) + extra, int(c2), o, got)  # type: ignore[index]
            for c2 in mv[c] for o, extra, got in options)


def master_dp(fd: FleetData, horizon: int, price: np.ndarray) -> tuple[float, np.ndarray]:
    """min over walks of W of price . o (price [C, T+1]): its value and one optimal walk's
    occupancy [C, T+1]."""
    mv = fd.move_next
    nc = mv.shape[0]
    value = np.zeros((horizon + 2, nc))
    for t in range(horizon, 0, -1):
        active = (fd.arrival[0] <= t) & (t <= fd.last_active)
        nxt = value[t + 1][mv].min(axis=1)
        value[t] = np.where(active, np.minimum(0.0, price[:, t] + nxt), 0.0)
    c = int(fd.starts[0])
    occ = np.zeros((nc, horizon + 1))
    for t in range(1, horizon + 1):
        if not (fd.arrival[0][c] <= t <= fd.last_active[c]) or value[t, c] >= 0.0:
            break
        occ[c, t] = 1.0
        c = int(mv[c][np.argmin(value[t + 1][mv[c]])])
    return float(value[1, int(fd.starts[0])]), occ


def choose_groups(inst: Instance, fd: FleetData, time_limit_s: float
                  ) -> tuple[list[tuple[tuple[int, ...], float]], int]:
    """The groups and weights of the module docstring: pairs' values in order of promise
    within `time_limit_s`, the fractional matching LP over them and the singles (the pair
    bound's combination), weights scaled until every device's sum is <= 1, and each device's
    remaining weight as a single. Returns [(members, y_G)] and how many pairs were valued."""
    from scipy.optimize import linprog

    t0 = time.perf_counter()
    d = inst.n_devices
    singles = group_values(inst, np.arange(d)[:, None], fd)
    order = _pair_order(inst, list(itertools.combinations(range(d), 2)))
    done: list[tuple[int, int]] = []
    values: list[float] = []
    # a pair's DP has A times a single's states: the first chunk's cost, foreseen
    slowest = (time.perf_counter() - t0) / max(1, d) * min(inst.aoi_max, inst.horizon) * min(
        PAIR_CHUNK, len(order))
    for i in range(0, len(order), PAIR_CHUNK):
        if time.perf_counter() - t0 + 1.5 * slowest > time_limit_s:
            break
        t1 = time.perf_counter()
        part = order[i: i + PAIR_CHUNK]
        values += [float(v) for v in group_values(inst, np.array(part), fd)]
        done += part
        slowest = max(slowest, time.perf_counter() - t1)
    m = d + len(done)
    gain = np.concatenate([singles, np.asarray(values, dtype=np.float64)])
    rows = np.zeros((d, m))
    rows[np.arange(d), np.arange(d)] = 1.0
    for i, (x, y) in enumerate(done):
        rows[x, d + i] = rows[y, d + i] = 1.0
    res = linprog(-gain, A_ub=rows, b_ub=np.ones(d), bounds=(0, 1), method="highs")
    w = np.concatenate([np.ones(d), np.zeros(len(done))]) if res.x is None else np.clip(
        res.x, 0.0, None)
    w = w / max(1.0, float((rows @ w).max(initial=0.0)))
    w[w < 1e-9] = 0.0
    w[:d] += np.clip(1.0 - rows @ w, 0.0, None)  # what the matching leaves goes to singles
    groups = [((j,), float(w[j])) for j in range(d) if w[j] > 0]
    groups += [(done[i], float(w[d + i])) for i in range(len(done)) if w[d + i] > 0]
    return groups, len(done)


def coupled_size(inst: Instance) -> int:
    """States of one pair's DP (cells x ages^2): what PAIR_MAX_STATES caps."""
    a = min(inst.aoi_max, inst.horizon)
    return inst.n_cells * a * a


def coupled_bound(inst: Instance, time_limit_s: float = DEFAULT_COUPLED_S,
                  target: float | None = None, steps: int = 100_000,
                  slot_prices: bool = True) -> BoundValue:
    """The coupled pair bound of the module docstring on the weighted-AoI scale (divided by
    T) within `time_limit_s` (at most `steps` subgradient steps; `target`, a plan's
    weighted_aoi, only steers the step sizes; `slot_prices` False leaves out the prices on
    the one delivery a slot), or refused (weighted_aoi None, the reason in detail) for U != 1
    or a pair's DP above PAIR_MAX_STATES."""
    t0 = time.perf_counter()
    method = "pair-coupled"
    if inst.n_uav != 1:
        return BoundValue(method, None, f"refused: {inst.n_uav} UAVs (the bound needs one)", 0.0)
    if inst.n_devices == 0:
        return BoundValue(method, 0.0, "no devices", 0.0, exact=True)
    if coupled_size(inst) > PAIR_MAX_STATES:
        return BoundValue(method, None, f"refused: {coupled_size(inst)} states per pair "
                          f"(limit {PAIR_MAX_STATES})", 0.0)
    horizon, nc = inst.horizon, inst.n_cells
    fd = fleet_data(inst)
    groups, valued = choose_groups(inst, fd, PAIR_SHARE * time_limit_s)
    theta = np.asarray(inst.weights, dtype=np.float64)
    stacks = []  # (members [P, k], theta_g [P, k], the groups' rows in the price array)
    for k in (1, 2):
        rows = [i for i, (g, _y) in enumerate(groups) if len(g) == k]
        if rows:
            mem = np.array([groups[i][0] for i in rows], dtype=np.int64)
            y = np.array([groups[i][1] for i in rows])
            stacks.append((mem, theta[mem] * y[:, None], np.array(rows)))
    weight = np.array([y for _g, y in groups])  # y_G
    a = min(inst.aoi_max, horizon)
    price = np.zeros((len(groups), nc, horizon + 1))
    pi = np.zeros(horizon + 1)  # the slot prices (>= 0)
    goal = None if target is None else target * horizon
    best, beta, stall, done, cut = -math.inf, 1.0, 0, 0, False
    patience, decay = STEP_RULE
    last = time.perf_counter()
    for done in range(1, steps + 1):  # noqa: B007 - the count is reported
        occ = np.zeros_like(price)
        dlv = np.zeros((len(groups), horizon + 1))
        total = 0.0
        for mem, th, rows in stacks:
            per = (horizon + 1) * nc * a ** mem.shape[1] * 4  # one group's float32 tables
            chunk = max(1, TRACE_BYTES // per)
            for s in range(0, len(rows), chunk):
                part = rows[s: s + chunk]
                v, o, x = walk_dp(inst, fd, mem[s: s + chunk], th[s: s + chunk], price[part],
                                  weight[part, None] * pi[None, :])
                total += float(v.sum())
                occ[part], dlv[part] = o, x
        m, occ0 = master_dp(fd, horizon, -price.sum(axis=0))
        value = total + m - float(pi.sum())
        if best == -math.inf or value > best + 1e-9 * max(1.0, abs(best)):
            best, stall = value, 0
        else:
            stall += 1
            if stall >= patience:
                beta, stall = beta * decay, 0
        sub = occ - occ0[None]
        norm = float((sub * sub).sum())
        sub_pi = np.zeros_like(pi)
        if slot_prices:  # one delivery a slot: sum_G y_G [G delivers in t] <= 1
            sub_pi = weight @ dlv - 1.0
            sub_pi = np.where((pi <= 0) & (sub_pi < 0), 0.0, sub_pi)
            norm += float((sub_pi * sub_pi).sum())
        now = time.perf_counter()
        step_s, last = now - last, now
        if norm == 0:
            break  # every walk is the master's, no slot over-full: the dual is solved
        if beta < 1e-4:
            break  # stalled: the steps have shrunk to nothing
        if now - t0 + 1.5 * step_s > time_limit_s:
            cut = True
            break
        aim = best * 1.05 + 1.0 if goal is None or goal <= best else goal
        price += beta * (aim - value) / norm * sub
        pi = np.maximum(0.0, pi + beta * (aim - value) / norm * sub_pi)
    detail = (f"{len(groups)} groups ({sum(len(g) == 2 for g, _ in groups)} pairs of "
              f"{valued} valued), {done} steps"
              + (f", stopped at its budget of {time_limit_s:.3g} s" if cut else ""))
    return BoundValue(method, max(0.0, best / horizon), detail,
                      round(time.perf_counter() - t0, 3), budget_hit=cut)
