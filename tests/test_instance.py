"""The instance schema of docs/problem.md §6 and the placement of docs/problem.md §1."""

import numpy as np
import pytest

from aoibench.problem import InputError, load_instance, parse_instance


def test_defaults(make_instance):
    inst = make_instance()
    assert (inst.n, inst.cell_m, inst.horizon, inst.directions) == (11, 100.0, 60, 9)
    assert inst.n_uav == 1 and inst.start_depots == (0,)
    assert inst.depots == ((0, 0), (10, 0), (0, 10), (10, 10))
    assert inst.n_devices == 5 and inst.weights == (1.0,) * 5
    assert inst.aoi_max == 30 and inst.quanta == 200 and inst.penalty_z == 5.0
    assert inst.coverage_radius_m[0] == pytest.approx(978.64, abs=5e-3)


def test_generated_placement_follows_spec_section_1(make_instance):
    inst = make_instance(devices={"count": 7, "seed": 3})
    n = 11
    depots = {(0, 0), (10, 0), (0, 10), (10, 10)}
    candidates = [(i, j) for j in range(n) for i in range(n) if (i, j) not in depots]
    idx = np.random.default_rng(3).choice(len(candidates), size=7, replace=False)
    assert inst.device_cells == tuple(candidates[k] for k in idx)


def test_start_depots_default_u_mod_c(make_instance):
    assert make_instance(uav={"count": 6}).start_depots == (0, 1, 2, 3, 0, 1)


def test_centre_coordinates(make_instance):
    t = make_instance(grid={"size": 11, "cell_m": 100}).tables
    assert t.cell_xy[0].tolist() == [-500.0, -500.0]
    assert t.cell_xy[5 * 11 + 5].tolist() == [0.0, 0.0]
    assert t.cell_xy[1].tolist() == [-400.0, -500.0]  # k = j*n + i: i is x


def test_hash_changes_with_the_problem(make_instance):
    a = make_instance(horizon=10)
    b = make_instance(horizon=10)
    c = make_instance(horizon=11)
    assert a.hash == b.hash != c.hash


def test_tables_are_read_only(make_instance):
    t = make_instance().tables
    with pytest.raises(ValueError):
        t.cost[0, 0, 0] = 1


def test_paper_instances_load():
    from pathlib import Path

    root = Path(__file__).parents[1]
    files = sorted(root.glob("instances/*/*.yaml"))
    assert len(files) >= 30
    files += sorted(root.glob("benchmarks/instances/*.yaml"))  # the benchmarks' own instances
    for f in files:
        inst = load_instance(f)
        assert inst.name == f.stem, f"{f}: name should equal the file stem"


@pytest.mark.parametrize(
    ("data", "field", "words"),
    [
        ({"horizon": 0}, "horizon", "greater than or equal to 1"),
        ({"horizon": "long"}, "horizon", "integer"),
        ({"directions": 7}, "directions", "5"),
        ({"colour": "red"}, "colour", "unknown key"),
        ({"grid": {"size": 11, "cells": 3}}, "grid.cells", "unknown key"),
        ({"energy": {"battery_j": -5}}, "energy.battery_j", "greater than 0"),
        ({"devices": {"count": 200}}, "devices.count", "do not fit"),
        ({"devices": {"cells": [[1, 1], [1, 1]]}}, "devices.cells[1]", "already holds"),
        ({"devices": {"cells": [[11, 0]]}}, "devices.cells[0]", "outside"),
        ({"devices": {"cells": [[1, 2, 3]]}}, "devices.cells[0]", "at most 2"),
        ({"uav": {"count": 2, "start_depots": [0, 4]}}, "uav.start_depots[1]", "out of range"),
        ({"uav": {"count": 2, "start_depots": [0]}}, "uav.start_depots", "one per UAV"),
        ({"devices": {"count": 2, "weights": [1, 2, 3]}}, "devices.weights", "one per device"),
        ({"devices": {"count": 2, "weights": 0}}, "devices.weights", "positive"),
        ({"depots": []}, "depots", "at least one"),
    ],
)
def test_bad_fields_are_named(data, field, words):
    with pytest.raises(InputError) as exc:
        parse_instance(data, source="x.yaml")
    assert exc.value.field == field
    assert words in str(exc.value)
    assert str(exc.value).startswith("x.yaml: ")
