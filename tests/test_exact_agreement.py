"""dp, milp (HiGHS) and cpsat reach the same proven optimum on every instances/tiny file, and
each plan's re-simulated score equals its model's objective."""

from __future__ import annotations

import pytest

from aoibench.problem import evaluate, load_instance
from aoibench.solvers.cpsat import CpSat
from aoibench.solvers.dp import DynamicProgramming
from aoibench.solvers.milp import Milp
from tests.conftest import ROOT

TINY = sorted((ROOT / "instances" / "tiny").glob("*.yaml"))
# The fast tier proves the agreement on one instance (two UAVs, a short battery: about 1 s);
# the slow tier, which CI runs too, on every instance.
FAST = {"tiny-4x4-u2-d2-5dir-lowbat"}
CASES = [pytest.param(p, id=p.stem, marks=[] if p.stem in FAST else [pytest.mark.slow])
         for p in TINY]


def test_tiny_set_is_complete() -> None:
    assert len(TINY) >= 6
    for p in TINY:
        assert load_instance(p).name == p.stem


@pytest.mark.parametrize("path", CASES)
def test_exact_solvers_agree(path) -> None:
    inst = load_instance(path)
    values = {}
    for solver in (DynamicProgramming(), Milp(), CpSat()):
        res = solver.solve(inst, time_limit_s=60)
        assert res.status == "optimal", f"{solver.name}: {res.status} {res.meta}"
        score = evaluate(inst, res.plan).weighted_aoi
        assert score == pytest.approx(res.meta["objective"], abs=1e-6), solver.name
        values[solver.name] = score
    assert values["milp"] == pytest.approx(values["dp"], abs=1e-6)
    assert values["cpsat"] == pytest.approx(values["dp"], abs=1e-6)
