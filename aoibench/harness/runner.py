"""The campaign runner behind `aoibench run`: plan the cells, skip the cached ones, run the rest
on an executor with a live progress display, store every finished cell, rebuild the table."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console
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
from aoibench.harness.campaign import (
    CellSpec,
    InstanceSource,
    build_table,
    is_done,
    plan_cells,
    write_cell,
    write_instances,
)
from aoibench.harness.cell import check_row
from aoibench.harness.executors import EXECUTORS, require_ray, run_local, run_ray
from aoibench.harness.isolate import DEFAULT_GRACE_S, DEFAULT_MEMORY_MB
from aoibench.problem import InputError, Instance
from aoibench.solvers.base import FAILED_STATUSES


@dataclass(frozen=True)
class RunOptions:
    """Everything `aoibench run` was asked for, checked by `check`."""

    seeds: int = 1
    time_limit_s: float | None = 120.0
    executor: str = "local"
    jobs: int | None = None
    address: str | None = None
    force: bool = False
    memory_mb: int = DEFAULT_MEMORY_MB
    grace_s: float = DEFAULT_GRACE_S
    options: dict[str, dict[str, Any]] = field(default_factory=dict)

    def check(self) -> None:
        if self.seeds < 1:
            raise InputError(f"expected at least 1 seed, got {self.seeds}", field="--seeds")
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            raise InputError(f"expected a positive time limit, got {self.time_limit_s}",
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
        if self.executor == "ray":
            require_ray()


@dataclass(frozen=True)
class CampaignPlan:
    """The cells of a run, split into those to run and those already stored."""

    cells: list[CellSpec]
    todo: list[CellSpec]
    cached: list[CellSpec]


def prepare(instances: list[tuple[Instance, InstanceSource]], solvers: list[str],
            opts: RunOptions, out: Path) -> CampaignPlan:
    """Check the options and plan the cells; raises InputError before anything is written."""
    opts.check()
    if not instances:
        raise InputError("no instance files given", field="FILES")
    if not solvers:
        raise InputError("no solvers given", field="--solvers")
    cells = plan_cells(instances, solvers, seeds=opts.seeds, time_limit_s=opts.time_limit_s,
                       options=opts.options)
    # Two solvers configured the same way on the same cell would collide; keys are unique.
    if len({c.key for c in cells}) != len(cells):
        raise InputError("the same cell is listed twice", field="--solvers")
    cached = [] if opts.force else [c for c in cells if is_done(out, c.key)]
    cached_keys = {c.key for c in cached}
    return CampaignPlan(cells, [c for c in cells if c.key not in cached_keys], cached)


class _Display:
    """Live counters: done / running / failed, what runs now, elapsed and ETA."""

    def __init__(self, total: int, console: Console, cached: int = 0) -> None:
        self.done, self.failed, self.cached = cached, 0, cached
        self.running: dict[str, CellSpec] = {}
        self.progress = Progress(
            SpinnerColumn(), TextColumn("{task.description}"), BarColumn(),
            MofNCompleteColumn(), TextColumn("elapsed"), TimeElapsedColumn(),
            TextColumn("ETA"), TimeRemainingColumn(), console=console, transient=False,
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

    def start(self, spec: CellSpec) -> None:
        self.running[spec.key] = spec
        self._refresh()

    def finish(self, spec: CellSpec, row: dict[str, Any]) -> None:
        self.running.pop(spec.key, None)
        self.done += 1
        if row.get("status") in FAILED_STATUSES:
            self.failed += 1
            self.progress.console.print(
                f"[red]{row['status']}[/] {spec.label}: {row.get('message', '')}",
                highlight=False, soft_wrap=True, markup=True,
            )
        self.progress.advance(self.task)
        self._refresh()


def run_campaign(
    instances: list[tuple[Instance, InstanceSource]],
    solvers: list[str],
    opts: RunOptions,
    *,
    out: Path,
    console: Console | None = None,
    plan: CampaignPlan | None = None,
):
    """Run the missing cells of a campaign, store them, and return the rebuilt table."""
    console = console or Console(stderr=True)
    plan = plan or prepare(instances, solvers, opts, out)
    out.mkdir(parents=True, exist_ok=True)
    write_instances(out, instances)
    manifest = {
        "version": __version__,
        "solvers": solvers,
        "instances": [src.source for _, src in instances],
        "seeds": opts.seeds, "time_limit_s": opts.time_limit_s, "executor": opts.executor,
        "jobs": opts.jobs, "memory_mb": opts.memory_mb, "force": opts.force,
        "keys": [c.key for c in plan.cells],
        "cached": [c.key for c in plan.cached],
        "ran": [],
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "finished": None,
    }
    # Written first: a run killed half-way still says which cells belong to it.
    atomic_write_text(out / "run.json", json.dumps(manifest, indent=1) + "\n")

    display = _Display(len(plan.cells), console, cached=len(plan.cached))

    def on_done(spec: CellSpec, row: dict[str, Any]) -> None:
        check_row(spec.instance.load(), row)  # a bound above the plan: status error
        write_cell(out, spec, row)
        manifest["ran"].append(spec.key)
        display.finish(spec, row)

    with display.progress:
        if opts.executor == "ray":
            run_ray(plan.todo, jobs=opts.jobs, address=opts.address, memory_mb=opts.memory_mb,
                    grace_s=opts.grace_s, on_start=display.start, on_done=on_done)
        else:
            run_local(plan.todo, jobs=opts.jobs or 1, memory_mb=opts.memory_mb,
                      grace_s=opts.grace_s, on_start=display.start, on_done=on_done)
    manifest["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    atomic_write_text(out / "run.json", json.dumps(manifest, indent=1) + "\n")
    return build_table(out, manifest["keys"], {inst.hash: inst for inst, _ in instances})
