"""Lower bounds on the weighted AoI of P1 (`aoibench bound INSTANCE`).

The relaxation R. Drop the UAVs: every device is always covered and up to U deliveries can be
made in each slot. With A_d(1) = 1, A_d(t+1) = 1 after a delivery in slot t, else
min(A_max, A_d(t) + 1), R asks for the least (1/T) sum_{t=1..T} sum_d theta_d A_d(t).

Validity. In any plan each UAV schedules at most one device per slot, so at most U devices are
delivered in a slot, and the ages follow exactly R's recursion. So every plan's trajectory is
a feasible schedule of R with the same objective, and opt(R) <= opt(P1).

How it is computed (`lower_bound`):
- U >= D: deliver every device in every slot; the value is exact.
- Small D (the product of age ranges fits `EXACT_STATES`): exact DP over age vectors. In each
  slot it suffices to deliver exactly min(U, D) devices: ages are monotone in the previous
  ages and a delivery sets an age to its least value 1, so delivering more never hurts.
  The value is opt(R) itself.
- Otherwise, Lagrangian relaxation of "at most U deliveries in slot t" with multipliers
  lambda_t >= 0: L(lambda) = sum_d min_{S_d} [theta_d cost(S_d) + sum_{t in S_d} lambda_t]
  - U sum_t lambda_t. For every lambda >= 0 and every feasible schedule, the penalty
  sum_t lambda_t (n_t - U) is <= 0, so L(lambda) <= opt(R) (weak duality): every value this
  function returns is a valid bound, whatever the multipliers. Each device's inner problem is
  a shortest path over its delivery slots, solved exactly by a DP: after a delivery in slot s
  (s = 0 stands for the start, A(1) = 1) and before the next one in s', the ages at slots
  s+1..s' are 1..s'-s (capped), so a segment of length L costs theta_d F(L) with
  F(L) = sum_{k=1..L} min(k, A_max). Projected subgradient steps (Polyak steps against the
  value of a greedy schedule of R) raise the multipliers; the best L(lambda) seen is returned.

Kadota et al. (2018) give the steady-state bound (1/2)((sum_d sqrt(theta_d))^2 / U +
sum_d theta_d) for the long-run average of the weighted sum under at most U deliveries per slot
and no cap; it is reported beside R's value for reference (it is not a bound for a finite
horizon started at A = 1).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from aoibench.problem.instance import Instance

EXACT_STATES = 200_000  # largest age-vector layer the exact DP of R expands
EXACT_COMBOS = 2_000  # largest number of delivery sets per slot for the exact DP
LAGRANGE_ITERS = 200


@dataclass(frozen=True)
class LowerBound:
    """Bounds on weighted_aoi (the (1/T)-scaled weighted AoI of SPEC section 5)."""

    weighted_aoi: float  # opt(R), or a valid lower bound of it (see `method`)
    kadota_steady_state: float  # (1/2)((sum sqrt(theta))^2/U + sum theta)
    method: str  # "all-delivered", "exact-dp" or "lagrangian(...)"
    exact: bool  # True when weighted_aoi is opt(R) itself

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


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
    states = float(min(horizon, aoi_max)) ** d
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


def lower_bound(inst: Instance) -> LowerBound:
    """opt(R) (or a valid lower bound of it) and Kadota's steady-state bound; see above."""
    theta = np.asarray(inst.weights, dtype=np.float64)
    u, d, horizon, amax = inst.n_uav, inst.n_devices, inst.horizon, inst.aoi_max
    kadota = kadota_bound(theta, u) if d else 0.0
    if d == 0:
        return LowerBound(0.0, kadota, "no-devices", True)
    if u >= d:
        return LowerBound(float(theta.sum()), kadota, "all-delivered", True)
    if _exact_fits(d, u, horizon, amax):
        value = exact_relaxation(theta, u, horizon, amax)
        return LowerBound(value / horizon, kadota, "exact-dp", True)
    value, iters = lagrangian_bound(theta, u, horizon, amax)
    return LowerBound(value / horizon, kadota, f"lagrangian({iters} subgradient steps)", False)
