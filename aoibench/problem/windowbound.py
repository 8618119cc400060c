"""The window bound (method "fleet-window"): relaxation F with cuts that keep the travel.

Why. F's Lagrangian dual (`aoibench.problem.bounds`) is an LP over convex combinations of whole
UAV paths: it lets one UAV be "half over device a, half over device b" and deliver both every
other slot with no travel, so where cover sets are small and far apart (R <= 250 m, few UAVs)
the best plans stay 1.5-3x above it. The pair bound fixes that for one UAV and two devices at
a time; these cuts fix it for any fleet, inside F's own Lagrangian.

The cuts. Let delta(a, b) be the fewest moves between a cell covering a and a cell covering b
(`geometry.cover_distance`; the grid's move set, a clipped move stays, so no walk is shorter).
A UAV that delivers a in slot t and b != a in slot t' > t stood on a cover cell of a at t and
of b at t', one move per slot in between, so t' - t >= max(1, delta(a, b)) (one delivery per
slot). For a set Q of devices and a window W of w consecutive slots, let m(Q, w) be an upper
bound on how many distinct devices of Q one UAV delivers within W. Ordering them by their first
delivery in W, consecutive ones are >= max(1, nn_Q(d)) slots apart (nn_Q(d): delta to the
nearest other device of Q), so k of them need the k - 1 smallest of those values to sum to at
most w - 1; m(Q, w) is the largest such k (at most w and |Q|). With y_{d,W} = 1 when d is
delivered at least once in W, every plan of P1 satisfies

    sum_{d in Q} y_{d,W} <= U m(Q, w)                                         (cut (Q, W))

(each device delivered in W was delivered by one of the U UAVs, each of which delivers at most
m(Q, w) distinct devices of Q there). A clique of the graph "delta >= w" has m = 1. The
relaxation "F plus every cut" is still satisfied by the image of every plan of P1 (F's
argument, `aoibench.problem.bounds`, plus the above), so its optimum is <= T opt(P1).

Its Lagrangian. Multipliers mu_{d,t} >= 0 on F's linking rows and nu_{Q,W} >= 0 on the cuts:

    L(mu, nu) = sum_d min_{S_d} [theta_d cost(S_d) + sum_{t in S_d} mu_{d,t}
                                 + sum_{(Q,W): d in Q} nu_{Q,W} y_{d,W}(S_d)]
                - sum_u max_{path of u} sum_t max_{d covered} mu_{d,t} - U sum m(Q, w) nu_{Q,W}

is <= opt(F + cuts) <= T opt(P1) for every mu, nu >= 0 (weak duality: each relaxed row has
penalty <= 0 at a feasible point). With nu = 0 it is F's L_F(mu). The device problem stays a
shortest path over delivery slots: y_{d,W} = 1 - [W lies inside a gap between consecutive
deliveries (or before the first, after the last)], so the window terms add to each segment
(s, s') the credit - sum of nu over the windows inside slots s+1..s'-1, and the DP runs over
all segment lengths (O(D T^2) per step, `_window_dp`) instead of F's O(D T A_max). The UAV part
is F's longest path, unchanged.

The ascent starts where F's stops: relaxation R, then F's subgradient ascent (the arithmetic
of `bounds.fleet_bound`) for a share of the budget, then joint projected subgradient steps on
(mu, nu) from F's best mu and nu = 0, whose first value is F's best. So the window bound is
never below the fleet bound of the same F budget (tests/test_windowbound.py checks it), and a
run cut by its clock returns the best L seen, valid whatever the steps did.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from aoibench.problem.bounds import (
    FLEET_MAX_ENTRIES,
    FLEET_STEPS,
    STALL_STEPS,
    BoundValue,
    FleetData,
    _device_subproblem,
    _relaxation_r,
    _schedule_value,
    _segment_cost,
    _uav_subproblem,
    fleet_data,
    fleet_size,
)
from aoibench.problem.geometry import cover_distance
from aoibench.problem.instance import Instance

#: Longest window a cut spans (slots).
WINDOW_MAX = 40
#: Most entries of the device DP's [D, T+1, T+1] credit table; above it the bound is refused.
CREDIT_MAX_ENTRIES = 30_000_000
#: Share of the budget the fleet ascent gets before the cuts join.
FLEET_SHARE = 1 / 3
WINDOW_STEPS = 20_000  # the joint ascent's cap on subgradient steps
#: The joint ascent's step rule: shrink the step by 0.85 after 40 steps without progress, stop
#: when the best value rose by under 1e-5 over 300 steps (F's: 10, 0.7, STALL_STEPS).
JOINT_STEP_RULE = (40, 0.85, 300)


@dataclass(frozen=True)
class Cuts:
    """The cut family of an instance: cut k is sum_{d in Q_k} y_{d,W} <= U m_k for every
    window W of w_k slots within 1..T-1."""

    width: np.ndarray  # [K] w_k
    cap: np.ndarray  # [K] m_k (distinct devices of Q_k one UAV delivers within w_k slots)
    member: np.ndarray  # [K, D] bool, Q_k

    @property
    def size(self) -> int:
        return int(self.width.size)


def device_distance(inst: Instance) -> np.ndarray:
    """[D, D] delta(a, b): fewest moves between a cell covering a and one covering b (0 on the
    diagonal and where cover sets meet; a large value where a device has no cover cell)."""
    cd = np.asarray(cover_distance(inst), dtype=np.int64)  # [C, D]
    cover = np.asarray(inst.tables.cover, dtype=bool)
    nd = inst.n_devices
    far = 4 * (inst.n + 1)
    delta = np.full((nd, nd), far, dtype=np.int64)
    for a in range(nd):
        cells = np.flatnonzero(cover[:, a])
        if cells.size:
            delta[a] = cd[cells].min(axis=0)
    delta = np.minimum(delta, delta.T)
    np.fill_diagonal(delta, 0)
    return delta


def distinct_cap(delta: np.ndarray, q: np.ndarray, w: int) -> int:
    """m(Q, w): an upper bound on the distinct devices of Q one UAV delivers within w slots
    (module docstring: the k - 1 smallest gaps max(1, nn_Q) must fit in w - 1 slots)."""
    if q.size <= 1:
        return int(q.size)
    sub = delta[np.ix_(q, q)].astype(np.float64)
    np.fill_diagonal(sub, np.inf)
    gaps = np.sort(np.maximum(1.0, sub.min(axis=1)))
    fits = np.concatenate([[0.0], np.cumsum(gaps)]) <= w - 1  # fits[k-1]: k devices fit
    return int(min(w, q.size, int(fits.sum())))


def make_cuts(inst: Instance, delta: np.ndarray | None = None,
              window_max: int = WINDOW_MAX) -> Cuts:
    """Cliques of "delta >= w" grown greedily from every device (heaviest devices first) for
    each w = 2..window_max, with m = 1; and the same sets plus the whole fleet's devices with
    m(Q, w) for longer windows. Only cuts that can bind (U m < |Q|) are kept."""
    delta = device_distance(inst) if delta is None else delta
    nd, u = inst.n_devices, inst.n_uav
    theta = np.asarray(inst.weights, dtype=np.float64)
    order = np.argsort(-theta, kind="stable")
    wmax = int(min(window_max, inst.horizon - 1))
    seen: set[tuple[int, tuple[int, ...]]] = set()
    width: list[int] = []
    cap: list[int] = []
    sets: list[tuple[int, ...]] = []

    def add(w: int, q: tuple[int, ...], m: int) -> None:
        if u * m < len(q) and (w, q) not in seen:
            seen.add((w, q))
            width.append(w)
            cap.append(m)
            sets.append(q)

    groups: set[tuple[int, ...]] = {tuple(range(nd))}
    for w in range(2, wmax + 1):
        far = delta >= w
        for seed in range(nd):
            q = [seed]
            for d in order:
                if d != seed and far[d, q].all():
                    q.append(int(d))
            if len(q) > u:
                add(w, tuple(sorted(q)), 1)
                groups.add(tuple(sorted(q)))
    for q in sorted(groups):
        arr = np.asarray(q, dtype=np.int64)
        for w in range(2, wmax + 1):
            m = distinct_cap(delta, arr, w)
            if m > 1:
                add(w, q, m)
    member = np.zeros((len(sets), nd), dtype=bool)
    for k, q in enumerate(sets):
        member[k, list(q)] = True
    return Cuts(np.asarray(width, dtype=np.int64), np.asarray(cap, dtype=np.int64), member)


def _credits(cuts: Cuts, nu: np.ndarray, nd: int, horizon: int) -> np.ndarray:
    """[D, T+1, T+1] credit[d, s, s2]: sum of nu over the windows of d's cuts inside slots
    s+1..s2-1 (nu[k, a]: the window a..a+w_k-1)."""
    m = np.zeros((nd, horizon + 1, horizon + 1))  # m[d, a, e]: windows a..e
    for w in np.unique(cuts.width):
        ks = np.flatnonzero(cuts.width == w)
        a = np.arange(1, horizon - w + 1)
        if a.size == 0:
            continue
        per = cuts.member[ks].T.astype(np.float64) @ nu[ks][:, a]  # [D, windows]
        m[:, a, a + w - 1] += per
    inside = m[:, ::-1, :].cumsum(axis=1)[:, ::-1, :].cumsum(axis=2)  # a >= i, e <= j
    credit = np.zeros_like(m)
    credit[:, :horizon, 1:] = inside[:, 1:, :horizon]
    return credit


def _window_dp(theta: np.ndarray, cost: np.ndarray, seg: np.ndarray, credit: np.ndarray,
               horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """min over delivery sets S (slots 1..T-1 with finite cost) of theta F-cost(S) +
    sum_{t in S} cost[d, t] - sum over the gaps (s, s') of credit[d, s, s'] (the stop: s' = T),
    per device, and the 0/1 deliveries [D, T] of one minimiser (stop before deliver on ties)."""
    nd = len(theta)
    tf = theta[:, None] * seg[None, :]
    g = np.zeros((nd, horizon + 1))
    nxt = np.full((nd, horizon), horizon, dtype=np.int64)
    rows = np.arange(nd)
    for s in range(horizon - 1, -1, -1):
        n = horizon - 1 - s  # next deliveries at s+1..T-1
        cand = np.empty((nd, n + 1))
        cand[:, 0] = tf[:, horizon - s] - credit[:, s, horizon]
        if n:
            cand[:, 1:] = (tf[:, 1: n + 1] + cost[:, s + 1: horizon] + g[:, s + 1: horizon]
                           - credit[:, s, s + 1: horizon])
        j = cand.argmin(axis=1)
        g[:, s] = cand[rows, j]
        nxt[:, s] = np.where(j == 0, horizon, s + j)
    x = np.zeros((nd, horizon), dtype=bool)
    cur = np.zeros(nd, dtype=np.int64)
    alive = np.ones(nd, dtype=bool)
    while alive.any():
        cur = np.where(alive, nxt[rows, np.minimum(cur, horizon - 1)], cur)
        alive &= cur < horizon
        x[rows[alive], cur[alive]] = True
    return g[:, 0], x


def _window_hits(cuts: Cuts, x: np.ndarray, horizon: int) -> np.ndarray:
    """[K, T+1] sum_{d in Q_k} y_{d,W} for the window starting at each slot a (0 elsewhere)."""
    cs = np.concatenate([np.zeros((x.shape[0], 1)), np.cumsum(x, axis=1)], axis=1)
    out = np.zeros((cuts.size, horizon + 1))
    for w in np.unique(cuts.width):
        ks = np.flatnonzero(cuts.width == w)
        a = np.arange(1, horizon - w + 1)
        if a.size == 0:
            continue
        has = (cs[:, a + w] - cs[:, a] > 0).astype(np.float64)  # [D, windows]
        out[np.ix_(ks, a)] = cuts.member[ks].astype(np.float64) @ has
    return out


def _window_mask(cuts: Cuts, horizon: int) -> np.ndarray:
    """[K, T+1]: the slots a at which cut k has a window a..a+w_k-1 within 1..T-1."""
    a = np.arange(horizon + 1)[None, :]
    return (a >= 1) & (a <= horizon - cuts.width[:, None])


@dataclass(frozen=True)
class Ascent:
    """Where an ascent ended: its best value (sum scale), the mu that gave it, its steps, and
    whether its clock cut it."""

    value: float
    mult: np.ndarray  # [D, T]
    steps: int
    cut: bool


def ascent(inst: Instance, fd: FleetData, cuts: Cuts | None, mu: np.ndarray,
           time_limit_s: float, steps: int, target: float | None = None) -> Ascent:
    """max over the (mu, nu) tried of L(mu, nu) (sum scale), from `mu` and nu = 0, by
    projected subgradient steps. Without cuts it is F's ascent, step for step the arithmetic
    of `bounds.fleet_bound` (Polyak steps towards the best of 5 % above the best value, a
    feasible point's value and `target`; the same stopping rules); with them the step shrinks
    more slowly (JOINT_STEP_RULE). It is restated here, not
    shared, because `bounds` is in the code fingerprint of solvers whose stored cells would
    go stale. The paths' deliveries are a feasible point of F plus the cuts too (real walks
    satisfy every cut), so the same "solved" test holds with the cuts."""
    t0 = time.perf_counter()
    horizon, u = inst.horizon, inst.n_uav
    theta = np.asarray(inst.weights, dtype=np.float64)
    seg = _segment_cost(horizon, inst.aoi_max)
    lam = mu
    k = 0 if cuts is None else cuts.size
    nu = np.zeros((k, horizon + 1))
    if cuts is not None:
        live = _window_mask(cuts, horizon)
        cap = cuts.cap.astype(np.float64)[:, None]
    best, best_lam, beta, stall, upper = -math.inf, lam, 1.0, 0, math.inf
    # F's step rule; with the cuts, a slower one (many more multipliers to settle)
    patience, decay, stall_n = (10, 0.7, STALL_STEPS) if cuts is None else JOINT_STEP_RULE
    history: list[float] = []
    last = time.perf_counter()
    done = 0
    for done in range(1, steps + 1):  # noqa: B007 - the count is reported
        if cuts is None:
            dev_val, x = _device_subproblem(theta, lam, fd.device_ok, seg, horizon,
                                            inst.aoi_max)
            dev_total = float(dev_val.sum())
        else:
            credit = _credits(cuts, nu, len(theta), horizon)
            g0, xb = _window_dp(theta, np.where(fd.device_ok, lam, np.inf), seg, credit,
                                horizon)
            x = xb.astype(np.float64)
            dev_total = (float((g0 + credit[:, 0, horizon]).sum())
                         - u * float((cap * nu).sum()))
        uav_val, z = _uav_subproblem(fd, lam, horizon)
        value = dev_total - uav_val
        upper = min(upper, _schedule_value(theta, z > 0, inst.aoi_max))
        est = upper if target is None else min(upper, target)
        if best == -math.inf or value > best + 1e-9 * max(1.0, abs(best)):
            best, best_lam, stall = value, lam, 0
        else:
            stall += 1
            if stall >= patience:
                beta, stall = beta * decay, 0
        now = time.perf_counter()
        step_s, last = now - last, now
        if now - t0 + 1.5 * step_s > time_limit_s:  # the next step may end past the budget
            return Ascent(best, best_lam, done, True)
        history.append(best)
        if best >= upper - 1e-9 * max(1.0, abs(upper)):
            break  # solved: its value is reached by a feasible point
        if done > stall_n and best - history[-stall_n] <= 1e-5 * max(1.0, abs(best)):
            break  # stalled: further steps would change the bound by under 1e-5
        sub = x - z
        sub = np.where((lam <= 0) & (sub < 0), 0.0, sub)
        sub[~fd.device_ok] = 0.0
        norm = float((sub * sub).sum())
        if cuts is not None:
            sub_nu = np.where(live, _window_hits(cuts, xb, horizon) - u * cap, 0.0)
            sub_nu = np.where((nu <= 0) & (sub_nu < 0), 0.0, sub_nu)
            norm += float((sub_nu * sub_nu).sum())
        if norm == 0 or beta < 1e-6:
            break
        goal = best * 1.05 + 1.0
        if est is not None and est > best:
            goal = min(goal, est)
        lam = np.maximum(0.0, lam + beta * (goal - value) / norm * sub)
        if cuts is not None:
            nu = np.maximum(0.0, nu + beta * (goal - value) / norm * sub_nu)
    return Ascent(best, best_lam, done, False)


def window_size(inst: Instance) -> int:
    """Entries of the credit table [D, T+1, T+1] (what CREDIT_MAX_ENTRIES caps)."""
    return inst.n_devices * (inst.horizon + 1) ** 2


def window_bound(inst: Instance, time_limit_s: float = 30.0, target: float | None = None,
                 fleet_steps: int = FLEET_STEPS, steps: int = WINDOW_STEPS) -> BoundValue:
    """The window bound of the module docstring within `time_limit_s`: relaxation R, F's
    ascent from R's multipliers (at most `fleet_steps` steps and FLEET_SHARE of the clock),
    then the joint ascent with the cuts from F's best multipliers (at most `steps` steps).
    `target` (a plan's weighted_aoi) only steers the step sizes. Refused (value None) when
    F's arrays or the credit table would be too large."""
    t0 = time.perf_counter()
    method = "fleet-window"
    if inst.n_devices == 0:
        return BoundValue(method, 0.0, "no devices", 0.0, exact=True)
    if fleet_size(inst) > FLEET_MAX_ENTRIES or window_size(inst) > CREDIT_MAX_ENTRIES:
        return BoundValue(method, None, f"refused: its credit table would hold "
                          f"{window_size(inst)} entries (limit CREDIT_MAX_ENTRIES = "
                          f"{CREDIT_MAX_ENTRIES}) or F's arrays {fleet_size(inst)} "
                          f"(FLEET_MAX_ENTRIES = {FLEET_MAX_ENTRIES})", 0.0)
    horizon = inst.horizon
    goal = None if target is None else target * horizon
    r, lam = _relaxation_r(inst)
    fd = fleet_data(inst)
    mu = np.zeros((inst.n_devices, horizon))
    if lam is not None:  # as `bounds.fleet_bound` seeds F
        mu = np.where(fd.device_ok, np.maximum(0.0, np.asarray(lam))[None, :horizon], 0.0)
    share = max(0.0, FLEET_SHARE * time_limit_s - (time.perf_counter() - t0))
    f = ascent(inst, fd, None, mu, share, fleet_steps, goal)
    cuts = make_cuts(inst)
    best, done, cut = f.value, 0, f.cut
    if cuts.size:
        rest = max(0.0, time_limit_s - (time.perf_counter() - t0))
        w = ascent(inst, fd, cuts, f.mult, rest, steps, goal)
        best, done, cut = max(best, w.value), w.steps, w.cut
    value = max(best / horizon, float(r.weighted_aoi or 0.0))
    detail = (f"{f.steps} fleet steps, then {done} steps with {cuts.size} window cuts"
              + (f", stopped at its budget of {time_limit_s:.3g} s" if cut else ""))
    return BoundValue(method, max(0.0, value), detail, time.perf_counter() - t0, budget_hit=cut)
