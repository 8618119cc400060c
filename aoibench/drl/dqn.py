"""The paper's DQN (Eldeeb et al., Sec. III-B and Table II) in one file, CleanRL style.

What is the paper's: an online and a target network (hard copies every `target_update_every`
gradient steps), uniform experience replay, epsilon-greedy with epsilon from 1 decaying by 0.995,
gamma 0.99, Adam at lr 4e-4, ReLU, and Table II's hidden layers / batch sizes / replay sizes as
the defaults for 1 UAV and for 2+ UAVs, with the joint action head (one Q value per joint action
(move, schedule) of every UAV).

What is beyond the paper, each a switch of `DqnConfig`: double DQN, dueling heads, n-step
returns, action masking in the target, and a factored head (action branching: one branch per
action component, i.e. per UAV x {move, schedule}) whose Q is the sum of the branch utilities,
``Q(s, a) = [V(s)] + sum_b Q_b(s, a_b)``, so that the max over joint actions decomposes per
branch and the head stays linear in U and D where a joint head of (9 (D+1))^U outputs cannot
exist (4 UAVs, 30 devices: 7.8e9 actions).

Design choices the paper leaves open, fixed here:
- The state encoding of `aoibench.drl.env.encode`; in particular ages enter as
  1 - exp(-(A - 1) / (D / U)) rather than A / A_max, which is what made scheduling learnable
  in seconds (the greedy schedule must rank ages that differ by 1 out of 30).
- Epsilon decays per episode, as in the paper (`eps = max(eps_min, 0.995^episodes)`), with
  episodes counted over all vectorised copies and fractionally (transitions / T), so epsilon
  falls smoothly: 16 copies reach eps = 0.05 after ~600 episodes (~36k transitions).
- Training is driven by a `VecUAVEnv` of `num_envs` copies; every `train_every` vector steps
  (i.e. every num_envs * train_every transitions) it does `updates_per_train` gradient steps.
- Rewards are scaled by `reward_scale` (default 1 / (10 sum theta)) before the TD loss, so Q
  values stay O(1-10) with gamma 0.99 over T = 60 slots; the environment's reward is unscaled.
- The greedy plan is evaluated every `eval_every` vector steps by re-simulating it with
  `aoibench.problem.evaluate`; with `keep_best` the weights of the best evaluation are kept
  (the MDP is deterministic, so the evaluation is the plan's true score).
- Seeding: network initialisation uses `torch.manual_seed(seed)` inside `torch.random.fork_rng`
  (the global torch RNG is left untouched), and every other draw (exploration, minibatches)
  comes from `numpy.random.default_rng(seed)`: the same seed gives the same weights on the same
  machine (same thread count, same device).
"""

from __future__ import annotations

import csv
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from aoibench.drl.env import Layout, VecUAVEnv, encode, move_masks
from aoibench.problem import InputError, Instance, SimState, evaluate, make_plan, rollout

if TYPE_CHECKING:  # torch is imported lazily inside the functions that need it
    import torch

HEADS = ("auto", "joint", "factored")

#: Named option sets. "paper": Table II as printed (joint head for U <= 2). "fast": the
#: factored head, which benchmarks/dqn.py found to learn 2 UAVs much faster than the joint
#: head of 2916 actions (1 UAV: both reach 5% of the classical planners in under 30 s).
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "fast": {"head": "factored"},
}
JOINT_MAX_ACTIONS = 4096  # "auto" uses a joint head up to this many joint actions


@dataclass(frozen=True)
class DqnConfig:
    """Every knob of the DQN. `None` fields resolve to Table II's values per UAV count."""

    total_steps: int = 200_000
    """Environment transitions to train for, summed over the vectorised copies."""
    num_envs: int = 16
    """Copies of the environment stepped together by one batched simulator call."""
    hidden: tuple[int, ...] | None = None
    """Hidden layer widths; None = Table II: (64, 64) for 1 UAV, (64, 128, 256, 128, 128) else."""
    batch_size: int | None = None
    """Minibatch size; None = Table II: 64 for 1 UAV, 128 else."""
    buffer_size: int | None = None
    """Replay capacity in transitions; None = Table II: 1e5 for 1 UAV, 1e6 else (capped at
    total_steps)."""
    lr: float = 4e-4
    """Adam learning rate (Table II)."""
    gamma: float = 0.99
    """Discount factor (Table II)."""
    eps_start: float = 1.0
    """Initial exploration rate (Table II)."""
    eps_decay: float = 0.995
    """Multiplicative epsilon decay per episode (Table II), episodes counted over all copies."""
    eps_min: float = 0.01
    """Floor of epsilon (the paper does not give one)."""
    learning_starts: int = 2_000
    """Transitions collected before the first gradient step."""
    train_every: int = 1
    """Vector steps (of num_envs transitions each) between training phases."""
    updates_per_train: int = 1
    """Gradient steps per training phase."""
    target_update_every: int = 250
    """Gradient steps between hard copies of the online network into the target network."""
    head: str = "auto"
    """Q head: joint (the paper's), factored (one branch per UAV x {move, schedule}) or auto
    (joint while it has at most 4096 joint actions and U <= 2, else factored)."""
    double: bool = False
    """Double DQN: the online network picks the next action, the target network rates it."""
    dueling: bool = False
    """Dueling head: Q = V(s) + A(s, a) - mean_a A(s, a) (per branch for the factored head)."""
    n_step: int = 1
    """n-step returns (1 = the paper's one-step target)."""
    mask_target: bool = False
    """Take the target's max only over the valid actions of the next state."""
    mask_uncovered: bool = False
    """Also treat schedules of devices the UAV does not cover as invalid (acting and target)."""
    reward_scale: float | None = None
    """Factor on rewards in the TD loss; None = 1 / (10 sum_d theta_d)."""
    grad_clip: float | None = 10.0
    """Clip the gradient norm at this value (None = no clipping)."""
    eval_every: int = 500
    """Vector steps between greedy evaluations (re-simulated with aoibench.problem.evaluate)."""
    keep_best: bool = True
    """Keep the weights of the best greedy evaluation rather than the last ones."""
    device: str = "cpu"
    """Torch device (cpu or cuda); not part of a checkpoint's identity."""
    threads: int = 1
    """torch.set_num_threads for training (1 is fastest for these small nets on 2 cores)."""

    def resolve(self, inst: Instance) -> DqnConfig:
        """Fill the None fields with Table II's values for this instance's UAV count."""
        one = inst.n_uav == 1
        hidden = self.hidden or ((64, 64) if one else (64, 128, 256, 128, 128))
        batch = self.batch_size or (64 if one else 128)
        buf = self.buffer_size or (100_000 if one else 1_000_000)
        scale = self.reward_scale or 1.0 / (10.0 * float(sum(inst.weights) or 1.0))
        head = self.head
        if head not in HEADS:
            raise InputError(f"unknown head {head!r}; expected one of {', '.join(HEADS)}",
                             field="head")
        joint_size = int(np.prod(Layout.of(inst).nvec, dtype=np.float64))
        if head == "auto":
            head = "joint" if inst.n_uav <= 2 and joint_size <= JOINT_MAX_ACTIONS else "factored"
        if head == "joint" and joint_size > JOINT_MAX_ACTIONS * 4:
            raise InputError(
                f"a joint head would need {joint_size} outputs on {inst.name}; use head=factored",
                field="head",
            )
        if self.n_step < 1:
            raise InputError("n_step must be >= 1", field="n_step")
        return replace(self, hidden=tuple(int(h) for h in hidden), batch_size=int(batch),
                       buffer_size=int(min(buf, max(self.total_steps, 1))),
                       reward_scale=float(scale), head=head)

    def identity(self) -> dict[str, Any]:
        """What a checkpoint must match: every field but where and how fast it runs."""
        d = asdict(self)
        for k in ("device", "threads"):
            d.pop(k)
        if d["hidden"] is not None:
            d["hidden"] = list(d["hidden"])
        return d

    @staticmethod
    def from_options(options: dict[str, Any]) -> DqnConfig:
        """Build a config from keyword options (optionally `preset=NAME` of `PRESETS`, which the
        other options override), refusing unknown ones with a clear message."""
        known = {f.name for f in fields(DqnConfig)}
        opts = dict(options)
        preset = opts.pop("preset", None)
        bad = sorted(set(opts) - known)
        if bad:
            raise InputError(f"unknown DQN option(s) {', '.join(bad)}; known: preset, "
                             f"{', '.join(sorted(known))}")
        if preset is not None:
            if preset not in PRESETS:
                raise InputError(f"unknown DQN preset {preset!r}; known: {', '.join(PRESETS)}",
                                 field="preset")
            opts = {**PRESETS[preset], **opts}
        if opts.get("hidden") is not None:
            opts["hidden"] = tuple(int(h) for h in opts["hidden"])
        return DqnConfig(**opts)


# ---------------------------------------------------------------------------------------------
# Networks


def build_qnet(cfg: DqnConfig, layout: Layout) -> torch.nn.Module:
    """The Q network of a resolved config: an MLP torso and a joint or factored head."""
    import torch
    from torch import nn

    nvec = [int(x) for x in layout.nvec]

    class QNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            layers: list[nn.Module] = []
            width = layout.obs_dim
            for h in cfg.hidden or ():
                layers += [nn.Linear(width, h), nn.ReLU()]
                width = h
            self.torso = nn.Sequential(*layers)
            out = int(np.prod(nvec)) if cfg.head == "joint" else sum(nvec)
            self.adv = nn.Linear(width, out)
            self.value = nn.Linear(width, 1) if cfg.dueling else None

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            """Joint head: [B, prod(nvec)] Q values. Factored: [B, sum(nvec)] branch utilities
            (the value V(s) of a dueling head is shared out evenly over the branches so that
            Q(s, a) = sum over branches of the gathered utilities)."""
            h = self.torso(x)
            a = self.adv(h)
            if self.value is None:
                return a
            v = self.value(h)
            if cfg.head == "joint":
                return v + a - a.mean(dim=1, keepdim=True)
            parts = torch.split(a, nvec, dim=1)
            share = v / len(nvec)
            return torch.cat([share + p - p.mean(dim=1, keepdim=True) for p in parts], dim=1)

    return QNet()


def joint_mask(flat_mask: np.ndarray | torch.Tensor, nvec: list[int]):
    """Component masks [B, sum(nvec)] -> joint mask [B, prod(nvec)] (C order over components,
    as `numpy.ravel_multi_index`)."""
    offsets = np.concatenate([[0], np.cumsum(nvec)])
    m = flat_mask[:, offsets[0]:offsets[1]]
    for k in range(1, len(nvec)):
        c = flat_mask[:, offsets[k]:offsets[k + 1]]
        m = (m[:, :, None] & c[:, None, :]).reshape(m.shape[0], -1)
    return m


class QFunction:
    """Greedy actions, Q of taken actions and masked maxima for either head (torch tensors)."""

    def __init__(self, cfg: DqnConfig, layout: Layout) -> None:
        self.joint = cfg.head == "joint"
        self.nvec = [int(x) for x in layout.nvec]

    def _masked(self, q: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        if mask is None:
            return q
        if self.joint:
            mask = joint_mask(mask, self.nvec)
        return q.masked_fill(~mask, -1e9)

    def greedy(self, q: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """[B, K] component actions maximising Q over the (masked) actions."""
        import torch

        q = self._masked(q, mask)
        if self.joint:
            idx = q.argmax(dim=1).cpu().numpy()
            return torch.as_tensor(np.stack(np.unravel_index(idx, self.nvec), axis=1))
        return torch.stack([p.argmax(dim=1) for p in torch.split(q, self.nvec, dim=1)], dim=1)

    def value_at(self, q: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Q(s, a) [B] of component actions [B, K]."""
        import torch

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
        import torch

        return sum(p.max(dim=1).values for p in torch.split(q, self.nvec, dim=1))


# ---------------------------------------------------------------------------------------------
# Replay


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
# Masks, acting, evaluating


def state_mask(inst: Instance, state: SimState, mask_uncovered: bool) -> np.ndarray:
    """[B, sum(nvec)] valid-action mask of the DQN (the env's mask, plus coverage if asked)."""
    mm = move_masks(inst, state)
    sm = np.ones((state.batch, inst.n_uav, inst.n_devices + 1), dtype=bool)
    if mask_uncovered:
        sm[:, :, 1:] = inst.tables.cover[state.pos]
    return np.concatenate([mm, sm], axis=2).reshape(state.batch, -1)


def random_actions(rng: np.random.Generator, mask: np.ndarray, nvec: list[int]) -> np.ndarray:
    """Uniform random valid action per component, [B, K] (uniform over joint valid actions)."""
    offsets = np.concatenate([[0], np.cumsum(nvec)])
    out = np.empty((mask.shape[0], len(nvec)), dtype=np.int64)
    for k in range(len(nvec)):
        m = mask[:, offsets[k]:offsets[k + 1]]
        out[:, k] = np.where(m, rng.random(m.shape), -1.0).argmax(axis=1)
    return out


def greedy_policy(inst: Instance, net: torch.nn.Module, cfg: DqnConfig
                  ) -> Callable[[SimState], tuple[np.ndarray, np.ndarray]]:
    """The closed-loop greedy policy of a Q network, for `aoibench.problem.rollout`."""
    import torch

    qf = QFunction(cfg, Layout.of(inst))
    dev = next(net.parameters()).device

    def policy(state: SimState) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            obs = torch.as_tensor(encode(inst, state), device=dev)
            mask = torch.as_tensor(state_mask(inst, state, cfg.mask_uncovered), device=dev)
            a = qf.greedy(net(obs), mask).cpu().numpy().reshape(state.batch, inst.n_uav, 2)
        return a[:, :, 0], a[:, :, 1]

    return policy


def greedy_plan(inst: Instance, net: torch.nn.Module, cfg: DqnConfig
                ) -> tuple[np.ndarray, np.ndarray]:
    """The open-loop plan (moves [T, U], schedule [T, U]) of the greedy rollout."""
    moves, sched = rollout(inst, greedy_policy(inst, net, cfg), 1)
    return moves[0], sched[0]


def greedy_score(inst: Instance, net: torch.nn.Module, cfg: DqnConfig) -> float:
    """weighted_aoi of the greedy plan, re-simulated by the scorer."""
    moves, sched = greedy_plan(inst, net, cfg)
    return float(evaluate(inst, make_plan(inst, "dqn", moves, sched)).weighted_aoi)


# ---------------------------------------------------------------------------------------------
# Training


@dataclass
class TrainResult:
    """Trained weights (CPU state dict), the resolved config and what happened."""

    state_dict: dict[str, Any]
    config: DqnConfig
    stats: dict[str, Any]
    curve: list[dict[str, Any]] = field(default_factory=list)


def check_device(device: str) -> None:
    """Refuse a CUDA device when torch sees none (nothing requires a GPU)."""
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise InputError(f"device {device!r} asked for, but torch sees no CUDA device",
                         field="device")
    if not (device == "cpu" or device.startswith("cuda")):
        raise InputError(f"unknown device {device!r}; expected cpu or cuda", field="device")


CURVE_FIELDS = ("vector_step", "env_steps", "updates", "episodes", "wall_s", "eps", "loss",
                "episode_return", "greedy_weighted_aoi")


def train(
    inst: Instance,
    cfg: DqnConfig | None = None,
    *,
    seed: int = 0,
    time_limit_s: float | None = None,
    on_log: Callable[[dict[str, Any]], None] | None = None,
) -> TrainResult:
    """Train a DQN on `inst` for `cfg.total_steps` transitions or until `time_limit_s`.

    `on_log` receives a dict of progress figures after every evaluation (and at the end);
    the same rows form `TrainResult.curve` (the learning curve).
    """
    import torch

    cfg = (cfg or DqnConfig()).resolve(inst)
    check_device(cfg.device)
    before = torch.get_num_threads()
    torch.set_num_threads(max(1, cfg.threads))
    try:
        return _train(inst, cfg, seed, time_limit_s, on_log)
    finally:
        torch.set_num_threads(before)  # leave the caller's process as it was


def _train(inst: Instance, cfg: DqnConfig, seed: int, time_limit_s: float | None,
           on_log: Callable[[dict[str, Any]], None] | None) -> TrainResult:
    import torch

    dev = torch.device(cfg.device)
    lay = Layout.of(inst)
    nvec = [int(x) for x in lay.nvec]
    rng = np.random.default_rng(seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        online = build_qnet(cfg, lay).to(dev)
        target = build_qnet(cfg, lay).to(dev)  # inside: the global torch RNG is not consumed
    target.load_state_dict(online.state_dict())
    # foreach: one fused update over all tensors (the per-tensor loop dominates tiny nets).
    opt = torch.optim.Adam(online.parameters(), lr=cfg.lr, foreach=True)
    qf = QFunction(cfg, lay)

    env = VecUAVEnv(inst, cfg.num_envs)
    env.reset(seed=seed)
    b, horizon = cfg.num_envs, inst.horizon
    replay = Replay(cfg.buffer_size or 1, lay.obs_dim, len(nvec), int(sum(nvec)))
    gamma_n = cfg.gamma ** cfg.n_step
    nstep = NStep(cfg.n_step, cfg.gamma)

    state = env.state
    obs = encode(inst, state)
    mask = state_mask(inst, state, cfg.mask_uncovered)
    t0 = time.perf_counter()
    env_steps = updates = vsteps = episodes = 0
    loss_val = math.nan
    ep_return = np.zeros(b)
    last_return = math.nan
    best = (math.inf, None)  # (weighted_aoi, state dict)
    curve: list[dict[str, Any]] = []
    stopped_by = "steps"

    def update() -> float:
        o, a, r, o2, d, m2 = replay.sample(rng, cfg.batch_size or 64)
        o, o2 = torch.as_tensor(o, device=dev), torch.as_tensor(o2, device=dev)
        a = torch.as_tensor(a, device=dev)
        r, d = torch.as_tensor(r, device=dev), torch.as_tensor(d, device=dev)
        m2 = torch.as_tensor(m2, device=dev) if cfg.mask_target else None
        with torch.no_grad():
            q_next = target(o2)
            if cfg.double:
                a2 = qf.greedy(online(o2), m2).to(dev)
                nxt = qf.value_at(q_next, a2)
            else:
                nxt = qf.best(q_next, m2)
            y = r * cfg.reward_scale + gamma_n * (1.0 - d) * nxt
        q = qf.value_at(online(o), a)
        loss = torch.nn.functional.mse_loss(q, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip:
            torch.nn.utils.clip_grad_norm_(online.parameters(), cfg.grad_clip)
        opt.step()
        return float(loss.detach())

    def evaluate_now() -> dict[str, Any]:
        nonlocal best
        score = greedy_score(inst, online, cfg)
        if score < best[0]:
            best = (score, {k: v.detach().cpu().clone() for k, v in online.state_dict().items()})
        row = {
            "vector_step": vsteps, "env_steps": env_steps, "updates": updates,
            "episodes": episodes, "wall_s": round(time.perf_counter() - t0, 3),
            "eps": round(eps, 5), "loss": loss_val, "episode_return": last_return,
            "greedy_weighted_aoi": score,
        }
        curve.append(row)
        if on_log is not None:
            on_log(dict(row, best_weighted_aoi=best[0], total_steps=cfg.total_steps,
                        time_limit_s=time_limit_s))
        return row

    eps = cfg.eps_start
    while env_steps < cfg.total_steps:
        if time_limit_s is not None and time.perf_counter() - t0 > time_limit_s:
            stopped_by = "time_limit"
            break
        eps = max(cfg.eps_min, cfg.eps_start * cfg.eps_decay ** (env_steps / horizon))
        explore = rng.random(b) < eps
        act = random_actions(rng, mask, nvec)
        if not explore.all():
            with torch.no_grad():
                g = qf.greedy(online(torch.as_tensor(obs, device=dev)),
                              torch.as_tensor(mask, device=dev)).cpu().numpy()
            act = np.where(explore[:, None], act, g)
        state, _, r = env.step_state(act)  # act is already in the (move, sched) x U layout
        next_obs = encode(inst, state)
        next_mask = state_mask(inst, state, cfg.mask_uncovered)
        done = state.t > horizon
        ep_return += r
        for tr in nstep.push(obs, act, r, next_obs, done, next_mask):
            replay.add(*tr)
        if done:  # every copy ends together: reset all copies
            episodes += b
            last_return = float(ep_return.mean())
            ep_return[:] = 0.0
            env.reset()
            state = env.state
            next_obs = encode(inst, state)
            next_mask = state_mask(inst, state, cfg.mask_uncovered)
        obs, mask = next_obs, next_mask
        env_steps += b
        vsteps += 1
        if env_steps >= cfg.learning_starts and vsteps % cfg.train_every == 0:
            for _ in range(cfg.updates_per_train):
                loss_val = update()
                updates += 1
                if updates % cfg.target_update_every == 0:
                    target.load_state_dict(online.state_dict())
        if vsteps % cfg.eval_every == 0:
            evaluate_now()
    final = evaluate_now()
    wall = time.perf_counter() - t0
    weights = {k: v.detach().cpu().clone() for k, v in online.state_dict().items()}
    if cfg.keep_best and best[1] is not None and best[0] < final["greedy_weighted_aoi"]:
        weights = best[1]
    stats = {
        "env_steps": env_steps, "updates": updates, "episodes": episodes,
        "wall_s": round(wall, 3), "stopped_by": stopped_by,
        "complete": env_steps >= cfg.total_steps,
        "env_steps_per_s": round(env_steps / max(wall, 1e-9), 1),
        "updates_per_s": round(updates / max(wall, 1e-9), 1),
        "best_weighted_aoi": best[0], "final_weighted_aoi": final["greedy_weighted_aoi"],
        "seed": seed,
    }
    return TrainResult(weights, cfg, stats, curve)


def load_net(inst: Instance, cfg: DqnConfig, state_dict: dict[str, Any],
             device: str = "cpu") -> torch.nn.Module:
    """A Q network of a resolved config with the given weights, in eval mode."""
    net = build_qnet(cfg, Layout.of(inst))
    net.load_state_dict(state_dict)
    return net.to(device).eval()


def write_curve(path: str | Path, curve: list[dict[str, Any]]) -> None:
    """The learning curve as CSV, one row per evaluation."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with p.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(CURVE_FIELDS), extrasaction="ignore")
        w.writeheader()
        w.writerows(curve)
