"""A campaign: the (instance, solver, seed) cells to run, their cache keys, and the result store.

Layout of an output folder `OUT/`:

- `cells/<key>.json` — one finished cell (its plan, re-simulated score, status, wall time,
  solver metadata, instance hash, solver config, package version), written atomically: a cell
  file exists completely or not at all, so a run killed at any moment loses only running cells.
- `plans/<instance>__<solver>__s<seed>.json` — the same plans as `aoibench-plan/1` files, for
  `aoibench evaluate`.
- `instances/<hash>.json` — the YAML text of every instance, so reports can re-simulate plans
  without the original files.
- `results.parquet`, `results.csv` — the tidy table, rebuilt from the cell files of the latest
  run (one row per cell).
- `run.json` — the latest run's arguments and which cells it ran and which it found cached.

A cell's key hashes (instance hash, solver id, solver config, seed, time limit): editing an
instance or a solver's options gives new keys, so stale results are never reused (old cell
files stay in `cells/` as a cache and are simply not part of the new table).
"""

from __future__ import annotations

# The campaign's pieces live in their own modules; this one re-exports them for callers.
from aoibench.harness.cells import (  # noqa: F401
    CellSpec,
    InstanceSource,
    cell_key,
    family_of,
    load_sources,
    plan_cells,
)
from aoibench.harness.options import parse_options  # noqa: F401
from aoibench.harness.store import (  # noqa: F401
    cell_path,
    is_done,
    load_stored_instances,
    read_cell,
    write_cell,
    write_instances,
)
from aoibench.harness.table import TABLE_COLUMNS, build_table, table_row  # noqa: F401
