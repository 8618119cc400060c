"""The reference library: fixed instance sets with best-known plans and certified bounds.

A set is one JSON file, `<library dir>/<set>.json` (format `aoibench-library/1`), shipped in
`aoibench/library/sets/` (`AOIBENCH_LIBRARY` or `--library-dir` points elsewhere, e.g. at a
copy one improves). Each entry holds, like a TSPLIB / CVRPLIB record:

- the instance itself (its canonical document, `Instance.to_dict()`, and its hash);
- the best-known plan, stored compactly (zlib + base64 of its [T, U] arrays), its weighted AoI
  and its provenance: solver, options, budget, seed, aoibench version and the cell key (which
  hashes the solver's code fingerprint);
- `proven_optimal` where an exact solver (dp, milp, cpsat) proved that plan optimal;
- the best certified lower bound on weighted AoI, with its method and budget;
- the best plan each budget found (`by_budget`), so a leaderboard can show what time buys.

Nothing is trusted as read: `load_set` re-parses every instance and checks its hash,
re-simulates every stored plan and compares its score, and checks every bound against the
best-known plan (a lower bound above a feasible plan's score is wrong). A set that fails is
refused with `LibraryError` (exit 2), naming the set, the instance and both numbers.
"""

from aoibench.library.store import (
    LIBRARY_ENV,
    SET_FORMAT,
    BestPlan,
    Bound,
    Entry,
    LibraryError,
    LibrarySet,
    decode_plan,
    encode_plan,
    library_dir,
    load_set,
    read_set_file,
    save_set,
    set_names,
    set_path,
)

__all__ = ["LIBRARY_ENV", "SET_FORMAT", "BestPlan", "Bound", "Entry", "LibraryError",
           "LibrarySet", "decode_plan", "encode_plan", "library_dir", "load_set",
           "read_set_file", "save_set", "set_names", "set_path"]
