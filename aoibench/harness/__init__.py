"""The benchmark harness behind `aoibench run`: cells (`cells.py`), option parsing and run
defaults (`options.py`), the store (`store.py`), the tidy table (`table.py`), executors, the
run lock and the runner.

Layout of an output folder `OUT/`:

- `cells/<key>.json` — one finished cell (`row.CellRow`: its plan, re-simulated score,
  `anytime` trace with the plan of every point, status, wall time, solver metadata, instance
  hash, solver config, package version), written atomically: a cell file exists completely
  or not at all, so a run killed at any moment loses only running cells. Every cell read
  back is re-simulated before it is trusted.
- `plans/<instance>__<solver>__s<seed>__t<limit>.json` — the same plans as `aoibench-plan/1`
  files, for `aoibench evaluate`.
- `instances/<hash>.json` — the YAML text of every instance, so reports can re-simulate plans
  without the original files.
- `bounds/<hash>__<budget>.json` — the one lower bound of each instance under the run's bound
  budget (`lowerbound.py`), written by the run only (computed, or copied from the bound cache
  `$AOIBENCH_CACHE/bounds/` that every folder shares, `boundcache.py`); `aoibench verify`
  recomputes it.
- `results.parquet`, `results.csv` — the tidy table, rebuilt from the cell files of the latest
  run (one row per cell).
- `run.json` — the latest run's arguments and which cells it ran, found cached or found stale.
- `.run.lock` — held by the run in progress (one run per folder).

A cell's key hashes (instance hash, solver id, solver config, seed, time limit, a fingerprint
of the solver's code: its static import closure, aoibench's and its libraries' versions, its
input files, `aoibench.fingerprint`): editing an instance, a solver's options, any module it
imports or an input file gives new keys, so
stale results are never reused (old cell files stay in `cells/` and are simply not part of the
new table).
"""
