"""Instance distributions: parsing, bad input through the CLI, fixed splits, disjointness."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
import yaml

from aoibench.problem import InputError, load_instance
from aoibench.problem.distribution import (
    content_hash,
    load_distribution,
    parse_distribution,
)

BASE = {
    "name": "tiny-mixed", "grid": {"min": 5, "max": 7}, "uavs": {"min": 1, "max": 2},
    "devices": {"min": 2, "max": 6}, "placement": ["uniform", "clustered"],
    "weights": {"min": 1, "max": 3}, "radius_m": {"min": 100, "max": 250},
    "horizon": {"min": 10, "max": 20}, "directions": [5, 9],
    "battery_per_slot": {"min": 2.0, "max": 6.0},
    "splits": {"train": {"seed": 1}, "validation": {"seed": 2, "count": 3},
               "test": {"seed": 3, "count": 4}},
}


def write(tmp_path: Path, data: dict, name: str = "dist.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def test_shipped_distributions_load_and_draw_in_range() -> None:
    for name in ("uav-mixed", "uav-ood"):
        dist = load_distribution(name)
        s = dist.spec
        for i in range(20):
            inst = dist.instance("test", i)
            assert s.grid.min <= inst.n <= s.grid.max
            assert s.uavs.min <= inst.n_uav <= s.uavs.max
            assert s.devices.min <= inst.n_devices <= s.devices.max
            assert s.horizon.min <= inst.horizon <= s.horizon.max
            assert inst.directions in s.directions


def test_split_is_a_fixed_sequence_and_splits_differ() -> None:
    dist = parse_distribution(BASE, source="base")
    a = [content_hash(dist.instance("test", i)) for i in range(4)]
    assert len(set(a)) == 4  # four different instances, not one drawn four times
    # A fresh parse drawing in another order gives the same instances: instance i depends on
    # the split's seed and i only, not on what was drawn before it.
    fresh = parse_distribution(BASE, source="base")
    assert [content_hash(fresh.instance("test", i)) for i in (3, 1, 2, 0)] == [a[3], a[1], a[2],
                                                                               a[0]]
    train = {content_hash(dist.instance("train", i)) for i in range(200)}
    assert not train & set(a)


def test_generate_distribution_split(tmp_path: Path, aoibench_cmd: list[str]) -> None:
    src = write(tmp_path, BASE)
    out = tmp_path / "out"
    proc = subprocess.run([*aoibench_cmd, "generate", "--distribution", str(src), "--split",
                           "test", "--out", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    files = sorted(out.glob("*.yaml"))
    assert [f.stem for f in files] == [f"tiny-mixed-test-{i:06d}" for i in range(4)]
    dist = load_distribution(src)
    for i, f in enumerate(files):  # a written file reads back to the drawn instance
        assert content_hash(load_instance(f)) == content_hash(dist.instance("test", i))


@pytest.mark.parametrize(("change", "field"), [
    ({"colour": 1}, "colour"),
    ({"grid": {"min": 9, "max": 7}}, "grid"),
    ({"devices": {"min": 1}}, "devices.max"),
    ({"splits": {"train": {}, "validation": {"seed": 2}, "test": {"seed": 3}}},
     "splits.train.seed"),
    ({"splits": {"validation": {"seed": 2}, "test": {"seed": 3}}}, "splits.train"),
    ({"radius_m": {"min": 300, "max": 100}}, "radius_m"),
    ({"directions": [7]}, "directions"),
])
def test_bad_distribution_is_refused_naming_file_and_field(
        tmp_path: Path, change: dict, field: str) -> None:
    src = write(tmp_path, {**BASE, **change})
    with pytest.raises(InputError) as exc:
        load_distribution(src)
    assert exc.value.source == str(src) and field in str(exc.value)


@pytest.mark.slow  # in process: test_bad_distribution_is_refused_naming_file_and_field
def test_bad_distribution_exits_2_and_writes_nothing(tmp_path: Path,
                                                     aoibench_cmd: list[str]) -> None:
    src = write(tmp_path, {**BASE, "grid": {"min": 9, "max": 7}})
    out = tmp_path / "out"
    proc = subprocess.run([*aoibench_cmd, "generate", "--distribution", str(src), "--out",
                           str(out)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert str(src) in proc.stderr and "grid" in proc.stderr
    assert not out.exists()


@pytest.mark.slow  # bad input exits 2: tests/test_train_cli.py
def test_train_distribution_bad_input_exits_2(tmp_path: Path, aoibench_cmd: list[str]) -> None:
    src = write(tmp_path, {**BASE, "uavs": {"min": 3, "max": 1}})
    out = tmp_path / "m.pt"
    proc = subprocess.run([*aoibench_cmd, "train", "--distribution", str(src), "--steps", "10",
                           "--out", str(out)], capture_output=True, text=True)
    assert proc.returncode == 2 and "uavs" in proc.stderr
    assert not out.exists()
