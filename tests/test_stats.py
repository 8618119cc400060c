"""The report's statistics: IQM with stratified bootstrap intervals and the probability of
improvement, on synthetic tables whose answers are known, against rliable, and in a report."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from rliable import metrics  # rliable.library needs arch, which fails on pandas 3

from aoibench.report import stats as S
from aoibench.solvers.random_walk import RandomWalk
from tests.conftest import ROOT, write_instance

INSTANCES = {"a": 10.0, "b": 40.0, "c": 7.5, "d": 100.0}  # best known weighted AoI


def table(ratios: dict[str, list[float] | float], limit: float = 5.0) -> pd.DataFrame:
    """A results table: per solver, its normalised scores by seed (the same on each instance);
    a float is a solver that ran seed 0 only."""
    rows = []
    for inst, best in INSTANCES.items():
        for solver, r in ratios.items():
            for seed, x in enumerate(r if isinstance(r, list) else [r]):
                rows.append({"instance": inst, "solver": solver, "seed": seed,
                             "status": "feasible", "weighted_aoi": best * x,
                             "time_limit_s": limit})
    return pd.DataFrame(rows)


def test_constant_solvers_have_exact_iqm_and_zero_width_intervals() -> None:
    t = table({"dqn": [1.0, 1.0, 1.0], "greedy-max-age": 2.0, "ppo": [3.0, 3.0, 3.0]})
    iq = S.iqm_table(S.score_sets(t), len(INSTANCES)).set_index("solver")
    assert iq.loc["dqn", ["iqm", "lo", "hi"]].tolist() == [1.0, 1.0, 1.0]
    assert iq.loc["greedy-max-age", ["iqm", "lo", "hi"]].tolist() == [2.0, 2.0, 2.0]
    assert iq.loc["ppo", "iqm"] == 3.0
    assert iq.loc["dqn", "kind"] == "DRL" and iq.loc["greedy-max-age", "kind"] == "classical"
    assert iq.loc["dqn", "runs"] == 12 and iq.loc["greedy-max-age", "runs"] == 4
    imp = S.improvement_table(S.score_sets(t)).set_index("drl")
    assert imp.loc["dqn", ["p", "lo", "hi"]].tolist() == [1.0, 1.0, 1.0]  # lower AoI wins
    assert imp.loc["ppo", ["p", "lo", "hi"]].tolist() == [0.0, 0.0, 0.0]
    assert set(imp["classical"]) == {"greedy-max-age"}  # DRL against classical only


def test_iqm_trims_the_quartiles_and_its_interval_agrees_with_rliable() -> None:
    runs = [1.0, 2.0, 3.0, 4.0, 100.0, 1.5, 2.5, 3.5]  # the outlier is trimmed away
    t = table({"greedy-max-age": 1.0, "random-walk": runs})
    sets = S.score_sets(t)
    strata = list(sets["random-walk"].values())
    est = S.iqm_interval(strata)
    assert est.point == pytest.approx(np.mean(sorted(runs)[2:6]))
    assert est.lo < est.point < est.hi
    assert est.point == pytest.approx(metrics.aggregate_iqm(np.stack(strata, axis=1)))
    # Reference: the stratified bootstrap written out as loops, with another random stream.
    rng = np.random.default_rng(99)
    boot = [metrics.aggregate_iqm(np.concatenate([x[rng.integers(0, len(x), len(x))]
                                                  for x in strata])) for _ in range(3000)]
    lo, hi = np.percentile(boot, [2.5, 97.5])
    assert est.lo == pytest.approx(lo, abs=0.15) and est.hi == pytest.approx(hi, abs=0.15)
    assert S.iqm_interval(strata) == est  # seeded: the same report every build


def test_probability_of_improvement_is_rliables_on_negated_scores() -> None:
    rng = np.random.default_rng(3)
    x = rng.integers(1, 6, size=(5, 4)).astype(float)  # runs x tasks, ties on purpose
    y = rng.integers(1, 6, size=(3, 4)).astype(float)
    ours = S.probability_of_improvement(list(x.T), list(y.T))
    assert ours == pytest.approx(metrics.probability_of_improvement(-x, -y))
    est = S.improvement_interval(list(x.T), list(y.T))
    assert 0.0 <= est.lo <= est.point <= est.hi <= 1.0 and est.hi > est.lo


def test_only_instances_where_every_cell_has_a_plan_count() -> None:
    t = table({"dqn": [1.0, 1.2, 1.1], "tour": 1.5})
    t.loc[(t["solver"] == "dqn") & (t["instance"] == "a") & (t["seed"] == 1),
          ["weighted_aoi", "status"]] = [np.nan, "timeout"]
    sets = S.score_sets(t)
    assert sorted(sets["dqn"]) == ["b", "c", "d"] and len(sets["tour"]) == 4
    imp = S.improvement_table(sets)
    assert imp["instances"].tolist() == [3] and imp["p"].tolist() == [1.0]


def test_several_budgets_are_separate_entries() -> None:
    t = pd.concat([table({"dqn": [2.0, 2.0, 2.0]}, limit=5),
                   table({"dqn": [1.0, 1.0, 1.0]}, limit=60)])
    iq = S.iqm_table(S.score_sets(t), 4).set_index("solver")
    assert iq.loc["dqn @ 5 s", "iqm"] == 2.0 and iq.loc["dqn @ 60 s", "iqm"] == 1.0


def test_fewer_than_three_seeds_gives_no_figures_and_says_why() -> None:
    sec = S.stats_section(table({"dqn": [1.0, 1.1], "tour": 1.5}))
    assert not any(isinstance(p, pd.DataFrame) for p in sec.parts)
    assert "need 3 or more seeds" in sec.parts[0] and "have 2" in sec.parts[0]
    sec = S.stats_section(table({"dqn": [1.0, 1.1, 1.3], "tour": 1.5}))
    tables = [p for p in sec.parts if isinstance(p, pd.DataFrame)]
    assert len(tables) == 2 and "95% CI" in tables[0].columns
    assert [p.name for p in sec.parts if isinstance(p, S.StatsFigure)] == ["iqm"]


def test_drl_solvers_are_recognised() -> None:
    from aoibench.report.data import solver_family

    assert S.is_drl("dqn") and S.is_drl("ppo") and S.is_drl("dqn @ 5 s")
    assert not S.is_drl("tour") and not S.is_drl("random-walk") and not S.is_drl("milp")
    assert not S.is_drl("dqn-demo") and solver_family("dqn-demo") == "hybrid"
    assert solver_family("random-walk") == "baseline" and solver_family("no-such") == "unknown"


class SeededUnderDrlId(RandomWalk):
    """The random walk under a DRL id, so a quick report has a DRL-against-classical pair."""

    name = "dqn-rw"
    family = "drl"


def test_the_section_renders_in_markdown_and_html() -> None:
    """The report's section, in process from a table with three seeds: its tables, its figure
    and the DRL-against-classical table in the Markdown and the HTML (the fast tier's copy of
    the slow test below, which goes through `aoibench run`)."""
    import io
    from types import SimpleNamespace

    from aoibench.report.build import FigureBlock, stats_section
    from aoibench.report.render import render_html, render_markdown

    t = table({"dqn": [1.0, 1.2, 1.1], "greedy-max-age": 1.5})
    blocks = stats_section(SimpleNamespace(res=SimpleNamespace(table=t)))
    figs = [b for b in blocks if isinstance(b, FigureBlock)]
    assert [b.name for b in figs] == ["iqm"]
    for b in figs:
        buf = io.BytesIO()
        b.fig.savefig(buf, format="png", dpi=40)
        b.png = buf.getvalue()
    md = re.sub(r" +", " ", render_markdown(blocks, "figures"))  # tables are padded
    assert "## Statistics over seeds" in md and "95%" in md
    assert "| solver | kind | IQM normalised score | 95% CI | runs | instances |" in md
    assert "| dqn | DRL | 1.100 |" in md and "| greedy-max-age | classical | 1.500 |" in md
    assert "| dqn | greedy-max-age | 1.000 |" in md and "P(DRL beats classical)" in md
    assert "figures/iqm.png" in md
    page = render_html(blocks)
    assert "P(DRL beats classical)" in page and "data:image/png;base64," in page


@pytest.mark.slow  # CI runs it (the slow tier); the fast tier renders the section in process
def test_report_has_the_section_with_three_seeds(tmp_path) -> None:
    """Through `aoibench run` (about 30 s: eight cells and a report)."""
    files = [str(write_instance(tmp_path, {"grid": {"size": 5}, "horizon": 20, "devices": {
        "count": 3, "seed": k, "coverage_radius_m": 120}}, f"st-{k}")) for k in range(2)]
    env = dict(os.environ)
    env["AOIBENCH_EXTRA_SOLVERS"] = "dqn-rw=tests.test_stats:SeededUnderDrlId"
    env["PYTHONPATH"] = str(ROOT)
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "aoibench", "run", *files, "--solvers", "dqn-rw,greedy-max-age",
         "--seeds", "3", "--jobs", "2", "--out", str(out)],
        capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    md = re.sub(r" +", " ", (out / "report" / "report.md").read_text())  # tables are padded
    assert "## Statistics over seeds" in md and "IQM" in md and "95%" in md
    assert "| solver | kind | IQM normalised score | 95% CI | runs | instances |" in md
    assert "| dqn-rw | DRL |" in md and "| greedy-max-age | classical |" in md
    assert "| dqn-rw | greedy-max-age |" in md and "P(DRL beats classical)" in md
    assert "figures/iqm.png" in md and (out / "report" / "figures" / "iqm.png").stat().st_size
    assert 'id="iqm"' in (out / "report" / "report.html").read_text()
