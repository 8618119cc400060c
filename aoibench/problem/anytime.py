"""Anytime traces: how the quality of an improving solver's plan grows with wall time.

One format for every solver (DRL learning curves, MILP / CP-SAT / LNS incumbents). A solver
records each incumbent as a *plan* (`AnytimePoint`: seconds since its solve started, moves and
schedule [T, U], and the weighted AoI it believes the plan has), never as a bare score: the
harness re-simulates every point's plan (`resimulate`) and stores its own score, so a curve is
as trustworthy as a final plan. A point whose claimed score is not its plan's makes the cell an
`error` naming the point; bare `[wall_s, weighted_aoi]` pairs (the old format, still accepted
from plugins) are dropped with a warning. The cell keeps

- `anytime`: `[[wall_s, weighted_aoi], ...]`, the harness's scores, ending with the final plan
  at the cell's wall time (a one-shot planner's trace is that single point);
- `anytime_plans`: the distinct plans of the points, `{"moves": [[...]], "schedule": [[...]]}`;
- `anytime_plan`: for each point, the index of its plan in `anytime_plans`;

so that `aoibench verify` re-checks curves as it re-checks plans (`trace_problem`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from aoibench.problem.errors import InputError
from aoibench.problem.instance import Instance
from aoibench.problem.plan import PLAN_FORMAT, Plan, make_plan, validate_plan
from aoibench.problem.scoring import evaluate

#: Relative tolerance between a claimed and a re-simulated score (both come from the same
#: simulator, so they agree to the last bit unless the claim is wrong).
SCORE_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class AnytimePoint:
    """The plan a solver held `wall_s` seconds into its solve, and the weighted AoI it says that
    plan has (None: not said). The harness re-simulates the plan and keeps its own score."""

    wall_s: float
    moves: np.ndarray  # [T, U] ints
    schedule: np.ndarray  # [T, U] ints
    weighted_aoi: float | None = None

    # It reads as its `(wall_s, weighted_aoi)` pair, so code written for the pair format
    # (`for w, s in res.anytime`, `p[1]`) keeps working.
    def __iter__(self) -> Iterator[float | None]:
        return iter((self.wall_s, self.weighted_aoi))

    def __len__(self) -> int:
        return 2

    def __getitem__(self, i: int) -> float | None:
        return (self.wall_s, self.weighted_aoi)[i]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, AnytimePoint):
            return NotImplemented
        return (self.wall_s == other.wall_s and self.weighted_aoi == other.weighted_aoi
                and np.array_equal(self.moves, other.moves)
                and np.array_equal(self.schedule, other.schedule))

    __hash__ = None  # type: ignore[assignment] - mutable arrays inside

    @staticmethod
    def of(wall_s: float, moves: Any, schedule: Any,
           weighted_aoi: float | None = None) -> AnytimePoint:
        """A point holding its own copy of the plan (a solver may keep mutating its arrays)."""
        return AnytimePoint(float(wall_s), np.array(moves, dtype=np.int64),
                            np.array(schedule, dtype=np.int64),
                            None if weighted_aoi is None else float(weighted_aoi))


class AnytimeTrace:
    """Records the anytime points of one solve, clock started at construction (or at `t0`, a
    `time.perf_counter()` reading)."""

    def __init__(self, inst: Instance, solver: str, *, t0: float | None = None) -> None:
        self.inst, self.solver = inst, solver
        self.t0 = time.perf_counter() if t0 is None else t0
        self._points: list[AnytimePoint | tuple[float, float]] = []

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def record_plan(self, moves: Any, schedule: Any, weighted_aoi: float | None = None,
                    wall_s: float | None = None) -> float:
        """Add the plan (moves, schedule [T, U]) held now (or at `wall_s`) and return its
        weighted AoI: `weighted_aoi` when the caller scored it already, else re-simulated."""
        w = self.elapsed() if wall_s is None else float(wall_s)
        if weighted_aoi is None:
            weighted_aoi = float(evaluate(self.inst, make_plan(self.inst, self.solver, moves,
                                                               schedule)).weighted_aoi)
        self._points.append(AnytimePoint.of(round(w, 4), moves, schedule, weighted_aoi))
        return float(weighted_aoi)

    def record_score(self, weighted_aoi: float, wall_s: float | None = None) -> None:
        """Add a bare score without its plan. Deprecated: the harness cannot check such a
        point, so it drops it with a warning; record the plan with `record_plan`."""
        w = self.elapsed() if wall_s is None else float(wall_s)
        self._points.append((round(w, 4), float(weighted_aoi)))

    def points(self) -> tuple[AnytimePoint | tuple[float, float], ...]:
        return tuple(self._points)


def check_trace(trace: Any) -> list[list[float]]:
    """A stored trace as `[[wall_s, weighted_aoi], ...]`; ValueError when it is not one (wall
    times non-decreasing and >= 0, scores finite and >= 0)."""
    out: list[list[float]] = []
    last = 0.0
    for item in trace or ():
        if isinstance(item, AnytimePoint):
            item = (item.wall_s, item.weighted_aoi)
        if not (isinstance(item, (list, tuple)) and len(item) == 2):
            raise ValueError(f"an anytime point is a [wall_s, weighted_aoi] pair, not {item!r}")
        w, s = float(item[0]), float(item[1])
        if not (math.isfinite(w) and math.isfinite(s)) or w < 0 or s < 0:
            raise ValueError(f"anytime point {item!r} is not finite and >= 0")
        if w + 1e-9 < last:
            raise ValueError("anytime wall times must not decrease")
        last = w
        out.append([w, s])
    return out


class TraceError(ValueError):
    """An anytime point that does not check out (its plan is invalid, or its claimed score is
    not its plan's); the message names the point."""


@dataclass(frozen=True)
class CheckedTrace:
    """A trace after the harness re-simulated it (the cell's three `anytime*` fields)."""

    points: list[list[float]]  # [[wall_s, weighted_aoi]], the harness's scores
    plans: list[dict[str, Any]]  # distinct plans {"moves", "schedule"}
    plan_of: list[int]  # index into `plans` per point
    warnings: list[str]

    def to_json(self) -> dict[str, Any]:
        return {"anytime": self.points, "anytime_plans": self.plans,
                "anytime_plan": self.plan_of}


def _same(a: float, b: float) -> bool:
    return abs(a - b) <= SCORE_RTOL * max(1.0, abs(a), abs(b))


def _plan_key(moves: np.ndarray, schedule: np.ndarray) -> bytes:
    return (np.asarray(moves, dtype=np.int64).tobytes() + b"|"
            + np.asarray(schedule, dtype=np.int64).tobytes())


class _Plans:
    """Distinct plans of a trace, each validated and re-simulated once."""

    def __init__(self, inst: Instance, solver: str) -> None:
        self.inst, self.solver = inst, solver
        self.plans: list[dict[str, Any]] = []
        self.scores: list[float] = []
        self._index: dict[bytes, int] = {}

    def known(self, plan: Plan, score: float) -> None:
        """A plan validated and re-simulated by the caller, with its score."""
        self._index[_plan_key(plan.moves, plan.schedule)] = len(self.plans)
        self.plans.append({"moves": plan.moves.astype(int).tolist(),
                           "schedule": plan.schedule.astype(int).tolist()})
        self.scores.append(float(score))

    def add(self, moves: Any, schedule: Any, where: str) -> int:
        moves = np.asarray(moves)
        schedule = np.asarray(schedule)
        key = _plan_key(moves, schedule)
        if key not in self._index:
            try:
                plan = validate_plan(self.inst, {
                    "format": PLAN_FORMAT, "instance": self.inst.name, "solver": self.solver,
                    "moves": moves.tolist(), "schedule": schedule.tolist()}, source=where)
            except InputError as exc:
                raise TraceError(f"{where}: its plan does not validate: {exc}") from None
            self._index[key] = len(self.plans)
            self.plans.append({"moves": plan.moves.astype(int).tolist(),
                               "schedule": plan.schedule.astype(int).tolist()})
            self.scores.append(float(evaluate(self.inst, plan).weighted_aoi))
        return self._index[key]


def resimulate(inst: Instance, solver: str, points: Any, final: Plan, final_wall_s: float,
               final_score: float | None = None) -> CheckedTrace:
    """Re-simulate every point of a solver's trace and append the final plan at the cell's wall
    time. Raises TraceError naming the first point whose plan is invalid, whose claimed score
    is not its plan's, or whose wall time is negative or earlier than the one before; bare
    `(wall_s, weighted_aoi)` pairs are dropped, with one warning. `final_score`: the weighted
    AoI the caller just re-simulated `final` (validated) to, so it is not simulated twice."""
    plans = _Plans(inst, solver)
    if final_score is not None:
        plans.known(final, final_score)
    out: list[list[float]] = []
    plan_of: list[int] = []
    bare = 0
    last = 0.0
    for i, p in enumerate(points or ()):
        if not isinstance(p, AnytimePoint):
            bare += 1
            continue
        where = f"anytime point {i} (at {p.wall_s:g} s)"
        if not (math.isfinite(p.wall_s) and p.wall_s >= 0) or p.wall_s + 1e-9 < last:
            raise TraceError(f"{where}: wall time {p.wall_s!r} is negative, not finite or "
                             f"earlier than the point before")
        last = p.wall_s
        idx = plans.add(p.moves, p.schedule, where)
        score = plans.scores[idx]
        if p.weighted_aoi is not None and not _same(float(p.weighted_aoi), score):
            raise TraceError(f"{where}: the solver says weighted_aoi {p.weighted_aoi!r}, its "
                             f"plan re-simulates to {score!r}")
        out.append([round(p.wall_s, 4), score])
        plan_of.append(idx)
    idx = plans.add(final.moves, final.schedule, "the final plan")
    out.append([round(max(final_wall_s, last), 4), plans.scores[idx]])
    plan_of.append(idx)
    warnings = []
    if bare:
        warnings.append(f"{bare} anytime point(s) without a plan dropped: {solver} reports "
                        "bare scores, which cannot be checked (record plans with "
                        "aoibench.problem.anytime.AnytimeTrace.record_plan)")
    return CheckedTrace(out, plans.plans, plan_of, warnings)


def trace_problem(inst: Instance, row: dict[str, Any], final: Plan,
                  final_score: float | None = None) -> str | None:
    """Why the stored trace of a cell with a plan cannot be trusted, or None: every point names
    a stored plan that validates and re-simulates to the point's score, wall times do not
    decrease, and the last point is the cell's final plan. `final_score`: the weighted AoI
    the caller just re-simulated `final` to, so a point with that plan is not simulated twice."""
    trace, plans, plan_of = row.get("anytime"), row.get("anytime_plans"), row.get("anytime_plan")
    if not (isinstance(trace, list) and trace and isinstance(plans, list)
            and isinstance(plan_of, list) and len(plan_of) == len(trace)):
        return "its anytime trace is missing or its points carry no plans"
    try:
        pairs = check_trace(trace)
    except (ValueError, TypeError) as exc:
        return f"its anytime trace is malformed: {exc}"
    checked = _Plans(inst, str(row.get("solver", "")))
    if final_score is not None:
        checked.known(final, final_score)
    stored: list[int] = []
    for j, p in enumerate(plans):
        try:
            stored.append(checked.add(p["moves"], p["schedule"], f"anytime plan {j}"))
        except (TraceError, TypeError, KeyError) as exc:
            return f"anytime plan {j} is not a valid plan ({exc})"
    for i, (pair, idx) in enumerate(zip(pairs, plan_of, strict=True)):
        if not (isinstance(idx, int) and 0 <= idx < len(stored)):
            return f"anytime point {i} names no stored plan ({idx!r})"
        score = checked.scores[stored[idx]]
        if not _same(pair[1], score):
            return (f"anytime point {i} (at {pair[0]:g} s) says weighted_aoi {pair[1]!r}, its "
                    f"plan re-simulates to {score!r}")
    last = plans[plan_of[-1]]
    if _plan_key(np.asarray(last["moves"]), np.asarray(last["schedule"])) != \
            _plan_key(final.moves, final.schedule):
        return "the last point of its anytime trace is not its final plan"
    return None
