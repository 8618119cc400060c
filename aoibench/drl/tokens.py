"""The device tokens of the generalising policy, now in `aoibench.drl.features` (every
observation encoder lives there); these names stay importable from here for code written
against this module (`LAYOUT_VERSION` is the one a checkpoint records)."""

from __future__ import annotations

from aoibench.drl.features import (
    DEVICE_FEATURES,
    LAYOUT_VERSION,
    MOVES,
    UAV_FEATURES,
    Tokens,
    nearest_devices,
    stack,
)
from aoibench.drl.features import observe_tokens as observe

__all__ = ["DEVICE_FEATURES", "LAYOUT_VERSION", "MOVES", "UAV_FEATURES", "Tokens",
           "nearest_devices", "observe", "stack"]
