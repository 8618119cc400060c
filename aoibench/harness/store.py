"""The result store of an output folder `OUT/`: cell files, plan files, saved instances.

- `cells/<key>.json` — one finished cell (its plan, re-simulated score, status, wall time,
  solver metadata, instance hash, solver config, package version), written atomically: a cell
  file exists completely or not at all, so a run killed at any moment loses only running cells.
- `plans/<instance>__<solver>__s<seed>[__t<limit>].json` — the same plans as `aoibench-plan/1`
  files, for `aoibench evaluate`.
- `instances/<hash>.json` — the YAML text of every instance, so reports can re-simulate plans
  without the original files.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from aoibench import __version__
from aoibench.fileio import atomic_write_text
from aoibench.harness.cells import CellSpec, InstanceSource
from aoibench.problem import InputError, Instance


def cell_path(out: Path, key: str) -> Path:
    return out / "cells" / f"{key}.json"


def is_done(out: Path, key: str) -> bool:
    """A cell is done when its file reads back (an unreadable one runs again)."""
    return read_cell(out, key) is not None


def read_cell(out: Path, key: str) -> dict[str, Any] | None:
    """A finished cell, or None when it is missing or unreadable (then it runs again)."""
    try:
        return json.loads(cell_path(out, key).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def write_cell(out: Path, spec: CellSpec, row: dict[str, Any]) -> dict[str, Any]:
    """Complete a worker's row with the cell's identity and store it atomically (plan file
    first, cell file last: the cell file is what marks the cell done)."""
    row = dict(row)
    row.update(key=spec.key, instance=spec.instance_name, family=spec.family,
               instance_hash=spec.instance.hash, instance_file=spec.instance.source,
               solver=spec.solver, seed=spec.seed, time_limit_s=spec.time_limit_s)
    row.setdefault("config", spec.config)
    row.setdefault("version", __version__)
    if "plan" in row:
        stem = f"{spec.instance_name}__{spec.solver}__s{spec.seed}"
        atomic_write_text(out / "plans" / f"{stem}.json", json.dumps(row["plan"]) + "\n")
    atomic_write_text(cell_path(out, spec.key), json.dumps(row, default=str) + "\n")
    return row


def write_instances(out: Path, instances: list[tuple[Instance, InstanceSource]]) -> None:
    for inst, src in instances:
        p = out / "instances" / f"{inst.hash}.json"
        if not p.exists():
            atomic_write_text(p, json.dumps({"name": inst.name, **src.to_json()}) + "\n")


def load_stored_instances(out: Path) -> dict[str, Instance]:
    """Instances saved by a run, by hash (for reports and trajectory maps)."""
    found: dict[str, Instance] = {}
    for p in sorted((out / "instances").glob("*.json")):
        d = json.loads(p.read_text(encoding="utf-8"))
        d.pop("name", None)
        try:
            inst = InstanceSource(**d).load()
        except InputError:
            continue
        found[inst.hash] = inst
    return found
