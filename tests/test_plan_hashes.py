"""The plans of greedy-max-age, max-weight, whittle and tour on every stored instance equal
the ones recorded before the geometry rewrite (tests/data/plan_hashes.json, written by
`python -m tests.plan_hashes`): speed work must not change a single move or schedule."""

import json

import pytest

from .plan_hashes import FIXTURE, SOLVERS, instance_files, key, solve_hash

STORED = json.loads(FIXTURE.read_text())


def test_fixture_covers_every_instance():
    names = {key(p) for p in instance_files()}
    for solver in SOLVERS:
        assert set(STORED[solver]) == names


# The fast tier: every planner on a few instances that between them have one and two UAVs,
# 5 and 9 directions, short batteries, relays and a hard one; the slow tier: every instance.
FAST = {"tiny/tiny-3x3-u1-d2-9dir-relay.yaml", "tiny/tiny-4x4-u2-d2-5dir-lowbat.yaml",
        "paper/fig3-9dir-u2-d5.yaml", "paper/fig6-5dir-u1-d8-r0350.yaml",
        "hard/hard-11x11-u2-d10-r150-5dir.yaml"}


@pytest.mark.parametrize("every", [False, pytest.param(True, marks=pytest.mark.slow)],
                         ids=["few", "every"])
@pytest.mark.parametrize("solver", SOLVERS)
def test_plans_unchanged(solver, every):
    files = [p for p in instance_files() if every or key(p) in FAST]
    assert every or len(files) == len(FAST)
    changed = [key(p) for p in files if solve_hash(solver, p) != STORED[solver][key(p)]]
    assert not changed, f"{solver} plans changed on {changed}"
