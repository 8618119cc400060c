"""The one lower bound of an instance that a run checks its cells against and a report shows.

It is computed once per instance and budget by the run (in the parent, never charged to a cell)
and stored in the results folder as `OUT/bounds/<instance hash>__<budget>.json`; `aoibench
report` and `aoibench verify` only read it. A budget is wall seconds *and* an iteration cap of
the fleet bound's subgradient steps, and the stored bound records how many steps it took: the
steps are deterministic, so `aoibench verify` recomputes the same value by running that many
steps with no clock (`recompute`), whatever the machine's speed.

The value is the larger of relaxation R and the fleet bound of `aoibench.problem.bounds` (the
module docstring there argues both): the composition of `lower_bound`, but with the fleet
bound's step count kept and its iteration cap given, which `lower_bound` does not expose.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aoibench.fileio import atomic_write_text
from aoibench.problem import Instance
from aoibench.safepath import safe_join

#: Version of the bound methods (a tighter method gives new files, never a stale value).
BOUND_VERSION = "fleet-1"


@dataclass(frozen=True)
class BoundBudget:
    """What the fleet bound may spend: wall seconds and subgradient steps, whichever ends
    first (the stall rule of `fleet_bound` may stop it earlier)."""

    seconds: float
    iters: int

    @property
    def tag(self) -> str:
        """The budget in file names and reports: `20s-3000it`."""
        return f"{self.seconds:g}s-{self.iters}it"

    def describe(self) -> str:
        return f"{self.seconds:g} s / {self.iters} subgradient steps"

    def to_json(self) -> dict[str, Any]:
        return {"seconds": self.seconds, "iters": self.iters}

    @staticmethod
    def from_json(d: Any) -> BoundBudget:
        return BoundBudget(float(d["seconds"]), int(d["iters"]))


#: `AOIBENCH_BOUND=SECONDS,STEPS` sets the run's bound budget (a campaign of cheap cells, or a
#: test suite, may want a cheaper one: any budget gives a valid bound, a bigger one a tighter).
BOUND_ENV = "AOIBENCH_BOUND"
DEFAULT_BOUND = BoundBudget(20.0, 3000)


def _env_budget() -> BoundBudget:
    text = os.environ.get(BOUND_ENV, "").strip()
    if not text:
        return DEFAULT_BOUND
    try:
        seconds, steps = text.split(",")
        budget = BoundBudget(float(seconds), int(steps))
    except ValueError:
        raise SystemExit(f"{BOUND_ENV}={text!r}: expected SECONDS,STEPS (e.g. 20,3000)"
                         ) from None
    if not (budget.seconds > 0 and budget.iters >= 0 and math.isfinite(budget.seconds)):
        raise SystemExit(f"{BOUND_ENV}={text!r}: seconds must be > 0 and steps >= 0")
    return budget


#: The budget of `aoibench run` and `aoibench solve` (one budget everywhere; 20 s / 3000
#: subgradient steps unless `AOIBENCH_BOUND` says otherwise).
RUN_BOUND = _env_budget()


@dataclass(frozen=True)
class StoredBound:
    """The best lower bound on weighted_aoi of one instance under one budget."""

    instance_hash: str
    budget: BoundBudget
    weighted_aoi: float
    method: str  # relaxation-R or fleet-lagrangian
    relaxation_r: float
    fleet: float | None  # None: refused (too large) or no devices
    fleet_steps: int  # subgradient steps taken (what `recompute` runs again)
    fleet_cut: bool  # stopped by the clock rather than by the cap or the stall rule
    seconds: float
    version: str = BOUND_VERSION

    def to_json(self) -> dict[str, Any]:
        return {"format": "aoibench-bound/1", "instance_hash": self.instance_hash,
                "budget": self.budget.to_json(), "weighted_aoi": self.weighted_aoi,
                "method": self.method, "relaxation_r": self.relaxation_r, "fleet": self.fleet,
                "fleet_steps": self.fleet_steps, "fleet_cut": self.fleet_cut,
                "seconds": self.seconds, "version": self.version}

    @staticmethod
    def from_json(d: Any) -> StoredBound:
        if not isinstance(d, dict) or d.get("format") != "aoibench-bound/1":
            raise ValueError("not an aoibench-bound/1 file")
        return StoredBound(
            str(d["instance_hash"]), BoundBudget.from_json(d["budget"]),
            float(d["weighted_aoi"]), str(d["method"]), float(d["relaxation_r"]),
            None if d.get("fleet") is None else float(d["fleet"]), int(d["fleet_steps"]),
            bool(d["fleet_cut"]), float(d["seconds"]), str(d.get("version", "")))


def _fleet(inst: Instance, seconds: float, iters: int) -> tuple[float | None, int, bool]:
    """The fleet bound on weighted_aoi (None when refused), its steps, whether the clock cut it
    (as `aoibench.problem.bounds.relaxation_f`, which does not report its steps)."""
    from aoibench.problem.bounds import FLEET_MAX_ENTRIES, fleet_bound

    if inst.n_devices == 0:
        return None, 0, False
    if inst.horizon * inst.n_cells * inst.n_devices > FLEET_MAX_ENTRIES:
        return None, 0, False
    value, steps, cut = fleet_bound(inst, time_limit_s=seconds, iters=iters)
    return max(0.0, value / inst.horizon), int(steps), bool(cut)


def compute_bound(inst: Instance, budget: BoundBudget = RUN_BOUND) -> StoredBound:
    """Relaxation R and the fleet bound within `budget`; the larger is the bound."""
    import time

    from aoibench.problem.bounds import relaxation_r

    t0 = time.perf_counter()
    r = relaxation_r(inst)
    r_value = float(r.weighted_aoi or 0.0)
    fleet, steps, cut = _fleet(inst, max(0.5, budget.seconds - (time.perf_counter() - t0)),
                               budget.iters)
    best, method = r_value, "relaxation-R"
    if fleet is not None and fleet > best:
        best, method = fleet, "fleet-lagrangian"
    return StoredBound(inst.hash, budget, best, method, r_value, fleet, steps, cut,
                       round(time.perf_counter() - t0, 3))


def compute_bounds(insts: list[Instance], budget: BoundBudget = RUN_BOUND
                   ) -> list[StoredBound]:
    """`compute_bound` of each instance; the fleet bounds of small ones are stepped together
    (`bounds.fleet_bounds`: the same values and step counts as one by one, in a fraction of
    the time), up to BATCH_MAX_ENTRIES working entries at once, under one clock: every
    instance's relaxation R first, then its fleet bound within what is left of the budget."""
    import time

    from aoibench.problem.bounds import (
        BATCH_MAX_ENTRIES,
        FLEET_MAX_ENTRIES,
        fleet_bounds,
        fleet_size,
        relaxation_r_values,
    )

    t0 = time.perf_counter()
    r_values = relaxation_r_values(insts)
    left = max(0.5, budget.seconds - (time.perf_counter() - t0))
    fleets: dict[int, tuple[float | None, int, bool]] = {}
    batch: list[int] = []
    size = 0

    def flush() -> None:
        for i, (value, steps, cut) in zip(batch, fleet_bounds(
                [insts[i] for i in batch], left, budget.iters), strict=True):
            fleets[i] = (max(0.0, value / insts[i].horizon), int(steps), bool(cut))
        batch.clear()

    for i, inst in enumerate(insts):
        if inst.n_devices == 0:
            fleets[i] = (None, 0, False)
            continue
        n = fleet_size(inst)
        if n > FLEET_MAX_ENTRIES:
            fleets[i] = (None, 0, False)
        elif n > BATCH_MAX_ENTRIES:  # large: alone (numpy's overhead is not what it costs)
            fleets[i] = _fleet(inst, left, budget.iters)
        else:
            if size + n > BATCH_MAX_ENTRIES:
                flush()
                size = 0
            batch.append(i)
            size += n
    if batch:
        flush()
    out = []
    for i, inst in enumerate(insts):
        fleet, steps, cut = fleets[i]
        best, method = r_values[i], "relaxation-R"
        if fleet is not None and fleet > best:
            best, method = fleet, "fleet-lagrangian"
        out.append(StoredBound(inst.hash, budget, best, method, r_values[i], fleet, steps, cut,
                               round(time.perf_counter() - t0, 3)))
    return out


def recompute(inst: Instance, stored: StoredBound) -> float:
    """The stored bound's value again, from its step count and without a clock (what
    `aoibench verify` checks a stored bound with)."""
    from aoibench.problem.bounds import relaxation_r

    r_value = float(relaxation_r(inst).weighted_aoi or 0.0)
    if stored.fleet is None:
        return r_value
    fleet, _, _ = _fleet(inst, math.inf, max(1, stored.fleet_steps))
    return max(r_value, fleet if fleet is not None else -math.inf)


def bound_path(out: Path, instance_hash: str, budget: BoundBudget) -> Path:
    return safe_join(out, "bounds", f"{instance_hash}__{budget.tag}.json")


def read_bound(out: Path, inst: Instance, budget: BoundBudget) -> StoredBound | None:
    """The stored bound of `inst` under `budget`, or None (missing, unreadable, another
    instance, budget or method version)."""
    try:
        b = StoredBound.from_json(json.loads(
            bound_path(out, inst.hash, budget).read_text(encoding="utf-8")))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if b.instance_hash != inst.hash or b.budget != budget or b.version != BOUND_VERSION:
        return None
    return b


def write_bound(out: Path, bound: StoredBound) -> Path:
    p = bound_path(out, bound.instance_hash, bound.budget)
    atomic_write_text(p, json.dumps(bound.to_json(), indent=1) + "\n")
    return p


def stored_bounds(out: Path) -> list[tuple[Path, StoredBound | None]]:
    """Every file of `OUT/bounds/` with its bound (None: unreadable)."""
    found: list[tuple[Path, StoredBound | None]] = []
    for p in sorted((Path(out) / "bounds").glob("*.json")):
        try:
            found.append((p, StoredBound.from_json(json.loads(p.read_text(encoding="utf-8")))))
        except (OSError, ValueError, KeyError, TypeError):
            found.append((p, None))
    return found


class BoundBook:
    """The bounds of one run: read from the results folder when stored, else computed once
    and stored (with `out` None, as in `aoibench solve`, kept in memory only)."""

    def __init__(self, out: Path | None, budget: BoundBudget = RUN_BOUND) -> None:
        self.out, self.budget = out, budget
        self._known: dict[str, StoredBound] = {}

    def get(self, inst: Instance) -> StoredBound:
        if inst.hash not in self._known:
            b = read_bound(self.out, inst, self.budget) if self.out is not None else None
            if b is None:
                b = compute_bound(inst, self.budget)
                if self.out is not None:
                    write_bound(self.out, b)
            self._known[inst.hash] = b
        return self._known[inst.hash]

    def has(self, inst: Instance) -> bool:
        """Whether the bound is known or stored (nothing is computed)."""
        if inst.hash in self._known:
            return True
        b = read_bound(self.out, inst, self.budget) if self.out is not None else None
        if b is not None:
            self._known[inst.hash] = b
        return b is not None

    def put(self, bound: StoredBound) -> None:
        """Use this value for its instance (tests; a bound known from elsewhere)."""
        self._known[bound.instance_hash] = bound
