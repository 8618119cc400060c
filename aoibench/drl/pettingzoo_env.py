"""A per-UAV multi-agent form of the paper's MDP: a PettingZoo `ParallelEnv`, one agent per UAV.

Every agent observes the whole state vector of `aoibench.drl.features.encode` (the paper's learning
is centralised: all states are shared), followed by a one-hot of its own index so that one
shared network can tell the agents apart. Its action is `MultiDiscrete([directions, D + 1])`
(move, scheduled device). All agents get the same reward, the paper's shared reward
``-sum_d theta_d A_d(t) - z * (schedules outside coverage)``, and all end together after the
instance horizon T. `infos[agent]["action_mask"]` holds the agent's (move, schedule) masks.
The rules are those of `aoibench.problem.simulator.step`, called once per slot for all agents.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from aoibench.drl.env import action_masks, resolve_instance, reward
from aoibench.drl.features import encode
from aoibench.problem import Instance, initial_state, step


class UAVAoIParallelEnv(ParallelEnv):
    """One agent ``uav_<u>`` per UAV over the batched simulator (a batch of one copy)."""

    metadata = {"name": "aoibench_uav_aoi_v0", "render_modes": []}

    def __init__(self, instance: Instance | str | Path | None = None) -> None:
        self.inst = resolve_instance(instance)
        self.possible_agents = [f"uav_{u}" for u in range(self.inst.n_uav)]
        self.agents: list[str] = []
        self.render_mode = None
        self._dim = encode(self.inst, initial_state(self.inst, 1)).shape[1] + self.inst.n_uav
        self.state_ = initial_state(self.inst, 1)

    @functools.cache  # noqa: B019 - PettingZoo expects the same space object
    def observation_space(self, agent: str) -> spaces.Space:
        return spaces.Box(-1.0, 1.0, shape=(self._dim,), dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Space:
        return spaces.MultiDiscrete([self.inst.directions, self.inst.n_devices + 1])

    def _observations(self) -> dict[str, np.ndarray]:
        shared = encode(self.inst, self.state_)[0]
        eye = np.eye(self.inst.n_uav, dtype=np.float32)
        return {a: np.concatenate([shared, eye[u]]) for u, a in enumerate(self.possible_agents)
                if a in self.agents}

    def _infos(self) -> dict[str, dict[str, Any]]:
        flat = action_masks(self.inst, self.state_)[0].reshape(self.inst.n_uav, -1)
        d = self.inst.directions
        return {a: {"action_mask": (flat[u, :d].astype(np.int8), flat[u, d:].astype(np.int8))}
                for u, a in enumerate(self.possible_agents) if a in self.agents}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        self.agents = list(self.possible_agents)
        self.state_ = initial_state(self.inst, 1)
        return self._observations(), self._infos()

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        moves = np.zeros((1, self.inst.n_uav), dtype=np.int64)
        sched = np.zeros_like(moves)
        for u, a in enumerate(self.possible_agents):
            if a in actions:
                moves[0, u], sched[0, u] = np.asarray(actions[a], dtype=np.int64)[:2]
        self.state_, info = step(self.inst, self.state_, moves, sched)
        r = float(reward(self.inst, info)[0])
        done = self.state_.t > self.inst.horizon
        obs, infos = self._observations(), self._infos()
        rewards = {a: r for a in self.agents}
        terms = {a: done for a in self.agents}
        truncs = {a: False for a in self.agents}
        if done:
            self.agents = []
        return obs, rewards, terms, truncs, infos


def parallel_env(instance: Instance | str | Path | None = None) -> UAVAoIParallelEnv:
    """PettingZoo-style constructor."""
    return UAVAoIParallelEnv(instance)
