"""The DQN of aoibench in one file, CleanRL style: its typed config, then the training loop top
to bottom (act, step, store, update, evaluate), then its checkpoints. The paper's (Eldeeb et al.,
Sec. III-B and Table II) is `preset=paper`; the default is built to learn sparse coverage and
2-4 UAVs.

The paper's (`preset=paper`): the state `features.encode`, an online and a target network (hard
copies every `target_update_every` gradient steps), uniform replay, epsilon-greedy decaying by
0.995 per episode, gamma 0.99, Adam at lr 4e-4, Table II's layers / batch / replay sizes, and
the joint head (one Q value per joint action (move, schedule) of every UAV).

The default `dqn` changes four things, each a switch of `DqnConfig` (ablated in
benchmarks/dqn.py, reports/dqn/README.md):
- `schedule="rule"`: the network chooses the moves; each UAV serves the covered device of
  largest theta_d * A_d (`features.rule_schedule`): an action space, not a planner in the loop.
- `obs="geo"`: per-UAV observations that carry the geometry (`features.uav_features`).
- `head="shared"`: parameter sharing (VDN with shared weights): one network maps one UAV's
  observation to its utilities, the team's Q is the sum over UAVs, so one network serves 1-4
  UAVs. (`head=factored`: one branch per UAV x component from one torso, Q = [V] + sum_b Q_b.)
- double DQN, dueling heads and 3-step returns, the target's max over valid actions only.

Fixed here: epsilon falls linearly to eps_min over the first `eps_fraction` of the run (of
total_steps when set, so a capped run owes nothing to the clock; else of the time limit);
Adam at lr 1e-3 with target copies every 100 updates (a few thousand updates a minute on 2
cores; the larger steps learned the sparse 1-UAV instance much faster); rewards scaled by
`reward_scale` in the TD loss only. Budget-true: with a time limit it trains until the limit,
`total_steps` caps transitions when set. Every `eval_every` vector steps the greedy plan is
re-simulated (`aoibench.problem.evaluate`), a point of the learning curve; with `keep_best` the
best evaluation's weights are kept (the MDP is deterministic). Seeding: init by
`torch.manual_seed(seed)` inside `fork_rng`, every other draw from
`numpy.random.default_rng(seed)`: the same seed gives the same weights on the same machine.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from aoibench.drl import features
from aoibench.drl.buffers import NStep, Replay
from aoibench.drl.checkpoint import ModelCheckpoint
from aoibench.drl.env import join_actions
from aoibench.drl.training import (
    Evaluations,
    TrainResult,
    check_choices,
    check_device,
    config_from_options,
    random_actions,
    seeded_torch,
    torch_threads,
)
from aoibench.problem import InputError, Instance, SimState

if TYPE_CHECKING:  # torch is imported lazily inside the functions that need it
    import torch

HEADS = ("auto", "joint", "factored", "shared")
OBS = ("flat", "geo")
SCHEDULES = ("rule", "learned")

#: Named option sets, applied under the user's own options. "paper": Table II as printed
#: (the paper's state, learned schedule, joint head for U <= 2, one-step targets). "fast": the
#: paper's state and learned schedule with the factored head, which learned the paper's 2-UAV
#: instance much faster than the joint head of 2916 actions.
PAPER: dict[str, Any] = {"obs": "flat", "schedule": "learned", "head": "auto", "double": False,
                         "dueling": False, "n_step": 1, "mask_target": False,
                         "eps_fraction": None, "lr": 4e-4, "target_update_every": 250}
PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "paper": PAPER,
    "fast": {**PAPER, "head": "factored"},
}
FORMAT = "aoibench-dqn/1"  # the checkpoint format tag
JOINT_MAX_ACTIONS = 4096  # "auto" uses a joint head up to this many joint actions
MB = 1 << 20


@dataclass(frozen=True)
class DqnConfig:
    """Every knob of the DQN. `None` fields resolve per instance (see `resolve`)."""

    total_steps: int | None = None
    """Cap on environment transitions (over all copies); None = train until the time limit."""
    num_envs: int = 16
    """Copies of the environment stepped together by one batched simulator call."""
    obs: str = "geo"
    """Observation: geo (per-UAV geometry, `aoibench.drl.features`) or flat (the paper's)."""
    schedule: str = "rule"
    """rule (each UAV serves its covered device of max theta * A) or learned (the paper's)."""
    head: str = "shared"
    """shared (one net per UAV, Q = sum; obs=geo), joint, factored, auto (joint if small)."""
    hidden: tuple[int, ...] | None = None
    """Hidden widths; None = (256, 256) shared, else Table II's (64, 64) / (64, 128, 256, ...)."""
    batch_size: int | None = None
    """Minibatch size; None = Table II: 64 for 1 UAV, 128 else."""
    buffer_size: int | None = None
    """Replay capacity; None = Table II's (1e5 / 1e6), capped by total_steps and replay_mb."""
    replay_mb: float = 1024.0
    """MB of a default replay's observations (16 UAVs x 500 devices: 1e6 would be 390 GB)."""
    lr: float = 1e-3
    """Adam learning rate (Table II: 4e-4, `preset=paper`)."""
    gamma: float = 0.99
    """Discount factor (Table II)."""
    eps_start: float = 1.0
    """Initial exploration rate (Table II)."""
    eps_decay: float = 0.995
    """Multiplicative epsilon decay per episode (Table II), episodes counted over all copies."""
    eps_min: float = 0.01
    """Floor of epsilon (the paper does not give one)."""
    eps_fraction: float | None = 0.3
    """Share of the run over which epsilon falls linearly; None = the paper's per-episode decay."""
    learning_starts: int = 2_000
    """Transitions collected before the first gradient step."""
    train_every: int = 1
    """Vector steps (of num_envs transitions each) between training phases."""
    updates_per_train: int = 1
    """Gradient steps per training phase."""
    target_update_every: int = 100
    """Gradient steps between hard copies of the online network into the target network."""
    double: bool = True
    """Double DQN: the online network picks the next action, the target network rates it."""
    dueling: bool = True
    """Dueling head: Q = V(s) + A(s, a) - mean_a A(s, a) (per branch for factored / shared)."""
    n_step: int = 3
    """n-step returns (1 = the paper's one-step target)."""
    mask_target: bool = True
    """Take the target's max only over the valid actions of the next state."""
    mask_uncovered: bool = False
    """Learned schedule only: also treat schedules of devices not covered as invalid."""
    mask_battery: bool = False
    """Also mask moves after which the battery could not bring the UAV home (hover stays)."""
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

    def action_sizes(self, inst: Instance) -> list[int]:
        """Sizes of the learned components ((move, sched) or move, per UAV)."""
        return features.action_sizes(inst, self.schedule == "learned")

    def obs_dim(self, inst: Instance) -> int:
        """Length of one copy's observation (`features.obs_dim` of `obs`)."""
        return features.obs_dim(inst, self.obs)

    def _check_choices(self) -> None:
        check_choices(self, {"head": HEADS, "obs": OBS, "schedule": SCHEDULES})
        if self.n_step < 1:
            raise InputError("n_step must be >= 1", field="n_step")
        if self.total_steps is not None and self.total_steps < 1:
            raise InputError("total_steps must be >= 1 (or unset)", field="total_steps")
        if self.head == "shared" and self.obs != "geo":
            raise InputError("head=shared needs obs=geo (per-UAV observations)", field="head")

    def _resolve_head(self, inst: Instance) -> str:
        joint_size = int(np.prod(self.action_sizes(inst), dtype=np.float64))
        head = self.head
        if head == "auto":
            head = "joint" if inst.n_uav <= 2 and joint_size <= JOINT_MAX_ACTIONS else "factored"
        if head == "joint" and joint_size > JOINT_MAX_ACTIONS * 4:
            raise InputError(
                f"a joint head would need {joint_size} outputs on {inst.name}; use head=factored",
                field="head",
            )
        return head

    def resolve(self, inst: Instance) -> DqnConfig:
        """Fill the None fields for this instance (Table II per UAV count for the paper's heads)."""
        self._check_choices()
        one = inst.n_uav == 1
        head = self._resolve_head(inst)
        table2 = (64, 64) if one else (64, 128, 256, 128, 128)
        hidden = self.hidden or ((256, 256) if head == "shared" else table2)
        batch = self.batch_size or (64 if one else 128)
        buf = self.buffer_size or min(100_000 if one else 1_000_000,
                                      int(self.replay_mb * MB) // (8 * self.obs_dim(inst)))
        if self.total_steps is not None:
            buf = min(buf, self.total_steps)
        scale = self.reward_scale or 1.0 / (10.0 * float(sum(inst.weights) or 1.0))
        return replace(self, hidden=tuple(int(h) for h in hidden), batch_size=int(batch),
                       buffer_size=int(max(buf, 1)), reward_scale=float(scale), head=head)

    def identity(self) -> dict[str, Any]:
        """What a checkpoint must match: every field but where and how fast it runs."""
        d = asdict(self)
        for k in ("device", "threads", "replay_mb"):  # replay_mb: its buffer_size is kept
            d.pop(k)
        if d["hidden"] is not None:
            d["hidden"] = list(d["hidden"])
        return d

    @staticmethod
    def from_options(options: dict[str, Any]) -> DqnConfig:
        """Build a config from keyword options (optionally `preset=NAME` of `PRESETS`, which the
        other options override), refusing unknown ones with a clear message."""
        cfg = config_from_options(DqnConfig, options, "DQN", PRESETS)
        cfg._check_choices()
        return cfg


def option_types() -> dict[str, type | tuple[type, ...]]:
    """The type of every option of `DqnConfig.from_options` (for `Solver.check_options`)."""
    from aoibench.drl.training import option_types as field_types

    return {"preset": str, **field_types(DqnConfig)}


# ---------------------------------------------------------------------------------------------
# Memory, network, greedy policy


def memory_bytes(inst: Instance, cfg: DqnConfig) -> int:
    """Bytes a training run of a resolved config holds at its peak, from the sizes alone (no
    table is built): the replay (obs, next obs, masks, actions), the per-instance geometry
    (`features.geometry` and `problem.geometry.cover_geometry`, [C, D] tables, and the latter's
    [n, n, D] work arrays while it is built), the per-step features of `num_envs` copies
    (float64 [B, U, D, 6] stacks, a few alive at once) and a sampled minibatch in numpy and
    torch. The interpreter and torch are `aoibench.solvers.drl_base.BASE_MB`."""
    c, d, u = inst.n_cells, inst.n_devices, inst.n_uav
    dim, k = cfg.obs_dim(inst), len(cfg.action_sizes(inst))
    mask = int(sum(cfg.action_sizes(inst)))
    per_transition = 8 * dim + mask + 8 * k + 8
    replay = (cfg.buffer_size or 1) * per_transition
    geometry = c * d * (1 + 8 + 24 + 16)  # cover; cover_geometry; features; its build arrays
    b = cfg.num_envs
    features = 4 * b * u * d * PER_DEVICE_F64 + (cfg.n_step + 2) * b * 4 * dim
    batch = 2 * (cfg.batch_size or 128) * per_transition
    return int(replay + geometry + features + batch)


PER_DEVICE_F64 = 6 * 8  # bytes of one UAV's per-device features as the float64 stack builds them


def state_mask(inst: Instance, state: SimState, cfg: DqnConfig) -> np.ndarray:
    """[B, sum(nvec)] valid-action mask of the learned components (`features.learned_mask`)."""
    return features.learned_mask(inst, state, rule_schedule=cfg.schedule == "rule",
                        mask_uncovered=cfg.mask_uncovered, mask_battery=cfg.mask_battery)


def build_qnet(cfg: DqnConfig, inst: Instance) -> torch.nn.Module:
    """The Q network of a resolved config (`aoibench.drl.nets.QNet`): an MLP torso and a
    joint, factored or shared head. All heads but the joint one output branch utilities
    [B, sum(nvec)] in the action layout; the shared head is one UAV's network applied to each
    UAV's block of the observation."""
    from aoibench.drl.nets import QNet

    nvec = cfg.action_sizes(inst)
    if cfg.head == "shared":
        per = nvec[: len(nvec) // inst.n_uav]
        return QNet(features.uav_feature_dim(inst), cfg.hidden or (), per, joint=False,
                    dueling=cfg.dueling, per_uav=inst.n_uav)
    return QNet(cfg.obs_dim(inst), cfg.hidden or (), nvec, joint=cfg.head == "joint",
                dueling=cfg.dueling)


def greedy_policy(inst: Instance, net: torch.nn.Module, cfg: DqnConfig
                  ) -> Callable[[SimState], tuple[np.ndarray, np.ndarray]]:
    """The closed-loop greedy policy of a Q network, for `aoibench.problem.rollout`."""
    import torch

    from aoibench.drl.nets import QFunction

    qf = QFunction(cfg.head == "joint", cfg.action_sizes(inst))
    dev = next(net.parameters()).device
    observe = features.observer(inst, cfg.obs)

    def policy(state: SimState) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            obs = torch.as_tensor(observe(state), device=dev)
            mask = torch.as_tensor(state_mask(inst, state, cfg), device=dev)
            act = qf.greedy(net(obs), mask).cpu().numpy()
        return features.to_env_actions(inst, state, act, cfg.schedule == "learned")

    return policy


# ---------------------------------------------------------------------------------------------
# Training


CURVE_FIELDS = ("vector_step", "env_steps", "updates", "episodes", "wall_s", "solve_wall_s",
                "eps", "loss", "episode_return", "greedy_weighted_aoi")


def train(
    inst: Instance,
    cfg: DqnConfig | None = None,
    *,
    seed: int = 0,
    time_limit_s: float | None = None,
    on_log: Callable[[dict[str, Any]], None] | None = None,
    t0: float | None = None,
    demo: np.ndarray | None = None,
) -> TrainResult[DqnConfig]:
    """Train a DQN on `inst` until `time_limit_s` (seconds from `t0`, a `time.perf_counter()`
    reading, default now) or `cfg.total_steps` transitions, whichever comes first; without
    either it refuses (an unbounded run is never what was meant).

    `on_log` receives a dict of progress figures after every evaluation (and at the end), with
    the best greedy plan so far as `best_moves` / `best_schedule` ([T, U] arrays); the same rows,
    less those, form `TrainResult.curve` (the learning curve, `solve_wall_s` counted from `t0`).
    `stats` holds the anytime trace (`anytime`) and the plan of each of its points
    (`anytime_plans`, `anytime_plan`: `aoibench.drl.training.CurvePlans`).
    `demo` (learned components per slot, [T, K]; only the hybrid `dqn-demo` solver passes one)
    seeds the replay with episodes that follow it, perturbed (`_Trainer.add_demonstrations`).
    """
    cfg = (cfg or DqnConfig()).resolve(inst)
    if cfg.total_steps is None and time_limit_s is None:
        raise InputError("give total_steps or a time limit: training would never stop",
                         field="total_steps")
    check_device(cfg.device)
    with torch_threads(cfg.threads):  # the caller's setting comes back afterwards
        trainer = _Trainer(inst, cfg, seed, time.perf_counter() if t0 is None else t0)
        if demo is not None:
            trainer.add_demonstrations(np.asarray(demo, dtype=np.int64))
        return trainer.run(time_limit_s, on_log)


class _Trainer:
    """One training run, in named steps: act, step the env, store, update, evaluate."""

    def __init__(self, inst: Instance, cfg: DqnConfig, seed: int, t0: float) -> None:
        import torch

        from aoibench.drl.env import VecUAVEnv
        from aoibench.drl.nets import QFunction

        self.inst, self.cfg, self.seed, self.t0 = inst, cfg, seed, t0
        self.dev = torch.device(cfg.device)
        self.nvec = cfg.action_sizes(inst)
        self.observe = features.observer(inst, cfg.obs)
        self.rng = np.random.default_rng(seed)
        with seeded_torch(seed):  # the global torch RNG is spared
            self.online = build_qnet(cfg, inst).to(self.dev)
            self.target = build_qnet(cfg, inst).to(self.dev)
        self.target.load_state_dict(self.online.state_dict())
        # foreach: one fused update over all tensors (the per-tensor loop dominates tiny nets).
        self.opt = torch.optim.Adam(self.online.parameters(), lr=cfg.lr, foreach=True)
        self.qf = QFunction(cfg.head == "joint", self.nvec)
        self.env = VecUAVEnv(inst, cfg.num_envs)
        self.env.reset(seed=seed)
        self.replay = Replay(cfg.buffer_size or 1, cfg.obs_dim(inst), len(self.nvec),
                             int(sum(self.nvec)))
        self.nstep = NStep(cfg.n_step, cfg.gamma)
        self.gamma_n = cfg.gamma ** cfg.n_step
        self._observe(self.env.state)
        self.env_steps = self.updates = self.vsteps = self.episodes = 0
        self.loss, self.eps, self.last_return = math.nan, cfg.eps_start, math.nan
        self.ep_return = np.zeros(cfg.num_envs)
        # The best weights and the plan of every anytime point (the harness re-simulates them).
        self.ev = Evaluations(inst, "dqn", cfg.keep_best, t0)
        self.time_limit_s: float | None = None
        self.eval_vstep = -1  # the vector step of the last evaluation

    def _observe(self, state: SimState) -> None:
        self.state = state
        self.obs = self.observe(state)
        self.mask = state_mask(self.inst, state, self.cfg)

    def progress(self) -> float:
        """Fraction of the run done: of total_steps when set, else of the time limit. A capped
        run counts steps alone, so its epsilon, and its weights, owe nothing to the clock: the
        same seed and steps train the same weights whatever the budget (a complete checkpoint
        serves every larger budget, `aoibench.solvers.drl_base.budget_free`)."""
        if self.cfg.total_steps is not None:
            return min(self.env_steps / self.cfg.total_steps, 1.0)
        if self.time_limit_s is not None:
            return min((time.perf_counter() - self.t0) / max(self.time_limit_s, 1e-9), 1.0)
        return 0.0

    def _epsilon(self) -> float:
        cfg = self.cfg
        if cfg.eps_fraction is None:  # the paper's: decay per episode over all copies
            return max(cfg.eps_min, cfg.eps_start * cfg.eps_decay
                       ** (self.env_steps / self.inst.horizon))
        frac = min(self.progress() / max(cfg.eps_fraction, 1e-9), 1.0)
        return cfg.eps_start + frac * (cfg.eps_min - cfg.eps_start)

    def act(self) -> np.ndarray:
        """Epsilon-greedy learned components [B, K] for the current state."""
        import torch

        cfg = self.cfg
        self.eps = self._epsilon()
        explore = self.rng.random(cfg.num_envs) < self.eps
        act = random_actions(self.rng, self.mask, self.nvec)
        if not explore.all():
            with torch.no_grad():
                q = self.online(torch.as_tensor(self.obs, device=self.dev))
                g = self.qf.greedy(q, torch.as_tensor(self.mask, device=self.dev)).cpu().numpy()
            act = np.where(explore[:, None], act, g)
        return act

    def env_step(self, act: np.ndarray) -> None:
        """Step every copy, store the completed n-step transitions, reset at the horizon."""
        inst, cfg = self.inst, self.cfg
        obs = self.obs
        moves, sched = features.to_env_actions(inst, self.state, act, cfg.schedule == "learned")
        state, _, r = self.env.step_state(join_actions(moves, sched))
        next_obs = self.observe(state)
        next_mask = state_mask(inst, state, cfg)
        done = state.t > inst.horizon
        self.ep_return += r
        for tr in self.nstep.push(obs, act, r, next_obs, done, next_mask):
            self.replay.add(*tr)
        if done:  # every copy ends together: reset all copies
            self.episodes += cfg.num_envs
            self.last_return = float(self.ep_return.mean())
            self.ep_return[:] = 0.0
            self.env.reset()
            state = self.env.state
        self._observe(state)
        self.env_steps += cfg.num_envs
        self.vsteps += 1

    def add_demonstrations(self, demo: np.ndarray, episodes: int = 4,
                           noise: float = 0.1) -> None:
        """Fill the replay with `episodes` vector episodes that follow the demonstration plan
        `demo` [T, K], each component replaced by a random valid one with probability `noise`
        (so the copies visit the states around the demonstrated path). A planner in the loop:
        only the hybrid `dqn-demo` solver calls this, never the default `dqn`."""
        for _ in range(episodes):
            for t in range(self.inst.horizon):
                rand = random_actions(self.rng, self.mask, self.nvec)
                want = np.broadcast_to(demo[t], rand.shape)
                offsets = np.concatenate([[0], np.cumsum(self.nvec)])[:-1]
                valid = self.mask[np.arange(rand.shape[0])[:, None], offsets + want]
                keep = valid & (self.rng.random(rand.shape) >= noise)
                self.env_step(np.where(keep, want, rand))
        self.env_steps = self.vsteps = 0  # the budget counts the agent's own transitions

    def update(self) -> None:
        """One gradient step on a uniform minibatch; hard target copies on schedule."""
        import torch

        cfg, dev, qf = self.cfg, self.dev, self.qf
        o, a, r, o2, d, m2 = (torch.as_tensor(x, device=dev)
                              for x in self.replay.sample(self.rng, cfg.batch_size or 64))
        m2 = m2 if cfg.mask_target else None
        with torch.no_grad():
            q_next = self.target(o2)
            if cfg.double:
                nxt = qf.value_at(q_next, qf.greedy(self.online(o2), m2).to(dev))
            else:
                nxt = qf.best(q_next, m2)
            y = r * cfg.reward_scale + self.gamma_n * (1.0 - d) * nxt
        loss = torch.nn.functional.mse_loss(qf.value_at(self.online(o), a), y)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip:
            torch.nn.utils.clip_grad_norm_(self.online.parameters(), cfg.grad_clip)
        self.opt.step()
        self.loss = float(loss.detach())
        self.updates += 1
        if self.updates % cfg.target_update_every == 0:
            self.target.load_state_dict(self.online.state_dict())

    def evaluate(self, on_log: Callable[[dict[str, Any]], None] | None,
                 time_limit_s: float | None) -> dict[str, Any]:
        """Score the greedy plan by re-simulation; keep the best weights; log a curve row. The
        rollout stops at the time limit (`plan_until`: hover by the max-age rule from there),
        so an evaluation on a large instance never runs past it."""
        deadline = None if time_limit_s is None else self.t0 + time_limit_s
        row = self.ev.record(self.online, greedy_policy(self.inst, self.online, self.cfg),
                             deadline, {
            "vector_step": self.vsteps, "env_steps": self.env_steps, "updates": self.updates,
            "episodes": self.episodes, "eps": round(self.eps, 5), "loss": self.loss,
            "episode_return": self.last_return})
        self.eval_vstep = self.vsteps
        if on_log is not None:  # with the best plan so far, as PPO's `on_eval` rows
            best_moves, best_schedule = self.ev.plans.best()
            on_log(dict(row, total_steps=self.cfg.total_steps, time_limit_s=time_limit_s,
                        best_moves=best_moves, best_schedule=best_schedule))
        return row

    def _stop_reason(self, time_limit_s: float | None) -> str | None:
        if self.cfg.total_steps is not None and self.env_steps >= self.cfg.total_steps:
            return "steps"
        # Stop one evaluation's time early: the final evaluation then ends within the limit.
        if time_limit_s is not None \
                and time.perf_counter() - self.t0 + self.ev.eval_s >= time_limit_s:
            return "time_limit"
        return None

    def run(self, time_limit_s: float | None,
            on_log: Callable[[dict[str, Any]], None] | None) -> TrainResult[DqnConfig]:
        cfg = self.cfg
        self.time_limit_s = time_limit_s
        self.evaluate(on_log, time_limit_s)  # the untrained plan: the trace starts at once
        while (stopped_by := self._stop_reason(time_limit_s)) is None:
            self.env_step(self.act())
            if self.env_steps >= cfg.learning_starts and self.vsteps % cfg.train_every == 0:
                for _ in range(cfg.updates_per_train):
                    self.update()
            if self.vsteps % cfg.eval_every == 0:
                self.evaluate(on_log, time_limit_s)
        out_of_time = time_limit_s is not None \
            and time.perf_counter() - self.t0 >= time_limit_s
        if not (out_of_time and self.eval_vstep == self.vsteps):  # else nothing trained since,
            self.evaluate(on_log, time_limit_s)  # and a rollout now would be all hover
        counts = {"env_steps": self.env_steps, "updates": self.updates,
                  "episodes": self.episodes}
        weights, stats = self.ev.finish(self.online, counts, stopped_by=stopped_by,
                                        complete=stopped_by == "steps", seed=self.seed)
        return TrainResult(weights, self.cfg, stats, self.ev.curve)


# ---------------------------------------------------------------------------------------------
# Checkpoints (the generic file format is `aoibench.drl.checkpoint`)


def save_checkpoint(path: str | Path, inst: Instance, result: TrainResult[DqnConfig],
                    code: str = "") -> Path:
    """Write a DQN checkpoint atomically and return its path (`code`: the training solver's
    code fingerprint; "" for `aoibench train`, whose file is an input of the cells using it)."""
    from aoibench.drl.checkpoint import save_model_checkpoint

    return save_model_checkpoint(path, inst, fmt=FORMAT, state_dict=result.state_dict,
                                 identity=result.config.identity(),
                                 seed=int(result.stats.get("seed", 0)), stats=result.stats,
                                 code=code)


def load_checkpoint(path: str | Path, inst: Instance | None = None,
                    config: DqnConfig | None = None, code: str | None = None
                    ) -> ModelCheckpoint[DqnConfig]:
    """Read a DQN checkpoint; with `inst` / `config` / `code` given, refuse one made for another
    instance, another (resolved) config or by other code with an `InputError` naming the
    difference."""
    from aoibench.drl.checkpoint import load_model_checkpoint

    want = None
    if config is not None:
        want = config.resolve(inst).identity() if inst is not None else config.identity()
    blob = load_model_checkpoint(path, fmt=FORMAT, inst=inst, identity=want, kind="DQN ",
                                 code=code)
    ident = dict(blob["config"])
    if ident.get("hidden") is not None:
        ident["hidden"] = tuple(ident["hidden"])
    return ModelCheckpoint.of(blob, DqnConfig.from_options(ident))


def load_net(inst: Instance, cfg: DqnConfig, state_dict: dict[str, Any],
             device: str = "cpu") -> torch.nn.Module:
    """A Q network of a resolved config with the given weights, in eval mode."""
    net = build_qnet(cfg, inst)
    net.load_state_dict(state_dict)
    return net.to(device).eval()
