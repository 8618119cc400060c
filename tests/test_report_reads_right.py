"""Issue 24: a report that reads right, honest bounds, visible failures.

One run of a file solver declaring itself DRL (trained offline, by the documented meta keys),
a crashing file solver and a planner on two instances that are not the paper's: the report
speaks weighted AoI only, has no section for what the run does not hold, states the ranking
rule once, sums up the distance to the bound per solver and the offline training apart; the
rows store the set and the solver's family, so a report regenerated without `--solver-file`
keeps the DRL rows; old results (`family` = the set) are read renamed; a cut bound is flagged;
a crash's traceback is shown by `solve` and its cell listed by `run`."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest

from tests.conftest import write_instance

DRL = '''
from typing import ClassVar
from aoibench.problem import make_plan
from aoibench.solvers import Solver, SolveResult, make_solver

class Offline(Solver):
    name: ClassVar[str] = "file-offline-drl"
    summary: ClassVar[str] = "a policy trained offline (here: greedy's plan)"
    family: ClassVar[str] = "drl"

    def solve(self, inst, *, seed=0, time_limit_s=None):
        plan = make_solver("greedy-max-age").solve(inst, seed=seed).plan
        return SolveResult(make_plan(inst, self.name, plan.moves, plan.schedule),
                           meta={"offline_train_wall_s": 61.5, "offline_env_steps": 22529,
                                 "offline_distribution": "uav-mixed",
                                 "offline_hardware": "2 CPU cores"})
'''
CRASH = '''
from typing import ClassVar
from aoibench.solvers import Solver

class Crash(Solver):
    name: ClassVar[str] = "file-crash"
    summary: ClassVar[str] = "raises"
    family: ClassVar[str] = "classical"

    def solve(self, inst, *, seed=0, time_limit_s=None):
        return [][inst.n_devices]  # IndexError, deep in the solver
'''
FIXED = CRASH.replace("file-crash", "file-fixed").replace(
    "    def solve(", "    def applicable(self, inst):\n"
    "        return None if inst.n == 9 else f'trained for 9x9 grids, not {inst.n}x{inst.n}'\n\n"
    "    def solve(")
INSTANCES = {"set-a-7x7": {"grid": {"size": 7}, "horizon": 20, "devices": {"count": 3}},
             "set-a-8x8": {"grid": {"size": 8}, "horizon": 20, "directions": 5,
                           "devices": {"count": 4, "seed": 3}}}
ENV = {**os.environ, "AOIBENCH_BOUND": "1,20"}


def aoibench(*args: object, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "aoibench", *map(str, args)],
                          capture_output=True, text=True, env=env or ENV, timeout=300)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("reads-right")
    sets = tmp / "my-set"
    sets.mkdir()
    files = [write_instance(sets, d, n) for n, d in INSTANCES.items()]
    (tmp / "drl.py").write_text(DRL)
    (tmp / "crash.py").write_text(CRASH)
    out = tmp / "out"
    proc = aoibench("run", *files, "--solvers", "greedy-max-age", "--solver-file",
                    tmp / "drl.py", "--solver-file", tmp / "crash.py", "--time-limit", "5",
                    "--out", out)
    assert proc.returncode == 0, proc.stderr
    return tmp, out, proc


def test_the_report_reads_right(run):
    from aoibench.report.data import RANKING_RULE

    tmp, out, proc = run
    t = pd.read_csv(out / "results.csv")
    # the instance folder is the set; the solver's family is stored with each row
    assert set(t["set"]) == {"my-set"}
    assert dict(zip(t["solver"], t["family"], strict=True)) == {
        "greedy-max-age": "classical", "file-offline-drl": "drl", "file-crash": "classical"}
    assert t["bound_method"].notna().sum() == 4 and "bound_cut" in t

    md = (out / "report" / "report.md").read_text()
    # nothing about what the run does not hold
    assert "NOT RUN" not in md and "Verdict" not in md
    assert re.search(r"Fig\. ?\d+: not drawn", md) is None and "not drawn —" not in md
    assert "The paper's figures" not in md
    assert md.count(RANKING_RULE) == 1  # each paragraph once
    # one metric: weighted AoI in every table
    assert "mean_aoi (± std)" not in md and "weighted AoI (± std)" in md
    assert "family my-set" not in md
    # DRL against classical, and the distance to the bound per solver under it
    assert "DRL: file-offline-drl; classical: greedy-max-age" in md
    head = md.index("## DRL against classical")
    dist = md.index("**Distance to the lower bound**")
    assert head < dist < md.index("## Results")
    rows = [ln for ln in md[dist:].splitlines() if ln.startswith("| file-offline-drl")]
    assert rows and "| drl " in rows[0]
    # offline training stated apart from the cell's budget
    assert ("no training on the instance: trained offline 61.5 s over uav-mixed (22,529 "
            "transitions, on 2 CPU cores);") in md
    assert "s per instance at inference (median)" in md
    assert "trained on each instance" not in md

    # the failed cells, listed at the end of the run with their traceback's file
    assert "2 failed cell(s):" in proc.stderr
    tail = proc.stderr[proc.stderr.index("2 failed cell(s):"):]
    cells = [ln for ln in tail.splitlines() if ln.strip().startswith("error ")]
    assert len(cells) == 2 and all("file-crash" in ln and "traceback in" in ln for ln in cells)
    path = Path(cells[0].split("traceback in ")[1].split(" (field")[0])
    assert "IndexError" in json.loads(path.read_text())["traceback"]
    # a log is not a terminal: one plain line per cell, no bar
    assert "[6/6]" in proc.stderr and "━" not in proc.stderr

    # regenerated in a fresh process without --solver-file: the DRL rows are kept
    again = aoibench("report", out, "--out", tmp / "again")
    assert again.returncode == 0, again.stderr
    assert "DRL: file-offline-drl" in (tmp / "again" / "report.md").read_text()
    assert "warning" not in again.stderr


def test_old_results_are_renamed_and_an_unknown_solver_is_warned_about(run, capsys):
    from aoibench.report.build import build_blocks
    from aoibench.report.data import load_results
    from aoibench.report.render import render_markdown

    _, out, _ = run
    t = pd.read_parquet(out / "results.parquet")
    # the table as it was before: `family` held the set, the solver's family was not stored
    old = t.drop(columns=["family"]).rename(columns={"set": "family"})
    old.to_parquet(out / "results.parquet", index=False)
    try:
        res = load_results(out)
        err = capsys.readouterr().err
        assert set(res.table["set"]) == {"my-set"}
        assert res.family("greedy-max-age") == "classical"
        # the file solver cannot be loaded here and its family is not stored: said so
        assert res.family("file-offline-drl") == "unknown"
        assert "'file-offline-drl'" in err and "cannot be loaded" in err

        # a bound cut before its budget, as a row says it: flagged in the report
        note = "cut: the fleet bound stopped at its 1 s clock after 1 of 20 subgradient steps"
        tab = res.table.assign(bound_note=[note if i == "set-a-7x7" else ""
                                           for i in res.table["instance"]])
        res = replace(load_results(out), table=tab)
    finally:
        t.to_parquet(out / "results.parquet", index=False)
    from aoibench.report.data import _cut_bounds

    res = replace(res, bound_cut=_cut_bounds(out, tab, res.instances))
    md = render_markdown(build_blocks(res), "figures")
    assert "**Bounds cut before their budget** (1): set-a-7x7: " + note in md
    assert "(cut)" in md


def test_a_cut_bound_is_flagged_in_the_row():
    from aoibench.harness.cell import check_row
    from aoibench.harness.lowerbound import BoundBook, BoundBudget, StoredBound
    from aoibench.harness.row import CellRow
    from aoibench.problem import load_instance
    from aoibench.solvers import make_solver
    from tests.conftest import ROOT

    inst = load_instance(ROOT / "instances" / "tiny" / "tiny-3x3-u1-d2-5dir.yaml")
    plan = make_solver("greedy-max-age").solve(inst).plan
    from aoibench.problem import evaluate

    w = evaluate(inst, plan).weighted_aoi
    book = BoundBook(None, BoundBudget(20.0, 3000))
    # one subgradient step before the clock stopped it: relaxation R is what is left
    book.put(StoredBound(inst.hash, book.budget, 0.5 * w, "relaxation-R", 0.5 * w, 0.4 * w,
                         1, True, 20.0))
    row = CellRow(status="feasible", plan=plan.to_json(), scores={"weighted_aoi": w})
    checked = check_row(inst, row, book)
    assert checked.bound_cut is True and checked.bound_method == "relaxation-R"
    assert "after 1 of 3000 subgradient steps" in checked.bound_note
    assert "relaxation-R" in checked.bound_note
    book.put(StoredBound(inst.hash, book.budget, 0.6 * w, "fleet-lagrangian", 0.5 * w, 0.6 * w,
                         3000, False, 2.0))
    fine = check_row(inst, row, book)
    assert fine.bound_cut is False and fine.bound_note == ""


def test_solve_shows_the_traceback_and_its_bound(run):
    tmp, _, _ = run
    inst = tmp / "my-set" / "set-a-7x7.yaml"
    crash = aoibench("solve", inst, "--solver-file", tmp / "crash.py", "--time-limit", "5")
    assert crash.returncode == 1
    assert "Traceback (most recent call last)" in crash.stderr
    assert "return [][inst.n_devices]" in crash.stderr and "IndexError" in crash.stderr
    ok = aoibench("solve", inst, "--solver", "greedy-max-age")
    assert ok.returncode == 0, ok.stderr
    assert "lower bound: weighted_aoi >= " in ok.stdout and "certified gap " in ok.stdout


@pytest.mark.slow
def test_solve_json_carries_the_traceback(run):
    tmp, _, _ = run
    proc = aoibench("solve", tmp / "my-set" / "set-a-7x7.yaml", "--solver-file",
                    tmp / "crash.py", "--json")
    assert proc.returncode == 1
    assert "IndexError" in json.loads(proc.stdout)["traceback"]


def test_check_without_instances_names_the_builtin_ones(tmp_path):
    (tmp_path / "fixed.py").write_text(FIXED)
    proc = aoibench("check", "--solver-file", tmp_path / "fixed.py", "--time-limit", "2")
    assert proc.returncode == 1
    text = proc.stdout + proc.stderr
    assert "applied to none of the built-in instances" in text
    for name in ("check-3x3-u1-d2-5dir", "check-5x5-u1-d3-9dir", "check-6x6-u2-d4-5dir"):
        assert f"{name}: trained for 9x9 grids" in text
    assert "aoibench check SOLVER FILE.yaml" in text


@pytest.mark.slow
def test_an_unknown_solver_names_the_flag_typed(run):
    tmp, _, _ = run
    proc = aoibench("run", tmp / "my-set" / "set-a-7x7.yaml", "--solvers", "nope",
                    "--out", tmp / "x")
    assert proc.returncode == 2
    assert "--solvers: unknown solver 'nope'" in proc.stderr and "--solver:" not in proc.stderr
