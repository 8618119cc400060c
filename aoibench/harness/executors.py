"""Executors: where the cells of a campaign run. Both call `isolate.run_isolated` on each cell,
so a cell's row is the same whichever executor ran it (its wall time aside).

- `local`: `jobs` threads on this machine, each driving one cell process at a time (the work is
  in the child processes; the threads only wait on them).
- `ray`: one Ray task per cell on a Ray cluster (`address`), or on a local Ray started with
  `jobs` CPUs (default 2) when no address is given. Ray is optional: `pip install aoibench[ray]`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from typing import Any

from aoibench.harness.cells import CellSpec
from aoibench.harness.isolate import kill_all, run_isolated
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


def run_local(cells: Iterable[CellSpec], *, jobs: int, memory_mb: int, grace_s: float,
              on_start: OnStart, on_done: OnDone) -> None:
    """Run cells on `jobs` concurrent cell processes; `on_done` is called in this thread."""
    cells = list(cells)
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
        while pending:
            done, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for fut in done:
                spec = pending.pop(fut)
                on_done(spec, fut.result())
                submit(pool)
    except BaseException:
        kill_all()  # Ctrl-C: no orphan solver keeps running
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def run_ray(cells: Iterable[CellSpec], *, jobs: int | None, address: str | None,
            memory_mb: int, grace_s: float, on_start: OnStart, on_done: OnDone) -> None:
    """Run cells as Ray tasks (one CPU each); results come back to this process."""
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
                on_done(spec, row)
                submit()
    except BaseException:
        for ref in list(locals().get("refs", {})):
            ray.cancel(ref, force=True)
        raise
    finally:
        if started_here:
            ray.shutdown()
