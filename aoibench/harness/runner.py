"""The campaign runner behind `aoibench run`: plan the cells, skip the cached ones, compute the
missing lower bounds (before any cell, `executors.compute_missing_bounds`), run the cells on an
executor with a live progress display, store every finished cell, rebuild the table."""

from __future__ import annotations

import contextlib
import json
import os
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    SpinnerColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from aoibench import __version__
from aoibench.fileio import atomic_write_text
from aoibench.harness.boundcache import BoundCache
from aoibench.harness.cell import check_row
from aoibench.harness.cells import CellSpec, InstanceSource, plan_cells
from aoibench.harness.executors import (
    EXECUTORS,
    compute_missing_bounds,
    require_ray,
    run_local,
    run_ray,
)
from aoibench.harness.lock import run_lock
from aoibench.harness.lowerbound import CACHE, COMPUTED, FOLDER, RUN_BOUND, BoundBook, BoundBudget
from aoibench.harness.options import (
    DEFAULT_EXECUTOR,
    DEFAULT_GRACE_S,
    DEFAULT_MEMORY_MB,
    DEFAULT_SEEDS,
    DEFAULT_TIME_LIMIT_S,
    default_jobs,
)
from aoibench.harness.row import CellRow
from aoibench.harness.store import (
    cell_problem,
    plan_path,
    read_checked_cell,
    restore_plan_copy,
    write_cell,
    write_instances,
)
from aoibench.harness.table import build_table
from aoibench.problem import InputError, Instance


@dataclass(frozen=True)
class RunOptions:
    """Everything `aoibench run` was asked for, checked by `check`."""

    seeds: int = DEFAULT_SEEDS
    #: One cell per budget (`--time-limit 10,60,300`); None: no limit.
    time_limits_s: tuple[float | None, ...] = (DEFAULT_TIME_LIMIT_S,)
    executor: str = DEFAULT_EXECUTOR
    jobs: int | None = None
    address: str | None = None
    force: bool = False
    memory_mb: int = DEFAULT_MEMORY_MB
    grace_s: float = DEFAULT_GRACE_S
    options: dict[str, dict[str, Any]] = field(default_factory=dict)
    wait: bool = False  # wait for another run holding the output folder instead of exit 2
    #: Budget of the one lower bound per instance the cells are checked against (stored in
    #: OUT/bounds/ under the instance hash and this budget, and in the bound cache;
    #: `harness.lowerbound`, `harness.boundcache`). None (`--bound off`): no bound at all, so
    #: no `best_bound`, no `certified_gap` and no bound check.
    bound: BoundBudget | None = RUN_BOUND

    def check(self) -> None:
        if self.seeds < 1:
            raise InputError(f"expected at least 1 seed, got {self.seeds}", field="--seeds")
        if not self.time_limits_s:
            raise InputError("expected at least one time limit", field="--time-limit")
        for t in self.time_limits_s:
            if t is not None and not t > 0:
                raise InputError(f"expected a positive time limit, got {t}",
                                 field="--time-limit")
        if self.executor not in EXECUTORS:
            raise InputError(f"expected one of {', '.join(EXECUTORS)}, got {self.executor!r}",
                             field="--executor")
        if self.jobs is not None and self.jobs < 1:
            raise InputError(f"expected at least 1 job, got {self.jobs}", field="--jobs")
        if self.memory_mb < 0:
            raise InputError(f"expected a size in MB >= 0, got {self.memory_mb}",
                             field="--memory-limit")
        if self.address and self.executor != "ray":
            raise InputError("--address is for --executor ray", field="--address")
        if self.bound is not None and not (self.bound.seconds > 0 and self.bound.iters >= 0):
            raise InputError(f"expected positive seconds or off, got {self.bound.describe()}",
                             field="--bound")
        if self.executor == "ray":
            require_ray()


@dataclass(frozen=True)
class CampaignPlan:
    """The cells of a run, split into those to run and those already stored (a stored cell
    that does not check out is stale: it runs again, and `stale` says why)."""

    cells: list[CellSpec]
    todo: list[CellSpec]
    cached: list[CellSpec]
    stale: list[tuple[CellSpec, str]] = field(default_factory=list)
    #: key -> (cell, why it does not check out or None), for the cells this process checked
    #: against their plans' re-simulation (`store.cell_problem`): the table takes them as
    #: they are instead of reading and re-simulating them once more.
    checked: dict[str, tuple[dict[str, Any] | None, str | None]] = field(default_factory=dict)


def prepare(instances: list[tuple[Instance, InstanceSource]], solvers: list[str],
            opts: RunOptions, out: Path) -> CampaignPlan:
    """Check the options and plan the cells; raises InputError before anything is written."""
    opts.check()
    if not instances:
        raise InputError("no instance files given", field="FILES")
    if not solvers:
        raise InputError("no solvers given", field="--solvers")
    cells = plan_cells(instances, solvers, seeds=opts.seeds, time_limit_s=opts.time_limits_s,
                       options=opts.options)
    # Two solvers configured the same way on the same cell would collide; keys are unique.
    if len({c.key for c in cells}) != len(cells):
        raise InputError("the same cell is listed twice", field="--solvers")
    for c in cells:  # a plan file must land inside OUT: check every path before writing any
        plan_path(out, c)
    if opts.force:
        return CampaignPlan(cells, list(cells), [])
    by_hash = {inst.hash: inst for inst, _ in instances}
    cached: list[CellSpec] = []
    stale: list[tuple[CellSpec, str]] = []
    checked: dict[str, tuple[dict[str, Any] | None, str | None]] = {}
    for c in cells:
        row, why = read_checked_cell(out, c.key, by_hash)  # trust nothing stored
        if row is not None:
            cached.append(c)
            checked[c.key] = (row, None)
            restore_plan_copy(out, c, row)  # a crash may have lost its unsynced copy
        elif why is not None:
            stale.append((c, why))
    cached_keys = {c.key for c in cached}
    return CampaignPlan(cells, [c for c in cells if c.key not in cached_keys], cached, stale,
                        checked)


@contextlib.contextmanager
def _cell_memory(memory_mb: float):
    from aoibench.solvers.drl_base import CELL_MEMORY_ENV

    old = os.environ.get(CELL_MEMORY_ENV)
    os.environ[CELL_MEMORY_ENV] = str(int(memory_mb))
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(CELL_MEMORY_ENV, None)
        else:
            os.environ[CELL_MEMORY_ENV] = old


def not_applicable(spec: CellSpec, memory_mb: float = 0,
                   cache: dict[tuple[str, str, str], Any] | None = None) -> CellRow | None:
    """The `n/a` row of a cell whose solver does not apply to its instance, or whose estimated
    memory is over the cell limit `memory_mb` (`memory_refusal`; 0: no limit), found in the
    parent without starting a process (so a solver that does not apply costs nothing, and an
    instance too large is refused with its size rather than killed); None when it applies, or
    when asking raises (then the cell process records what happens). The answer depends on
    the solver, its config and the instance only, not the seed or the budget: `cache` (one
    run's) keeps it per (solver, config, instance)."""
    from aoibench.solvers.base import memory_refusal
    from aoibench.solvers.registry import make_solver

    t0 = time.perf_counter()
    key = (spec.solver, json.dumps(spec.config, sort_keys=True, default=str),
           spec.instance.hash)
    if cache is not None and key in cache:
        reason = cache[key]
    else:
        try:
            solver, inst = make_solver(spec.solver, **spec.config), spec.instance.load()
            # the solvers' own size checks read the cell's limit from the environment, as
            # in a cell process: here it is this run's --memory-limit, not their default
            with _cell_memory(memory_mb):
                reason = solver.applicable(inst) or memory_refusal(solver, inst, memory_mb)
        except Exception:  # noqa: BLE001 - the isolated cell process reports it properly
            reason = None
        if cache is not None:
            cache[key] = reason
    if reason is None:
        return None
    return CellRow(status="n/a", message=str(reason), wall_s=time.perf_counter() - t0,
                   solver=spec.solver, seed=spec.seed, time_limit_s=spec.time_limit_s,
                   config=spec.config)


def warm_up_run(cells: list[CellSpec], console: Console) -> dict[str, dict[str, Any]]:
    """Warm up every solver of `cells` on this process's cell server before any cell runs
    (the timing contract: once per worker, charged to no cell), print the seconds each took,
    and return them by solver label (`solver` or `solver {options}`) for run.json."""
    from aoibench.harness.isolate import warm_entry, warm_key, warm_up

    entries: dict[str, tuple[str, dict[str, Any]]] = {}
    for c in cells:
        e = warm_entry(c.to_json())
        label = c.solver + (f" {json.dumps(c.config, sort_keys=True)}"
                            if any(d.solver == c.solver and d.config != c.config
                                   for d in cells) else "")
        entries.setdefault(warm_key(e), (label, e))
    if not entries:
        return {}
    found = warm_up([e for _, e in entries.values()])
    done: dict[str, dict[str, Any]] = {}
    for k, (label, _) in entries.items():
        if k in found:
            done[label] = found[k].to_json()
    if done:
        parts = [f"{escape(label)} {w['seconds']:.2f} s" + (
            f" [red]failed: {escape(str(w['error']))}[/]" if w["error"] else "")
            for label, w in done.items()]
        console.print("warm-up, once per worker before any clock (charged to no cell): "
                      + " · ".join(parts), highlight=False, soft_wrap=True)
    return done


class _Display:
    """Live counters: done / running / failed, what runs now, elapsed and ETA; before the
    cells, the lower bounds being computed. Thread-safe: the executor's slots call it."""

    def __init__(self, total: int, console: Console, cached: int = 0) -> None:
        self.done, self.failed, self.cached = cached, 0, cached
        self.running: dict[str, CellSpec] = {}
        self.lock = threading.RLock()
        self.bound_task: Any = None
        self.total = total
        # Not a terminal (a log, a pipe, CI): plain lines, one per finished cell, never a bar
        # cut at the console's assumed width.
        self.plain = not console.is_terminal
        self.progress = Progress(
            SpinnerColumn(), TextColumn("{task.description}"), BarColumn(),
            MofNCompleteColumn(), TextColumn("elapsed"), TimeElapsedColumn(),
            TextColumn("ETA"), TimeRemainingColumn(), console=console, transient=False,
            disable=self.plain,
        )
        # Cached cells count as done, but the ETA only learns from cells that run.
        self.task = self.progress.add_task("", total=total - cached)
        self._refresh()

    def _refresh(self) -> None:
        now = next(iter(self.running.values()), None)
        where = f" · now {now.instance_name} / {now.solver}" if now else ""
        self.progress.update(
            self.task,
            description=f"done {self.done} (cached {self.cached}) · running "
                        f"{len(self.running)} · failed {self.failed}{where}",
        )

    def bounds_start(self, instances: int, jobs: int, slots: int, budget: BoundBudget) -> None:
        """The bound phase begins: its own bar, in the place of the cells' (which wait for
        it and come back with `bounds_done`)."""
        with self.lock:
            if self.plain:
                self.progress.console.print(
                    f"lower bounds before the cells: {instances} instance(s) in {jobs} job(s), "
                    f"{min(jobs, slots)} at once ({budget.describe()} each)",
                    highlight=False, soft_wrap=True, markup=False)
            self.progress.update(self.task, visible=False)
            self.bound_task = self.progress.add_task(
                f"lower bounds before the cells: {instances} instance(s) in {jobs} job(s), "
                f"{min(jobs, slots)} at once ({budget.describe()} each)", total=instances)

    def bounds_done(self) -> None:
        with self.lock:
            if self.bound_task is not None:
                self.progress.update(self.bound_task, visible=False)
            self.progress.update(self.task, visible=True)

    def bounds_advance(self, n: int) -> None:
        with self.lock:
            if self.bound_task is not None:
                self.progress.advance(self.bound_task, n)

    def start(self, spec: CellSpec) -> None:
        with self.lock:
            self.running[spec.key] = spec
            self._refresh()

    def finish(self, spec: CellSpec, row: CellRow) -> None:
        with self.lock:
            self._finish(spec, row)

    def _finish(self, spec: CellSpec, row: CellRow) -> None:
        self.running.pop(spec.key, None)
        self.done += 1
        if row.failed:
            self.failed += 1
            self.progress.console.print(
                f"[red]{escape(row.status)}[/] {escape(spec.label)}: {escape(row.message)}",
                highlight=False, soft_wrap=True, markup=True,
            )
        for w in row.warnings:
            self.progress.console.print(f"[yellow]warning[/] {escape(spec.label)}: {escape(w)}",
                                        highlight=False, soft_wrap=True, markup=True)
        self.progress.advance(self.task)
        self._refresh()
        if self.plain:
            self.progress.console.print(
                f"[{self.done}/{self.total}] {row.status} {spec.label} ({row.wall_s:.1f} s) · "
                f"running {len(self.running)} · failed {self.failed}",
                highlight=False, soft_wrap=True, markup=False)


def run_campaign(
    instances: list[tuple[Instance, InstanceSource]],
    solvers: list[str],
    opts: RunOptions,
    *,
    out: Path,
    console: Console | None = None,
    plan: CampaignPlan | None = None,
):
    """Run the missing cells of a campaign, store them, and return the rebuilt table.

    Holds the run lock of `out` throughout (`harness.lock`): a second run on the same folder
    waits (`opts.wait`) or stops with InputError naming the holder. Cells another run stored
    while this one waited count as cached, so no cell runs twice.
    """
    console = console or Console(stderr=True)
    plan = plan or prepare(instances, solvers, opts, out)

    def notify(msg: str) -> None:
        console.print(escape(msg), highlight=False, soft_wrap=True)

    with run_lock(out, wait=opts.wait, notify=notify):
        if not opts.force:
            by_hash = {inst.hash: inst for inst, _ in instances}
            done = {c.key for c in plan.todo
                    if read_checked_cell(out, c.key, by_hash)[0] is not None}
            plan = replace(plan, todo=[c for c in plan.todo if c.key not in done],
                           cached=plan.cached + [c for c in plan.todo if c.key in done])
        return _run_locked(instances, solvers, opts, out=out, console=console, plan=plan)


def _run_locked(instances: list[tuple[Instance, InstanceSource]], solvers: list[str],
                opts: RunOptions, *, out: Path, console: Console, plan: CampaignPlan):
    out.mkdir(parents=True, exist_ok=True)
    write_instances(out, instances)
    manifest = {
        "version": __version__,
        "solvers": solvers,
        "instances": [src.source for _, src in instances],
        "seeds": opts.seeds, "time_limits_s": list(opts.time_limits_s),
        "executor": opts.executor,
        "jobs": opts.jobs, "memory_mb": opts.memory_mb, "force": opts.force,
        # "off" (`--bound off`) or the budget; `bounds` says where each instance's came from
        "bound": "off" if opts.bound is None else opts.bound.to_json(),
        "bound_budget": None if opts.bound is None else opts.bound.to_json(),
        "bounds": None,
        # the cores of the machine that ran the run (each row has its own machine's too)
        "cpu_count": os.cpu_count(),
        "keys": [c.key for c in plan.cells],
        "cached": [c.key for c in plan.cached],
        "stale": {c.key: why for c, why in plan.stale},
        "ran": [],
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "finished": None,
    }
    # Written first: a run killed half-way still says which cells belong to it.
    atomic_write_text(out / "run.json", json.dumps(manifest, indent=1) + "\n")

    display = _Display(len(plan.cells), console, cached=len(plan.cached))
    # One bound per instance and budget, computed once (before the cells, never in a cell's
    # time) and stored in OUT/bounds/ and in the bound cache shared by every results folder;
    # a later run, or a run into another folder, reads it back. None: `--bound off`.
    book = (None if opts.bound is None
            else BoundBook(out, opts.bound, BoundCache()))
    jobs = opts.jobs or default_jobs()

    def on_done(spec: CellSpec, raw: dict[str, Any] | CellRow) -> None:
        """The parent's checks of a finished cell, in the slot that ran it (the executor calls
        it there, before the slot takes the next cell: checking never runs beside N cells)."""
        row = raw if isinstance(raw, CellRow) else CellRow.from_worker(raw, spec.time_limit_s)
        inst = spec.instance.load()
        if book is not None:
            row = check_row(inst, row, book)  # a bound above the plan: error
        data = write_cell(out, spec, row)
        # The worker's row checked against its plan's re-simulation here, as the table would
        # check it read back (the JSON it was stored as).
        data = json.loads(json.dumps(data, default=str))
        problem = cell_problem(data, inst, spec.key)
        with display.lock:
            plan.checked[spec.key] = (data, problem)
            manifest["ran"].append(spec.key)
            display.finish(spec, row)

    if plan.stale:
        console.print(f"[yellow]{len(plan.stale)} stored cell(s) did not check out against "
                      "their plans and run again[/] (first: "
                      f"{plan.stale[0][0].label}: {plan.stale[0][1]})", highlight=False)
    with display.progress:
        todo = []
        asked: dict[tuple[str, str, str], Any] = {}  # once per (solver, config, instance)
        for spec in plan.todo:  # cells whose solver does not apply: n/a, no process
            row = not_applicable(spec, opts.memory_mb, asked)
            if row is None:
                todo.append(spec)
            else:
                display.start(spec)
                on_done(spec, row)
        if book is not None:
            manifest["bounds"] = _bound_phase(todo, book, jobs, opts, display, console)
        if opts.executor != "ray":  # Ray workers warm up each on its first cell of a solver
            manifest["warm_up"] = warm_up_run(todo, console)
        atomic_write_text(out / "run.json", json.dumps(manifest, indent=1) + "\n")
        if opts.executor == "ray":
            run_ray(todo, jobs=opts.jobs, address=opts.address, memory_mb=opts.memory_mb,
                    grace_s=opts.grace_s, on_start=display.start, on_done=on_done)
        else:
            run_local(todo, jobs=jobs, memory_mb=opts.memory_mb,
                      grace_s=opts.grace_s, on_start=display.start, on_done=on_done)
    os.sync()  # the plan files, written unsynced (`store.write_plan_copy`)
    manifest["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    atomic_write_text(out / "run.json", json.dumps(manifest, indent=1) + "\n")
    return build_table(out, manifest["keys"], {inst.hash: inst for inst, _ in instances},
                       checked=plan.checked)


def _bound_phase(todo: list[CellSpec], book: BoundBook, jobs: int, opts: RunOptions,
                 display: _Display, console: Console) -> dict[str, Any]:
    """The lower bounds of the instances of the cells to run, before the first cell starts:
    those the folder or the cache holds (checked: `lowerbound.bound_problem`) are taken, the
    rest computed in up to `jobs` bound jobs at once (`executors.compute_missing_bounds`). The
    bound jobs count as jobs: no cell runs beside them, so every cell gets the CPU its budget
    says. Returns what run.json records: which instances' bounds came from where."""
    t0 = time.perf_counter()
    sources = list({c.instance.hash: c.instance for c in todo}.values())
    computed = compute_missing_bounds(
        sources, book, jobs=jobs, memory_mb=opts.memory_mb, grace_s=opts.grace_s,
        on_start=lambda n, k: display.bounds_start(n, k, jobs, book.budget),
        on_batch=display.bounds_advance)
    display.bounds_done()
    seconds = round(time.perf_counter() - t0, 2)
    names = {c.instance.hash: c.instance_name for c in todo}
    where: dict[str, list[str]] = {FOLDER: [], CACHE: [], COMPUTED: []}
    for h in names:
        where.setdefault(book.source.get(h, COMPUTED), []).append(names[h])
    for path, why in book.rejected:
        console.print(f"[yellow]warning[/] stored bound {escape(path)} did not check out "
                      f"({escape(why)}): not used, replaced", highlight=False,
                      soft_wrap=True)
    for path, why in getattr(book.cache, "unwritable", ())[:1]:
        console.print(f"[yellow]warning[/] the bound cache cannot be written ({escape(path)}: "
                      f"{escape(why)}): the next run into another folder computes its bounds "
                      "again", highlight=False, soft_wrap=True)
    if names:
        console.print(f"lower bounds ({book.budget.describe()}): {len(computed)} computed "
                      f"in {seconds:g} s before the cells, {len(where[CACHE])} from the bound "
                      f"cache, {len(where[FOLDER])} already in the folder", highlight=False,
                      soft_wrap=True)
    return {"computed": where[COMPUTED], "from_cache": where[CACHE],
            "in_folder": where[FOLDER], "rejected": [list(r) for r in book.rejected],
            "seconds": seconds,
            "cache": str(getattr(book.cache, "root", "")) or None}
