"""The exact schedule of fixed paths: a MILP on HiGHS (highspy) that, with every UAV's moves
given, picks which device each UAV asks in each slot so that the weighted AoI is the lowest
those paths allow. The greedy planners, `tour`, `alns` and `ppo-general` all schedule by the
max weighted-age rule; this says how much that rule leaves on their paths, and takes it.

Data. The plan's moves are simulated once with no schedule. On an instance where the relay
energy never changes a slot's cost (`Tables.cost[c, m, 0] == cost[c, m, 1]` for every cell and
move: true with the paper's radio, where e_R < 1e-4 quanta), the safety rule and the battery
then behave the same under every schedule, so the positions, the modes and the slots in which
each UAV acts (it has not landed by the end of the slot) are those of that run. Otherwise the
paths depend on the schedule, and the model is refused (`NotExact`).

Why the model is exact. With the trajectory fixed, a schedule matters only through the
slots in which each device is delivered (docs/problem.md section 4.3). Device d's ages depend
on its delivery slots alone: delivered in slots s < s' and not between, its ages in slots
s+1..s' are min(A_max, 1), ..., min(A_max, s' - s), and before its first delivery they are
1, 2, ... from slot 1 (as if delivered in slot 0). So Σ_t A_d(t) is the sum over consecutive
delivery slots (0 = s_0 < s_1 < ... < s_k, then T + 1) of G(min(s_{i+1}, T) - s_i) with
G(n) = Σ_{j=1..n} min(A_max, j): a path from node 0 to node T + 1 in a DAG whose nodes are
the slots in which some acting UAV covers d.

- Variables: `assign[t, u, d]` (binary) for every acting UAV u in slot t and device d it
  covers; `flow[d, s, s']` in [0, 1] for every pair of consecutive delivery candidates.
- Constraints: `one_device_per_uav_and_slot` (Σ_d assign[t, u, d] <= 1);
  `delivery_path` (flow conservation: one unit from 0 to T + 1 per device);
  `delivered_only_if_asked` (the flow into slot t of d <= Σ_u assign[t, u, d]).
- Objective: Σ θ_d G(min(s', T) - s) flow[d, s, s'], over T.

Every schedule gives a feasible point of the same value (its delivery slots as the path, its
asks as `assign`), and every integer `assign` with its best flow gives a schedule whose
simulated weighted AoI is at most the objective: the flow problem of a fixed `assign` is a
shortest path, whose LP optimum is integral, and a device asked but off the path is delivered
anyway, which only lowers ages. So the MILP's optimum is the best schedule's weighted AoI.
Only `assign` is integral. The plan's own schedule is the warm start, so the result is never
worse than it; stopped at its time limit the result is "feasible, gap g".
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from aoibench.problem import LANDED, Instance, simulate_batch
from aoibench.problem.bounds import _segment_cost

DEFAULT_TIME_LIMIT_S = 20.0
MAX_FLOWS = 2_000_000  # pairs of delivery candidates; beyond that the model is refused
MIP_REL_GAP = 1e-6  # HiGHS's relative gap at which it stops as optimal
#: What a model's solve takes by its columns (`expected_seconds`), from the 40 plans of `alns`
#: at 10 s on uav-mixed-test's first 40 (2 cores, load 1-2): up to 12.5k columns every one
#: was optimal within 0.25 s; from 13k to 25k some took 0.3 s and most 3.5 s or more; from
#: 33k on, none was optimal in 5 s. HiGHS's first LP does not stop at the time limit (117k
#: columns: 1.8 s on a limit of 0.7 s), so a model expected to need more than its limit is
#: refused rather than run past it.
SMALL_COLUMNS = 12_500
SMALL_COLUMNS_PER_S = 40_000  # up to SMALL_COLUMNS, with SETUP_S
LARGE_COLUMNS_PER_S = 4_000  # beyond
SETUP_S = 0.1  # building the model and HiGHS's setup
HIGHS_SHARE = 0.7  # of what is left after the build, HiGHS's own limit: room for its overrun


class NotExact(ValueError):
    """The model does not apply: the paths depend on the schedule, or it is too large."""


@dataclass(frozen=True)
class ExactSchedule:
    """The schedule found for fixed moves."""

    schedule: np.ndarray  # [T, U]
    objective: float  # the MILP's weighted AoI of it (the simulated one is at most this)
    dual_bound: float  # no schedule of these paths scores below this
    optimal: bool  # HiGHS proved it within MIP_REL_GAP
    seconds: float

    @property
    def gap(self) -> float:
        """objective / dual bound - 1; infinite before HiGHS has a positive dual bound."""
        if not (math.isfinite(self.dual_bound) and self.dual_bound > 0):
            return math.inf
        return max(0.0, self.objective / self.dual_bound - 1.0)

    def status(self) -> str:
        if self.optimal:
            return "optimal"
        return ("feasible, no dual bound yet" if math.isinf(self.gap)
                else f"feasible, gap {self.gap:.2%}")


def relay_free(inst: Instance) -> bool:
    """Whether scheduling never changes what a slot costs, anywhere on the grid."""
    cost = inst.tables.cost
    return bool((cost[:, :, 0] == cost[:, :, 1]).all())


def _asks(inst: Instance, moves: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
    """The (slot, UAV, device) triples where an acting UAV covers a device on the paths of
    `moves` flown with no schedule, and per device its candidate delivery slots (1-based)."""
    traj = simulate_batch(inst, moves[None], np.zeros_like(moves)[None])
    pos, acting = traj.pos[0, :-1], traj.mode[0, 1:] != LANDED  # [T, U]: slot t's cell, acts
    tt, uu, dd = np.nonzero(inst.tables.cover[pos] & acting[:, :, None])
    return tt, uu, dd, [np.unique(tt[dd == d]) + 1 for d in range(inst.n_devices)]


def _flows(cand: list[np.ndarray]) -> int:
    """Flow columns: the pairs of nodes (0, the candidates, T + 1) of every device's DAG."""
    return sum((len(c) + 2) * (len(c) + 1) // 2 for c in cand)


def model_columns(inst: Instance, moves: np.ndarray) -> int:
    """The model's columns for `moves` (what its time depends on), without building it."""
    tt, _, _, cand = _asks(inst, np.asarray(moves, dtype=np.int64))
    return len(tt) + _flows(cand)


def expected_seconds(columns: int) -> float:
    """The seconds a model of `columns` columns is given (calibration above)."""
    rate = SMALL_COLUMNS_PER_S if columns <= SMALL_COLUMNS else LARGE_COLUMNS_PER_S
    return SETUP_S + columns / rate


def exact_schedule(inst: Instance, moves: np.ndarray, hint: np.ndarray | None = None, *,
                   time_limit_s: float = DEFAULT_TIME_LIMIT_S) -> ExactSchedule:
    """The best schedule for `moves` [T, U] (module docstring), warm-started from `hint`
    [T, U] (a schedule of the same moves; the rule's is what the planners give)."""
    import highspy

    t0 = time.perf_counter()
    if not relay_free(inst):
        raise NotExact("the relay energy changes a slot's cost on this instance: the paths "
                       "depend on the schedule")
    moves = np.asarray(moves, dtype=np.int64)
    horizon, n_u = moves.shape
    tb, n_d = inst.tables, inst.n_devices
    # --- data: who acts where, from the moves flown with no schedule
    tt, uu, dd, cand = _asks(inst, moves)
    n_x = len(tt)
    n_f = _flows(cand)
    if n_f > MAX_FLOWS:
        raise NotExact(f"{n_f} delivery pairs, more than {MAX_FLOWS}")
    if expected_seconds(n_x + n_f) > time_limit_s:
        raise NotExact(f"{n_x + n_f} columns need about {expected_seconds(n_x + n_f):.1f} s, "
                       f"more than the limit of {time_limit_s:.2f} s")
    g = _segment_cost(horizon, inst.aoi_max)  # G[n] for n = 0..T: the bounds' segment cost
    theta = tb.weights

    # --- variables: assign (first n_x columns), then the flows of each device
    cost = [np.zeros(n_x)]
    coo_r, coo_c, coo_v = [], [], []  # the matrix, as (row, column, value) entries
    # rows: one_device_per_uav_and_slot [T * U], delivery_path [Σ (|cand| + 2)],
    # delivered_only_if_asked [Σ |cand|]
    row_lo, row_hi = [], []
    slot_row = np.arange(horizon * n_u).reshape(horizon, n_u)
    row_lo.append(np.full(horizon * n_u, -highspy.kHighsInf))
    row_hi.append(np.ones(horizon * n_u))
    coo_r.append(slot_row[tt, uu]), coo_c.append(np.arange(n_x)), coo_v.append(np.ones(n_x))
    next_row = horizon * n_u
    node_row, ask_row = [], []
    for d in range(n_d):
        k = len(cand[d])
        node_row.append(next_row + np.arange(k + 2))  # nodes 0, cand..., T + 1
        rhs = np.zeros(k + 2)
        rhs[0], rhs[-1] = 1.0, -1.0
        row_lo.append(rhs), row_hi.append(rhs.copy())
        next_row += k + 2
        ask_row.append(next_row + np.arange(k))
        row_lo.append(np.full(k, -highspy.kHighsInf)), row_hi.append(np.zeros(k))
        next_row += k
    # delivered_only_if_asked: - assign[t, u, d] on row (d, t)
    where = [{int(s): i for i, s in enumerate(c)} for c in cand]
    coo_r.append(np.array([ask_row[d][where[d][t + 1]] for t, d in zip(tt, dd, strict=True)],
                          dtype=np.int64))
    coo_c.append(np.arange(n_x)), coo_v.append(-np.ones(n_x))
    col = n_x
    first_flow = []  # per device, its first flow column (pairs in np.triu_indices order)
    for d in range(n_d):
        nodes = np.concatenate([[0], cand[d], [horizon + 1]])
        i, j = np.triu_indices(len(nodes), k=1)
        n = len(i)
        first_flow.append(col)
        cols = col + np.arange(n)
        cost.append(theta[d] * g[np.minimum(nodes[j], horizon) - nodes[i]] / horizon)
        rows = node_row[d]
        coo_r += [rows[i], rows[j]]
        coo_c += [cols, cols]
        coo_v += [np.ones(n), -np.ones(n)]
        inner = j < len(nodes) - 1  # into a candidate slot: counts as its delivery
        coo_r.append(ask_row[d][j[inner] - 1]), coo_c.append(cols[inner])
        coo_v.append(np.ones(int(inner.sum())))
        col += n
    n_col = col
    a = _csc(np.concatenate(coo_r), np.concatenate(coo_c), np.concatenate(coo_v), n_col)

    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = n_col, next_row
    lp.col_cost_ = np.concatenate(cost)
    lp.col_lower_, lp.col_upper_ = np.zeros(n_col), np.ones(n_col)
    lp.row_lower_, lp.row_upper_ = np.concatenate(row_lo), np.concatenate(row_hi)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_, lp.a_matrix_.index_, lp.a_matrix_.value_ = a
    lp.integrality_ = ([highspy.HighsVarType.kInteger] * n_x
                       + [highspy.HighsVarType.kContinuous] * (n_col - n_x))
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    h.setOptionValue("mip_rel_gap", MIP_REL_GAP)
    # HiGHS 1.16's MIP presolve, given the warm start, reported optima below the true one on
    # these models (uav-mixed-test-000072: 530.96 against 531.34, which presolve off and an
    # all-binary model both find; ERGO-Code/HiGHS #1725, #3094 are of that kind); and an
    # ask within the default tolerance of 1 is not an ask (#1510)
    h.setOptionValue("presolve", "off")
    h.setOptionValue("mip_feasibility_tolerance", 1e-9)
    h.passModel(lp)

    # --- warm start: the hint's asks and the path of the deliveries they make
    if hint is not None:
        hint = np.asarray(hint, dtype=np.int64)
        start = np.zeros(n_col)
        start[:n_x] = hint[tt, uu] == dd + 1
        got = simulate_batch(inst, moves[None], hint[None]).delivered[0]  # [T, D]
        for d in range(n_d):
            nodes = np.concatenate([[0], cand[d], [horizon + 1]])
            m = len(nodes)
            path = np.concatenate([[0], np.flatnonzero(got[:, d]) + 1, [horizon + 1]])
            x, y = np.searchsorted(nodes, path[:-1]), np.searchsorted(nodes, path[1:])
            # the position of pair (x, y), x < y, in np.triu_indices(m, k=1)
            start[first_flow[d] + x * m - x * (x + 1) // 2 + y - x - 1] = 1.0
        sol = highspy.HighsSolution()
        sol.col_value = start.tolist()
        sol.value_valid = True
        h.setSolution(sol)
    h.setOptionValue("time_limit",
                     max(0.05, HIGHS_SHARE * (time_limit_s - (time.perf_counter() - t0))))

    # --- solve and extract
    h.run()
    info = h.getInfo()
    values = np.asarray(h.getSolution().col_value)
    sched = np.zeros((horizon, n_u), dtype=np.int64)
    on = values[:n_x] > 0.5
    sched[tt[on], uu[on]] = dd[on] + 1
    status = h.getModelStatus()
    return ExactSchedule(sched, float(info.objective_function_value),
                         float(info.mip_dual_bound),
                         status == highspy.HighsModelStatus.kOptimal,
                         time.perf_counter() - t0)


def _csc(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, n_col: int
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(start, index, value) of the column-wise matrix of COO entries."""
    order = np.lexsort((rows, cols))
    start = np.searchsorted(cols[order], np.arange(n_col + 1)).astype(np.int32)
    return start, rows[order].astype(np.int32), vals[order].astype(np.float64)
