"""`cpsat`: the integer program of `milp.py`, solved with OR-Tools CP-SAT.

The model is the same, variable for variable and constraint for constraint (see `milp.py` for
why its optimum is the simulator's optimum); only the objective is scaled to integers, as
CP-SAT requires.

Integer scaling of the weights: `scale` is the smallest power of ten 10^k, k = 0..6, that makes
every theta_d * 10^k an integer within 1e-9; the objective is sum_t sum_d (theta_d * scale) *
A_d(t), and the reported objective and bound divide it by scale * T. When no such power exists
(e.g. theta = 1/3), the weights are rounded at 10^6: the plan is then optimal for the rounded
weights, and meta says so (`weights_rounded: true`, status still `optimal` only for that model).
"""

from __future__ import annotations

import math
import time
from typing import Any, ClassVar

from aoibench.problem import Instance
from aoibench.problem.anytime import AnytimeTrace
from aoibench.solvers.base import SolveResult
from aoibench.solvers.timeexpanded import (
    DEFAULT_TIME_LIMIT_S,
    TimeExpandedSolver,
    build_network,
    check_size,
    engine_seconds,
    index_sets,
    merge_bounds,
    plan_from_solution,
    problem_bound,
    solution_from_plan,
    status_from,
    warm_start_plan,
)

MAX_SCALE_EXP = 6
SCALE_TOL = 1e-9


def weight_scale(weights: tuple[float, ...]) -> tuple[int, bool]:
    """(scale, rounded): the smallest 10^k (k <= 6) making every weight integral within 1e-9;
    (10^6, True) when none does."""
    for k in range(MAX_SCALE_EXP + 1):
        s = 10**k
        if all(abs(w * s - round(w * s)) <= SCALE_TOL * max(1.0, abs(w * s)) for w in weights):
            return s, False
    return 10**MAX_SCALE_EXP, True


def _incumbent_class() -> type:
    from ortools.sat.python import cp_model

    class Incumbents(cp_model.CpSolverSolutionCallback):
        """Re-simulates every incumbent CP-SAT reports and records it in the anytime trace."""

        def __init__(self, inst: Instance, name: str, net: Any, ix: Any, y: dict, s: dict,
                     trace: AnytimeTrace) -> None:
            super().__init__()
            self.args = (inst, name, net, ix, y, s)
            self.trace = trace

        def on_solution_callback(self) -> None:
            inst, name, net, ix, y, s = self.args
            arc_taken: dict[tuple[int, int], tuple[int, int] | None] = {
                (u, t): None for u in net.uavs for t in range(1, net.slots + 1)}
            scheduled: dict[tuple[int, int], int] = {}
            for (u, c, c2, t), v in y.items():
                if self.Value(v):
                    arc_taken[(u, t)] = (c, c2)
            for (u, d, t), v in s.items():
                if self.Value(v) and (u, t) not in scheduled:
                    scheduled[(u, t)] = d + 1
            plan = plan_from_solution(inst, name, net, arc_taken, scheduled)
            self.trace.record_plan(plan.moves, plan.schedule)

    return Incumbents


def _Incumbents(*args: Any) -> Any:  # noqa: N802 - builds the callback (ortools is lazy)
    return _incumbent_class()(*args)


class CpSat(TimeExpandedSolver):
    """The integer program of `milp.py` in OR-Tools CP-SAT (integer-scaled weights).

    Options: `max_vars` (refuse larger models, default 150000), `workers` (CP-SAT search
    workers, default 1: with one worker and a fixed seed a run is reproducible; more workers
    are faster but may return a different optimal plan), `warm_start` (solver whose plan is
    the search hint, default "greedy-max-age"; None for none). Status `optimal` only when CP-SAT
    proves it; at the time limit it returns the incumbent as `feasible` with bound and gap (the
    warm-start plan when CP-SAT found none of its own, said in `meta.incumbent`), and an
    all-hover placeholder with status `timeout` only with no warm start and no incumbent.
    `root_bound` (default True): the fleet bound is computed first and meta's `bound` is the
    larger of it and CP-SAT's (as in `milp`). Every incumbent CP-SAT finds is re-simulated
    and recorded in the anytime trace (a solution callback).
    """

    name: ClassVar[str] = "cpsat"
    summary: ClassVar[str] = "the time-expanded integer program of P1 in OR-Tools CP-SAT, exact"
    family: ClassVar[str] = "classical"

    option_types: ClassVar[dict[str, type | tuple[type, ...]] | None] = {
        "max_vars": int, "workers": int, "warm_start": (str, type(None)), "root_bound": bool}

    def __init__(self, max_vars: int = 150_000, workers: int = 1,
                 warm_start: str | None = "greedy-max-age", root_bound: bool = True) -> None:
        super().__init__(max_vars=max_vars, workers=workers, warm_start=warm_start,
                         root_bound=root_bound)
        self.root_bound = bool(root_bound)
        self.warm_start = warm_start
        self.max_vars = int(max_vars)
        self.workers = int(workers)

    def warm_up(self) -> None:
        """OR-Tools CP-SAT's Python layer (about a second to import) and the incumbent
        callback class, besides the shared warm-up; no model is solved (CP-SAT would start its
        worker threads in the process the harness forks cells from)."""
        super().warm_up()
        from ortools.sat.python import cp_model

        cp_model.CpModel()
        _incumbent_class()

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        from ortools.sat.python import cp_model

        t_start = time.perf_counter()
        net = build_network(inst)
        check_size(net, self.max_vars, self.name)
        T, U, D = net.slots, net.uavs, net.devices
        slots = range(1, T + 1)
        scale, rounded = weight_scale(net.weights)
        int_w = [round(w * scale) for w in net.weights]

        # --- data -> index sets (shared with milp.py)
        ix = index_sets(net)
        cells_at, arcs_at, relay_arcs = ix.cells_at, ix.arcs_at, ix.relay_arcs
        lands_at, sched_at, levels_at = ix.lands_at, ix.sched_at, ix.levels_at
        in_arcs, out_arcs = ix.in_arcs, ix.out_arcs

        md = cp_model.CpModel()
        # --- variables
        # x[u, c, t] = 1 if UAV u is flying in cell c at the start of slot t
        x = {i: md.NewBoolVar(f"x{i}") for i in cells_at}
        # y[u, c, c', t] = 1 if UAV u flies the arc c -> c' in slot t (c' = c: hovering)
        y = {a: md.NewBoolVar(f"y{a}") for a in arcs_at}
        # ys[u, c, c', t] = y[u, c, c', t] AND (u schedules in t); only where relay costs extra
        ys = {a: md.NewBoolVar(f"ys{a}") for a in relay_arcs}
        # land[u, c, t] = 1 if UAV u lands on depot c in slot t
        land = {i: md.NewBoolVar(f"land{i}") for i in lands_at}
        # landed[u, t] = 1 if UAV u is landed at the start of slot t
        landed = {(u, t): md.NewBoolVar(f"landed{(u, t)}") for u in U for t in range(1, T + 2)}
        # e[u, t] = battery of UAV u at the start of slot t, in quanta
        e = {(u, t): md.NewIntVar(0, net.battery, f"e{(u, t)}") for u in U
             for t in range(1, T + 2)}
        # s[u, d, t] = 1 if UAV u schedules device d in slot t
        s = {i: md.NewBoolVar(f"s{i}") for i in sched_at}
        # delivered[d, t] = 1 if device d's update reaches the BS in slot t (t < T matters)
        delivered = {(d, t): md.NewBoolVar(f"dl{(d, t)}") for d in D for t in range(1, T)}
        # a[d, t, k] = 1 if A_d(t) = k
        a_ = {i: md.NewBoolVar(f"a{i}") for i in levels_at}

        def sched_of(u: int, t: int) -> Any:
            return sum(s[u, d, t] for d in D if (u, d, t) in s)

        def flown(u: int, t: int) -> list[tuple[int, int, int, int]]:
            return [a for c in net.reach[u][t - 1] for a in out_arcs[(u, c, t)]]

        # --- constraints (names as in milp.py)
        for u in U:
            md.Add(x[u, net.start[u], 1] == 1)  # starts_at_depot
            md.Add(landed[u, 1] == 0)  # starts_flying
            md.Add(e[u, 1] == net.battery)  # battery_starts_full
        for (u, c, t) in cells_at:
            if t <= T:  # leave_cell
                md.Add(x[u, c, t] == sum(y[a] for a in out_arcs[(u, c, t)])
                       + (land[u, c, t] if (u, c, t) in land else 0))
            if t >= 2:  # enter_cell
                md.Add(x[u, c, t] == sum(y[a] for a in in_arcs[(u, c, t)]))
        relay_by_slot: dict[tuple[int, int], list[tuple[int, int, int, int]]] = {}
        for a in relay_arcs:
            relay_by_slot.setdefault((a[0], a[3]), []).append(a)
        for u in U:
            for t in slots:
                # landed_stays_landed
                md.Add(landed[u, t + 1] == landed[u, t]
                       + sum(land[u, c, t] for c in net.depots if (u, c, t) in land))
                # battery_spends
                spent = sum(net.cost[(a[1], a[2])] * y[a] for a in flown(u, t))
                spent += sum(net.relay_extra[(a[1], a[2])] * ys[a]
                             for a in relay_by_slot.get((u, t), []))
                md.Add(e[u, t + 1] == e[u, t] - spent)
                # battery_covers_reserve
                md.Add(e[u, t + 1] >= sum(net.reserve[c] * x[u, c, t + 1]
                                          for c in net.reach[u][t]))
                # schedule_needs_a_flight_arc (one schedule, only when flying an arc)
                md.Add(sched_of(u, t) <= sum(y[a] for a in flown(u, t)))
        for a in relay_arcs:
            u, _, _, t = a
            md.Add(ys[a] <= y[a])  # relay_needs_arc
            md.Add(ys[a] <= sched_of(u, t))  # relay_needs_schedule
            md.Add(ys[a] >= y[a] + sched_of(u, t) - 1)  # relay_when_both
        for (u, d, t) in sched_at:  # schedule_needs_coverage
            md.Add(s[u, d, t] <= sum(x[u, c, t] for c in net.covers[d] & net.reach[u][t - 1]))
        for d in D:
            for t in slots:
                md.AddExactlyOne(a_[d, t, k] for k in range(1, net.levels[t - 1] + 1))
            for t in range(1, T):
                # delivery_needs_schedule
                md.Add(delivered[d, t] <= sum(s[u, d, t] for u in U if (u, d, t) in s))
                md.Add(a_[d, t + 1, 1] == delivered[d, t])  # age_resets_on_delivery
        for (d, t, k) in levels_at:  # age_grows_without_delivery
            if t < T:
                md.Add(a_[d, t + 1, min(k + 1, inst.aoi_max)] >= a_[d, t, k] - delivered[d, t])

        # --- objective: sum_t sum_d (theta_d * scale) A_d(t)
        md.Minimize(sum(int_w[d] * k * a_[d, t, k] for (d, t, k) in levels_at))

        # --- solve (hinted with the warm-start plan's solution when there is one)
        start = warm_start_plan(inst, self.warm_start)
        val = solution_from_plan(inst, net, start) if start is not None else None
        if val is not None:
            for name, var in (("x", x), ("y", y), ("ys", ys), ("land", land), ("landed", landed),
                              ("e", e), ("s", s), ("delivered", delivered), ("a", a_)):
                for idx, v in var.items():
                    md.AddHint(v, val[name].get(idx, 0))
        limit = DEFAULT_TIME_LIMIT_S if time_limit_s is None else float(time_limit_s)
        pbound = problem_bound(inst, limit) if self.root_bound else None
        solver = cp_model.CpSolver()
        solver.parameters.max_time_in_seconds = engine_seconds(limit, t_start)
        solver.parameters.num_workers = self.workers
        solver.parameters.random_seed = int(seed) % (2**31)
        # Full LP relaxation in the search: on the tiny instances it is ~10x faster than the
        # default level 1 (the AoI one-hot model has a strong LP).
        solver.parameters.linearization_level = 2
        trace = AnytimeTrace(inst, self.name, t0=t_start)
        code = solver.Solve(md, _Incumbents(inst, self.name, net, ix, y, s, trace))
        has = code in (cp_model.OPTIMAL, cp_model.FEASIBLE)
        proven = code == cp_model.OPTIMAL
        norm = scale * T
        objective = solver.ObjectiveValue() / norm if has else None
        bnd = solver.BestObjectiveBound()
        bound = bnd / norm if math.isfinite(bnd) else None
        meta: dict[str, Any] = {}
        bound = merge_bounds(meta, bound, "cp-sat", pbound)
        if proven and objective is not None:
            bound = objective if bound is None else min(bound, objective)
        status, gap = status_from(objective, bound, proven)
        proto = md.Proto()
        meta.update({
            "objective": objective,
            "bound": bound,
            "gap": gap,
            "engine": "cp-sat",
            "termination": solver.StatusName(code),
            "n_vars": len(proto.variables),
            "n_constraints": len(proto.constraints),
            "weight_scale": scale,
            "weights_rounded": rounded,
        })
        if rounded:
            meta["note"] = "weights rounded at 1e6: optimal for the rounded weights only"

        # --- extract
        chosen = (lambda var, i: bool(solver.Value({"y": y, "s": s}[var][i]))) if has else None
        out = self.result(inst, net, ix, chosen, start, val, bound, status, meta)
        return SolveResult(out.plan, status=out.status, meta=out.meta, anytime=trace.points())
