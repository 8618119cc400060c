"""The problem instance: a frozen value built once from YAML, with its derived tables.

`load_instance(path)` reads a YAML file safely (size limit, no aliases, `yaml.safe_load`),
validates it against `schema.InstanceFile`, applies docs/problem.md §1's defaults and generated
placement, and returns an `Instance`. `Instance.tables` holds the constants every solver and
the simulator share (per-slot costs, reserve, return moves, coverage), computed once.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import ValidationError

from aoibench.problem import physics
from aoibench.problem.errors import InputError
from aoibench.problem.geometry import move_metric
from aoibench.problem.physics import Radio, Rotor
from aoibench.problem.schema import InstanceFile, name_problem

Cell = tuple[int, int]

MAX_FILE_BYTES = 1 << 20  # an instance is a few hundred bytes; refuse anything over 1 MiB
MAX_YAML_EVENTS = 200_000  # bounds the parse of a hostile file before any object is built
COVER_BLOCK = 256  # devices per block of the coverage table (bounds its float temporaries)

# Moves of docs/problem.md §2 as (di, dj): i = column (x), j = row (y).
MOVE_NAMES = ("hover", "N", "S", "E", "W", "NE", "NW", "SE", "SW")
MOVE_DELTAS = ((0, 0), (0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (-1, 1), (1, -1), (-1, -1))


@dataclass(frozen=True, eq=False)
class Tables:
    """Derived constants of one instance (cells indexed k = j*n + i)."""

    cell_xy: np.ndarray  # [C, 2] centre of each cell in metres
    move_next: np.ndarray  # [C, 9] cell after move v (itself when the move would leave the grid)
    move_clipped: np.ndarray  # [C, 9] True when move v from c hits the border
    home: np.ndarray  # [C] fewest moves to the nearest depot
    nearest_depot: np.ndarray  # [C] index of that depot (ties -> lowest index)
    return_move: np.ndarray  # [C] lowest-numbered move that lowers home by one (0 on depots)
    cost: np.ndarray  # [C, 2, 2] quanta of one slot at c: [moved?, scheduled?]
    c_fly: int  # ceil(e_F(25) + e_R,max): quanta of one returning step, worst case
    reserve: np.ndarray  # [C] home * c_fly
    cover: np.ndarray  # [C, D] True when a UAV over c covers device d
    device_cell: np.ndarray  # [D] cell index of each device
    weights: np.ndarray  # [D] theta_d
    start_cell: np.ndarray  # [U] start cell of each UAV
    depot_cell: np.ndarray  # [n_depots] cell index of each depot
    e_fly: float  # e_F(V) in quanta, before ceil
    e_hover: float  # e_F(0) in quanta, before ceil
    relay: np.ndarray  # [C] e_R at each cell in quanta, before ceil


@dataclass(frozen=True, eq=False)
class Instance:
    """One fully resolved P1 instance (docs/problem.md §1-3 and 6); every default applied."""

    name: str
    n: int
    cell_m: float
    horizon: int
    directions: int
    n_uav: int
    altitude_m: float
    speed_mps: float
    start_depots: tuple[int, ...]
    depots: tuple[Cell, ...]
    device_cells: tuple[Cell, ...]
    weights: tuple[float, ...]
    tx_power_w: tuple[float, ...]
    coverage_radius_m: tuple[float, ...]
    aoi_max: int
    battery_j: float
    quanta: int
    rotor: Rotor = field(default_factory=Rotor)
    radio: Radio = field(default_factory=Radio)
    penalty_z: float = 5.0
    source: str | None = None

    @property
    def n_devices(self) -> int:
        return len(self.device_cells)

    @property
    def n_cells(self) -> int:
        return self.n * self.n

    @property
    def n_moves(self) -> int:
        return self.directions

    def cell_index(self, cell: Cell) -> int:
        return cell[1] * self.n + cell[0]

    def cell_of(self, k: int) -> Cell:
        return (int(k) % self.n, int(k) // self.n)

    def to_dict(self) -> dict[str, Any]:
        """Canonical, fully resolved description (what the hash covers)."""
        return {
            "name": self.name,
            "grid": {"size": self.n, "cell_m": self.cell_m},
            "horizon": self.horizon,
            "directions": self.directions,
            "uav": {
                "count": self.n_uav,
                "altitude_m": self.altitude_m,
                "speed_mps": self.speed_mps,
                "start_depots": list(self.start_depots),
            },
            "depots": [list(c) for c in self.depots],
            "devices": {
                "cells": [list(c) for c in self.device_cells],
                "weights": list(self.weights),
                "tx_power_w": list(self.tx_power_w),
                "coverage_radius_m": list(self.coverage_radius_m),
            },
            "aoi_max": self.aoi_max,
            "energy": {"battery_j": self.battery_j, "quanta": self.quanta},
            "rotor": asdict(self.rotor),
            "radio": asdict(self.radio),
            "penalty_z": self.penalty_z,
        }

    @cached_property
    def hash(self) -> str:
        """sha256 of the canonical description: any change of the problem changes it."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    @cached_property
    def tables(self) -> Tables:
        return _build_tables(self)

    def summary(self) -> str:
        t = self.tables
        radii = sorted(set(round(r, 2) for r in self.coverage_radius_m))
        radius = ", ".join(f"{r:g}" for r in radii) if radii else "-"
        return (
            f"{self.name}: grid {self.n}x{self.n}@{self.cell_m:g}m, T={self.horizon}, "
            f"U={self.n_uav}, D={self.n_devices}, dirs={self.directions}, R={radius} m, "
            f"cost fly/hover={int(t.cost[0, 1, 0])}/{int(t.cost[0, 0, 0])} quanta, "
            f"c_fly={t.c_fly}, battery={self.quanta}"
        )


# ---------------------------------------------------------------------------------------------
# Derived tables


def _build_tables(inst: Instance) -> Tables:
    n, nc = inst.n, inst.n * inst.n
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="xy")  # [j, i]
    ci, cj = ii.ravel(), jj.ravel()  # k = j*n + i
    half = (n - 1) / 2.0
    cell_xy = np.stack([(ci - half) * inst.cell_m, (cj - half) * inst.cell_m], axis=1)

    move_next = np.empty((nc, 9), dtype=np.int64)
    move_clipped = np.zeros((nc, 9), dtype=bool)
    for v, (di, dj) in enumerate(MOVE_DELTAS):
        ni, nj = ci + di, cj + dj
        inside = (ni >= 0) & (ni < n) & (nj >= 0) & (nj < n)
        move_next[:, v] = np.where(inside, nj * n + ni, np.arange(nc))
        move_clipped[:, v] = ~inside

    depot_cell = np.array([inst.cell_index(c) for c in inst.depots], dtype=np.int64)
    dist = move_metric(inst.directions, ci[:, None] - ci[depot_cell][None, :],
                       cj[:, None] - cj[depot_cell][None, :])  # [C, depots]
    home = dist.min(axis=1).astype(np.int64)
    nearest = dist.argmin(axis=1).astype(np.int64)  # argmin returns the first (lowest) index

    # lowest-numbered move that stays in the grid and lowers home by one (0 on a depot)
    vs = slice(1, inst.directions)
    down = ~move_clipped[:, vs] & (home[move_next[:, vs]] == home[:, None] - 1)  # [C, V-1]
    return_move = np.where((home > 0) & down.any(axis=1), down.argmax(axis=1) + 1, 0)
    return_move = return_move.astype(np.int64)

    ratio = inst.quanta / inst.battery_j
    e_fly = ratio * physics.rotor_power_w(inst.speed_mps, inst.rotor)
    e_hover = ratio * physics.rotor_power_w(0.0, inst.rotor)
    # Element-wise the float operations of `physics.relay_energy_j` / `ceil_quanta`, in their
    # order (x**2 of a float and of an array are both the correctly rounded square), without a
    # Python call per cell.
    relay = ratio * physics.relay_energy_j(cell_xy[:, 0], cell_xy[:, 1], inst.altitude_m,
                                           inst.radio)
    cost = np.empty((nc, 2, 2), dtype=np.int64)
    for moved, e_f in ((0, e_hover), (1, e_fly)):
        cost[:, moved, 0] = physics.ceil_quanta(e_f)
        cost[:, moved, 1] = np.ceil(e_f + relay - physics.CEIL_TOL).astype(np.int64)
    c_fly = physics.ceil_quanta(e_fly + float(relay.max()))
    reserve = home * c_fly

    dev_cell = np.array([inst.cell_index(c) for c in inst.device_cells], dtype=np.int64)
    cover = np.zeros((nc, len(dev_cell)), dtype=bool)
    radius = np.asarray(inst.coverage_radius_m, dtype=np.float64)
    # In blocks of devices: [C, D] float temporaries would be GBs on a city grid. Per element
    # the same arithmetic (dx^2 + dy^2 in that order, then the root), so the same booleans.
    for lo in range(0, len(dev_cell), COVER_BLOCK):
        sl = slice(lo, lo + COVER_BLOCK)
        dx = cell_xy[:, 0, None] - cell_xy[dev_cell[sl], 0][None, :]
        dy = cell_xy[:, 1, None] - cell_xy[dev_cell[sl], 1][None, :]
        cover[:, sl] = np.sqrt(dx**2 + dy**2) <= radius[None, sl] + physics.COVER_TOL

    start_cell = depot_cell[np.asarray(inst.start_depots, dtype=np.int64)]
    arrays = dict(
        cell_xy=cell_xy,
        move_next=move_next,
        move_clipped=move_clipped,
        home=home,
        nearest_depot=nearest,
        return_move=return_move,
        cost=cost,
        reserve=reserve,
        cover=cover,
        device_cell=dev_cell,
        weights=np.asarray(inst.weights, dtype=np.float64),
        start_cell=start_cell,
        depot_cell=depot_cell,
        relay=relay,
    )
    for a in arrays.values():
        a.setflags(write=False)  # shared by every copy; nobody may write into them
    return Tables(c_fly=int(c_fly), e_fly=float(e_fly), e_hover=float(e_hover), **arrays)


# ---------------------------------------------------------------------------------------------
# Loading


def _short(value: Any, limit: int = 60) -> str:
    """repr() of a bad value, cut short: a 10k-character name must not flood the terminal."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def _read_yaml(path: Path) -> Any:
    src = str(path)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise InputError(f"cannot read file ({exc.strerror})", source=src) from None
    if size > MAX_FILE_BYTES:
        raise InputError(
            f"file is {size} bytes, over the {MAX_FILE_BYTES}-byte limit for an instance",
            source=src,
        )
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError("not a UTF-8 text file (expected YAML)", source=src) from None
    except OSError as exc:
        raise InputError(f"cannot read file ({exc.strerror})", source=src) from None
    return read_yaml_text(text, source=src)


#: libyaml's scanner and parser when PyYAML has them (the same safe constructor builds the
#: objects), ~10x faster than the pure-Python ones: a campaign parses hundreds of files.
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def read_yaml_text(text: str, *, source: str = "<instance>") -> Any:
    """Parse instance YAML safely: size limit, no aliases, bounded event count, `safe_load`
    (used for files and for the YAML text a results folder stores)."""
    src = source
    if len(text) > MAX_FILE_BYTES:
        raise InputError(f"YAML text is over the {MAX_FILE_BYTES}-byte limit for an instance",
                         source=src)
    if not text.strip():
        raise InputError("empty file (expected a YAML mapping of instance keys)", source=src)
    try:
        # Scan events first: aliases are refused and the event count is bounded, so a
        # "billion laughs" file is rejected before safe_load builds anything.
        for count, event in enumerate(yaml.parse(text, Loader=_SAFE_LOADER)):
            if isinstance(event, yaml.AliasEvent):
                raise InputError("YAML aliases are not allowed in instance files", source=src)
            if count > MAX_YAML_EVENTS:
                raise InputError("YAML document is too large for an instance", source=src)
        return yaml.load(text, Loader=_SAFE_LOADER)  # noqa: S506 - a safe loader
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise InputError(f"not valid YAML{where}: {problem}", source=src) from None


def load_instance(path: str | Path) -> Instance:
    """Read, validate and resolve one instance file; raises `InputError` on bad input."""
    p = Path(path)
    data = _read_yaml(p)
    return parse_instance(data, source=str(p), default_name=p.stem)


def parse_instance(data: Any, *, source: str = "<instance>", default_name: str = "instance"):
    """Validate a parsed YAML mapping and resolve it into an `Instance`."""
    if not isinstance(data, dict):
        raise InputError(
            f"expected a mapping of instance keys, got {type(data).__name__}", source=source
        )
    try:
        f = InstanceFile.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        more = f" (and {exc.error_count() - 1} more problems)" if exc.error_count() > 1 else ""
        got = err.get("input")
        hide = err["type"] == "extra_forbidden" or isinstance(got, dict)
        shown = "" if hide else f"; got {_short(got)}"
        raise InputError(f"{msg}{shown}{more}", source=source, field=_loc(err["loc"])) from None
    if f.name is None and name_problem(default_name) is not None:
        raise InputError(
            f"no `name` set and the file name {_short(default_name)} is not a usable instance "
            f"name ({name_problem(default_name)}); set `name` in the file",
            source=source, field="name",
        )
    return _resolve(f, source, default_name)


def _per_device(value: float | list[float], d: int, fieldname: str, source: str) -> list[float]:
    if isinstance(value, list):
        if len(value) != d:
            raise InputError(
                f"expected {d} values (one per device), got {len(value)}",
                source=source,
                field=fieldname,
            )
        return [float(x) for x in value]
    return [float(value)] * d


def _resolve(f: InstanceFile, source: str, default_name: str) -> Instance:
    n = f.grid.size

    def check_cell(cell: list[int], where: str) -> Cell:
        i, j = cell
        if not (0 <= i < n and 0 <= j < n):
            raise InputError(
                f"cell {list(cell)} is outside the {n}x{n} grid (0..{n - 1})",
                source=source,
                field=where,
            )
        return (int(i), int(j))

    if f.depots == "corners":
        depots = ((0, 0), (n - 1, 0), (0, n - 1), (n - 1, n - 1))
        depots = tuple(dict.fromkeys(depots))  # a 1x1 grid has one corner
    else:
        if not f.depots:
            raise InputError("expected at least one depot", source=source, field="depots")
        depots = tuple(check_cell(c, f"depots[{k}]") for k, c in enumerate(f.depots))
        if len(set(depots)) != len(depots):  # noqa: SIM102
            raise InputError("duplicate depot cells", source=source, field="depots")

    n_dep = len(depots)
    if f.uav.start_depots is None:
        starts = tuple(u % n_dep for u in range(f.uav.count))
    else:
        starts = tuple(f.uav.start_depots)
        if len(starts) != f.uav.count:
            raise InputError(
                f"expected {f.uav.count} start depots (one per UAV), got {len(starts)}",
                source=source,
                field="uav.start_depots",
            )
        for k, s in enumerate(starts):
            if not 0 <= s < n_dep:
                raise InputError(
                    f"start depot {s} out of range (0..{n_dep - 1})",
                    source=source,
                    field=f"uav.start_depots[{k}]",
                )

    dv = f.devices
    if dv.cells is not None:
        if dv.count is not None and dv.count != len(dv.cells):
            raise InputError(
                f"count {dv.count} disagrees with the {len(dv.cells)} explicit cells",
                source=source,
                field="devices.count",
            )
        if dv.seed is not None:
            raise InputError(
                "seed is for generated placement; not used with explicit cells",
                source=source,
                field="devices.seed",
            )
        cells = tuple(check_cell(c, f"devices.cells[{k}]") for k, c in enumerate(dv.cells))
        seen: dict[Cell, int] = {}
        for k, c in enumerate(cells):
            if c in seen:
                raise InputError(
                    f"cell {list(c)} already holds device {seen[c]}",
                    source=source,
                    field=f"devices.cells[{k}]",
                )
            seen[c] = k
    else:
        count = 5 if dv.count is None else dv.count
        seed = 0 if dv.seed is None else dv.seed
        depot_set = set(depots)
        candidates = [(i, j) for j in range(n) for i in range(n) if (i, j) not in depot_set]
        if count > len(candidates):
            raise InputError(
                f"{count} devices do not fit in the {len(candidates)} non-depot cells",
                source=source,
                field="devices.count",
            )
        idx = np.random.default_rng(seed).choice(len(candidates), size=count, replace=False)
        cells = tuple(candidates[int(k)] for k in idx)

    d = len(cells)
    weights = _per_device(dv.weights, d, "devices.weights", source)
    if any(w <= 0 or not math.isfinite(w) for w in weights):
        raise InputError("weights must be positive", source=source, field="devices.weights")
    tx = _per_device(dv.tx_power_w, d, "devices.tx_power_w", source)
    if any(p <= 0 for p in tx):
        raise InputError(
            "transmit power must be positive", source=source, field="devices.tx_power_w"
        )
    radio = Radio(**f.radio.model_dump())
    rotor = Rotor(**f.rotor.model_dump())
    if dv.coverage_radius_m is not None:
        radii = _per_device(dv.coverage_radius_m, d, "devices.coverage_radius_m", source)
        if any(r < 0 for r in radii):
            raise InputError(
                "coverage radius must be >= 0", source=source, field="devices.coverage_radius_m"
            )
    else:
        radii = [physics.coverage_radius_m(p, f.uav.altitude_m, radio) for p in tx]

    return Instance(
        name=f.name or default_name,
        n=n,
        cell_m=float(f.grid.cell_m),
        horizon=f.horizon,
        directions=f.directions,
        n_uav=f.uav.count,
        altitude_m=float(f.uav.altitude_m),
        speed_mps=float(f.uav.speed_mps),
        start_depots=starts,
        depots=depots,
        device_cells=cells,
        weights=tuple(weights),
        tx_power_w=tuple(tx),
        coverage_radius_m=tuple(radii),
        aoi_max=f.aoi_max,
        battery_j=float(f.energy.battery_j),
        quanta=f.energy.quanta,
        rotor=rotor,
        radio=radio,
        penalty_z=float(f.penalty_z),
        source=source,
    )
