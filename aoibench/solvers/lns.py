"""`lns`: large-neighbourhood search over the time-expanded model, for instances too big for
the exact models.

Start: the best plan of the heuristic planners (`STARTS`: greedy-max-age, max-weight, whittle,
tour), by re-simulated score; they share `START_SHARE` of the time limit. Then, until the
time limit: pick one UAV u (or, in half of the windows when U >= 2, two UAVs over a window
half as long) and a window of W slots a..b in which
it flies in the incumbent, fix everything else (the other UAVs, u outside the window, u's cell
and battery at the start of slot a, its cell at the start of slot b+1) and re-optimise u's
moves and schedules inside the window with CP-SAT on the slice of the
time-expanded model of `timeexpanded.py` (cells reachable from the window's start and able to
reach its end, arcs, battery with the reserve, one covered device a slot, the exact AoI recursion
with cap inside the window, and each device's ages after the window until its next fixed
delivery as a table of its age at b+1). The window model charges the relay energy on every arc
where it costs extra (more than the plan spends, so its path never trips the safety rule) and
asks u to end the window with at least its incumbent battery; the later slots then play out as
before. Whatever the model says, a candidate replaces the incumbent only when the simulator
scores it strictly better: the model steers, the simulator judges.

Anytime: every accepted incumbent's re-simulated score is recorded with its wall time. The
search stops at the time limit (default `DEFAULT_TIME_LIMIT_S`), or earlier at a local optimum
(`patience` windows in a row proven optimal without a gain), with status `feasible` (LNS proves
nothing; `meta` has the start, the iterations, the improvements and why it stopped).
"""

from __future__ import annotations

import math
import time
from typing import Any, ClassVar

import numpy as np

from aoibench.problem import Instance, Plan, evaluate, make_plan
from aoibench.problem.anytime import AnytimeTrace
from aoibench.problem.geometry import cell_distance
from aoibench.problem.scoring import simulate_plan
from aoibench.solvers.base import Solver, SolveResult
from aoibench.solvers.common import best_start
from aoibench.solvers.timeexpanded import Network, build_network

STARTS = ("greedy-max-age", "max-weight", "whittle", "tour")
DEFAULT_TIME_LIMIT_S = 60.0
START_SHARE = 0.3  # of the time limit, for the heuristic starts together
WINDOW_ARCS = 40_000  # arc variables of one window's model at most (`max_window`)
FLYING, LANDED = 0, 2  # simulator modes


def _canonical(inst: Instance, plan: Plan) -> tuple[np.ndarray, np.ndarray]:
    """The plan with the moves the simulator applied (forced returns become voluntary moves)
    and no schedules once landed: the same trajectory, robust to a window that saves energy."""
    tr = simulate_plan(inst, plan)
    moves = tr.applied_move[0].copy()
    sched = plan.schedule.copy()
    sched[tr.mode[0, :-1] == LANDED] = 0
    return moves, sched


def max_window(inst: Instance, cap: int, budget: int | None = None) -> int:
    """The widest window (<= cap, >= 1) whose model stays within `budget` arc variables
    (`WINDOW_ARCS`) in the worst case (the window starts and ends on the same cell, so its
    layers are the cells within min(t - a, b + 1 - t) moves, clipped to the grid): the window
    follows the instance, not a fixed size, so one CP-SAT build never eats the time limit."""
    budget = WINDOW_ARCS if budget is None else budget
    best = 1
    for w in range(1, max(1, cap) + 1):
        r = np.minimum(np.arange(w + 2), np.arange(w + 2)[::-1])  # moves from either end
        ball = (2 * r + 1) ** 2 if inst.directions == 9 else 2 * r * (r + 1) + 1
        arcs = int(np.minimum(ball, inst.n_cells)[:-1].sum()) * inst.directions
        if arcs > budget:
            break
        best = w
    return best


class Lns(Solver):
    """LNS of the module docstring. Options: `window` (slots re-optimised at once at the start,
    default 12; it grows by one after each window CP-SAT proves optimal, up to 3x, and shrinks
    by one, down to 4, after each it does not; all capped by `max_window`, the widest window
    whose model stays within `WINDOW_ARCS` arcs on this grid),
    `sub_time_s` (CP-SAT limit per window, default 2.0), `starts` (comma-separated heuristic
    planners to start from, default the four of `STARTS`), `patience` (stop before the time
    limit after this many windows in a row that CP-SAT proved optimal without a gain, default
    60: a local optimum of the neighbourhood; `meta.stopped` says which stop applied)."""

    name: ClassVar[str] = "lns"
    summary: ClassVar[str] = "large-neighbourhood search: CP-SAT re-optimises one UAV's window"
    family: ClassVar[str] = "classical"
    uses_seed: ClassVar[bool] = True
    deterministic: ClassVar[bool] = False  # CP-SAT windows stop on wall time
    option_types: ClassVar[dict[str, type | tuple[type, ...]] | None] = {
        "window": int, "sub_time_s": float, "starts": str, "patience": int}

    @classmethod
    def uses_solvers(cls, options: dict[str, Any]) -> list[str]:
        """The start heuristics (`starts`): LNS begins from the best of their plans."""
        starts = options.get("starts", ",".join(STARTS))
        return [s.strip() for s in str(starts).split(",") if s.strip()]

    def __init__(self, window: int = 12, sub_time_s: float = 2.0,
                 starts: str = ",".join(STARTS), patience: int = 60) -> None:
        super().__init__(window=window, sub_time_s=sub_time_s, starts=starts,
                         patience=patience)
        self.patience = int(patience)
        from aoibench.problem.errors import InputError

        if window < 1:
            raise InputError(f"must be >= 1, not {window}", field="--option lns.window")
        if not sub_time_s > 0:
            raise InputError(f"must be > 0, not {sub_time_s}", field="--option lns.sub_time_s")
        self.window, self.sub_time_s = int(window), float(sub_time_s)
        self.starts = tuple(s.strip() for s in starts.split(",") if s.strip())
        if not self.starts:
            raise InputError("needs at least one start planner", field="--option lns.starts")

    def warm_up(self) -> None:
        """OR-Tools CP-SAT (about a second to import; the windows' engine) and the warm-ups of
        the start heuristics (`tour`'s routing modules); a start that fails to load is left to
        the solve, which reports it."""
        from ortools.sat.python import cp_model

        import aoibench.solvers.cpsat  # noqa: F401 - `_solve_window` imports it
        from aoibench.solvers.common import warm_up_starts

        cp_model.CpModel()
        warm_up_starts(self.starts)

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        limit = DEFAULT_TIME_LIMIT_S if time_limit_s is None else float(time_limit_s)
        trace = AnytimeTrace(inst, self.name)
        rng = np.random.default_rng(seed)
        found = best_start(inst, self.starts, START_SHARE * limit)
        assert found is not None  # the options refuse an empty start list
        plan, start_name, best = found
        trace.record_plan(plan.moves, plan.schedule, best)
        start_score = best
        moves, sched = _canonical(inst, plan)
        net = build_network(inst, with_reach=False)
        iters = improved = proven = 0
        top = max_window(inst, min(3 * self.window, inst.horizon))
        low = min(4, top)
        width, stale = min(self.window, top), 0
        overhead = 0.0  # the longest model build + scoring of a window so far (seconds)
        while trace.elapsed() < limit - overhead - 0.1 and inst.n_devices:
            iters += 1
            t_iter = trace.elapsed()
            sub_s = min(self.sub_time_s, max(0.01, limit - t_iter - overhead - 0.05))
            if iters == 1:  # no build measured yet: leave it half of what is left
                sub_s = min(sub_s, max(0.01, (limit - t_iter) / 2))
            # CP-SAT's own end: the limit less the scoring and bookkeeping after it
            end = time.perf_counter() + limit - trace.elapsed() - 0.05
            cand, solved = self._window_step(inst, net, moves, sched, rng, width, sub_s, end)
            # adapt the window: wider while CP-SAT proves its windows, narrower when it cannot
            proven += int(solved)
            stale = stale + 1 if solved else 0
            width = min(width + 1, top) if solved else max(low, width - 1)
            if cand is not None:
                score = float(evaluate(inst, make_plan(inst, self.name, *cand)).weighted_aoi)
                if score < best - 1e-9:
                    best, improved, stale = score, improved + 1, 0
                    moves, sched = _canonical(inst, make_plan(inst, self.name, *cand))
                    trace.record_plan(moves, sched, score)
            # CP-SAT stops at sub_s; the rest of an iteration is what the next must leave room for
            overhead = max(overhead, trace.elapsed() - t_iter - sub_s)
            if stale >= self.patience:
                break  # that many windows in a row proven without a gain: a local optimum
        meta: dict[str, Any] = {"start": start_name, "start_weighted_aoi": start_score,
                                "iterations": iters, "improvements": improved,
                                "windows_proven": proven, "window": self.window,
                                "max_window": top, "final_window": width,
                                "time_limit_s": limit,
                                "stopped": "local optimum" if stale >= self.patience
                                else "time limit"}
        return SolveResult(make_plan(inst, self.name, moves, sched), status="feasible",
                           meta=meta, anytime=trace.points())

    def _window_step(self, inst: Instance, net: Network, moves: np.ndarray,
                     sched: np.ndarray, rng: np.random.Generator, width: int, sub_s: float,
                     end: float = math.inf
                     ) -> tuple[tuple[np.ndarray, np.ndarray] | None, bool]:
        """One neighbourhood: a random UAV and window of `width` slots; the re-optimised plan
        (or None) and whether CP-SAT proved the window optimal."""
        tr = simulate_plan(inst, make_plan(inst, self.name, moves, sched))
        # one UAV, or two at once (half of the windows when U >= 2: they can trade devices)
        k = 2 if inst.n_uav >= 2 and rng.random() < 0.5 else 1
        us = sorted(int(u) for u in rng.choice(inst.n_uav, size=k, replace=False))
        # rows (start of slot t -> row t-1) in which they all fly of their own accord: a prefix
        flying = np.all(tr.mode[0][:, us] == FLYING, axis=1)
        active = np.flatnonzero(np.cumprod(flying))
        last = int(active.max()) if len(active) else -1  # last row (start of slot last+1)
        w = min(width if k == 1 else max(4, width // 2), last)  # ends where they all fly
        if w < 1:
            return None, False
        a = int(rng.integers(1, last - w + 2))  # slots a..b, rows a-1..b all active
        b = a + w - 1
        others = sched.copy()
        others[a - 1:b, us] = 0
        fixed = simulate_plan(inst, make_plan(inst, self.name, moves, others)).delivered[0]
        res, solved = _solve_window(inst, net, tr, fixed, us, a, b, sub_s, end)
        if res is None:
            return None, solved
        new_moves, new_sched = moves.copy(), sched.copy()
        for u, (mv, sc) in res.items():
            new_moves[a - 1:b, u], new_sched[a - 1:b, u] = mv, sc
        return (new_moves, new_sched), solved


def _tail_table(inst: Instance, fixed: np.ndarray, b: int) -> np.ndarray:
    """[D, A_max + 1]: sum of A_d(t) over t = b+1..n_d given A_d(b+1) = k, where n_d is the
    slot of d's next fixed delivery after b (its age resets after it), else T."""
    horizon, amax = inst.horizon, inst.aoi_max
    d = fixed.shape[1]
    later = fixed[b:horizon - 1].T  # slots b+1..T-1 as columns 0..
    if later.shape[1] == 0:  # the window reaches slot T-1: no fixed delivery after it
        n_d = np.full(d, horizon)
    else:
        n_d = np.where(later.any(axis=1), b + 1 + later.argmax(axis=1), horizon)
    length = n_d - b  # number of ages A(b+1)..A(n_d)
    k = np.arange(amax + 1)[None, :, None]
    steps = np.arange(horizon)[None, None, :]
    ages = np.minimum(k + steps, amax)  # [1, A+1, T]
    mask = steps < length[:, None, None]
    return (ages * mask).sum(axis=2).reshape(d, amax + 1)


def _uav_part(md: Any, inst: Instance, net: Network, tr: Any, u: int,
              a: int, b: int) -> tuple[dict, dict]:
    """UAV u's variables and constraints on slots a..b, hinted with its incumbent window:
    (arcs y[(c, c', t)], schedules s[(d, t)])."""
    tb = inst.tables
    p, q = int(tr.pos[0, a - 1, u]), int(tr.pos[0, b, u])
    e_a, e_end = int(tr.energy[0, a - 1, u]), int(tr.energy[0, b, u])
    slots = range(a, b + 1)
    # --- data: cells per slot boundary t = a..b+1 (start of slot t)
    cells = np.arange(inst.n_cells)
    from_p, to_q = cell_distance(inst, p, cells), cell_distance(inst, cells, q)  # [C] each
    layer = {t: [int(c) for c in np.flatnonzero((from_p <= t - a) & (to_q <= b + 1 - t))]
             for t in range(a, b + 2)}
    # --- variables
    x = {(c, t): md.NewBoolVar("") for t in layer for c in layer[t]}
    y = {(c, c2, t): md.NewBoolVar("") for t in slots for c in layer[t] for c2 in net.arcs[c]
         if (c2, t + 1) in x}
    # the devices some cell of the layer covers, found with one [layer, D] lookup per slot
    s = {(d, t): md.NewBoolVar("") for t in slots
         for d in np.flatnonzero(tb.cover[layer[t]].any(axis=0)).tolist()}
    e = {t: md.NewIntVar(0, net.battery, "") for t in range(a, b + 2)}
    # --- constraints
    md.Add(x[p, a] == 1)
    md.Add(e[a] == e_a)
    md.Add(x[q, b + 1] == 1)
    md.Add(e[b + 1] >= e_end)  # the rest of the plan keeps at least its battery
    for t in slots:
        out = [(c, c2) for c in layer[t] for c2 in net.arcs[c] if (c, c2, t) in y]
        for c in layer[t]:  # flow: leave every occupied cell by one arc, enter by one
            md.Add(x[c, t] == sum(y[k, c2, t] for (k, c2) in out if k == c))
        for c2 in layer[t + 1]:
            md.Add(x[c2, t + 1] == sum(y[c, k, t] for (c, k) in out if k == c2))
        # battery: relay extra charged whenever it could apply (never less than the simulator)
        md.Add(e[t + 1] == e[t] - sum((net.cost[k] + net.relay_extra[k]) * y[(*k, t)]
                                      for k in out))
        md.Add(e[t + 1] >= sum(net.reserve[c] * x[c, t + 1] for c in layer[t + 1]))
        here = [(d, v) for (d, tt), v in s.items() if tt == t]
        if here:
            md.AddAtMostOne(v for _, v in here)  # one schedule per slot
        for d, v in here:  # schedule_needs_coverage
            md.Add(v <= sum(x[c, t] for c in np.asarray(layer[t])[tb.cover[layer[t], d]].tolist()))
    # --- hint: the incumbent's own window, complete (CP-SAT then starts from a solution)
    energy = e_a
    for t in slots:
        c, c2 = int(tr.pos[0, t - 1, u]), int(tr.pos[0, t, u])
        for cc in layer[t]:
            md.AddHint(x[cc, t], int(cc == c))
        for key in [k for k in y if k[2] == t]:
            md.AddHint(y[key], int(key[:2] == (c, c2)))
        w = int(tr.schedule[0, t - 1, u])
        for (d, tt), v in s.items():
            if tt == t:
                md.AddHint(v, int(w == d + 1 and bool(tb.cover[c, d])))
        md.AddHint(e[t], energy)
        energy -= net.cost[(c, c2)] + net.relay_extra[(c, c2)]
    md.AddHint(e[b + 1], energy)
    for cc in layer[b + 1]:
        md.AddHint(x[cc, b + 1], int(cc == q))
    return y, s


def _age_part(md: Any, inst: Instance, tr: Any, fixed: np.ndarray, sched: dict, a: int,
              b: int, theta: list[int]) -> list[Any]:
    """The exact AoI recursion (cap A_max) on slots a..b for the devices the window's UAVs may
    serve (sched[(d, t)]: their schedule variables), and each one's ages after the window as
    a table of A_d(b+1); returns the objective terms."""
    amax = inst.aoi_max
    tail = _tail_table(inst, fixed, b)
    terms = []
    for d in sorted({d for (d, _) in sched}):
        age = md.NewConstant(int(tr.age[0, a - 1, d]))
        for t in range(a, b + 1):
            grown = md.NewIntVar(1, amax, "")
            md.AddMinEquality(grown, [age + 1, amax])
            nxt = md.NewIntVar(1, amax, "")
            # hints: the incumbent's ages (its schedules are the hinted ones)
            md.AddHint(grown, min(int(tr.age[0, t - 1, d]) + 1, amax))
            md.AddHint(nxt, int(tr.age[0, t, d]))
            if fixed[t - 1, d]:
                md.Add(nxt == 1)
            elif (d, t) in sched:
                got = md.NewBoolVar("")  # delivered by one of the window's UAVs
                md.AddMaxEquality(got, sched[d, t])
                md.AddHint(got, int(tr.age[0, t, d]) == 1)
                md.Add(nxt == 1).OnlyEnforceIf(got)
                md.Add(nxt == grown).OnlyEnforceIf(got.Not())
            else:
                md.Add(nxt == grown)
            age = nxt
            if t < b:
                terms.append(theta[d] * age)  # A_d(t+1) for t+1 = a+1..b
        tcost = md.NewIntVar(0, int(tail[d].max()), "")
        md.AddElement(age, [int(v) for v in tail[d]], tcost)  # A_d(b+1) .. A_d(n_d)
        md.AddHint(tcost, int(tail[d][int(tr.age[0, b, d])]))
        terms.append(theta[d] * tcost)
    return terms


def _solve_window(inst: Instance, net: Network, tr: Any, fixed: np.ndarray,
                  us: list[int], a: int, b: int, sub_s: float, end: float = math.inf
                  ) -> tuple[dict[int, tuple[np.ndarray, np.ndarray]] | None, bool]:
    """CP-SAT on the slots a..b of the UAVs `us` (module docstring): per UAV (moves,
    schedules) of length b-a+1, or None; and whether the window was solved to optimality.
    CP-SAT gets `sub_s`, cut to what is left before `end` (a perf_counter time) once the model
    is built: a wide window's build can take longer than any before it."""
    from ortools.sat.python import cp_model

    from aoibench.solvers.cpsat import weight_scale

    scale, _ = weight_scale(net.weights)
    theta = [round(x * scale) for x in net.weights]
    md = cp_model.CpModel()
    parts = {u: _uav_part(md, inst, net, tr, u, a, b) for u in us}
    sched: dict[tuple[int, int], list[Any]] = {}
    for _, s in parts.values():
        for key, v in s.items():
            sched.setdefault(key, []).append(v)
    md.Minimize(sum(_age_part(md, inst, tr, fixed, sched, a, b, theta)))
    solver = cp_model.CpSolver()
    left = end - time.perf_counter()
    if left <= 0.005:
        return None, False  # the build used the time: no solve past the limit
    solver.parameters.max_time_in_seconds = min(sub_s, left)
    solver.parameters.num_workers = 1
    solver.parameters.symmetry_level = 0  # symmetry and probing cost more than they save here
    solver.parameters.cp_model_probing_level = 0
    code = solver.Solve(md)
    if code not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        return None, False
    out = {}
    for u, (y, s) in parts.items():
        mv = np.zeros(b - a + 1, dtype=np.int64)
        sc = np.zeros(b - a + 1, dtype=np.int64)
        for (c, c2, t), v in y.items():
            if solver.Value(v):
                mv[t - a] = net.move_of_arc[(c, c2)]
        for (d, t), v in s.items():
            if solver.Value(v):
                sc[t - a] = d + 1
        out[u] = (mv, sc)
    return out, code == cp_model.OPTIMAL
