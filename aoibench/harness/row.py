"""The row of one cell: one typed record for every way a cell ends.

Every cell, whatever happened to it, becomes a `CellRow`: the child process's solve (`cell.py`),
the parent's `n/a` shortcut (`runner.not_applicable`), and what the process or the Ray task
reports when the child left no row (`from_worker`: killed at the deadline, by a signal, out of
memory, a lost node). Its JSON (`to_json`) is the cell file: a flat object whose score fields
are those of `aoibench.problem.scoring.Score` and `extra_metrics`, so tables and reports read
it directly.

Statuses (`aoibench.solvers.base`), one meaning each: `optimal`, `feasible`, `timeout` carry a
plan (`timeout`: the solver's own limit stopped it); `error`, `overtime` (killed at the
harness's deadline), `killed` (a signal, out of memory) and `n/a` carry none.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

from aoibench import __version__
from aoibench.solvers.base import (
    FAILED_STATUSES,
    NO_PLAN_STATUSES,
    OVERTIME,
    PLAN_STATUSES,
    STATUSES,
)

#: Score fields of a cell with a plan (the docs/problem.md §5 scores and the extra metrics).
SCORE_KEYS = ("weighted_aoi", "mean_aoi", "final_energy", "mean_final_energy", "aoi_trace",
              "energy_trace", "overrides", "out_of_coverage", "clipped", "peak_aoi",
              "never_delivered", "stale_share", "stale_threshold", "landed_at_slot")


def renamed_set(d: dict[str, Any]) -> dict[str, Any]:
    """A cell file of before the rename: its `family` held the instance set, so it becomes
    `set` and the solver's family is unknown (""). A file with `set` is read as it is."""
    if "set" in d or "family" not in d:
        return d
    return {**{k: v for k, v in d.items() if k != "family"}, "set": d["family"], "family": ""}


@dataclass(frozen=True)
class CellRow:
    """One finished cell (module docstring). Fields that do not apply are None / empty and are
    left out of the JSON."""

    status: str
    message: str = ""
    wall_s: float = 0.0
    solver: str = ""
    seed: int = 0
    time_limit_s: float | None = None
    config: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    version: str = __version__
    # the cell's identity, set by the parent (`with_identity`)
    key: str = ""
    instance: str = ""
    set: str = ""  # the instance's set (folder); before it was stored as `family`
    family: str = ""  # the solver's family (`Solver.family`), so a report needs no registry
    instance_hash: str = ""
    instance_file: str = ""
    # a cell with a plan
    plan: dict[str, Any] | None = None
    scores: dict[str, Any] = field(default_factory=dict)  # SCORE_KEYS
    anytime: list[list[float]] = field(default_factory=list)  # harness scores
    anytime_plans: list[dict[str, Any]] = field(default_factory=list)
    anytime_plan: list[int] = field(default_factory=list)
    best_bound: float | None = None
    certified_gap: float | None = None
    bound_budget: dict[str, Any] | None = None  # BoundBudget.to_json() of best_bound
    # how the bound was reached: its method (relaxation-R, fleet-lagrangian), whether the
    # clock cut the fleet bound before its budget's steps, and a sentence saying so
    bound_method: str | None = None
    bound_cut: bool | None = None
    bound_note: str | None = None
    # the cell process's peak resident memory (MiB; the isolated child's own, set by it)
    peak_rss_mib: float | None = None
    #: seconds the worker spent warming this solver up (`Solver.warm_up`, once per worker,
    #: before any clock): shown per solver, charged to no cell
    warmup_s: float | None = None
    # the 1-minute load average of the machine that ran the cell process, as it started and
    # as it ended, and that machine's cores (`executors.run_measured`): a load above the cores
    # means the cell's wall-clock budget was shared (the report lists such cells)
    load_start: float | None = None
    load_end: float | None = None
    cpu_count: int | None = None
    # what went wrong or is worth knowing
    warnings: tuple[str, ...] = ()
    traceback: str | None = None
    stderr: str | None = None

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"unknown cell status {self.status!r}")
        if (self.plan is not None) != (self.status in PLAN_STATUSES):
            raise ValueError(f"status {self.status!r} "
                             f"{'with' if self.plan is not None else 'without'} a plan")

    @property
    def failed(self) -> bool:
        return self.status in FAILED_STATUSES

    @property
    def weighted_aoi(self) -> float | None:
        w = self.scores.get("weighted_aoi")
        return None if w is None else float(w)

    def to_json(self) -> dict[str, Any]:
        """The cell file: flat, score fields at the top level, empty optional fields left out."""
        # Shallow: `asdict` deep-copies the plan and traces (4 ms of a 10 ms cell); the JSON
        # is written or sent at once, so sharing the row's objects is safe.
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        scores = d.pop("scores")
        out: dict[str, Any] = {}
        for k, v in d.items():
            if v is None and k in ("plan", "traceback", "stderr", "best_bound",
                                   "certified_gap", "bound_budget", "bound_method",
                                   "bound_cut", "bound_note", "peak_rss_mib",
                                   "warmup_s", "load_start", "load_end", "cpu_count"):
                continue
            if k in ("anytime", "anytime_plans", "anytime_plan") and self.plan is None:
                continue
            if k == "warnings":
                if not v:
                    continue
                v = list(v)
            out[k] = v
        out.update(scores)
        return out

    @staticmethod
    def from_json(d: dict[str, Any]) -> CellRow:
        """A row from a cell file or a child's JSON (unknown keys are ignored)."""
        names = {f.name for f in fields(CellRow)} - {"scores", "warnings"}
        d = renamed_set(d)
        kw: dict[str, Any] = {k: d[k] for k in names if k in d}
        kw["scores"] = {k: d[k] for k in SCORE_KEYS if k in d}
        kw["warnings"] = tuple(str(w) for w in d.get("warnings") or ())
        return CellRow(**kw)

    @staticmethod
    def from_worker(d: dict[str, Any], time_limit_s: float | None = None) -> CellRow:
        """What a cell process or Ray task handed back. A row the child wrote is read as it
        is; the outcomes the process runner reports without one keep their message, and its
        deadline kill (status `timeout`, no plan) is `overtime`: `timeout` means a plan."""
        status = d.get("status")
        if "plan" not in d and status == "timeout":
            status = OVERTIME
        if status not in STATUSES:
            status, d = "error", {**d, "message": f"unknown status {status!r}: "
                                                  f"{d.get('message', '')}"}
        if "plan" in d and status not in PLAN_STATUSES:
            d = {k: v for k, v in d.items() if k != "plan"}
        if "plan" not in d and status in NO_PLAN_STATUSES:
            d = {k: v for k, v in d.items() if k not in SCORE_KEYS}
        row = CellRow.from_json({**d, "status": status})
        if row.time_limit_s is None and time_limit_s is not None:
            row = replace(row, time_limit_s=time_limit_s)
        return row

    def with_identity(self, **ident: Any) -> CellRow:
        """The row with the cell's identity (key, instance, family, instance_hash, ...)."""
        return replace(self, **ident)

    def as_failure(self, status: str, message: str) -> CellRow:
        """The row turned into a failure without a plan (a trace or a bound that does not
        check out): the scores and plans go, the message says why."""
        return replace(self, status=status, message=message, plan=None, scores={},
                       anytime=[], anytime_plans=[], anytime_plan=[], best_bound=None,
                       certified_gap=None, bound_budget=None, bound_method=None,
                       bound_cut=None, bound_note=None)
