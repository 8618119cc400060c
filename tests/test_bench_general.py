"""benchmarks/general.py drives the harness: one `aoibench run` per (set, row label), the same
command a user types; its tables show each row's budget, the share of its cells the budget
stopped (`timeout`) and their median wall time, so a policy that hovers can not hide in a ratio."""

from __future__ import annotations

import os
import subprocess
import sys

import pandas as pd

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))

import general  # noqa: E402
from common import files_text  # noqa: E402


def test_the_dry_run_lists_one_aoibench_run_per_set_and_row(tmp_path):
    out = tmp_path / "general"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "general.py"), "--dry-run", "--out",
         str(out), "--sets", "test,hard", "--test-count", "3", "--subset", "1",
         "--drl-subset", "1", "--hard-count", "1", "--jobs", "2"],
        capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    runs = [line[2:] for line in proc.stdout.splitlines() if " run " in line]
    # test: 5 classical + 4 ppo-general + 2 lns + 2 per-instance DRL; hard: 5 + 4
    assert len(runs) == 13 + 9
    assert all(r.endswith("--no-report --jobs 2 --bound off") for r in runs)
    greedy = next(r for r in runs if "runs/test/ppo-general-greedy" in r)
    assert f"{out}/instances/test/*.yaml --solvers ppo-general --time-limit 10 " in greedy
    assert "--option ppo-general.search=greedy" in greedy
    dqn = next(r for r in runs if "runs/test/dqn-30-s" in r)
    assert "uav-mixed-test-000000.yaml --solvers dqn --time-limit 30 " in dqn
    assert not (out / "runs").exists()  # nothing ran
    assert len(list((out / "instances" / "test").glob("*.yaml"))) == 3


def test_a_subset_of_a_generated_folder_is_typed_as_its_first_files(tmp_path):
    files = []
    for i in range(12):
        files.append(tmp_path / f"uav-mixed-test-{i:06d}.yaml")
        files[-1].write_text("name: x\n")
    assert files_text(files) == f"{tmp_path}/*.yaml"
    assert files_text(files[:10]) == f"$(ls {tmp_path}/*.yaml | head -10)"
    assert files_text(files[:2]) == " ".join(map(str, files[:2]))


def test_the_summary_shows_each_rows_budget_timeout_share_and_median_wall():
    rows = []
    for i in range(4):
        inst = f"i{i}"
        base = {"set": "test", "instance": inst, "n": 11, "uavs": 1, "devices": 5,
                "horizon": 60, "load_start": 0.5, "load_end": 0.7}
        for p in general.CLASSICAL:
            rows.append({**base, "label": p, "status": "feasible", "weighted_aoi": 10.0,
                         "wall_s": 0.1})
        # the 0.1 s row: a better ratio on 3 instances, but the budget stopped it on all 4
        rows.append({**base, "label": "ppo-general 0.1 s", "status": "timeout",
                     "weighted_aoi": 9.0 if i else 20.0, "wall_s": 0.08 + i / 100})
        rows.append({**base, "label": "ppo-general 1 s",
                     "status": "feasible" if i else "overtime",
                     "weighted_aoi": 9.5 if i else None, "wall_s": 0.9})
    d = pd.DataFrame(rows)
    r = general.ratios(d, "test")
    t = general.summary_table(r, d, ["ppo-general 0.1 s", "ppo-general 1 s"]).set_index("solver")
    assert t.loc["ppo-general 0.1 s", "budget"] == "0.1 s"
    assert t.loc["ppo-general 0.1 s", "timeout"] == "100%"
    assert t.loc["ppo-general 0.1 s", "median s"] == 0.095
    assert t.loc["ppo-general 0.1 s", "median ratio"] == 0.9
    assert t.loc["ppo-general 1 s", "cells"] == 4 and t.loc["ppo-general 1 s", "no plan"] == 1
    assert t.loc["ppo-general 1 s", "instances"] == 3
    assert t.loc["ppo-general 1 s", "load (median)"] == 0.6


def test_a_checkpoint_flag_reaches_the_ppo_general_rows_only(tmp_path):
    """`--checkpoint` measures another policy file (a retrained candidate) with the same rows:
    every ppo-general run gets it as its option, no other solver's run does, and a missing
    file is refused before anything runs."""
    out = tmp_path / "general"
    ck = tmp_path / "candidate.pt"
    ck.write_bytes(b"weights")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    base = [sys.executable, str(ROOT / "benchmarks" / "general.py"), "--dry-run", "--out",
            str(out), "--sets", "test", "--test-count", "2", "--subset", "1",
            "--parts", "classical,general"]
    proc = subprocess.run([*base, "--checkpoint", str(ck)], capture_output=True, text=True,
                          env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    runs = [line[2:] for line in proc.stdout.splitlines() if " run " in line]
    general_runs = [r for r in runs if "--solvers ppo-general " in r]
    assert len(general_runs) == 4 and len(runs) == 9
    assert all(f"--option ppo-general.checkpoint={ck}" in r for r in general_runs)
    assert not any(".checkpoint=" in r for r in runs if r not in general_runs)
    missing = subprocess.run([*base, "--checkpoint", str(tmp_path / "none.pt")],
                             capture_output=True, text=True, env=env, timeout=120)
    assert missing.returncode == 2 and "none.pt: no such file" in missing.stderr


def test_the_regenerate_line_names_the_checkpoint_and_the_parts_the_report_holds():
    import argparse

    a = argparse.Namespace(out=ROOT / "reports" / "general", checkpoint=None,
                           sets=list(general.SETS), test_count=200, ood_count=40,
                           hard_count=None, paper_count=None, subset=general.SUBSET,
                           drl_subset=general.DRL_SUBSET, jobs=2)
    assert general.regenerate_command(a).endswith("(`make general-report`)")
    a.out, a.sets = ROOT / "reports" / "cand", ["test", "ood"]
    a.checkpoint = ROOT / "aoibench" / "models" / "cand.pt"
    line = general.regenerate_command(a, {"classical", "general"})
    assert line == ("`.venv/bin/python benchmarks/general.py --out reports/cand --checkpoint "
                    "aoibench/models/cand.pt --parts classical,general,report --sets test,ood`")
