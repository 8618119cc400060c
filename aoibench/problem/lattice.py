"""Scores lie on a lattice: a bound rounds up to it, and meets a plan there as a proof.

Why. P1's weighted AoI is (1/T) sum_t sum_d theta_d A_d(t) (docs/problem.md section 5), every
age A_d(t) is an integer in 1..A_max, so where every weight theta_d is an integer, T times the
score of every plan is an integer, the optimum's included. A lower bound L then gives more
than itself: T opt >= T L and T opt is an integer, so T opt >= ceil(T L), and

    opt >= ceil(T L) / T                                                    (rounding up)

is a lower bound too. Where it reaches the score of a known plan, that plan is optimal: no
plan scores below the bound, and the plan scores it (what branch-and-bound calls closing the
gap by objective integrality). With weights that are not all integers nothing is rounded.

Floating point. L comes from sums of float64 terms that may err by far less than 1e-9 of
their magnitude; rounding T L - ROUND_TOL max(1, T L) up, instead of T L, keeps an L that
the arithmetic nudged just above an integer from rounding past it.
"""

from __future__ import annotations

import math

from aoibench.problem.instance import Instance

#: Relative slack below T L before rounding up (float64 error is far below it).
ROUND_TOL = 1e-9


def integral_weights(inst: Instance) -> bool:
    """True when every device weight is an integer, so T times every score is one."""
    return all(float(w).is_integer() for w in inst.weights)


def round_up(inst: Instance, bound: float) -> float:
    """The bound rounded up to the score lattice (module docstring), or itself where the
    weights are not all integers."""
    if not integral_weights(inst) or not math.isfinite(bound):
        return bound
    x = bound * inst.horizon
    return max(bound, math.ceil(x - ROUND_TOL * max(1.0, abs(x))) / inst.horizon)


def closes(inst: Instance, bound: float, score: float) -> bool:
    """True when the bound, rounded up, reaches a plan's score: that plan is optimal."""
    if not integral_weights(inst):
        return False
    up = round_up(inst, bound) * inst.horizon
    return up >= score * inst.horizon - ROUND_TOL * max(1.0, abs(score * inst.horizon))
