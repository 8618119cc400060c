"""`alns`: adaptive large-neighbourhood search over the UAVs' trajectories, every candidate
scored by the batched simulator, the schedule by rule.

A plan is its moves; while searching, the schedule is the rule of `aoibench.problem.schedule`
(each slot, each UAV serves the covered device of largest weighted age theta_d * A_d that no
lower-numbered UAV serves), played in closed loop while the candidate is simulated, so a
changed path re-plans every schedule after it. That is the plan shape of the greedy planners,
`tour` and `ppo-general` alike. The end of the limit goes to the exact schedule of the best
plan's paths (`aoibench.solvers.exactschedule`, a MILP on HiGHS warm-started from the rule's),
kept where it re-simulates better. It gets what the start plan's model is expected to need
(`exactschedule.expected_seconds`), when that fits in `exact_share` of the limit (default 0.1,
and not under `EXACT_MIN_S`); otherwise the search keeps the whole limit.

Start: the best of the greedy chasers of `aoibench.solvers.greedy` (max-age, max-weight and
Whittle priorities and `start_copies` - 3 noisy ones, played as one batch, `greedy_starts`) and
the planners of `starts` (default `tour`, through the registry; its plan is kept as given and
also re-played with the rule schedule); they share `start_share` of the limit. Then, until the
time limit, one iteration:

1. picks a destroy-and-repair operator by its adaptive weight (roulette wheel);
2. builds `batch` candidates from the current plan, each replacing part of one or two UAVs'
   paths (the operators below), and simulates them in one numpy batch from the first slot any
   of them changes (the states of the current plan before it are kept);
3. takes the best candidate; it becomes the current plan when it is better, or, with the
   simulated-annealing rule, slightly worse (the temperature falls linearly to zero at the
   time limit); the best plan seen is kept apart;
4. rewards the operator (new best > improvement > accepted) and every `SEGMENT` iterations
   moves each operator's weight towards its mean reward (reaction `REACTION`).

Operators (u: a UAV drawn uniformly, a window of L slots drawn from where it flies):
- `detour`: u's path inside a window of 2..`window` slots is replaced by a walk that heads for
  the cover set of a device (drawn by weighted age at the window's start), dwells there
  (flying rather than hovering, random tie-breaks) and leaves just in time to be back on the
  incumbent's cell at the window's end; the rest of the plan is kept;
- `detour-cell`: the same towards a random cell of the window's reach (diversification);
- `pair`: two UAVs' detours in the same window (they can trade devices);
- `shift`: one move of u is taken out at one slot and put back at another within the window
  (the path between shifts by one cell: it visits its cells a slot earlier or later);
- `regreedy`: from a slot on, u follows the greedy max-age chaser of `greedy-max-age` with
  noisy device priorities (lognormal per copy), the other UAVs keep their paths.

The moves stored are the ones the simulator applied (a forced return becomes the path flown).
The search stops a margin before the time limit (twice its slowest iteration); after
`patience` iterations without a new best it restarts from the best plan (the annealing walk
then leaves it another way), so it uses its whole limit; it stops early only after
`max_iters` iterations when that option is set (then the plan depends only on the seed, as
long as the exact schedule's MILP ends within its share);
status `feasible`; `meta` says what it did (start, iterations, improvements, accepted moves,
operator weights and counts, seconds).
"""

from __future__ import annotations

import math
import time
from typing import Any, ClassVar

import numpy as np

from aoibench.problem import FLYING, LANDED, Instance, Plan, SimState, make_plan, step
from aoibench.problem.anytime import AnytimeTrace
from aoibench.problem.geometry import cell_distance, cover_distance
from aoibench.problem.simulator import initial_state
from aoibench.solvers.base import Solver, SolveResult
from aoibench.solvers.common import best_start
from aoibench.solvers.greedy import (
    cell_value,
    choose_moves,
    goal_distance,
    grid_tables,
    next_cells,
    pick_targets,
    post_slot_age,
)

STARTS = ("tour",)  # planners run through the registry; the greedy family runs batched here
DEFAULT_TIME_LIMIT_S = 10.0
START_SHARE = 0.3  # of the time limit at most, for the starts together (they end sooner)
OPERATORS = ("detour", "detour-cell", "pair", "shift", "regreedy")
SEGMENT = 20  # iterations between weight updates
REACTION = 0.3  # weight <- (1 - r) weight + r * mean reward of the segment
REWARDS = (5.0, 2.0, 0.5, 0.0)  # new best, better than current, accepted, rejected
MIN_WEIGHT = 0.1
TEMP0 = 0.002  # start temperature as a share of the start score
MARGIN_S = 0.05  # kept free before the limit besides twice the slowest iteration
EXACT_SHARE = 0.1  # of the time limit kept for the exact schedule of the best plan's paths
EXACT_MIN_S = 0.5  # a share below this: the exact schedule is not tried


class _States:
    """The states of one plan at the start of every slot (row r: slot r+1), [T+1, ...]."""

    def __init__(self, pos: np.ndarray, energy: np.ndarray, mode: np.ndarray,
                 age: np.ndarray, wsum: np.ndarray) -> None:
        self.pos, self.energy, self.mode, self.age = pos, energy, mode, age
        self.wsum = wsum  # [T+1] weighted age summed over the slots before row r

    def state(self, r: int, batch: int) -> SimState:
        rep = (batch, 1)
        return SimState(pos=np.tile(self.pos[r], rep), energy=np.tile(self.energy[r], rep),
                        mode=np.tile(self.mode[r], rep), age=np.tile(self.age[r], rep), t=r + 1)


def _rule_schedule(inst: Instance, state: SimState) -> np.ndarray:
    """[B, U] the max weighted-age rule (`schedule.schedule_by_index`) among the UAVs that have
    not landed: a landed UAV takes no device from a later one."""
    tb = inst.tables
    b = state.batch
    sched = np.zeros((b, inst.n_uav), dtype=np.int64)
    if inst.n_devices == 0:
        return sched
    index = state.age * tb.weights[None, :]
    taken = np.zeros((b, inst.n_devices), dtype=bool)
    rows = np.arange(b)
    for u in range(inst.n_uav):
        cov = tb.cover[state.pos[:, u]] & ~taken & (state.mode[:, u:u + 1] != LANDED)
        best = np.where(cov, index, -np.inf).argmax(axis=1)
        ok = cov[rows, best]
        sched[:, u] = np.where(ok, best + 1, 0)
        taken[rows[ok], best[ok]] = True
    return sched


def play(inst: Instance, state: SimState, moves: np.ndarray, keep: bool = False
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, _States | None]:
    """Simulate B copies from `state` (row r0 = state.t - 1) with `moves` [B, T - r0, U] and
    the rule schedule: (weighted age summed over those slots [B], applied moves, schedules,
    and with `keep` the states of copy... every copy stacked, as `_States` arrays [B, ...])."""
    b, n_rows, n_u = moves.shape
    applied = np.zeros_like(moves)
    sched = np.zeros_like(moves)
    total = np.zeros(b)
    hist: list[SimState] = [state]
    sums = [total.copy()]
    for k in range(n_rows):
        w = _rule_schedule(inst, state)
        state, info = step(inst, state, moves[:, k], w)
        applied[:, k], sched[:, k] = info.applied_move, info.schedule
        total += info.weighted_age
        if keep:
            hist.append(state)
            sums.append(total.copy())
    states = None
    if keep:
        states = _States(np.stack([s.pos for s in hist], 1), np.stack([s.energy for s in hist], 1),
                         np.stack([s.mode for s in hist], 1), np.stack([s.age for s in hist], 1),
                         np.stack(sums, 1))
    return total, applied, sched, states


class _Incumbent:
    """A plan (applied moves, rule schedule) with its states and weighted-age sum."""

    def __init__(self, moves: np.ndarray, sched: np.ndarray, st: _States, total: float):
        self.moves, self.sched, self.st, self.total = moves, sched, st, total


def _full(inst: Instance, moves: np.ndarray) -> _Incumbent:
    tot, app, sch, st = play(inst, initial_state(inst, 1), moves[None], keep=True)
    assert st is not None
    one = _States(st.pos[0], st.energy[0], st.mode[0], st.age[0], st.wsum[0])
    return _Incumbent(app[0], sch[0], one, float(tot[0]))


def greedy_starts(inst: Instance, copies: int, rng: np.random.Generator, end: float
                  ) -> tuple[np.ndarray, float, int]:
    """The greedy chasers of `aoibench.solvers.greedy` in one batch of `copies` rollouts: copy
    0, 1, 2 rank devices by theta*A (`greedy-max-age`), theta*A*(A+2) (`max-weight`) and
    theta*A*(A+1)/2 (`whittle`), the others by theta*A with lognormal noise on theta (a
    GRASP); all schedule by the rule. (moves of the best copy, its weighted-age sum, which
    copy); past `end` (a perf_counter time) the copies hover to the horizon (the safety rule
    still applies), and the sum is that of the finished plans."""

    gt = grid_tables(inst)
    b = max(1, copies)
    kind = np.minimum(np.arange(b), 3)[:, None]  # 3: noisy theta*A
    sigma = np.linspace(0.2, 0.8, b)[:, None]
    theta = inst.tables.weights[None, :] * np.where(
        kind == 3, np.exp(sigma * rng.normal(size=(b, inst.n_devices))), 1.0)
    state = initial_state(inst, b)
    moves = np.zeros((b, inst.horizon, inst.n_uav), dtype=np.int64)
    total = np.zeros(b)
    none = np.zeros((b, inst.n_devices), dtype=bool)
    for t in range(inst.horizon):
        sched = _rule_schedule(inst, state)
        if time.perf_counter() > end:  # out of time: hover to the end
            state, info = step(inst, state, moves[:, t], sched)
            total += info.weighted_age
            continue
        age = post_slot_age(inst, state, sched)
        post = theta * np.where(kind == 1, age * (age + 2),
                                np.where(kind == 2, age * (age + 1) / 2, age))
        targets = pick_targets(inst, gt, state, post, none)
        nxt = next_cells(inst, state)
        mv = choose_moves(inst, state, sched, goal_distance(gt, nxt, targets),
                          cell_value(inst, post, nxt))
        moves[:, t] = mv
        state, info = step(inst, state, mv, sched)
        total += info.weighted_age
    k = int(total.argmin())
    return moves[k], float(total[k]), k


class Alns(Solver):
    """ALNS of the module docstring. Options: `batch` (candidates simulated together per
    iteration, default 48), `window` (longest window of a detour, in slots, default 16),
    `starts` (comma-separated heuristic planners to start from, default `STARTS`),
    `start_share` (share of the time limit the starts get together, default 0.15),
    `start_copies` (greedy chasers played as one batch, default 16), `patience` (iterations
    without a new best before a restart from the best plan, default 1000),
    `max_iters` (stop after this many iterations, 0: none, the default; with it and a seed
    the plan is the same on any machine as long as the limit does not stop it first),
    `exact_share` (share of the limit for the exact schedule at the end, default 0.1; 0:
    off)."""

    name: ClassVar[str] = "alns"
    summary: ClassVar[str] = ("adaptive LNS over the UAVs' paths (detours, shifts, greedy "
                              "repair), rule schedule, batched simulator scores")
    family: ClassVar[str] = "classical"
    uses_seed: ClassVar[bool] = True
    deterministic: ClassVar[bool] = False  # it searches until its time limit
    option_types: ClassVar[dict[str, type | tuple[type, ...]] | None] = {
        "batch": int, "window": int, "starts": str, "start_share": float, "max_iters": int,
        "start_copies": int, "patience": int, "exact_share": float}

    @classmethod
    def uses_solvers(cls, options: dict[str, Any]) -> list[str]:
        """The start heuristics (`starts`)."""
        starts = options.get("starts", ",".join(STARTS))
        return [s.strip() for s in str(starts).split(",") if s.strip()]

    def __init__(self, batch: int = 48, window: int = 16, starts: str = ",".join(STARTS),
                 start_share: float = START_SHARE, max_iters: int = 0, start_copies: int = 16,
                 patience: int = 1000, exact_share: float = EXACT_SHARE) -> None:
        super().__init__(batch=batch, window=window, starts=starts, start_share=start_share,
                         max_iters=max_iters, start_copies=start_copies, patience=patience,
                         exact_share=exact_share)
        from aoibench.problem.errors import InputError

        for key, value, low in (("batch", batch, 1), ("window", window, 2),
                                ("max_iters", max_iters, 0), ("start_copies", start_copies, 0),
                                ("patience", patience, 1)):
            if value < low:
                raise InputError(f"must be >= {low}, not {value}", field=f"--option alns.{key}")
        if not 0 < start_share < 1:
            raise InputError(f"must be in (0, 1), not {start_share}",
                             field="--option alns.start_share")
        if not 0 <= exact_share < 1:
            raise InputError(f"must be in [0, 1), not {exact_share}",
                             field="--option alns.exact_share")
        self.exact_share = float(exact_share)
        self.batch, self.window, self.max_iters = int(batch), int(window), int(max_iters)
        self.start_share = float(start_share)
        self.start_copies, self.patience = int(start_copies), int(patience)
        self.starts = tuple(s.strip() for s in starts.split(",") if s.strip())

    def warm_up(self) -> None:
        """The start heuristics' warm-ups (`tour`'s OR-Tools routing modules) and, when the
        exact schedule is on, highspy (its import and first model are setup, not search)."""
        from aoibench.solvers.common import warm_up_starts

        warm_up_starts(self.starts)
        if self.exact_share > 0:
            import highspy

            highspy.Highs()

    # ------------------------------------------------------------------ the search
    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        limit = DEFAULT_TIME_LIMIT_S if time_limit_s is None else float(time_limit_s)
        trace = AnytimeTrace(inst, self.name)
        rng = np.random.default_rng(seed)
        horizon = inst.horizon
        budget = self.start_share * limit
        greedy = None
        if self.start_copies or not self.starts:
            end = time.perf_counter() + budget * (0.6 if self.starts else 1.0)
            greedy = greedy_starts(inst, self.start_copies or 1, rng, end)
        found = best_start(inst, self.starts, max(0.05, budget - trace.elapsed()))
        cur: _Incumbent | None = None
        best_plan, start_name, best_total = None, "", math.inf
        if found is not None:
            plan, start_name, score = found
            cur = _full(inst, np.asarray(plan.moves, dtype=np.int64))
            # as given, with its own schedule, under this solver's name
            best_plan = make_plan(inst, self.name, plan.moves, plan.schedule)
            best_total = score * horizon
        if greedy is not None and (cur is None or greedy[1] < cur.total - 1e-9):
            cur = _full(inst, greedy[0])
            start_name = ("greedy-max-age", "max-weight", "whittle")[greedy[2]] \
                if greedy[2] < 3 else f"greedy-noisy-{greedy[2]}"
        if cur is None:  # no start in time: hover and schedule by the rule
            cur = _full(inst, np.zeros((horizon, inst.n_uav), dtype=np.int64))
            start_name = "hover"
        if cur.total < best_total - 1e-9:
            best_total = cur.total
            best_plan = make_plan(inst, self.name, cur.moves, cur.sched)
        assert best_plan is not None
        start_score = best_total / horizon
        trace.record_plan(best_plan.moves, best_plan.schedule, start_score)
        weights = np.ones(len(OPERATORS))
        seg_reward, seg_count = np.zeros(len(OPERATORS)), np.zeros(len(OPERATORS))
        used, wins = np.zeros(len(OPERATORS), int), np.zeros(len(OPERATORS), int)
        iters = improved = accepted = stale = restarts = empty = 0
        best_cur = cur
        slowest = 0.0
        temp0 = TEMP0 * cur.total
        search_t0 = trace.elapsed()
        # the exact schedule's time comes off the search's end: what the start plan's model
        # is expected to need (`exactschedule.expected_seconds`), if it fits in `exact_share`
        exact_s, exact = 0.0, "off"
        if self.exact_share > 0:
            exact = f"not tried: under {EXACT_MIN_S} s"
            if self.exact_share * limit >= EXACT_MIN_S:
                from aoibench.solvers.exactschedule import expected_seconds, model_columns

                cols = model_columns(inst, best_plan.moves)
                need = expected_seconds(cols)
                if need <= self.exact_share * limit:
                    exact_s = need
                else:  # it would not fit: the search keeps the whole limit
                    exact = f"not tried: {cols} columns need {need:.1f} s, more than its share"
        search_end = limit - exact_s
        ctx = _Context(inst)
        stopped = "time limit"
        while inst.n_devices and inst.n_uav:
            if self.max_iters and iters >= self.max_iters:
                stopped = "max_iters"
                break
            now = trace.elapsed()
            if now + 2 * slowest + MARGIN_S > search_end:
                break
            if empty >= self.patience:  # no operator finds anything to change (nothing flies)
                stopped = "no neighbour"
                break
            if stale >= self.patience:
                # a restart from the best plan, not a stop: the search uses its whole limit
                cur, stale, restarts = best_cur, 0, restarts + 1
            t_iter = now
            op = int(rng.choice(len(OPERATORS), p=weights / weights.sum()))
            made = ctx.candidates(OPERATORS[op], cur, rng, self.batch, self.window)
            iters += 1
            used[op] += 1
            if made is None:
                seg_count[op] += 1
                stale += 1
                empty += 1
                continue
            empty = 0
            r0, cand = made
            tot, app, sch, st = play(inst, cur.st.state(r0, cand.shape[0]), cand, keep=True)
            assert st is not None
            k = int(tot.argmin())
            total = float(cur.st.wsum[r0] + tot[k])
            delta = total - cur.total
            frac = max(0.0, 1.0 - (now - search_t0) / max(1e-9, search_end - search_t0))
            temp = temp0 * frac
            reward = REWARDS[3]
            stale += 1
            if delta < -1e-9 or (temp > 0 and rng.random() < math.exp(-max(delta, 0) / temp)):
                moves, sched = cur.moves.copy(), cur.sched.copy()
                moves[r0:], sched[r0:] = app[k], sch[k]
                pos = np.concatenate([cur.st.pos[:r0], st.pos[k]])
                energy = np.concatenate([cur.st.energy[:r0], st.energy[k]])
                mode = np.concatenate([cur.st.mode[:r0], st.mode[k]])
                age = np.concatenate([cur.st.age[:r0], st.age[k]])
                wsum = np.concatenate([cur.st.wsum[:r0], cur.st.wsum[r0] + st.wsum[k]])
                reward = REWARDS[1] if delta < -1e-9 else REWARDS[2]
                accepted += 1
                cur = _Incumbent(moves, sched, _States(pos, energy, mode, age, wsum), total)
                if total < best_total - 1e-9:
                    best_total, improved, stale = total, improved + 1, 0
                    wins[op] += 1
                    reward = REWARDS[0]
                    best_cur = cur
                    best_plan = make_plan(inst, self.name, cur.moves, cur.sched)
                    trace.record_plan(best_plan.moves, best_plan.schedule, total / horizon)
            seg_reward[op] += reward
            seg_count[op] += 1
            if iters % SEGMENT == 0:
                seen = seg_count > 0
                weights[seen] = ((1 - REACTION) * weights[seen]
                                 + REACTION * seg_reward[seen] / seg_count[seen])
                weights = np.maximum(weights, MIN_WEIGHT)
                seg_reward[:], seg_count[:] = 0, 0
            slowest = max(slowest, trace.elapsed() - t_iter)
        search_s = trace.elapsed() - search_t0
        if exact_s and inst.n_devices and inst.n_uav:
            best_plan, exact = _exact_schedule(inst, best_plan, best_total / horizon, trace,
                                               limit - trace.elapsed() - MARGIN_S)
        meta: dict[str, Any] = {
            "start": start_name, "start_weighted_aoi": start_score, "iterations": iters,
            "improvements": improved, "accepted": accepted, "restarts": restarts,
            "search_s": round(search_s, 3), "exact_schedule": exact,
            "seconds": round(trace.elapsed(), 3), "time_limit_s": limit, "stopped": stopped,
            "operators": {name: {"used": int(used[i]), "new_best": int(wins[i]),
                                 "weight": round(float(weights[i]), 3)}
                          for i, name in enumerate(OPERATORS)}}
        return SolveResult(best_plan, status="feasible", meta=meta, anytime=trace.points())


def _exact_schedule(inst: Instance, plan: Plan, score: float, trace: AnytimeTrace,
                    seconds: float) -> tuple[Plan, str]:
    """The best plan with the exact schedule of its paths (`solvers.exactschedule`, warm
    started from its own, within `seconds`) where that re-simulates better; and what it did."""
    from aoibench.problem import weighted_aoi_batch
    from aoibench.solvers.exactschedule import NotExact, exact_schedule

    if seconds < 0.1:
        return plan, "not tried: no time left"
    try:
        r = exact_schedule(inst, plan.moves, plan.schedule, time_limit_s=seconds)
    except NotExact as exc:
        return plan, f"not applicable: {exc}"
    moves = np.asarray(plan.moves, dtype=np.int64)
    new = float(weighted_aoi_batch(inst, moves[None], r.schedule[None])[0])
    if new < score - 1e-12:
        trace.record_plan(moves, r.schedule, new)
        return (make_plan(inst, plan.solver, moves, r.schedule),
                f"{r.status()}: {score:.4f} -> {new:.4f} in {r.seconds:.2f} s")
    return plan, f"{r.status()}: no better than the rule's ({r.seconds:.2f} s)"


class _Context:
    """Instance tables the operators share, computed once per solve."""

    def __init__(self, inst: Instance) -> None:
        self.inst = inst
        tb = inst.tables
        self.dirs = inst.directions
        self.next = tb.move_next[:, : self.dirs]  # [C, V]
        self.to_cover = cover_distance(inst)  # [C, D]
        self.weights = tb.weights
        self.cells = np.arange(inst.n_cells)

    # -- windows
    def _window(self, cur: _Incumbent, rng: np.random.Generator, n: int, cap: int, u: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray] | None:
        """n windows (start row a, length L) of UAVs u, each starting at a row where its UAV
        flies; None when no UAV flies at all."""
        horizon = self.inst.horizon
        flying = cur.st.mode[:horizon] == FLYING  # [T, U]
        last = np.where(flying.any(axis=0), horizon - 1 - flying[::-1].argmax(axis=0), -1)
        if (last[u] < 0).all():
            return None
        u_last = np.maximum(last[u], 0)
        a = (rng.random(n) * (u_last + 1)).astype(np.int64)
        length = rng.integers(2, max(3, cap + 1), size=n)
        length = np.minimum(length, horizon - a)
        return a, length

    def _walk(self, start: np.ndarray, end: np.ndarray, has_end: np.ndarray,
              target_d: np.ndarray, target_c: np.ndarray, length: np.ndarray,
              rng: np.random.Generator) -> np.ndarray:
        """[n, max L] moves of n walks: from `start`, towards the cover set of device target_d
        (or the cell target_c where target_d < 0), dwelling there, flying rather than hovering,
        and on cell `end` after `length` slots (where has_end)."""
        inst = self.inst
        n, steps = len(start), int(length.max())
        out = np.zeros((n, steps), dtype=np.int64)
        cur = start.copy()
        rows = np.arange(n)
        for k in range(steps):
            nxt = self.next[cur]  # [n, V]
            rem = length - k  # slots left including this one
            if (rem <= 0).all():
                break
            far = cell_distance(inst, nxt, end[:, None]) > rem[:, None] - 1
            far &= has_end[:, None]
            dev = self.to_cover[nxt, np.maximum(target_d, 0)[:, None]]
            cell = cell_distance(inst, nxt, target_c[:, None])
            key = np.where(target_d[:, None] >= 0, dev, cell).astype(np.float64)
            key += 0.3 * (nxt == cur[:, None]) + 0.6 * rng.random(nxt.shape)
            key[far] = np.inf
            # nothing feasible cannot happen from a feasible state; guard with the move to end
            v = key.argmin(axis=1)
            v = np.where(rem > 0, v, 0)
            out[:, k] = v
            cur = np.where(rem > 0, nxt[rows, v], cur)
        return out

    def _pick_devices(self, cur: _Incumbent, a: np.ndarray, rng: np.random.Generator
                      ) -> np.ndarray:
        """A device per window, drawn by weighted age at its start."""
        pri = cur.st.age[a] * self.weights[None, :]  # [n, D]
        pri = pri / pri.sum(axis=1, keepdims=True)
        cdf = pri.cumsum(axis=1)
        r = rng.random(len(a))[:, None]
        return np.minimum((cdf < r).sum(axis=1), self.inst.n_devices - 1)

    def candidates(self, op: str, cur: _Incumbent, rng: np.random.Generator, n: int,
                   cap: int) -> tuple[int, np.ndarray] | None:
        """(first changed row r0, candidate moves [n, T - r0, U]) of one operator."""
        inst = self.inst
        horizon, n_u = inst.horizon, inst.n_uav
        if op == "regreedy":
            return self._regreedy(cur, rng, n)
        pair = op == "pair" and n_u >= 2
        u = rng.integers(0, n_u, size=n)
        win = self._window(cur, rng, n, cap, u)
        if win is None:
            return None
        a, length = win
        # a focus: windows start near each other, so the shared prefix is long
        a0 = int(rng.integers(0, max(1, int(a.max()) + 1)))
        a = np.minimum(a, a0 + rng.integers(0, 8, size=n))
        a = np.minimum(a, horizon - 2)
        length = np.maximum(np.minimum(length, horizon - a), 1)
        r0 = int(a.min())
        moves = np.broadcast_to(cur.moves[r0:], (n, horizon - r0, n_u)).copy()
        ids = np.arange(n)
        if op == "shift":
            take = a + (rng.random(n) * length).astype(np.int64)  # row whose move is moved
            put = a + (rng.random(n) * length).astype(np.int64)
            for i in range(n):
                row = moves[i, :, u[i]]
                s, t = int(take[i]) - r0, int(put[i]) - r0
                if s == t:
                    row[s] = 0 if row[s] else int(rng.integers(1, self.dirs))
                    continue
                v = int(row[s])
                seq = list(row[min(s, t): max(s, t) + 1])
                if s < t:
                    seq = seq[1:] + [v]
                else:
                    seq = [v] + seq[:-1]
                row[min(s, t): max(s, t) + 1] = seq
            return r0, moves
        uavs = [u]
        if pair:
            other = (u + rng.integers(1, n_u, size=n)) % n_u
            uavs.append(other)
        for uu in uavs:
            start = cur.st.pos[a, uu]
            b = a + length
            end = cur.st.pos[b, uu]
            has_end = b < horizon
            if op == "detour-cell":
                reach = int(length.max())
                ij = np.stack([start % inst.n, start // inst.n], 1)
                off = rng.integers(-reach, reach + 1, size=(n, 2))
                ij = np.clip(ij + off, 0, inst.n - 1)
                target_c = ij[:, 1] * inst.n + ij[:, 0]
                target_d = np.full(n, -1)
            else:
                target_d = self._pick_devices(cur, a, rng)
                target_c = np.zeros(n, dtype=np.int64)
            walk = self._walk(start, end, has_end, target_d, target_c, length, rng)
            for i in range(n):
                ln = int(length[i])
                moves[ids[i], a[i] - r0: a[i] - r0 + ln, uu[i]] = walk[i, :ln]
        return r0, moves

    def _regreedy(self, cur: _Incumbent, rng: np.random.Generator, n: int
                  ) -> tuple[int, np.ndarray] | None:
        """From a row on, one UAV (the same in every copy) chases devices like
        `greedy-max-age` with lognormal noise on their priorities; the others keep their
        moves. The moves are the greedy's choices against the copy's own states."""
        from aoibench.problem.schedule import schedule_by_index

        inst = self.inst
        horizon, n_u = inst.horizon, inst.n_uav
        u = int(rng.integers(0, n_u))
        flying = np.flatnonzero(cur.st.mode[:horizon, u] == FLYING)
        if not len(flying):
            return None
        r0 = int(rng.choice(flying))
        if not hasattr(self, "_gt"):
            self._gt = grid_tables(inst)
        gt = self._gt
        noise = np.exp(rng.normal(0, 0.5, size=(n, inst.n_devices)))
        w = self.weights[None, :] * noise
        state = cur.st.state(r0, n)
        moves = np.broadcast_to(cur.moves[r0:], (n, horizon - r0, n_u)).copy()
        for k in range(horizon - r0):
            sched = schedule_by_index(inst, state, state.age * self.weights[None, :])
            post = w * post_slot_age(inst, state, sched)
            targets = pick_targets(inst, gt, state, post, np.zeros_like(post, dtype=bool),
                                   uavs=[u])
            nxt = next_cells(inst, state)
            goal = goal_distance(gt, nxt, targets)
            mv = choose_moves(inst, state, sched, goal, cell_value(inst, post, nxt))
            moves[:, k, u] = mv[:, u]
            sched = _rule_schedule(inst, state)
            state, _ = step(inst, state, moves[:, k], sched)
        return r0, moves
