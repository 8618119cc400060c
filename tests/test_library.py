"""The reference library (`aoibench.library`): sets with best-known plans and certified bounds,
checked on every load, improved only by better re-simulated plans and higher valid bounds,
exported, run, and measured against by the leaderboard."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from aoibench.library import LibraryError, load_set, save_set, set_names
from aoibench.library.improve import EXACT, merge_cells, new_set
from aoibench.library.store import Bound, dumps_set
from aoibench.library.tables import leaderboard
from aoibench.problem import evaluate, load_instance, make_plan
from aoibench.solvers.registry import make_solver
from tests.conftest import ROOT, slow_except

TINY = sorted((ROOT / "instances" / "tiny").glob("*.yaml"))[:3]
CMD = [sys.executable, "-m", "aoibench"]


def cli(*args, env=None, cwd=None) -> subprocess.CompletedProcess:
    import os

    return subprocess.run([*CMD, *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          env={**os.environ, **(env or {})}, timeout=300)


def cell_of(inst, solver: str, budget: float = 5.0, seed: int = 0) -> tuple[dict, float]:
    """A cell as `aoibench run` stores it (the fields a merge reads), solved in-process."""
    res = make_solver(solver).solve(inst, seed=seed, time_limit_s=budget)
    plan = res.plan
    score = evaluate(inst, plan).weighted_aoi
    return ({"instance_hash": inst.hash, "solver": solver, "time_limit_s": budget,
             "seed": seed, "status": res.status, "config": {}, "key": f"k-{solver}",
             "version": "test", "meta": dict(res.meta),
             "plan": {"moves": plan.moves.tolist(), "schedule": plan.schedule.tolist()}},
            score)


@pytest.fixture
def libdir(tmp_path: Path) -> Path:
    d = tmp_path / "lib"
    d.mkdir()
    save_set(new_set("mini", "three tiny instances", [load_instance(f) for f in TINY]), d)
    return d


def test_round_trip_keeps_plans_and_rechecks_them(libdir):
    s = load_set("mini", libdir)
    cells = [cell_of(e.instance, name) for e in s.entries for name in ("random-walk", "dp")]
    improved, changes = merge_cells(s, cells, {})
    assert changes and save_set(improved, libdir)
    back = load_set("mini", libdir)
    for e, cellsc in zip(back.entries, [cells[i:i + 2] for i in range(0, len(cells), 2)],
                         strict=True):
        best = min(sc for _, sc in cellsc)
        assert e.best.weighted_aoi == pytest.approx(best, rel=1e-12)
        plan = make_plan(e.instance, e.best.solver, e.best.moves, e.best.schedule)
        assert evaluate(e.instance, plan).weighted_aoi == e.best.weighted_aoi
        assert e.proven_optimal and e.bound.method == "dp optimal"  # dp proves tiny instances
        assert e.best.solver == "dp" and e.best.budget_s == 5.0 and e.best.key == "k-dp"
    assert dumps_set(back) == (libdir / "mini.json").read_text()


def _tamper(libdir: Path, edit) -> None:
    p = libdir / "mini.json"
    data = json.loads(p.read_text())
    edit(data["entries"][1])
    p.write_text(json.dumps(data))


@pytest.mark.parametrize("what", slow_except(["score", "plan", "bound", "hash"], "bound"))
def test_a_tampered_set_is_refused_naming_set_instance_and_numbers(libdir, what):
    s = load_set("mini", libdir)
    save_set(merge_cells(s, [cell_of(e.instance, "dp") for e in s.entries], {})[0], libdir)
    name = s.entries[1].name

    def edit(entry):
        if what == "score":
            entry["best"]["weighted_aoi"] *= 0.9
        elif what == "plan":  # another valid plan under the same score
            other = cell_of(s.entries[1].instance, "random-walk")[0]["plan"]
            from aoibench.library.store import encode_plan

            entry["best"]["plan"] = encode_plan(np.array(other["moves"]),
                                                np.array(other["schedule"]))
        elif what == "bound":
            entry["bound"]["weighted_aoi"] = entry["best"]["weighted_aoi"] * 1.2
        else:
            entry["document"]["horizon"] += 1
    _tamper(libdir, edit)
    with pytest.raises(LibraryError) as err:
        load_set("mini", libdir)
    text = str(err.value)
    assert name in text or what == "hash"
    if what in ("score", "bound"):
        assert "'mini'" in text and text.count(".") >= 2  # both numbers are named
    r = cli("library", "--library-dir", libdir)
    assert r.returncode == 2, r.stderr
    assert "mini" in r.stderr


def test_improve_never_worsens_a_plan_or_a_bound(libdir):
    s = load_set("mini", libdir)
    good = merge_cells(s, [cell_of(e.instance, "greedy-max-age") for e in s.entries],
                       {e.hash: Bound(0.5 * 1.0, "fleet-lagrangian", 20.0) for e in s.entries})
    save_set(good[0], libdir)
    before = (libdir / "mini.json").read_bytes()
    s = load_set("mini", libdir)
    worse = [cell_of(e.instance, "random-walk", seed=k) for e in s.entries for k in range(2)]
    lower = {e.hash: Bound(0.1, "relaxation-R", 20.0) for e in s.entries}
    after, changes = merge_cells(s, [c for c in worse
                                     if c[1] >= s.by_hash()[c[0]["instance_hash"]]
                                     .best.weighted_aoi], lower)
    assert changes == []
    assert not save_set(after, libdir)  # nothing better: no byte written
    assert (libdir / "mini.json").read_bytes() == before
    for e, f in zip(after.entries, s.entries, strict=True):
        assert e.best.weighted_aoi == f.best.weighted_aoi and e.bound == f.bound


def test_a_bound_above_a_known_plan_is_refused(libdir):
    s = load_set("mini", libdir)
    s, _ = merge_cells(s, [cell_of(e.instance, "greedy-max-age") for e in s.entries], {})
    e = s.entries[0]
    with pytest.raises(LibraryError, match="above the plan"):
        merge_cells(s, [], {e.hash: Bound(e.best.weighted_aoi * 1.5, "fleet-lagrangian", 1.0)})


def test_only_an_exact_solver_proves_optimality(libdir):
    s = load_set("mini", libdir)
    cell, score = cell_of(s.entries[0].instance, "greedy-max-age")
    cell["status"] = "optimal"  # a heuristic saying so proves nothing
    out, _ = merge_cells(s, [(cell, score)], {})
    assert not out.entries[0].proven_optimal and out.entries[0].bound is None
    assert "greedy-max-age" not in EXACT


def test_shipped_sets_load_and_check():
    names = set_names()
    assert {"tiny", "paper", "hard", "uav-mixed-test", "uav-ood", "scaling"} <= set(names)
    # every shipped set checks out against today's simulator (a change of the scores fails
    # here until the sets are rebuilt: benchmarks/library.py)
    sets = {n: load_set(n) for n in names}
    tiny = sets["tiny"]
    assert len(tiny.entries) == len(list((ROOT / "instances" / "tiny").glob("*.yaml")))
    assert all(e.proven_optimal for e in tiny.entries)
    assert len(sets["uav-mixed-test"].entries) == 200 and len(sets["uav-ood"].entries) == 40


def test_cli_unknown_set_lists_the_sets(libdir):
    r = cli("library", "export", "nope", "--out", libdir / "x", "--library-dir", libdir)
    assert r.returncode == 2 and "mini" in r.stderr and "nope" in r.stderr


def test_export_run_and_leaderboard_through_the_cli(libdir, tmp_path, monkeypatch):
    env = {"AOIBENCH_LIBRARY": str(libdir)}
    s = load_set("mini", libdir)
    save_set(merge_cells(s, [cell_of(e.instance, "dp") for e in s.entries], {})[0], libdir)
    out = tmp_path / "exp"
    assert cli("library", "export", "mini", "--out", out, env=env).returncode == 0
    csv = pd.read_csv(out / "library.csv")
    assert list(csv.columns) == ["instance", "file", "plan", "best_known", "bound",
                                 "bound_method", "proven_optimal", "solver", "budget_s"]
    row = csv.iloc[0]
    r = cli("evaluate", out / row["file"], out / row["plan"], "--json")
    assert json.loads(r.stdout)["weighted_aoi"] == pytest.approx(row["best_known"], rel=1e-12)
    res = tmp_path / "res"
    r = cli("run", "--library", "mini", "--solvers", "greedy-max-age,random-walk",
            "--time-limit", "2", "--bound", "off", "--out", res, "--no-report", env=env)
    assert r.returncode == 0, r.stderr
    table = pd.read_parquet(res / "results.parquet")
    assert set(table["library_set"]) == {"mini"}
    w, b = table["weighted_aoi"], table["best_known"]
    assert np.allclose(table["gap_best_pct"], 100 * (w / b - 1))
    assert (table["gap_best_pct"] >= -1e-9).all()  # nothing beats a proven optimum
    r = cli("leaderboard", res, "--library", "mini", "--json", env=env)
    assert r.returncode == 0, r.stderr
    lb = pd.DataFrame(json.loads(r.stdout))
    assert lb.iloc[0]["solver"] == "greedy-max-age" and lb.iloc[0]["wins"] == len(TINY)
    # the leaderboard's ranking is the report's: the same mean ranks as `budget_ranking`
    from aoibench.report.anytime import budget_ranking
    from aoibench.report.data import load_results

    rep = budget_ranking(load_results(res)).set_index("solver")["mean_rank"]
    for _, x in lb.iterrows():
        assert x["mean_rank"] == pytest.approx(rep[x["solver"]])
    # the report's gap table: the same gaps, re-derived from the library, not the table
    from aoibench.report.build import library_gap_blocks
    from aoibench.report.render import TableBlock

    monkeypatch.setenv("AOIBENCH_LIBRARY", str(libdir))
    blocks = library_gap_blocks(load_results(res))
    assert "`mini`" in blocks[0].text
    shown = blocks[1].df.set_index("solver")["mean gap to best-known"]
    want = table.groupby("solver")["gap_best_pct"].mean()
    assert isinstance(blocks[1], TableBlock)
    for solver, text in shown.items():
        assert text == f"{want[solver]:.2f}%"


def test_leaderboard_refuses_results_off_the_set(libdir, tmp_path):
    table = pd.DataFrame({"instance_hash": ["nothere"], "weighted_aoi": [1.0]})
    with pytest.raises(LibraryError):
        leaderboard(table, load_set("mini", libdir))


def test_library_bound_keeps_the_higher_valid_bound(libdir):
    from aoibench.harness.lowerbound import BoundBudget, compute_bound
    from aoibench.library.improve import compute_set_bounds

    s = load_set("mini", libdir)
    s, _ = merge_cells(s, [cell_of(e.instance, "greedy-max-age") for e in s.entries], {})
    got = compute_set_bounds(s, 1.0, 50, jobs=1, subset=2, method="fleet")
    assert len(got) == 2
    for e in s.entries[:2]:
        b = got[e.hash]
        # the same value as the harness's own bound with that many steps, below the plan
        assert b.weighted_aoi == pytest.approx(
            compute_bound(e.instance, BoundBudget(60.0, b.detail["fleet_steps"] or 1))
            .weighted_aoi, rel=1e-9) or b.detail["fleet_cut"]
        assert b.weighted_aoi <= e.best.weighted_aoi
    s2, changes = merge_cells(s, [], got)
    assert {c.instance for c in changes if c.what == "bound"} == {e.name for e in s.entries[:2]}
    lower = {h: Bound(0.5 * b.weighted_aoi, "relaxation-R", 99.0) for h, b in got.items()}
    s3, changes = merge_cells(s2, [], lower)  # a lower bound never replaces a higher one
    assert changes == [] and [e.bound for e in s3.entries] == [e.bound for e in s2.entries]


def test_library_bound_with_the_pair_method_keeps_the_best_of_both(libdir):
    from aoibench.library.improve import compute_set_bounds
    from aoibench.problem.pairbound import pair_bound

    s = load_set("mini", libdir)  # three one-UAV tiny instances
    pair = compute_set_bounds(s, 2.0, 50, jobs=1, method="pair")
    fleet = compute_set_bounds(s, 2.0, 50, jobs=1, method="fleet")
    both = compute_set_bounds(s, 2.0, 50, jobs=1)
    for e in s.entries:
        assert pair[e.hash].method == "pair-dp"
        assert pair[e.hash].weighted_aoi == pytest.approx(
            pair_bound(e.instance, 2.0).weighted_aoi, rel=1e-12)
        assert both[e.hash].weighted_aoi == pytest.approx(
            max(pair[e.hash].weighted_aoi, fleet[e.hash].weighted_aoi), rel=1e-9)
    r = cli("library", "bound", "mini", "--method", "nope", "--library-dir", libdir)
    assert r.returncode == 2 and "--method" in r.stderr


def test_library_bound_with_the_window_method_records_it_and_stays_below_the_plans(libdir):
    from aoibench.library.improve import WINDOW_VERSION, compute_set_bounds

    s = load_set("mini", libdir)
    s, _ = merge_cells(s, [cell_of(e.instance, "greedy-max-age") for e in s.entries], {})
    got = compute_set_bounds(s, 1.0, 50, jobs=1, method="window")
    assert set(got) == {e.hash for e in s.entries}
    for e in s.entries:
        b = got[e.hash]
        assert b.method == "fleet-window" and b.version == WINDOW_VERSION
        assert "window cuts" in b.detail["window"] and b.budget_s == 1.0
        assert 0 < b.weighted_aoi <= e.best.weighted_aoi
    s2, _ = merge_cells(s, [], got)  # checked on save: a bound above its plan is refused
    assert all(e.bound.weighted_aoi >= got[e.hash].weighted_aoi for e in s2.entries)
    # --min-gap: only where best-known / bound is above the ratio
    gaps = {e.hash: e.best.weighted_aoi / e.bound.weighted_aoi for e in s2.entries}
    cut = sorted(gaps.values())[len(gaps) // 2]
    some = compute_set_bounds(s2, 0.5, 50, jobs=1, method="window", min_gap=cut)
    assert set(some) == {h for h, g in gaps.items() if g > cut}
    assert 0 < len(some) < len(gaps)  # the ratio selects: not all, not none
    r = cli("library", "bound", "mini", "--min-gap", "0.5", "--library-dir", libdir)
    assert r.returncode == 2 and "--min-gap" in r.stderr


@pytest.mark.slow  # a real local Ray
def test_improve_runs_on_ray_and_resumes(libdir, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "run"
    args = ("library", "improve", "mini", "--solvers", "greedy-max-age", "--time-limit", "2",
            "--bound", "off", "--out", out, "--library-dir", libdir)
    r = cli(*args, "--executor", "ray", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    s = load_set("mini", libdir)
    assert all(e.best is not None and e.best.solver == "greedy-max-age" for e in s.entries)
    before = (libdir / "mini.json").read_bytes()
    r = cli(*args)  # again, locally: every cell is cached, nothing better, no byte written
    assert r.returncode == 0 and "unchanged" in r.stdout, r.stderr
    assert (libdir / "mini.json").read_bytes() == before


def test_improve_skip_runs_only_the_rest_and_refuses_a_bad_count(libdir, tmp_path):
    args = ("library", "improve", "mini", "--solvers", "greedy-max-age", "--time-limit", "1",
            "--bound", "off", "--jobs", "1", "--library-dir", libdir)
    r = cli(*args, "--skip", "2", "--out", tmp_path / "run")
    assert r.returncode == 0, r.stderr
    s = load_set("mini", libdir)
    assert [e.best is not None for e in s.entries] == [False, False, True]
    before = (libdir / "mini.json").read_bytes()
    r = cli(*args, "--skip", "3", "--out", tmp_path / "run2")
    assert r.returncode == 2 and "--skip" in r.stderr and "0..2" in r.stderr
    assert (libdir / "mini.json").read_bytes() == before


def test_library_bound_with_the_coupled_method_takes_one_uav_and_stays_below_the_plans(libdir):
    from aoibench.library.improve import COUPLED_VERSION, compute_set_bounds

    s = load_set("mini", libdir)  # three one-UAV tiny instances
    s, _ = merge_cells(s, [cell_of(e.instance, "greedy-max-age") for e in s.entries], {})
    got = compute_set_bounds(s, 0.5, 50, jobs=1, method="coupled")
    assert set(got) == {e.hash for e in s.entries if e.instance.n_uav == 1} != set()
    for e in s.entries:
        b = got[e.hash]
        assert b.method == "pair-coupled" and b.version == COUPLED_VERSION
        assert "groups" in b.detail["coupled"] and b.budget_s == 0.5
        assert 0 < b.weighted_aoi <= e.best.weighted_aoi


def test_improve_min_gap_runs_only_where_the_gap_is_above_it(libdir, tmp_path):
    from aoibench.library.improve import compute_set_bounds

    s = load_set("mini", libdir)
    s, _ = merge_cells(s, [cell_of(e.instance, "random-walk") for e in s.entries],
                       compute_set_bounds(s, 0.5, 50, jobs=1, method="fleet"))
    save_set(s, libdir)
    ratio = {e.name: e.best.weighted_aoi / e.bound.weighted_aoi for e in s.entries}
    lo, hi = sorted(set(ratio.values()))[:2]  # a cut between the two smallest ratios
    cut = (lo + hi) / 2
    args = ("library", "improve", "mini", "--solvers", "greedy-max-age", "--time-limit", "1",
            "--bound", "off", "--jobs", "1", "--library-dir", libdir)
    r = cli(*args, "--min-gap", cut, "--out", tmp_path / "run")
    assert r.returncode == 0, r.stderr
    ran = {p.stem for p in (tmp_path / "run" / "library" / "mini").glob("*.yaml")}
    assert ran == {n for n, g in ratio.items() if g > cut} and 0 < len(ran) < len(ratio)
    after = {e.name: e.best for e in load_set("mini", libdir).entries}
    for e in s.entries:  # below the cut: not run, so not touched
        if e.name not in ran:
            assert after[e.name].key == e.best.key
    before = (libdir / "mini.json").read_bytes()
    r = cli(*args, "--min-gap", max(ratio.values()) + 1, "--out", tmp_path / "run2")
    assert r.returncode == 0 and "no instance above" in r.stderr
    assert (libdir / "mini.json").read_bytes() == before
    r = cli(*args, "--min-gap", "0.5", "--out", tmp_path / "run3")
    assert r.returncode == 2 and "--min-gap" in r.stderr
    assert (libdir / "mini.json").read_bytes() == before


def test_polish_takes_the_exact_schedule_of_the_paths_and_only_where_it_is_better(libdir):
    s = load_set("mini", libdir)
    cells = []
    for e in s.entries:  # a plan that schedules nobody: the polish has something to find
        cell, _ = cell_of(e.instance, "random-walk")
        cell["plan"]["schedule"] = np.zeros_like(cell["plan"]["schedule"]).tolist()
        plan = make_plan(e.instance, "random-walk", cell["plan"]["moves"],
                         cell["plan"]["schedule"])
        cells.append((cell, evaluate(e.instance, plan).weighted_aoi))
    s, _ = merge_cells(s, cells, {})
    save_set(s, libdir)
    r = cli("library", "polish", "mini", "--time-limit", "5", "--jobs", "1",
            "--library-dir", libdir)
    assert r.returncode == 0, r.stderr
    from aoibench.solvers.exactschedule import relay_free

    after = {e.name: e for e in load_set("mini", libdir).entries}
    free = [e for e in s.entries if relay_free(e.instance)]
    assert 0 < len(free) < len(s.entries)  # tiny-3x3-u1-d2-9dir-relay: relay costs quanta
    for e in s.entries:
        new = after[e.name].best
        if e not in free:  # its paths depend on its schedule: refused, left as it was
            assert new.key == e.best.key and np.array_equal(new.schedule, e.best.schedule)
            continue
        assert new.weighted_aoi < e.best.weighted_aoi  # nobody scheduled: any schedule helps
        assert np.array_equal(new.moves, e.best.moves)  # the paths are the plan's
        assert new.solver == "random-walk+exact-schedule" and new.key == e.best.key
        assert new.options["exact_schedule"]["status"] == "optimal"
        for tag, p in after[e.name].by_budget.items():  # each budget's best: as it found it
            assert np.array_equal(p.schedule, e.by_budget[tag].schedule)
    before = (libdir / "mini.json").read_bytes()
    r = cli("library", "polish", "mini", "--library-dir", libdir)
    assert r.returncode == 0 and "unchanged (no byte written)" in r.stdout
    assert (libdir / "mini.json").read_bytes() == before
    r = cli("library", "polish", "mini", "--time-limit", "0", "--library-dir", libdir)
    assert r.returncode == 2 and "--time-limit" in r.stderr
    assert (libdir / "mini.json").read_bytes() == before
