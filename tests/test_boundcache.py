"""Bounds as a cached asset (`harness.boundcache`), `--bound SECONDS|off`, and `--jobs N` as at
most N busy processes: the bounds are computed before the cells, a finished cell is checked in
its own slot, and every row records the machine's load."""

from __future__ import annotations

import io
import json
import os
import time
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest
from rich.console import Console

from aoibench.harness import boundcache, executors, runner
from aoibench.harness.boundcache import BoundCache, bound_fingerprint, bound_fingerprint_parts
from aoibench.harness.cells import load_sources
from aoibench.harness.lowerbound import (
    RUN_BOUND,
    BoundBook,
    BoundBudget,
    bound_path,
    bound_problem,
    compute_bound,
)
from aoibench.harness.options import parse_bound
from aoibench.harness.runner import RunOptions, run_campaign
from aoibench.problem import InputError, load_instance
from tests.conftest import ROOT, write_instance

TINY = ROOT / "instances" / "tiny" / "tiny-3x3-u1-d2-5dir.yaml"

#: A test solver, loaded as a `--solver-file` (its text travels with its cells, so the cell
#: server needs no new environment, hence no restart): the random walk, busy for 50 ms, that
#: appends `solve START END` (CLOCK_MONOTONIC: one clock for every process of the machine) to
#: the file of its `log` option.
RECORDS_TIME = '''
import time
from typing import ClassVar
from aoibench.solvers.random_walk import RandomWalk

class RecordsTime(RandomWalk):
    name: ClassVar[str] = "test-records-time"
    summary: ClassVar[str] = "random walk that records when it ran"
    option_types: ClassVar[dict] = {"log": str}

    def solve(self, inst, *, seed=0, time_limit_s=None):
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.05:  # busy, as a solver is
            pass
        res = super().solve(inst, seed=seed, time_limit_s=time_limit_s)
        with open(self.options["log"], "a", encoding="utf-8") as fh:
            fh.write(f"solve {t0!r} {time.monotonic()!r}\\n")
        return res
'''


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    """A bound cache of this test's own (the suite's is shared by every test). Set where the
    run looks, not through $AOIBENCH_CACHE: a changed environment restarts the cell server."""
    root = tmp_path / "cache" / "bounds"
    monkeypatch.setattr(boundcache, "bound_cache_dir", lambda: root)
    return root


def _instances(tmp_path: Path, n: int = 2) -> list[Path]:
    return [write_instance(tmp_path, {"grid": {"size": 4}, "horizon": 10,
                                      "devices": {"count": 2, "seed": i}}, f"bc-{i}")
            for i in range(n)]


def _run(files: list[Path], out: Path, solvers: str = "random-walk", **opts) -> dict:
    """An in-process `aoibench run` (no Python start-up per run); returns its run.json."""
    run_campaign(load_sources(files), solvers.split(","),
                 RunOptions(**{"time_limits_s": (5.0,), **opts}), out=out,
                 console=Console(file=io.StringIO()))
    return json.loads((out / "run.json").read_text())


def test_a_stored_bound_is_checked_before_it_is_used(tmp_path) -> None:
    inst = load_instance(TINY)
    budget = BoundBudget(2.0, 50)
    cache = BoundCache(tmp_path, fingerprint="f" * 16)
    good = replace(compute_bound(inst, budget), fingerprint=cache.fingerprint)
    assert bound_problem(inst, good, budget, cache.fingerprint) is None
    bad = {
        "names instance": replace(good, instance_hash="0" * 16),
        "its budget": replace(good, budget=BoundBudget(3.0, 50)),
        "other code": replace(good, fingerprint="e" * 16),
        "not the larger": replace(good, weighted_aoi=good.weighted_aoi * 0.5),
        "relaxation_r": replace(good, relaxation_r=good.relaxation_r * 0.5,
                                weighted_aoi=max(good.relaxation_r * 0.5, good.fleet or 0)),
        "fleet steps": replace(good, fleet_steps=51),
        "finite": replace(good, seconds=float("nan")),
    }
    for needle, b in bad.items():
        why = bound_problem(inst, b, budget, cache.fingerprint)
        assert why is not None and needle in why, (needle, why)
    # a corrupt cached bound (unparsable, or failing the check) is computed again and replaced
    for text in ("{", json.dumps({**good.to_json(), "relaxation_r": good.relaxation_r + 1})):
        cache.path(inst.hash, budget).write_text(text)
        book = BoundBook(None, budget, cache)
        assert book.get(inst).weighted_aoi == good.weighted_aoi
        assert book.source[inst.hash] == "computed" and len(book.rejected) == 1
        assert cache.get(inst, budget) == (book.get(inst), None)  # overwritten, and checks out
    assert BoundBook(None, budget, cache).has(inst)  # found in the cache now
    # the fingerprint is the bound code's import closure: no solver in it
    modules = bound_fingerprint_parts()["modules"]
    assert {"aoibench.problem.bounds", "aoibench.harness.lowerbound"} <= set(modules)
    assert not any(m.startswith("aoibench.solvers") for m in modules)
    assert len(bound_fingerprint()) == 16


def test_two_run_folders_share_the_cached_bounds(tmp_path, cache) -> None:
    files = _instances(tmp_path)
    names = sorted(f.stem for f in files)
    first = _run(files, tmp_path / "one")
    assert sorted(first["bounds"]["computed"]) == names and not first["bounds"]["from_cache"]
    cached = {p.name.split("__")[0]: p.read_bytes() for p in cache.glob("*.json")}
    assert len(cached) == 2
    # one cached bound is corrupt: above every plan, and not the larger of R and the fleet bound
    victim, kept = sorted(cache.glob("*.json"))
    bad = json.loads(victim.read_text())
    bad["weighted_aoi"] *= 1e3
    victim.write_text(json.dumps(bad))
    second = _run(files, tmp_path / "two")
    bounds = second["bounds"]
    # the good one is not computed again: the folder gets the cached file, `seconds` and all
    assert len(bounds["computed"]) == 1 and len(bounds["from_cache"]) == 1
    h = kept.name.split("__")[0]
    assert bound_path(tmp_path / "two", h, RUN_BOUND).read_bytes() == cached[h] == \
        bound_path(tmp_path / "one", h, RUN_BOUND).read_bytes()
    # the corrupt one is never trusted: computed again and overwritten
    assert bounds["rejected"] == [[str(victim), bounds["rejected"][0][1]]]
    assert "not the larger" in bounds["rejected"][0][1]
    h = victim.name.split("__")[0]
    assert json.loads(victim.read_text())["weighted_aoi"] == json.loads(cached[h])["weighted_aoi"]
    cells = [json.loads(p.read_text()) for p in (tmp_path / "two" / "cells").glob("*.json")]
    assert len(cells) == 2 and all(c["status"] == "feasible" for c in cells)
    assert all(c["best_bound"] > 0 and c["certified_gap"] >= 1 for c in cells)


def test_bound_off_computes_no_bound_and_the_report_says_so(tmp_path, cache) -> None:
    from aoibench.report.build import ReportContext, certified_gap_section
    from aoibench.report.data import Results, _run_info

    out = tmp_path / "off"
    run = _run(_instances(tmp_path, 1), out, bound=None)
    assert run["bound"] == "off" and run["bounds"] is None and _run_info(out) == run
    assert not (out / "bounds").exists() and not cache.exists()
    (cell,) = [json.loads(p.read_text()) for p in (out / "cells").glob("*.json")]
    assert cell["status"] == "feasible"
    assert not {"best_bound", "certified_gap", "bound_budget"} & set(cell)
    # the report of such a folder (`load_results` reads run.json) says plainly why no gap
    t = pd.read_parquet(out / "results.parquet").assign(has_plan=True)
    res = Results(out, t, {}, {}, {}, "", bound_off=True)
    blocks = certified_gap_section(ReportContext(res, pd.DataFrame(), pd.DataFrame()))
    text = " ".join(getattr(b, "text", "") for b in blocks)
    assert "No certified gap was computed" in text and "--bound off" in text


def test_a_bad_bound_exits_2_naming_it_before_anything_is_written(tmp_path) -> None:
    from typer.testing import CliRunner

    from aoibench.cli import app

    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["run", str(TINY), "--bound", "soon", "--out", str(out)])
    assert r.exit_code == 2 and "--bound" in r.output and not out.exists()
    assert parse_bound(None) == RUN_BOUND
    assert parse_bound("off") is None and parse_bound(" OFF ") is None
    assert parse_bound("7.5") == BoundBudget(7.5, RUN_BOUND.iters)  # the run's step cap
    for bad in ("0", "-1", "inf", "nan", "soon", ""):
        with pytest.raises(InputError, match="--bound"):
            parse_bound(bad)


def test_jobs_1_never_runs_two_busy_processes(tmp_path, cache, monkeypatch) -> None:
    """With --jobs 1, no cell process, bound job or parent's check of a cell runs beside
    another: each is an interval (CLOCK_MONOTONIC, one clock for every process here), and no
    two overlap. Structural, not timing: the old design overlapped by construction."""
    from aoibench.solvers import registry

    log = tmp_path / "intervals.txt"
    log.touch()
    solver_file = tmp_path / "records_time.py"
    solver_file.write_text(RECORDS_TIME, encoding="utf-8")
    monkeypatch.setattr(registry, "_FILE_SOLVERS", dict(registry._FILE_SOLVERS))
    registry.load_solver_file(solver_file)

    def timed(kind: str, fn):
        def wrapper(*args, **kw):
            t0 = time.monotonic()
            try:
                return fn(*args, **kw)
            finally:
                with open(log, "a", encoding="utf-8") as fh:
                    fh.write(f"{kind} {t0!r} {time.monotonic()!r}\n")
        return wrapper

    monkeypatch.setattr(executors, "bounds_isolated", timed("bound", executors.bounds_isolated))
    monkeypatch.setattr(executors, "run_isolated", timed("cell", executors.run_isolated))
    local = runner.run_local

    def run_local(cells, *, on_done, **kw):  # the parent's checks of each finished cell
        return local(cells, on_done=timed("check", on_done), **kw)

    monkeypatch.setattr(runner, "run_local", run_local)
    out = tmp_path / "out"
    _run(_instances(tmp_path, 2), out, solvers="test-records-time", jobs=1,
         options={"test-records-time": {"log": str(log)}})
    spans = [(kind, float(a), float(b)) for kind, a, b in
             (line.split() for line in log.read_text().splitlines())]
    kinds = [k for k, _, _ in spans]
    assert kinds.count("bound") == 1 and kinds.count("cell") == 2 == kinds.count("solve")
    assert kinds.count("check") == 2
    # a solve lies inside its cell's interval; apart from that, nothing overlaps
    outer = sorted((s for s in spans if s[0] != "solve"), key=lambda s: s[1])
    for (k1, _, end), (k2, start, _) in zip(outer, outer[1:], strict=False):
        assert end <= start, f"{k1} still ran when {k2} started"
    cells = [s for s in outer if s[0] == "cell"]
    for _, a, b in (s for s in spans if s[0] == "solve"):
        assert any(ca <= a and b <= cb for _, ca, cb in cells)
    assert max(b for k, _, b in spans if k == "bound") < min(a for k, a, _ in cells)
    # every row records the machine's load at the cell's start and end, and its cores
    for p in (out / "cells").glob("*.json"):
        c = json.loads(p.read_text())
        assert c["load_start"] >= 0 and c["load_end"] >= 0 and c["cpu_count"] == os.cpu_count()
    df = pd.read_parquet(out / "results.parquet")
    assert df["load_start"].notna().all() and (df["cpu_count"] == os.cpu_count()).all()


def test_the_report_names_cells_that_ran_above_the_cores() -> None:
    from aoibench.report.build import load_note
    from aoibench.report.data import Results, overloaded_cells

    t = pd.DataFrame({"instance": ["a", "b", "c", "d"], "solver": "s", "seed": 0,
                      "load_start": [0.5, 2.5, 1.0, None], "load_end": [1.9, 1.0, 3.0, None],
                      "cpu_count": [2, 2, 4, 2]})
    assert list(overloaded_cells(t)["instance"]) == ["b"]  # c: 3.0 on 4 cores is within them
    (note,) = load_note(Results(Path("."), t, {}, {}, {}, ""))
    assert "1 of 4 cells" in note.text and "above the 2 cores" in note.text
    assert "b / s / seed 0 (load 2.50 → 1.00)" in note.text
    assert load_note(Results(Path("."), t.iloc[[0, 2, 3]], {}, {}, {}, "")) == []
    assert overloaded_cells(t.drop(columns=["cpu_count"]), cpu_count=2)["instance"].tolist() \
        == ["b", "c"]
