"""Every network of the DRL trainers, as plain `torch.nn.Module` classes: the DQN's Q network,
the PPO's actor-critic, the generalising policy's device attention.

This module imports torch at the top; the trainers (`aoibench.drl.dqn`, `aoibench.drl.ppo`)
import it inside the functions that build a network, so that ``import aoibench.drl`` and the
environments stay torch-free. The classes know nothing of instances or configs: each trainer's
builder (`dqn.build_qnet`, `ppo.build_agent`, `build_attention`) reads the sizes off its config
and instance.

Parameters are created in a fixed order (torso, then heads), so the same torch seed gives the
same weights, and their names are the state-dict keys of stored checkpoints: renaming an
attribute here makes every cached checkpoint unreadable.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from aoibench.drl.features import (
    DEVICE_FEATURES,
    LAYOUT_VERSION,
    MOVES,
    UAV_FEATURES,
    Tokens,
)

# ---------------------------------------------------------------------------------------------
# DQN


class QNet(nn.Module):
    """The DQN's Q network: a ReLU MLP torso and a joint, factored or shared head.

    `branches` are the sizes of the action components one pass chooses. Joint head
    (`joint=True`): one output per joint action, prod(branches). Otherwise one utility per
    action of every branch, [B, sum(branches)] in the action layout. With `dueling`, a value
    V(s) is added (joint: V + A - mean A; per branch: V / n_branches + A_b - mean A_b, so that
    the sum of the gathered utilities is V + the advantages). With `per_uav=U`, the input holds
    U blocks of `in_dim` features and the same network is applied to each (parameter sharing):
    the output is the U blocks of branch utilities side by side, [B, U * sum(branches)].
    """

    def __init__(self, in_dim: int, hidden: Sequence[int], branches: Sequence[int], *,
                 joint: bool, dueling: bool, per_uav: int | None = None) -> None:
        super().__init__()
        self.in_dim, self.branches = in_dim, list(branches)
        self.joint, self.per_uav = joint, per_uav
        layers: list[nn.Module] = []
        width = in_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.torso = nn.Sequential(*layers)
        out = int(np.prod(self.branches)) if joint else sum(self.branches)
        self.adv = nn.Linear(width, out)
        self.value = nn.Linear(width, 1) if dueling else None

    def _branches(self, a: torch.Tensor, v: torch.Tensor | None) -> torch.Tensor:
        if v is None:
            return a
        parts = torch.split(a, self.branches, dim=-1)
        share = v / len(self.branches)  # V shared out evenly: Q = sum of gathered utilities
        return torch.cat([share + p - p.mean(dim=-1, keepdim=True) for p in parts], dim=-1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Joint head: [B, prod(branches)] Q values. Factored / shared: branch utilities."""
        if self.per_uav is not None:
            x = x.reshape(x.shape[0] * self.per_uav, self.in_dim)
        h = self.torso(x)
        a = self.adv(h)
        v = self.value(h) if self.value is not None else None
        if self.joint:
            return a if v is None else v + a - a.mean(dim=1, keepdim=True)
        out = self._branches(a, v)
        if self.per_uav is not None:
            return out.reshape(-1, self.per_uav * sum(self.branches))
        return out


def joint_mask(flat_mask: np.ndarray | torch.Tensor, nvec: Sequence[int]
               ) -> np.ndarray | torch.Tensor:
    """Component masks [B, sum(nvec)] -> joint mask [B, prod(nvec)] (C order over components,
    as `numpy.ravel_multi_index`)."""
    offsets = np.concatenate([[0], np.cumsum(nvec)])
    m = flat_mask[:, offsets[0]:offsets[1]]
    for k in range(1, len(nvec)):
        c = flat_mask[:, offsets[k]:offsets[k + 1]]
        m = (m[:, :, None] & c[:, None, :]).reshape(m.shape[0], -1)
    return m


class QFunction:
    """Greedy actions, Q of taken actions and masked maxima of a `QNet`'s output (torch
    tensors): one joint Q per joint action (`joint`), or branch utilities of sizes `nvec`."""

    def __init__(self, joint: bool, nvec: Sequence[int]) -> None:
        self.joint = joint
        self.nvec = list(nvec)

    def _masked(self, q: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        if mask is None:
            return q
        if self.joint:
            mask = joint_mask(mask, self.nvec)
        return q.masked_fill(~mask, -1e9)

    def greedy(self, q: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """[B, K] component actions maximising Q over the (masked) actions."""
        q = self._masked(q, mask)
        if self.joint:
            idx = q.argmax(dim=1).cpu().numpy()
            return torch.as_tensor(np.stack(np.unravel_index(idx, self.nvec), axis=1))
        return torch.stack([p.argmax(dim=1) for p in torch.split(q, self.nvec, dim=1)], dim=1)

    def value_at(self, q: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Q(s, a) [B] of component actions [B, K]."""
        if self.joint:
            idx = torch.zeros(actions.shape[0], dtype=torch.int64, device=q.device)
            for k, n in enumerate(self.nvec):
                idx = idx * n + actions[:, k]
            return q.gather(1, idx[:, None])[:, 0]
        parts = torch.split(q, self.nvec, dim=1)
        return sum(p.gather(1, actions[:, k:k + 1])[:, 0] for k, p in enumerate(parts))

    def best(self, q: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """max_a Q(s, a) [B] over the (masked) actions."""
        q = self._masked(q, mask)
        if self.joint:
            return q.max(dim=1).values
        return sum(p.max(dim=1).values for p in torch.split(q, self.nvec, dim=1))


# ---------------------------------------------------------------------------------------------
# PPO


def ortho_linear(i: int, o: int, std: float = math.sqrt(2)) -> nn.Linear:
    """A linear layer with CleanRL's init: orthogonal weights of gain `std`, zero bias."""
    lin = nn.Linear(i, o)
    nn.init.orthogonal_(lin.weight, std)
    nn.init.constant_(lin.bias, 0.0)
    return lin


def tanh_mlp(in_dim: int, hidden: Sequence[int], out: int, std: float) -> nn.Sequential:
    """CleanRL's actor / critic MLP: tanh hidden layers, last layer of gain `std`."""
    mods: list[nn.Module] = []
    width = in_dim
    for h in hidden:
        mods += [ortho_linear(width, h), nn.Tanh()]
        width = h
    return nn.Sequential(*mods, ortho_linear(width, out, std))


@dataclass(frozen=True)
class FieldLayout:
    """Where the field head's inputs sit in the PPO observation (`features.field_inputs`, the
    layout of `features.geometry_observer`)."""

    n_uav: int
    """U: UAVs."""
    n_devices: int
    """D: devices."""
    directions: int
    """M: moves per UAV (the first M logits of each UAV's block are its moves)."""
    ages: slice
    """The D age features."""
    cover_at: int
    """Start of the U x D 'covered now' flags (the slot feature sits just before it)."""
    fuel_at: int
    """Start of the U fuel ratios; the U x M x D move distances follow them."""
    grid_scale: int
    """n - 1: the distances are stored divided by it."""
    weights: tuple[float, ...]
    """theta_d / max theta."""


class ActorCritic(nn.Module):
    """The PPO agent: actor (one logit per action of every component) and critic MLPs, and with
    a `field` layout the urgency network of the field head (`logits`)."""

    def __init__(self, in_dim: int, hidden: Sequence[int], n_logits: int,
                 field: FieldLayout | None = None) -> None:
        super().__init__()
        self.actor = tanh_mlp(in_dim, hidden, n_logits, 0.01)
        self.critic = tanh_mlp(in_dim, hidden, 1, 1.0)
        self.urgency = (nn.Sequential(ortho_linear(6, 32), nn.Tanh(), ortho_linear(32, 1, 0.01))
                        if field is not None else None)
        self.field = field
        # A plain attribute, not a buffer: it is not learned and stays out of the state dict
        # (the PPO trains on the CPU, so it never needs moving).
        self.theta = (torch.as_tensor(field.weights, dtype=torch.float32)
                      if field is not None else None)

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x)[:, 0]

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """[B, n_logits]. Field head: the move logit of UAV u adds -sum_d urgency(u, d) *
        (moves to device d's coverage after the move), with urgency(u, d) = g(age_d, theta_d,
        covered, moves now, t, fuel_u), one g for every device, so what it learns about
        ageing transfers between devices."""
        out = self.actor(x)
        if self.urgency is None or self.field is None or self.theta is None:
            return out
        f = self.field
        b, u, d, m = x.shape[0], f.n_uav, f.n_devices, f.directions
        cov, fuel = f.cover_at, f.fuel_at
        field = x[:, fuel + u:].reshape(b, u, m, d) * f.grid_scale
        feats = torch.stack([
            x[:, f.ages][:, None, :].expand(b, u, d), self.theta.expand(b, u, d),
            x[:, cov:cov + u * d].reshape(b, u, d), field[:, :, 0, :],
            x[:, cov - 1:cov, None].expand(b, u, d),
            x[:, fuel:fuel + u, None].expand(b, u, d)], dim=3)
        pull = -(self.urgency(feats)[..., 0][:, :, None, :] * field).sum(dim=3)  # [B, U, M]
        per = out.reshape(b, u, -1)
        per = torch.cat([per[:, :, :m] + pull, per[:, :, m:]], dim=2)
        return per.reshape(b, -1)

# ---------------------------------------------------------------------------------------------
# The generalising policy's device attention (`aoibench.drl.ppo_general`)
#
# Each row of `aoibench.drl.features.Tokens` (one UAV of one copy) is read the same way whatever
# the instance: its own vector is the query, the device tokens are keys and values, so the
# parameters depend on neither the grid, U nor D (the attention model of Kool et al. with the
# UAV as query, as APDT does for UAV data collection).
#
#     e_d   = MLP(device token d)                 [N, D, H]   (plus a learned "nothing" token)
#     q     = MLP(UAV vector)                     [N, H]
#     k, v  = W_kv e                              [N, D, H] each
#     c     = sum_d softmax_d(<W_c q, k_d> / sqrt H) v_d   what the UAV reads of the devices
#     h     = MLP([q, c])                         [N, H]
#     p_d   = softmax_d(<W_p h, k_d> / sqrt H)    a soft choice of target device
#     logit_v = b_v(h) + s(h) * sum_d p_d * (-delta_{d,v})  moves that close in on the target
#     V     = MLP([h, mean_d e_d])
#
# The pointer term ties each move's logit to what that move does for the devices the UAV attends
# to (`delta` is -1, 0 or +1 moves), so one learned preference over devices becomes a direction
# on any grid; `b_v(h)` learns what the pointer cannot say (hover, wait at the edge of coverage,
# head home). Masked moves get -inf. Everything is learned; there is no planner in it.


@dataclass(frozen=True)
class NetConfig:
    """What makes a checkpoint loadable: the layout and the network's shape."""

    hidden: int = 64
    """Width of every embedding and hidden layer."""
    layout: int = LAYOUT_VERSION
    """Observation and action layout (`aoibench.drl.features.LAYOUT_VERSION`)."""

    def identity(self) -> dict[str, int]:
        return {**asdict(self), "device_features": len(DEVICE_FEATURES),
                "uav_features": len(UAV_FEATURES), "moves": MOVES}


def _mlp(i: int, h: int, o: int, out_std: float = math.sqrt(2)) -> nn.Sequential:
    first, last = nn.Linear(i, h), nn.Linear(h, o)
    for lin, std in ((first, math.sqrt(2)), (last, out_std)):
        nn.init.orthogonal_(lin.weight, std)
        nn.init.zeros_(lin.bias)
    return nn.Sequential(first, nn.Tanh(), last)


class DeviceAttention(nn.Module):
    """Actor-critic over one batch of `Tokens` rows (module docstring)."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        h = cfg.hidden
        self.cfg = cfg
        self.dev_in = _mlp(len(DEVICE_FEATURES), h, h)
        self.uav_in = _mlp(len(UAV_FEATURES), h, h)
        self.null = nn.Parameter(torch.zeros(1, 1, h))
        self.kv = nn.Linear(h, 2 * h)  # keys shared by the context read and the pointer
        self.q_ctx = nn.Linear(h, h, bias=False)
        self.mix = _mlp(2 * h, h, h)
        self.q_ptr = nn.Linear(h, h, bias=False)
        self.move_bias = _mlp(h, h, MOVES, 0.01)
        self.pull_scale = nn.Linear(h, 1)
        nn.init.zeros_(self.pull_scale.weight)
        nn.init.constant_(self.pull_scale.bias, 1.0)
        self.critic = _mlp(2 * h, h, 1, 1.0)

    def forward(self, dev: torch.Tensor, delta: torch.Tensor, dev_mask: torch.Tensor,
                uav: torch.Tensor, move_mask: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """(masked move logits [N, MOVES], values [N])."""
        n = uav.shape[0]
        e = self.dev_in(dev)  # [N, D, H]
        e = torch.cat([self.null.expand(n, 1, -1), e], dim=1)  # the "nothing" token first
        valid = torch.cat([torch.ones(n, 1, dtype=torch.bool, device=uav.device), dev_mask], 1)
        delta = torch.cat([torch.zeros(n, 1, MOVES, device=uav.device), delta], dim=1)
        q = self.uav_in(uav)
        k, v = self.kv(e).chunk(2, dim=-1)  # [N, D + 1, H] each
        scale = 1.0 / math.sqrt(k.shape[-1])

        def attend(query: torch.Tensor) -> torch.Tensor:
            score = (query[:, None, :] * k).sum(-1) * scale
            return torch.softmax(score.masked_fill(~valid, -torch.inf), dim=1)  # [N, D + 1]

        ctx = (attend(self.q_ctx(q))[:, :, None] * v).sum(1)
        h = self.mix(torch.cat([q, ctx], dim=1))
        p = attend(self.q_ptr(h))  # the soft choice of target device
        pull = -(p[:, :, None] * delta).sum(dim=1)  # [N, MOVES]
        logits = self.move_bias(h) + nn.functional.softplus(self.pull_scale(h)) * 4.0 * pull
        logits = logits.masked_fill(~move_mask, -torch.inf)
        m = valid.to(e.dtype)[:, :, None]
        pooled = (e * m).sum(1) / m.sum(1)
        value = self.critic(torch.cat([h, pooled], dim=1))[:, 0]
        return logits, value

    def run(self, tok: Tokens, device: str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
        """Forward a numpy `Tokens` batch."""
        return self(*(torch.as_tensor(a, device=device) for a in (
            tok.dev, tok.delta, tok.dev_mask, tok.uav, tok.move_mask)))


def build_attention(cfg: NetConfig, seed: int) -> DeviceAttention:
    """A freshly initialised network; torch's global RNG is left as it was."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return DeviceAttention(cfg)
