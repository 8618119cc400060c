"""`aoibench report` (and the report at the end of `aoibench run`): every file, every figure,
the verdict; the verdict's numbers against the table they come from; the ranking over where a
solver applies; the HTML as a parsed, self-contained page; legends outside the axes."""

from __future__ import annotations

import base64
import dataclasses
import math
import os
import re
import subprocess
import sys

import matplotlib.pyplot as plt
import pandas as pd
import pytest

from aoibench.report import figures as F
from aoibench.report.build import FigureBlock, build_blocks
from aoibench.report.data import comparison, load_results, ranking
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
    # A cheap bound budget: any budget gives a valid bound, and the report's checks hold.
    proc = subprocess.run(
        [sys.executable, "-m", "aoibench", "run", *files, "--solvers",
         "random-walk,random-walk-uniform,dp", "--jobs", "2", "--out", str(out)],
        capture_output=True, text=True, timeout=600, env={**os.environ, "AOIBENCH_BOUND": "1,20"},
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
    assert "Verdict on the paper's headline claims" in md
    assert "The DQN was not run" in md and "NOT RUN" in md
    for rw in ("random-walk", "random-walk-uniform"):
        assert f"vs `{rw}`" in md
    # The comparison table has a row per (instance, solver).
    assert md.count("| p-") >= len(PAPER) * 2


def test_the_pdf_is_typeset_with_the_ranking_an_outline_and_page_numbers(run_dir):
    """The fast tier's PDF check, on the run's own report (tests/test_report_pdf.py, slow:
    the same and more on a report of its own)."""
    pypdf = pytest.importorskip("pypdf")
    from aoibench.report.build import ranking_table

    reader = pypdf.PdfReader(run_dir / "report" / "report.pdf")
    pages = [page.extract_text() for page in reader.pages]
    assert reader.metadata.title == "aoibench report"
    for k, page in enumerate(pages, 1):
        assert f"page {k}" in page
    titles = str(reader.outline)
    assert "Ranking" in titles and "Comparison per instance and solver" in titles
    text = re.sub(r"\s+", " ", " ".join(pages))
    for row in ranking_table(ranking(comparison(load_results(run_dir)))).itertuples(index=False):
        assert " ".join(row) in text, row  # one table row, as text in the body font
    assert "Dolan–Moré performance profile" in text  # a caption is text, not in an image


@pytest.mark.slow
def test_report_command_into_another_folder(run_dir, tmp_path):
    dest = tmp_path / "elsewhere"
    proc = subprocess.run([sys.executable, "-m", "aoibench", "report", str(run_dir), "--out",
                           str(dest)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert {p.name for p in dest.iterdir()} >= {"report.md", "report.html", "report.pdf"}


@pytest.mark.slow  # bad input exits 2: tests/test_cli.py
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


def _section(md: str, heading: str) -> str:
    return md.split(f"## {heading}\n", 1)[1].split("\n## ", 1)[0]


def test_a_solver_that_applies_nowhere_is_listed_apart(run_dir):
    res = load_results(run_dir)
    dp = res.table[res.table["solver"] == "dp"]
    assert len(dp) == len(PAPER) and (dp["status"] == "n/a").all()  # the premise
    rank = ranking(comparison(res)).set_index("solver")
    assert not rank.loc["dp", "applies"] and math.isnan(rank.loc["dp", "mean_rank"])
    assert rank.loc["dp", "na_cells"] == len(PAPER) and rank.loc["dp", "reason"].startswith("dp")
    ranked = rank[rank["applies"]]
    assert set(ranked.index) == {"random-walk", "random-walk-uniform"}
    assert (ranked["instances"] == len(PAPER)).all() and (ranked["na_cells"] == 0).all()

    sec = _section((run_dir / "report" / "report.md").read_text(), "Ranking")
    ranked_table, apart = sec.split("Not ranked", 1)
    assert "| dp " not in ranked_table  # never with a numeric rank
    row = next(line for line in apart.splitlines() if line.startswith("| dp "))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == str(len(PAPER)) and cells[2].startswith("dp")
    for solver, r in ranked.iterrows():
        assert re.search(rf"\| {re.escape(solver)} +\| +{r['mean_rank']:.2f} \|", ranked_table)


def test_ranking_counts_where_each_solver_applies():
    nan = math.nan
    comp = pd.DataFrame([
        # instance, solver, mean_aoi, seeds, n/a cells, message
        ("i1", "a", 1.0, 1, 0, ""), ("i1", "b", 2.0, 1, 0, ""),
        ("i1", "c", nan, 1, 1, "c: too big"), ("i1", "d", nan, 1, 0, "boom"),
        ("i2", "a", 3.0, 1, 0, ""), ("i2", "b", nan, 1, 1, "b: needs U = 1"),
        ("i2", "c", nan, 1, 1, "c: too big"), ("i2", "d", 1.0, 1, 0, ""),
    ], columns=["instance", "solver", "mean_aoi", "seeds", "na_cells", "message"])
    r = ranking(comp).set_index("solver")
    # b and d tie on mean rank; d won i2. c applies nowhere: last, unranked.
    assert list(r.index) == ["a", "d", "b", "c"]
    # i1: a=1, b=2, d failed where it applies -> last (3); i2 (b n/a): d=1, a=2.
    assert r.loc["a", "mean_rank"] == 1.5 and r.loc["a", "wins"] == 1
    assert r.loc["b", "mean_rank"] == 2.0 and r.loc["b", "instances"] == 1
    assert r.loc["b", "na_cells"] == 1 and r.loc["b", "applies"]
    assert r.loc["d", "mean_rank"] == 2.0 and r.loc["d", "failed"] == 1
    assert not r.loc["c", "applies"] and math.isnan(r.loc["c", "mean_rank"])
    assert r.loc["c", "na_cells"] == 2 and r.loc["c", "reason"] == "c: too big"
    assert r.loc["c", "instances"] == 0 and r.loc["c", "wins"] == 0


def test_performance_profile_legend_follows_the_same_rule(run_dir):
    res = load_results(run_dir)
    fig = F.performance_profile(comparison(res), res)
    try:
        labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
        drawn = {line.get_label() for line in fig.axes[0].get_lines() if len(line.get_xdata())}
    finally:
        plt.close(fig)
    assert f"dp: n/a on all {len(PAPER)}, not ranked" in labels
    assert {"random-walk", "random-walk-uniform"} <= set(labels)
    assert not any(lab.startswith("dp") for lab in drawn)


def test_html_parses_and_every_image_is_inline(run_dir):
    html5lib = pytest.importorskip("html5lib")
    page = (run_dir / "report" / "report.html").read_text()
    doc = html5lib.parse(page, namespaceHTMLElements=False)
    imgs = doc.findall(".//img")
    assert len(imgs) >= len(FIGURES)
    for img in imgs:
        src = img.get("src")
        assert src.startswith("data:image/png;base64,"), src[:40]
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert doc.find(".//head/style") is not None and ".data" in doc.find(".//head/style").text
    tables = doc.findall(".//table")
    assert tables and all(t.find("thead") is not None for t in tables)
    heads = [h.text for h in doc.findall(".//h2")]
    assert "Ranking" in heads and "Comparison per instance and solver" in heads


@pytest.mark.slow  # draws every figure again (seconds)
def test_legends_never_cover_data(run_dir):
    res = load_results(run_dir)
    figs = [b.fig for b in build_blocks(res) if isinstance(b, FigureBlock)]
    try:
        assert len(figs) >= len(FIGURES)
        for fig in figs:
            fig.canvas.draw()
            legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend())]
            assert legends, fig.get_suptitle()
            for leg in legends:
                box = leg.get_window_extent()
                for ax in fig.axes:
                    if ax.get_visible() and ax.axison:
                        assert not box.overlaps(ax.get_window_extent()), fig.get_suptitle()
    finally:
        for fig in figs:
            plt.close(fig)


def test_certified_gaps_are_the_best_plan_over_the_best_bound(run_dir):
    import re

    from aoibench.report.data import certified_gaps, load_results

    res = load_results(run_dir)
    gaps = certified_gaps(res)
    assert gaps and all(g >= 1.0 - 1e-9 for g in gaps.values())
    best = res.ok().groupby("instance")["mean_aoi"].min()
    for name, g in gaps.items():
        assert g == pytest.approx(best[name] / res.lower_bound[name])
    md = _section((run_dir / "report" / "report.md").read_text(), "Certified gaps")
    for name, g in gaps.items():
        # " (cut)" when the bound's clock stopped it before its steps (a loaded machine)
        assert re.search(rf"{re.escape(name)}\s*\|.*\|\s*{g:.3f}( \(cut\))?\s*\|", md), name


def _with_flaky(res, failing: list[str]):
    """The results plus `flaky`: the max-age random walk's rows, failed (status error, no
    plan) on the instances `failing`."""
    t = res.table
    flaky = t[t["solver"] == "random-walk"].assign(solver="flaky")
    bad = flaky["instance"].isin(failing)
    flaky.loc[bad, ["status", "message"]] = ["error", "flaky: boom"]
    flaky.loc[bad, ["mean_aoi", "weighted_aoi"]] = math.nan
    flaky.loc[bad, "has_plan"] = False
    return dataclasses.replace(res, table=pd.concat([t, flaky], ignore_index=True))


@pytest.mark.slow  # builds every block again; the fast tier: test_ranking_counts_...
def test_every_ranking_follows_one_rule_with_a_solver_that_fails_on_some_instances(run_dir):
    from aoibench.report.anytime import budget_ranking
    from aoibench.report.data import RANKING_RULE
    from aoibench.report.render import Para, TableBlock

    base = load_results(run_dir)
    failing = sorted(PAPER)[:2]
    res = _with_flaky(base, failing)
    comp = comparison(res)
    overall = ranking(comp).set_index("solver")
    # Where it fails it ranks last: after the two random walks, which have plans there; where
    # it has a plan it ties with the random walk whose plans it copies.
    rw = comp[comp["solver"] != "dp"].pivot(index="instance", columns="solver",
                                             values="mean_aoi")
    ok = rw.drop(index=failing)
    own = (ok["random-walk-uniform"] < ok["random-walk"]).astype(int) + 1
    expected = (3 * len(failing) + own.sum()) / len(PAPER)
    row = overall.loc["flaky"]
    assert row["mean_rank"] == pytest.approx(expected)
    assert (row["instances"], row["failed"]) == (len(PAPER), len(failing))

    # The ranking per time limit (one limit here) gives every solver the same numbers.
    per = budget_ranking(res).set_index("solver")
    assert set(per.index) == set(overall[overall["applies"]].index)  # dp applies nowhere
    for solver, r in per.iterrows():
        o = overall.loc[solver]
        assert r["mean_rank"] == pytest.approx(o["mean_rank"]), solver
        assert (r["wins"], r["instances"], r["failed"]) == (o["wins"], o["instances"],
                                                            o["failed"]), solver

    # The profile: every instance where it applies counts, the failed ones are never reached.
    fig = F.performance_profile(comp, res)
    try:
        lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines() if len(ln.get_xdata())}
    finally:
        plt.close(fig)
    label = f"flaky ({len(failing)} of {len(PAPER)} without a plan)"
    assert max(lines[label].get_ydata()) == pytest.approx(1 - len(failing) / len(PAPER))
    assert max(lines["random-walk"].get_ydata()) == pytest.approx(1.0)

    # The report states the rule once, and the per-limit ranking refers to it; both ranking
    # tables show the failures.
    blocks = build_blocks(res)
    rule = [i for i, b in enumerate(blocks) if isinstance(b, Para) and RANKING_RULE in b.text]
    assert len(rule) == 1
    refer = [i for i, b in enumerate(blocks) if isinstance(b, Para)
             and b.text.startswith("Ranking per time limit")]
    assert len(refer) == 1 and RANKING_RULE not in blocks[refer[0]].text
    for i in rule + refer:
        table = next(b.df for b in blocks[i:] if isinstance(b, TableBlock)).set_index("solver")
        assert table.loc["flaky", "no plan"] == str(len(failing))
        assert table.loc["flaky", "mean rank"] == f"{expected:.2f}"
        assert table.loc["flaky", "ranked on"] == str(len(PAPER))


def test_drl_against_classical_is_a_table_under_its_summary(run_dir):
    from aoibench.report.anytime import report_blocks
    from aoibench.report.render import Heading, Para, TableBlock

    res = load_results(run_dir)
    t = res.table
    # Stand-ins: the random walks' rows as a DRL solver and as a classical planner.
    drl = t[t["solver"] == "random-walk"].assign(solver="dqn", family="drl")
    classical = t[t["solver"] == "random-walk-uniform"].assign(solver="greedy-max-age")
    res = dataclasses.replace(res, table=pd.concat([t, drl, classical], ignore_index=True))
    blocks = report_blocks(res)
    assert isinstance(blocks[0], Heading) and blocks[0].text == "DRL against classical"
    head, summary, table = blocks[1:4]
    assert isinstance(head, Para) and head.text.startswith("**DRL against classical on these")
    assert isinstance(summary, Para) and isinstance(table, TableBlock)
    df = table.df
    assert list(df.columns) == ["instance", "best DRL", "best classical", "ratio"]
    assert sorted(df["instance"]) == sorted(PAPER)
    w = t[t["solver"].isin(["random-walk", "random-walk-uniform"])].pivot_table(
        index="instance", columns="solver", values="weighted_aoi", aggfunc="mean")
    wins = 0
    for r in df.itertuples(index=False):
        d, c = w.loc[r.instance, "random-walk"], w.loc[r.instance, "random-walk-uniform"]
        assert (r[1], r[2], r[3]) == (f"dqn {d:.2f}", f"greedy-max-age {c:.2f}",
                                      f"{d / c:.2f}")
        wins += bool(d < c)
    # The sentence summarises; the instances are in the table only.
    assert summary.bullets and len(summary.bullets) == 1
    assert f"on {wins} of {len(PAPER)} instances" in summary.text
    assert not any(name in head.text + summary.text for name in PAPER)


def test_the_ranking_per_time_limit_ranks_a_failure_last_at_its_own_limit():
    from pathlib import Path

    from aoibench.report.anytime import _unranked, budget_ranking
    from aoibench.report.data import Results

    nan = math.nan
    cells = [
        # time limit, instance, solver, mean_aoi, status
        (5, "i1", "a", 1.0, "feasible"), (5, "i1", "milp", nan, "timeout"),
        (5, "i1", "dp", nan, "n/a"), (5, "i1", "b", 2.0, "feasible"),
        (5, "i2", "a", 2.0, "feasible"), (5, "i2", "milp", 1.0, "optimal"),
        (5, "i2", "dp", nan, "n/a"), (5, "i2", "b", nan, "error"),
        (10, "i1", "a", 1.0, "feasible"), (10, "i1", "milp", 0.5, "optimal"),
        (10, "i1", "dp", nan, "n/a"), (10, "i1", "b", 2.0, "feasible"),
    ]
    t = pd.DataFrame(cells, columns=["time_limit_s", "instance", "solver", "mean_aoi",
                                     "status"]).assign(seed=0)
    t["weighted_aoi"] = t["mean_aoi"]
    t["has_plan"] = t["mean_aoi"].notna()
    res = Results(Path("."), t, {}, {}, {}, "")
    r = budget_ranking(res).set_index(["budget", "solver"])
    # At 5 s: i1 a=1, b=2, milp failed -> 3 (dp n/a, not ranked); i2 milp=1, a=2, b failed -> 3.
    assert r.loc[(5, "milp"), ["mean_rank", "instances", "failed", "wins"]].tolist() == [
        2.0, 2, 1, 1]
    assert r.loc[(5, "b"), ["mean_rank", "instances", "failed", "wins"]].tolist() == [
        2.5, 2, 1, 0]
    assert r.loc[(5, "a"), "mean_rank"] == 1.5
    assert r.loc[(10, "milp"), ["mean_rank", "failed", "wins"]].tolist() == [1.0, 0, 1]
    assert "dp" not in r.index.get_level_values("solver")
    assert _unranked(res, budget_ranking(res)) == ["dp at 5 s (n/a×2)", "dp at 10 s (n/a×1)"]
