"""Deep reinforcement learning for P1: the paper's MDP as Gymnasium / PettingZoo environments
over the core simulator, and the learners (the paper's DQN, a PPO).

- `aoibench.drl.env`: `UAVAoIEnv` (registered as ``aoibench/UAVAoI-v0``), the batched
  `VecUAVEnv`, `JointDiscreteAction` (for libraries that need a Discrete action space).
- `aoibench.drl.pettingzoo_env`: `UAVAoIParallelEnv`, one agent per UAV.
- `aoibench.drl.dqn`, `aoibench.drl.ppo`: one algorithm each, top to bottom (config, trainer,
  greedy rollout; the DQN's checkpoint loading); `aoibench.drl.nets` (their networks),
  `aoibench.drl.buffers` (replay, n-step, rollout), `aoibench.drl.training` (what every trainer
  shares: result, curves, thread scoping), `aoibench.drl.losses` (GAE and the clipped PPO loss
  of both PPOs), `aoibench.drl.features` (observations).
- `aoibench.drl.checkpoint`: generic checkpoint I/O and refusals, the solvers' cache paths.
- `aoibench.drl.memory`: the per-instance trainers' peak-memory estimates.
- `aoibench.drl.ppo_general`: the PPO trained once over an instance distribution (its device
  tokens in `aoibench.drl.features`, its device attention in `aoibench.drl.nets`, its decoding,
  shared with the `ppo-general` solver, in `aoibench.drl.decode`, its training stream in
  `aoibench.drl.data`).

``import aoibench.drl`` registers ``aoibench/UAVAoI-v0`` with Gymnasium by entry-point string,
so the environment module loads at `gym.make` time (and torch only with a learner).
"""

from __future__ import annotations

ENV_ID = "aoibench/UAVAoI-v0"
ENTRY_POINT = "aoibench.drl.env:UAVAoIEnv"


def register_envs() -> None:
    """Register ``aoibench/UAVAoI-v0`` with Gymnasium; harmless when already registered."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point=ENTRY_POINT)


register_envs()
