"""docs/plugins.md as a newcomer follows it: its Python runs as written, its `hill-climb` file
passes `aoibench check`, and its commands (with smaller budgets) run through the real CLI. So
the tutorial cannot drift from the code."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT

DOC = ROOT / "docs" / "plugins.md"
TINY = ROOT / "instances" / "tiny" / "tiny-4x4-u2-d2-5dir-lowbat.yaml"


def _blocks(lang: str) -> list[str]:
    """The fenced code blocks of the tutorial in language `lang` ("" for a bare fence), their
    lines unindented as far as their fence is (a block may sit in a list item)."""
    out, current, indent, kind = [], None, 0, ""
    for line in DOC.read_text(encoding="utf-8").splitlines():
        fence = line.lstrip()
        if current is None and fence.startswith("```"):
            current, indent, kind = [], len(line) - len(fence), fence[3:].strip()
        elif current is not None and fence.startswith("```"):
            if kind == lang:
                out.append("\n".join(current) + "\n")
            current = None
        elif current is not None:
            current.append(line[indent:])
    return out


def _solver_file(tmp_path: Path) -> Path:
    (code,) = [b for b in _blocks("python") if b.startswith('"""hill-climb')]
    path = tmp_path / "my_search.py"
    path.write_text(code, encoding="utf-8")
    return path


def _aoibench(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "aoibench", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_the_scoring_example_runs_as_written() -> None:
    (code,) = [b for b in _blocks("python") if "simulate_batch(inst, many_m" in b]
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "best of 256 random plans:" in proc.stdout


@pytest.mark.slow  # the fast tier: the tutorial's class through check_solver, in process (below)
def test_the_tutorial_solver_checks_solves_and_runs(tmp_path: Path) -> None:
    _solver_file(tmp_path)
    (commands,) = [b for b in _blocks("bash") if "aoibench check --solver-file" in b]
    lines = [shlex.split(line) for line in commands.splitlines() if line.strip()]
    assert [w[:2] for w in lines] == [["aoibench", "check"], ["aoibench", "solve"],
                                      ["aoibench", "run"]]
    for words in lines:
        args = words[1:]
        # Shrink the budgets and the instance set; everything else runs as printed.
        if "--time-limit" in args:
            args[args.index("--time-limit") + 1] = "1"
        else:
            args += ["--time-limit", "1"]
        args = [str(TINY) if a.startswith("instances/") else a for a in args]
        if args[0] == "run":
            args += ["--no-report"]
        proc = _aoibench(args, tmp_path)
        assert proc.returncode == 0, (args, proc.stdout, proc.stderr)
        if args[0] == "check":
            assert "hill-climb: every check passed" in proc.stdout
        if args[0] == "solve":
            assert "hill-climb" in proc.stdout and "status=feasible" in proc.stdout
    import pandas as pd

    df = pd.read_csv(tmp_path / "results-mine" / "results.csv")
    assert set(df["solver"]) == {"random-walk", "greedy-max-age", "hill-climb"}
    mine = df[df["solver"] == "hill-climb"]
    assert (mine["status"] == "feasible").all()
    # Never worse than the plan it starts from (the harness's own score of both).
    greedy = df[df["solver"] == "greedy-max-age"]["weighted_aoi"].iloc[0]
    assert (mine["weighted_aoi"] <= greedy + 1e-9).all()


def test_check_solver_accepts_the_tutorial_class_in_process(tmp_path: Path) -> None:
    from aoibench.problem import load_instance
    from aoibench.solvers import check_solver
    from aoibench.solvers.registry import load_solver_file

    cls = load_solver_file(_solver_file(tmp_path))
    try:
        res = check_solver(cls, load_instance(TINY), time_limit_s=0.5)
        assert res is not None and len(res.anytime) >= 1
    finally:
        from aoibench.solvers import registry

        registry._FILE_SOLVERS.pop(cls.name, None)


def test_the_move_picture_matches_the_simulator() -> None:
    from aoibench.problem.instance import MOVE_DELTAS, MOVE_NAMES

    (picture,) = [b for b in _blocks("") if "6 NW" in b]
    rows = [line for line in picture.splitlines() if line.strip()]
    assert len(rows) == 3
    for dj, line in zip((1, 0, -1), rows, strict=True):  # top row is north (+y)
        cells = re.findall(r"(\d)( [NSEW]{1,2})?", line)[:3]
        for di, (v, name) in zip((-1, 0, 1), cells, strict=True):  # left is west (-x)
            assert MOVE_DELTAS[int(v)] == (di, dj)
            assert (name.strip() or "hover") == MOVE_NAMES[int(v)]
