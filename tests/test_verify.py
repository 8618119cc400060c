"""Trust nothing stored, through the real `aoibench run`, `report` and `verify`: a tampered
cell or a feasible cell without a plan is stale (rerun, never tabled, left out of reports),
`verify` exits 0 / 1 / 2, and editing a solver's source gives its cells new keys."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from tests.conftest import ROOT, write_instance

PLUGIN = '''
from typing import ClassVar
from aoibench.solvers.random_walk import RandomWalk


class Edited(RandomWalk):
    name: ClassVar[str] = "test-edited"
    summary: ClassVar[str] = "a random walk whose source the test edits"
'''


def aoibench(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT), e.get("PYTHONPATH", "")])
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "aoibench", *map(str, args)],
                          capture_output=True, text=True, env=e, timeout=300)


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory) -> Path:
    """One finished run of two cheap solvers on one small instance (copied for each test)."""
    tmp = tmp_path_factory.mktemp("verify")
    inst = write_instance(tmp, {"grid": {"size": 5}, "horizon": 12,
                                "devices": {"count": 3, "seed": 1}}, "small")
    proc = aoibench("run", inst, "--solvers", "random-walk,greedy-max-age", "--time-limit", "5",
                    "--out", tmp / "out", "--no-report")
    assert proc.returncode == 0, proc.stderr
    return tmp


@pytest.fixture
def done(clean_run: Path, tmp_path: Path) -> tuple[Path, list[str]]:
    out = tmp_path / "out"
    shutil.copytree(clean_run / "out", out)
    args = [str(clean_run / "small.yaml"), "--solvers", "random-walk,greedy-max-age",
            "--time-limit", "5", "--out", str(out), "--no-report"]
    return out, args


def _cell(out: Path, solver: str) -> Path:
    for p in (out / "cells").glob("*.json"):
        if json.loads(p.read_text())["solver"] == solver:
            return p
    raise AssertionError(f"no cell of {solver}")


def _edit(p: Path, **changes) -> None:
    d = json.loads(p.read_text())
    for k, v in changes.items():
        if v is None:
            d.pop(k, None)
        else:
            d[k] = v
    p.write_text(json.dumps(d))


@pytest.mark.slow  # exit 0 and 1 are in the fast tier (test_a_feasible_cell_without_a_plan_...)
def test_verify_is_0_on_a_clean_run_and_2_on_a_folder_that_is_not_one(done, tmp_path):
    out, _ = done
    proc = aoibench("verify", out)
    assert proc.returncode == 0, proc.stderr
    assert "2 cells checked, 0 mismatch" in proc.stdout
    for folder in (tmp_path, tmp_path / "missing"):
        proc = aoibench("verify", folder)
        assert proc.returncode == 2 and "RESULTS_DIR" in proc.stderr
        assert "Traceback" not in proc.stderr


@pytest.mark.slow  # the fast tier: the report's reading in process (next test), reruns below
def test_a_tampered_cell_is_rerun_and_never_reaches_the_table(done):
    out, args = done
    cell = _cell(out, "greedy-max-age")
    honest = json.loads(cell.read_text())["weighted_aoi"]
    _edit(cell, weighted_aoi=-5)
    proc = aoibench("verify", out)
    assert proc.returncode == 1
    assert cell.name in proc.stderr and "-5" in proc.stderr
    # The report leaves it out, loudly.
    rep = aoibench("report", out, "--out", out / "rep")
    assert rep.returncode == 0, rep.stderr
    assert "left out of the report" in rep.stderr and "weighted_aoi" in rep.stderr
    md = (out / "rep" / "report.md").read_text().replace(str(out), "OUT")  # tmp names hold -5x
    assert "-5" not in md

    proc = aoibench("run", *args)
    assert proc.returncode == 0, proc.stderr
    assert "1 cells run, 1 stale run again, 1 cached" in proc.stdout
    df = pd.read_csv(out / "results.csv")
    assert (df["weighted_aoi"] > 0).all() and -5 not in df["weighted_aoi"].tolist()
    assert json.loads(cell.read_text())["weighted_aoi"] == honest
    assert aoibench("verify", out).returncode == 0


def test_a_tampered_cell_never_reaches_what_a_report_reads(done, capsys):
    """In process, what `aoibench report` loads (the slow test above goes through the commands
    and the rerun): the tampered row is left out, named on stderr; the honest one stays."""
    from aoibench.report.data import load_results

    out, _ = done
    _edit(_cell(out, "greedy-max-age"), weighted_aoi=-5)
    table = load_results(out).table
    assert list(table["solver"]) == ["random-walk"] and table.attrs["stale"] == 1
    err = capsys.readouterr().err
    assert "greedy-max-age" in err and "left out of the report" in err and "-5" in err


@pytest.mark.slow  # one process test per file: the module's run
def test_a_stale_cell_is_run_again(done):
    """The fast tier's rerun (one `aoibench run`; the slow test below: verify and a dry run
    before it, verify after)."""
    out, args = done
    cell = _cell(out, "random-walk")
    _edit(cell, plan=None)
    proc = aoibench("run", *args)
    assert proc.returncode == 0, proc.stderr
    assert "1 cells run, 1 stale run again, 1 cached" in proc.stdout
    assert "plan" in json.loads(cell.read_text())


@pytest.mark.slow  # the fast tier: the rerun alone (above)
def test_a_feasible_cell_without_a_plan_is_stale(done):
    out, args = done
    cell = _cell(out, "random-walk")
    _edit(cell, plan=None)
    proc = aoibench("verify", out)
    assert proc.returncode == 1 and "without a plan" in proc.stderr
    dry = aoibench("run", *args, "--dry-run")
    assert "1 to run, 1 cached, 2 cells in all (1 of those to run are stale)" in dry.stdout
    proc = aoibench("run", *args)
    assert "1 stale run again" in proc.stdout
    assert "plan" in json.loads(cell.read_text())
    assert aoibench("verify", out).returncode == 0


@pytest.mark.slow  # in process: test_every_kind_of_tampering_...
def test_a_failed_cell_with_a_score_is_stale(done):
    out, _ = done
    _edit(_cell(out, "random-walk"), status="error", plan=None)
    proc = aoibench("verify", out)
    assert proc.returncode == 1 and "without a plan but with weighted_aoi" in proc.stderr


@pytest.mark.slow  # the fast tier: a DRL module's edit (tests/test_fingerprint.py)
def test_editing_a_solver_module_changes_its_key(tmp_path):
    mod = tmp_path / "plugin_dir" / "edited_solver.py"
    mod.parent.mkdir()
    mod.write_text(PLUGIN)
    env = {"AOIBENCH_EXTRA_SOLVERS": "test-edited=edited_solver:Edited",
           "PYTHONPATH": os.pathsep.join([str(mod.parent), str(ROOT)])}
    inst = write_instance(tmp_path, {"grid": {"size": 4}, "horizon": 8,
                                     "devices": {"count": 2}}, "tiny")
    args = [inst, "--solvers", "test-edited", "--time-limit", "5", "--out", tmp_path / "out",
            "--no-report"]
    assert aoibench("run", *args, env=env).returncode == 0
    assert "0 to run, 1 cached" in aoibench("run", *args, "--dry-run", env=env).stdout
    mod.write_text(PLUGIN + "\n# edited: the same behaviour, another source\n")
    assert "1 to run, 0 cached" in aoibench("run", *args, "--dry-run", env=env).stdout


def test_every_kind_of_tampering_is_caught_in_process(tmp_path):
    from aoibench.harness.cell import solve_cell
    from aoibench.harness.store import cell_problem
    from aoibench.problem import load_instance

    inst = load_instance(write_instance(tmp_path, {"grid": {"size": 4}, "horizon": 8,
                                                   "devices": {"count": 2}}, "t"))
    row = solve_cell(inst, "greedy-max-age", time_limit_s=5.0)
    row["key"] = "k"
    assert cell_problem(row, inst, "k") is None
    moves = [list(m) for m in row["plan"]["moves"]]
    moves[0][0] = 99  # not a move of this instance
    cases = {
        "weighted_aoi": {"weighted_aoi": row["weighted_aoi"] + 1e-6},
        "peak_aoi": {"peak_aoi": row["peak_aoi"] + 1},
        "anytime": {"anytime": [[0.0, row["weighted_aoi"] - 1]]},
        "unknown status": {"status": "great"},
        "does not validate": {"plan": {**row["plan"], "moves": moves}},
        "file name": {"key": "other"},
    }
    for needle, change in cases.items():
        why = cell_problem({**row, **change}, inst, "k")
        assert why is not None and needle in why, (needle, why)
    assert "not stored" in cell_problem(row, None, "k")
    assert cell_problem({"status": "n/a", "key": "k"}, None, "k") is None


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


@pytest.mark.slow  # the fast tier: tests/test_bounds.py (a stored bound recomputes, in process)
def test_the_run_stores_one_bound_and_verify_recomputes_it(done):
    out, _ = done
    (bound,) = (out / "bounds").glob("*.json")
    stored = json.loads(bound.read_text())
    from aoibench.harness.lowerbound import RUN_BOUND  # the suite's (conftest: AOIBENCH_BOUND)

    assert stored["budget"] == RUN_BOUND.to_json()
    assert stored["instance_hash"] in bound.name and RUN_BOUND.tag in bound.name
    for c in (out / "cells").glob("*.json"):
        cell = json.loads(c.read_text())
        assert cell["best_bound"] == stored["weighted_aoi"]
        assert cell["bound_budget"] == stored["budget"]
    # report and verify write nothing outside the report folder
    before = _snapshot(out)
    assert aoibench("verify", out).returncode == 0
    assert aoibench("report", out, "--out", out / "rep").returncode == 0
    after = {k: v for k, v in _snapshot(out).items() if not k.startswith("rep/")}
    assert after == before
    md = (out / "rep" / "report.md").read_text()
    assert RUN_BOUND.describe() in md
    # a stored bound that is not what its steps give is caught
    bound.write_text(json.dumps({**stored, "weighted_aoi": stored["weighted_aoi"] * 0.9}))
    proc = aoibench("verify", out)
    assert proc.returncode == 1 and "recomputed with its" in proc.stderr
    assert "is not its instance's stored bound" in proc.stderr


@pytest.mark.slow  # the fast tier: in process (above)
def test_a_tampered_anytime_point_is_caught_by_verify(done):
    out, _ = done
    cell = _cell(out, "greedy-max-age")
    d = json.loads(cell.read_text())
    d["anytime"] = [[0.0, d["weighted_aoi"] * 0.5], *d["anytime"]]
    d["anytime_plan"] = [0, *d["anytime_plan"]]
    cell.write_text(json.dumps(d))
    proc = aoibench("verify", out)
    assert proc.returncode == 1 and "anytime point 0" in proc.stderr
