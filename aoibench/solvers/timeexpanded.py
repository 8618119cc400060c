"""The time-expanded network of P1 that `milp`, `cpsat` and `lns` share.

`Network` (reachable cells per UAV and slot, arcs, costs, coverage), `index_sets` (the model's
index sets), the mapping between plans and model solutions (`plan_from_solution`,
`solution_from_plan`, argued in `aoibench.solvers.milp`'s docstring: every simulated trajectory
is a solution of the model and every solution a plan with the same ages), the warm start,
the size check and the status rule, and `TimeExpandedSolver`, the base class of the exact
solvers.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from aoibench.problem import Instance, Plan, make_plan
from aoibench.solvers.base import NotApplicable, Solver, SolveResult

DEFAULT_TIME_LIMIT_S = 600.0  # when the caller gives none: an exact solver never hangs


@dataclass(frozen=True)
class Network:
    """The data of the model: reachable cells per UAV and slot, arcs, costs, coverage."""

    slots: int  # T
    uavs: tuple[int, ...]
    devices: tuple[int, ...]  # 0-based device indices
    reach: tuple[tuple[frozenset[int], ...], ...]  # reach[u][t-1]: cells possible at slot t
    arcs: dict[int, tuple[int, ...]]  # cell -> distinct next cells of the allowed moves
    move_of_arc: dict[tuple[int, int], int]  # (c, c') -> lowest move flying it
    depots: frozenset[int]
    start: tuple[int, ...]  # start cell per UAV
    cost: dict[tuple[int, int], int]  # (c, c') -> quanta without a schedule
    relay_extra: dict[tuple[int, int], int]  # (c, c') -> extra quanta when scheduling
    reserve: dict[int, int]
    covers: dict[int, frozenset[int]]  # device -> cells covering it
    weights: tuple[float, ...]
    battery: int
    levels: tuple[int, ...]  # levels[t-1] = number of age levels at slot t: min(t, A_max)

    def n_variables(self) -> int:
        """Variables of the model (for the size check; schedules counted for every device)."""
        u, d, horizon = len(self.uavs), len(self.devices), self.slots
        x = sum(len(r) for ru in self.reach for r in ru)
        flown = [(c, c2) for ru in self.reach for r in ru[:-1] for c in r for c2 in self.arcs[c]]
        ys = sum(1 for a in flown if self.relay_extra[a] > 0)
        land = sum(len(r & self.depots) for ru in self.reach for r in ru[:-1])
        return (x + len(flown) + ys + land + 2 * u * (horizon + 1) + u * d * horizon
                + d * (horizon - 1) + d * sum(self.levels))


def build_network(inst: Instance, *, with_reach: bool = True) -> Network:
    """The model's data; `with_reach=False` leaves `reach` empty (U x T sets of cells: what a
    caller that builds its own windows, like `lns`, neither needs nor can afford on a big
    grid)."""
    tb = inst.tables
    horizon = inst.horizon
    dirs = inst.directions
    arcs: dict[int, tuple[int, ...]] = {}
    move_of_arc: dict[tuple[int, int], int] = {}
    cost: dict[tuple[int, int], int] = {}
    relay_extra: dict[tuple[int, int], int] = {}
    for c in range(inst.n_cells):
        nxt: list[int] = []
        for v in range(dirs):
            c2 = int(tb.move_next[c, v])
            if c2 not in nxt:
                nxt.append(c2)
                move_of_arc[(c, c2)] = v
            moved = int(c2 != c)
            cost[(c, c2)] = int(tb.cost[c, moved, 0])
            relay_extra[(c, c2)] = int(tb.cost[c, moved, 1] - tb.cost[c, moved, 0])
        arcs[c] = tuple(nxt)
    reach = []
    for u in range(inst.n_uav if with_reach else 0):
        layer = frozenset({int(tb.start_cell[u])})
        ru = [layer]
        for _ in range(horizon):
            layer = frozenset(c2 for c in layer for c2 in arcs[c])
            ru.append(layer)
        reach.append(tuple(ru))
    covers = {
        d: frozenset(int(c) for c in np.flatnonzero(tb.cover[:, d]))
        for d in range(inst.n_devices)
    }
    return Network(
        slots=horizon,
        uavs=tuple(range(inst.n_uav)),
        devices=tuple(range(inst.n_devices)),
        reach=tuple(reach),
        arcs=arcs,
        move_of_arc=move_of_arc,
        depots=frozenset(int(c) for c in tb.depot_cell),
        start=tuple(int(c) for c in tb.start_cell),
        cost=cost,
        relay_extra=relay_extra,
        reserve={c: int(tb.reserve[c]) for c in range(inst.n_cells)},
        covers=covers,
        weights=tuple(float(w) for w in tb.weights),
        battery=int(inst.quanta),
        levels=tuple(min(t, inst.aoi_max) for t in range(1, horizon + 1)),
    )


def plan_from_solution(
    inst: Instance,
    solver: str,
    net: Network,
    arc_taken: dict[tuple[int, int], tuple[int, int] | None],
    scheduled: dict[tuple[int, int], int],
) -> Plan:
    """Plan from the chosen arcs: arc_taken[(u, t)] = (c, c') or None (landing or landed:
    hover with no schedule, see the module docstring); scheduled[(u, t)] = device + 1 or 0."""
    moves = np.zeros((net.slots, len(net.uavs)), dtype=np.int64)
    sched = np.zeros_like(moves)
    for (u, t), arc in arc_taken.items():
        if arc is not None:
            moves[t - 1, u] = net.move_of_arc[arc]
            sched[t - 1, u] = scheduled.get((u, t), 0)
    return make_plan(inst, solver, moves, sched)


def warm_start_plan(inst: Instance, source: str | None) -> Plan | None:
    """The plan to start the search from: solver `source` (e.g. "greedy-max-age") when given
    and applicable, else None. Any plan is a valid start: the model holds every simulated
    trajectory (module docstring)."""
    if not source:
        return None
    from aoibench.solvers.registry import make_solver

    try:
        solver = make_solver(source)
        if solver.applicable(inst) is not None:
            return None
        return solver.solve(inst, seed=0).plan
    except Exception:  # noqa: BLE001 - a broken warm start must not break the exact solver
        return None


def solution_from_plan(inst: Instance, net: Network, plan: Plan) -> dict[str, dict[Any, int]]:
    """Values of the model's variables (those equal to 1, and every e) for the simulated
    trajectory of `plan`, following the first half of the module docstring's argument:
    forced returns are arcs, a landing is the landing arc, schedules that deliver nothing are
    dropped (the model's battery is then only higher)."""
    from aoibench.problem import LANDED
    from aoibench.problem.scoring import simulate_plan

    tr = simulate_plan(inst, plan)
    horizon = net.slots
    val: dict[str, dict[Any, int]] = {k: {} for k in
                                     ("x", "y", "ys", "land", "landed", "e", "s", "delivered", "a")}
    for u in net.uavs:
        energy = net.battery
        val["e"][(u, 1)] = energy
        for t in range(1, horizon + 2):
            mode, c = int(tr.mode[0, t - 1, u]), int(tr.pos[0, t - 1, u])
            if mode == LANDED:
                val["landed"][(u, t)] = 1
            else:
                val["x"][(u, c, t)] = 1
            if t > horizon:
                break
            if mode != LANDED and int(tr.mode[0, t, u]) == LANDED:
                val["land"][(u, c, t)] = 1
            elif mode != LANDED:
                c2 = int(tr.pos[0, t, u])
                val["y"][(u, c, c2, t)] = 1
                w = int(tr.schedule[0, t - 1, u])
                sched = w != 0 and not bool(tr.out_of_coverage[0, t - 1, u])
                if sched:
                    val["s"][(u, w - 1, t)] = 1
                energy -= net.cost[(c, c2)]
                if sched and net.relay_extra[(c, c2)] > 0:
                    val["ys"][(u, c, c2, t)] = 1
                    energy -= net.relay_extra[(c, c2)]
            val["e"][(u, t + 1)] = energy
    for d in net.devices:
        for t in range(1, horizon + 1):
            val["a"][(d, t, int(tr.age[0, t - 1, d]))] = 1
            if t < horizon and tr.delivered[0, t - 1, d]:
                val["delivered"][(d, t)] = 1
    return val


Arc = tuple[int, int, int, int]  # (u, c, c', t)


@dataclass(frozen=True)
class IndexSets:
    """The index sets of the model, shared by `milp` and `cpsat` (built from a `Network`)."""

    cells_at: list[tuple[int, int, int]]  # (u, c, t): c reachable by u at the start of slot t
    arcs_at: list[Arc]  # moves of u from c to c' in slot t (c' = c: hovering)
    relay_arcs: list[Arc]  # arcs on which scheduling costs extra quanta
    lands_at: list[tuple[int, int, int]]  # (u, c, t): u may land on depot c in slot t
    sched_at: list[tuple[int, int, int]]  # (u, d, t): u may cover device d in slot t
    levels_at: list[tuple[int, int, int]]  # (d, t, k): A_d(t) = k is possible
    in_arcs: dict[tuple[int, int, int], list[Arc]]  # arcs into (u, c', t + 1)
    out_arcs: dict[tuple[int, int, int], list[Arc]]  # arcs out of (u, c, t)


def index_sets(net: Network) -> IndexSets:
    T, U, D = net.slots, net.uavs, net.devices
    slots = range(1, T + 1)
    cells_at = [(u, c, t) for u in U for t in range(1, T + 2) for c in net.reach[u][t - 1]]
    arcs_at = [
        (u, c, c2, t) for u in U for t in slots for c in net.reach[u][t - 1]
        for c2 in net.arcs[c]
    ]
    in_arcs: dict[tuple[int, int, int], list[Arc]] = {}
    out_arcs: dict[tuple[int, int, int], list[Arc]] = {}
    for a in arcs_at:
        u, c, c2, t = a
        out_arcs.setdefault((u, c, t), []).append(a)
        in_arcs.setdefault((u, c2, t + 1), []).append(a)
    return IndexSets(
        cells_at=cells_at,
        arcs_at=arcs_at,
        relay_arcs=[a for a in arcs_at if net.relay_extra[(a[1], a[2])] > 0],
        lands_at=[(u, c, t) for u in U for t in slots for c in net.reach[u][t - 1]
                  if c in net.depots],
        sched_at=[(u, d, t) for u in U for d in D for t in slots
                  if net.covers[d] & net.reach[u][t - 1]],
        levels_at=[(d, t, k) for d in D for t in slots
                   for k in range(1, net.levels[t - 1] + 1)],
        in_arcs=in_arcs,
        out_arcs=out_arcs,
    )


def model_size(inst: Instance) -> int:
    """`build_network(inst).n_variables()`, counted from the instance's tables without building
    the network (milliseconds where the build takes seconds to minutes at 41 x 41).

    `build_network`'s reach layers grow (hovering is a move): cell c is in layer k (k moves,
    the start of slot k + 1) of a UAV iff its distance d(c) in moves from the UAV's start is
    <= k. So c is counted in max(0, T + 1 - d(c)) of the T + 1 state layers and in
    max(0, T - d(c)) of the T arc layers, with its distinct arcs (the distinct cells its moves
    reach), those of them on which a schedule costs extra, and the landing arc on a depot."""
    tb = inst.tables
    horizon, nc, dirs = inst.horizon, inst.n_cells, inst.directions
    move_next = np.asarray(tb.move_next[:, :dirs], dtype=np.int64)
    nxt_sorted = np.sort(move_next, axis=1)
    distinct = np.ones_like(nxt_sorted, dtype=bool)
    distinct[:, 1:] = nxt_sorted[:, 1:] != nxt_sorted[:, :-1]
    n_arcs = distinct.sum(axis=1)
    cost = np.asarray(tb.cost, dtype=np.int64)
    extra = cost[:, :, 1] - cost[:, :, 0]  # [C, moved]
    moved = nxt_sorted != np.arange(nc)[:, None]
    n_relay = (distinct & (np.take_along_axis(extra, moved.astype(np.int64), axis=1) > 0)
               ).sum(axis=1)
    depot = np.zeros(nc, dtype=bool)
    depot[np.asarray(tb.depot_cell, dtype=np.int64)] = True
    starts, count = np.unique(np.asarray(tb.start_cell, dtype=np.int64), return_counts=True)
    x = flown = ys = land = 0
    for start, k in zip(starts, count, strict=True):
        dist = np.full(nc, horizon + 1, dtype=np.int64)
        dist[start] = 0
        frontier = np.array([start])
        step = 0
        while frontier.size and step < horizon:
            step += 1
            nb = np.unique(move_next[frontier].ravel())
            nb = nb[dist[nb] > horizon]
            dist[nb] = step
            frontier = nb
        states = np.maximum(0, horizon + 1 - dist)
        arcs = np.maximum(0, horizon - dist)
        x += int(k) * int(states.sum())
        flown += int(k) * int(arcs @ n_arcs)
        ys += int(k) * int(arcs @ n_relay)
        land += int(k) * int(arcs[depot].sum())
    u, d = inst.n_uav, inst.n_devices
    levels = sum(min(t, inst.aoi_max) for t in range(1, horizon + 1))
    return (x + flown + ys + land + 2 * u * (horizon + 1) + u * d * horizon
            + d * (horizon - 1) + d * levels)


def check_size(net: Network, limit: int, who: str) -> None:
    n = net.n_variables()
    if n > limit:  # the same message as TimeExpandedSolver.applicable
        raise NotApplicable(f"{who}: model would have about {n} variables, over the limit "
                            f"max_vars={limit}")


def status_from(objective: float | None, bound: float | None, proven: bool
                ) -> tuple[str, float | None]:
    """(status, relative gap) from the incumbent and the bound; `optimal` only when proven.
    The gap is None when there is no incumbent or no finite bound (kept JSON-clean)."""
    if objective is None:
        return "timeout", None
    if bound is None or not math.isfinite(bound):
        return "feasible", None
    gap = max(0.0, objective - bound) / max(abs(objective), 1e-12)
    return ("optimal" if proven else "feasible"), gap


class TimeExpandedSolver(Solver):
    """What `milp` and `cpsat` share: the model is refused when it would exceed `max_vars`."""

    @classmethod
    def uses_solvers(cls, options: dict[str, Any]) -> list[str]:
        """The warm-start solver (`warm_start`, default the constructor's), when there is one."""
        import inspect

        param = inspect.signature(cls.__init__).parameters.get("warm_start")
        default = param.default if param is not None else None
        start = options.get("warm_start", default)
        return [start] if isinstance(start, str) and start else []

    max_vars: int
    warm_start: str | None

    def warm_up(self) -> None:
        """The problem bound's module (`problem_bound`) and the warm-start solver's own
        warm-up; a warm start that fails to load is left to the solve, which goes on without
        it (`warm_start_plan`). Subclasses add their engine's imports."""
        import aoibench.problem.bounds  # noqa: F401 - imported here, before any clock

        if not self.warm_start:
            return
        from aoibench.solvers.registry import make_solver

        try:
            make_solver(self.warm_start).warm_up()
        except Exception:  # noqa: BLE001 - a broken warm start must not break the exact solver
            return

    def applicable(self, inst: Instance) -> str | None:
        """Refused when the model would exceed `max_vars`, decided from `model_size` (the
        exact count of `Network.n_variables`, without building the network)."""
        n = model_size(inst)
        if n > self.max_vars:
            return (f"{self.name}: model would have about {n} variables, over the limit "
                    f"max_vars={self.max_vars}")
        return None


    def result(
        self,
        inst: Instance,
        net: Network,
        ix: IndexSets,
        chosen: Callable[[str, tuple[int, ...]], bool] | None,
        start: Plan | None,
        start_values: dict[str, dict[Any, int]] | None,
        bound: float | None,
        status: str,
        meta: dict[str, Any],
    ) -> SolveResult:
        """Extract the plan of the engine's incumbent (`chosen(var, index)` says whether a
        binary variable `y` or `s` is 1), or return the warm start, or an all-hover placeholder
        when there is neither."""
        arc_taken: dict[tuple[int, int], tuple[int, int] | None] = {
            (u, t): None for u in net.uavs for t in range(1, net.slots + 1)
        }
        scheduled: dict[tuple[int, int], int] = {}
        if chosen is not None:
            for (u, c, c2, t) in ix.arcs_at:
                if chosen("y", (u, c, c2, t)):
                    arc_taken[(u, t)] = (c, c2)
            for (u, d, t) in ix.sched_at:
                if chosen("s", (u, d, t)) and (u, t) not in scheduled:
                    scheduled[(u, t)] = d + 1
            plan = plan_from_solution(inst, self.name, net, arc_taken, scheduled)
        elif start is not None and start_values is not None:
            # No incumbent of its own: the warm start is a solution of the model (its value
            # is its simulated score), so it is returned with the solver's bound.
            objective = float(
                sum(net.weights[d] * k for (d, _, k) in start_values["a"])
            ) / net.slots
            status, gap = status_from(objective, bound, False)
            meta.update(objective=objective, gap=gap, incumbent=f"warm start ({self.warm_start})")
            plan = make_plan(inst, self.name, start.moves, start.schedule)
        else:
            meta["message"] = "no incumbent within the time limit; the plan is all-hover"
            plan = plan_from_solution(inst, self.name, net, arc_taken, scheduled)
        return SolveResult(plan, status=status, meta=meta)


#: Share of an exact solver's time limit (at most BOUND_MAX_S) spent first on the fleet bound of
#: `aoibench.problem.bounds`: the model's own LP root is weak at paper size (the one-hot ages
#: relax to fractional levels), so the bound in meta is the better of the two.
BOUND_SHARE = 0.1
BOUND_MAX_S = 20.0


#: Below this budget the exact solvers skip the root bound: its relaxation R is held to no
#: clock (about 0.5 s on an 11x11 instance, more on a loaded machine), so a 1 s solve spent it
#: all there and overran its limit; their meta bound is then the engine's own.
ROOT_BOUND_MIN_S = 2.0


def problem_bound(inst: Instance, limit_s: float) -> tuple[float, str] | None:
    """(best lower bound on weighted_aoi, its method) within BOUND_SHARE of `limit_s`; None
    under ROOT_BOUND_MIN_S."""
    from aoibench.problem.bounds import lower_bound

    if limit_s < ROOT_BOUND_MIN_S:
        return None
    # the pair bound would take a second clock of the same length: not inside a solver limit
    lb = lower_bound(inst, time_limit_s=max(0.2, min(BOUND_MAX_S, BOUND_SHARE * limit_s)),
                     pair_s=0)
    return lb.weighted_aoi, lb.method


def engine_seconds(limit_s: float, t_start: float) -> float:
    """What the engine (CP-SAT, HiGHS) may spend of a solve started at `t_start` with limit
    `limit_s`: the rest of the limit less a reserve for reading back the solution and building
    the plan (0.1 s + 5 %), at least 0.01 s."""
    import time

    return max(0.01, limit_s - (time.perf_counter() - t_start) - (0.1 + 0.05 * limit_s))


def merge_bounds(meta: dict[str, Any], engine_bound: float | None, engine: str,
                 problem: tuple[float, str] | None) -> float | None:
    """The larger of the engine's bound and the problem bound (both valid), recorded in meta
    with where each came from; returns it."""
    meta["engine_bound"] = engine_bound
    if problem is None:
        meta["bound_source"] = engine
        return engine_bound
    meta["problem_bound"], meta["problem_bound_method"] = problem
    if engine_bound is None or problem[0] > engine_bound:
        meta["bound_source"] = problem[1]
        return problem[0]
    meta["bound_source"] = engine
    return engine_bound
