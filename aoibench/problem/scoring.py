"""Scores of docs/problem.md §5, always computed by re-simulating a plan."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from aoibench.problem.instance import Instance
from aoibench.problem.plan import Plan
from aoibench.problem.simulator import Trajectory, simulate_batch

AGE_THRESHOLD_SHARE = 0.5  # "stale" means A_d(t) > this share of A_max, for `stale_share`


@dataclass(frozen=True)
class Score:
    """The docs/problem.md §5 scores of one plan, under exactly the names of docs/problem.md."""

    weighted_aoi: float
    mean_aoi: float
    final_energy: list[int]
    mean_final_energy: float
    aoi_trace: list[float]
    energy_trace: list[float]
    overrides: int
    out_of_coverage: int
    clipped: int

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def scores_from_trajectory(inst: Instance, traj: Trajectory) -> list[Score]:
    """One `Score` per copy of a simulated batch."""
    t = inst.horizon
    theta_sum = float(sum(inst.weights))
    d = max(inst.n_devices, 1)
    weighted = traj.weighted_age.sum(axis=1) / t  # weighted_age[b, t-1] = sum theta A(t)
    aoi_trace = traj.age[:, :t, :].sum(axis=2) / d
    energy_trace = traj.energy[:, 1:, :].mean(axis=2)
    out = []
    for b in range(traj.pos.shape[0]):
        final = [int(x) for x in traj.energy[b, -1]]
        out.append(
            Score(
                weighted_aoi=float(weighted[b]),
                mean_aoi=float(weighted[b] / theta_sum) if theta_sum else 0.0,
                final_energy=final,
                mean_final_energy=float(np.mean(final)),
                aoi_trace=[float(x) for x in aoi_trace[b]],
                energy_trace=[float(x) for x in energy_trace[b]],
                overrides=int(traj.switched[b].sum()),
                out_of_coverage=int(traj.out_of_coverage[b].sum()),
                clipped=int(traj.clipped[b].sum()),
            )
        )
    return out


def simulate_plan(inst: Instance, plan: Plan) -> Trajectory:
    return simulate_batch(inst, plan.moves[None], plan.schedule[None])


def evaluate(inst: Instance, plan: Plan) -> Score:
    """Re-simulate one plan and score it; the only way any plan gets a score."""
    return scores_from_trajectory(inst, simulate_plan(inst, plan))[0]


def extra_metrics(inst: Instance, traj: Trajectory, b: int = 0) -> dict[str, Any]:
    """Metrics beside the scores of docs/problem.md §5, for the harness: peak AoI, devices never
    delivered, the share of (slot, device) pairs whose age is over AGE_THRESHOLD_SHARE * A_max,
    and the slot at which each UAV landed (None if it never did)."""
    ages = traj.age[b, : inst.horizon]
    thresh = AGE_THRESHOLD_SHARE * inst.aoi_max
    landed_at = []
    for u in range(inst.n_uav):
        where = np.nonzero(traj.mode[b, :, u] == 2)[0]
        landed_at.append(int(where[0]) if len(where) else None)
    return {
        "peak_aoi": int(ages.max()) if ages.size else 0,
        "never_delivered": int((~traj.delivered[b].any(axis=0)).sum()),
        "stale_share": float((ages > thresh).mean()) if ages.size else 0.0,
        "stale_threshold": thresh,
        "landed_at_slot": landed_at,
    }
