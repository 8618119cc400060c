"""Peak-memory estimates of the per-instance trainers (`aoibench.drl.dqn`, `aoibench.drl.ppo`),
from the sizes alone: no table is built, so a solver can refuse an instance (`n/a` with the
estimate) before it allocates anything. The interpreter and torch are
`aoibench.solvers.drl_base.BASE_MB`; these count the run's own arrays.
"""

from __future__ import annotations

from typing import Any

from aoibench.problem import Instance

MB = 1 << 20
PER_DEVICE_F64 = 6 * 8  # bytes of one UAV's per-device features as the float64 stack builds them
FIELD_ROW_BYTES = 400  # field head activations kept for backward, per UAV x device of a row
DEFAULT_ENVS = 64  # the PPO's copies when num_envs is None and they fit `rollout_mb`


def dqn_bytes(inst: Instance, cfg: Any) -> int:
    """Peak bytes of a DQN run of a resolved `DqnConfig`: the replay (obs, next obs, masks,
    actions), the per-instance geometry ([C, D] tables and the [n, n, D] work arrays of their
    build), the per-step features of `num_envs` copies and one sampled minibatch."""
    c, d, u = inst.n_cells, inst.n_devices, inst.n_uav
    dim, sizes = cfg.obs_dim(inst), cfg.action_sizes(inst)
    per_transition = 8 * dim + int(sum(sizes)) + 8 * len(sizes) + 8
    replay = (cfg.buffer_size or 1) * per_transition
    geometry = c * d * (1 + 8 + 24 + 16)  # cover; cover_geometry; features; its build arrays
    b = cfg.num_envs
    feats = 4 * b * u * d * PER_DEVICE_F64 + (cfg.n_step + 2) * b * 4 * dim
    batch = 2 * (cfg.batch_size or 128) * per_transition
    return int(replay + geometry + feats + batch)


def ppo_sample_bytes(inst: Instance, cfg: Any) -> int:
    """Bytes one PPO transition costs at the update's peak: its stored observation, mask,
    actions and scalars, plus its share of one minibatch (the gathered observations and, with
    the field head, the activations autograd keeps)."""
    dim, sizes = cfg.obs_dim(inst), cfg.action_sizes(inst)
    stored = 4 * dim + sum(sizes) + 8 * len(sizes) + 20
    row = 4 * dim + (FIELD_ROW_BYTES * inst.n_uav * inst.n_devices if cfg.head == "field" else 0)
    return int(stored + row // max(cfg.num_minibatches, 1)) + 1


def ppo_bytes(inst: Instance, cfg: Any) -> int:
    """Peak bytes of a PPO run of a resolved `PpoConfig`: the rollout and its update, the
    observer's tables (float32 offsets and field, and the float64 arrays they are built from),
    the per-instance geometry and one collection step of `num_envs` copies."""
    c, d, m = inst.n_cells, inst.n_devices, inst.directions
    envs, steps = cfg.num_envs or DEFAULT_ENVS, cfg.num_steps or inst.horizon
    rollout = envs * steps * ppo_sample_bytes(inst, cfg)
    geometry = c * d * (1 + 8 + 16 + 8)  # cover; cover_geometry; its build arrays; nearest
    observer = 0
    if cfg.features == "geometry":
        fm = m if cfg.head == "field" else 0
        observer = 4 * c * d * (2 + fm) + 8 * c * d * (3 + 2 * fm)
    step = envs * (8 * cfg.obs_dim(inst) + FIELD_ROW_BYTES // 4 * inst.n_uav * d)
    return int(rollout + geometry + observer + step)
