"""The benchmark scripts' load record (benchmarks/common.py): a CSV written before the load
columns existed is rewritten under the new header, its rows' load read back as measured or
'not recorded', never explained by anything else; `benchmarks/dqn.py readme` states it."""

from __future__ import annotations

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))

from common import MAX_LOAD, append_csv, load_line, rows_load_line  # noqa: E402


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_an_old_csv_gets_the_new_columns_and_its_rows_say_when_the_load_was_not_checked(
        tmp_path):
    path = tmp_path / "rows.csv"
    path.write_text("name,load_1m\nold-a,7.5\nold-b,\n")
    fields = ["name", "load_1m", "allow_load"]
    append_csv(path, [{"name": "new", "load_1m": 0.5, "allow_load": False}], fields)
    append_csv(path, [{"name": "new2", "load_1m": 0.7, "allow_load": False}], fields)
    rows = _rows(path)
    assert path.read_text().splitlines()[0] == "name,load_1m,allow_load"
    assert [r["name"] for r in rows] == ["old-a", "old-b", "new", "new2"]
    assert [r["allow_load"] for r in rows] == ["", "", "False", "False"]
    text = rows_load_line(rows)
    assert text.startswith("Load average (1 min) while the rows were measured: median 0.70")
    assert "1 row(s) measured before the benchmark scripts checked the load" in text
    assert "max 7.50; 1 above 1.5" in text and "1 row(s): load not recorded." in text
    assert "--allow-load" not in text  # no row was run with it


def test_the_load_sentence_names_allow_load_only_when_it_was_given():
    assert "(run with --allow-load)" in load_line([MAX_LOAD + 1], True)
    assert "rose above it after the check" in load_line([MAX_LOAD + 1], False)
    assert "Above" not in load_line([MAX_LOAD], False)
    assert load_line([]) == rows_load_line([]) == "Load average: not recorded."


def test_the_shared_guard_keeps_json_output_clean(capsys):
    import argparse

    import common

    ap = argparse.ArgumentParser()
    common.add_allow_load(ap)
    ap.add_argument("--json", action="store_true")
    load = common.start_guard(ap.parse_args(["--json", "--allow-load"]))
    out = capsys.readouterr()
    assert out.out == "" and "load average" in out.err and load >= 0


def test_a_script_refuses_a_loaded_machine_unless_allowed(tmp_path):
    # A load average of 0 is never above the limit and every machine is above -1: the guard is
    # exercised through a limit the test chooses, not through the machine's real load.
    code = ("import sys, common; common.MAX_LOAD = float(sys.argv[1]); "
            "common.machine_load(sys.argv[2] == 'allow')")
    env = dict(os.environ, PYTHONPATH=str(ROOT / "benchmarks"))
    run = [sys.executable, "-c", code]
    refused = subprocess.run([*run, "-1", "no"], capture_output=True, text=True, env=env)
    assert refused.returncode == 2 and "--allow-load" in refused.stderr
    allowed = subprocess.run([*run, "-1", "allow"], capture_output=True, text=True, env=env)
    assert allowed.returncode == 0 and "(--allow-load)" in allowed.stdout


SCRIPTS = sorted(p.stem for p in (ROOT / "benchmarks").glob("*.py") if p.stem != "common")


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_script_takes_allow_load(script):
    text = (ROOT / "benchmarks" / f"{script}.py").read_text()
    guarded = re.search(r"machine_load\(\w+\.allow_load\)|start_guard\(args\)", text)
    assert guarded and ('"--allow-load"' in text or "add_allow_load(" in text)


def test_the_dqn_readme_states_the_measured_load(tmp_path):
    src = ROOT / "reports" / "dqn"
    for name in ("ablation.csv", "targets.csv", "sb3.csv"):
        (tmp_path / name).write_bytes((src / name).read_bytes())
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "dqn.py"), "readme",
                           "--out", str(tmp_path)], capture_output=True, text=True, env=env,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    text = (tmp_path / "README.md").read_text()
    assert "**Load, all rows.** " in text and text.count("measured before the benchmark") == 4
    for word in ("agent", "shared with", "other work"):
        assert word not in text, word
    # The committed README is what the generator writes from the committed CSVs.
    assert text == (src / "README.md").read_text()
