"""Plan files of docs/problem.md §6: read, validate, write; never repaired."""

import json

import pytest

from aoibench.problem import InputError, make_plan, read_plan, validate_plan, write_plan


def _plan_json(inst, moves=None, schedule=None, **over):
    t, u = inst.horizon, inst.n_uav
    data = {
        "format": "aoibench-plan/1",
        "instance": inst.name,
        "solver": "hand",
        "moves": moves if moves is not None else [[0] * u for _ in range(t)],
        "schedule": schedule if schedule is not None else [[0] * u for _ in range(t)],
    }
    data.update(over)
    return data


def test_round_trip(make_instance, tmp_path):
    inst = make_instance(horizon=4, uav={"count": 2})
    plan = make_plan(inst, "hand", [[1, 2]] * 4, [[1, 0]] * 4)
    write_plan(tmp_path / "p.json", plan)
    again = read_plan(tmp_path / "p.json", inst)
    assert again.moves.tolist() == plan.moves.tolist()
    assert json.loads((tmp_path / "p.json").read_text())["format"] == "aoibench-plan/1"


@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        ({"moves": [[0]] * 3}, "moves", "exactly 4 rows"),
        ({"moves": [[0], [0], [0], [0, 1]]}, "moves[3]", "1 integers"),
        ({"moves": [[0], [0], [5], [0]]}, "moves[2][0]", "5-direction"),
        ({"schedule": [[0], [0], [0], [9]]}, "schedule[3][0]", "0..5"),
        ({"schedule": [[0], [0], [0], [-1]]}, "schedule[3][0]", "outside"),
        ({"moves": [[0], [0], [0.5], [0]]}, "moves[2][0]", "integer"),
        ({"instance": "other"}, "instance", "not 'inst'"),
        ({"format": "v2"}, "format", "aoibench-plan/1"),
        ({"extra": 1}, "extra", "unknown key"),
    ],
)
def test_bad_plans_are_rejected(make_instance, change, field, words):
    inst = make_instance(horizon=4, directions=5)
    with pytest.raises(InputError) as exc:
        validate_plan(inst, _plan_json(inst, **change))
    assert exc.value.field == field
    assert words in str(exc.value)


def test_not_json(make_instance, tmp_path):
    inst = make_instance()
    p = tmp_path / "p.json"
    p.write_text("{nope")
    with pytest.raises(InputError, match="not valid JSON"):
        read_plan(p, inst)
