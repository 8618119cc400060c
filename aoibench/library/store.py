"""Library set files: values, their compact JSON form, and the checks every load runs.

See the package docstring for what an entry holds. The checks of `load_set` (all of them, on
every load; a 200-instance set loads in a few seconds):

1. the file is `aoibench-library/1`, its `set` field is its file name;
2. every instance document parses (`parse_instance`) to the hash the entry records, and no two
   entries share a name or a hash;
3. every stored plan (the best-known and each budget's best) decodes to [T, U] arrays that
   `validate_plan` accepts, and re-simulates (`aoibench.problem.evaluate`'s simulator, all of
   an instance's plans in one batch) to the weighted AoI stored beside it;
4. the best-known plan is no worse than any budget's best (it is their minimum or better);
5. the bound is at most the best-known plan's weighted AoI (a lower bound above a feasible
   plan is wrong), and where `proven_optimal`, equal to it up to the solvers' tolerance.
"""

from __future__ import annotations

import base64
import json
import math
import os
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from aoibench.fileio import atomic_write_text
from aoibench.problem import InputError, Instance, parse_instance
from aoibench.safepath import safe_join

SET_FORMAT = "aoibench-library/1"
#: Where the sets live when neither `--library-dir` nor this variable says otherwise.
LIBRARY_ENV = "AOIBENCH_LIBRARY"
SHIPPED = Path(__file__).resolve().parent / "sets"
#: Relative tolerance of a re-simulated score against the stored one (the simulator is
#: deterministic; JSON keeps floats exactly, so this only absorbs nothing at all in practice).
SCORE_RTOL = 1e-9
#: How far above the best-known plan a bound may lie (the exact solvers' relative tolerance).
BOUND_RTOL = 1e-6


class LibraryError(InputError):
    """A library file that does not check out, or an unknown set (exit 2)."""


@dataclass(frozen=True, eq=False)
class BestPlan:
    """A plan with its re-simulated score and where it came from."""

    weighted_aoi: float
    moves: np.ndarray  # [T, U]
    schedule: np.ndarray  # [T, U]
    solver: str
    options: dict[str, Any] = field(default_factory=dict)
    budget_s: float | None = None
    seed: int = 0
    status: str = "feasible"
    version: str = ""
    key: str = ""  # the cell key: hashes instance, solver, options, seed, budget and code

    def to_json(self) -> dict[str, Any]:
        return {"weighted_aoi": self.weighted_aoi, "plan": encode_plan(self.moves, self.schedule),
                "solver": self.solver, "options": self.options, "budget_s": self.budget_s,
                "seed": self.seed, "status": self.status, "version": self.version,
                "key": self.key}

    @staticmethod
    def from_json(d: dict[str, Any]) -> BestPlan:
        moves, schedule = decode_plan(d["plan"])
        budget = d.get("budget_s")
        return BestPlan(float(d["weighted_aoi"]), moves, schedule, str(d["solver"]),
                        dict(d.get("options") or {}), None if budget is None else float(budget),
                        int(d.get("seed", 0)), str(d.get("status", "feasible")),
                        str(d.get("version", "")), str(d.get("key", "")))


@dataclass(frozen=True)
class Bound:
    """A certified lower bound on weighted AoI and how it was obtained."""

    weighted_aoi: float
    method: str  # fleet-lagrangian, relaxation-R, pair-dp, "<solver> optimal" / "... dual"
    budget_s: float | None = None
    detail: dict[str, Any] = field(default_factory=dict)  # e.g. subgradient steps taken
    version: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"weighted_aoi": self.weighted_aoi, "method": self.method,
                "budget_s": self.budget_s, "detail": self.detail, "version": self.version}

    @staticmethod
    def from_json(d: dict[str, Any]) -> Bound:
        budget = d.get("budget_s")
        return Bound(float(d["weighted_aoi"]), str(d["method"]),
                     None if budget is None else float(budget), dict(d.get("detail") or {}),
                     str(d.get("version", "")))


@dataclass(frozen=True, eq=False)
class Entry:
    """One instance of a set with what is known about it."""

    instance: Instance
    best: BestPlan | None = None
    proven_optimal: bool = False
    bound: Bound | None = None
    by_budget: dict[str, BestPlan] = field(default_factory=dict)  # budget tag -> best there

    @property
    def name(self) -> str:
        return self.instance.name

    @property
    def hash(self) -> str:
        return self.instance.hash

    @property
    def certified_gap(self) -> float:
        """best-known ÷ bound − 1 (NaN without both); 0 where proven optimal."""
        if self.best is None or self.bound is None or self.bound.weighted_aoi <= 0:
            return math.nan
        # A bound may exceed the plan by the solvers' tolerance (check 5): that is a zero gap.
        return max(0.0, self.best.weighted_aoi / self.bound.weighted_aoi - 1.0)

    def to_json(self) -> dict[str, Any]:
        return {"instance": self.name, "hash": self.hash, "document": self.instance.to_dict(),
                "best": None if self.best is None else self.best.to_json(),
                "proven_optimal": self.proven_optimal,
                "bound": None if self.bound is None else self.bound.to_json(),
                "by_budget": {k: v.to_json() for k, v in sorted(self.by_budget.items(),
                                                                 key=lambda kv: _tag_key(kv[0]))}}


@dataclass(frozen=True, eq=False)
class LibrarySet:
    """A named, fixed list of instances with their entries (in file order)."""

    name: str
    description: str
    entries: tuple[Entry, ...]

    def by_hash(self) -> dict[str, Entry]:
        return {e.hash: e for e in self.entries}

    def to_json(self) -> dict[str, Any]:
        return {"format": SET_FORMAT, "set": self.name, "description": self.description,
                "entries": [e.to_json() for e in self.entries]}

    def with_entries(self, entries: list[Entry]) -> LibrarySet:
        return replace(self, entries=tuple(entries))


def budget_tag(budget_s: float | None) -> str:
    """The key of `by_budget`: `10s`, or `none` for a solver run without a limit."""
    return "none" if budget_s is None else f"{budget_s:g}s"


def _tag_key(tag: str) -> float:
    return math.inf if tag == "none" else float(tag.rstrip("s"))


# ------------------------------------------------------------------------------ plan codec

def _pack(a: np.ndarray) -> dict[str, Any]:
    a = np.asarray(a)
    hi = int(a.max()) if a.size else 0
    if int(a.min() if a.size else 0) < 0:
        raise ValueError("a plan holds no negative number")
    dtype = "u1" if hi < 1 << 8 else "u2" if hi < 1 << 16 else "u4"
    raw = np.ascontiguousarray(a.astype(f"<{dtype}")).tobytes()
    return {"dtype": dtype, "data": base64.b64encode(zlib.compress(raw, 9)).decode("ascii")}


def _unpack(d: Any, shape: tuple[int, int]) -> np.ndarray:
    if not isinstance(d, dict) or d.get("dtype") not in ("u1", "u2", "u4"):
        raise ValueError("expected {dtype: u1|u2|u4, data: base64}")
    raw = zlib.decompress(base64.b64decode(str(d["data"]), validate=True))
    a = np.frombuffer(raw, dtype=f"<{d['dtype']}")
    if a.size != shape[0] * shape[1]:
        raise ValueError(f"{a.size} numbers for a plan of shape {list(shape)}")
    return a.reshape(shape).astype(np.int64)


def encode_plan(moves: np.ndarray, schedule: np.ndarray) -> dict[str, Any]:
    """[T, U] moves and schedule as `{shape, moves, schedule}` (zlib + base64 of the smallest
    unsigned type that holds them): a 600-slot, 16-UAV plan is a few kB."""
    moves, schedule = np.asarray(moves), np.asarray(schedule)
    if moves.shape != schedule.shape or moves.ndim != 2:
        raise ValueError("moves and schedule must be [T, U] arrays of one shape")
    return {"shape": list(moves.shape), "moves": _pack(moves), "schedule": _pack(schedule)}


def decode_plan(d: Any) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(d, dict) or not isinstance(d.get("shape"), list) or len(d["shape"]) != 2:
        raise ValueError("expected a plan {shape: [T, U], moves, schedule}")
    shape = (int(d["shape"][0]), int(d["shape"][1]))
    return _unpack(d["moves"], shape), _unpack(d["schedule"], shape)


# ------------------------------------------------------------------------------ files

def library_dir(directory: str | Path | None = None) -> Path:
    """`directory`, else `$AOIBENCH_LIBRARY`, else the sets shipped with the package."""
    if directory is not None:
        return Path(directory)
    env = os.environ.get(LIBRARY_ENV, "").strip()
    return Path(env) if env else SHIPPED


def set_names(directory: str | Path | None = None) -> list[str]:
    d = library_dir(directory)
    return sorted(p.stem for p in d.glob("*.json")) if d.is_dir() else []


def set_path(name: str, directory: str | Path | None = None, *, must_exist: bool = True
             ) -> Path:
    """The file of set `name` (a checked file name); an unknown set exits 2 listing the sets."""
    d = library_dir(directory)
    try:
        path = safe_join(d, f"{name}.json")
    except InputError:
        path = None
    if path is None or (must_exist and not path.is_file()):
        known = set_names(d)
        raise LibraryError(f"unknown library set {name!r}; the sets in {d} are: "
                           f"{', '.join(known) if known else '(none)'}", field="SET")
    return path


def read_set_file(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise LibraryError(f"cannot read: {exc}", source=str(path)) from None
    if not isinstance(data, dict) or data.get("format") != SET_FORMAT:
        raise LibraryError(f"not an {SET_FORMAT} file", source=str(path), field="format")
    if not isinstance(data.get("entries"), list):
        raise LibraryError("expected a list", source=str(path), field="entries")
    return data


def _parse_entry(d: Any, where: str) -> Entry:
    if not isinstance(d, dict):
        raise LibraryError("expected an object", source=where)
    try:
        inst = parse_instance(d["document"], source=where, default_name=str(d.get("instance")))
    except KeyError:
        raise LibraryError("missing", source=where, field="document") from None
    if inst.hash != d.get("hash") or inst.name != d.get("instance"):
        raise LibraryError(f"the document is instance {inst.name!r} with hash {inst.hash}, the "
                           f"entry says {d.get('instance')!r} with hash {d.get('hash')}",
                           source=where, field="hash")
    try:
        best = None if d.get("best") is None else BestPlan.from_json(d["best"])
        bound = None if d.get("bound") is None else Bound.from_json(d["bound"])
        by_budget = {str(k): BestPlan.from_json(v) for k, v in (d.get("by_budget") or {}).items()}
    except (KeyError, TypeError, ValueError, zlib.error) as exc:
        raise LibraryError(f"malformed plan or bound: {exc}", source=where) from None
    return Entry(inst, best, bool(d.get("proven_optimal", False)), bound, by_budget)


def _check_entry(e: Entry, set_name: str) -> None:
    """Checks 3-5 of the module docstring (re-simulation of every plan in one batch)."""
    from aoibench.problem.plan import validate_plan
    from aoibench.problem.scoring import scores_from_trajectory
    from aoibench.problem.simulator import simulate_batch

    where = f"library set {set_name!r}, instance {e.name!r}"
    plans = ([("best-known", e.best)] if e.best is not None else []) + [
        (f"best at {tag}", p) for tag, p in e.by_budget.items()]
    if plans:
        for what, p in plans:
            try:
                validate_plan(e.instance, {"format": "aoibench-plan/1", "instance": e.name,
                                           "solver": p.solver, "moves": p.moves.tolist(),
                                           "schedule": p.schedule.tolist()}, source=where)
            except InputError as exc:
                raise LibraryError(f"the {what} plan is not a plan of the instance: "
                                   f"{exc.detail}", source=where) from None
        traj = simulate_batch(e.instance, np.stack([p.moves for _, p in plans]),
                              np.stack([p.schedule for _, p in plans]))
        for (what, p), score in zip(plans, scores_from_trajectory(e.instance, traj),
                                    strict=True):
            got = score.weighted_aoi
            if not math.isclose(got, p.weighted_aoi, rel_tol=SCORE_RTOL, abs_tol=1e-12):
                raise LibraryError(f"the {what} plan re-simulates to weighted AoI {got:.6f}, the "
                                   f"file says {p.weighted_aoi:.6f}", source=where)
    if e.best is None:
        if e.proven_optimal:
            raise LibraryError("proven_optimal without a plan", source=where)
        return
    for tag, p in e.by_budget.items():
        if p.weighted_aoi < e.best.weighted_aoi * (1 - SCORE_RTOL):
            raise LibraryError(f"the best at {tag} ({p.weighted_aoi:.6f}) beats the best-known "
                               f"plan ({e.best.weighted_aoi:.6f})", source=where)
    if e.bound is not None:
        b, x = e.bound.weighted_aoi, e.best.weighted_aoi
        if b > x * (1 + BOUND_RTOL) + 1e-9:
            raise LibraryError(f"bound {b:.6f} ({e.bound.method}) is above the best-known "
                               f"plan's weighted AoI {x:.6f}", source=where, field="bound")
        if e.proven_optimal and b < x * (1 - BOUND_RTOL) - 1e-9:
            raise LibraryError(f"proven_optimal, but the bound {b:.6f} is below the plan's "
                               f"{x:.6f}", source=where, field="bound")
    elif e.proven_optimal:
        raise LibraryError("proven_optimal without a bound", source=where, field="bound")


def parse_set(data: dict[str, Any], name: str, source: str) -> LibrarySet:
    if data.get("set") != name:
        raise LibraryError(f"the file is set {data.get('set')!r}, its name says {name!r}",
                           source=source, field="set")
    entries, names, hashes = [], set(), set()
    for i, d in enumerate(data["entries"]):
        e = _parse_entry(d, f"{source}: entries[{i}]")
        if e.name in names or e.hash in hashes:
            raise LibraryError(f"instance {e.name!r} ({e.hash}) is in the set twice",
                               source=source, field=f"entries[{i}]")
        names.add(e.name)
        hashes.add(e.hash)
        _check_entry(e, name)
        entries.append(e)
    return LibrarySet(name, str(data.get("description", "")), tuple(entries))


def load_set(name: str, directory: str | Path | None = None) -> LibrarySet:
    """Read and check set `name` (every plan re-simulated, every bound checked)."""
    path = set_path(name, directory)
    return parse_set(read_set_file(path), name, str(path))


def dumps_set(s: LibrarySet) -> str:
    return json.dumps(s.to_json(), indent=1, sort_keys=True) + "\n"


def save_set(s: LibrarySet, directory: str | Path | None = None) -> bool:
    """Write `s` atomically after checking it; False (and no byte changed) when the file
    already holds exactly this content."""
    for e in s.entries:
        _check_entry(e, s.name)
    path = set_path(s.name, directory, must_exist=False)
    text = dumps_set(s)
    if path.is_file() and path.read_text(encoding="utf-8") == text:
        return False
    atomic_write_text(path, text)
    return True


def update_set(name: str, change, directory: str | Path | None = None):
    """Load set `name`, apply `change(set) -> (set, changes)` and save, under a lock on the
    set's file: two improves of one set (a long run and a bound) never lose each other's
    results. Returns (changes, whether a byte was written)."""
    from filelock import FileLock

    path = set_path(name, directory)
    with FileLock(str(path.parent / f".{path.name}.lock")):
        s, changes = change(load_set(name, directory))
        return changes, save_set(s, directory)
