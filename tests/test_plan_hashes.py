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


@pytest.mark.parametrize("solver", SOLVERS)
def test_plans_unchanged(solver):
    changed = [key(p) for p in instance_files() if solve_hash(solver, p) != STORED[solver][key(p)]]
    assert not changed, f"{solver} plans changed on {changed}"
