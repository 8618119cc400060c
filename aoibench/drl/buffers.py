"""The experience stores of the DRL trainers (numpy only, no torch).

- `Replay`: the DQN's uniform replay of n-step transitions, a ring of fixed capacity.
- `NStep`: turns the vector env's one-step transitions into n-step ones for the replay.
- `Rollout`: one PPO rollout, `num_steps` x `num_envs` transitions, consumed by GAE and the
  update, then dropped (on-policy).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# ---------------------------------------------------------------------------------------------
# DQN: replay


class Replay:
    """Uniform replay of (obs, action, n-step return, next obs, done, next mask), numpy arrays."""

    def __init__(self, capacity: int, obs_dim: int, n_comp: int, mask_dim: int) -> None:
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.act = np.zeros((capacity, n_comp), dtype=np.int64)
        self.ret = np.zeros(capacity, dtype=np.float32)
        self.done = np.zeros(capacity, dtype=np.float32)
        self.next_mask = np.zeros((capacity, mask_dim), dtype=bool)
        self.capacity, self.size, self.pos = capacity, 0, 0

    def add(self, obs: np.ndarray, act: np.ndarray, ret: np.ndarray, next_obs: np.ndarray,
            done: np.ndarray, next_mask: np.ndarray) -> None:
        b = obs.shape[0]
        idx = (self.pos + np.arange(b)) % self.capacity
        self.obs[idx], self.act[idx], self.ret[idx] = obs, act, ret
        self.next_obs[idx], self.done[idx], self.next_mask[idx] = next_obs, done, next_mask
        self.pos = int((self.pos + b) % self.capacity)
        self.size = int(min(self.size + b, self.capacity))

    def sample(self, rng: np.random.Generator, batch: int) -> tuple[np.ndarray, ...]:
        i = rng.integers(0, self.size, size=batch)
        return (self.obs[i], self.act[i], self.ret[i], self.next_obs[i], self.done[i],
                self.next_mask[i])


class NStep:
    """n-step returns over a synchronous vector env (all copies end their episodes together).

    `push` takes one vector step and returns the transitions that became complete:
    (obs, action, sum_k gamma^k r_{t+k}, obs_{t+n}, done, mask_{t+n}). At the end of an
    episode the last n-1 steps are flushed with their shorter (terminal) returns.
    """

    def __init__(self, n: int, gamma: float) -> None:
        self.n, self.disc = n, gamma ** np.arange(n)
        self.pending: deque[tuple[np.ndarray, np.ndarray, np.ndarray]] = deque()

    def push(self, obs: np.ndarray, act: np.ndarray, rew: np.ndarray, next_obs: np.ndarray,
             done: bool, next_mask: np.ndarray) -> list[tuple[np.ndarray, ...]]:
        self.pending.append((obs, act, rew))
        out = []
        while self.pending and (done or len(self.pending) == self.n):
            ret = sum(self.disc[k] * self.pending[k][2] for k in range(len(self.pending)))
            o0, a0, _ = self.pending.popleft()
            out.append((o0, a0, ret, next_obs, np.full(len(o0), float(done)), next_mask))
        return out


# ---------------------------------------------------------------------------------------------
# PPO: rollout


@dataclass
class Rollout:
    """One rollout of `num_steps` x `num_envs` transitions (numpy, [S, B, ...])."""

    obs: np.ndarray
    """[S, B, obs_dim] float32 observations."""
    mask: np.ndarray
    """[S, B, sum(sizes)] bool: the actions the policy could take."""
    act: np.ndarray
    """[S, B, K] int64 component actions taken."""
    logp: np.ndarray
    """[S, B] float32 log pi(a|s) of the taken actions when they were sampled."""
    val: np.ndarray
    """[S, B] float32 V(s) of the critic then."""
    rew: np.ndarray
    """[S, B] float32 scaled rewards."""
    done: np.ndarray
    """[S, B] float32: 1 where the episode ended after this step."""
    last_val: np.ndarray
    """[B] float32 V of the observation after the last step (0 where it ended)."""

    @classmethod
    def zeros(cls, steps: int, copies: int, obs_dim: int, mask_dim: int, n_comp: int
              ) -> Rollout:
        """An empty rollout to fill step by step."""
        s, b = steps, copies
        return cls(np.zeros((s, b, obs_dim), np.float32), np.zeros((s, b, mask_dim), bool),
                   np.zeros((s, b, n_comp), np.int64), np.zeros((s, b), np.float32),
                   np.zeros((s, b), np.float32), np.zeros((s, b), np.float32),
                   np.zeros((s, b), np.float32), np.zeros(b, np.float32))

    def head(self, steps: int) -> Rollout:
        """The first `steps` slots (a rollout cut short; `last_val` is set by the caller)."""
        return Rollout(self.obs[:steps], self.mask[:steps], self.act[:steps], self.logp[:steps],
                       self.val[:steps], self.rew[:steps], self.done[:steps], self.last_val)


@dataclass
class TokenRollout:
    """What the distribution PPO's `play` records of one instance's copies, one entry per slot
    (token batches differ in their device count between instances, so they are not stacked)."""

    tokens: list[Any] = field(default_factory=list)  # aoibench.drl.features.Tokens of B*U rows
    action: list[np.ndarray] = field(default_factory=list)  # [B*U]
    logp: list[np.ndarray] = field(default_factory=list)  # [B*U]
    value: list[np.ndarray] = field(default_factory=list)  # [B*U]
    reward: list[np.ndarray] = field(default_factory=list)  # [B]

