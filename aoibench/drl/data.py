"""The distribution PPO's training stream (`aoibench.drl.ppo_general`): which instances it
draws from a distribution's train split, which it must never see (validation and test), and
how many devices a UAV reads (the same in training and in the `ppo-general` solver). No torch."""

from __future__ import annotations

from typing import Any

from aoibench.problem import Instance
from aoibench.problem.distribution import Distribution, content_hash

CANDIDATES = 30  # devices a UAV reads when the distribution names no maximum


def held_out_hashes(dist: Distribution, val_count: int) -> frozenset[str]:
    """Content hashes of every validation and test instance of `dist` (each split's count; the
    first `val_count` validation ones at least): what training must never see."""
    out = set()
    for split, least in (("validation", val_count), ("test", 0)):
        count = max(dist.split_count(split) or 0, least)
        out.update(content_hash(dist.instance(split, i)) for i in range(count))
    return frozenset(out)


def draw_train(dist: Distribution, st: dict[str, Any], held_out: frozenset[str],
               drawn: list[str], count: int) -> list[Instance]:
    """The next `count` instances of the train stream from `st["next_index"]` (advanced),
    skipping any whose content hash is held out; their hashes are appended to `drawn`."""
    insts: list[Instance] = []
    while len(insts) < count:
        inst = dist.instance("train", st["next_index"])
        st["next_index"] += 1
        h = content_hash(inst)
        if h in held_out:  # never train on what validates or tests the policy
            continue
        drawn.append(h)
        insts.append(inst)
    return insts


def trained_candidates(spec: dict[str, Any]) -> int:
    """Devices each UAV reads by default, in training and in the solver: the most a training
    instance of the distribution `spec` (its `model_dump()`) has."""
    return int(spec.get("devices", {}).get("max", CANDIDATES))
