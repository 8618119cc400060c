"""The max-index schedule rule: which covered device each UAV serves in a slot.

Part of the problem's vocabulary rather than of one solver: the random walk, the greedy and tour
planners and the DRL agents' rule schedule (`schedule="rule"`) all serve, per UAV, the covered
device of largest index, most often the weighted age theta_d * A_d(t) (`weighted_age`).
"""

from __future__ import annotations

import numpy as np

from aoibench.problem.instance import Instance
from aoibench.problem.simulator import SimState


def schedule_by_index(inst: Instance, state: SimState, index: np.ndarray) -> np.ndarray:
    """Each UAV schedules the covered device of largest `index[b, d]` that no lower-numbered
    UAV took in this slot (0 when it covers none); ties go to the lowest device.

    Loops over UAVs (a handful), never over copies: all copies are handled at once.
    """
    tb = inst.tables
    b = state.batch
    sched = np.zeros((b, inst.n_uav), dtype=np.int64)
    if inst.n_devices == 0:
        return sched
    taken = np.zeros((b, inst.n_devices), dtype=bool)
    rows = np.arange(b)
    for u in range(inst.n_uav):
        cov = tb.cover[state.pos[:, u]] & ~taken  # [B, D]
        score = np.where(cov, index, -np.inf)
        best = score.argmax(axis=1)
        ok = cov[rows, best]
        sched[:, u] = np.where(ok, best + 1, 0)
        taken[rows[ok], best[ok]] = True
    return sched


def weighted_age(inst: Instance, state: SimState) -> np.ndarray:
    """theta_d * A_d(t) for every copy, [B, D]."""
    return state.age * inst.tables.weights[None, :]
