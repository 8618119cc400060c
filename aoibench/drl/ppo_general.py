"""PPO over a distribution of instances: one policy for instances it has never seen, in one file.

The loop, top to bottom (CleanRL's ppo.py, with what changes when every rollout holds other
instances):

1. Draw `instances` new instances from the train split's endless stream
   (`aoibench.problem.distribution`); each gets `copies` copies, a share of them with exploring
   starts (random cell and ages). Their content hashes are kept, so that a test set can be
   proven disjoint from everything training drew.
2. Play them together to their own horizons (`play`): each slot, every instance is stepped by
   its own batched simulator call, and the tokens of all of them
   (`aoibench.drl.features.observe_tokens`, padded along the device axis) go through one forward
   pass of the device-attention network (`aoibench.drl.nets.DeviceAttention`). Each UAV samples
   its move; each UAV serves its covered device of largest theta*A (the rule schedule of
   `dqn`/`ppo`: an action space, not a planner in the loop: the network learns the
   trajectories).
3. Rewards: minus the slot's mean weighted age, sum theta A / sum theta / A_max, shared by the
   UAVs of a copy (instances of any size on one scale). Advantages by GAE(lambda) per UAV (the
   UAVs share weights, each is an agent with the team reward, as in MAPPO).
4. `epochs` passes of the clipped surrogate + value loss + entropy bonus over shuffled
   minibatches of rows.
5. Every `eval_every_s` seconds, the greedy policy on the validation split; the curve (mean
   weighted AoI over the validation instances, and its ratio to `greedy-max-age` there, a
   yardstick for the curve only) is saved as CSV. Every `save_every_s` seconds and at the end
   a checkpoint (weights, optimizer, RNG state, stream position, curve, drawn hashes) is
   written atomically, so a killed run resumes where its checkpoint stands.

Budget-true: training stops at `time_limit_s` of training time (summed over resumes) or at
`total_steps` environment transitions (copy-slots), whichever comes first. With `total_steps`
and a seed, a run is reproducible on one machine: every draw comes from
`numpy.random.default_rng` state saved in the checkpoint, and torch only does arithmetic.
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
from aoibench.drl.features import MOVES, observe_tokens, stack
from aoibench.drl.losses import clipped_loss, clipped_step, gae
from aoibench.drl.nets import DeviceAttention, NetConfig, build_attention
from aoibench.drl.training import (
    TrainResult,
    gumbel_argmax,
    start_states,
    torch_threads,
    write_curve,
)
from aoibench.fileio import atomic_write_with
from aoibench.problem import FLYING, InputError, Instance, SimState, initial_state, step
from aoibench.problem.distribution import Distribution, content_hash
from aoibench.problem.schedule import schedule_by_index, weighted_age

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


def choose(logits: torch.Tensor, rng: np.random.Generator | None) -> np.ndarray:
    """Moves [N]: argmax (rng None) or a sample by Gumbel-max with numpy noise; a masked move
    (logit -inf) is never chosen."""
    return gumbel_argmax(torch.log_softmax(logits, dim=1).numpy(), rng)


@dataclass(frozen=True)
class _Rows:
    """Stands in for the tokens of an instance once the deadline has passed (rows only)."""

    rows: int


def tie_rank(state: SimState) -> np.ndarray:
    """[B, U] how many UAVs of lower index in the same copy fly in the same cell, energy and
    mode (0: none). Such UAVs see the same tokens, so one forward gives them the same move;
    returning and landed UAVs are left at 0 (the simulator, not their move, decides)."""
    b, u = state.pos.shape
    rank = np.zeros((b, u), dtype=np.int64)
    flying = state.mode == FLYING
    for a in range(1, u):  # U is small; the copies are vectorised
        same = ((state.pos[:, :a] == state.pos[:, a:a + 1])
                & (state.energy[:, :a] == state.energy[:, a:a + 1]) & flying[:, :a])
        rank[:, a] = np.where(flying[:, a], same.sum(1), 0)
    return rank


def break_ties(inst: Instance, state: SimState, moves: np.ndarray, net: DeviceAttention,
               rng: np.random.Generator | None, candidates: int | None) -> np.ndarray:
    """Moves [B, U] where UAVs that see the same tokens choose in turn: the UAV of tie rank r
    is asked again with the teammates of rank < r seen at the cells their moves lead to, so a
    pack that starts at one depot splits (sequential decoding; the network still picks every
    move). The first of each pack, and every UAV without a twin, keep `moves`."""
    rank = tie_rank(state)
    top = int(rank.max())
    for r in range(1, top + 1):
        mates = np.where(rank < r, inst.tables.move_next[state.pos, moves], state.pos)
        with torch.no_grad():
            logits, _ = net.run(observe_tokens(inst, state, candidates, mates))
        again = choose(logits, rng).reshape(moves.shape)
        moves = np.where(rank == r, again, moves)
    return moves


def play(insts: Sequence[Instance], states: Sequence[SimState], net: DeviceAttention,
         rng: np.random.Generator | None, buffers: list[TokenRollout] | None = None,
         reward_scale: float = 1.0, deadline: float | None = None,
         stats: dict[str, Any] | None = None, abort: bool = False,
         candidates: int | None = None, sequential: bool = False
         ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]] | None:
    """Play every instance from its state to its horizon, all in one forward per slot; return
    each one's plan (moves, schedule [B, T, U]) and weighted AoI [B] as simulated (the score
    of the plan on the instance played, from its initial state). With `buffers`, record what
    PPO needs. Once the slots left could not all be hovered by `deadline` (a
    `time.perf_counter()` reading; a hovered slot costs what the schedule and simulator part of
    a slot does: twice the least it took in the slots after the first, counted once two were
    timed, so neither the first slot's one-off costs nor one slow slot cut the play) the
    network is no longer asked: every UAV hovers for the remaining slots (still scheduled by
    the rule), so a plan, hover tail included, comes back by the deadline;
    `stats["stopped_at"]` is then the first slot the network did not decide (None when it
    decided all). With `abort`, a play whose next slot would end past its
    deadline (it takes about as long as the last one) returns None at once instead (a search
    round that no longer fits is worth nothing; it has no tail).
    `candidates`: each UAV reads its K nearest devices (`tokens.observe`; None: all).
    `sequential` (not with `buffers`): twin UAVs choose in turn (`break_ties`)."""
    if sequential and buffers is not None:
        raise ValueError("sequential decoding records no rollout")
    stopped_at = None
    states = list(states)
    plans = [(np.zeros((s.batch, i.horizon, i.n_uav), np.int64),
              np.zeros((s.batch, i.horizon, i.n_uav), np.int64), np.zeros(s.batch))
             for i, s in zip(insts, states, strict=True)]
    horizon = max(i.horizon for i in insts)
    hover_s = math.inf  # the least a slot's schedule and simulator steps took: a hover's cost
    timed = 0  # slots after the first whose schedule and simulator steps were timed
    slot_s = 0.0  # how long the last slot took: with `abort`, the next one is about as long
    for t in range(horizon):
        slot_begin = time.perf_counter()
        live = [k for k, i in enumerate(insts) if t < i.horizon]
        if abort:
            tail = slot_s
        else:
            tail = 2.0 * hover_s * (horizon - t) if timed >= 2 else 0.0
        late = stopped_at is not None or (deadline is not None and buffers is None
                                          and time.perf_counter() + tail > deadline)
        if late and abort:
            return None
        if late and stopped_at is None:
            stopped_at = t
        toks = [observe_tokens(insts[k], states[k], candidates) for k in live] if not late else [
            _Rows(states[k].batch * insts[k].n_uav) for k in live]
        if late:  # never with buffers: a hovered slot asks torch nothing
            moves = np.zeros(sum(tok.rows for tok in toks), dtype=np.int64)  # hover
        else:
            with torch.no_grad():
                logits, value = net.run(stack(toks))
            moves = choose(logits, rng)
            if buffers is not None:
                logp = torch.log_softmax(logits, 1).gather(
                    1, torch.as_tensor(moves)[:, None])[:, 0]
        start = 0
        sim_s = 0.0
        for k, tok in zip(live, toks, strict=True):
            inst, state = insts[k], states[k]
            rows = slice(start, start + tok.rows)
            start += tok.rows
            m = moves[rows].reshape(state.batch, inst.n_uav)
            if sequential and not late:
                m = break_ties(inst, state, m, net, rng, candidates)
            begin = time.perf_counter()
            w = schedule_by_index(inst, state, weighted_age(inst, state))
            nxt, info = step(inst, state, m, w)
            sim_s += time.perf_counter() - begin
            plans[k][0][:, t], plans[k][1][:, t] = m, w
            plans[k][2][:] += info.weighted_age / inst.horizon
            if buffers is not None:
                buf = buffers[k]
                buf.tokens.append(tok)
                buf.action.append(moves[rows])
                buf.logp.append(logp[rows].numpy())
                buf.value.append(value[rows].numpy())
                wsum = float(inst.tables.weights.sum()) or 1.0
                buf.reward.append(-info.weighted_age / wsum / inst.aoi_max * reward_scale)
            states[k] = nxt
        if t > 0 and not late:
            hover_s, timed = min(hover_s, sim_s), timed + 1
        slot_s = time.perf_counter() - slot_begin
    if stats is not None:
        stats["stopped_at"] = stopped_at
    return plans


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
            # Masked moves have log-probability -inf: zero them before the product, or their
            # 0 * -inf poisons the gradient with NaN.
            safe = torch.where(t["move_mask"][i], logp_all, torch.zeros_like(logp_all))
            ent = -(safe.exp() * safe * t["move_mask"][i]).sum(1)
            loss, kl, v_mean = clipped_loss(new, t["logp"][i], t["adv"][i], value, t["ret"][i],
                                            ent, clip_coef=cfg.clip_coef,
                                            ent_coef=cfg.ent_coef, vf_coef=cfg.vf_coef)
            clipped_step(opt, loss, net, cfg.max_grad_norm)
            updates += 1
            ent_mean = float(ent.detach().mean())
    return {"updates": updates, "approx_kl": kl, "entropy": ent_mean, "value_loss": v_mean}


def greedy_scores(insts: Sequence[Instance], net: DeviceAttention) -> list[float]:
    """Re-simulated weighted AoI of the greedy plan on each instance (one batched play)."""
    from aoibench.problem import evaluate, make_plan

    plans = play(insts, [initial_state(i, 1) for i in insts], net, None)
    return [float(evaluate(i, make_plan(i, "ppo-general", m[0], w[0])).weighted_aoi)
            for i, (m, w, _) in zip(insts, plans, strict=True)]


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


def held_out_hashes(dist: Distribution, val_count: int) -> frozenset[str]:
    """Content hashes of every validation and test instance of `dist` (each split's count; the
    first `val_count` validation ones at least): what training must never see."""
    out = set()
    for split, least in (("validation", val_count), ("test", 0)):
        count = max(dist.split_count(split) or 0, least)
        out.update(content_hash(dist.instance(split, i)) for i in range(count))
    return frozenset(out)


def draw_train(dist: Distribution, st: dict[str, Any], held_out: frozenset[str],
               drawn: list[str], count: int) -> list[Instance]:
    """The next `count` instances of the train stream from `st["next_index"]` (advanced),
    skipping any whose content hash is held out (validation or test); their hashes are
    appended to `drawn`."""
    insts: list[Instance] = []
    while len(insts) < count:
        inst = dist.instance("train", st["next_index"])
        st["next_index"] += 1
        h = content_hash(inst)
        if h in held_out:  # never train on what validates or tests the policy
            continue
        drawn.append(h)
        insts.append(inst)
    return insts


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
        ref = greedy_scores(val, net)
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
        scores = greedy_scores(val, net)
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
        play(insts, states, net, rng, bufs, cfg.reward_scale)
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
