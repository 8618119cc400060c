"""Deep reinforcement learning for P1: the paper's MDP as Gymnasium / PettingZoo environments
over the core simulator, and the paper's DQN.

- `aoibench.drl.env`: `UAVAoIEnv` (registered as ``aoibench/UAVAoI-v0``), the batched
  `VecUAVEnv`, `JointDiscreteAction` (for libraries that need a Discrete action space).
- `aoibench.drl.pettingzoo_env`: `UAVAoIParallelEnv`, one agent per UAV.
- `aoibench.drl.dqn`: `DqnConfig`, `train`, greedy rollouts.
- `aoibench.drl.checkpoint`: saving / loading / refusing checkpoints, the solver's cache.

Nothing is imported here: gymnasium, pettingzoo and torch load only with the module that needs
them (``import aoibench.drl.env`` registers the Gymnasium id).
"""
