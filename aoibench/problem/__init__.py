"""The one definition of P1: instances, the simulator, plans and scores (docs/problem.md)."""

from aoibench.problem.errors import InputError
from aoibench.problem.instance import MOVE_NAMES, Instance, Tables, load_instance, parse_instance
from aoibench.problem.plan import Plan, make_plan, read_plan, validate_plan, write_plan
from aoibench.problem.scoring import Score, evaluate, extra_metrics, scores_from_trajectory
from aoibench.problem.simulator import (
    FLYING,
    LANDED,
    RETURNING,
    SimState,
    StepInfo,
    Trajectory,
    initial_state,
    rollout,
    simulate_batch,
    step,
    weighted_aoi_batch,
)

__all__ = [
    "FLYING",
    "LANDED",
    "MOVE_NAMES",
    "RETURNING",
    "InputError",
    "Instance",
    "Plan",
    "Score",
    "SimState",
    "StepInfo",
    "Tables",
    "Trajectory",
    "evaluate",
    "extra_metrics",
    "initial_state",
    "load_instance",
    "make_plan",
    "parse_instance",
    "read_plan",
    "rollout",
    "scores_from_trajectory",
    "simulate_batch",
    "weighted_aoi_batch",
    "step",
    "validate_plan",
    "write_plan",
]
