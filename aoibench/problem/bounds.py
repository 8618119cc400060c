"""Lower bounds on the weighted AoI of P1 (`aoibench bound INSTANCE`).

Two relaxations; `lower_bound` computes both and reports the larger (every value is valid);
with one UAV it also computes the pair bound of `aoibench.problem.pairbound`, which keeps the
travel between devices that F's Lagrangian averages away.

Relaxation R (method "relaxation-R ..."). Drop the UAVs: every device is always covered and up
to U deliveries can be made in each slot. With A_d(1) = 1, A_d(t+1) = 1 after a delivery in
slot t, else min(A_max, A_d(t) + 1), R asks for the least (1/T) sum_{t=1..T} sum_d theta_d A_d(t).
Validity: in any plan each UAV schedules at most one device per slot, so at most U devices are
delivered in a slot, and the ages follow exactly R's recursion; every plan is feasible for R with
the same objective, so opt(R) <= opt(P1). Computed exactly when U >= D (deliver everything) or
when D is small (DP over age vectors; delivering exactly min(U, D) devices a slot suffices since
ages are monotone in earlier ages), else by the Lagrangian of "at most U deliveries in slot t"
(multipliers lambda_t >= 0; weak duality makes every L(lambda) a bound; each device's inner
problem is a shortest path over its delivery slots: after a delivery in slot s (s = 0: the start)
and before the next in s', the ages at slots s+1..s' are 1..s'-s capped, a segment of length L
costs theta_d F(L), F(L) = sum_{k=1..L} min(k, A_max)).

Relaxation F, the fleet bound (method "fleet-lagrangian ..."): battery and travel. Keep the
UAVs' paths on the grid, one delivery per UAV and slot from a cover cell, and of the battery
only what the two facts below imply; drop the exact energy account (hover and relay costs
above the cheapest slot), the safety rule's choice of return path and the landing position.
- (a) Every slot of an active UAV costs at least c_min = min cost[c, moved, scheduled] quanta
  and the battery never goes negative, so e(t) <= B - c_min (t - 1).
- (b) An active UAV on cell c at the start of slot t has e(t) >= reserve(c) = home(c) c_fly (the
  invariant argued in `aoibench.solvers.milp`: it holds at the start on a depot, after every
  step the safety rule lets through, and after every returning step, which costs <= c_fly and
  lowers home by one).
So an active UAV stands on c in slot t only if B - c_min (t - 1) >= reserve(c) ("active_ok"), and
delivers there only if also B - c_min t >= c_fly max(home(c) - 1, 0) (slot t is paid and the
invariant holds at t+1 on a cell one step nearer home at best; "deliver_ok") and t <= T - 1 (a
delivery in slot T changes no counted age). A landed UAV stays landed and delivers nothing; the
relaxation lets a UAV stop anywhere (stopping only loses deliveries). A device d is delivered in
slot t only if some UAV on a cover cell of d schedules it (so at most one device per UAV and
slot, and only where some UAV can reach cover(d) in t - 1 moves under active_ok: "device_ok").
F's problem: choose delivery sets S_d and UAV paths (start cell, allowed moves, active_ok /
deliver_ok, at most one covered device a slot, z_{u,d,t} = 1 when u delivers d in t) with
[t in S_d] <= sum_u z_{u,d,t}, minimising sum_d theta_d cost(S_d). Every plan of P1 gives such a
choice with the same objective (its simulated trajectory satisfies (a), (b) and the coverage
rule), so opt(F) <= T opt(P1). Lagrangian: multipliers mu_{d,t} >= 0 on the linking constraint
give L_F(mu) = sum_d min_{S_d} [theta_d cost(S_d) + sum_{t in S_d} mu_{d,t}]
- sum_u max_{path of u} sum_t max(0, max_{d covered} mu_{d,t}) <= opt(F) for every mu >= 0
(weak duality: the penalty sum mu (x - z) is <= 0 at any feasible point). The device part is
R's segment DP with slot-dependent costs (one function, `_segment_dp`, serves both); the UAV
part is a longest path over (slot, cell), exact by backward DP.

How F scales. The masks are thresholds in t: active_ok[t, c] <=> 1 <= t <= last_active[c]
(B - c_min (t - 1) >= reserve(c) only gets harder as t grows) and likewise deliver_ok with
last_deliver[c]. Hovering is a move and active_ok only shrinks with t, so the cells a UAV may
stand on at slot t are {c : arrival[c] <= t <= last_active[c]}, arrival[c] being the first slot
it may reach c (a breadth-first search: a cell reached at slot a can be left at a, and later
only under a stricter test); device_ok[d, t] <=> some cover cell c of d has
min_u arrival_u[c] <= t <= last_deliver[c], a union of intervals per device. The UAV DP runs
only up to the last slot any UAV may stand in (B / c_min, 67 slots with the default battery,
whatever T is), UAVs with the same start share one DP and one path, and the rewards
max_{d covered by c} mu_{d,t} are gathered a block of slots at a time (REWARD_CHUNK). The
segment DP is O(D T A_max), not O(D T^2): a segment of L >= A_max slots costs
theta (F(A_max) - A_max^2) + theta A_max L, linear in its end s', so the best long segment from s
is a suffix minimum of cost[s'] + g[s'] + theta A_max s'. No array has a [T, C, D] shape, and
the [slots, C] ones of the UAV step only span the slots a UAV may be active in;
FLEET_MAX_ENTRIES caps `fleet_size` (the working arrays), 14 M entries at 101 x 101 / U16 /
D500 / T600.

The ascent. When R used its Lagrangian, F starts at mu_{d,t} = lambda*_t (R's best multipliers)
on device_ok slots, and L_F(mu) >= L_R(lambda*): F's device problems are R's restricted to
fewer slots (a larger minimum), and each UAV collects at most one reward <= lambda_t per slot
t = 1..T-1, so the UAV part is <= U sum_t lambda_t, R's penalty. So F is never below R's
Lagrangian value (and `lower_bound` reports the larger of R and F anyway). Projected
subgradient steps raise mu (Polyak steps towards the smallest of 5% above the best value so
far, a plan's score when the caller gives one, and the best feasible point of F seen: the UAV
paths of each step deliver sets S_d that F allows, so sum_d theta_d cost(S_d) >= opt(F) >=
every L_F; the step factor shrinks after 10 steps without progress); the best L_F seen is
returned, so a run cut by its time budget still returns a valid bound (the JSON says it was
cut). It stops when the next step would end past its budget, when the best value reaches a
feasible point's value (F is then solved), when the best value rose by under 1e-5 over
STALL_STEPS steps, or after `steps` steps (FLEET_STEPS; the harness's cell check uses fewer).
Instances whose working arrays exceed FLEET_MAX_ENTRIES are refused (the JSON names the method
and the limit) and relaxation R's value is the best. Validity is tested against dp's
optimum on instances/tiny and on generated instances with short batteries, sparse coverage and
2 UAVs, and against the plans of the planners on instances/hard (tests/test_bounds.py); the
harness checks it against every plan (`aoibench.harness.cell.check_row`).

Kadota et al. (2018) give the steady-state bound (1/2)((sum_d sqrt(theta_d))^2 / U +
sum_d theta_d) for the long-run average under at most U deliveries per slot and no cap; it is
reported beside the bounds for reference (it is not a bound for a finite horizon started at
A = 1, and it ignores the battery).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from aoibench.problem.instance import Instance

EXACT_STATES = 200_000  # largest age-vector layer the exact DP of R expands
EXACT_COMBOS = 2_000  # largest number of delivery sets per slot for the exact DP
LAGRANGE_ITERS = 200
FLEET_MAX_ENTRIES = 200_000_000  # entries of F's working arrays (`fleet_size`)
FLEET_STEPS = 3000  # the fleet bound's cap on subgradient steps
STALL_STEPS = 60  # fleet bound: stop when the best value rose by < 1e-5 over this many steps
DEFAULT_BUDGET_S = 60.0  # wall time `lower_bound` gives relaxation F when the caller gives none


def kadota_bound(weights: np.ndarray, n_uav: int) -> float:
    return 0.5 * (float(np.sqrt(weights).sum()) ** 2 / n_uav + float(weights.sum()))


def _segment_cost(horizon: int, aoi_max: int) -> np.ndarray:
    """F[L] = sum_{k=1..L} min(k, A_max), L = 0..T."""
    k = np.arange(1, horizon + 1)
    return np.concatenate([[0.0], np.cumsum(np.minimum(k, aoi_max))]).astype(np.float64)


def exact_relaxation(weights: np.ndarray, n_uav: int, horizon: int, aoi_max: int) -> float:
    """opt(R) * T by DP over age vectors (small D only; see EXACT_STATES)."""
    d = len(weights)
    k = min(n_uav, d)
    combos = np.array(list(itertools.combinations(range(d), k)), dtype=np.int64)  # [K, k]
    mask = np.zeros((len(combos), d), dtype=bool)
    mask[np.arange(len(combos))[:, None], combos] = True
    radix = (aoi_max + 1) ** np.arange(d - 1, -1, -1, dtype=np.int64)
    layers = [np.ones((1, d), dtype=np.int64)]
    edges = []
    for _ in range(1, horizon):
        ages = layers[-1]
        nxt = np.where(mask[None], 1, np.minimum(ages[:, None, :] + 1, aoi_max))  # [N, K, D]
        keys = (nxt.reshape(-1, d) @ radix)
        uniq, first, inv = np.unique(keys, return_index=True, return_inverse=True)
        layers.append(nxt.reshape(-1, d)[first])
        edges.append(inv.reshape(len(ages), len(combos)))
    value = layers[-1] @ weights
    for t in range(horizon - 1, 0, -1):
        value = layers[t - 1] @ weights + value[edges[t - 1]].min(axis=1)
    return float(value[0])


def _exact_fits(d: int, n_uav: int, horizon: int, aoi_max: int) -> bool:
    states = min(horizon, aoi_max) ** d  # an int: no overflow at large D
    return states <= EXACT_STATES and math.comb(d, min(n_uav, d)) <= EXACT_COMBOS


def _segment_dp(theta: np.ndarray, cost: np.ndarray, seg: np.ndarray, horizon: int,
                aoi_max: int) -> tuple[np.ndarray, np.ndarray]:
    """The device problem that R's and F's Lagrangians share, one row per device (or weight):
    min over delivery sets S (slots 1..T-1 with a finite cost[row, t]) of
    theta F-cost(S) + sum_{t in S} cost[row, t]; returns the minima and the 0/1 deliveries
    [rows, T] of one minimiser (column 0, the virtual start, is never used).

    g[s] = least cost after a delivery at s: stop (ages up to slot T, theta F(T - s)) or the
    next delivery at s' (theta F(s' - s) + cost[s'] + g[s']). A segment of L >= A_max slots
    costs theta (F(A_max) - A_max^2) + theta A_max L, linear in s', so the best long segment
    is a suffix minimum of cost[s'] + g[s'] + theta A_max s': O(rows T A_max), not O(rows T^2).
    """
    rows_n = len(theta)
    tf = theta[:, None] * seg[None, :]  # [R, T+1]: theta_d F(L)
    amax = int(aoi_max)
    tail = amax <= horizon - 1  # some segment may be long (>= A_max slots)
    slope = theta * amax
    const = theta * (seg[amax] - amax * amax) if tail else np.zeros(rows_n)
    g = np.empty((rows_n, horizon))
    nxt = np.full((rows_n, horizon), horizon, dtype=np.int64)
    if tail:
        sm_val = np.full((rows_n, horizon + 1), np.inf)  # min over s' >= j of cost+g+slope s'
        sm_arg = np.full((rows_n, horizon + 1), horizon, dtype=np.int64)
    width = min(amax - 1, horizon - 1)  # explicit segment lengths 1..width
    # cand[:, 0] = stop, cand[:, 1..L] = next delivery after 1..L slots, cand[:, -1] = long;
    # argmin takes the first minimum: stop before any delivery, shorter before longer.
    cand = np.empty((rows_n, width + 2))
    rows = np.arange(rows_n)
    for s in range(horizon - 1, -1, -1):
        n = min(width, horizon - 1 - s)  # next deliveries at s+1..s+n
        cand[:, 0] = tf[:, horizon - s]  # no more deliveries: ages up to slot T
        if n:
            np.add(tf[:, 1: n + 1], cost[:, s + 1: s + n + 1], out=cand[:, 1: n + 1])
            cand[:, 1: n + 1] += g[:, s + 1: s + n + 1]
        m = n + 1
        if tail and s + amax <= horizon - 1:  # lengths >= A_max: the suffix minimum
            cand[:, m] = const - slope * s + sm_val[:, s + amax]
            m += 1
        j = cand[:, :m].argmin(axis=1)
        best = cand[rows, j]
        g[:, s] = best
        nxt[:, s] = np.where(j == 0, horizon, np.where(j <= n, s + j, 0))
        if tail:
            long = j == n + 1
            if long.any():
                nxt[long, s] = sm_arg[long, s + amax]
            if s >= 1:
                h = cost[:, s] + best + slope * s
                keep = sm_val[:, s + 1] < h  # ties: the earlier slot
                sm_val[:, s] = np.where(keep, sm_val[:, s + 1], h)
                sm_arg[:, s] = np.where(keep, sm_arg[:, s + 1], s)
    x = np.zeros((rows_n, horizon), dtype=bool)
    cur = np.zeros(rows_n, dtype=np.int64)
    alive = np.ones(rows_n, dtype=bool)
    while alive.any():
        cur = np.where(alive, nxt[rows, np.minimum(cur, horizon - 1)], cur)
        alive &= cur < horizon
        x[rows[alive], cur[alive]] = True
    return g[:, 0], x


def _lagrangian(theta: np.ndarray, mult: np.ndarray, lam: np.ndarray, seg: np.ndarray,
                horizon: int, aoi_max: int) -> tuple[float, np.ndarray]:
    """L(lambda) * T and the number of deliveries per slot in the minimisers.

    `theta` holds the distinct weights, `mult` how many devices share each (they have the same
    inner problem). lam[t] for t = 0..T-1 (lam[0] unused: slot 0 is the virtual start; a
    delivery in slot T changes no counted age and is never made).
    """
    cost = np.broadcast_to(lam[None, :], (len(theta), horizon))
    g0, x = _segment_dp(theta, cost, seg, horizon, aoi_max)
    counts = mult.astype(np.int64) @ x.astype(np.int64)
    return float(g0 @ mult), counts


def _greedy_value(theta: np.ndarray, n_uav: int, horizon: int, aoi_max: int) -> float:
    """A feasible schedule of R (deliver the U largest theta*A*(A+2)): an upper bound * T."""
    age = np.ones(len(theta))
    total = 0.0
    for _ in range(horizon):
        total += float(theta @ age)
        pick = np.argsort(-(theta * age * (age + 2)), kind="stable")[:n_uav]
        age = np.minimum(age + 1, aoi_max)
        age[pick] = 1
    return total


def _r_ascent(weights: np.ndarray, n_uav: int, horizon: int, aoi_max: int, iters: int
              ) -> tuple[float, int, np.ndarray]:
    """R's subgradient ascent: (best L(lambda) * T, steps, the best lambda [T])."""
    theta, mult = np.unique(weights, return_counts=True)
    seg = _segment_cost(horizon, aoi_max)
    ub = _greedy_value(weights, n_uav, horizon, aoi_max)
    lam = np.zeros(horizon)
    best, best_lam = -math.inf, lam
    beta = 1.0
    done = 0
    for done in range(1, iters + 1):  # noqa: B007 - the count is reported
        inner, counts = _lagrangian(theta, mult, lam, seg, horizon, aoi_max)
        value = inner - n_uav * float(lam[1:].sum())
        if value > best + 1e-12:
            best, best_lam = value, lam
        else:
            beta *= 0.9
        sub = counts.astype(np.float64) - n_uav
        sub[0] = 0.0
        sub = np.where((lam <= 0) & (sub < 0), 0.0, sub)  # projected direction
        norm = float(sub @ sub)
        if norm == 0 or ub - value <= 1e-9 * max(1.0, ub):
            break
        lam = np.maximum(0.0, lam + beta * (ub - value) / norm * sub)
    return best, done, best_lam


def lagrangian_bound(weights: np.ndarray, n_uav: int, horizon: int, aoi_max: int,
                     iters: int = LAGRANGE_ITERS) -> tuple[float, int]:
    """max over the multipliers tried of L(lambda) * T (a valid bound on opt(R) * T).

    A fixed number of steps (no wall-clock cap), so the value is deterministic."""
    best, done, _ = _r_ascent(weights, n_uav, horizon, aoi_max, iters)
    return best, done


# ---------------------------------------------------------------------------------------------
# The fleet relaxation F: battery- and travel-aware


@dataclass(frozen=True, eq=False)
class FleetData:
    """What relaxation F keeps of an instance (cells k = j*n + i, slots t = 1..T). The masks
    of the module docstring are thresholds in t per cell, and reach is an arrival slot per
    cell, so nothing here has a [T, cells] or [cells, devices, T] shape."""

    move_next: np.ndarray  # [C, V] cell after each allowed move (a clipped move stays)
    last_active: np.ndarray  # [C] active_ok[t, c] <=> 1 <= t <= last_active[c]
    last_deliver: np.ndarray  # [C] deliver_ok[t, c] <=> 1 <= t <= last_deliver[c] (<= T-1)
    cover_idx: np.ndarray  # [C, K] devices each cell covers, padded with D (none)
    starts: np.ndarray  # [S] the distinct start cells
    start_count: np.ndarray  # [S] UAVs starting on each
    arrival: np.ndarray  # [S, C] first slot a UAV from starts[s] may stand on c (T+1: never)
    device_ok: np.ndarray  # [D, T] column t (1..T-1): some UAV may deliver d in slot t
    useful: np.ndarray  # cells from which some UAV may deliver a covered device at some slot

    @property
    def t_active(self) -> int:
        """The last slot in which any UAV may be active (the UAV DP stops there)."""
        return int(self.last_active.max(initial=0))

    @property
    def t_deliver(self) -> int:
        """The last slot in which any UAV may deliver."""
        return int(self.last_deliver.max(initial=0))


def _arrival(start: int, move_next: np.ndarray, last_active: np.ndarray, horizon: int
             ) -> np.ndarray:
    """First slot at which an active UAV from `start` may stand on each cell (horizon + 1:
    never). Hovering is a move and active_ok only shrinks with t, so a UAV that reaches c at
    slot a may stand there at every slot a..last_active[c]: reach[t] = {c : arrival[c] <= t <=
    last_active[c]}, and a breadth-first search from the newly reached cells is exact."""
    arr = np.full(move_next.shape[0], horizon + 1, dtype=np.int64)
    if last_active[start] < 1:
        return arr
    arr[start] = 1
    frontier = np.array([start], dtype=np.int64)
    s = 1
    while frontier.size and s < horizon:
        nb = np.unique(move_next[frontier].ravel())
        nb = nb[(arr[nb] > horizon) & (last_active[nb] >= s + 1)]
        arr[nb] = s + 1
        frontier = nb
        s += 1
    return arr


def fleet_data(inst: Instance) -> FleetData:
    """The masks of relaxation F; the module docstring argues each one."""
    tb = inst.tables
    horizon, nc, nd = inst.horizon, inst.n_cells, inst.n_devices
    battery = int(inst.quanta)
    cmin = int(tb.cost.min())  # the cheapest slot of all (moved or not, scheduled or not)
    reserve = np.asarray(tb.reserve, dtype=np.int64)
    # invariant e(t) >= reserve(p(t)) for an active UAV, and e(t) <= B - cmin (t - 1)
    # delivering in t: slot t is paid too, and e(t+1) >= reserve(next) >= c_fly (home - 1)
    after = int(tb.c_fly) * np.maximum(np.asarray(tb.home, dtype=np.int64) - 1, 0)
    if cmin > 0:
        last_active = np.where(battery >= reserve, 1 + (battery - reserve) // cmin, 0)
        last_paid = np.where(battery >= after, (battery - after) // cmin, 0)
    else:
        last_active = np.where(battery >= reserve, horizon, 0)
        last_paid = np.where(battery >= after, horizon, 0)
    last_active = np.minimum(last_active, horizon)
    last_deliver = np.maximum(np.minimum(np.minimum(last_active, last_paid), horizon - 1), 0)
    move_next = np.asarray(tb.move_next[:, : inst.directions])
    start_cells = np.asarray(tb.start_cell, dtype=np.int64)
    starts, start_count = np.unique(start_cells, return_counts=True)
    arrival = np.stack([_arrival(int(s), move_next, last_active, horizon) for s in starts])
    first = arrival.min(axis=0)  # [C]
    cover = np.asarray(tb.cover)
    # device_ok[d, t]: some cover cell c of d has first[c] <= t <= last_deliver[c]
    cc, dd = np.nonzero(cover)
    lo, hi = first[cc], last_deliver[cc]
    keep = lo <= hi
    diff = np.zeros((nd, horizon + 2), dtype=np.int32)
    np.add.at(diff, (dd[keep], lo[keep]), 1)
    np.add.at(diff, (dd[keep], hi[keep] + 1), -1)
    device_ok = np.cumsum(diff, axis=1)[:, :horizon] > 0
    device_ok[:, 0] = False
    counts = cover.sum(axis=1)
    width = max(1, int(counts.max(initial=0)))
    cover_idx = np.full((nc, width), nd, dtype=np.int64)
    order = np.argsort(cc, kind="stable")
    cc, dd = cc[order], dd[order]
    starts_at = np.concatenate([[0], np.cumsum(counts)])[:-1]
    cover_idx[cc, np.arange(len(cc)) - starts_at[cc]] = dd
    useful = np.flatnonzero((first <= last_deliver) & (counts > 0))
    return FleetData(move_next, last_active, last_deliver, cover_idx, starts, start_count,
                     arrival, device_ok, useful)


def _device_subproblem(theta: np.ndarray, lam: np.ndarray, ok: np.ndarray, seg: np.ndarray,
                       horizon: int, aoi_max: int) -> tuple[np.ndarray, np.ndarray]:
    """min over delivery sets S_d (slots with ok) of theta_d F-cost + sum_{t in S} lam[d, t],
    per device, and the 0/1 deliveries [D, T] of one minimiser (`_segment_dp`)."""
    g0, x = _segment_dp(theta, np.where(ok, lam, np.inf), seg, horizon, aoi_max)
    return g0, x.astype(np.float64)


#: Entries of the [cells, covered devices, slots] block of rewards the UAV step gathers at once.
REWARD_CHUNK = 4_000_000


def _uav_subproblem(fd: FleetData, lam: np.ndarray, horizon: int
                    ) -> tuple[float, np.ndarray]:
    """Each UAV's most rewarding path (reward lam[d, t] for one covered device per slot),
    summed, and the deliveries z [D, T] those paths make. UAVs with the same start have the
    same best path; slots after the last one any UAV may deliver in (or stand in) are skipped,
    and the rewards are gathered a block of slots at a time."""
    d = lam.shape[0]
    nc, width = fd.cover_idx.shape
    tm, ta = fd.t_deliver, fd.t_active
    reward = np.zeros((tm + 1, nc))  # reward[t, c]: best lam of a device c covers in slot t
    best_dev = np.full((tm + 1, nc), d, dtype=np.int64)
    useful = fd.useful  # cells from which some UAV may deliver some device
    if tm >= 1 and useful.size:
        idx = fd.cover_idx[useful]
        padded = np.vstack([lam[:, : tm + 1], np.zeros((1, tm + 1))])  # row D: "no device"
        step = max(1, REWARD_CHUNK // max(1, len(useful) * width))
        for t0 in range(1, tm + 1, step):
            t1 = min(tm + 1, t0 + step)
            r = padded[:, t0:t1][idx]  # [useful cells, K, t1 - t0]
            k = r.argmax(axis=1)
            reward[t0:t1, useful] = np.take_along_axis(r, k[:, None, :], axis=1)[:, 0, :].T
            best_dev[t0:t1, useful] = np.take_along_axis(idx, k, axis=1).T
        slots = np.arange(tm + 1)[:, None]
        reward = np.where((slots >= 1) & (slots <= fd.last_deliver[None, :]), reward, 0.0)
    # values[t, c]: best reward from slot t on at c (-inf: not active); stopping (landing) is
    # worth 0, so a path continues only towards a positive value
    values = np.zeros((ta + 2, nc))
    for t in range(ta, 0, -1):
        cont = np.maximum(values[t + 1][fd.move_next].max(axis=1), 0.0)
        rew_t = reward[t] if t <= tm else 0.0
        values[t] = np.where(t <= fd.last_active, rew_t + cont, -np.inf)
    z = np.zeros((d, horizon))
    total = 0.0
    for start, count in zip(fd.starts, fd.start_count, strict=True):
        c = int(start)
        if ta < 1 or not math.isfinite(values[1, c]):
            continue  # never active: delivers nothing
        total += float(count) * float(values[1, c])
        for t in range(1, ta + 1):
            if t <= tm and reward[t, c] > 0:
                z[best_dev[t, c], t] += float(count)
            nxt = values[t + 1][fd.move_next[c]]
            v = int(nxt.argmax())
            if not nxt[v] > 0.0:
                break
            c = int(fd.move_next[c, v])
    return total, z


def _schedule_value(theta: np.ndarray, delivered: np.ndarray, aoi_max: int) -> float:
    """sum_d theta_d sum_{t=1..T} A_d(t) when d is delivered in the slots where
    delivered[d, t] (column 0 unused): A_d(t) = min(t - last delivery before t, A_max)."""
    d, horizon = delivered.shape
    slots = np.arange(horizon)
    marks = np.where(delivered, slots[None, :], 0)
    marks[:, 0] = 0
    last = np.maximum.accumulate(marks, axis=1)  # last[d, t-1]: last delivery before slot t
    ages = np.minimum(slots[None, :] + 1 - last, aoi_max)
    return float(theta @ ages.sum(axis=1))


def fleet_size(inst: Instance) -> int:
    """Entries of F's largest working arrays: multipliers and subgradients [D, T], the
    padded cover lists [C, K] and the UAV step's choices [T, C] (what FLEET_MAX_ENTRIES caps)."""
    tb = inst.tables
    width = int(np.asarray(tb.cover).sum(axis=1).max(initial=0)) if inst.n_devices else 0
    return (4 * inst.n_devices * inst.horizon + inst.n_cells * max(1, width)
            + 2 * (inst.horizon + 1) * inst.n_cells)


def fleet_bound(inst: Instance, time_limit_s: float = 30.0, iters: int = FLEET_STEPS,
                target: float | None = None, start: np.ndarray | None = None,
                ) -> tuple[float, int, bool]:
    """max over the multipliers tried of L_F(mu) (on the sum scale, divide by T for
    weighted_aoi): a valid lower bound on opt(P1) * T for every mu >= 0 (module docstring).

    `start` (relaxation R's multipliers lambda [T]) seeds mu[d, t] = lambda[t]; then
    L_F(mu) >= L_R(lambda) (module docstring), so F is never below R's Lagrangian value.
    Returns (value, steps, stopped_by_time)."""
    t0 = time.perf_counter()
    horizon = inst.horizon
    theta = np.asarray(inst.weights, dtype=np.float64)
    fd = fleet_data(inst)
    seg = _segment_cost(horizon, inst.aoi_max)
    lam = np.zeros((len(theta), horizon))
    if start is not None:
        lam = np.where(fd.device_ok, np.maximum(0.0, np.asarray(start))[None, :horizon], 0.0)
    best, beta, stall, done = -math.inf, 1.0, 0, 0
    est = target
    upper = math.inf
    last = time.perf_counter()
    history: list[float] = []
    for done in range(1, iters + 1):  # noqa: B007 - the count is reported
        dev_val, x = _device_subproblem(theta, lam, fd.device_ok, seg, horizon, inst.aoi_max)
        uav_val, z = _uav_subproblem(fd, lam, horizon)
        value = float(dev_val.sum()) - uav_val
        # The UAV paths are a feasible point of F: what they deliver is an upper bound on
        # max L_F, the Polyak step's target, and a dual value reaching it proves F solved.
        upper = min(upper, _schedule_value(theta, z > 0, inst.aoi_max))
        est = upper if target is None else min(upper, target)
        if best == -math.inf or value > best + 1e-9 * max(1.0, abs(best)):
            best, stall = value, 0
        else:
            stall += 1
            if stall >= 10:
                beta, stall = beta * 0.7, 0
        now = time.perf_counter()
        step_s, last = now - last, now
        if now - t0 + 1.5 * step_s > time_limit_s:  # the next step may end past the budget
            return best, done, True
        history.append(best)
        if best >= upper - 1e-9 * max(1.0, abs(upper)):
            break  # F solved: its value is reached by a feasible point
        if done > STALL_STEPS and best - history[-STALL_STEPS] <= 1e-5 * max(1.0, abs(best)):
            break  # stalled: further steps would change the bound by under 1e-5
        sub = x - z
        sub = np.where((lam <= 0) & (sub < 0), 0.0, sub)
        sub[~fd.device_ok] = 0.0
        norm = float((sub * sub).sum())
        if norm == 0 or beta < 1e-6:
            break
        goal = best * 1.05 + 1.0
        if est is not None and est > best:
            goal = min(goal, est)
        lam = np.maximum(0.0, lam + beta * (goal - value) / norm * sub)
    return best, done, False



# ---------------------------------------------------------------------------------------------
# All bounds of an instance


@dataclass(frozen=True)
class BoundValue:
    """One bound on weighted_aoi, how it was computed, and whether it was cut short."""

    method: str  # "relaxation-R", "fleet-lagrangian" or "pair-dp"
    weighted_aoi: float | None  # None when the method was refused (see note)
    detail: str  # how it was computed, or why it was refused
    seconds: float
    exact: bool = False  # True when the value is the relaxation's optimum itself
    budget_hit: bool = False  # True when it stopped at its time budget (still a valid bound)


@dataclass(frozen=True)
class LowerBound:
    """The best bound on weighted_aoi of an instance, and every bound computed for it."""

    weighted_aoi: float  # the best (largest) valid bound below
    kadota_steady_state: float  # (1/2)((sum sqrt(theta))^2/U + sum theta), for reference
    method: str  # method (and detail) of the best bound
    exact: bool  # True when the best bound is relaxation R's optimum itself
    bounds: tuple[BoundValue, ...] = ()

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["best"] = {"method": self.method, "weighted_aoi": self.weighted_aoi}
        return out


def relaxation_r(inst: Instance) -> BoundValue:
    """Relaxation R's value (exact when it fits, else its Lagrangian); module docstring."""
    return _relaxation_r(inst)[0]


def _relaxation_r(inst: Instance, steps: int = LAGRANGE_ITERS
                  ) -> tuple[BoundValue, np.ndarray | None]:
    """R's bound and, when it came from the Lagrangian, its best multipliers (F starts there)."""
    t0 = time.perf_counter()
    theta = np.asarray(inst.weights, dtype=np.float64)
    u, d, horizon, amax = inst.n_uav, inst.n_devices, inst.horizon, inst.aoi_max
    if d == 0:
        return BoundValue("relaxation-R", 0.0, "no devices", 0.0, exact=True), None
    if u >= d:
        return BoundValue("relaxation-R", float(theta.sum()), "all delivered every slot",
                          time.perf_counter() - t0, exact=True), None
    if _exact_fits(d, u, horizon, amax):
        value = exact_relaxation(theta, u, horizon, amax)
        return BoundValue("relaxation-R", value / horizon, "exact DP over age vectors",
                          time.perf_counter() - t0, exact=True), None
    value, iters, lam = _r_ascent(theta, u, horizon, amax, steps)
    return BoundValue("relaxation-R", value / horizon, f"lagrangian, {iters} subgradient steps",
                      time.perf_counter() - t0), lam


def relaxation_f(inst: Instance, time_limit_s: float = DEFAULT_BUDGET_S,
                 target: float | None = None, start: np.ndarray | None = None,
                 steps: int = FLEET_STEPS) -> BoundValue:
    """Relaxation F's Lagrangian bound within `time_limit_s` and `steps` subgradient steps;
    refused (value None) when its working arrays (`fleet_size`) would exceed
    FLEET_MAX_ENTRIES. `target` (a plan's weighted_aoi) only steers the step sizes, `start`
    (R's multipliers) is where the ascent starts; the value is valid whatever they are."""
    t0 = time.perf_counter()
    if inst.n_devices == 0:
        return BoundValue("fleet-lagrangian", 0.0, "no devices", 0.0, exact=True)
    size = fleet_size(inst)
    if size > FLEET_MAX_ENTRIES:
        return BoundValue("fleet-lagrangian", None,
                          f"refused: its working arrays would hold {size} entries, over the "
                          f"limit FLEET_MAX_ENTRIES = {FLEET_MAX_ENTRIES}", 0.0)
    goal = None if target is None else target * inst.horizon
    remaining = max(0.0, time_limit_s - (time.perf_counter() - t0))
    value, done, cut = fleet_bound(inst, time_limit_s=remaining, iters=steps, target=goal,
                                   start=start)
    seeded = ", from R's multipliers" if start is not None else ""
    detail = (f"stopped at its budget of {time_limit_s:.3g} s after {done} subgradient steps"
              f"{seeded}" if cut else f"{done} subgradient steps{seeded}")
    return BoundValue("fleet-lagrangian", max(0.0, value / inst.horizon), detail,
                      time.perf_counter() - t0, budget_hit=cut)


def lower_bound(inst: Instance, time_limit_s: float = DEFAULT_BUDGET_S,
                target: float | None = None, steps: int | None = None,
                pair_s: float | None = None) -> LowerBound:
    """Every bound of the module docstring and the best of them (all are valid). The fleet
    bound starts from R's multipliers when R used its Lagrangian, so it is never below it.
    `steps` caps the subgradient steps of both Lagrangians (default LAGRANGE_ITERS for R and
    FLEET_STEPS for F): a cheaper, weaker, equally valid bound (the harness's check uses it).
    With one UAV the pair bound (`aoibench.problem.pairbound`, its own docstring argues it)
    runs too, on a clock of its own: `pair_s` seconds (default `time_limit_s`; 0: not run)."""
    theta = np.asarray(inst.weights, dtype=np.float64)
    kadota = kadota_bound(theta, inst.n_uav) if inst.n_devices else 0.0
    t0 = time.perf_counter()
    r, lam = _relaxation_r(inst, LAGRANGE_ITERS if steps is None else min(steps,
                                                                          LAGRANGE_ITERS))
    f = relaxation_f(inst, max(0.5, time_limit_s - (time.perf_counter() - t0)), target,
                     start=lam, steps=FLEET_STEPS if steps is None else steps)
    bounds: tuple[BoundValue, ...] = (r, f)
    pair_s = time_limit_s if pair_s is None else pair_s
    if inst.n_uav == 1 and pair_s > 0:
        from aoibench.problem.pairbound import pair_bound

        bounds = (*bounds, pair_bound(inst, pair_s))
    best = max((b for b in bounds if b.weighted_aoi is not None),
               key=lambda b: b.weighted_aoi)
    return LowerBound(float(best.weighted_aoi), kadota, f"{best.method} ({best.detail})",
                      best.exact and best.method == "relaxation-R", bounds)



# ---------------------------------------------------------------------------------------------
# The fleet bound of many small instances at once

#: Most working-array entries (`fleet_size`, summed) of the instances `fleet_bounds` steps
#: together (larger instances are not dominated by numpy's per-call overhead: each runs alone).
BATCH_MAX_ENTRIES = 400_000


def fleet_bounds(insts: list[Instance], time_limit_s: float | list[float] = 30.0,
                 iters: int = FLEET_STEPS) -> list[tuple[float, int, bool]]:
    """`fleet_bound(inst, time_limit_s, iters)` (no target, no start) of every instance, the
    ascents stepped together. A small instance spends most of a step on numpy's per-call
    overhead, so the device DPs of instances of one horizon and A_max run as one stacked
    `_segment_dp` (its rows are independent) and their UAV DPs on one graph of all their
    cells; each instance's steps are the same floating-point operations as alone, so its value
    and step count are `fleet_bound`'s (tests/test_bounds.py checks equality). Only the clock
    is shared: an instance is cut when the batch's time would pass its limit."""
    t0 = time.perf_counter()
    limits = ([float(time_limit_s)] * len(insts) if isinstance(time_limit_s, (int, float))
              else [float(x) for x in time_limit_s])
    out: list[tuple[float, int, bool]] = [(-math.inf, 0, False)] * len(insts)
    groups: dict[tuple[int, int], list[int]] = {}
    for i, inst in enumerate(insts):
        groups.setdefault((inst.horizon, inst.aoi_max), []).append(i)
    for idx in groups.values():
        res = _fleet_batch([insts[i] for i in idx], [limits[i] for i in idx], iters, t0)
        for i, r in zip(idx, res, strict=True):
            out[i] = r
    return out


class _Stack:
    """The instances of a batch as one problem: device rows `rows[j]:rows[j+1]` and cells
    `cells[j]:cells[j+1]` belong to member j. Extra move columns repeat move 0 (argmax keeps
    the first maximum, so a duplicate never changes a chosen move) and extra cover columns
    name the zero row (as an instance's own padding does)."""

    def __init__(self, insts: list[Instance], fds: list[FleetData]) -> None:
        self.n = len(insts)
        self.rows = np.concatenate([[0], np.cumsum([i.n_devices for i in insts])]).astype(int)
        cells = np.concatenate([[0], np.cumsum([i.n_cells for i in insts])]).astype(int)
        d, nc = int(self.rows[-1]), int(cells[-1])
        self.theta = np.concatenate([np.asarray(i.weights, dtype=np.float64) for i in insts])
        self.thetas = [self.theta[self.rows[j]:self.rows[j + 1]] for j in range(self.n)]
        self.ok = np.concatenate([fd.device_ok for fd in fds])
        vmax = max(fd.move_next.shape[1] for fd in fds)
        kmax = max(fd.cover_idx.shape[1] for fd in fds)
        self.move_next = np.empty((nc, vmax), dtype=np.int64)
        self.cover_idx = np.full((nc, kmax), d, dtype=np.int64)
        useful, starts, counts, self.owner = [], [], [], []
        for j, fd in enumerate(fds):
            a, b = int(cells[j]), int(cells[j + 1])
            mv = fd.move_next + a
            self.move_next[a:b, : mv.shape[1]] = mv
            self.move_next[a:b, mv.shape[1]:] = mv[:, :1]
            ci = fd.cover_idx
            self.cover_idx[a:b, : ci.shape[1]] = np.where(ci >= insts[j].n_devices, d,
                                                          ci + self.rows[j])
            useful.append(fd.useful + a)
            starts.extend(int(s) + a for s in fd.starts)
            counts.extend(float(c) for c in fd.start_count)
            self.owner.extend([j] * len(fd.starts))
        self.move_t = np.ascontiguousarray(self.move_next.T)  # [V, C]
        self.useful = np.concatenate(useful)
        self.starts = np.array(starts, dtype=np.int64)
        self.counts = np.array(counts)
        self.tm = max(fd.t_deliver for fd in fds)
        self.ta = max(fd.t_active for fd in fds)
        slots = np.arange(self.ta + 2)[:, None]
        last_active = np.concatenate([fd.last_active for fd in fds])
        last_deliver = np.concatenate([fd.last_deliver for fd in fds])
        self.deliver = (slots >= 1) & (slots <= last_deliver[None, :])  # [ta + 2, C]
        # where(active, x, -inf) as an addition: -inf + a finite continuation is -inf
        self.penalty = np.where(slots <= last_active[None, :], 0.0, -np.inf)

    def uav(self, lam: np.ndarray, horizon: int) -> tuple[list[float], np.ndarray]:
        """`_uav_subproblem` of every member: its path sums (in its starts' order) and the
        deliveries z [rows, T]. Past a member's own last active slot its cells are -inf where
        alone the DP starts from 0: the continuation max(., 0) is 0 either way, and a path
        stops there either way."""
        d = lam.shape[0]
        nc = self.cover_idx.shape[0]
        ta, tm = self.ta, self.tm
        reward = np.zeros((ta + 2, nc))
        best_dev = np.full((ta + 2, nc), d, dtype=np.int64)
        useful = self.useful
        if tm >= 1 and useful.size:
            idx = self.cover_idx[useful]
            padded = np.vstack([lam[:, : tm + 1], np.zeros((1, tm + 1))])
            r = padded[:, 1: tm + 1][idx]  # [useful cells, K, tm]
            k = r.argmax(axis=1)
            reward[1: tm + 1, useful] = np.take_along_axis(r, k[:, None, :], axis=1)[:, 0, :].T
            best_dev[1: tm + 1, useful] = np.take_along_axis(idx, k, axis=1).T
            reward = np.where(self.deliver, reward, 0.0)
        rp = reward + self.penalty
        values = np.zeros((ta + 2, nc))
        mv, mvt = self.move_next, self.move_t
        for t in range(ta, 0, -1):  # max over moves down the rows: exact, and vectorised
            values[t] = rp[t] + np.maximum(values[t + 1][mvt].max(axis=0), 0.0)
        z = np.zeros((d, horizon))
        totals = [0.0] * self.n
        if ta < 1:
            return totals, z
        v1 = values[1, self.starts]
        for j, i in enumerate(self.owner):  # in each member's starts' order, as alone
            if math.isfinite(v1[j]):
                totals[i] += float(self.counts[j]) * float(v1[j])
        c = self.starts.copy()
        alive = np.isfinite(v1)
        path_t, path_c, path_n = [], [], []
        ar = np.arange(len(c))
        for t in range(1, ta + 1):
            got = alive & (reward[t, c] > 0)
            path_t.append(np.full(int(got.sum()), t))
            path_c.append(c[got])
            path_n.append(self.counts[got])
            nxt = values[t + 1][mv[c]]  # [starts, V]: the first maximum, as alone
            v = nxt.argmax(axis=1)
            alive &= nxt[ar, v] > 0.0
            if not alive.any():
                break
            c = np.where(alive, mv[c, v], c)
        tt, cc = np.concatenate(path_t), np.concatenate(path_c)
        np.add.at(z, (best_dev[tt, cc], tt), np.concatenate(path_n))
        return totals, z


def _fleet_batch(insts: list[Instance], limits: list[float], iters: int, t0: float
                 ) -> list[tuple[float, int, bool]]:
    """`fleet_bounds` of instances sharing a horizon and A_max (clock started at `t0`); the
    stack is rebuilt on the instances still stepping once a third of it has stopped."""
    n = len(insts)
    horizon, amax = insts[0].horizon, insts[0].aoi_max
    fds = [fleet_data(inst) for inst in insts]
    seg = _segment_cost(horizon, amax)
    lams = [np.zeros((inst.n_devices, horizon)) for inst in insts]
    best = [-math.inf] * n
    beta, stall, done = [1.0] * n, [0] * n, [0] * n
    upper = [math.inf] * n
    history: list[list[float]] = [[] for _ in range(n)]
    result: list[tuple[float, int, bool] | None] = [None] * n
    live = list(range(n))
    members: list[int] = []
    stack: _Stack | None = None
    lam = np.zeros((0, horizon))
    slots_h = np.arange(horizon)
    last = time.perf_counter()
    for step in range(1, iters + 1):
        if stack is None or 3 * len(live) <= 2 * len(members):
            if stack is not None:  # keep the multipliers of the members still stepping
                for j, i in enumerate(members):
                    lams[i] = lam[stack.rows[j]:stack.rows[j + 1]]
            members = list(live)
            stack = _Stack([insts[i] for i in members], [fds[i] for i in members])
            lam = np.concatenate([lams[i] for i in members])
        g0, x = _segment_dp(stack.theta, np.where(stack.ok, lam, np.inf), seg, horizon, amax)
        totals, z = stack.uav(lam, horizon)
        # _schedule_value of each member's deliveries (integer ages: exact when stacked)
        marks = np.where(z > 0, slots_h[None, :], 0)
        marks[:, 0] = 0
        ages = np.minimum(slots_h[None, :] + 1 - np.maximum.accumulate(marks, axis=1), amax)
        agesum = ages.sum(axis=1)
        sub_all = x.astype(np.float64) - z
        sub_all = np.where((lam <= 0) & (sub_all < 0), 0.0, sub_all)
        sub_all[~stack.ok] = 0.0
        now = time.perf_counter()
        step_s, last = now - last, now
        still = []
        for j, i in enumerate(members):
            if result[i] is not None:
                continue
            a, b = int(stack.rows[j]), int(stack.rows[j + 1])
            done[i] = step
            value = float(g0[a:b].sum()) - totals[j]
            upper[i] = min(upper[i], float(stack.thetas[j] @ agesum[a:b]))
            bi = best[i]
            if bi == -math.inf or value > bi + 1e-9 * max(1.0, abs(bi)):
                best[i], stall[i] = value, 0
            else:
                stall[i] += 1
                if stall[i] >= 10:
                    beta[i], stall[i] = beta[i] * 0.7, 0
            bi = best[i]
            if now - t0 + 1.5 * step_s > limits[i]:  # the next step may end past the budget
                result[i] = (bi, step, True)
                continue
            history[i].append(bi)
            if bi >= upper[i] - 1e-9 * max(1.0, abs(upper[i])):
                result[i] = (bi, step, False)
                continue
            if step > STALL_STEPS and bi - history[i][-STALL_STEPS] <= 1e-5 * max(1.0, abs(bi)):
                result[i] = (bi, step, False)
                continue
            sub = sub_all[a:b]
            norm = float((sub * sub).sum())
            if norm == 0 or beta[i] < 1e-6:
                result[i] = (bi, step, False)
                continue
            goal = bi * 1.05 + 1.0
            if upper[i] > bi:
                goal = min(goal, upper[i])
            lam[a:b] = np.maximum(0.0, lam[a:b] + beta[i] * (goal - value) / norm * sub)
            still.append(i)
        live = still
        if not live:
            break
    return [r if r is not None else (best[i], done[i], False) for i, r in enumerate(result)]


def relaxation_r_values(insts: list[Instance]) -> list[float]:
    """`relaxation_r(inst).weighted_aoi` of every instance; those that use R's Lagrangian
    (each a few hundred tiny DPs) step together, one stacked `_segment_dp` per step for the
    instances of one horizon and A_max, with every other operation as alone (same values)."""
    out: list[float] = [0.0] * len(insts)
    groups: dict[tuple[int, int], list[int]] = {}
    for i, inst in enumerate(insts):
        u, d, horizon, amax = inst.n_uav, inst.n_devices, inst.horizon, inst.aoi_max
        if d == 0 or u >= d or _exact_fits(d, u, horizon, amax):
            out[i] = float(relaxation_r(inst).weighted_aoi or 0.0)
        else:
            groups.setdefault((horizon, amax), []).append(i)
    for (horizon, amax), idx in groups.items():
        found = _r_ascents([(np.asarray(insts[i].weights, dtype=np.float64), insts[i].n_uav)
                            for i in idx], horizon, amax, LAGRANGE_ITERS)
        for i, value in zip(idx, found, strict=True):
            out[i] = float(value / horizon)
    return out


def _r_ascents(problems: list[tuple[np.ndarray, int]], horizon: int, aoi_max: int, iters: int
               ) -> list[float]:
    """`_r_ascent(weights, n_uav, horizon, aoi_max, iters)[0]` of every (weights, n_uav)."""
    seg = _segment_cost(horizon, aoi_max)
    uniq = [np.unique(w, return_counts=True) for w, _ in problems]
    rows = np.concatenate([[0], np.cumsum([len(t) for t, _ in uniq])]).astype(int)
    theta = np.concatenate([t for t, _ in uniq])
    owner = np.repeat(np.arange(len(problems)), np.diff(rows))
    ubs = [_greedy_value(w, u, horizon, aoi_max) for w, u in problems]
    lams = [np.zeros(horizon) for _ in problems]
    best = [-math.inf] * len(problems)
    beta = [1.0] * len(problems)
    live = list(range(len(problems)))
    for _ in range(iters):
        g0, x = _segment_dp(theta, np.stack(lams)[owner], seg, horizon, aoi_max)
        still = []
        for i in live:
            a, b = rows[i], rows[i + 1]
            mult, n_uav, lam, ub = uniq[i][1], problems[i][1], lams[i], ubs[i]
            counts = mult.astype(np.int64) @ x[a:b].astype(np.int64)
            value = float(g0[a:b] @ mult) - n_uav * float(lam[1:].sum())
            if value > best[i] + 1e-12:
                best[i] = value
            else:
                beta[i] *= 0.9
            sub = counts.astype(np.float64) - n_uav
            sub[0] = 0.0
            sub = np.where((lam <= 0) & (sub < 0), 0.0, sub)
            norm = float(sub @ sub)
            if norm == 0 or ub - value <= 1e-9 * max(1.0, ub):
                continue
            lams[i] = np.maximum(0.0, lam + beta[i] * (ub - value) / norm * sub)
            still.append(i)
        live = still
        if not live:
            break
    return best
