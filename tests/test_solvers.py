"""One conformance check (`check_solver`) run over every registered solver."""

import pytest

from aoibench.problem import parse_instance
from aoibench.solvers import check_solver, get_solver, solver_names

SMALL = {
    "name": "small",
    "grid": {"size": 3},
    "horizon": 6,
    "uav": {"count": 1},
    "devices": {"cells": [[1, 2], [2, 1]], "coverage_radius_m": 150.0},
    "energy": {"battery_j": 1000, "quanta": 20},
}
# Budgets that keep the whole check fast for the solvers that learn.
OPTIONS: dict[str, dict] = {"dqn": {"total_steps": 2000}, "dqn-demo": {"total_steps": 2000},
                           "ppo": {"total_steps": 1920}, "ppo-general": {"search": "symmetry"},
                           # an iteration cap, not its whole 20 s (tests/test_alns.py runs that)
                           "alns": {"max_iters": 100}}


# These run check_solver (or, lns, a harder check) in their own fast-tier tests (test_milp.py,
# test_cpsat.py, test_dqn.py, test_ppo.py, test_lns.py): here, in the slow tier only.
CHECKED_ELSEWHERE = {"milp", "cpsat", "dqn", "dqn-demo", "ppo", "lns"}


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow)
                                  if n in CHECKED_ELSEWHERE else n for n in solver_names()])
def test_check_solver(name):
    inst = parse_instance(SMALL)
    cls = get_solver(name)
    opts = OPTIONS.get(name, {})
    res = check_solver(cls(**opts), inst, seed=1, time_limit_s=20.0)
    if res is not None:
        assert res.plan.moves.shape == (inst.horizon, inst.n_uav)


def test_random_walk_seeds_differ():
    inst = parse_instance({**SMALL, "horizon": 30})
    cls = get_solver("random-walk")
    a = cls().solve(inst, seed=0).plan.moves
    b = cls().solve(inst, seed=1).plan.moves
    assert (a != b).any()


def test_random_walk_schedules_the_covered_device_of_max_weighted_age():
    from aoibench.problem import evaluate

    inst = parse_instance({**SMALL, "devices": {"cells": [[1, 1], [2, 2]],
                                                "coverage_radius_m": 5000.0,
                                                "weights": [1.0, 3.0]}, "horizon": 4})
    plan = get_solver("random-walk")().solve(inst, seed=0).plan
    # theta*A: (1, 3) -> 2; (2, 3) -> 2; (3, 3) tie -> lowest index 1; (1, 6) -> 2
    assert plan.schedule[:, 0].tolist() == [2, 2, 1, 2]
    assert evaluate(inst, plan).out_of_coverage == 0
