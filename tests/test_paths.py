"""Untrusted names never lead a path out of its output folder (issue 12).

The instance name rule (docs/problem.md §6), `aoibench.safepath`, and `aoibench run` on
hypothesis-generated names: a bad name exits 2 naming `name` with nothing written; a good one
runs; either way no file outside OUT appears, changes or vanishes.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from aoibench.harness.store import cell_path, read_cell
from aoibench.problem import InputError, parse_instance
from aoibench.problem.instance import load_instance
from aoibench.safepath import NAME_MAX, check_name, is_safe_name, plan_file, safe_join
from tests.conftest import ROOT, slow_except

GOOD = st.from_regex(r"[A-Za-z0-9_][A-Za-z0-9._-]{0,40}", fullmatch=True)
PIECES = ["..", ".", "/", "\\", "\x00", "\n", "\r", "\t", " ", "a", "B", "7", "_", "-", "é",
          "名", "\u202e", "~", "$", "*", ":"]
HOSTILE = st.lists(st.sampled_from(PIECES), min_size=0, max_size=8).map("".join)
NAMES = st.one_of(GOOD, HOSTILE, st.text(max_size=30),
                  st.sampled_from(["x" * NAME_MAX, "x" * (NAME_MAX + 1), "y" * 10_000]))
TINY = {"grid": {"size": 3}, "horizon": 4, "devices": {"count": 1}}


# ---------------------------------------------------------------------------------------------
# The name rule and safe_join as pure functions


@pytest.mark.parametrize("name", [
    "", ".", "..", "../x", "../../../some/dir/escaped", "a/b", "a\\b", "a/b\nc", "a\x00b", "ok\n",
    "\nok", "é", "naïve", "a b", ".hidden", "-rf", "x" * (NAME_MAX + 1), "y" * 10_000, "~",
    "a:b", "\u202eexe.yaml",
])
def test_bad_names_are_refused(name):
    assert not is_safe_name(name)
    with pytest.raises(InputError) as exc:
        check_name(name, source="f.yaml")
    assert exc.value.field == "name" and exc.value.source == "f.yaml"
    assert len(str(exc.value)) < 400  # a 10k-character name is cut short in the message


@pytest.mark.parametrize("name", ["a", "_", "0", "paper-fig3-9dir-u2-d5", "a.b_c-d", "a..b",
                                  "x" * NAME_MAX, "A.yaml"])
def test_good_names_are_accepted(name):
    assert check_name(name) == name


def _by_the_issue(name: str) -> bool:
    """The rule of issue 12, written again without a regex."""
    alphabet = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")
    return 1 <= len(name) <= NAME_MAX and set(name) <= alphabet and name[0] not in ".-"


@settings(max_examples=100, deadline=None)
@given(NAMES)
def test_a_name_is_accepted_only_if_it_is_one_plain_file_name(name):
    """The fast tier's 100 names; the slow tier's copy below draws 400."""
    _check_the_rule(name)


@pytest.mark.slow
@settings(max_examples=400, deadline=None)
@given(NAMES)
def test_a_name_is_accepted_only_if_it_is_one_plain_file_name_400_names(name):
    _check_the_rule(name)


def _check_the_rule(name: str) -> None:
    assert is_safe_name(name) == _by_the_issue(name)
    if is_safe_name(name):
        assert name.isascii() and name not in (".", "..")
        assert not set(name) & {"/", "\\", "\x00", "\n", "\r", " "}
        assert Path(name).name == name and len(Path(name).parts) == 1


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(NAMES, min_size=1, max_size=3), st.integers(0, 10**6))
def test_safe_join_stays_inside_its_root(parts, seed):
    """The fast tier's 100 cases; the slow tier's copy below draws 300."""
    _safe_join_stays_inside(parts, seed)


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(NAMES, min_size=1, max_size=3), st.integers(0, 10**6))
def test_safe_join_stays_inside_its_root_300_cases(parts, seed):
    _safe_join_stays_inside(parts, seed)


def _safe_join_stays_inside(parts: list[str], seed: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "out"
        try:
            p = safe_join(root, *parts)
        except InputError:
            assert not all(is_safe_name(x) for x in parts)
            return
        assert root.resolve() in p.resolve().parents
        assert p.relative_to(root).parts == tuple(parts)
        try:
            q = plan_file(root, parts[0], "random-walk", seed)
        except InputError:  # only a name too long for one file name
            assert len(parts[0]) > 200
        else:
            assert q.parent == root / "plans" and q.name.endswith(f"__s{seed}__tnone.json")


def test_safe_join_refuses_a_symlink_out_of_the_folder(tmp_path):
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    (out / "plans").symlink_to(elsewhere)
    with pytest.raises(InputError, match="outside the output folder"):
        safe_join(out, "plans", "x.json")
    (out / "inner").mkdir()
    (out / "link").symlink_to(out / "inner")
    assert safe_join(out, "link", "x.json") == out / "link" / "x.json"  # inside: fine


@pytest.mark.parametrize("key", ["../../etc/passwd", "/etc/passwd", "", "a/b", "..", "\x00"])
def test_a_cell_key_from_a_hostile_table_reads_as_missing(tmp_path, key):
    with pytest.raises(InputError):
        cell_path(tmp_path, key)
    assert read_cell(tmp_path, key) is None


# ---------------------------------------------------------------------------------------------
# The schema and file stems


@settings(max_examples=200, deadline=None)
@given(NAMES)
@example("../../../some/dir/escaped")
@example("a/b\nc")
@example("a\x00b")
def test_the_schema_applies_the_name_rule(name):
    try:
        inst = parse_instance({"name": name, **TINY}, source="f.yaml")
    except InputError as exc:
        assert not is_safe_name(name)
        assert exc.field == "name" and exc.source == "f.yaml"
    else:
        assert is_safe_name(name) and inst.name == name


@pytest.mark.parametrize("stem", ["bad name", "-x", "é", "a\nb"])
def test_an_unusable_file_stem_says_to_set_name(tmp_path, stem):
    f = tmp_path / f"{stem}.yaml"
    f.write_text(yaml.safe_dump(TINY))
    with pytest.raises(InputError, match="set `name`") as exc:
        load_instance(f)
    assert exc.value.field == "name"
    f.write_text(yaml.safe_dump({"name": "fine", **TINY}))
    assert load_instance(f).name == "fine"  # an explicit name makes the stem irrelevant


def test_a_usable_file_stem_is_the_name(tmp_path):
    f = tmp_path / "stem-ok_1.yaml"
    f.write_text(yaml.safe_dump(TINY))
    assert load_instance(f).name == "stem-ok_1"


def test_the_shipped_instances_all_load():
    files = sorted((ROOT / "instances").glob("*/*.yaml"))
    assert len(files) >= 40
    for f in files:
        assert is_safe_name(load_instance(f).name)


# ---------------------------------------------------------------------------------------------
# Through `aoibench run`


def _env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT), e.get("PYTHONPATH", "")])
    e.pop("AOIBENCH_EXTRA_SOLVERS", None)
    return e


def _aoibench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "aoibench", *args], capture_output=True,
                          text=True, env=_env(), timeout=300)


def _snapshot(base: Path, out: Path) -> dict[str, tuple[int, int] | None]:
    """Every file (with its size and mtime) and folder under `base`, OUT and below left out."""
    snap: dict[str, tuple[int, int] | None] = {}
    for dirpath, dirnames, filenames in os.walk(base):
        here = Path(dirpath)
        dirnames[:] = [d for d in dirnames if here / d != out]
        for d in dirnames:
            snap[str((here / d).relative_to(base))] = None
        for n in filenames:
            st_ = (here / n).lstat()
            snap[str((here / n).relative_to(base))] = (st_.st_size, st_.st_mtime_ns)
    return snap


def _run_named(name: str, *extra: str) -> tuple[subprocess.CompletedProcess, Path, bool]:
    """Write an instance called `name` three folders deep, run it, and check that nothing
    outside OUT changed; return the process, OUT and whether the name was valid."""
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        work = base / "a" / "b" / "c"
        work.mkdir(parents=True)
        f = work / "inst.yaml"
        f.write_text(yaml.safe_dump({"name": name, **TINY}, allow_unicode=False))
        out = work / "out"
        before = _snapshot(base, out)
        proc = _aoibench("run", str(f), "--solvers", "random-walk", "--out", str(out),
                         "--time-limit", "20", *extra)
        assert _snapshot(base, out) == before, f"{name!r}: files outside OUT changed"
        assert "internal error" not in proc.stderr, proc.stderr
        if proc.returncode == 2:
            assert "name" in proc.stderr and str(f) in proc.stderr.replace("\n", "")
            assert not out.exists(), "bad input must write nothing, not even OUT"
        else:
            assert proc.returncode == 0, proc.stderr
            assert (out / "plans" / f"{name}__random-walk__s0__t20.json").is_file()
        return proc, out, is_safe_name(name)


HOSTILE_EXAMPLES = ["../../../some/dir/escaped", "a/b\nc", "a\x00b", "y" * 10_000, "..", "é"]


# The fast tier: a path out of OUT (refused); every case in the slow tier.
@pytest.mark.parametrize("name", slow_except([*HOSTILE_EXAMPLES, "ok-name.1"],
                                             "../../../some/dir/escaped"),
                         ids=lambda n: repr(n[:20]))
def test_run_with_a_hostile_name_writes_only_inside_out(name):
    proc, _, valid = _run_named(name, "--no-report")
    assert proc.returncode == (0 if valid else 2), proc.stderr


@pytest.mark.slow
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(NAMES)
def test_run_with_any_name_writes_only_inside_out(name):
    assume(yaml.safe_load(yaml.safe_dump({"name": name})) == {"name": name})
    proc, _, valid = _run_named(name, "--no-report")
    assert proc.returncode == (0 if valid else 2), proc.stderr


@pytest.mark.slow
def test_run_with_report_writes_only_inside_out():
    proc, _, _ = _run_named("map.me_1")  # the report draws map_map.me_1.png
    assert proc.returncode == 0


# The fast tier: one process test per file (a hostile name, above).
@pytest.mark.slow
@pytest.mark.parametrize("every", [False, True], ids=["path", "every"])
def test_dry_run_and_bad_input_write_nothing(tmp_path, every):
    f = tmp_path / "inst.yaml"
    f.write_text(yaml.safe_dump({"name": "ok", **TINY}))
    out = tmp_path / "out"
    before = _snapshot(tmp_path, out)
    assert _aoibench("run", str(f), "--solvers", "random-walk", "--out", str(out),
                     "--dry-run").returncode == 0
    bads = [["--solvers", "../x"]]
    if every:
        bads += [["--solvers", "no-such-solver"], ["--seeds", "0"],
                 ["--solvers", "random-walk", "--time-limit", "0"]]
    for bad in bads:
        proc = _aoibench("run", str(f), "--out", str(out), *bad)
        assert proc.returncode == 2, (bad, proc.stderr)
    assert not out.exists()
    assert _snapshot(tmp_path, out) == before


@pytest.mark.slow  # the fast tier: a hostile name (above), the symlink refused in process
def test_a_plans_folder_linked_out_of_out_is_refused_before_anything_is_written(tmp_path):
    f = tmp_path / "inst.yaml"
    f.write_text(yaml.safe_dump({"name": "ok", **TINY}))
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    (out / "plans").symlink_to(elsewhere)
    proc = _aoibench("run", str(f), "--solvers", "random-walk", "--out", str(out),
                     "--no-report")
    assert proc.returncode == 2 and "outside the output folder" in proc.stderr
    assert list(elsewhere.iterdir()) == []
    assert sorted(p.name for p in out.iterdir()) == ["plans"]
