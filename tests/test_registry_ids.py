"""Solver ids are checked when the registry reads them (issue 12): a plugin with an id that is
not kebab-case is listed as refused, with the reason, and can never run."""

from __future__ import annotations

import os
import subprocess
import sys
from importlib.metadata import EntryPoint

import pytest
import yaml

from aoibench.problem import InputError
from aoibench.solvers import registry
from aoibench.solvers.registry import (
    BUILTIN,
    EXTRA_ENV,
    get_solver,
    id_problem,
    refused_solvers,
    solver_names,
)
from tests.conftest import ROOT

WALK = "aoibench.solvers.random_walk:RandomWalk"
BAD_IDS = ["../x", "a/b", "x\n", "ok\n", "Upper", "under_score", "-lead", "trail-", "a--b", "",
           "a b", "é", "x" * 65, "a\x00b"]


def test_every_builtin_id_is_kebab_case():
    for name in BUILTIN:
        assert id_problem(name) is None, name


@pytest.mark.parametrize("name", BAD_IDS, ids=lambda n: repr(n[:12]))
def test_bad_ids_are_refused(name):
    assert id_problem(name) is not None


@pytest.mark.parametrize("name", ["a", "random-walk", "x1-2y", "x" * 64])
def test_good_ids_pass(name):
    assert id_problem(name) is None


def test_a_plugin_id_from_the_environment_is_refused(monkeypatch):
    monkeypatch.setenv(EXTRA_ENV, f"../x={WALK}")
    assert "../x" in refused_solvers()
    assert "../x" not in solver_names()  # `--solvers all` never picks it
    with pytest.raises(InputError, match="refused") as exc:
        get_solver("../x")
    assert exc.value.field == "--solvers"


def test_a_plugin_id_from_an_entry_point_is_refused(monkeypatch):
    eps = [EntryPoint(name="Bad_Id", value=WALK, group=registry.ENTRY_POINT_GROUP)]
    monkeypatch.setattr(registry, "entry_points", lambda group: eps)
    monkeypatch.delenv(EXTRA_ENV, raising=False)
    assert "Bad_Id" in refused_solvers()
    with pytest.raises(InputError, match="not kebab-case"):
        get_solver("Bad_Id")


def _aoibench(*args: str, extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, **{EXTRA_ENV: extra})
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    return subprocess.run([sys.executable, "-m", "aoibench", *args], capture_output=True,
                          text=True, env=env, timeout=120)


@pytest.mark.slow  # the fast tier: running one exits 2 (below)
def test_aoibench_solvers_lists_a_refused_plugin_with_its_reason():
    proc = _aoibench("solvers", extra=f"../x={WALK},[red]y={WALK}")
    assert proc.returncode == 0, proc.stderr
    lines = {line.split()[0]: line for line in proc.stdout.splitlines() if line.strip()}
    assert "refused" in lines["'../x'"] and "kebab-case" in lines["'../x'"]
    assert "refused" in lines["'[red]y'"]  # printed as text, not read as rich markup
    assert "random-walk" in lines


def test_running_a_refused_plugin_exits_2_and_writes_nothing(tmp_path):
    f = tmp_path / "inst.yaml"
    f.write_text(yaml.safe_dump({"name": "inst", "grid": {"size": 3}, "horizon": 4,
                                 "devices": {"count": 1}}))
    out = tmp_path / "out"
    proc = _aoibench("run", str(f), "--solvers", "../x", "--out", str(out), extra=f"../x={WALK}")
    assert proc.returncode == 2, proc.stderr
    assert "refused" in proc.stderr and "internal error" not in proc.stderr
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["inst.yaml"]
