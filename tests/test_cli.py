"""The CLI through the real command: exit codes, messages, JSON output, nothing half written."""

import json
import subprocess
import sys

import pytest

from tests.conftest import write_instance

CMD = [sys.executable, "-m", "aoibench"]


def run(*args, cwd=None):
    return subprocess.run([*CMD, *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          timeout=120)


@pytest.mark.slow  # one process test per file (below)
def test_validate_prints_a_summary(tmp_path):
    p = write_instance(tmp_path, {"uav": {"count": 2}}, "ok")
    r = run("validate", p)
    assert r.returncode == 0, r.stderr
    assert "ok: grid 11x11" in r.stdout and "U=2" in r.stdout and "R=978.64 m" in r.stdout


def test_solve_then_evaluate_json(tmp_path):
    p = write_instance(tmp_path, {"horizon": 20}, "ok")
    plan = tmp_path / "out" / "plan.json"
    r = run("solve", p, "--solver", "random-walk", "--seed", "3", "--plan", plan, "--json")
    assert r.returncode == 0, r.stderr
    solved = json.loads(r.stdout)
    assert solved["solver"] == "random-walk" and solved["seed"] == 3
    assert solved["status"] == "feasible" and solved["wall_s"] >= 0
    r = run("evaluate", p, plan, "--json")
    assert r.returncode == 0, r.stderr
    score = json.loads(r.stdout)
    expected = {"weighted_aoi", "mean_aoi", "final_energy", "mean_final_energy", "aoi_trace",
                "energy_trace", "overrides", "out_of_coverage", "clipped"}
    assert expected <= set(score)
    assert len(score["aoi_trace"]) == 20
    for key in expected:
        assert solved[key] == score[key]


@pytest.mark.slow  # the fast tier: `aoibench solvers` in tests/test_plugin_path.py
def test_solvers_lists_the_random_walks():
    r = run("solvers")
    assert r.returncode == 0
    assert "random-walk" in r.stdout and "random-walk-uniform" in r.stdout


BAD = {
    "unknown_key": ("colour: red\n", "colour", "unknown key"),
    "wrong_type": ("horizon: soon\n", "horizon", "integer"),
    "directions": ("directions: 7\n", "directions", "5"),
    "too_many_devices": ("grid: {size: 3}\ndevices: {count: 6}\n", "devices.count", "fit"),
    "duplicate_cells": ("devices: {cells: [[1, 2], [1, 2]]}\n", "devices.cells[1]", "already"),
    "start_depot": ("uav: {count: 1, start_depots: [9]}\n", "uav.start_depots[0]", "range"),
    "horizon": ("horizon: 0\n", "horizon", "greater than or equal to 1"),
    "battery": ("energy: {battery_j: 0}\n", "energy.battery_j", "greater than 0"),
    "empty": ("", "", "empty file"),
    "not_yaml": ("a: [1, 2\n", "", "not valid YAML"),
    "not_a_mapping": ("- 1\n- 2\n", "", "expected a mapping"),
    "yaml_bomb": (
        'a: &a ["x","x","x","x","x","x","x","x","x"]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]\n'
        "c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]\nd: [*c,*c,*c,*c,*c,*c,*c,*c,*c]\n",
        "",
        "aliases are not allowed",
    ),
}


# The fast tier: one process test per file (solve, then evaluate); bad input that exits 2
# naming the field or option: tests/test_train_cli.py, tests/test_paths.py (one case each).
@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_instance_exits_2_naming_file_and_field(tmp_path, case):
    text, field, words = BAD[case]
    p = tmp_path / f"{case}.yaml"
    p.write_text(text)
    plan = tmp_path / "plan.json"
    for args in (("validate", p), ("solve", p, "--solver", "random-walk", "--plan", plan)):
        r = run(*args)
        assert r.returncode == 2, (case, r.stdout, r.stderr)
        msg = " ".join(r.stderr.split())
        assert str(p) in msg.replace(" ", "") or p.name in msg
        assert field in msg and words in msg, msg
        assert "Traceback" not in r.stderr
    assert not plan.exists()


@pytest.mark.slow  # the fast tier: a bad instance (above)
def test_huge_file_is_refused_before_reading(tmp_path):
    p = tmp_path / "huge.yaml"
    with open(p, "wb") as fh:  # a sparse 100 MB file: costs no disk
        fh.truncate(100 * 1024 * 1024)
    r = run("validate", p)
    assert r.returncode == 2 and "limit" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow  # the fast tier's bad input: test_bad_instance_exits_2_... (one case)
def test_missing_file_and_unknown_solver(tmp_path):
    r = run("validate", tmp_path / "nope.yaml")
    assert r.returncode == 2 and "cannot read" in r.stderr
    p = write_instance(tmp_path, {}, "ok")
    r = run("solve", p, "--solver", "no-such-solver")
    assert r.returncode == 2 and "unknown solver" in r.stderr


@pytest.mark.slow  # the fast tier: a bad instance (above)
def test_bad_plan_exits_2(tmp_path):
    p = write_instance(tmp_path, {"horizon": 3}, "ok")
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"format": "aoibench-plan/1", "instance": "ok", "solver": "x",
                                "moves": [[0], [0]], "schedule": [[0], [0], [0]]}))
    r = run("evaluate", p, plan)
    assert r.returncode == 2 and "moves" in r.stderr and "exactly 3 rows" in r.stderr
    plan.write_text(json.dumps({"format": "aoibench-plan/1", "instance": "other", "solver": "x",
                                "moves": [[0]] * 3, "schedule": [[0]] * 3}))
    r = run("evaluate", p, plan)
    assert r.returncode == 2 and "instance" in r.stderr


@pytest.mark.slow
def test_usage_error_exits_2():
    r = run("evaluate")
    assert r.returncode == 2


ALL_SOLVERS = ["random-walk", "greedy-max-age", "tour", "dp", "milp", "cpsat", "lns", "dqn", "ppo",
               "dqn-demo", "ppo-general"]


# The fast tier: tests/test_dqn.py (a bad option exits 2 before training, in process).
@pytest.mark.slow
@pytest.mark.parametrize("solver", ALL_SOLVERS)
def test_unknown_solver_option_exits_2_before_any_cell(tmp_path, solver):
    inst = write_instance(tmp_path, {"horizon": 10, "devices": {"count": 2}})
    out = tmp_path / "out"
    proc = run("run", inst, "--solvers", f"random-walk,{solver}" if solver != "random-walk"
               else solver, "--option", f"{solver}.bogus=1", "--out", out)
    assert proc.returncode == 2, proc.stderr
    assert f"--option {solver}.bogus" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


@pytest.mark.slow  # the fast tier: an unknown option (above)
def test_ill_typed_solver_option_exits_2(tmp_path):
    inst = write_instance(tmp_path, {"horizon": 10, "devices": {"count": 2}})
    out = tmp_path / "out"
    proc = run("run", inst, "--solvers", "tour", "--option", "tour.search_s=abc", "--out", out)
    assert proc.returncode == 2 and "--option tour.search_s" in proc.stderr
    assert not out.exists()
