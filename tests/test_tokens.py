"""The golden tokens: what every feature of the generalising policy means, pinned on one fixed
instance, so that a change to the tokens fails here until `LAYOUT_VERSION` is bumped (and
checkpoints of the old layout are then refused: tests/test_ppo_general.py)."""

from __future__ import annotations

import hashlib

import numpy as np

from aoibench.drl.env import move_masks
from aoibench.drl.features import LAYOUT_VERSION, Tokens
from aoibench.drl.features import observe_tokens as observe
from aoibench.problem import initial_state, parse_instance, step
from aoibench.problem.schedule import schedule_by_index, weighted_age

#: LAYOUT_VERSION -> sha256 (first 16 hex) of the golden instance's tokens (`token_digest`).
PINNED = {1: "40a5c15fe3ea62c8"}


def golden_tokens() -> list[Tokens]:
    """Tokens of a 7x7 / 3 UAV / 6 device instance: at the start (a pack on one depot), after
    four slots of fixed moves, with 3 candidates, and with teammates seen at other cells."""
    inst = parse_instance({
        "name": "golden", "grid": {"size": 7}, "horizon": 14, "directions": 9,
        "uav": {"count": 3}, "depots": [[0, 0], [6, 6]],
        "energy": {"battery_j": 50.0 * 40, "quanta": 40},
        "devices": {"count": 6, "seed": 3, "coverage_radius_m": 150,
                    "weights": [1.0, 2.0, 3.0, 1.0, 5.0, 2.0]}})
    state = initial_state(inst, 2)
    out = [observe(inst, state)]
    for t in range(4):
        ok = move_masks(inst, state)  # [B, U, M]: the first allowed move after a turn's shift
        pick = (np.arange(3)[None, :] + t + np.arange(2)[:, None]) % inst.directions
        moves = np.where(np.take_along_axis(ok, pick[..., None], 2)[..., 0], pick, 0)
        state, _ = step(inst, state, moves, schedule_by_index(inst, state,
                                                              weighted_age(inst, state)))
    out += [observe(inst, state), observe(inst, state, candidates=3),
            observe(inst, state, mates=inst.tables.move_next[state.pos, 1])]
    return out


def token_digest() -> str:
    h = hashlib.sha256()
    for tok in golden_tokens():
        for a in (tok.dev, tok.delta, tok.dev_mask, tok.uav, tok.move_mask):
            b = np.round(a.astype(np.float64), 5) + 0.0  # + 0.0: no -0.0
            h.update(str(b.shape).encode() + b.tobytes())
    return h.hexdigest()[:16]


def test_golden_tokens_pin_what_the_features_mean() -> None:
    digest = token_digest()
    assert LAYOUT_VERSION in PINNED, f"pin layout {LAYOUT_VERSION}'s digest: {digest}"
    assert digest == PINNED[LAYOUT_VERSION], (
        f"the golden tokens changed ({digest}, pinned {PINNED[LAYOUT_VERSION]}): what a token "
        "means changed, and the shipped weights would read it silently. Bump "
        "aoibench.drl.features.LAYOUT_VERSION (checkpoints of the old layout are then refused; "
        "retrain with `make train-general`) and pin the new digest here.")
