"""The cells of a campaign: every (instance, solver, seed, time limit) to run, with its cache key.

A cell's key hashes (instance hash, solver id, solver config, seed, time limit, the solver's code
fingerprint — `aoibench.fingerprint.code_fingerprint`: its static import closure, aoibench's and
its libraries' versions, its input files): editing an instance, a solver's options, any module a
solver imports or an input file gives new keys, so stale results are never reused.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from aoibench.fingerprint import code_fingerprint
from aoibench.problem import InputError, Instance, load_instance, parse_instance
from aoibench.problem.instance import read_yaml_text

__all__ = ["CellSpec", "InstanceSource", "cell_key", "code_fingerprint", "family_of",
           "load_sources", "plan_cells", "set_of"]


#: Instances parsed by `InstanceSource.load`, by their text (a run loads each one per cell:
#: parsing the YAML again costs more than a cheap cell's solve). An Instance is a frozen
#: value, so sharing one is safe; the same text always parses to the same instance.
_PARSED: dict[tuple[str, str, str], Instance] = {}
PARSED_MAX = 256


@dataclass(frozen=True)
class InstanceSource:
    """An instance as the child process needs it: its YAML text, where it came from, and the
    hash the parent computed (the child checks it, so a file edited mid-run is caught)."""

    yaml_text: str
    source: str
    default_name: str
    hash: str

    def load(self) -> Instance:
        key = (self.yaml_text, self.source, self.default_name)
        inst = _PARSED.get(key)
        if inst is None:
            inst = parse_instance(
                read_yaml_text(self.yaml_text, source=self.source), source=self.source,
                default_name=self.default_name,
            )
            if len(_PARSED) >= PARSED_MAX:
                _PARSED.pop(next(iter(_PARSED)))
            _PARSED[key] = inst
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
    #: the instance's set (its folder: `set_of`); not the solver's family
    set: str
    solver: str
    config: dict[str, Any]
    seed: int
    time_limit_s: float | None
    key: str = field(default="")
    #: {"path", "source"} of a solver loaded with `--solver-file`: the text travels with the
    #: cell, so the cell process (or a Ray worker on another node) registers the same class.
    solver_file: dict[str, str] | None = None
    #: the solver's `family` (drl, classical, ...), stored in the row so that a report needs
    #: no registry (nor `--solver-file`) to group it
    family: str = ""

    def to_json(self) -> dict[str, Any]:
        d = {
            "instance": self.instance.to_json(), "instance_name": self.instance_name,
            "set": self.set, "solver": self.solver, "config": self.config,
            "seed": self.seed, "time_limit_s": self.time_limit_s, "key": self.key,
            "family": self.family,
        }
        if self.solver_file is not None:
            d["solver_file"] = dict(self.solver_file)
        return d

    @staticmethod
    def from_json(d: dict[str, Any]) -> CellSpec:
        return CellSpec(
            instance=InstanceSource(**d["instance"]), instance_name=d["instance_name"],
            set=d["set"], solver=d["solver"], config=d["config"], seed=d["seed"],
            time_limit_s=d["time_limit_s"], key=d["key"], solver_file=d.get("solver_file"),
            family=d.get("family", ""),
        )

    @property
    def label(self) -> str:
        return f"{self.instance_name} / {self.solver} / seed {self.seed}"


def cell_key(instance_hash: str, solver: str, config: dict[str, Any], seed: int,
             time_limit_s: float | None, code: str = "") -> str:
    """The cache key of a cell: any change of what determines its result changes the key
    (`code` is the solver's `code_fingerprint`)."""
    blob = json.dumps(
        {"instance": instance_hash, "solver": solver, "config": config, "seed": seed,
         "time_limit_s": time_limit_s, "code": code},
        sort_keys=True, separators=(",", ":"), default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def set_of(inst: Instance) -> str:
    """The instance set for reports: the paper's figure for `figN-...` names, else the
    folder the file lies in (instances/tiny -> tiny), else the name's first word (also for the
    curated set directly in `instances/`: plan-..., multi-...)."""
    head = inst.name.split("-")[0]
    if head.startswith("fig") and head[3:].isdigit():
        return head
    if inst.source:
        parent = Path(inst.source).parent.name
        if parent and parent not in (".", "", "instances"):
            return parent
    return head


family_of = set_of  # the old name (the instance set was called its family)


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


def _budgets(time_limit_s: float | None | Sequence[float | None]) -> list[float | None]:
    if time_limit_s is None or isinstance(time_limit_s, (int, float)):
        return [time_limit_s]
    return list(time_limit_s)


def plan_cells(
    instances: list[tuple[Instance, InstanceSource]],
    solvers: list[str],
    *,
    seeds: int,
    time_limit_s: float | None | Sequence[float | None],
    options: dict[str, dict[str, Any]] | None = None,
) -> list[CellSpec]:
    """Every cell of a campaign, in a stable order (instance, solver, time limit, seed).

    `time_limit_s` is one budget or a list of them (one cell per budget). A solver whose
    `uses_seed` is False gives the same plan for every seed, so it runs seed 0 only. Raises
    InputError for an unknown solver or one that cannot be built with its options (an unknown or
    ill-typed option names `--option SOLVER.KEY`).
    """
    from aoibench.solvers.base import family_of_solver
    from aoibench.solvers.registry import get_solver, solver_file_of

    budgets = _budgets(time_limit_s)
    built: dict[str, tuple[type, dict[str, Any], str]] = {}
    for name in solvers:  # every solver built once, before any cell: bad options -> exit 2
        cls = get_solver(name)
        opts = (options or {}).get(name, {})
        cls.check_options(opts)  # the one validation path: InputError `--option SOLVER.KEY`
        try:
            config = cls(**opts).config()
        except InputError:
            raise
        except Exception as exc:  # noqa: BLE001 - a bad option is bad input
            raise InputError(f"cannot build solver {name!r}: {exc}", field="--option") from None
        config = json.loads(json.dumps(config, sort_keys=True, default=str))
        built[name] = (cls, config, code_fingerprint(cls, opts))
    cells: list[CellSpec] = []
    for inst, src in instances:
        for name in solvers:
            cls, config, code = built[name]
            for budget in budgets:
                for seed in range(seeds if cls.uses_seed else 1):
                    key = cell_key(inst.hash, name, config, seed, budget, code)
                    cells.append(CellSpec(src, inst.name, set_of(inst), name, config, seed,
                                          budget, key, solver_file_of(name),
                                          family_of_solver(cls)))
    return cells
