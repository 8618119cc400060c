"""Lower bounds on the weighted AoI of P1 (`aoibench bound INSTANCE`).

Two relaxations; `lower_bound` computes both and reports the larger (every value is valid).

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
R's segment DP with slot-dependent costs; the UAV part is a longest path over (slot, cell), exact
by backward DP. Projected subgradient steps raise mu (Polyak steps towards a target: a plan's
score when the caller gives one, else 5% above the best value so far; the step factor shrinks
after 10 steps without progress); the best L_F seen is returned, so a run cut by its time budget
still returns a valid bound (the JSON says it was cut). It stops at its budget, when the best
value rose by under 1e-5 over STALL_STEPS steps, or after `iters` steps. The reward table is
T x cells x D floats: larger instances than FLEET_MAX_ENTRIES are refused (the JSON names the
method and the limit) and relaxation R's value is the best. Validity is tested against dp's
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
FLEET_MAX_ENTRIES = 60_000_000  # T * cells * devices: the reward table F's UAV step builds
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
    base = min(horizon, aoi_max)
    # Far over by logarithms first: base ** d overflows a float on 500 devices (600 ** 500).
    if base > 1 and d * math.log(base) > math.log(EXACT_STATES) + 1.0:
        return False
    states = float(base) ** d
    return states <= EXACT_STATES and math.comb(d, min(n_uav, d)) <= EXACT_COMBOS


def _lagrangian(theta: np.ndarray, mult: np.ndarray, lam: np.ndarray, seg: np.ndarray,
                horizon: int) -> tuple[float, np.ndarray]:
    """L(lambda) * T and the number of deliveries per slot in the minimisers.

    `theta` holds the distinct weights, `mult` how many devices share each (they have the same
    inner problem). lam[t] for t = 0..T-1 (lam[0] unused: slot 0 is the virtual start; a
    delivery in slot T changes no counted age and is never made). g[d, s] = least cost after a
    delivery at s.
    """
    d = len(theta)
    tf = theta[:, None] * seg[None, :]  # [D, T+1]: theta_d F(L)
    g = np.empty((d, horizon))
    nxt = np.full((d, horizon), horizon, dtype=np.int64)
    for s in range(horizon - 1, -1, -1):
        stop = tf[:, horizon - s]  # no more deliveries: ages up to slot T
        if s + 1 <= horizon - 1:
            cand = tf[:, 1 : horizon - s] + lam[None, s + 1 : horizon] + g[:, s + 1 : horizon]
            j = cand.argmin(axis=1)
            best = cand[np.arange(d), j]
            take = best < stop
            g[:, s] = np.where(take, best, stop)
            nxt[:, s] = np.where(take, s + 1 + j, horizon)
        else:
            g[:, s] = stop
    counts = np.zeros(horizon + 1, dtype=np.int64)
    cur = np.zeros(d, dtype=np.int64)
    alive = np.ones(d, dtype=bool)
    while alive.any():
        cur = np.where(alive, nxt[np.arange(d), np.minimum(cur, horizon - 1)], cur)
        alive &= cur < horizon
        np.add.at(counts, cur[alive], mult[alive])
    return float(g[:, 0] @ mult), counts[:horizon]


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


def lagrangian_bound(weights: np.ndarray, n_uav: int, horizon: int, aoi_max: int,
                     iters: int = LAGRANGE_ITERS) -> tuple[float, int]:
    """max over the multipliers tried of L(lambda) * T (a valid bound on opt(R) * T).

    A fixed number of steps (no wall-clock cap), so the value is deterministic."""
    theta, mult = np.unique(weights, return_counts=True)
    seg = _segment_cost(horizon, aoi_max)
    ub = _greedy_value(weights, n_uav, horizon, aoi_max)
    lam = np.zeros(horizon)
    best = -math.inf
    beta = 1.0
    done = 0
    for done in range(1, iters + 1):  # noqa: B007 - the count is reported
        inner, counts = _lagrangian(theta, mult, lam, seg, horizon)
        value = inner - n_uav * float(lam[1:].sum())
        if value > best + 1e-12:
            best = value
        else:
            beta *= 0.9
        sub = counts.astype(np.float64) - n_uav
        sub[0] = 0.0
        sub = np.where((lam <= 0) & (sub < 0), 0.0, sub)  # projected direction
        norm = float(sub @ sub)
        if norm == 0 or ub - value <= 1e-9 * max(1.0, ub):
            break
        lam = np.maximum(0.0, lam + beta * (ub - value) / norm * sub)
    return best, done


# ---------------------------------------------------------------------------------------------
# The fleet relaxation F: battery- and travel-aware


@dataclass(frozen=True, eq=False)
class FleetData:
    """What relaxation F keeps of an instance (cells k = j*n + i, slots t = 1..T)."""

    move_next: np.ndarray  # [C, V] cell after each allowed move (a clipped move stays)
    active_ok: np.ndarray  # [T+1, C] row t: an active UAV may stand on c at the start of t
    deliver_ok: np.ndarray  # [T+1, C] row t: a UAV on c at the start of t may deliver in t
    cover: np.ndarray  # [C, D]
    cover_idx: np.ndarray  # [C, K] devices each cell covers, padded with D (none)
    reach: np.ndarray  # [U, T+1, C] row t: c is within t-1 moves of u's start
    device_ok: np.ndarray  # [D, T] column t (1..T-1): some UAV may deliver d in slot t
    start: np.ndarray  # [U]


def fleet_data(inst: Instance) -> FleetData:
    """The masks of relaxation F; the module docstring argues each one."""
    tb = inst.tables
    horizon, nc = inst.horizon, inst.n_cells
    battery = int(inst.quanta)
    cmin = int(tb.cost.min())  # the cheapest slot of all (moved or not, scheduled or not)
    t = np.arange(horizon + 1)[:, None]  # row 0 unused
    # invariant e(t) >= reserve(p(t)) for an active UAV, and e(t) <= B - cmin (t - 1)
    active_ok = (battery - cmin * (t - 1) >= tb.reserve[None, :]) & (t >= 1)
    # delivering in t: slot t is paid too, and e(t+1) >= reserve(next) >= c_fly (home - 1)
    after = tb.c_fly * np.maximum(tb.home - 1, 0)
    deliver_ok = active_ok & (battery - cmin * t >= after[None, :]) & (t <= horizon - 1)
    move_next = np.asarray(tb.move_next[:, : inst.directions])
    reach = np.zeros((inst.n_uav, horizon + 1, nc), dtype=bool)
    for u in range(inst.n_uav):
        layer = np.zeros(nc, dtype=bool)
        layer[int(tb.start_cell[u])] = True
        for s in range(1, horizon + 1):
            reach[u, s] = layer & active_ok[s]
            nxt = np.zeros(nc, dtype=bool)
            nxt[move_next[reach[u, s]].ravel()] = True
            layer = nxt
    can = (reach & deliver_ok[None]).any(axis=0)  # [T+1, C]
    device_ok = (can[:, :, None] & tb.cover[None, :, :]).any(axis=1).T[:, :horizon]  # [D, T]
    device_ok[:, 0] = False
    cover = np.asarray(tb.cover)
    width = max(1, int(cover.sum(axis=1).max()))
    cover_idx = np.full((nc, width), cover.shape[1], dtype=np.int64)
    for c in range(nc):
        devs = np.flatnonzero(cover[c])
        cover_idx[c, : len(devs)] = devs
    return FleetData(move_next, active_ok, deliver_ok, cover, cover_idx, reach, device_ok,
                     np.asarray(tb.start_cell))


def _device_subproblem(theta: np.ndarray, lam: np.ndarray, ok: np.ndarray, seg: np.ndarray,
                       horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """min over delivery sets S_d (slots with ok) of theta_d F-cost + sum_{t in S} lam[d, t],
    per device, and the 0/1 deliveries [D, T] of one minimiser."""
    d = len(theta)
    cost = np.where(ok, lam, np.inf)  # [D, T]
    tf = theta[:, None] * seg[None, :]  # [D, T+1]
    g = np.empty((d, horizon))
    nxt = np.full((d, horizon), horizon, dtype=np.int64)
    rows = np.arange(d)
    for s in range(horizon - 1, -1, -1):
        stop = tf[:, horizon - s]
        if s + 1 <= horizon - 1:
            cand = tf[:, 1: horizon - s] + cost[:, s + 1: horizon] + g[:, s + 1: horizon]
            j = cand.argmin(axis=1)
            best = cand[rows, j]
            take = best < stop
            g[:, s] = np.where(take, best, stop)
            nxt[:, s] = np.where(take, s + 1 + j, horizon)
        else:
            g[:, s] = stop
    x = np.zeros((d, horizon))
    cur = np.zeros(d, dtype=np.int64)
    alive = np.ones(d, dtype=bool)
    while alive.any():
        cur = np.where(alive, nxt[rows, np.minimum(cur, horizon - 1)], cur)
        alive &= cur < horizon
        x[rows[alive], cur[alive]] = 1.0
    return g[:, 0], x


def _uav_subproblem(fd: FleetData, lam: np.ndarray, horizon: int
                    ) -> tuple[float, np.ndarray]:
    """Each UAV's most rewarding path (reward lam[d, t] for one covered device per slot),
    summed, and the deliveries z [D, T] those paths make."""
    d = lam.shape[0]
    padded = np.vstack([lam, np.zeros((1, horizon))])  # row D: "no device", reward 0
    r = padded[fd.cover_idx]  # [C, K, T]: lam of the devices each cell covers
    k = r.argmax(axis=1)  # [C, T]
    reward = np.take_along_axis(r, k[:, None, :], axis=1)[:, 0, :].T  # [T, C]
    best_dev = np.take_along_axis(fd.cover_idx, k, axis=1).T  # [T, C] (D: none)
    reward = np.where(fd.deliver_ok[:horizon], reward, 0.0)  # row 0 is all False anyway
    nc = fd.move_next.shape[0]
    w = np.zeros((horizon + 2, nc))  # w[t, c]: best reward from slot t on, at c
    choice = np.zeros((horizon + 1, nc), dtype=np.int64)
    for t in range(horizon, 0, -1):
        nxt = w[t + 1][fd.move_next]  # [C, V]
        v = nxt.argmax(axis=1)
        cont = np.maximum(nxt[np.arange(nc), v], 0.0)  # stopping (landing) is worth 0
        choice[t] = np.where(nxt[np.arange(nc), v] > 0.0, v, -1)
        rew_t = reward[t] if t < horizon else np.zeros(nc)
        w[t] = np.where(fd.active_ok[t], rew_t + cont, -np.inf)
    z = np.zeros((d, horizon))
    total = 0.0
    for u in range(len(fd.start)):
        c = int(fd.start[u])
        total += float(w[1, c])
        for t in range(1, horizon):
            if reward[t, c] > 0:
                z[best_dev[t, c], t] += 1.0
            v = choice[t, c]
            if v < 0:
                break
            c = int(fd.move_next[c, v])
    return total, z


def fleet_bound(inst: Instance, time_limit_s: float = 30.0, iters: int = 3000,
                target: float | None = None) -> tuple[float, int, bool]:
    """max over the multipliers tried of L_F(mu) (on the sum scale, divide by T for
    weighted_aoi): a valid lower bound on opt(P1) * T for every mu >= 0 (module docstring).

    Returns (value, steps, stopped_by_time)."""
    horizon = inst.horizon
    theta = np.asarray(inst.weights, dtype=np.float64)
    fd = fleet_data(inst)
    seg = _segment_cost(horizon, inst.aoi_max)
    lam = np.zeros((len(theta), horizon))
    best, beta, stall, done = -math.inf, 1.0, 0, 0
    t0 = time.perf_counter()
    est = target
    history: list[float] = []
    for done in range(1, iters + 1):  # noqa: B007 - the count is reported
        dev_val, x = _device_subproblem(theta, lam, fd.device_ok, seg, horizon)
        uav_val, z = _uav_subproblem(fd, lam, horizon)
        value = float(dev_val.sum()) - uav_val
        if best == -math.inf or value > best + 1e-9 * max(1.0, abs(best)):
            best, stall = value, 0
        else:
            stall += 1
            if stall >= 10:
                beta, stall = beta * 0.7, 0
        if time.perf_counter() - t0 > time_limit_s:
            return best, done, True
        history.append(best)
        if done > STALL_STEPS and best - history[-STALL_STEPS] <= 1e-5 * max(1.0, abs(best)):
            break  # stalled: further steps would change the bound by under 1e-5
        sub = x - z
        sub = np.where((lam <= 0) & (sub < 0), 0.0, sub)
        sub[~fd.device_ok] = 0.0
        norm = float((sub * sub).sum())
        if norm == 0 or beta < 1e-6:
            break
        goal = est if est is not None and est > best else best * 1.05 + 1.0
        lam = np.maximum(0.0, lam + beta * (goal - value) / norm * sub)
    return best, done, False


# ---------------------------------------------------------------------------------------------
# All bounds of an instance


@dataclass(frozen=True)
class BoundValue:
    """One bound on weighted_aoi, how it was computed, and whether it was cut short."""

    method: str  # "relaxation-R" or "fleet-lagrangian"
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
    t0 = time.perf_counter()
    theta = np.asarray(inst.weights, dtype=np.float64)
    u, d, horizon, amax = inst.n_uav, inst.n_devices, inst.horizon, inst.aoi_max
    if d == 0:
        return BoundValue("relaxation-R", 0.0, "no devices", 0.0, exact=True)
    if u >= d:
        return BoundValue("relaxation-R", float(theta.sum()), "all delivered every slot",
                          time.perf_counter() - t0, exact=True)
    if _exact_fits(d, u, horizon, amax):
        value = exact_relaxation(theta, u, horizon, amax)
        return BoundValue("relaxation-R", value / horizon, "exact DP over age vectors",
                          time.perf_counter() - t0, exact=True)
    value, iters = lagrangian_bound(theta, u, horizon, amax)
    return BoundValue("relaxation-R", value / horizon, f"lagrangian, {iters} subgradient steps",
                      time.perf_counter() - t0)


def relaxation_f(inst: Instance, time_limit_s: float = DEFAULT_BUDGET_S,
                 target: float | None = None) -> BoundValue:
    """Relaxation F's Lagrangian bound within `time_limit_s`; refused (value None) when its
    reward table would exceed FLEET_MAX_ENTRIES. `target` (a plan's weighted_aoi) only steers
    the step sizes; the value is valid whatever it is."""
    t0 = time.perf_counter()
    if inst.n_devices == 0:
        return BoundValue("fleet-lagrangian", 0.0, "no devices", 0.0, exact=True)
    size = inst.horizon * inst.n_cells * inst.n_devices
    if size > FLEET_MAX_ENTRIES:
        return BoundValue("fleet-lagrangian", None,
                          f"refused: T*cells*devices = {size} is over the limit "
                          f"FLEET_MAX_ENTRIES = {FLEET_MAX_ENTRIES}", 0.0)
    goal = None if target is None else target * inst.horizon
    value, steps, cut = fleet_bound(inst, time_limit_s=time_limit_s, target=goal)
    detail = (f"stopped at its budget of {time_limit_s:g} s after {steps} subgradient steps"
              if cut else f"{steps} subgradient steps")
    return BoundValue("fleet-lagrangian", max(0.0, value / inst.horizon), detail,
                      time.perf_counter() - t0, budget_hit=cut)


def lower_bound(inst: Instance, time_limit_s: float = DEFAULT_BUDGET_S,
                target: float | None = None) -> LowerBound:
    """Every bound of the module docstring and the best of them (all are valid)."""
    theta = np.asarray(inst.weights, dtype=np.float64)
    kadota = kadota_bound(theta, inst.n_uav) if inst.n_devices else 0.0
    t0 = time.perf_counter()
    r = relaxation_r(inst)
    f = relaxation_f(inst, max(0.5, time_limit_s - (time.perf_counter() - t0)), target)
    bounds = (r, f)
    best = max((b for b in bounds if b.weighted_aoi is not None),
               key=lambda b: b.weighted_aoi)
    return LowerBound(float(best.weighted_aoi), kadota, f"{best.method} ({best.detail})",
                      best.exact and best.method == "relaxation-R", bounds)
