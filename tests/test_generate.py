"""`aoibench generate`, through the real command line."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from aoibench.problem import load_instance

NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._-]{0,127}$")


def _generate(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "aoibench", "generate", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_product_of_lists_gives_loadable_named_files(tmp_path: Path) -> None:
    r = _generate("--grid", "11,21", "--uavs", "1,3", "--devices", "5,20", "--radius", "250",
                  "--horizon", "60", "--seeds", "2", "--out", "out", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    files = sorted((tmp_path / "out").glob("*.yaml"))
    assert len(files) == 16
    assert not [p for p in (tmp_path / "out").iterdir() if p.suffix != ".yaml"]  # no temp left
    cells: dict[tuple[int, int, int], set] = {}
    for f in files:
        inst = load_instance(f)
        assert inst.name == f.stem and NAME.match(inst.name)
        m = re.match(r"gen-(\d+)x\1-u(\d+)-d(\d+)-r250-t60-9dir-s(\d)$", inst.name)
        assert m, inst.name
        n, u, d, seed = map(int, m.groups())
        assert (inst.n, inst.n_uav, inst.n_devices, inst.horizon) == (n, u, d, 60)
        assert inst.directions == 9 and set(inst.coverage_radius_m) == {250.0}
        cells.setdefault((n, u, d), set()).add(inst.device_cells)
    # the two placement seeds place the devices differently
    assert len(cells) == 8 and all(len(v) == 2 for v in cells.values())


@pytest.mark.slow  # the fast tier: lists of several options (above)
def test_every_option_takes_a_list(tmp_path: Path) -> None:
    r = _generate("--grid", "7", "--uavs", "2", "--devices", "4", "--radius", "150,300",
                  "--horizon", "30,40", "--directions", "5,9", "--battery", "100,200",
                  "--weights", "1,random", "--out", "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    files = sorted((tmp_path / "o").glob("*.yaml"))
    assert len(files) == 2 ** 5
    by_name = {f.stem: load_instance(f) for f in files}
    low = by_name["gen-7x7-u2-d4-r150-t30-5dir-b100-wrandom-s0"]
    assert low.directions == 5 and low.quanta == 100 and low.horizon == 30
    assert all(w == int(w) and 1 <= w <= 5 for w in low.weights)
    assert set(by_name["gen-7x7-u2-d4-r300-t40-9dir-s0"].weights) == {1.0}


BAD_VALUES = [
    ("--grid", "0"), ("--uavs", "x"), ("--devices", "5,-1"), ("--radius", "nan"),
    ("--horizon", "10,,20"), ("--directions", "7"), ("--battery", "0"), ("--weights", "0"),
    ("--weights", "heavy"), ("--seeds", "0"), ("--devices", "200"), ("--depots", "ring"),
]


# The fast tier: one process test per file (the product, above); every case in the slow tier.
@pytest.mark.slow
@pytest.mark.parametrize(("option", "value"), BAD_VALUES)
def test_bad_value_exits_2_naming_the_option_and_writes_nothing(
        tmp_path: Path, option: str, value: str) -> None:
    args = {"--grid": "11", "--uavs": "1", "--devices": "5", "--radius": "250",
            "--horizon": "60", option: value}
    flat = [x for kv in args.items() for x in kv]
    r = _generate(*flat, "--out", "o", cwd=tmp_path)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert option in r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.slow  # the fast tier: the product of lists (above)
def test_spread_depots_cover_the_area_one_block_per_uav(tmp_path: Path) -> None:
    r = _generate("--grid", "101", "--uavs", "16", "--devices", "50", "--depots", "corners,spread",
                  "--out", "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    spread = load_instance(tmp_path / "o" / "gen-101x101-u16-d50-r250-t60-9dir-spread-s0.yaml")
    corners = load_instance(tmp_path / "o" / "gen-101x101-u16-d50-r250-t60-9dir-s0.yaml")
    assert len(corners.depots) == 4
    # 4 x 4 lattice at the centres of 25-cell blocks: every cell within 13 moves of a depot
    assert len(spread.depots) == 16 and {i for i, _ in spread.depots} == {12, 37, 63, 88}
    assert int(spread.tables.home.max()) <= 13 < int(corners.tables.home.max())
    # the 16 UAVs start on 16 different depots, devices never on one
    assert len(set(spread.tables.start_cell.tolist())) == 16
    assert not set(spread.device_cells) & set(spread.depots)


@pytest.mark.slow  # the fast tier: a bad value exits 2 (above)
def test_out_that_is_a_file_exits_2(tmp_path: Path) -> None:
    (tmp_path / "taken").write_text("x")
    r = _generate("--grid", "5", "--out", "taken", cwd=tmp_path)
    assert r.returncode == 2 and "--out" in r.stderr
    assert (tmp_path / "taken").read_text() == "x"
