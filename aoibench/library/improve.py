"""Growing a library set: new sets from instance files, and improvement from results folders.

`merge_cells` is the one way a set changes. It takes the cells of a results folder of
`aoibench run` (`read_folder`: every cell re-validated and its plan re-simulated by
`harness.store.read_checked_cell`) and candidate bounds and, per instance of the set:

- replaces the best-known plan only by a strictly better re-simulated one (the same for the
  best of each budget, `by_budget`);
- marks it `proven_optimal` only from a cell of an exact solver (`EXACT`) whose status is
  `optimal`: its plan's weighted AoI is then also a bound (the solver proved no plan is lower);
- replaces the bound only by a higher one that is valid: the run's stored bound (relaxation R
  and the fleet bound, `harness.lowerbound`; its cheap checks rerun by `bound_problem`), an
  exact solver's proven dual bound (`meta.bound` of milp / cpsat, HiGHS's and CP-SAT's own
  proof) or a proven optimum; a candidate above the best-known plan is refused, as a bug.

`certify` (run by `library bound` and `library certify`) rounds every bound up to the score
lattice and marks `proven_optimal` where the rounded bound reaches the best-known plan
(`aoibench.problem.lattice` proves both).

So a merge never worsens a plan or a bound, and a merge that finds nothing better returns the
set unchanged (`save_set` then writes no byte). `improve` runs the set through the harness
(`run_campaign`: resumable, `--executor ray` as `run`) and merges its folder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from aoibench import __version__
from aoibench.fileio import atomic_write_text
from aoibench.library.store import (
    BOUND_RTOL,
    BestPlan,
    Bound,
    Entry,
    LibraryError,
    LibrarySet,
    budget_tag,
)
from aoibench.problem import Instance
from aoibench.safepath import safe_join

#: Solvers whose `optimal` status is a proof of optimality (docs/solvers.md: DP, MILP and
#: CP-SAT agree on every tiny instance) and whose `meta.bound` is a proven dual bound.
EXACT = ("dp", "milp", "cpsat")


@dataclass(frozen=True)
class Change:
    """One improvement a merge made (for the command's summary)."""

    instance: str
    what: str  # "best", "best@10s", "bound", "proven"
    old: float | None
    new: float
    by: str


def new_set(name: str, description: str, instances: list[Instance]) -> LibrarySet:
    """A set of instances with nothing known yet (names and hashes must be unique)."""
    seen: set[str] = set()
    for inst in instances:
        if inst.name in seen or inst.hash in seen:
            raise LibraryError(f"instance {inst.name!r} is given twice", field="FILES")
        seen.update((inst.name, inst.hash))
    return LibrarySet(name, description, tuple(Entry(inst) for inst in instances))


def write_sources(s: LibrarySet, folder: Path) -> list[Path]:
    """Each instance of `s` as `<folder>/<name>.yaml` (names checked); the files a run reads."""
    import yaml

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for e in s.entries:
        path = safe_join(folder, f"{e.name}.yaml")
        text = (f"# {s.name} (aoibench library set), instance hash {e.hash}\n"
                + yaml.safe_dump(e.instance.to_dict(), sort_keys=False, default_flow_style=None))
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            atomic_write_text(path, text)
        paths.append(path)
    return paths


def _plan_of(cell: dict[str, Any], inst: Instance, score: float) -> BestPlan:
    plan = cell["plan"]
    return BestPlan(score, np.asarray(plan["moves"], dtype=np.int64),
                    np.asarray(plan["schedule"], dtype=np.int64), str(cell.get("solver", "")),
                    dict(cell.get("config") or {}), cell.get("time_limit_s"),
                    int(cell.get("seed", 0)), str(cell["status"]),
                    str(cell.get("version") or __version__), str(cell.get("key", "")))


def _better(new: float, old: BestPlan | None) -> bool:
    return old is None or new < old.weighted_aoi * (1 - 1e-12) - 1e-12


def merge_cells(s: LibrarySet, cells: list[tuple[dict[str, Any], float]],
                bounds: dict[str, Bound]) -> tuple[LibrarySet, list[Change]]:
    """`s` improved by checked cells (each with its re-simulated weighted AoI) and candidate
    bounds by instance hash; see the module docstring."""
    by_hash: dict[str, list[tuple[dict[str, Any], float]]] = {}
    for cell, score in cells:
        by_hash.setdefault(str(cell.get("instance_hash")), []).append((cell, score))
    changes: list[Change] = []
    entries = []
    for e in s.entries:
        best, proven, bound, by_budget = e.best, e.proven_optimal, e.bound, dict(e.by_budget)
        cands: list[Bound] = [bounds[e.hash]] if e.hash in bounds else []
        for cell, score in sorted(by_hash.get(e.hash, []), key=lambda cs: cs[1]):
            solver = str(cell.get("solver", ""))
            tag = budget_tag(cell.get("time_limit_s"))
            if _better(score, by_budget.get(tag)):
                changes.append(Change(e.name, f"best@{tag}", by_budget[tag].weighted_aoi
                                      if tag in by_budget else None, score, solver))
                by_budget[tag] = _plan_of(cell, e.instance, score)
            if _better(score, best):
                changes.append(Change(e.name, "best", best.weighted_aoi if best else None,
                                      score, solver))
                best = by_budget[tag] if by_budget[tag].weighted_aoi == score else _plan_of(
                    cell, e.instance, score)
            if solver in EXACT:
                if cell["status"] == "optimal":
                    cands.append(Bound(score, f"{solver} optimal", cell.get("time_limit_s"),
                                       {"key": cell.get("key", "")}, __version__))
                dual = (cell.get("meta") or {}).get("bound")
                if isinstance(dual, (int, float)) and math.isfinite(dual):
                    cands.append(Bound(float(dual), f"{solver} dual bound",
                                       cell.get("time_limit_s"), {"key": cell.get("key", "")},
                                       __version__))
        for c in cands:
            if best is not None and c.weighted_aoi > best.weighted_aoi * (1 + BOUND_RTOL) + 1e-9:
                raise LibraryError(
                    f"a {c.method} of {c.weighted_aoi:.6f} is above the plan of weighted AoI "
                    f"{best.weighted_aoi:.6f}: a bug in that bound; nothing was written",
                    source=f"library set {s.name!r}, instance {e.name!r}")
            if bound is None or c.weighted_aoi > bound.weighted_aoi * (1 + 1e-12) + 1e-12:
                changes.append(Change(e.name, "bound", bound.weighted_aoi if bound else None,
                                      c.weighted_aoi, c.method))
                bound = c
        # Proven: an exact solver's optimum equals the best-known plan (a better plan than a
        # proven optimum would be a bug, caught above as a bound above a plan). The bound is
        # then the optimum itself, named after the solver that proved it.
        proof = next((c for c in cands if c.method.endswith(" optimal") and best is not None
                      and c.weighted_aoi >= best.weighted_aoi * (1 - BOUND_RTOL) - 1e-9), None)
        if not proven and proof is not None:
            proven = True
            bound = replace(proof, weighted_aoi=best.weighted_aoi)
            changes.append(Change(e.name, "proven", None, best.weighted_aoi, proof.method))
        entries.append(replace(e, best=best, proven_optimal=proven, bound=bound,
                               by_budget=by_budget))
    return s.with_entries(entries), changes


def certify(s: LibrarySet) -> tuple[LibrarySet, list[Change]]:
    """`s` with every bound rounded up to the score lattice (`aoibench.problem.lattice`: with
    integer weights T times every score is an integer, so ceil(T bound) / T is a bound too),
    and `proven_optimal` where that reaches the best-known plan: no plan scores below the
    bound and that plan scores it. The raw value stays in the bound's detail ("lattice"). A
    set already certified is returned unchanged."""
    from aoibench.problem.lattice import closes, round_up

    changes: list[Change] = []
    entries = []
    for e in s.entries:
        if e.bound is None or e.proven_optimal:
            entries.append(e)
            continue
        raw, bound, proven = e.bound.weighted_aoi, e.bound, False
        if e.best is not None and closes(e.instance, raw, e.best.weighted_aoi):
            proven = True
            bound = replace(bound, weighted_aoi=e.best.weighted_aoi, detail={
                **bound.detail, "lattice": f"rounded up from {raw!r}: reaches the best-known "
                "plan, so it is optimal"})
            changes.append(Change(e.name, "proven", None, e.best.weighted_aoi,
                                  f"{bound.method} rounded up"))
        else:
            up = round_up(e.instance, raw)
            if up > raw * (1 + 1e-12) + 1e-12:
                bound = replace(bound, weighted_aoi=up,
                                detail={**bound.detail, "lattice": f"rounded up from {raw!r}"})
                changes.append(Change(e.name, "bound", raw, up, f"{bound.method} rounded up"))
        entries.append(replace(e, bound=bound, proven_optimal=proven))
    return s.with_entries(entries), changes


def read_folder(out: Path, s: LibrarySet) -> tuple[list[tuple[dict[str, Any], float]],
                                                   dict[str, Bound]]:
    """The checked cells with a plan of a results folder that belong to `s`, and the best
    valid stored bound per instance hash."""
    from aoibench.harness.lowerbound import bound_problem, stored_bounds
    from aoibench.harness.store import read_checked_cell

    out = Path(out)
    if not (out / "cells").is_dir():
        raise LibraryError("not a results folder of `aoibench run` (no cells/)", source=str(out))
    insts = {e.hash: e.instance for e in s.entries}
    cells = []
    for p in sorted((out / "cells").glob("*.json")):
        cell, _why = read_checked_cell(out, p.stem, insts)
        if cell is None or cell.get("plan") is None or cell.get("instance_hash") not in insts:
            continue
        score = cell.get("weighted_aoi")
        if isinstance(score, (int, float)):
            cells.append((cell, float(score)))
    from aoibench.problem.bounds import relaxation_r_values

    bounds: dict[str, Bound] = {}
    current = {e.hash: e.bound.weighted_aoi if e.bound else -math.inf for e in s.entries}
    # only a bound that would raise the set's is checked (relaxation R costs ~1 s an instance)
    found = [b for _path, b in stored_bounds(out) if b is not None and b.instance_hash in insts
             and b.weighted_aoi > current[b.instance_hash]]
    # relaxation R of every instance at once (what `bound_problem` recomputes one by one)
    hashes = sorted({b.instance_hash for b in found})
    r_of = dict(zip(hashes, relaxation_r_values([insts[h] for h in hashes]), strict=True))
    for b in found:
        if bound_problem(insts[b.instance_hash], b, b.budget,
                         r_value=r_of[b.instance_hash]) is not None:
            continue
        cand = Bound(b.weighted_aoi, b.method, b.budget.seconds,
                     {"fleet_steps": b.fleet_steps, "fleet_cut": b.fleet_cut,
                      "relaxation_r": b.relaxation_r, "iters": b.budget.iters}, b.version)
        old = bounds.get(b.instance_hash)
        if old is None or cand.weighted_aoi > old.weighted_aoi:
            bounds[b.instance_hash] = cand
    return cells, bounds


#: The version a pair bound records (`aoibench.problem.pairbound`).
PAIR_VERSION = "pair-dp/1"
#: The version a window bound records (`aoibench.problem.windowbound`).
WINDOW_VERSION = "fleet-window/2"  # /1: the joint ascent had F's step rule
#: The version a coupled pair bound records (`aoibench.problem.coupledbound`).
COUPLED_VERSION = "pair-coupled/2"  # /1: prices on the cells only, none on the slots
#: What each extra bound's method records: the key of its detail and its version.
EXTRA_BOUNDS = {"pair-dp": ("pair", PAIR_VERSION), "fleet-window": ("window", WINDOW_VERSION),
                "pair-coupled": ("coupled", COUPLED_VERSION)}


def _bound_job(args: tuple[dict[str, Any], float, int, str, float | None]
               ) -> tuple[str, dict[str, Any] | None, dict[str, Any] | None]:
    """One instance's bounds in a worker process, on its own clock (never shared with other
    instances): relaxation R and the fleet bound ("fleet"); with one UAV also the pair bound
    on a clock of the same length ("all"; "pair" alone); or the window bound ("window",
    `aoibench.problem.windowbound`) or the coupled pair bound ("coupled", one UAV,
    `aoibench.problem.coupledbound`), steered by the best-known score when there is one."""
    from dataclasses import asdict

    from aoibench.harness.lowerbound import BoundBudget, compute_bound
    from aoibench.problem import parse_instance

    doc, seconds, iters, method, target = args
    inst = parse_instance(doc, source="<library>", default_name=str(doc.get("name")))
    if method == "window":
        from aoibench.problem.windowbound import window_bound

        return inst.hash, None, asdict(window_bound(inst, seconds, target=target))
    if method == "coupled":
        from aoibench.problem.coupledbound import coupled_bound

        return inst.hash, None, asdict(coupled_bound(inst, seconds, target=target))
    fleet = None if method == "pair" else compute_bound(inst, BoundBudget(seconds, iters)
                                                        ).to_json()
    extra = None
    if inst.n_uav == 1 and method != "fleet":
        from aoibench.problem.pairbound import pair_bound

        extra = asdict(pair_bound(inst, seconds))
    return inst.hash, fleet, extra


def above_gap(entries: list[Entry], min_gap: float | None) -> list[Entry]:
    """The entries whose best-known / bound is above `min_gap` (all of them for None; an entry
    without a plan or a bound counts as above): where more solver or bound time pays."""
    if min_gap is None:
        return list(entries)
    return [e for e in entries if e.best is None or e.bound is None
            or e.best.weighted_aoi > min_gap * e.bound.weighted_aoi]


def compute_set_bounds(s: LibrarySet, seconds: float, iters: int, jobs: int,
                       subset: int | None = None, method: str = "all",
                       min_gap: float | None = None) -> dict[str, Bound]:
    """The bound of every instance of `s` (the first `subset`), each with its own clock of
    `seconds` and cap of `iters` subgradient steps, `jobs` at a time (`method`: "all", R and
    the fleet bound and, with one UAV, the better of those and the pair bound; "fleet"; "pair":
    the pair bound of the one-UAV instances only; "window": the window bound; "coupled": the
    coupled pair bound of the one-UAV instances only; `min_gap`: only
    the instances whose best-known / bound is above it, where bound time pays): candidates for
    `merge_cells`. A run's bound phase steps small instances together under one clock, which a
    loaded machine can starve (relaxation R of the batch eats the budget); this does not."""
    import multiprocessing

    from aoibench.harness.lowerbound import StoredBound

    entries = list(s.entries if subset is None else s.entries[:subset])
    if method in ("pair", "coupled"):  # these need one UAV: the others have nothing to do
        entries = [e for e in entries if e.instance.n_uav == 1]
    entries = above_gap(entries, min_gap)
    work = [(e.instance.to_dict(), seconds, iters, method,
             None if e.best is None else e.best.weighted_aoi) for e in entries]
    with multiprocessing.get_context("spawn").Pool(max(1, jobs)) as pool:
        done = pool.map(_bound_job, work, chunksize=1)
    out: dict[str, Bound] = {}
    for h, d, extra in done:
        if d is not None:
            b = StoredBound.from_json(d)
            out[h] = Bound(b.weighted_aoi, b.method, b.budget.seconds,
                           {"fleet_steps": b.fleet_steps, "fleet_cut": b.fleet_cut,
                            "relaxation_r": b.relaxation_r, "iters": b.budget.iters,
                            "seconds": b.seconds}, b.version)
        if extra is not None and extra["weighted_aoi"] is not None and (
                h not in out or extra["weighted_aoi"] > out[h].weighted_aoi):
            key, version = EXTRA_BOUNDS[extra["method"]]
            out[h] = Bound(float(extra["weighted_aoi"]), extra["method"], seconds,
                           {key: extra["detail"], "seconds": extra["seconds"],
                            "cut": extra["budget_hit"]}, version)
    return out


#: The provenance suffix of a best-known plan whose schedule `polish` re-optimised.
EXACT_SCHEDULE = "+exact-schedule"


def _polish_job(args: tuple[dict[str, Any], list, list, float]
                ) -> tuple[str, list | None, dict[str, Any]]:
    """One best-known plan's exact schedule for its paths, in a worker process (its own clock;
    `aoibench.solvers.exactschedule`): (hash, schedule or None, what the MILP said)."""
    from aoibench.problem import parse_instance
    from aoibench.solvers.exactschedule import NotExact, exact_schedule

    doc, moves, schedule, seconds = args
    inst = parse_instance(doc, source="<library>", default_name=str(doc.get("name")))
    try:
        r = exact_schedule(inst, np.asarray(moves), np.asarray(schedule), time_limit_s=seconds)
    except NotExact as exc:
        return inst.hash, None, {"refused": str(exc)}
    return inst.hash, r.schedule.tolist(), {"status": r.status(), "seconds": round(r.seconds, 3),
                                            "objective": r.objective, "dual_bound": r.dual_bound}


def exact_schedules(s: LibrarySet, seconds: float, jobs: int, subset: int | None = None,
                    min_gap: float | None = None
                    ) -> dict[str, tuple[np.ndarray, np.ndarray, dict[str, Any]]]:
    """Per instance hash, the best-known plan's moves with the exact schedule of those paths
    and what the MILP said, for every instance of `s` (the first `subset`; above `min_gap`)
    with a plan not proven optimal, each on its own clock of `seconds`, `jobs` at a time:
    candidates for `merge_schedules`. An instance whose paths depend on the schedule (the
    relay energy changes a slot's cost) or whose model is too large is left out."""
    import multiprocessing

    entries = above_gap(list(s.entries if subset is None else s.entries[:subset]), min_gap)
    entries = [e for e in entries if e.best is not None and not e.proven_optimal]
    work = [(e.instance.to_dict(), e.best.moves.tolist(), e.best.schedule.tolist(), seconds)
            for e in entries]
    moves = {e.hash: e.best.moves for e in entries}
    with multiprocessing.get_context("spawn").Pool(max(1, jobs)) as pool:
        done = pool.map(_polish_job, work, chunksize=1)
    return {h: (moves[h], np.asarray(sched, dtype=np.int64), info)
            for h, sched, info in done if sched is not None}


def merge_schedules(s: LibrarySet, found: dict[str, tuple[np.ndarray, np.ndarray, dict]],
                    seconds: float) -> tuple[LibrarySet, list[Change]]:
    """`s` with each best-known plan replaced by its candidate of `exact_schedules` where that
    re-simulates strictly better (the paths' origin stays in the provenance: solver
    `SOLVER+exact-schedule`, its options, budget and key, and `options.exact_schedule` says
    what the MILP did). The best of each budget is left as that budget found it."""
    from aoibench.problem import weighted_aoi_batch

    changes: list[Change] = []
    entries = []
    for e in s.entries:
        if e.hash not in found or e.best is None or e.proven_optimal:
            entries.append(e)
            continue
        moves, sched, info = found[e.hash]
        score = float(weighted_aoi_batch(e.instance, moves[None], sched[None])[0])
        if not _better(score, e.best):
            entries.append(e)
            continue
        old = e.best
        solver = old.solver if old.solver.endswith(EXACT_SCHEDULE) else old.solver + EXACT_SCHEDULE
        best = replace(old, weighted_aoi=score, moves=np.asarray(moves), schedule=sched,
                       solver=solver, version=__version__, options={
                           **old.options, "exact_schedule": {"time_limit_s": seconds, **info}})
        changes.append(Change(e.name, "best", old.weighted_aoi, score, solver))
        entries.append(replace(e, best=best))
    return s.with_entries(entries), changes
