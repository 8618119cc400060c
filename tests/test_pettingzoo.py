"""The per-UAV PettingZoo ParallelEnv: API conformance and agreement with the Gymnasium env."""

from __future__ import annotations

import numpy as np
from pettingzoo.test import parallel_api_test

from aoibench.drl.env import UAVAoIEnv
from aoibench.drl.pettingzoo_env import parallel_env
from aoibench.problem import parse_instance


def two_uavs(directions: int = 9):
    return parse_instance({
        "name": f"pz-test-{directions}", "grid": {"size": 5}, "horizon": 15,
        "directions": directions, "uav": {"count": 2},
        "devices": {"count": 3, "seed": 1, "coverage_radius_m": 150},
        "energy": {"quanta": 40},
    })


def test_parallel_api_test_passes() -> None:
    parallel_api_test(parallel_env(two_uavs()), num_cycles=100)
    parallel_api_test(parallel_env(two_uavs(5)), num_cycles=100)


def test_shared_reward_equals_the_single_agent_env() -> None:
    inst = two_uavs()
    pz, gym_env = parallel_env(inst), UAVAoIEnv(inst)
    obs, infos = pz.reset(seed=0)
    gobs, _ = gym_env.reset(seed=0)
    assert pz.agents == ["uav_0", "uav_1"]
    # Each agent sees the shared state plus a one-hot of its index.
    np.testing.assert_array_equal(obs["uav_0"][:-2], gobs)
    assert obs["uav_0"][-2:].tolist() == [1.0, 0.0] and obs["uav_1"][-2:].tolist() == [0.0, 1.0]
    for _ in range(inst.horizon):
        acts = {a: pz.action_space(a).sample(mask=infos[a]["action_mask"]) for a in pz.agents}
        obs, rewards, terms, truncs, infos = pz.step(acts)
        joint = np.concatenate([acts["uav_0"], acts["uav_1"]])
        gobs, r, term, _, _ = gym_env.step(joint)
        assert rewards["uav_0"] == rewards["uav_1"] == r
        assert terms["uav_0"] == term
        if not term:
            np.testing.assert_array_equal(obs["uav_1"][:-2], gobs)
    assert pz.agents == []
