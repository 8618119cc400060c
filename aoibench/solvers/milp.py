"""`milp`: the small-instance integer program of P1, built with Pyomo and solved with HiGHS.

Why this model has the simulator's optimum (the safety rule and landing).
Under the simulator every plan is feasible: the safety rule overrides a move that would leave
too little energy to fly home. The model instead only allows *voluntary* trajectories, whose
every step keeps e(t+1) >= reserve(next cell), plus a voluntary landing on a depot. Both
optima coincide:
- Every simulated trajectory is one of the model's. A flying step that does not switch has
  e(t) - cost >= reserve(next) by the rule itself. A returning step from c (home h) has
  e(t) >= h*c_fly (true for every UAV at all times, by induction: it holds at the depot at
  t = 1, after each non-switching step by the rule, and after a returning step because the step
  costs at most c_fly and lowers home by one), so it also leaves e(t+1) >= reserve(next): the
  forced return is a voluntary path the model can take, schedule included. Landing happens
  only on a depot: the model's landing arc. A schedule that delivers nothing pays the relay
  energy in the simulator but not in the model, which leaves the model more energy, so every
  reserve constraint still holds. The deliveries, hence the ages, are the same.
- Every model solution is a plan with the same ages. Its steps satisfy the reserve, so the
  simulator never switches and spends exactly the model's costs (the relay term is linearised
  exactly). After the model lands, the plan hovers on the depot with w = 0: the simulator
  either keeps hovering or lands there when the battery runs low; either way the UAV delivers
  nothing, exactly like the landed UAV. The slot in which the model lands carries no schedule
  (`schedule_needs_a_flight_arc`), because a simulated UAV that lands delivers nothing in that
  slot. The simulator delivers at least what the model counts as delivered, and ages only fall
  with deliveries, so its score is <= the model's objective, with equality at the optimum.
Energy is not in the objective, so nothing else differs.

Model (slots t = 1..T, UAV states at the start of slot t, t = 1..T+1): a time-expanded network
of cells per UAV (only cells reachable from the start in t-1 moves), arcs for the moves of the
direction model (moves that would leave the grid equal hovering and are charged as such), an
absorbing landed state entered from a depot, the battery with the per-slot ceil costs
cost[c, moved, scheduled], schedules tied to coverage from the cell before the move, and the
exact AoI recursion with cap A_max through one-hot age levels. The objective is
sum_t sum_d theta_d A_d(t) (the reported objective divides it by T).

The search starts from a warm-start plan (default: the `greedy-max-age` planner's), mapped
into the model's variables by `solution_from_plan` along the first bullet above; so a solve
stopped at its limit always has an incumbent at least as good as that plan.

`Network`, `plan_from_solution` and `solution_from_plan` live in `timeexpanded.py`, shared with
`cpsat.py` and `lns.py`.
"""

from __future__ import annotations

import math
import time
from typing import Any, ClassVar

from aoibench.problem import Instance
from aoibench.solvers.base import SolveResult
from aoibench.solvers.timeexpanded import (
    DEFAULT_TIME_LIMIT_S,
    TimeExpandedSolver,
    build_network,
    check_size,
    engine_seconds,
    index_sets,
    merge_bounds,
    problem_bound,
    solution_from_plan,
    status_from,
    warm_start_plan,
)

#: Seconds Pyomo's translation of the model into HiGHS takes per second of building it
#: (measured on plan-11x11-u1-d6-r250-5dir: built in 2.9 s, translated in 8.7 s).
TRANSLATE_FACTOR = 3.0


class Milp(TimeExpandedSolver):
    """The integer program of the module docstring, solved with HiGHS through Pyomo (APPSI).

    Options: `max_vars` (refuse larger models, default 150000), `mip_gap` (relative gap at
    which HiGHS stops, default 0: prove optimality), `threads` (default 1), `warm_start`
    (solver whose plan seeds the search, default "greedy-max-age"; None for none). Status `optimal`
    only when HiGHS proves it; stopped at the time limit it returns its incumbent as
    `feasible` with the bound and gap in meta (the search starts from the warm-start plan, so
    that plan is the incumbent at worst; `meta.incumbent` says when it is returned as is);
    only with no warm start and no incumbent does it return an all-hover placeholder with
    status `timeout`. The meta bound is on the weighted_aoi scale. The time limit covers the
    model build (Pyomo), which `max_vars` keeps to a few seconds.

    Root bound (`root_bound`, default True): before HiGHS runs, the fleet bound of
    `aoibench.problem.bounds` is computed with a tenth of the time limit (at most 20 s); meta's
    `bound` is the larger of it and HiGHS's bound (`bound_source` says which; `engine_bound` and
    `problem_bound` hold both). The model's own LP root is weak at paper size: the one-hot age
    levels relax to fractions, so HiGHS's bound stays near 0 within minutes.

    Anytime: the cell's trace holds the final incumbent only; HiGHS's improving-solution
    callback is not reachable through Pyomo's APPSI interface used here (`cpsat` records every
    incumbent).
    """

    name: ClassVar[str] = "milp"
    summary: ClassVar[str] = "time-expanded integer program of P1 (Pyomo + HiGHS), exact"
    libraries: ClassVar[tuple[str, ...]] = ("highspy",)  # HiGHS, which Pyomo imports for us
    family: ClassVar[str] = "classical"

    option_types: ClassVar[dict[str, type | tuple[type, ...]] | None] = {
        "max_vars": int, "mip_gap": float, "threads": int, "warm_start": (str, type(None)),
        "root_bound": bool}

    def __init__(self, max_vars: int = 150_000, mip_gap: float = 0.0, threads: int = 1,
                 warm_start: str | None = "greedy-max-age", root_bound: bool = True) -> None:
        super().__init__(max_vars=max_vars, mip_gap=mip_gap, threads=threads,
                         warm_start=warm_start, root_bound=root_bound)
        self.root_bound = bool(root_bound)
        self.warm_start = warm_start
        self.max_vars = int(max_vars)
        self.mip_gap = float(mip_gap)
        self.threads = int(threads)

    def warm_up(self) -> None:
        """Pyomo (`pyomo.environ` loads every plugin), its APPSI HiGHS interface and highspy,
        and one `Highs()` asked whether it is available, besides the shared warm-up; no model
        is solved (HiGHS keeps a thread pool, which a forked cell would inherit broken)."""
        super().warm_up()
        import highspy  # noqa: F401 - what the APPSI interface loads, imported before any clock
        import pyomo.environ  # noqa: F401
        from pyomo.contrib.appsi.base import TerminationCondition  # noqa: F401
        from pyomo.contrib.appsi.solvers import Highs

        Highs().available()

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        import pyomo.environ as pyo
        from pyomo.contrib.appsi.base import TerminationCondition
        from pyomo.contrib.appsi.solvers import Highs

        t_start = time.perf_counter()
        net = build_network(inst)
        check_size(net, self.max_vars, self.name)
        T, U, D = net.slots, net.uavs, net.devices
        slots = range(1, T + 1)

        # --- data -> index sets
        ix = index_sets(net)
        cells_at, arcs_at, relay_arcs = ix.cells_at, ix.arcs_at, ix.relay_arcs
        lands_at, sched_at, levels_at = ix.lands_at, ix.sched_at, ix.levels_at
        in_arcs, out_arcs = ix.in_arcs, ix.out_arcs

        m = pyo.ConcreteModel(name=f"aoi-{inst.name}")
        # --- variables
        # x[u, c, t] = 1 if UAV u is flying in cell c at the start of slot t
        m.x = pyo.Var(cells_at, domain=pyo.Binary)
        # y[u, c, c', t] = 1 if UAV u flies the arc c -> c' in slot t (c' = c: hovering)
        m.y = pyo.Var(arcs_at, domain=pyo.Binary)
        # ys[u, c, c', t] = y[u, c, c', t] AND (u schedules in t); only where relay costs extra
        m.ys = pyo.Var(relay_arcs, domain=pyo.Binary)
        # land[u, c, t] = 1 if UAV u lands on depot c in slot t
        m.land = pyo.Var(lands_at, domain=pyo.Binary)
        # landed[u, t] = 1 if UAV u is landed at the start of slot t
        m.landed = pyo.Var([(u, t) for u in U for t in range(1, T + 2)], domain=pyo.Binary)
        # e[u, t] = battery of UAV u at the start of slot t, in quanta
        m.e = pyo.Var([(u, t) for u in U for t in range(1, T + 2)], bounds=(0, net.battery))
        # s[u, d, t] = 1 if UAV u schedules device d in slot t
        m.s = pyo.Var(sched_at, domain=pyo.Binary)
        # delivered[d, t] = 1 if device d's update reaches the BS in slot t (t < T matters)
        m.delivered = pyo.Var([(d, t) for d in D for t in range(1, T)], domain=pyo.Binary)
        # a[d, t, k] = 1 if A_d(t) = k
        m.a = pyo.Var(levels_at, domain=pyo.Binary)

        def sched_of(u: int, t: int) -> Any:
            return sum(m.s[u, d, t] for d in D if (u, d, t) in m.s)

        # --- constraints
        m.starts_at_depot = pyo.Constraint(U, rule=lambda m, u: m.x[u, net.start[u], 1] == 1)
        m.starts_flying = pyo.Constraint(U, rule=lambda m, u: m.landed[u, 1] == 0)
        m.battery_starts_full = pyo.Constraint(U, rule=lambda m, u: m.e[u, 1] == net.battery)

        def leave_cell(m: Any, u: int, c: int, t: int) -> Any:
            land = m.land[u, c, t] if (u, c, t) in m.land else 0
            return m.x[u, c, t] == sum(m.y[a] for a in out_arcs[(u, c, t)]) + land

        m.leave_cell = pyo.Constraint([i for i in cells_at if i[2] <= T], rule=leave_cell)
        m.enter_cell = pyo.Constraint(
            [i for i in cells_at if i[2] >= 2],
            rule=lambda m, u, c, t: m.x[u, c, t] == sum(m.y[a] for a in in_arcs[(u, c, t)]),
        )
        m.landed_stays_landed = pyo.Constraint(
            [(u, t) for u in U for t in slots],
            rule=lambda m, u, t: m.landed[u, t + 1]
            == m.landed[u, t] + sum(m.land[u, c, t] for c in net.depots if (u, c, t) in m.land),
        )

        relay_by_slot: dict[tuple[int, int], list[tuple[int, int, int, int]]] = {}
        for a in relay_arcs:
            relay_by_slot.setdefault((a[0], a[3]), []).append(a)

        def battery_spends(m: Any, u: int, t: int) -> Any:
            flown = [a for c in net.reach[u][t - 1] for a in out_arcs[(u, c, t)]]
            spent = sum(net.cost[(a[1], a[2])] * m.y[a] for a in flown)
            spent += sum(net.relay_extra[(a[1], a[2])] * m.ys[a]
                         for a in relay_by_slot.get((u, t), []))
            return m.e[u, t + 1] == m.e[u, t] - spent

        m.battery_spends = pyo.Constraint([(u, t) for u in U for t in slots], rule=battery_spends)
        m.battery_covers_reserve = pyo.Constraint(
            [(u, t) for u in U for t in range(2, T + 2)],
            rule=lambda m, u, t: m.e[u, t]
            >= sum(net.reserve[c] * m.x[u, c, t] for c in net.reach[u][t - 1]),
        )
        m.relay_needs_arc = pyo.Constraint(relay_arcs, rule=lambda m, *a: m.ys[a] <= m.y[a])
        m.relay_needs_schedule = pyo.Constraint(
            relay_arcs, rule=lambda m, u, c, c2, t: m.ys[u, c, c2, t] <= sched_of(u, t)
        )
        m.relay_when_both = pyo.Constraint(
            relay_arcs,
            rule=lambda m, u, c, c2, t: m.ys[u, c, c2, t] >= m.y[u, c, c2, t] + sched_of(u, t) - 1,
        )
        m.schedule_needs_coverage = pyo.Constraint(
            sched_at,
            rule=lambda m, u, d, t: m.s[u, d, t]
            <= sum(m.x[u, c, t] for c in net.covers[d] & net.reach[u][t - 1]),
        )
        # One schedule per UAV and slot, and only in a slot where it flies an arc: a UAV that
        # lands in slot t delivers nothing in t (see the module docstring).
        m.schedule_needs_a_flight_arc = pyo.Constraint(
            [(u, t) for u in U for t in slots],
            rule=lambda m, u, t: sched_of(u, t)
            <= sum(m.y[a] for c in net.reach[u][t - 1] for a in out_arcs[(u, c, t)]),
        )
        m.delivery_needs_schedule = pyo.Constraint(
            [(d, t) for d in D for t in range(1, T)],
            rule=lambda m, d, t: m.delivered[d, t]
            <= sum(m.s[u, d, t] for u in U if (u, d, t) in m.s),
        )
        m.one_age_level = pyo.Constraint(
            [(d, t) for d in D for t in slots],
            rule=lambda m, d, t: sum(m.a[d, t, k] for k in range(1, net.levels[t - 1] + 1)) == 1,
        )
        m.age_resets_on_delivery = pyo.Constraint(
            [(d, t) for d in D for t in range(1, T)],
            rule=lambda m, d, t: m.a[d, t + 1, 1] == m.delivered[d, t],
        )
        m.age_grows_without_delivery = pyo.Constraint(
            [(d, t, k) for (d, t, k) in levels_at if t < T],
            rule=lambda m, d, t, k: m.a[d, t + 1, min(k + 1, inst.aoi_max)]
            >= m.a[d, t, k] - m.delivered[d, t],
        )

        # --- objective: sum_t sum_d theta_d A_d(t) (reported divided by T)
        m.weighted_age = pyo.Objective(
            expr=sum(net.weights[d] * k * m.a[d, t, k] for (d, t, k) in levels_at),
            sense=pyo.minimize,
        )

        # --- solve (from the warm-start plan's solution when there is one)
        start = warm_start_plan(inst, self.warm_start)
        val = solution_from_plan(inst, net, start) if start is not None else None
        if val is not None:
            for name in val:
                var = getattr(m, name)
                for idx in var:
                    var[idx].set_value(val[name].get(idx, 0), skip_validation=True)
        limit = DEFAULT_TIME_LIMIT_S if time_limit_s is None else float(time_limit_s)
        built_s = time.perf_counter() - t_start  # the model and its warm start
        # The root bound: the fleet bound first (the LP root of this model is weak at scale)
        pbound = problem_bound(inst, limit) if self.root_bound else None
        if limit - (time.perf_counter() - t_start) < TRANSLATE_FACTOR * built_s:
            # Translating the Pyomo model into HiGHS (`set_instance`) would end past the limit
            # (it cannot be interrupted): stop here with what there is, and say so.
            meta: dict[str, Any] = {"engine": "highs", "termination": "not started"}
            meta["bound"] = merge_bounds(meta, None, "highs", pbound)
            out = self.result(inst, net, ix, None, start, val, meta["bound"], "timeout", meta)
            out.meta["message"] = (
                f"building the model took {built_s:.1f} s of the {limit:g} s limit and its "
                f"translation into HiGHS takes about {TRANSLATE_FACTOR:g}x that: HiGHS did not "
                "run; the plan is " + ("the warm start" if start is not None else "all-hover"))
            return SolveResult(out.plan, status="timeout", meta=out.meta)
        opt = Highs()
        opt.config.warmstart = start is not None
        opt.config.mip_gap = self.mip_gap
        opt.config.load_solution = False
        opt.highs_options = {"threads": self.threads, "random_seed": int(seed) % (2**31),
                             "mip_abs_gap": 1e-6}
        # Translating the Pyomo model into HiGHS takes as long as building it on large models:
        # do it first, so that the time limit handed to HiGHS is what is left of the budget.
        opt.set_instance(m)
        for flag in ("check_for_new_or_removed_constraints", "check_for_new_or_removed_vars",
                     "check_for_new_or_removed_params", "check_for_new_objective",
                     "update_constraints", "update_vars", "update_params",
                     "update_named_expressions", "update_objective"):
            setattr(opt.update_config, flag, False)  # nothing changes between set and solve
        opt.config.time_limit = engine_seconds(limit, t_start)
        res = opt.solve(m)
        has = res.best_feasible_objective is not None and math.isfinite(
            res.best_feasible_objective
        )
        proven = res.termination_condition == TerminationCondition.optimal
        objective = res.best_feasible_objective / T if has else None
        bnd = res.best_objective_bound
        bound = bnd / T if bnd is not None and math.isfinite(bnd) else None
        meta: dict[str, Any] = {}
        bound = merge_bounds(meta, bound, "highs", pbound)
        if proven and objective is not None:
            bound = objective if bound is None else min(bound, objective)
        status, gap = status_from(objective, bound, proven)
        meta.update({
            "objective": objective,
            "bound": bound,
            "gap": gap,
            "engine": "highs",
            "termination": str(res.termination_condition.name),
            "n_vars": int(m.nvariables()),
            "n_constraints": int(m.nconstraints()),
        })

        # --- extract
        if has:
            res.solution_loader.load_vars()
        chosen = (lambda var, i: pyo.value(getattr(m, var)[i]) > 0.5) if has else None
        return self.result(inst, net, ix, chosen, start, val, bound, status, meta)
