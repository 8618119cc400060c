"""Small pieces several planners share: in-grid move masks. (The max-index schedule rule and
`weighted_age` are the problem's: `aoibench.problem.schedule`.)"""

from __future__ import annotations

import numpy as np

from aoibench.problem import Instance


def valid_moves(inst: Instance) -> np.ndarray:
    """[C, directions] True where move v from cell c stays inside the grid (hover always)."""
    return ~inst.tables.move_clipped[:, : inst.directions]
