"""`aoibench report` (and the report at the end of `aoibench run`): every file, every figure,
the verdict; and the verdict's numbers against the table they come from."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys

import pandas as pd
import pytest

from aoibench.report.data import load_results
from aoibench.report.verdict import check_claims
from tests.conftest import write_instance

# Paper setting (11x11 of 100 m, T = 60) for every figure's selector, kept small in number.
PAPER = {
    "p-5dir-u1-d5": {"directions": 5, "uav": {"count": 1}, "devices": {"count": 5}},
    "p-5dir-u2-d5": {"directions": 5, "uav": {"count": 2}, "devices": {"count": 5}},
    "p-9dir-u1-d5": {"directions": 9, "uav": {"count": 1}, "devices": {"count": 5}},
    "p-9dir-u2-d5": {"directions": 9, "uav": {"count": 2}, "devices": {"count": 5}},
    "p-9dir-u1-d10": {"directions": 9, "uav": {"count": 1}, "devices": {"count": 10}},
    "p-5dir-u1-d8-r300": {"directions": 5, "devices": {"count": 8, "coverage_radius_m": 300}},
}
FIGURES = ["fig2", "fig3", "fig5", "fig6", "fig7", "performance_profile", "aoi_vs_energy"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    files = [str(write_instance(tmp, {"horizon": 60, **d}, name)) for name, d in PAPER.items()]
    out = tmp / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "aoibench", "run", *files, "--solvers",
         "random-walk,random-walk-uniform", "--jobs", "2", "--out", str(out)],
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    return out


def test_run_writes_the_report_with_every_figure_and_the_verdict(run_dir):
    rep = run_dir / "report"
    md = (rep / "report.md").read_text()
    page = (rep / "report.html").read_text()
    pdf = (rep / "report.pdf").read_bytes()
    for name in FIGURES:
        assert f"figures/{name}.png" in md, name
        assert (rep / "figures" / f"{name}.png").stat().st_size > 1000
        assert f'id="{name}"' in page
    assert re.search(r"figures/map_p-[^)]+\.png", md)
    # Self-contained: every image is inline, nothing is fetched.
    assert page.count("data:image/png;base64,") == md.count("](figures/")
    assert 'src="http' not in page and 'src="figures/' not in page
    assert pdf.startswith(b"%PDF")
    assert len(re.findall(rb"/Type\s*/Page\b(?!s)", pdf)) >= len(FIGURES)
    assert "Verdict on the paper's headline claims" in md
    assert "The DQN was not run" in md and "NOT RUN" in md
    for rw in ("random-walk", "random-walk-uniform"):
        assert f"vs `{rw}`" in md
    # The comparison table has a row per (instance, solver).
    assert md.count("| p-") >= len(PAPER) * 2


@pytest.mark.slow
def test_report_command_into_another_folder(run_dir, tmp_path):
    dest = tmp_path / "elsewhere"
    proc = subprocess.run([sys.executable, "-m", "aoibench", "report", str(run_dir), "--out",
                           str(dest)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert {p.name for p in dest.iterdir()} >= {"report.md", "report.html", "report.pdf"}


def test_report_of_a_folder_without_results_is_bad_input(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "aoibench", "report", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "results.parquet" in proc.stderr


def test_verdict_numbers_come_from_the_table(run_dir):
    res = load_results(run_dir)
    t = res.table
    # Stand-in DQN: the max-age random walk's own rows under the name "dqn".
    fake = t[t["solver"] == "random-walk"].assign(solver="dqn")
    res = dataclasses.replace(res, table=pd.concat([t, fake], ignore_index=True))
    claims = {(c.claim[:20], c.baseline): c for c in check_claims(res)}
    aoi = {c.baseline: c for c in claims.values() if "AoI" in c.claim}
    energy = {c.baseline: c for c in claims.values() if "energy" in c.claim}
    d10 = t[t["instance"] == "p-9dir-u1-d10"].set_index("solver")["mean_aoi"]
    expected = 1 - d10["random-walk"] / d10["random-walk-uniform"]
    assert aoi["random-walk-uniform"].measured == pytest.approx(expected)
    assert aoi["random-walk"].measured == pytest.approx(0.0)
    assert aoi["random-walk"].verdict == "not met"
    assert energy["random-walk"].measured == pytest.approx(0.0)
    assert energy["random-walk-uniform"].measured is not None
