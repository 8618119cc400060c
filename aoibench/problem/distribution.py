"""Instance distributions as data: ranges and choices, with fixed train / validation / test seeds.

A distribution file (YAML, validated at the boundary like instance files) names a range or a
list of choices for every parameter of a generated instance and one seed per split, in the way
rl4co fixes its validation and test seeds:

```yaml
name: uav-mixed
grid: {min: 11, max: 21}            # n, inclusive
uavs: {min: 1, max: 4}
devices: {min: 5, max: 30}
placement: [uniform, clustered]     # uniform cells, or Gaussian clusters around 1-4 centres
weights: {min: 1, max: 5}           # integer weights drawn uniformly (min = max: all equal)
radius_m: {min: 150, max: 450}      # coverage radius
horizon: {min: 60, max: 120}
directions: [5, 9]
battery_per_slot: {min: 2.0, max: 6.0}   # battery = round(this * horizon) quanta
splits:
  train: {seed: 1}                  # an endless stream
  validation: {seed: 4321, count: 32}
  test: {seed: 1234, count: 200}
```

`battery_per_slot` is how the battery binds: flying costs 3 quanta a slot and hovering 5 with
the default physics, so below ~3 a UAV is sent home before the horizon and above 5 it never is.

Instance `i` of a split is drawn from `numpy.random.default_rng([split_seed, i])`, so every
split is a fixed sequence however many instances are taken and in what order, and the splits
are apart by construction; `content_hash` (the instance without its name) lets a trainer prove
that no test instance was ever drawn for training. Instances are written with explicit device
cells, so a file reads back to exactly the drawn instance without this module.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from aoibench.fileio import atomic_write_text
from aoibench.problem.errors import InputError
from aoibench.problem.generate import J_PER_QUANTUM
from aoibench.problem.instance import Instance, parse_instance, read_yaml_text
from aoibench.problem.schema import InstanceName

SPLITS = ("train", "validation", "test")
PLACEMENTS = ("uniform", "clustered")
SHIPPED = Path(__file__).resolve().parent.parent / "distributions"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class IntRange(_Strict):
    min: int
    max: int

    @model_validator(mode="after")
    def _ordered(self) -> IntRange:
        if self.max < self.min:
            raise ValueError(f"empty range: max {self.max} < min {self.min}")
        return self


class FloatRange(_Strict):
    min: Annotated[float, Field(strict=False)]
    max: Annotated[float, Field(strict=False)]

    @model_validator(mode="after")
    def _ordered(self) -> FloatRange:
        if self.max < self.min:
            raise ValueError(f"empty range: max {self.max} < min {self.min}")
        return self


class Split(_Strict):
    seed: Annotated[int, Field(ge=0)]
    count: Annotated[int, Field(ge=1, le=1_000_000)] | None = None


class Splits(_Strict):
    train: Split
    validation: Split
    test: Split

    @model_validator(mode="after")
    def _apart(self) -> Splits:
        seeds = [self.train.seed, self.validation.seed, self.test.seed]
        if len(set(seeds)) != 3:
            raise ValueError(f"the three splits need different seeds, got {seeds}")
        return self


class DistributionFile(_Strict):
    name: InstanceName
    grid: IntRange
    uavs: IntRange
    devices: IntRange
    placement: Annotated[list[Literal["uniform", "clustered"]], Field(min_length=1)] = [
        "uniform"]
    weights: IntRange = IntRange(min=1, max=1)
    radius_m: FloatRange
    horizon: IntRange
    directions: Annotated[list[Literal[5, 9]], Field(min_length=1)] = [9]
    battery_per_slot: FloatRange = FloatRange(min=5.0, max=5.0)
    splits: Splits


@dataclass(frozen=True)
class Distribution:
    """A validated distribution (fields as in the file; see the module docstring)."""

    name: str
    spec: DistributionFile
    source: str

    def split_seed(self, split: str) -> int:
        return getattr(self.spec.splits, split).seed

    def split_count(self, split: str) -> int | None:
        return getattr(self.spec.splits, split).count

    def document(self, split: str, index: int) -> dict[str, Any]:
        """Instance `index` of `split` as an instance YAML mapping (explicit device cells)."""
        s = self.spec
        rng = np.random.default_rng([self.split_seed(split), int(index)])
        n = int(rng.integers(s.grid.min, s.grid.max + 1))
        u = int(rng.integers(s.uavs.min, s.uavs.max + 1))
        d = int(rng.integers(s.devices.min, s.devices.max + 1))
        placement = s.placement[int(rng.integers(len(s.placement)))]
        radius = float(rng.uniform(s.radius_m.min, s.radius_m.max))
        horizon = int(rng.integers(s.horizon.min, s.horizon.max + 1))
        dirs = int(s.directions[int(rng.integers(len(s.directions)))])
        per_slot = float(rng.uniform(s.battery_per_slot.min, s.battery_per_slot.max))
        quanta = max(int(round(per_slot * horizon)), 1)
        weights = [float(w) for w in rng.integers(s.weights.min, s.weights.max + 1, size=d)]
        cells = _place(rng, n, d, placement)
        return {
            "name": f"{self.name}-{split}-{int(index):06d}",
            "grid": {"size": n, "cell_m": 100},
            "horizon": horizon,
            "directions": dirs,
            "uav": {"count": u},
            "devices": {"cells": cells, "weights": weights,
                        "coverage_radius_m": round(radius, 1)},
            "energy": {"battery_j": J_PER_QUANTUM * quanta, "quanta": quanta},
        }

    def instance(self, split: str, index: int) -> Instance:
        doc = self.document(split, index)
        return parse_instance(doc, source=f"{self.source}:{split}[{index}]",
                              default_name=doc["name"])


def _place(rng: np.random.Generator, n: int, d: int, placement: str) -> list[list[int]]:
    """d distinct non-corner cells: uniform, or drawn around 1-4 Gaussian cluster centres."""
    corners = {(0, 0), (n - 1, 0), (0, n - 1), (n - 1, n - 1)}
    free = [(i, j) for j in range(n) for i in range(n) if (i, j) not in corners]
    if placement == "uniform":
        idx = rng.choice(len(free), size=d, replace=False)
        return [list(free[int(k)]) for k in idx]
    k = int(rng.integers(1, 5))
    centres = rng.uniform(0, n - 1, size=(k, 2))
    spread = max(n / 8.0, 1.0)
    xy = np.array(free, dtype=np.float64)
    # Weight of each free cell: its density under the mixture; sampling without replacement
    # by these weights keeps the cells distinct however tight the clusters.
    dens = np.exp(-((xy[:, None, :] - centres[None]) ** 2).sum(axis=2) / (2 * spread**2)).sum(1)
    p = dens + 1e-12
    idx = rng.choice(len(free), size=d, replace=False, p=p / p.sum())
    return [list(free[int(k)]) for k in idx]


def content_hash(inst: Instance) -> str:
    """sha256 of the instance without its name: equal for the same problem under any name."""
    doc = inst.to_dict()
    doc.pop("name")
    blob = json.dumps(doc, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _loc(loc: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in loc) or "(top level)"


def parse_distribution(data: Any, *, source: str = "<distribution>") -> Distribution:
    """Validate a parsed YAML mapping; InputError naming the file and field otherwise."""
    if not isinstance(data, dict):
        raise InputError(f"expected a mapping of distribution keys, got {type(data).__name__}",
                         source=source)
    try:
        spec = DistributionFile.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
        msg = msg.removeprefix("Value error, ")
        raise InputError(msg, source=source, field=_loc(err["loc"])) from None
    s = spec
    for field_, lo in (("grid", 2), ("uavs", 1), ("devices", 1), ("horizon", 1), ("weights", 1)):
        r = getattr(s, field_)
        if r.min < lo:
            raise InputError(f"min must be >= {lo}, got {r.min}", source=source,
                             field=f"{field_}.min")
    if s.grid.max > 201:
        raise InputError(f"max must be <= 201, got {s.grid.max}", source=source,
                         field="grid.max")
    if s.devices.max > s.grid.min**2 - 4:
        raise InputError(f"{s.devices.max} devices do not fit in the {s.grid.min**2 - 4} "
                         f"non-corner cells of the smallest grid", source=source,
                         field="devices.max")
    if s.radius_m.min < 0:
        raise InputError("a radius must be >= 0", source=source, field="radius_m.min")
    if s.battery_per_slot.min <= 0:
        raise InputError("must be > 0", source=source, field="battery_per_slot.min")
    return Distribution(name=spec.name, spec=spec, source=source)


def load_distribution(path: str | Path) -> Distribution:
    """Read a distribution file, or a shipped one by name (`uav-mixed`, `uav-ood`)."""
    p = Path(path)
    if not p.suffix and not p.exists() and (SHIPPED / f"{p.name}.yaml").exists():
        p = SHIPPED / f"{p.name}.yaml"
    src = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read file ({exc})", source=src) from None
    return parse_distribution(read_yaml_text(text, source=src), source=src)


def write_split(dist: Distribution, split: str, count: int, out: Path, *, start: int = 0
                ) -> list[Path]:
    """Write instances start..start+count-1 of `split` as YAML files in `out`; every document
    is parsed before the first file is written (nothing half written on bad input)."""
    if split not in SPLITS:
        raise InputError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}",
                         field="--split")
    if count < 1:
        raise InputError(f"must be >= 1, got {count}", field="--count")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a folder", field="--out", source=str(out))
    texts = {}
    for i in range(start, start + count):
        doc = dist.document(split, i)
        parse_instance(doc, source=f"{dist.source}:{split}[{i}]", default_name=doc["name"])
        head = (f"# Generated by `aoibench generate --distribution {dist.name} --split {split}`:"
                f" instance {i} (seed [{dist.split_seed(split)}, {i}]).\n")
        texts[out / f"{doc['name']}.yaml"] = head + yaml.safe_dump(
            doc, sort_keys=False, default_flow_style=None)
    for path, text in texts.items():
        atomic_write_text(path, text)
    return list(texts)
