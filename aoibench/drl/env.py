"""The paper's MDP as Gymnasium environments over the core simulator (no second copy of the rules).

- `UAVAoIEnv`: one copy, a `gymnasium.Env`, registered as ``aoibench/UAVAoI-v0``.
- `VecUAVEnv`: many copies stepped at once by one call of `aoibench.problem.simulator.step`
  (numpy over the batch, no Python loop per copy), a `gymnasium.vector.VectorEnv`, for training.

State (paper Sec. III-A, normalised to [-1, 1]; `aoibench.drl.features.encode`, where every
observation encoder lives), one float32 vector per copy, in this order:
  per UAV u: x_u, y_u = column / (n-1), row / (n-1) of its cell           (2U)
  per UAV u: Delta_u = (e_u - reserve(cell_u)) / e_max, the battery margin  (U)
  per UAV u: returning, landed flags (the simulator's mode, beyond the paper) (2U)
  per device d: 1 - exp(-(A_d - 1) / tau), tau = D / U (see `age_features`)   (D)
  slot fraction (t - 1) / T (beyond the paper: the horizon is finite, so Q depends on it) (1)
Action: `MultiDiscrete([directions, D + 1] * U)` laid out (move_1, sched_1, move_2, sched_2, ...)
as in docs/problem.md §2. Reward: the paper's Eq. (7) summed over UAVs,
``-sum_d theta_d A_d(t) - z * (number of schedules outside coverage)``, i.e. `StepInfo`'s
`weighted_age` and `out_of_coverage`. An episode is the instance horizon: after T slots it
terminates (the slot fraction is part of the state, so this is a true terminal).

Masks (`info["action_mask"]`, one int8 array per action component; `UAVAoIEnv.action_masks()`,
the same as one flat bool array, for sb3-contrib's `MaskablePPO`): a move that would leave the
grid is masked (it would be flown as a hover, so it is never useful; with 5 directions the
diagonals are not in the action space at all). Every schedule is a legal action (a schedule
outside coverage is what the penalty z is for), so schedule masks are all ones; `info["covered"]`
tells which devices each UAV covers for users who also want to mask those.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from aoibench.drl.features import encode, move_masks
from aoibench.problem import (
    Instance,
    SimState,
    StepInfo,
    initial_state,
    load_instance,
    parse_instance,
    step,
)

ENV_ID = "aoibench/UAVAoI-v0"


def resolve_instance(instance: Instance | str | Path | None) -> Instance:
    """An `Instance`, a path to an instance YAML, or None for docs/problem.md §6's defaults."""
    if instance is None:
        return parse_instance({}, default_name="default")
    if isinstance(instance, Instance):
        return instance
    return load_instance(instance)


@dataclass(frozen=True)
class Layout:
    """Sizes of the observation and action vectors of one instance."""

    n_uav: int
    n_devices: int
    directions: int

    @property
    def obs_dim(self) -> int:
        return 5 * self.n_uav + self.n_devices + 1  # `features.encode_dim`

    @property
    def nvec(self) -> np.ndarray:
        """Sizes of the action components (move_1, sched_1, move_2, sched_2, ...)."""
        return np.array([self.directions, self.n_devices + 1] * self.n_uav, dtype=np.int64)

    @staticmethod
    def of(inst: Instance) -> Layout:
        return Layout(inst.n_uav, inst.n_devices, inst.directions)


def action_masks(inst: Instance, state: SimState) -> np.ndarray:
    """[B, sum(nvec)] flat mask over the action components (move masks, then all-ones schedule
    masks, per UAV, in the action layout)."""
    mm = move_masks(inst, state)
    sm = np.ones((state.batch, inst.n_uav, inst.n_devices + 1), dtype=bool)
    return np.concatenate([mm, sm], axis=2).reshape(state.batch, -1)


def reward(inst: Instance, info: StepInfo) -> np.ndarray:
    """The paper's reward of one slot, [B] float: -weighted age - z * out-of-coverage schedules."""
    return -(info.weighted_age + inst.penalty_z * info.out_of_coverage.sum(axis=1))


def split_actions(inst: Instance, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[B, 2U] actions in the component layout -> (moves [B, U], schedule [B, U])."""
    a = np.asarray(actions, dtype=np.int64).reshape(-1, inst.n_uav, 2)
    return a[:, :, 0], a[:, :, 1]


def join_actions(moves: np.ndarray, schedule: np.ndarray) -> np.ndarray:
    """(moves [B, U], schedule [B, U]) -> [B, 2U] in the component layout."""
    return np.stack([moves, schedule], axis=2).reshape(moves.shape[0], -1)


def _spaces(inst: Instance) -> tuple[spaces.Box, spaces.MultiDiscrete]:
    lay = Layout.of(inst)
    obs = spaces.Box(-1.0, 1.0, shape=(lay.obs_dim,), dtype=np.float32)
    return obs, spaces.MultiDiscrete(lay.nvec)


class UAVAoIEnv(gym.Env):
    """One copy of the paper's MDP on an instance (the defaults of docs/problem.md §6 when
    `instance` is None)."""

    metadata = {"render_modes": ["ansi"], "render_fps": 1}

    def __init__(self, instance: Instance | str | Path | None = None,
                 render_mode: str | None = None) -> None:
        self.inst = resolve_instance(instance)
        self.layout = Layout.of(self.inst)
        self.observation_space, self.action_space = _spaces(self.inst)
        self.render_mode = render_mode
        self.state = initial_state(self.inst, 1)

    def _info(self, step_info: StepInfo | None) -> dict[str, Any]:
        flat = action_masks(self.inst, self.state)[0]
        parts = np.split(flat, np.cumsum(self.layout.nvec)[:-1])
        info: dict[str, Any] = {
            "action_mask": tuple(p.astype(np.int8) for p in parts),
            "covered": self.inst.tables.cover[self.state.pos[0]].copy(),
            "t": self.state.t,
        }
        if step_info is not None:
            info["weighted_age"] = float(step_info.weighted_age[0])
            info["out_of_coverage"] = int(step_info.out_of_coverage[0].sum())
        return info

    def action_masks(self) -> np.ndarray:
        """The mask of the current state as one flat bool array over sum(nvec) (each
        component's mask in the action layout): sb3-contrib's convention, so `MaskablePPO`
        trains on this env as it is. `info["action_mask"]` holds the same, split per
        component."""
        return action_masks(self.inst, self.state)[0]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)  # the MDP is deterministic; the seed only seeds np_random
        self.state = initial_state(self.inst, 1)
        return encode(self.inst, self.state)[0], self._info(None)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.state.t > self.inst.horizon:
            raise RuntimeError("step() after the episode ended; call reset()")
        moves, sched = split_actions(self.inst, action)
        self.state, info = step(self.inst, self.state, moves, sched)
        r = float(reward(self.inst, info)[0])
        done = self.state.t > self.inst.horizon
        return encode(self.inst, self.state)[0], r, done, False, self._info(info)

    def render(self) -> str | None:
        if self.render_mode != "ansi":
            return None
        s = self.state
        cells = [self.inst.cell_of(k) for k in s.pos[0]]
        return (f"t={s.t} cells={cells} energy={s.energy[0].tolist()} "
                f"mode={s.mode[0].tolist()} age={s.age[0].tolist()}")


class VecUAVEnv(VectorEnv):
    """`num_envs` copies of `UAVAoIEnv` stepped by one batched simulator call.

    All copies start together and end together (every episode lasts T slots), so autoreset is
    SAME_STEP: the step that ends the episodes returns the observations of the new episodes and
    puts the last ones in ``info["final_obs"]`` (with ``info["_final_obs"]``, Gymnasium's
    convention). ``info["action_mask"]`` is the flat [num_envs, sum(nvec)] mask of the state the
    returned observation describes.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, instance: Instance | str | Path | None = None, num_envs: int = 16) -> None:
        self.inst = resolve_instance(instance)
        self.layout = Layout.of(self.inst)
        self.num_envs = int(num_envs)
        self.single_observation_space, self.single_action_space = _spaces(self.inst)
        self.observation_space = spaces.Box(
            -1.0, 1.0, shape=(self.num_envs, self.layout.obs_dim), dtype=np.float32
        )
        self.action_space = spaces.MultiDiscrete(np.tile(self.layout.nvec, (self.num_envs, 1)))
        self.state = initial_state(self.inst, self.num_envs)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(seed)
        self.state = initial_state(self.inst, self.num_envs)
        return encode(self.inst, self.state), {"action_mask": action_masks(self.inst, self.state)}

    def step_state(self, actions: np.ndarray) -> tuple[SimState, StepInfo, np.ndarray]:
        """Step every copy without autoreset: (next state, step info, reward [B])."""
        moves, sched = split_actions(self.inst, actions)
        self.state, info = step(self.inst, self.state, moves, sched)
        return self.state, info, reward(self.inst, info)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                 np.ndarray, dict[str, Any]]:
        _, info, r = self.step_state(actions)
        obs = encode(self.inst, self.state)
        b = self.num_envs
        done = self.state.t > self.inst.horizon
        out: dict[str, Any] = {
            "weighted_age": info.weighted_age,
            "out_of_coverage": info.out_of_coverage.sum(axis=1),
        }
        if done:
            out["final_obs"] = obs
            out["_final_obs"] = np.ones(b, dtype=bool)
            self.state = initial_state(self.inst, b)
            obs = encode(self.inst, self.state)
        out["action_mask"] = action_masks(self.inst, self.state)
        return obs, r.astype(np.float64), np.full(b, done), np.zeros(b, dtype=bool), out


class JointDiscreteAction(gym.ActionWrapper):
    """The joint action as one `Discrete(prod(nvec))` index (C order over the components), for
    libraries whose DQN needs a Discrete action space (Stable-Baselines3). Only for small
    action spaces (U <= 2 with few devices)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.nvec = [int(x) for x in env.action_space.nvec]
        self.action_space = spaces.Discrete(int(np.prod(self.nvec)))

    def action(self, action: Any) -> np.ndarray:
        return np.array(np.unravel_index(int(action), self.nvec), dtype=np.int64)


def register() -> None:
    """Register ``aoibench/UAVAoI-v0`` with Gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="aoibench.drl.env:UAVAoIEnv")


register()
