"""The DQN of aoibench in one file, CleanRL style: its typed config, the training loop top to
bottom (act, step, store, update, evaluate), then its checkpoints.

`preset=paper` is the paper's (Eldeeb et al., Sec. III-B, Table II): the state
`features.encode`, online and target networks (hard copies every `target_update_every` gradient
steps), uniform replay, epsilon decaying by 0.995 per episode, the joint head. The default is
built to learn sparse coverage and 2-4 UAVs, by four switches of `DqnConfig` (ablated in
benchmarks/dqn.py, reports/dqn/README.md): `schedule="rule"` (the network moves; each UAV serves
its covered device of largest theta_d * A_d: an action space, not a planner in the loop),
`obs="geo"` (per-UAV geometry), `head="shared"` (one network per UAV, the team's Q the sum:
VDN with shared weights, so one network serves 1-4 UAVs), and double DQN, dueling heads, 3-step
returns with the target's max over valid actions only.

Budget-true: with a time limit it trains until the limit; `total_steps` caps transitions, and
then epsilon falls over the steps alone, so the run owes nothing to the clock. Every
`eval_every` vector steps the greedy plan is re-simulated, a point of the learning curve; with
`keep_best` the best evaluation's weights are kept (the MDP is deterministic). Seeding: init by
`torch.manual_seed(seed)` inside `fork_rng`, every other draw from
`numpy.random.default_rng(seed)`: the same seed gives the same weights on the same machine.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from aoibench.drl import features
from aoibench.drl.buffers import NStep, Replay
from aoibench.drl.checkpoint import ModelCheckpoint
from aoibench.drl.env import join_actions
from aoibench.drl.memory import MB
from aoibench.drl.training import (
    Evaluations,
    LearnedActions,
    Policy,
    TrainResult,
    check_choices,
    check_device,
    config_from_options,
    config_identity,
    net_policy,
    option_types,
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

#: Option sets under the user's own options. "paper": Table II as printed; "fast": its factored
#: head, which learned the paper's 2-UAV instance much faster than the joint head of 2916 actions.
PAPER: dict[str, Any] = {"obs": "flat", "schedule": "learned", "head": "auto", "double": False,
                         "dueling": False, "n_step": 1, "mask_target": False,
                         "eps_fraction": None, "lr": 4e-4, "target_update_every": 250}
PRESETS: dict[str, dict[str, Any]] = {"default": {}, "paper": PAPER,
                                       "fast": {**PAPER, "head": "factored"}}
FORMAT = "aoibench-dqn/1"  # the checkpoint format tag
JOINT_MAX_ACTIONS = 4096  # "auto" uses a joint head up to this many joint actions


@dataclass(frozen=True)
class DqnConfig(LearnedActions):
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

    @property
    def observation(self) -> str:
        """The `features.observer` kind (`obs`)."""
        return self.obs

    def _check_choices(self) -> None:
        check_choices(self, {"head": HEADS, "obs": OBS, "schedule": SCHEDULES})
        if self.n_step < 1:
            raise InputError("n_step must be >= 1", field="n_step")
        if self.total_steps is not None and self.total_steps < 1:
            raise InputError("total_steps must be >= 1 (or unset)", field="total_steps")
        if self.head == "shared" and self.obs != "geo":
            raise InputError("head=shared needs obs=geo (per-UAV observations)", field="head")

    def resolve(self, inst: Instance) -> DqnConfig:
        """Fill the None fields for this instance (Table II per UAV count for the paper's heads)."""
        self._check_choices()
        one = inst.n_uav == 1
        joint_size = int(np.prod(self.action_sizes(inst), dtype=np.float64))
        head = self.head
        if head == "auto":
            head = "joint" if inst.n_uav <= 2 and joint_size <= JOINT_MAX_ACTIONS else "factored"
        if head == "joint" and joint_size > JOINT_MAX_ACTIONS * 4:
            raise InputError(f"a joint head would need {joint_size} outputs on {inst.name}; "
                             "use head=factored", field="head")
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
        """What a checkpoint must match (replay_mb out: its buffer_size is kept)."""
        return config_identity(self, ("device", "threads", "replay_mb"))

    @staticmethod
    def from_options(options: dict[str, Any]) -> DqnConfig:
        """A config from keyword options (`preset=NAME` of `PRESETS` under them); unknown ones
        are refused."""
        cfg = config_from_options(DqnConfig, options, "DQN", PRESETS)
        cfg._check_choices()
        return cfg


#: The type of each option of `DqnConfig.from_options` (for `Solver.check_options`).
OPTION_TYPES: dict[str, type | tuple[type, ...]] = {"preset": str, **option_types(DqnConfig)}


# ---------------------------------------------------------------------------------------------
# Network, masks, greedy policy


def state_mask(inst: Instance, state: SimState, cfg: DqnConfig) -> np.ndarray:
    """[B, sum(nvec)] valid-action mask of the learned components (`features.learned_mask`)."""
    return features.learned_mask(inst, state, rule_schedule=cfg.schedule == "rule",
                        mask_uncovered=cfg.mask_uncovered, mask_battery=cfg.mask_battery)


def build_qnet(cfg: DqnConfig, inst: Instance) -> torch.nn.Module:
    """The Q network of a resolved config (`aoibench.drl.nets.QNet`): an MLP torso and a
    joint, factored or shared head (one UAV's network applied to each UAV's block)."""
    from aoibench.drl.nets import QNet

    nvec = cfg.action_sizes(inst)
    if cfg.head == "shared":
        per = nvec[: len(nvec) // inst.n_uav]
        return QNet(features.uav_feature_dim(inst), cfg.hidden or (), per, joint=False,
                    dueling=cfg.dueling, per_uav=inst.n_uav)
    return QNet(cfg.obs_dim(inst), cfg.hidden or (), nvec, joint=cfg.head == "joint",
                dueling=cfg.dueling)


def greedy_policy(inst: Instance, net: torch.nn.Module, cfg: DqnConfig) -> Policy:
    """The closed-loop greedy policy of a Q network, for `aoibench.problem.rollout`."""
    from aoibench.drl.nets import QFunction

    qf = QFunction(cfg.head == "joint", cfg.action_sizes(inst))
    return net_policy(inst, net, features.observer(inst, cfg.obs),
                      lambda s: state_mask(inst, s, cfg),
                      lambda o, m: qf.greedy(net(o), m).cpu().numpy(), cfg.schedule == "learned")


# ---------------------------------------------------------------------------------------------
# Training


CURVE_FIELDS = ("vector_step", "env_steps", "updates", "episodes", "wall_s", "solve_wall_s",
                "eps", "loss", "episode_return", "greedy_weighted_aoi")


def train(inst: Instance, cfg: DqnConfig | None = None, *, seed: int = 0,
          time_limit_s: float | None = None, on_log: Callable[[dict[str, Any]], None] | None = None,
          t0: float | None = None, demo: np.ndarray | None = None) -> TrainResult[DqnConfig]:
    """Train a DQN on `inst` until `time_limit_s` (seconds from `t0`, a `time.perf_counter()`
    reading, default now) or `cfg.total_steps` transitions, whichever comes first (one of them
    must be set). `on_log` gets every curve row with the best greedy plan so far
    (`best_moves` / `best_schedule`); `stats` holds the anytime trace and its plans
    (`aoibench.drl.training.CurvePlans`). `demo` (learned components per slot, [T, K]; only the
    hybrid `dqn-demo` passes one) seeds the replay with perturbed episodes that follow it."""
    cfg = (cfg or DqnConfig()).resolve(inst)
    if cfg.total_steps is None and time_limit_s is None:
        raise InputError("give total_steps or a time limit: training would never stop",
                         field="total_steps")
    check_device(cfg.device)
    with torch_threads(cfg.threads):  # the caller's setting comes back afterwards
        return _train(inst, cfg, seed, time.perf_counter() if t0 is None else t0, time_limit_s,
                      on_log, None if demo is None else np.asarray(demo, dtype=np.int64))


def _train(inst: Instance, cfg: DqnConfig, seed: int, t0: float, time_limit_s: float | None,
           on_log: Callable[[dict[str, Any]], None] | None, demo: np.ndarray | None
           ) -> TrainResult[DqnConfig]:
    import torch

    from aoibench.drl.env import VecUAVEnv
    from aoibench.drl.nets import QFunction

    dev = torch.device(cfg.device)
    nvec = cfg.action_sizes(inst)
    learned = cfg.schedule == "learned"
    observe = features.observer(inst, cfg.obs)
    rng = np.random.default_rng(seed)
    with seeded_torch(seed):  # the global torch RNG is spared
        online = build_qnet(cfg, inst).to(dev)
        target = build_qnet(cfg, inst).to(dev)
    target.load_state_dict(online.state_dict())
    # foreach: one fused update over all tensors (the per-tensor loop dominates tiny nets).
    opt = torch.optim.Adam(online.parameters(), lr=cfg.lr, foreach=True)
    qf = QFunction(cfg.head == "joint", nvec)
    env = VecUAVEnv(inst, cfg.num_envs)
    env.reset(seed=seed)
    replay = Replay(cfg.buffer_size or 1, cfg.obs_dim(inst), len(nvec), int(sum(nvec)))
    nstep = NStep(cfg.n_step, cfg.gamma)
    gamma_n = cfg.gamma ** cfg.n_step
    state = env.state
    obs, mask = observe(state), state_mask(inst, state, cfg)
    n = {"env_steps": 0, "updates": 0, "episodes": 0, "vsteps": 0}
    loss, eps, last_return = math.nan, cfg.eps_start, math.nan
    ep_return = np.zeros(cfg.num_envs)
    ev = Evaluations(inst, "dqn", cfg.keep_best, t0)  # best weights, anytime plans, curve
    deadline = None if time_limit_s is None else t0 + time_limit_s
    eval_vstep = -1  # the vector step of the last evaluation

    def env_step(act: np.ndarray) -> None:
        """Step every copy, store the completed n-step transitions, reset at the horizon."""
        nonlocal state, obs, mask, last_return
        moves, sched = features.to_env_actions(inst, state, act, learned)
        state, _, r = env.step_state(join_actions(moves, sched))
        next_obs, next_mask = observe(state), state_mask(inst, state, cfg)
        done = state.t > inst.horizon
        ep_return[:] += r
        for tr in nstep.push(obs, act, r, next_obs, done, next_mask):
            replay.add(*tr)
        if done:  # every copy ends together: reset all copies
            n["episodes"] += cfg.num_envs
            last_return = float(ep_return.mean())
            ep_return[:] = 0.0
            env.reset()
            state = env.state
        obs, mask = observe(state), state_mask(inst, state, cfg)
        n["env_steps"] += cfg.num_envs
        n["vsteps"] += 1

    def evaluate() -> None:
        # The rollout stops at the time limit (`plan_until`: hover from there).
        nonlocal eval_vstep
        row = ev.record(online, greedy_policy(inst, online, cfg), deadline, {
            "vector_step": n["vsteps"], "env_steps": n["env_steps"], "updates": n["updates"],
            "episodes": n["episodes"], "eps": round(eps, 5), "loss": loss,
            "episode_return": last_return})
        eval_vstep = n["vsteps"]
        if on_log is not None:  # with the best plan so far, as PPO's `on_eval` rows
            best_moves, best_schedule = ev.plans.best()
            on_log(dict(row, total_steps=cfg.total_steps, time_limit_s=time_limit_s,
                        best_moves=best_moves, best_schedule=best_schedule))

    if demo is not None:
        # dqn-demo only: 4 vector episodes that follow the plan, each component replaced by a
        # random valid one with probability 0.1 (the states around the demonstrated path).
        offsets = np.concatenate([[0], np.cumsum(nvec)])[:-1]
        for _ in range(4):
            for t in range(inst.horizon):
                rand = random_actions(rng, mask, nvec)
                want = np.broadcast_to(demo[t], rand.shape)
                valid = mask[np.arange(rand.shape[0])[:, None], offsets + want]
                env_step(np.where(valid & (rng.random(rand.shape) >= 0.1), want, rand))
        n["env_steps"] = n["vsteps"] = 0  # the budget counts the agent's own transitions

    evaluate()  # the untrained plan: the trace starts at once
    while True:
        if cfg.total_steps is not None and n["env_steps"] >= cfg.total_steps:
            stopped_by = "steps"
            break
        elapsed = time.perf_counter() - t0
        # Stop one evaluation's time early: the final evaluation then ends within the limit.
        if time_limit_s is not None and elapsed + ev.eval_s >= time_limit_s:
            stopped_by = "time_limit"
            break
        # Epsilon: of total_steps when set (a capped run owes nothing to the clock, so a
        # complete checkpoint serves every larger budget), else of the time limit.
        if cfg.eps_fraction is None:  # the paper's: decay per episode over all copies
            eps = max(cfg.eps_min, cfg.eps_start * cfg.eps_decay
                      ** (n["env_steps"] / inst.horizon))
        else:
            if cfg.total_steps is not None:
                progress = min(n["env_steps"] / cfg.total_steps, 1.0)
            else:
                progress = min(elapsed / max(time_limit_s or 0.0, 1e-9), 1.0)
            frac = min(progress / max(cfg.eps_fraction, 1e-9), 1.0)
            eps = cfg.eps_start + frac * (cfg.eps_min - cfg.eps_start)
        explore = rng.random(cfg.num_envs) < eps
        act = random_actions(rng, mask, nvec)
        if not explore.all():
            with torch.no_grad():
                q = online(torch.as_tensor(obs, device=dev))
                g = qf.greedy(q, torch.as_tensor(mask, device=dev)).cpu().numpy()
            act = np.where(explore[:, None], act, g)
        env_step(act)
        if n["env_steps"] >= cfg.learning_starts and n["vsteps"] % cfg.train_every == 0:
            for _ in range(cfg.updates_per_train):
                o, a, r, o2, d, m2 = (torch.as_tensor(x, device=dev)
                                      for x in replay.sample(rng, cfg.batch_size or 64))
                m2 = m2 if cfg.mask_target else None
                with torch.no_grad():
                    q_next = target(o2)
                    if cfg.double:
                        nxt = qf.value_at(q_next, qf.greedy(online(o2), m2).to(dev))
                    else:
                        nxt = qf.best(q_next, m2)
                    y = r * cfg.reward_scale + gamma_n * (1.0 - d) * nxt
                td = torch.nn.functional.mse_loss(qf.value_at(online(o), a), y)
                opt.zero_grad(set_to_none=True)
                td.backward()
                if cfg.grad_clip:
                    torch.nn.utils.clip_grad_norm_(online.parameters(), cfg.grad_clip)
                opt.step()
                loss = float(td.detach())
                n["updates"] += 1
                if n["updates"] % cfg.target_update_every == 0:
                    target.load_state_dict(online.state_dict())
        if n["vsteps"] % cfg.eval_every == 0:
            evaluate()
    out_of_time = time_limit_s is not None and time.perf_counter() - t0 >= time_limit_s
    if not (out_of_time and eval_vstep == n["vsteps"]):  # else nothing trained since, and a
        evaluate()  # rollout now would be all hover
    counts = {k: n[k] for k in ("env_steps", "updates", "episodes")}
    weights, stats = ev.finish(online, counts, stopped_by=stopped_by,
                               complete=stopped_by == "steps", seed=seed)
    return TrainResult(weights, cfg, stats, ev.curve)


# ---------------------------------------------------------------------------------------------
# Checkpoints (the generic file format is `aoibench.drl.checkpoint`)


def save_checkpoint(path: str | Path, inst: Instance, result: TrainResult[DqnConfig],
                    code: str = "") -> Path:
    """Write a DQN checkpoint atomically (`code`: the training solver's code fingerprint; ""
    for `aoibench train`, whose file is an input of the cells using it)."""
    from aoibench.drl.checkpoint import save_model_checkpoint

    return save_model_checkpoint(path, inst, fmt=FORMAT, state_dict=result.state_dict,
                                 identity=result.config.identity(),
                                 seed=int(result.stats.get("seed", 0)), stats=result.stats,
                                 code=code)


def load_checkpoint(path: str | Path, inst: Instance | None = None,
                    config: DqnConfig | None = None, code: str | None = None
                    ) -> ModelCheckpoint[DqnConfig]:
    """Read a DQN checkpoint; with `inst` / `config` / `code`, refuse (`InputError`) one of
    another instance, resolved config or code."""
    from aoibench.drl.checkpoint import load_model_checkpoint

    want = None
    if config is not None:
        want = config.resolve(inst).identity() if inst is not None else config.identity()
    blob = load_model_checkpoint(path, fmt=FORMAT, inst=inst, identity=want, kind="DQN ",
                                 code=code)
    return ModelCheckpoint.of(blob, DqnConfig.from_options(dict(blob["config"])))


def load_net(inst: Instance, cfg: DqnConfig, state_dict: dict[str, Any],
             device: str = "cpu") -> torch.nn.Module:
    """A Q network of a resolved config with the given weights, in eval mode."""
    net = build_qnet(cfg, inst)
    net.load_state_dict(state_dict)
    return net.to(device).eval()
