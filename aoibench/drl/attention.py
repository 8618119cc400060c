"""The device-attention actor-critic of the generalising policy (torch; imported lazily).

Each row of `aoibench.drl.tokens.Tokens` (one UAV of one copy) is read the same way whatever
the instance: its own vector is the query, the device tokens are keys and values, so the
parameters depend on neither the grid, U nor D (the attention model of Kool et al. with the
UAV as query, as APDT does for UAV data collection).

    e_d   = MLP(device token d)                 [N, D, H]   (plus a learned "nothing" token)
    q     = MLP(UAV vector)                     [N, H]
    k, v  = W_kv e                              [N, D, H] each
    c     = sum_d softmax_d(<W_c q, k_d> / sqrt H) v_d   what the UAV reads of the devices
    h     = MLP([q, c])                         [N, H]
    p_d   = softmax_d(<W_p h, k_d> / sqrt H)    a soft choice of target device
    logit_v = b_v(h) + s(h) * sum_d p_d * (-delta_{d,v})  moves that close in on the target
    V     = MLP([h, mean_d e_d])

The pointer term ties each move's logit to what that move does for the devices the UAV attends
to (`delta` is -1, 0 or +1 moves), so one learned preference over devices becomes a direction
on any grid; `b_v(h)` learns what the pointer cannot say (hover, wait at the edge of coverage,
head home). Masked moves get -inf. Everything is learned; there is no planner in it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from aoibench.drl.tokens import DEVICE_FEATURES, LAYOUT_VERSION, MOVES, UAV_FEATURES, Tokens


@dataclass(frozen=True)
class NetConfig:
    """What makes a checkpoint loadable: the layout and the network's shape."""

    hidden: int = 64
    """Width of every embedding and hidden layer."""
    layout: int = LAYOUT_VERSION
    """Observation and action layout (`aoibench.drl.tokens.LAYOUT_VERSION`)."""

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


def build(cfg: NetConfig, seed: int) -> DeviceAttention:
    """A freshly initialised network; torch's global RNG is left as it was."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return DeviceAttention(cfg)
