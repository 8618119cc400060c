"""What both PPOs (`aoibench.drl.ppo`, `aoibench.drl.ppo_general`) compute the same way: GAE(lambda)
advantages, the clipped surrogate + value + entropy loss, and one clipped Adam step; and the
per-instance PPO's masked factored categorical (log-probabilities, entropy, sampling).

numpy only at import; torch is imported inside the functions.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from aoibench.drl.training import gumbel_argmax

if TYPE_CHECKING:
    import torch


def gae(rew: np.ndarray, val: np.ndarray, last_val: np.ndarray, gamma: float, lam: float,
        done: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(advantages, returns) [S, ...] by GAE(lambda) of rewards and values [S, ...], bootstrapped
    after the last step by `last_val` (zeros: the episode ends there) and cut where `done` [S,
    ...] is 1 (None: no episode ends inside the rollout). Advantages have `val`'s dtype; the
    running sum starts in `last_val`'s."""
    s = rew.shape[0]
    adv = np.zeros_like(val)
    last = np.zeros_like(last_val)
    for t in reversed(range(s)):
        nxt = last_val if t == s - 1 else val[t + 1]
        live = 1.0 if done is None else 1.0 - done[t]
        delta = rew[t] + gamma * nxt * live - val[t]
        last = delta + gamma * lam * live * last
        adv[t] = last
    return adv, adv + val


def clipped_loss(new_logp: torch.Tensor, old_logp: torch.Tensor, adv: torch.Tensor,
                 value: torch.Tensor, ret: torch.Tensor, entropy: torch.Tensor, *,
                 clip_coef: float, ent_coef: float, vf_coef: float
                 ) -> tuple[torch.Tensor, float, float]:
    """(loss, approx_kl, value_loss) of one minibatch: PPO's clipped surrogate on advantages
    normalised over the minibatch, plus `vf_coef` x the halved squared value error, less
    `ent_coef` x the mean entropy. approx_kl is the (r - 1) - log r estimator."""
    import torch

    log_ratio = new_logp - old_logp
    ratio = log_ratio.exp()
    a = (adv - adv.mean()) / (adv.std() + 1e-8)
    pg = torch.max(-a * ratio, -a * ratio.clamp(1 - clip_coef, 1 + clip_coef))
    v_loss = 0.5 * ((value - ret) ** 2).mean()
    loss = pg.mean() - ent_coef * entropy.mean() + vf_coef * v_loss
    with torch.no_grad():
        kl = float(((ratio - 1) - log_ratio).mean())
    return loss, kl, float(v_loss.detach())


def clipped_step(opt: torch.optim.Optimizer, loss: torch.Tensor, net: torch.nn.Module,
                 max_grad_norm: float) -> None:
    """One optimiser step on `loss` with the gradient norm clipped at `max_grad_norm`."""
    import torch

    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), max_grad_norm)
    opt.step()


def masked_entropy(logp: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Entropy [N] of log-probabilities [N, M] over the valid actions of `mask` only."""
    import torch

    # Masked actions have log-probability -inf: zero them before the product, or their
    # 0 * -inf poisons the gradient with NaN.
    safe = torch.where(mask, logp, torch.zeros_like(logp))
    return -(safe.exp() * safe * mask).sum(1)


# ---------------------------------------------------------------------------------------------
# The masked factored categorical (one categorical per action component)


def masked_log_probs(logits: torch.Tensor, mask: torch.Tensor, sizes: list[int]
                     ) -> list[torch.Tensor]:
    """Per component, log-softmax of the logits with invalid actions at -inf."""
    import torch

    masked = logits.masked_fill(~mask, -torch.inf)
    return [torch.log_softmax(p, dim=1) for p in torch.split(masked, sizes, dim=1)]


def logp_entropy(logp: list[torch.Tensor], mask: torch.Tensor, sizes: list[int],
                 actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Joint log pi(a|s) [B] of component actions [B, K] and the summed entropy [B] (over the
    valid actions only: 0 * -inf is taken as 0)."""
    import torch

    lp = sum(p.gather(1, actions[:, k:k + 1])[:, 0] for k, p in enumerate(logp))
    ent = 0.0
    for p, m in zip(logp, torch.split(mask, sizes, dim=1), strict=True):
        safe = torch.where(m, p, torch.zeros_like(p))  # no -inf reaches the product's gradient
        ent = ent - torch.where(m, safe.exp() * safe, torch.zeros_like(p)).sum(dim=1)
    return lp, ent


def sample(logp: list[torch.Tensor], rng: np.random.Generator | None) -> np.ndarray:
    """[B, K] actions: Gumbel-max with numpy noise (argmax when `rng` is None). A masked action
    has log-probability -inf and is never chosen."""
    out = [gumbel_argmax(p.detach().cpu().numpy(), rng) for p in logp]
    return np.stack(out, axis=1).astype(np.int64)
