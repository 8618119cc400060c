"""Executors: where the cells of a campaign run. Both call `isolate.run_isolated` on each cell
(through `run_measured`, which adds the machine's load), so a cell's row is the same whichever
executor ran it (its wall time and load aside).

- `local`: `jobs` slots (threads) on this machine, each driving one cell process at a time and
  then the parent's checks of that cell (`on_done`: re-simulation, bound check, storing)
  before it takes the next cell: the work is in the child processes and in those checks, so
  at most `jobs` processes (or threads doing the parent's checks) are ever busy.
- `ray`: one Ray task per cell on a Ray cluster (`address`), or on a local Ray started with
  `jobs` CPUs (default 2) when no address is given. Ray is optional: `pip install aoibench[ray]`.
  A finished task's row is checked before the next task is submitted, so a local Ray stays at
  `jobs` busy processes too.

`--jobs N` means at most N busy processes, bound jobs included: the instances' lower bounds
that neither the results folder nor the bound cache holds are computed by
`compute_missing_bounds` *before* the first cell starts, in up to N forked children of the cell
server at once (`isolate.bounds_isolated`, a batch of small instances per child), never beside
a running cell: a cell's wall-clock budget is then the CPU it was promised (docs/harness.md,
*Bound check*, argues the choice).
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_EXCEPTION, Future, ThreadPoolExecutor, wait
from typing import Any

from aoibench.harness.cells import CellSpec, InstanceSource
from aoibench.harness.isolate import bounds_isolated, kill_all, run_isolated
from aoibench.harness.lowerbound import BoundBook, StoredBound, compute_bounds
from aoibench.harness.row import CellRow
from aoibench.problem import InputError, Instance

EXECUTORS = ("local", "ray")
#: Times Ray reruns a cell whose worker process or node died (a lost node loses no cell).
MAX_RAY_RETRIES = 3

OnStart = Callable[[CellSpec], None]
#: Gets a cell process's JSON row (`isolate.run_isolated`) or a `CellRow`.
OnDone = Callable[[CellSpec, "dict[str, Any] | CellRow"], None]


def require_ray() -> Any:
    """Import ray, or explain how to get it (checked before any cell runs)."""
    try:
        import ray
    except ImportError:
        raise InputError(
            "the ray executor needs Ray: pip install 'aoibench[ray]'", field="--executor"
        ) from None
    return ray


def load_average() -> float | None:
    """The machine's 1-minute load average (None where the platform has none)."""
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None


def run_measured(spec: dict[str, Any], *, memory_mb: int, grace_s: float) -> dict[str, Any]:
    """`isolate.run_isolated(spec)`'s row with `load_start` and `load_end` (the 1-minute load
    average of the machine that ran the cell, as it started and as it ended) and that
    machine's `cpu_count`: a cell that ran with the load above the core count shared its
    wall-clock budget, and the report says so. It runs where the cell runs (a Ray task on its
    node), so the load is that machine's."""
    load_start = load_average()
    row = run_isolated(spec, memory_mb=memory_mb, grace_s=grace_s)
    return {**row, "load_start": load_start, "load_end": load_average(),
            "cpu_count": os.cpu_count()}


#: Most instances in one bound job (its spec and result travel as JSON).
BATCH = 64


def bound_batches(insts: list[Instance], jobs: int) -> list[list[int]]:
    """Indices of `insts` grouped into bound jobs: an instance whose fleet bound is too large
    to step with others (`bounds.BATCH_MAX_ENTRIES`) alone, the small ones packed, largest
    first, into at least `min(jobs, count)` jobs of at most BATCH_MAX_ENTRIES working entries
    and BATCH instances. One job is then one stacked ascent under one clock, so it ends within
    the budget's seconds (`compute_bounds` would run a second stack after the first, under the
    deadline of one), and N slots share the work."""
    from aoibench.problem.bounds import BATCH_MAX_ENTRIES, FLEET_MAX_ENTRIES, fleet_size

    alone: list[list[int]] = []
    small: list[tuple[int, int]] = []
    for i, inst in enumerate(insts):
        n = fleet_size(inst) if inst.n_devices else 0
        if BATCH_MAX_ENTRIES < n <= FLEET_MAX_ENTRIES:
            alone.append([i])
        else:  # small, or refused (then only relaxation R is computed: no entries)
            small.append((0 if n > FLEET_MAX_ENTRIES else n, i))
    small.sort(key=lambda x: (-x[0], x[1]))
    total = sum(n for n, _ in small)
    k = max(min(jobs, len(small)), math.ceil(total / BATCH_MAX_ENTRIES),
            math.ceil(len(small) / BATCH)) if small else 0
    bins: list[list[int]] = [[] for _ in range(k)]
    sizes = [0] * k
    for n, i in small:
        j = min(range(len(bins)), key=lambda b: sizes[b])
        if bins[j] and (sizes[j] + n > BATCH_MAX_ENTRIES or len(bins[j]) >= BATCH):
            bins.append([])
            sizes.append(0)
            j = len(bins) - 1
        bins[j].append(i)
        sizes[j] += n
    return alone + [sorted(b) for b in bins if b]


def compute_missing_bounds(sources: list[InstanceSource], book: BoundBook, *, jobs: int,
                           memory_mb: int, grace_s: float,
                           on_start: Callable[[int, int], None] | None = None,
                           on_batch: Callable[[int], None] | None = None) -> list[str]:
    """Compute the bound of every instance of `sources` that `book` does not hold (known, in
    the results folder or in the cache, each checked), before any cell runs: `bound_batches`
    jobs, at most `jobs` at once, each in a forked child of the cell server
    (`isolate.bounds_isolated`, the same values as `compute_bound` one by one) under the cells'
    memory limit, or, when no child can run one, in this slot's thread. Each bound goes into
    the book, which stores it in the folder and the cache. `on_start(instances, batches)` is
    called once with what is to compute, `on_batch(n)` as each job's n instances are done.
    Returns the hashes computed."""
    by_hash = {src.hash: src for src in sources}
    missing = book.find([src.load() for src in by_hash.values()])
    todo: list[tuple[Instance, InstanceSource]] = [(i, by_hash[i.hash]) for i in missing]
    if not todo:
        return []
    batches = bound_batches([inst for inst, _ in todo], jobs)
    if on_start is not None:
        on_start(len(todo), len(batches))

    def job(batch: list[int]) -> list[StoredBound]:
        insts = [todo[i][0] for i in batch]
        found = bounds_isolated([todo[i][1].to_json() for i in batch], budget=book.budget,
                                memory_mb=memory_mb, grace_s=grace_s)
        if found is None or [b.instance_hash for b in found] != [i.hash for i in insts]:
            found = compute_bounds(insts, book.budget)  # no server, or the child failed
        return [book.store(b) for b in found]

    pool = ThreadPoolExecutor(max_workers=max(1, jobs), thread_name_prefix="aoibench-bounds")
    try:
        futures = {pool.submit(job, b): b for b in batches}
        pending: set[Future] = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_EXCEPTION)
            for fut in done:
                fut.result()
                if on_batch is not None:
                    on_batch(len(futures[fut]))
    except BaseException:
        kill_all()  # Ctrl-C: no bound child keeps running
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return [inst.hash for inst, _ in todo]


def run_local(cells: Iterable[CellSpec], *, jobs: int, memory_mb: int, grace_s: float,
              on_start: OnStart, on_done: OnDone) -> None:
    """Run cells in `jobs` slots: each slot runs a cell process, then `on_done` (the parent's
    checks and storing of that cell) in its own thread, and only then takes the next cell, so
    at most `jobs` processes or checks are busy at once. `on_start` and `on_done` are called
    from the slots' threads (concurrently: they must be thread-safe)."""
    cells = list(cells)
    it = iter(cells)
    take = threading.Lock()
    stop = threading.Event()

    def slot() -> None:
        while not stop.is_set():
            with take:
                spec = next(it, None)
            if spec is None:
                return
            on_start(spec)
            row = run_measured(spec.to_json(), memory_mb=memory_mb, grace_s=grace_s)
            on_done(spec, row)

    pool = ThreadPoolExecutor(max_workers=max(1, jobs), thread_name_prefix="aoibench-cell")
    try:
        pending: set[Future] = {pool.submit(slot) for _ in range(min(jobs, len(cells)))}
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_EXCEPTION)
            for fut in done:
                fut.result()  # a failure of the parent's own code stops the run
    except BaseException:
        stop.set()
        kill_all()  # Ctrl-C: no orphan solver keeps running
        raise
    finally:
        stop.set()
        pool.shutdown(wait=True, cancel_futures=True)


def run_ray(cells: Iterable[CellSpec], *, jobs: int | None, address: str | None,
            memory_mb: int, grace_s: float, on_start: OnStart, on_done: OnDone) -> None:
    """Run cells as Ray tasks (one CPU each); results come back to this process, where each
    is checked (`on_done`) before the next task is submitted in its place."""
    ray = require_ray()
    cells = list(cells)
    started_here = not ray.is_initialized()
    if started_here:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=jobs or 2, include_dashboard=False, log_to_driver=False)
    try:
        # A cell's own failures come back as its row (run_isolated runs it in a child
        # process); what Ray retries is a task whose worker or node died under it.
        task = ray.remote(num_cpus=1, max_retries=MAX_RAY_RETRIES)(run_measured)
        refs: dict[Any, CellSpec] = {}
        # Keep about one task per cluster CPU in flight, so "running" means running and
        # Ctrl-C has little to cancel.
        capacity = max(1, int(ray.cluster_resources().get("CPU", 1)))
        it = iter(cells)

        def submit() -> None:
            spec = next(it, None)
            if spec is not None:
                on_start(spec)
                refs[task.remote(spec.to_json(), memory_mb=memory_mb, grace_s=grace_s)] = spec

        for _ in range(capacity):
            submit()
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=0.5)
            for ref in ready:
                spec = refs.pop(ref)
                try:
                    row = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a lost worker is a failed cell
                    row = CellRow(
                        status="killed", solver=spec.solver, seed=spec.seed,
                        time_limit_s=spec.time_limit_s, config=spec.config,
                        message=f"Ray task failed: {type(exc).__name__}: {exc}"[:500])
                on_done(spec, row)  # checked in its slot, before the slot takes the next
                submit()
    except BaseException:
        for ref in list(locals().get("refs", {})):
            ray.cancel(ref, force=True)
        raise
    finally:
        if started_here:
            ray.shutdown()
