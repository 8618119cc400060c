"""Tour planner: cover the devices with few cells, route the UAVs through them with OR-Tools,
and fly the tours over and over with max-age scheduling (the classical answer to AoI
patrolling; strong when coverage radii are small and the UAVs must travel)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from aoibench.problem import FLYING, Instance, SimState
from aoibench.problem.geometry import cell_distance, set_distance
from aoibench.problem.schedule import schedule_by_index, weighted_age
from aoibench.solvers.base import Solver, SolveResult
from aoibench.solvers.common import Deadline, timed_rollout
from aoibench.solvers.greedy import (
    GridTables,
    cell_value,
    choose_moves,
    goal_distance,
    grid_tables,
    next_cells,
    pick_targets,
    post_slot_age,
)

METAHEURISTICS = ("greedy-descent", "guided-local-search")
FIRST_SOLUTION_S = 0.1  # budget of the routing's cheapest-arc first solution (seconds)


@dataclass(frozen=True)
class Stop:
    """One tour stop: a cell that covers every device assigned to it."""

    cell: int
    devices: tuple[int, ...]  # 0-based device indices served at this stop


def cover_stops(inst: Instance) -> list[Stop]:
    """Greedy weighted set cover of the devices by cells: repeatedly take the cell covering the
    most uncovered weight; ties go to the cell nearest a depot (a cheaper way home), then
    nearest the BS (less relay energy), then the lowest index."""
    tb = inst.tables
    bs = np.hypot(tb.cell_xy[:, 0], tb.cell_xy[:, 1])
    # the tie keys never change: rank the cells by them once, then each round's pick is the
    # first cell of largest gain in that order
    rank = np.lexsort((np.arange(inst.n_cells), bs, tb.home))
    cover, weights = tb.cover[rank], tb.weights
    uncovered = np.ones(inst.n_devices, dtype=bool)
    gain = cover @ weights
    stops = []
    while uncovered.any():
        r = int(np.argmax(gain))  # the first maximum: the tie rule above
        cell = int(rank[r])
        served = uncovered & tb.cover[cell]
        stops.append(Stop(cell, tuple(int(d) for d in np.flatnonzero(served))))
        uncovered &= ~served
        # only cells covering a served device lose gain; recompute theirs from what is left
        # (a fresh sum, not a running difference, so the gains stay exact sums)
        hit = np.flatnonzero(cover[:, served].any(axis=1))
        gain[hit] = cover[hit][:, uncovered] @ weights[uncovered]
    return stops


def split_stops(stops: list[Stop], n_uav: int) -> list[Stop]:
    """Split the largest stops in two until every UAV can get one (a single cell that covers
    every device would otherwise leave all but one UAV idle); halves keep the cell."""
    stops = list(stops)
    while stops and len(stops) < n_uav:
        k = max(range(len(stops)), key=lambda i: (len(stops[i].devices), -i))
        s = stops[k]
        if len(s.devices) < 2:
            break
        half = len(s.devices) // 2
        stops[k : k + 1] = [Stop(s.cell, s.devices[:half]), Stop(s.cell, s.devices[half:])]
    return stops


def first_solution(routing: Any, params: Any, strategy: int, budget_s: float) -> Any:
    """The routing's first solution by `strategy` within `budget_s` seconds (None if none)."""
    from ortools.constraint_solver import pywrapcp

    first = pywrapcp.DefaultRoutingSearchParameters()
    first.CopyFrom(params)
    first.first_solution_strategy = strategy
    first.solution_limit = 1
    first.time_limit.FromMilliseconds(max(1, int(budget_s * 1000)))
    return routing.SolveWithParameters(first)


def nearest_start_routes(transit: np.ndarray, n_u: int) -> list[list[int]]:
    """A cheap start for the routing search on many stops: each stop goes to the UAV whose
    start node is nearest (ties: the lowest UAV), a UAV left without one takes the stop nearest
    its start from the UAV with most, and each UAV visits its stops nearest-first from its
    start. `transit` is route_stops' [stops + U, stops + U] matrix (start nodes last)."""
    n_s = transit.shape[0] - n_u
    owner = transit[n_s:, :n_s].argmin(axis=0) if n_s else np.zeros(0, dtype=np.int64)
    routes = [list(np.flatnonzero(owner == u)) for u in range(n_u)]
    for u in range(n_u):
        if not routes[u] and n_s >= n_u:
            donor = max(range(n_u), key=lambda v: (len(routes[v]), -v))
            k = min(routes[donor], key=lambda k: (transit[n_s + u, k], k))
            routes[donor].remove(k)
            routes[u].append(k)
    out = []
    for u, mine in enumerate(routes):
        order, here, left = [], n_s + u, set(int(k) for k in mine)
        while left:
            here = min(left, key=lambda k: (transit[here, k], k))
            order.append(here)
            left.remove(here)
        out.append(order)
    return out


def route_stops(
    inst: Instance,
    gt: GridTables,
    stops: list[Stop],
    *,
    search_s: float,
    metaheuristic: str,
    span_cost: int,
) -> tuple[list[list[int]], dict[str, Any]]:
    """One closed route per UAV from its start depot through its stops, by the OR-Tools
    routing solver (`gt` is unused: the legs come from `geometry.set_distance`). Arc i -> j
    costs the fewest moves from stop i's cover set (the cells that cover all its devices) to
    stop j's, plus the slots spent at stop i (one per device after the first); a span cost on
    the route lengths balances the UAVs, since the longest cycle sets the ages. Returns the
    stop order of each UAV and metadata."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    n_s, n_u = len(stops), inst.n_uav
    cover = inst.tables.cover
    # A UAV serves a stop from any cell covering all its devices, so legs run between those
    # sets (the nearest pair of cells), not between the stop cells.
    sets = [cover[:, list(s.devices)].all(axis=1) for s in stops]
    for c in inst.tables.start_cell:
        sets.append(np.arange(inst.n_cells) == c)
    to_set = set_distance(inst, np.stack(sets, axis=1)).T  # [nodes, C], O(C) per node
    gap = np.stack([to_set[:, m].min(axis=1) for m in sets], axis=1)  # [nodes, nodes]
    service = [len(s.devices) - 1 for s in stops] + [0] * n_u
    transit = gap + np.asarray(service)[:, None]
    depots = list(range(n_s, n_s + n_u))

    def build() -> tuple[Any, Any]:
        manager = pywrapcp.RoutingIndexManager(n_s + n_u, n_u, depots, depots)
        routing = pywrapcp.RoutingModel(manager)
        # Matrix and vector transits live in C++: no Python callback per arc evaluation (the
        # search makes hundreds of thousands), the same costs as a callback reading them.
        cb = routing.RegisterTransitMatrix(transit.astype(np.int64).tolist())
        routing.SetArcCostEvaluatorOfAllVehicles(cb)
        routing.AddDimension(cb, 0, int(transit.sum()) + 1, True, "slots")
        routing.GetDimensionOrDie("slots").SetGlobalSpanCostCoefficient(span_cost)
        if n_s >= n_u:
            # every_uav_has_a_stop: an idle UAV is wasted battery (a span cost alone may not
            # see it when stops share a cell and each extra route adds its depot legs).
            visits = routing.RegisterUnaryTransitVector([1] * n_s + [0] * n_u)
            routing.AddDimension(visits, 0, n_s, True, "visits")
            for u in range(n_u):
                routing.GetDimensionOrDie("visits").CumulVar(routing.End(u)).SetMin(1)
        return manager, routing

    manager, routing = build()
    FS = routing_enums_pb2.FirstSolutionStrategy  # noqa: N806 (the enum's own name)
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = FS.PATH_CHEAPEST_ARC
    meta_enum = routing_enums_pb2.LocalSearchMetaheuristic
    params.local_search_metaheuristic = (
        meta_enum.GUIDED_LOCAL_SEARCH
        if metaheuristic == "guided-local-search"
        else meta_enum.GREEDY_DESCENT
    )
    # The first solution on its own, with a short budget: with many stops the cheapest-arc
    # construction can get stuck backtracking on every-UAV-has-a-stop for the whole search
    # time. Then a fresh model (a failed search leaves its model unusable) starts from a
    # cheapest-insertion solution, which does not backtrack, or from a round-robin deal of
    # the stops; the local search runs from whichever start, for the rest of the budget.
    clock = time.perf_counter()
    how = "or-tools"
    start = first_solution(routing, params, FS.PATH_CHEAPEST_ARC, min(search_s, FIRST_SOLUTION_S))
    if start is None:
        how = "or-tools from cheapest insertion"
        manager, routing = build()
        start = first_solution(routing, params, FS.LOCAL_CHEAPEST_INSERTION,
                               max(0.0, search_s - (time.perf_counter() - clock)) / 2)
    if start is None:
        how = "or-tools from nearest-start routes"
        manager, routing = build()
        routing.CloseModelWithParameters(params)
        start = routing.ReadAssignmentFromRoutes(
            [[manager.NodeToIndex(k) for k in r] for r in nearest_start_routes(transit, n_u)],
            True)
    left = search_s - (time.perf_counter() - clock)
    params.time_limit.FromMilliseconds(max(1, int(left * 1000)))
    sol = routing.SolveFromAssignmentWithParameters(start, params) if start else None
    if sol is None:  # never seen on these sizes; deal the stops round-robin instead
        routes = [list(range(u, n_s, n_u)) for u in range(n_u)]
        meta: dict[str, Any] = {"routing": "round-robin"}
    else:
        routes = []
        for u in range(n_u):
            idx, order = routing.Start(u), []
            while not routing.IsEnd(idx):
                node = manager.IndexToNode(idx)
                if node < n_s:
                    order.append(node)
                idx = sol.Value(routing.NextVar(idx))
            routes.append(order)
        meta = {"routing": how, "routing_objective": int(sol.ObjectiveValue())}
    meta["cycle_slots"] = [
        int(sum(transit[r[k], r[(k + 1) % len(r)]] for k in range(len(r)))) if r else 0
        for r in routes
    ]
    return routes, meta


class Tour(Solver):
    """Cyclic patrol tours through cover cells, flown with max-age scheduling.

    Planning (once per instance):
    1. stops: a greedy weighted set cover of the devices by cells (`cover_stops`), the
       largest stops split until there is one per UAV (`split_stops`);
    2. routes: the OR-Tools routing solver gives each UAV a closed route from its start depot
       through its stops (`route_stops`), balanced by a span cost on the route lengths; the
       search runs `search_s` seconds at most (default 0.3; and until half of `time_limit_s`),
       from the cheapest-arc first solution, or, when that is not found within
       `FIRST_SOLUTION_S` (many stops), from a cheapest-insertion one (`meta["routing"]`).

    Flying (closed loop, turned into a plan by `common.timed_rollout`, which keeps to the time
    limit): every slot each UAV
    schedules the covered device of largest weighted age (`problem.schedule`) and
    moves (`greedy.choose_moves`) towards the cells that cover every device of its current
    stop not yet delivered, flying rather than hovering inside that set. When a stop's
    devices are all delivered it moves on to the next stop of its cycle, round and round,
    passing over a stop none of whose devices is due (a device is due when its age exceeds
    `skip_fresh` times the cycle's length: one served on the way or by another UAV is not).

    Battery: a stop the UAV could not reach while keeping the reserve the safety rule demands
    at arrival is skipped; with no such stop left the UAV chases the most urgent reachable
    device (as `greedy-max-age`), and no move it takes ever trips the safety rule, so it walks
    home when its battery requires and lands on a depot once it cannot leave it. Deterministic
    with the default greedy-descent search where it ends at a local optimum within the limit
    (every instance of `instances/`, in milliseconds; with a hundred stops and more the budget
    may stop it first, and `metaheuristic="guided-local-search"` always searches until the
    limit: the plan then depends on the machine's speed).
    """

    name: ClassVar[str] = "tour"
    summary: ClassVar[str] = "OR-Tools routing tour through cover cells, max-age scheduling"
    family: ClassVar[str] = "classical"
    option_types: ClassVar[dict[str, type | tuple[type, ...]] | None] = {
        "search_s": float, "metaheuristic": str, "span_cost": int, "skip_fresh": float}

    def __init__(
        self,
        *,
        search_s: float = 0.3,
        metaheuristic: str = "greedy-descent",
        span_cost: int = 100,
        skip_fresh: float = 0.5,
    ) -> None:
        if metaheuristic not in METAHEURISTICS:
            raise ValueError(f"metaheuristic must be one of {METAHEURISTICS}")
        super().__init__(search_s=search_s, metaheuristic=metaheuristic, span_cost=span_cost,
                         skip_fresh=skip_fresh)
        self.skip_fresh = float(skip_fresh)
        self.search_s = float(search_s)
        self.metaheuristic = metaheuristic
        self.span_cost = int(span_cost)

    def warm_up(self) -> None:
        """The OR-Tools routing modules `route_stops` imports and their default search
        parameters (nothing about an instance)."""
        from ortools.constraint_solver import pywrapcp, routing_enums_pb2  # noqa: F401

        pywrapcp.DefaultRoutingSearchParameters()

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        clock = Deadline(time_limit_s)
        tb = inst.tables
        gt = grid_tables(inst)
        stops = split_stops(cover_stops(inst), inst.n_uav)
        # at most half the limit, counted from the start of the solve (the tables and the
        # set cover come out of it too)
        search_s = self.search_s if time_limit_s is None else min(
            self.search_s, max(0.0, 0.5 * time_limit_s - clock.elapsed()))
        if stops:
            routes, meta = route_stops(inst, gt, stops, search_s=search_s,
                                       metaheuristic=self.metaheuristic,
                                       span_cost=self.span_cost)
        else:
            routes, meta = [[] for _ in range(inst.n_uav)], {"routing": "no devices"}
        stop_mask = np.zeros((len(stops), inst.n_devices), dtype=bool)
        for k, s in enumerate(stops):
            stop_mask[k, list(s.devices)] = True
        # The cells covering a device (a disc, a small part of the grid): any cell covering
        # all of a stop's devices is among those of each one, so a stop's cell set is found
        # and measured without a pass over the grid.
        dev_cells: dict[int, np.ndarray] = {}

        def cells_of(d: int) -> np.ndarray:
            if d not in dev_cells:
                dev_cells[d] = np.flatnonzero(tb.cover[:, d])
            return dev_cells[d]

        n_u, d = inst.n_uav, inst.n_devices
        cycle = meta.get("cycle_slots", [0] * n_u)
        # A device younger than this needs no visit yet (it was served on the way, or by
        # another UAV): its stop is skipped when nothing else there is due.
        fresh = [max(1, int(self.skip_fresh * c)) for c in cycle]
        ptr = [0] * n_u  # position of each UAV in its route (batch 1: a plan is one rollout)
        pending = [stop_mask[r[0]].copy() if r else np.zeros(d, bool) for r in routes]

        def reachable(devices: np.ndarray, pos: int, energy: int) -> np.ndarray | None:
            """The cells covering all `devices`, or None when the UAV at `pos` cannot get
            to one with the reserve the safety rule wants on arrival."""
            devs = np.flatnonzero(devices)
            cand = cells_of(int(min(devs, key=lambda k: len(cells_of(int(k))))))
            cells = cand[tb.cover[cand][:, devs].all(axis=1)]
            if (gt.fly_cost * cell_distance(inst, pos, cells) + tb.reserve[cells]).min() > energy:
                return None
            return cells

        def next_stop(u: int, post_age: np.ndarray, pos: int, energy: int
                      ) -> tuple[int, np.ndarray, np.ndarray] | None:
            """The next stop of u's cycle with a device due that the battery reaches; failing
            that, the next reachable one with a device not delivered right now; else None.
            Returns (steps ahead, its devices to serve, the cells covering them)."""
            r = routes[u]
            for threshold in (fresh[u], 1):
                for step in range(1, len(r) + 1):
                    devs = stop_mask[r[(ptr[u] + step) % len(r)]] & (post_age > threshold)
                    if devs.any() and (cells := reachable(devs, pos, energy)) is not None:
                        return step, devs, cells
            return None

        def policy(state: SimState) -> tuple[np.ndarray, np.ndarray]:
            sched = schedule_by_index(inst, state, weighted_age(inst, state))
            post_age = post_slot_age(inst, state, sched)[0]
            post = tb.weights[None, :] * post_age[None, :]
            nxt = next_cells(inst, state)  # [1, U, V]
            goal = np.zeros(nxt.shape, dtype=np.int64)
            free = []
            for u, r in enumerate(routes):
                if not r or state.mode[0, u] != FLYING:
                    free.append(u)
                    continue
                pos, energy = int(state.pos[0, u]), int(state.energy[0, u])
                pending[u] &= post_age > 1  # drop what this slot delivers
                cells = reachable(pending[u], pos, energy) if pending[u].any() else None
                if cells is None:
                    found = next_stop(u, post_age, pos, energy)
                    if found is None:  # no stop left within the battery: chase like greedy
                        pending[u][:] = False
                        free.append(u)
                        continue
                    step, pending[u], cells = found
                    ptr[u] = (ptr[u] + step) % len(r)
                goal[0, u] = cell_distance(inst, nxt[0, u][:, None], cells[None, :]).min(axis=1)
            if free:
                busy = np.zeros((1, d), dtype=bool)
                for u in range(n_u):
                    if u not in free:
                        busy[0] |= pending[u]
                targets = pick_targets(inst, gt, state, post, busy, uavs=free)
                chase = goal_distance(gt, nxt, targets)
                goal[0, free] = chase[0, free]
            value = cell_value(inst, post, nxt)
            return choose_moves(inst, state, sched, goal, value), sched

        meta.update(stops=len(stops), routes=[[stops[k].cell for k in r] for r in routes])
        return timed_rollout(inst, self.name, policy, clock, meta)
