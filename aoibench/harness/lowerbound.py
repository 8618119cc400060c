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

A bound is also a cached asset shared by every results folder (`harness.boundcache`, under
`$AOIBENCH_CACHE`, keyed by instance hash, budget and a fingerprint of this code): a run copies
a cached bound into its folder instead of computing it. Nothing read from disk is trusted
blindly: `bound_problem` checks what is cheap to check (identity, budget, version, relaxation R
recomputed, the value the larger of R and the fleet bound), a bound that fails is computed
again and overwritten, and every plan is still checked against the bound it gets.
"""

from __future__ import annotations

import json
import math
import os
import threading
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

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


def budget_of_seconds(seconds: float) -> BoundBudget:
    """The budget of `aoibench run --bound SECONDS`: those wall seconds, under the run's cap of
    subgradient steps (`RUN_BOUND.iters`: 3000, or `AOIBENCH_BOUND`'s), so that a budget is
    always seconds *and* steps and `aoibench verify` recomputes a bound from its step count."""
    return BoundBudget(float(seconds), RUN_BOUND.iters)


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
    #: `boundcache.bound_fingerprint()` of the code that computed it ("" in files written
    #: before the cache existed): a cached bound of other code is never used.
    fingerprint: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"format": "aoibench-bound/1", "instance_hash": self.instance_hash,
                "budget": self.budget.to_json(), "weighted_aoi": self.weighted_aoi,
                "method": self.method, "relaxation_r": self.relaxation_r, "fleet": self.fleet,
                "fleet_steps": self.fleet_steps, "fleet_cut": self.fleet_cut,
                "seconds": self.seconds, "version": self.version,
                "fingerprint": self.fingerprint}

    @staticmethod
    def from_json(d: Any) -> StoredBound:
        if not isinstance(d, dict) or d.get("format") != "aoibench-bound/1":
            raise ValueError("not an aoibench-bound/1 file")
        return StoredBound(
            str(d["instance_hash"]), BoundBudget.from_json(d["budget"]),
            float(d["weighted_aoi"]), str(d["method"]), float(d["relaxation_r"]),
            None if d.get("fleet") is None else float(d["fleet"]), int(d["fleet_steps"]),
            bool(d["fleet_cut"]), float(d["seconds"]), str(d.get("version", "")),
            str(d.get("fingerprint") or ""))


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
    instance, budget or method version). Identity only: `read_checked_bound` checks more."""
    try:
        b = StoredBound.from_json(json.loads(
            bound_path(out, inst.hash, budget).read_text(encoding="utf-8")))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if b.instance_hash != inst.hash or b.budget != budget or b.version != BOUND_VERSION:
        return None
    return b


def parse_bound_file(path: Path) -> tuple[StoredBound | None, str | None]:
    """(bound, None) from an aoibench-bound/1 file, (None, None) when it does not exist,
    (None, why) when it does not parse."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (FileNotFoundError, NotADirectoryError):
        return None, None
    except OSError as exc:
        return None, f"unreadable: {exc}"
    try:
        return StoredBound.from_json(json.loads(text)), None
    except (ValueError, KeyError, TypeError) as exc:
        return None, f"not a readable aoibench-bound/1 file ({type(exc).__name__}: {exc})"


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-9 * max(1.0, abs(a), abs(b))


def bound_problem(inst: Instance, b: StoredBound, budget: BoundBudget,
                  fingerprint: str | None = None, r_value: float | None = None) -> str | None:
    """Why a bound read from disk cannot be used for `inst` under `budget`, or None: what is
    cheap to check. It must name the instance's hash, the budget, this BOUND_VERSION (and
    `fingerprint` when given); its numbers must be finite, its steps within the budget's cap,
    its value exactly the larger of its relaxation R and its fleet bound (its method the one
    that gave it), and its relaxation R what R recomputes to (`r_value` when the caller has
    it: `BoundBook.find` computes those of many instances at once; a fraction of a second
    each. The fleet bound is what costs the budget: `aoibench verify` recomputes that one). A
    bound that passes is still checked against every plan of the instance."""
    why = _shape_problem(inst, b, budget, fingerprint)
    if why is not None:
        return why
    if r_value is None:
        from aoibench.problem.bounds import relaxation_r

        r_value = float(relaxation_r(inst).weighted_aoi or 0.0)
    if not _close(r_value, b.relaxation_r):
        return f"relaxation_r {b.relaxation_r!r}, recomputed: {r_value!r}"
    return None


def _shape_problem(inst: Instance, b: StoredBound, budget: BoundBudget,
                   fingerprint: str | None) -> str | None:
    """`bound_problem` but for relaxation R's recomputation."""
    if b.instance_hash != inst.hash:
        return f"it names instance {b.instance_hash!r}, not {inst.hash!r}"
    if b.budget != budget:
        return f"its budget is {b.budget.tag}, not {budget.tag}"
    if b.version != BOUND_VERSION:
        return f"its version is {b.version!r}, not {BOUND_VERSION!r}"
    if fingerprint is not None and b.fingerprint != fingerprint:
        return f"computed by other code (fingerprint {b.fingerprint!r}, not {fingerprint!r})"
    values = [b.weighted_aoi, b.relaxation_r, b.seconds, *([] if b.fleet is None else [b.fleet])]
    if not all(math.isfinite(v) for v in values) or b.seconds < 0 or (b.fleet or 0.0) < 0:
        return "a value that is not a finite, non-negative number"
    if not 0 <= b.fleet_steps <= max(1, budget.iters) or (b.fleet is None and b.fleet_steps):
        return f"{b.fleet_steps} fleet steps under a cap of {budget.iters}"
    fleet = -math.inf if b.fleet is None else b.fleet
    if b.weighted_aoi != max(b.relaxation_r, fleet):
        return (f"weighted_aoi {b.weighted_aoi!r} is not the larger of relaxation_r "
                f"{b.relaxation_r!r} and fleet {b.fleet!r}")
    method = "fleet-lagrangian" if fleet > b.relaxation_r else "relaxation-R"
    if b.method != method:
        return f"method {b.method!r}, its values say {method!r}"
    return None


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


class BoundStore(Protocol):
    """What a `BoundBook` needs of a bound cache (`boundcache.BoundCache`, which imports this
    module: named here by its shape, so the bound code's import closure, which fingerprints
    the cache, holds neither the cache nor `aoibench.fingerprint`)."""

    fingerprint: str

    def path(self, instance_hash: str, budget: BoundBudget) -> Path: ...

    def put(self, bound: StoredBound) -> Path | None: ...


#: Where a `BoundBook` found each bound (`BoundBook.source`).
FOLDER, CACHE, COMPUTED = "folder", "cache", "computed"


class BoundBook:
    """The bounds of one run: the results folder's when it holds one that checks out, else
    the cache's (`boundcache.BoundCache`, copied into the folder), else computed once and
    stored in both (with `out` None, as in `aoibench solve`, the cache and memory only; with
    no cache, as before it existed). Thread-safe: the run's slots read it concurrently.

    `source` says where each bound came from (FOLDER, CACHE or COMPUTED, by instance hash),
    `rejected` which stored bounds did not check out (file, why): they are replaced."""

    def __init__(self, out: Path | None, budget: BoundBudget = RUN_BOUND,
                 cache: BoundStore | None = None) -> None:
        self.out, self.budget, self.cache = out, budget, cache
        self._known: dict[str, StoredBound] = {}
        self._lock = threading.RLock()
        self.source: dict[str, str] = {}
        self.rejected: list[tuple[str, str]] = []

    def _stored(self, inst: Instance) -> list[tuple[StoredBound, str, Path, str | None]]:
        """The folder's and the cache's bound of `inst` that parse and pass every check but
        relaxation R's: (bound, where, file, fingerprint to hold it to)."""
        places: list[tuple[str, Path, str | None]] = []
        if self.out is not None:  # any code's: the folder's cells were checked against it
            places.append((FOLDER, bound_path(self.out, inst.hash, self.budget), None))
        if self.cache is not None:
            places.append((CACHE, self.cache.path(inst.hash, self.budget),
                           self.cache.fingerprint))
        found = []
        for where, path, fingerprint in places:
            b, why = parse_bound_file(path)
            if b is not None:
                why = _shape_problem(inst, b, self.budget, fingerprint)
            if why is not None:
                self.rejected.append((str(path), why))
            elif b is not None:
                found.append((b, where, path, fingerprint))
        return found

    def find(self, insts: list[Instance]) -> list[Instance]:
        """Look up the bounds of `insts` (nothing is computed but relaxation R, to check each
        stored bound: `bound_problem`; that of every instance with a stored bound at once,
        `bounds.relaxation_r_values`, a fraction of one by one's time). Returns the instances
        whose bound is neither known nor stored and checked (each once, in order)."""
        from aoibench.problem.bounds import relaxation_r_values

        with self._lock:
            todo = list({i.hash: i for i in insts if i.hash not in self._known}.values())
            stored = {i.hash: self._stored(i) for i in todo}
            with_r = [i for i in todo if stored[i.hash]]
            r_values = dict(zip([i.hash for i in with_r], relaxation_r_values(with_r),
                                strict=True))
            missing = []
            for inst in todo:
                for b, where, path, _ in stored[inst.hash]:
                    if not _close(r_values[inst.hash], b.relaxation_r):
                        self.rejected.append((str(path), f"relaxation_r {b.relaxation_r!r}, "
                                                         f"recomputed: {r_values[inst.hash]!r}"))
                        continue
                    if where == CACHE and self.out is not None:
                        write_bound(self.out, b)  # the folder holds its bounds (report, verify)
                    self._known[inst.hash], self.source[inst.hash] = b, where
                    break
                else:
                    missing.append(inst)
            return missing

    def get(self, inst: Instance) -> StoredBound:
        """The bound of `inst`: known, stored (checked) or computed now and stored."""
        with self._lock:
            if self.find([inst]):
                self.store(compute_bound(inst, self.budget))
            return self._known[inst.hash]

    def has(self, inst: Instance) -> bool:
        """Whether the bound is known, stored or cached (nothing is computed)."""
        return not self.find([inst])

    def store(self, bound: StoredBound) -> StoredBound:
        """A bound this run computed: stamped with the cache's code fingerprint, kept, and
        written to the folder and the cache (both atomically, over any that did not check
        out). Returns it as stored."""
        if self.cache is not None:
            bound = replace(bound, fingerprint=self.cache.fingerprint)
        with self._lock:
            if self.out is not None:
                write_bound(self.out, bound)
            if self.cache is not None:
                self.cache.put(bound)
            self._known[bound.instance_hash] = bound
            self.source[bound.instance_hash] = COMPUTED
        return bound

    def put(self, bound: StoredBound) -> None:
        """Use this value for its instance (tests; a bound known from elsewhere)."""
        with self._lock:
            self._known[bound.instance_hash] = bound
