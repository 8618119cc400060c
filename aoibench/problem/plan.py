"""Plan files of docs/problem.md §6: `{"format": "aoibench-plan/1", "instance", "solver", "moves",
"schedule"}` with exactly T rows of U integers each. Read, validate, write; never repaired."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from aoibench.fileio import atomic_write_text
from aoibench.problem.errors import InputError
from aoibench.problem.instance import Instance

PLAN_FORMAT = "aoibench-plan/1"
PLAN_KEYS = ("format", "instance", "solver", "moves", "schedule")
MAX_PLAN_BYTES = 64 << 20


@dataclass(frozen=True, eq=False)
class Plan:
    """Moves and schedules of every UAV in every slot, arrays of shape [T, U]."""

    instance: str
    solver: str
    moves: np.ndarray
    schedule: np.ndarray

    def to_json(self) -> dict[str, Any]:
        return {
            "format": PLAN_FORMAT,
            "instance": self.instance,
            "solver": self.solver,
            "moves": self.moves.astype(int).tolist(),
            "schedule": self.schedule.astype(int).tolist(),
        }


def make_plan(inst: Instance, solver: str, moves: Any, schedule: Any) -> Plan:
    """Build a plan from array-likes and validate it against the instance."""
    return validate_plan(
        inst,
        {
            "format": PLAN_FORMAT,
            "instance": inst.name,
            "solver": solver,
            "moves": np.asarray(moves).tolist(),
            "schedule": np.asarray(schedule).tolist(),
        },
    )


def _int_matrix(value: Any, name: str, rows: int, cols: int, source: str) -> np.ndarray:
    if not isinstance(value, list):
        raise InputError(f"expected a list of {rows} rows", source=source, field=name)
    if len(value) != rows:
        raise InputError(
            f"expected exactly {rows} rows (one per slot, T = {rows}), got {len(value)}",
            source=source,
            field=name,
        )
    for t, row in enumerate(value):
        if not isinstance(row, list) or len(row) != cols:
            got = len(row) if isinstance(row, list) else type(row).__name__
            raise InputError(
                f"expected a list of {cols} integers (one per UAV), got {got}",
                source=source,
                field=f"{name}[{t}]",
            )
        for u, x in enumerate(row):
            if isinstance(x, bool) or not isinstance(x, int):
                raise InputError(
                    f"expected an integer, got {x!r}", source=source, field=f"{name}[{t}][{u}]"
                )
    return np.asarray(value, dtype=np.int64).reshape(rows, cols)


def validate_plan(inst: Instance, data: Any, source: str = "<plan>") -> Plan:
    """Check a parsed plan object against the instance; raises `InputError` naming the field."""
    if not isinstance(data, dict):
        raise InputError(f"expected a JSON object, got {type(data).__name__}", source=source)
    for key in data:
        if key not in PLAN_KEYS:
            raise InputError("unknown key", source=source, field=str(key))
    for key in PLAN_KEYS:
        if key not in data:
            raise InputError("missing key", source=source, field=key)
    if data["format"] != PLAN_FORMAT:
        raise InputError(
            f"expected {PLAN_FORMAT!r}, got {data['format']!r}", source=source, field="format"
        )
    if data["instance"] != inst.name:
        raise InputError(
            f"plan is for instance {data['instance']!r}, not {inst.name!r}",
            source=source,
            field="instance",
        )
    if not isinstance(data["solver"], str):
        raise InputError("expected a string", source=source, field="solver")
    t, u = inst.horizon, inst.n_uav
    moves = _int_matrix(data["moves"], "moves", t, u, source)
    sched = _int_matrix(data["schedule"], "schedule", t, u, source)
    for name, arr, hi, what in (
        ("moves", moves, inst.directions - 1, f"the {inst.directions}-direction model"),
        ("schedule", sched, inst.n_devices, f"0..{inst.n_devices} (0 = none)"),
    ):
        bad = np.argwhere((arr < 0) | (arr > hi))
        if len(bad):
            ti, ui = (int(x) for x in bad[0])
            raise InputError(
                f"action {int(arr[ti, ui])} is outside {what} (0..{hi})",
                source=source,
                field=f"{name}[{ti}][{ui}]",
            )
    moves.setflags(write=False)
    sched.setflags(write=False)
    return Plan(instance=inst.name, solver=data["solver"], moves=moves, schedule=sched)


def read_plan(path: str | Path, inst: Instance) -> Plan:
    p = Path(path)
    src = str(p)
    try:
        if p.stat().st_size > MAX_PLAN_BYTES:
            raise InputError("file is too large for a plan", source=src)
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read file ({exc.strerror})", source=src) from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"not valid JSON: {exc}", source=src) from None
    return validate_plan(inst, data, source=src)


def write_plan(path: str | Path, plan: Plan) -> None:
    atomic_write_text(path, json.dumps(plan.to_json()) + "\n")
