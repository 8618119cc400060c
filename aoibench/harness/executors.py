"""Executors: where the cells of a campaign run. Both call `isolate.run_isolated` on each cell,
so a cell's row is the same whichever executor ran it (its wall time aside).

- `local`: `jobs` threads on this machine, each driving one cell process at a time (the work is
  in the child processes; the threads only wait on them).
- `ray`: one Ray task per cell on a Ray cluster (`address`), or on a local Ray started with
  `jobs` CPUs (default 2) when no address is given. Ray is optional: `pip install aoibench[ray]`.

Both compute the instances' lower bounds (the run's `lowerbound.BoundBook`, which the runner
checks every plan against) beside the cells: `BoundPrefetch` computes them in campaign order,
a batch of instances at a time (`lowerbound.compute_bounds`: the same values as one by one),
each batch in a forked child of the cell server (`isolate.bounds_isolated`), puts each into the
book and stores it in the results folder, and a finished cell is handed to `on_done` once its
instance's bound is there (the next cells run meanwhile). The bound is the same function with
the same budget as the book would compute itself; this only moves it off the runner's critical
path (and out of its process).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from typing import Any

from aoibench.harness.cells import CellSpec
from aoibench.harness.isolate import bounds_isolated, kill_all, run_isolated
from aoibench.harness.lowerbound import BoundBook, write_bound
from aoibench.harness.row import CellRow
from aoibench.problem import InputError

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


#: Instances per bound job of `BoundPrefetch`: the first job is small, so the first cells are
#: stored early; later ones take up to BATCH (small instances' fleet bounds step together).
FIRST_BATCH, BATCH = 4, 64


class BoundPrefetch:
    """Compute the bound of each instance of `cells` (in their order, a batch of instances at a
    time, `lowerbound.compute_bounds`: the same values as one by one) in a forked child, into
    `book` (and its results folder); `ready(spec)` says whether the bound of the spec's
    instance is there or its job failed (then the book computes it in the caller, as without
    prefetching), `wait(spec)` blocks until then. Instances the book has already, or finds
    stored, are skipped; with no book nothing is prefetched."""

    def __init__(self, cells: list[CellSpec], book: BoundBook | None, *, memory_mb: int,
                 grace_s: float) -> None:
        self.events: dict[str, threading.Event] = {}
        self.book = book
        todo = []
        for c in cells if book is not None else []:
            h = c.instance.hash
            if h not in self.events and not book.has(c.instance.load()):
                self.events[h] = threading.Event()
                todo.append(c.instance)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, args=(todo, memory_mb, grace_s),
                                       daemon=True, name="aoibench-bounds")
        self.thread.start()

    def _run(self, todo: list[Any], memory_mb: int, grace_s: float) -> None:
        book = self.book
        i, size = 0, FIRST_BATCH
        while i < len(todo):
            batch, i, size = todo[i: i + size], i + size, BATCH
            try:
                if not self.stop.is_set() and book is not None:
                    found = bounds_isolated([src.to_json() for src in batch],
                                            budget=book.budget, memory_mb=memory_mb,
                                            grace_s=grace_s)
                    for bound in found or []:
                        if book.out is not None:
                            write_bound(book.out, bound)
                        book.put(bound)
            except Exception:  # noqa: BLE001 - the book computes the bound itself then
                pass
            finally:
                for src in batch:
                    self.events[src.hash].set()

    def ready(self, spec: CellSpec) -> bool:
        ev = self.events.get(spec.instance.hash)
        return ev is None or ev.is_set()

    def wait(self, spec: CellSpec) -> None:
        ev = self.events.get(spec.instance.hash)
        if ev is not None:
            ev.wait()

    def close(self) -> None:
        self.stop.set()


def run_local(cells: Iterable[CellSpec], *, jobs: int, memory_mb: int, grace_s: float,
              on_start: OnStart, on_done: OnDone, book: BoundBook | None = None) -> None:
    """Run cells on `jobs` concurrent cell processes; `on_done` is called in this thread, once
    the cell's instance bound is computed (`BoundPrefetch`). A finished cell's slot is refilled
    before `on_done` runs, so the next cell runs while this thread stores the last one."""
    cells = list(cells)
    bounds = BoundPrefetch(cells, book, memory_mb=memory_mb, grace_s=grace_s)
    pending: dict[Future, CellSpec] = {}
    it = iter(cells)

    def submit(pool: ThreadPoolExecutor) -> bool:
        spec = next(it, None)
        if spec is None:
            return False
        on_start(spec)
        pending[pool.submit(run_isolated, spec.to_json(), memory_mb=memory_mb,
                            grace_s=grace_s)] = spec
        return True

    pool = ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="aoibench-cell")
    try:
        for _ in range(jobs):
            if not submit(pool):
                break
        # Finished cells whose instance's bound is still being computed wait here (in
        # order) while the next cells run: only a plan is checked against the bound.
        held: list[tuple[CellSpec, dict[str, Any]]] = []
        while pending or held:
            if pending:
                done, _ = wait(pending, timeout=0.05 if held else 0.5,
                               return_when=FIRST_COMPLETED)
            else:  # all cells ran: the rest only waits for bounds
                bounds.wait(held[0][0])
                done = set()
            finished = [(pending.pop(fut), fut.result()) for fut in done]
            for _ in finished:
                submit(pool)
            held.extend(finished)
            keep = []
            for spec, row in held:
                if "plan" in row and not bounds.ready(spec):
                    keep.append((spec, row))
                else:
                    on_done(spec, row)
            held = keep
    except BaseException:
        bounds.close()
        kill_all()  # Ctrl-C: no orphan solver keeps running
        raise
    finally:
        bounds.close()
        pool.shutdown(wait=True, cancel_futures=True)


def run_ray(cells: Iterable[CellSpec], *, jobs: int | None, address: str | None,
            memory_mb: int, grace_s: float, on_start: OnStart, on_done: OnDone,
            book: BoundBook | None = None) -> None:
    """Run cells as Ray tasks (one CPU each); results come back to this process."""
    ray = require_ray()
    cells = list(cells)
    bounds = BoundPrefetch(cells, book, memory_mb=memory_mb, grace_s=grace_s)
    started_here = not ray.is_initialized()
    if started_here:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=jobs or 2, include_dashboard=False, log_to_driver=False)
    try:
        # A cell's own failures come back as its row (run_isolated runs it in a child
        # process); what Ray retries is a task whose worker or node died under it.
        task = ray.remote(num_cpus=1, max_retries=MAX_RAY_RETRIES)(run_isolated)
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
                submit()
                if "plan" in row:
                    bounds.wait(spec)
                on_done(spec, row)
    except BaseException:
        for ref in list(locals().get("refs", {})):
            ray.cancel(ref, force=True)
        raise
    finally:
        bounds.close()
        if started_here:
            ray.shutdown()
