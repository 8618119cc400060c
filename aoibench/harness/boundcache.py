"""Lower bounds as a cached asset shared by every results folder.

An instance's bound under a budget costs up to the budget's wall seconds (20 s by default) and
depends on nothing but the instance, the budget and the bound code, so it is computed once per
machine, not once per results folder: `BoundCache` keeps it in `$AOIBENCH_CACHE/bounds/` (the
variable of the DRL checkpoints, `aoibench.drl.checkpoint.CACHE_ENV`; default
`~/.cache/aoibench/bounds/`) as `<instance hash>__<budget tag>__<fingerprint>.json`, the same
`aoibench-bound/1` JSON a results folder holds in `OUT/bounds/`. A run that finds one there copies
it into its folder (so `aoibench report` and `aoibench verify` of that folder work as before)
and computes nothing.

The fingerprint (`bound_fingerprint`) hashes the static import closure of the bound code
(`harness/lowerbound.py`, `problem/bounds.py` and what they import inside aoibench, by
`aoibench.fingerprint.import_closure`), the versions of the libraries it imports (numpy, ...),
aoibench's version and BOUND_VERSION: an edited bound module, or another numpy, is a cache miss,
never a stale value. It is computed here rather than in `lowerbound.py`, which the cell server
preloads and every cell imports; `aoibench.fingerprint` only reads sources, imports no solver.

Nothing read from the cache is trusted blindly: a cached file must parse, name the instance's
hash, the budget, the version and the fingerprint of its file name, and pass
`lowerbound.bound_problem` (relaxation R recomputed, the value the larger of R and the fleet
bound). One that fails is reported (`BoundBook.rejected`), computed again and overwritten; and
every plan is still checked against its bound (a bound above a plan is an `error`).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from pathlib import Path
from typing import Any

from aoibench import __version__
from aoibench.fileio import atomic_write_text
from aoibench.harness.lowerbound import (
    BOUND_VERSION,
    BoundBudget,
    StoredBound,
    bound_problem,
    parse_bound_file,
)
from aoibench.problem import Instance
from aoibench.safepath import safe_join

#: The cache folder's variable: the same as the DRL checkpoints' (`drl.checkpoint.CACHE_ENV`,
#: not imported from there: that module imports torch).
CACHE_ENV = "AOIBENCH_CACHE"
#: The modules whose closure is the bound code.
BOUND_MODULES = ("aoibench.harness.lowerbound", "aoibench.problem.bounds")


def bound_cache_dir() -> Path:
    """`$AOIBENCH_CACHE/bounds`, else `~/.cache/aoibench/bounds` (read at each call, so a test
    or a caller may point it elsewhere)."""
    env = os.environ.get(CACHE_ENV)
    return (Path(env) if env else Path.home() / ".cache" / "aoibench") / "bounds"


@functools.lru_cache(maxsize=1)
def bound_fingerprint_parts() -> dict[str, Any]:
    """What `bound_fingerprint` hashes, readable: aoibench's version, BOUND_VERSION, each module
    of the bound code's import closure with its sha256, and the libraries' versions."""
    from aoibench.fingerprint import file_digest, import_closure, library_versions

    closure = import_closure(list(BOUND_MODULES))
    return {"aoibench": __version__, "version": BOUND_VERSION,
            "modules": {n: file_digest(p) for n, p in sorted(closure.modules.items())},
            "libraries": library_versions(closure.external)}


def bound_fingerprint() -> str:
    """A short hash of `bound_fingerprint_parts()` (once per process)."""
    blob = json.dumps(bound_fingerprint_parts(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


class BoundCache:
    """The machine's cached bounds (module docstring). `root` defaults to `bound_cache_dir()`,
    `fingerprint` to `bound_fingerprint()` (tests give others)."""

    def __init__(self, root: Path | None = None, fingerprint: str | None = None) -> None:
        self.root = Path(root) if root is not None else bound_cache_dir()
        self.fingerprint = fingerprint if fingerprint is not None else bound_fingerprint()
        #: (file, why) of each write that failed: a read-only cache costs time, never a run.
        self.unwritable: list[tuple[str, str]] = []

    def path(self, instance_hash: str, budget: BoundBudget) -> Path:
        return safe_join(self.root, f"{instance_hash}__{budget.tag}__{self.fingerprint}.json")

    def get(self, inst: Instance, budget: BoundBudget) -> tuple[StoredBound | None, str | None]:
        """(bound, None) for a cached bound that checks out (`lowerbound.bound_problem`, with
        this cache's fingerprint); (None, None) when none is cached; (None, why) when the
        cached file does not check out (the caller computes the bound and `put` replaces it)."""
        b, why = parse_bound_file(self.path(inst.hash, budget))
        if b is None:
            return None, why
        why = bound_problem(inst, b, budget, self.fingerprint)
        return (None, why) if why else (b, None)

    def put(self, bound: StoredBound) -> Path | None:
        """Store `bound` (computed by this code: its fingerprint must be this cache's),
        atomically, over whatever was there; None when the cache cannot be written."""
        if bound.fingerprint != self.fingerprint:
            raise ValueError(f"bound of fingerprint {bound.fingerprint!r} put into the cache of "
                             f"{self.fingerprint!r}")
        p = self.path(bound.instance_hash, bound.budget)
        try:
            atomic_write_text(p, json.dumps(bound.to_json(), indent=1) + "\n")
        except OSError as exc:
            self.unwritable.append((str(p), f"{type(exc).__name__}: {exc}"))
            return None
        return p
