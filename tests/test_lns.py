"""`lns`: starts from the best heuristic, never gets worse, honours its time limit, keeps an
anytime trace, and refuses bad options."""

from __future__ import annotations

import time

import pytest

from aoibench.harness.cell import solve_cell
from aoibench.problem import InputError, evaluate, load_instance
from aoibench.solvers.lns import STARTS, Lns
from aoibench.solvers.registry import make_solver
from tests.conftest import ROOT

HARD = ROOT / "instances" / "hard" / "hard-11x11-u2-d10-r150-5dir.yaml"


@pytest.mark.slow  # a 4 s limit; the fast tier: an lns cell (below)
def test_lns_is_at_least_as_good_as_every_heuristic_and_stops_at_its_limit() -> None:
    inst = load_instance(HARD)
    heur = {n: evaluate(inst, make_solver(n).solve(inst).plan).weighted_aoi for n in STARTS}
    t0 = time.perf_counter()
    res = Lns().solve(inst, seed=0, time_limit_s=4.0)
    wall = time.perf_counter() - t0
    assert res.status == "feasible"
    assert wall < 4.0 + 3.0  # one window past the limit at most
    score = evaluate(inst, res.plan).weighted_aoi
    assert score <= min(heur.values()) + 1e-9
    assert res.meta["start"] == min(heur, key=heur.get)
    trace = res.anytime
    assert trace[0][1] == pytest.approx(min(heur.values()))
    assert all(b[1] < a[1] for a, b in zip(trace, trace[1:], strict=False))  # improvements only
    assert trace[-1][1] == pytest.approx(score)
    assert res.meta["iterations"] >= 1


def test_lns_cell_stores_the_anytime_trace() -> None:
    inst = load_instance(ROOT / "instances" / "tiny" / "tiny-3x3-u1-d2-5dir.yaml")
    row = solve_cell(inst, "lns", time_limit_s=2.0, options={"window": 4})
    assert row["status"] == "feasible"
    assert row["anytime"][-1][1] == pytest.approx(row["weighted_aoi"])
    assert row["best_bound"] <= row["weighted_aoi"] + 1e-9


@pytest.mark.parametrize("options, field", [
    ({"window": "12"}, "--option lns.window"),
    ({"windows": 3}, "--option lns.windows"),
    ({"window": 0}, "--option lns.window"),
    ({"sub_time_s": -1.0}, "--option lns.sub_time_s"),
    ({"starts": " , "}, "--option lns.starts"),
])
def test_bad_options_are_input_errors(options, field) -> None:
    # the harness checks the options of the class before it builds the solver
    with pytest.raises(InputError) as exc:
        Lns.check_options(options)
        Lns(**options)
    assert exc.value.field == field
