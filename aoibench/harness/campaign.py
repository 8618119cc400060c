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

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from aoibench import __version__
from aoibench.fileio import atomic_write_text, atomic_write_with
from aoibench.problem import InputError, Instance, load_instance, parse_instance

#: Columns of the tidy table, in order (the SPEC scores, the extra metrics, the budget).
TABLE_COLUMNS = [
    "instance", "solver", "seed", "status", "weighted_aoi", "mean_aoi", "mean_final_energy",
    "wall_s", "time_limit_s", "instance_hash", "peak_aoi", "never_delivered", "stale_share",
    "stale_threshold", "overrides", "out_of_coverage", "clipped", "objective", "bound", "gap",
    "message", "n_uav", "n_devices", "directions", "grid", "horizon", "family", "key", "version",
    "best_bound", "certified_gap",
]



@dataclass(frozen=True)
class InstanceSource:
    """An instance as the child process needs it: its YAML text, where it came from, and the
    hash the parent computed (the child checks it, so a file edited mid-run is caught)."""

    yaml_text: str
    source: str
    default_name: str
    hash: str

    def load(self) -> Instance:
        inst = parse_instance(
            yaml.safe_load(self.yaml_text), source=self.source, default_name=self.default_name
        )
        if inst.hash != self.hash:
            raise InputError("instance changed while the campaign ran", source=self.source)
        return inst

    def to_json(self) -> dict[str, Any]:
        return {"yaml_text": self.yaml_text, "source": self.source,
                "default_name": self.default_name, "hash": self.hash}


@dataclass(frozen=True)
class CellSpec:
    """One (instance, solver, seed) cell with everything needed to run it anywhere."""

    instance: InstanceSource
    instance_name: str
    family: str
    solver: str
    config: dict[str, Any]
    seed: int
    time_limit_s: float | None
    key: str = field(default="")

    def to_json(self) -> dict[str, Any]:
        return {
            "instance": self.instance.to_json(), "instance_name": self.instance_name,
            "family": self.family, "solver": self.solver, "config": self.config,
            "seed": self.seed, "time_limit_s": self.time_limit_s, "key": self.key,
        }

    @staticmethod
    def from_json(d: dict[str, Any]) -> CellSpec:
        return CellSpec(
            instance=InstanceSource(**d["instance"]), instance_name=d["instance_name"],
            family=d["family"], solver=d["solver"], config=d["config"], seed=d["seed"],
            time_limit_s=d["time_limit_s"], key=d["key"],
        )

    @property
    def label(self) -> str:
        return f"{self.instance_name} / {self.solver} / seed {self.seed}"


def cell_key(instance_hash: str, solver: str, config: dict[str, Any], seed: int,
             time_limit_s: float | None) -> str:
    """The cache key of a cell: any change of what determines its result changes the key."""
    blob = json.dumps(
        {"instance": instance_hash, "solver": solver, "config": config, "seed": seed,
         "time_limit_s": time_limit_s},
        sort_keys=True, separators=(",", ":"), default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def family_of(inst: Instance) -> str:
    """The instance family for reports: the paper's figure for `figN-...` names, else the
    folder the file lies in (instances/tiny -> tiny), else the name's first word."""
    head = inst.name.split("-")[0]
    if head.startswith("fig") and head[3:].isdigit():
        return head
    if inst.source:
        parent = Path(inst.source).parent.name
        if parent and parent not in (".", ""):
            return parent
    return head


def load_sources(files: list[Path]) -> list[tuple[Instance, InstanceSource]]:
    """Load every instance file (InputError names the bad one); drop exact duplicates and refuse
    two different instances under one name (the table is keyed on names)."""
    out: list[tuple[Instance, InstanceSource]] = []
    by_name: dict[str, Instance] = {}
    for f in files:
        inst = load_instance(f)
        text = Path(f).read_text(encoding="utf-8")
        if inst.name in by_name:
            if by_name[inst.name].hash == inst.hash:
                continue
            raise InputError(
                f"instance name {inst.name!r} is already used by {by_name[inst.name].source} "
                "with different content", source=str(f), field="name",
            )
        by_name[inst.name] = inst
        out.append((inst, InstanceSource(text, str(f), Path(f).stem, inst.hash)))
    return out


def parse_options(items: list[str], solvers: list[str]) -> dict[str, dict[str, Any]]:
    """`--option SOLVER.KEY=VALUE` items -> {solver: {key: value}}; VALUE is read as a YAML
    scalar (`3`, `0.5`, `true`, `[64, 64]`, `text`)."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        target, sep, raw = item.partition("=")
        solver, dot, key = target.partition(".")
        if not (sep and dot and solver and key):
            raise InputError(f"expected SOLVER.KEY=VALUE, got {item!r}", field="--option")
        if solver not in solvers:
            raise InputError(f"option for {solver!r}, which is not among the solvers run",
                             field="--option")
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError:
            raise InputError(f"cannot read the value of {item!r}", field="--option") from None
        out.setdefault(solver, {})[key] = value
    return out


def plan_cells(
    instances: list[tuple[Instance, InstanceSource]],
    solvers: list[str],
    *,
    seeds: int,
    time_limit_s: float | None,
    options: dict[str, dict[str, Any]] | None = None,
) -> list[CellSpec]:
    """Every cell of a campaign, in a stable order (instance, solver, seed).

    A solver whose `uses_seed` is False gives the same plan for every seed, so it runs seed 0
    only. Raises InputError for an unknown solver or one that cannot be built with its options.
    """
    from aoibench.solvers.registry import get_solver

    cells: list[CellSpec] = []
    for name in solvers:
        get_solver(name)  # unknown solver -> InputError before anything runs
    for inst, src in instances:
        for name in solvers:
            cls = get_solver(name)
            try:
                config = cls(**(options or {}).get(name, {})).config()
            except Exception as exc:  # noqa: BLE001 - a bad option is bad input
                raise InputError(f"cannot build solver {name!r}: {exc}", field="--solvers"
                                 ) from None
            config = json.loads(json.dumps(config, sort_keys=True, default=str))
            for seed in range(seeds if cls.uses_seed else 1):
                key = cell_key(inst.hash, name, config, seed, time_limit_s)
                cells.append(CellSpec(src, inst.name, family_of(inst), name, config, seed,
                                      time_limit_s, key))
    return cells


# ---------------------------------------------------------------------------------------------
# The store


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


def table_row(row: dict[str, Any], inst: Instance | None) -> dict[str, Any]:
    """One tidy-table row from a cell file."""
    meta = row.get("meta") or {}
    out = {c: row.get(c) for c in TABLE_COLUMNS}
    for k in ("objective", "bound", "gap"):
        out[k] = meta.get(k)
    # best_bound: the instance's best lower bound (cell.check_bound); certified_gap = the
    # plan's weighted_aoi / that bound (>= 1; 1 proves the plan optimal)
    out["best_bound"], out["certified_gap"] = row.get("best_bound"), row.get("certified_gap")
    if inst is not None:
        out.update(n_uav=inst.n_uav, n_devices=inst.n_devices, directions=inst.directions,
                   grid=inst.n, horizon=inst.horizon)
    return out


def build_table(out: Path, keys: list[str], instances: dict[str, Instance]):
    """Rebuild results.parquet and results.csv from the cell files of `keys` (in that order)."""
    import pandas as pd

    rows = []
    for key in keys:
        row = read_cell(out, key)
        if row is not None:
            rows.append(table_row(row, instances.get(row.get("instance_hash", ""))))
    df = pd.DataFrame(rows, columns=TABLE_COLUMNS)
    for col in ("objective", "bound", "gap", "weighted_aoi", "mean_aoi", "mean_final_energy",
                "stale_share", "stale_threshold", "wall_s", "time_limit_s"):
        df[col] = pd.to_numeric(df[col], errors="coerce").astype("float64")
    for col in ("message", "status", "instance", "solver", "family", "key", "version"):
        df[col] = df[col].fillna("").astype(str)
    for col in ("peak_aoi", "never_delivered", "overrides", "out_of_coverage", "clipped"):
        df[col] = pd.to_numeric(df[col], errors="coerce").astype("Int64")
    atomic_write_with(out / "results.parquet", lambda tmp: df.to_parquet(tmp, index=False))
    atomic_write_text(out / "results.csv", df.to_csv(index=False))
    return df
