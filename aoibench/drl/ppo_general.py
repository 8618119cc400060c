"""PPO over a distribution of instances: one policy for instances it has never seen, in one file.

The loop, top to bottom (CleanRL's ppo.py, with what changes when every rollout holds other
instances): draw `instances` new instances from the train split (`aoibench.drl.data`: never a
validation or test one, their hashes kept), `copies` copies each, a share with exploring starts;
play them together to their horizons (`play`: each slot one batched simulator call per instance
and one forward of the device-attention network over the tokens of all of them); each UAV
samples its move and serves its covered device of largest theta*A (the rule schedule of
`dqn`/`ppo`). Rewards: minus the slot's mean weighted age over sum theta and A_max, shared by a
copy's UAVs (one scale for every size); GAE(lambda) per UAV (shared weights, the team reward, as
in MAPPO); `epochs` passes of the clipped surrogate + value loss + entropy bonus. Every
`eval_every_s` seconds the greedy policy is scored on the validation split (the curve, with its
ratio to `greedy-max-age` as a yardstick); every `save_every_s` seconds and at the end a
checkpoint (weights, optimizer, RNG state, stream position, curve, drawn hashes) is written
atomically, so a killed run resumes where it stands.

Budget-true: it stops at `time_limit_s` of training time (summed over resumes) or `total_steps`
copy-slots. With `total_steps` and a seed a run is reproducible on one machine: every draw comes
from `numpy.random.default_rng` state saved in the checkpoint; torch only does arithmetic.
"""

from __future__ import annotations

import json
import math
import resource
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from aoibench.drl.buffers import TokenRollout
from aoibench.drl.data import draw_train, held_out_hashes, trained_candidates
from aoibench.drl.decode import greedy_scores, play
from aoibench.drl.features import MOVES, stack
from aoibench.drl.losses import clipped_loss, clipped_step, gae, masked_entropy
from aoibench.drl.nets import DeviceAttention, NetConfig, build_attention
from aoibench.drl.training import (
    TrainResult,
    start_states,
    torch_threads,
    write_curve,
)
from aoibench.fileio import atomic_write_with
from aoibench.problem import InputError, Instance
from aoibench.problem.distribution import Distribution

FORMAT = "aoibench-ppo-general/1"


@dataclass(frozen=True)
class GeneralConfig:
    """Every knob of the distribution PPO (the network's shape is `net`)."""

    net: NetConfig = field(default_factory=NetConfig)
    """The network (what a checkpoint must match to load)."""
    instances: int = 8
    """Instances drawn from the train split per rollout."""
    copies: int = 24
    """Copies of each instance played per rollout."""
    random_starts: float = 0.25
    """Share of copies that start at a random cell with random ages (exploring starts)."""
    reward_scale: float = 0.1
    """Factor on the reward (minus the slot's mean weighted age over A_max)."""
    lr: float = 3e-4
    """Adam learning rate."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """lambda of generalised advantage estimation."""
    epochs: int = 2
    """Passes over each rollout."""
    minibatch: int = 4096
    """Rows (UAV-slots) per minibatch."""
    clip_coef: float = 0.2
    """Clip range of the probability ratio."""
    ent_coef: float = 0.01
    """Weight of the entropy bonus."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    max_grad_norm: float = 0.5
    """Clip the gradient norm at this value."""
    total_steps: int | None = None
    """Cap on environment transitions (copy-slots); None: train until the time limit."""
    val_count: int = 16
    """Validation instances evaluated (the first of the split)."""
    eval_every_s: float = 120.0
    """Seconds of training between validation evaluations."""
    save_every_s: float = 120.0
    """Seconds of training between checkpoints."""
    sequential: bool = True
    """Twin UAVs choose in turn in the training rollouts, as the solver decodes (`break_ties`)."""
    threads: int = 1
    """torch.set_num_threads while training."""

    def check(self) -> None:
        for name in ("instances", "copies", "epochs", "minibatch", "val_count", "threads"):
            if getattr(self, name) < 1:
                raise InputError(f"{name} must be >= 1", field=name)
        if self.total_steps is not None and self.total_steps < 1:
            raise InputError("total_steps must be >= 1", field="total_steps")
        if not 0.0 <= self.random_starts <= 1.0:
            raise InputError("random_starts must be in [0, 1]", field="random_starts")
        if self.net.hidden < 1:
            raise InputError("hidden must be >= 1", field="hidden")

    def identity(self) -> dict[str, Any]:
        """What a resumed run must match (everything that shapes the weights)."""
        d = asdict(self)
        for k in ("threads", "eval_every_s", "save_every_s", "total_steps", "val_count"):
            d.pop(k)
        return d


def rollout_gae(buf: TokenRollout, n_uav: int, gamma: float, lam: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """(advantages, returns) [T * B * U] of one instance's copies (`losses.gae`; the team
    reward per UAV, the episode ends at T)."""
    val = np.stack(buf.value)  # [T, B*U]
    rew = np.repeat(np.stack(buf.reward), n_uav, axis=1)
    adv, ret = gae(rew, val, np.zeros(val.shape[1]), gamma, lam)
    return adv.reshape(-1), ret.reshape(-1)


def update(net: DeviceAttention, opt: torch.optim.Optimizer, cfg: GeneralConfig,
           insts: Sequence[Instance], buffers: list[TokenRollout], rng: np.random.Generator
           ) -> dict[str, float]:
    """`epochs` passes of the clipped PPO loss over shuffled minibatches of every row."""
    tok = stack([t for b in buffers for t in b.tokens])
    pairs = [rollout_gae(b, i.n_uav, cfg.gamma, cfg.gae_lambda)
             for i, b in zip(insts, buffers, strict=True)]
    adv, ret = [p[0] for p in pairs], [p[1] for p in pairs]
    data = {
        "dev": tok.dev, "delta": tok.delta, "dev_mask": tok.dev_mask, "uav": tok.uav,
        "move_mask": tok.move_mask,
        "act": np.concatenate([a for b in buffers for a in b.action]),
        "logp": np.concatenate([a for b in buffers for a in b.logp]),
        "adv": np.concatenate(adv).astype(np.float32), "ret": np.concatenate(ret).astype(
            np.float32),
    }
    t = {k: torch.as_tensor(v) for k, v in data.items()}
    n = len(data["act"])
    mb = min(cfg.minibatch, n)
    updates, kl, ent_mean, v_mean = 0, 0.0, 0.0, 0.0
    for _ in range(cfg.epochs):
        order = rng.permutation(n)
        for s in range(0, n - mb + 1, mb):
            i = torch.as_tensor(order[s:s + mb])
            logits, value = net(t["dev"][i], t["delta"][i], t["dev_mask"][i], t["uav"][i],
                                t["move_mask"][i])
            logp_all = torch.log_softmax(logits, dim=1)
            new = logp_all.gather(1, t["act"][i][:, None])[:, 0]
            ent = masked_entropy(logp_all, t["move_mask"][i])
            loss, kl, v_mean = clipped_loss(new, t["logp"][i], t["adv"][i], value, t["ret"][i],
                                            ent, clip_coef=cfg.clip_coef,
                                            ent_coef=cfg.ent_coef, vf_coef=cfg.vf_coef)
            clipped_step(opt, loss, net, cfg.max_grad_norm)
            updates += 1
            ent_mean = float(ent.detach().mean())
    return {"updates": updates, "approx_kl": kl, "entropy": ent_mean, "value_loss": v_mean}


# ---------------------------------------------------------------------------------------------
# Checkpoints (plain data: read back with weights_only=True)


def save(path: Path, blob: dict[str, Any]) -> None:
    atomic_write_with(path, lambda tmp: torch.save(blob, tmp))


RETRAIN = ("retrain it with `make train-general` (or `aoibench train --distribution uav-mixed "
           "--out PATH`)")


def load(path: str | Path, net_cfg: NetConfig | None = None) -> dict[str, Any]:
    """A checkpoint of this format whose token layout this code reads (`LAYOUT_VERSION`, the
    feature and move counts), any network width; with `net_cfg` (a resumed run) also refuse
    one of another network. Refusals say how to retrain."""
    from aoibench.drl.checkpoint import read_checkpoint_file

    src = str(path)
    blob = read_checkpoint_file(path, fmt=FORMAT)
    net = blob.get("net")
    want = {k: v for k, v in NetConfig().identity().items() if k != "hidden"}
    have = {k: net.get(k) for k in want} if isinstance(net, dict) else None
    if have != want:
        raise InputError(f"checkpoint has token layout {have}, this code reads {want} "
                         f"(`aoibench.drl.features.LAYOUT_VERSION`); {RETRAIN}", source=src)
    hidden = net.get("hidden")
    if not isinstance(hidden, int) or isinstance(hidden, bool) or hidden < 1:
        raise InputError(f"checkpoint has no valid network width (hidden {hidden!r}); {RETRAIN}",
                         source=src)
    if net_cfg is not None and net != net_cfg.identity():
        raise InputError(f"checkpoint has network {net}, this run trains {net_cfg.identity()};"
                         " give another --out or remove it", source=src)
    return blob


def net_config(blob: dict[str, Any]) -> NetConfig:
    """The network config a checkpoint (`load`ed) records."""
    return NetConfig(hidden=int(blob["net"]["hidden"]), layout=int(blob["net"]["layout"]))


def net_from(blob: dict[str, Any]) -> DeviceAttention:
    """The network of a `load`ed checkpoint, its shape read from the file, in eval mode."""
    net = build_attention(net_config(blob), 0)
    net.load_state_dict(blob["state_dict"])
    return net.eval()


# ---------------------------------------------------------------------------------------------
# Training


CURVE_FIELDS = ("iteration", "env_steps", "updates", "train_s", "val_weighted_aoi",
                "val_ratio_to_greedy", "entropy", "approx_kl", "value_loss")


def train(dist: Distribution, out: Path, cfg: GeneralConfig | None = None, *, seed: int = 0,
          time_limit_s: float | None = None,
          on_progress: Callable[[dict[str, Any]], None] | None = None,
          reference: Callable[[Instance], float] | None = None) -> TrainResult[GeneralConfig]:
    """Train over `dist`'s train split until the budget; resume from `out` when it holds a
    checkpoint of the same config, distribution and seed. Writes `out` and `out`.curve.csv.
    `reference(inst)` (a planner's weighted AoI; the CLI passes greedy-max-age's) is the
    validation curve's yardstick; None reports ratios to the untrained policy."""
    cfg = cfg or GeneralConfig()
    cfg.check()
    if time_limit_s is None and cfg.total_steps is None:
        raise InputError("training needs a time limit or total_steps", field="--time-limit")
    with torch_threads(cfg.threads):
        return _train(dist, Path(out), cfg, seed, time_limit_s, on_progress, reference)


def _train(dist: Distribution, out: Path, cfg: GeneralConfig, seed: int,
           time_limit_s: float | None, on_progress: Callable[[dict[str, Any]], None] | None,
           reference: Callable[[Instance], float] | None) -> TrainResult[GeneralConfig]:
    run_id = {"config": cfg.identity(), "distribution": dist.spec.model_dump(), "seed": seed}
    # The solver's decoding: each UAV reads the devices it would at inference.
    k = trained_candidates(run_id["distribution"])
    val = [dist.instance("validation", i) for i in range(cfg.val_count)]
    net = build_attention(cfg.net, seed)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, eps=1e-5)
    rng = np.random.default_rng(seed)
    st: dict[str, Any] = {"iteration": 0, "env_steps": 0, "updates": 0, "train_s": 0.0,
                          "next_index": 0}
    curve: list[dict[str, Any]] = []
    drawn: list[str] = []
    if out.exists():  # resume
        blob = load(out, cfg.net)
        if json.loads(json.dumps(run_id)) != blob.get("run"):
            raise InputError("holds a checkpoint of another config, distribution or seed; "
                             "give another --out or remove it", source=str(out))
        net.load_state_dict(blob["state_dict"])
        opt.load_state_dict(blob["optimizer"])
        rng.bit_generator.state = blob["rng"]
        st, curve, drawn = dict(blob["stats"]), list(blob["curve"]), list(blob["drawn"])
        ref = list(blob["reference"])
    elif reference is not None:
        ref = [float(reference(i)) for i in val]
    else:
        ref = greedy_scores(val, net, k, cfg.sequential)
    held_out = held_out_hashes(dist, cfg.val_count)

    def checkpoint() -> None:
        save(out, {"format": FORMAT, "net": cfg.net.identity(), "run": run_id,
                   "state_dict": {k: v.detach().clone() for k, v in net.state_dict().items()},
                   "optimizer": opt.state_dict(), "rng": rng.bit_generator.state,
                   "stats": st, "curve": curve, "drawn": drawn, "reference": ref,
                   "distribution": dist.name})
        write_curve(out.with_suffix(".curve.csv"), curve, CURVE_FIELDS)

    def evaluate_now(info: dict[str, float]) -> None:
        net.eval()
        scores = greedy_scores(val, net, k, cfg.sequential)
        net.train()
        row = {"iteration": st["iteration"], "env_steps": st["env_steps"],
               "updates": st["updates"], "train_s": round(st["train_s"], 2),
               "val_weighted_aoi": float(np.mean(scores)),
               "val_ratio_to_greedy": float(np.mean(np.array(scores) / np.array(ref))),
               **{k: info.get(k, math.nan) for k in ("entropy", "approx_kl", "value_loss")}}
        curve.append(row)
        if on_progress is not None:
            on_progress(dict(row, event="eval"))

    info: dict[str, float] = {}
    if not curve:
        evaluate_now(info)
    last_eval = last_save = st["train_s"]
    stopped_by = "steps"
    while True:
        if time_limit_s is not None and st["train_s"] >= time_limit_s:
            stopped_by = "time_limit"
            break
        t0 = time.perf_counter()
        insts = draw_train(dist, st, held_out, drawn, cfg.instances)
        per_iter = cfg.copies * sum(i.horizon for i in insts)
        if cfg.total_steps is not None and st["env_steps"] + per_iter > cfg.total_steps:
            if st["iteration"] == 0:  # nothing written yet: refuse rather than train nothing
                raise InputError(f"{cfg.total_steps} steps are fewer than one rollout "
                                 f"({per_iter} transitions: {cfg.instances} instances x "
                                 f"{cfg.copies} copies x their horizons)", field="--steps")
            break
        bufs = [TokenRollout() for _ in insts]
        states = [start_states(i, cfg.copies, cfg.random_starts, rng) for i in insts]
        play(insts, states, net, rng, bufs, cfg.reward_scale, candidates=k,
             sequential=cfg.sequential)
        info = update(net, opt, cfg, insts, bufs, rng)
        st["iteration"] += 1
        st["env_steps"] += per_iter
        st["updates"] += int(info["updates"])
        st["train_s"] += time.perf_counter() - t0
        if on_progress is not None:
            on_progress(dict(st, event="iteration", **info))
        if st["train_s"] - last_eval >= cfg.eval_every_s:
            evaluate_now(info)
            last_eval = st["train_s"]
        if st["train_s"] - last_save >= cfg.save_every_s:
            checkpoint()
            last_save = st["train_s"]
    if curve[-1]["iteration"] != st["iteration"]:
        evaluate_now(info)
    st["stopped_by"] = stopped_by
    # Peak resident memory of this process (the largest over resumed segments).
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    st["peak_rss_mb"] = round(max(float(st.get("peak_rss_mb", 0.0)), rss), 1)
    st["env_steps_per_s"] = round(st["env_steps"] / max(st["train_s"], 1e-9), 1)
    st["updates_per_s"] = round(st["updates"] / max(st["train_s"], 1e-9), 2)
    checkpoint()
    weights = {k: v.detach().clone() for k, v in net.state_dict().items()}
    return TrainResult(weights, cfg, dict(st), list(curve), path=out)


__all__ = ["FORMAT", "MOVES", "GeneralConfig", "load", "net_from", "play", "train"]
