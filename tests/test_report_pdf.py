"""report.pdf is a typeset document: its text (read back with pypdf) holds the ranking table's
values, headings are in the outline, every page is numbered, the figures are images in it."""

from __future__ import annotations

import dataclasses
import io
import re
import subprocess
import sys

import pandas as pd
import pytest

from aoibench.report.build import FigureBlock, build_blocks, make_report, ranking_table
from aoibench.report.data import comparison, load_results, ranking
from aoibench.report.render import render_pdf
from tests.conftest import ROOT

pypdf = pytest.importorskip("pypdf")

# The slow tier (CI runs it); the fast tier checks the PDF of tests/test_report.py's run.
pytestmark = pytest.mark.slow

INSTANCES = ["instances/tiny/tiny-3x3-u1-d2-5dir.yaml", "instances/paper/fig2-5dir-u1-d5.yaml"]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("pdf") / "res"
    proc = subprocess.run(
        [sys.executable, "-m", "aoibench", "run", *(str(ROOT / f) for f in INSTANCES),
         "--solvers", "random-walk,greedy-max-age,dp", "--seeds", "2", "--no-report",
         "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return out


def _text(pdf) -> tuple[list[str], pypdf.PdfReader]:
    reader = pypdf.PdfReader(pdf)
    return [page.extract_text() for page in reader.pages], reader


def _flat(text: str) -> str:
    return re.sub(r"\s+", " ", text)


def test_pdf_holds_the_ranking_table(results, tmp_path):
    files = make_report(results, tmp_path)
    assert [f.name for f in files] == ["report.md", "report.html", "report.pdf"]
    pages, reader = _text(tmp_path / "report.pdf")
    rank = ranking_table(ranking(comparison(load_results(results))))
    assert len(rank) == 3 and rank.set_index("solver").loc["dp", "n/a cells"] == "1"
    ranking_page = _flat(" ".join(pages))  # the ranking table may not be on page 1
    for row in rank.itertuples(index=False):
        assert " ".join(row) in ranking_page, row  # one table row, in the body font
    assert reader.metadata.title == "aoibench report"
    for k, page in enumerate(pages, 1):
        assert f"page {k}" in page
    outline = [o.title for o in reader.outline if not isinstance(o, list)]
    assert outline[0] == "aoibench report"
    titles = str(reader.outline)
    assert "Ranking" in titles and "Comparison per instance and solver" in titles
    n_figures = len(list((tmp_path / "figures").glob("*.png")))
    assert n_figures >= 3 and sum(len(p.images) for p in reader.pages) == n_figures
    # Each caption is printed as text under its figure, not burnt into an image.
    assert "Dolan–Moré performance profile" in _flat(" ".join(pages))


def test_pdf_lists_a_solver_that_applies_nowhere_with_its_reason(results, tmp_path):
    import matplotlib.pyplot as plt

    res = load_results(results)
    t = res.table
    never = t[t["solver"] == "random-walk"].assign(
        solver="never", status="n/a", mean_aoi=float("nan"), has_plan=False,
        message="never: applies to no instance")
    res = dataclasses.replace(res, table=pd.concat([t, never], ignore_index=True))
    blocks = build_blocks(res)
    try:
        for b in blocks:
            if isinstance(b, FigureBlock):
                buf = io.BytesIO()
                b.fig.savefig(buf, format="png", dpi=60)
                b.png = buf.getvalue()
        render_pdf(blocks, tmp_path / "r.pdf")
    finally:
        for b in blocks:
            if isinstance(b, FigureBlock):
                plt.close(b.fig)
    text = _flat(" ".join(_text(tmp_path / "r.pdf")[0]))
    ranking_part = text.split("Ranking", 1)[1].split("Not ranked", 1)
    assert len(ranking_part) == 2
    assert "never" not in ranking_part[0]
    assert f"never {len(never)} never: applies to no instance" in ranking_part[1]
