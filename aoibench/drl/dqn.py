"""The DQN of aoibench in one file, CleanRL style: the paper's (Eldeeb et al., Sec. III-B and
Table II) as `preset=paper`, and a default built to learn sparse coverage and 2-4 UAVs.

What is the paper's (`preset=paper`): the state of `aoibench.drl.env.encode`, an online and a
target network (hard copies every `target_update_every` gradient steps), uniform experience
replay, epsilon-greedy with epsilon from 1 decaying by 0.995 per episode, gamma 0.99, Adam at lr
4e-4, ReLU, Table II's hidden layers / batch sizes / replay sizes for 1 UAV and for 2+ UAVs, and
the joint action head (one Q value per joint action (move, schedule) of every UAV), which learns
both the moves and the schedule.

The default `dqn` (no options) changes four things, each a switch of `DqnConfig` (ablated in
benchmarks/dqn.py, reports/dqn/README.md):
- `schedule="rule"`: an action-space choice. The network chooses the moves only; each UAV
  serves the covered device of largest theta_d * A_d (no two UAVs on one device), as the random
  walk and the greedy planners do (`aoibench.problem.schedule.schedule_by_index`). What is
  learned is the trajectory. `schedule="learned"` keeps the paper's learned schedule.
- `obs="geo"`: per-UAV observations that carry the geometry (`aoibench.drl.features`): for
  every device its age, whether this UAV covers it now, and the moves and offset to its nearest
  covering cell; the battery margin, the distance home, the slot, the other UAVs' offsets, an id.
- `head="shared"`: parameter sharing (VDN with shared weights). One network maps one UAV's
  observation to that UAV's utilities; the team's Q is the sum over UAVs, so the max over joint
  actions decomposes per UAV and one network serves 1-4 UAVs (4 UAVs x 30 devices fit easily).
- double DQN, dueling heads and 3-step returns, with the target's max over valid actions only.

Other heads (`head=joint|factored`): the factored head (action branching: one branch per UAV x
{move, schedule} from one torso over the whole state) is ``Q(s, a) = [V(s)] + sum_b Q_b(s, a_b)``;
the shared head outputs the same layout of branch utilities, one UAV's block per network pass.

Design choices fixed here:
- Ages enter as 1 - exp(-(A - 1) / (D / U)) rather than A / A_max (`env.age_features`).
- Epsilon falls linearly from 1 to eps_min over the first `eps_fraction` (30%) of the run, of
  total_steps when set (a capped run then owes nothing to the clock), else of the time limit,
  so that exploration fits the budget whatever it is; the
  paper's per-episode decay (`eps = max(eps_min, 0.995^episodes)`, episodes counted over all
  copies and fractionally, transitions / T) is `eps_fraction=None` (`preset=paper`).
- Adam at lr 1e-3 with target copies every 100 updates by default (Table II's 4e-4 and 250 in
  `preset=paper`): on 2 shared cores a run gets a few thousand updates per minute or two, and
  the larger steps learned the sparse 1-UAV instance much faster (benchmarks/dqn.py).
- Training is driven by a `VecUAVEnv` of `num_envs` copies; every `train_every` vector steps it
  does `updates_per_train` gradient steps.
- Rewards are scaled by `reward_scale` (default 1 / (10 sum theta)) in the TD loss only.
- Budget-true: with a time limit it trains until the limit; `total_steps` (None = no cap) caps
  the transitions only when set. The greedy plan is evaluated every `eval_every` vector steps by
  re-simulating it with `aoibench.problem.evaluate`; each evaluation is a point of the learning
  curve and, with `keep_best`, the weights of the best evaluation are kept (the MDP is
  deterministic, so the evaluation is the plan's true score).
- Seeding: network initialisation uses `torch.manual_seed(seed)` inside `torch.random.fork_rng`
  (the global torch RNG is left untouched), every other draw comes from
  `numpy.random.default_rng(seed)`: the same seed gives the same weights on the same machine.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from aoibench.drl.buffers import NStep, Replay
from aoibench.drl.env import Layout, encode, join_actions
from aoibench.drl.features import learned_mask, uav_feature_dim, uav_features
from aoibench.drl.training import (
    Evaluations,
    TrainResult,
    check_device,
    plan_of,
    plan_score,
    random_actions,
    seeded_torch,
    torch_threads,
)
from aoibench.problem import InputError, Instance, SimState
from aoibench.problem.schedule import schedule_by_index, weighted_age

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
    """Cap on environment transitions (summed over copies); None = train until the time limit."""
    num_envs: int = 16
    """Copies of the environment stepped together by one batched simulator call."""
    obs: str = "geo"
    """Observation: geo (per-UAV geometry, `aoibench.drl.features`) or flat (the paper's)."""
    schedule: str = "rule"
    """rule: serve the covered device of largest theta * A (only moves are learned); learned:
    the network also picks the schedule (the paper's action space)."""
    head: str = "shared"
    """Q head: shared (one network per UAV, team Q = sum, needs obs=geo), joint (the paper's),
    factored (one branch per action component) or auto (joint while it has at most 4096 joint
    actions and U <= 2, else factored)."""
    hidden: tuple[int, ...] | None = None
    """Hidden widths; None = (256, 256) for the shared head, Table II else: (64, 64) for 1 UAV,
    (64, 128, 256, 128, 128) for more."""
    batch_size: int | None = None
    """Minibatch size; None = Table II: 64 for 1 UAV, 128 else."""
    buffer_size: int | None = None
    """Replay capacity in transitions; None = Table II (1e5 for 1 UAV, 1e6 else), capped at
    total_steps and at `replay_mb` of observations."""
    replay_mb: float = 1024.0
    """Memory budget in MB of a default replay's observations (obs and next obs, float32, of
    U x per-UAV features): 16 UAVs x 500 devices (195 kB an observation) get ~2700 transitions
    in 1 GiB rather than 1e6 in 390 GB. Not part of a checkpoint's identity: the capacity it
    gives is."""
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
    """Epsilon falls linearly from eps_start to eps_min over this fraction of the run (of the
    time limit, or of total_steps when set), so exploration fits the budget; None = the
    paper's per-episode decay by eps_decay."""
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
    """Also mask moves after which the battery could not bring the UAV home (the simulator would
    turn it back); hover stays valid."""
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

    def _check_choices(self) -> None:
        for name, allowed in (("head", HEADS), ("obs", OBS), ("schedule", SCHEDULES)):
            value = getattr(self, name)
            if value not in allowed:
                raise InputError(f"unknown {name} {value!r}; expected one of "
                                 f"{', '.join(allowed)}", field=name)
        if self.n_step < 1:
            raise InputError("n_step must be >= 1", field="n_step")
        if self.total_steps is not None and self.total_steps < 1:
            raise InputError("total_steps must be >= 1 (or unset)", field="total_steps")
        if self.head == "shared" and self.obs != "geo":
            raise InputError("head=shared needs obs=geo (per-UAV observations)", field="head")

    def _resolve_head(self, inst: Instance) -> str:
        joint_size = int(np.prod(action_nvec(inst, self), dtype=np.float64))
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
                                      int(self.replay_mb * MB) // (8 * obs_dim(inst, self)))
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
        known = {f.name for f in fields(DqnConfig)}
        opts = dict(options)
        preset = opts.pop("preset", None)
        bad = sorted(set(opts) - known)
        if bad:
            raise InputError(f"unknown DQN option(s) {', '.join(bad)}; known: preset, "
                             f"{', '.join(sorted(known))}", field=bad[0])
        if preset is not None:
            if preset not in PRESETS:
                raise InputError(f"unknown DQN preset {preset!r}; known: {', '.join(PRESETS)}",
                                 field="preset")
            opts = {**PRESETS[preset], **opts}
        if opts.get("hidden") is not None:
            opts["hidden"] = tuple(int(h) for h in opts["hidden"])
        cfg = DqnConfig(**opts)
        cfg._check_choices()
        return cfg


def option_types() -> dict[str, type | tuple[type, ...]]:
    """The type of every option of `DqnConfig.from_options` (for `Solver.check_options`),
    read off the field annotations."""
    base = {"int": int, "float": float, "bool": bool, "str": str}
    out: dict[str, type | tuple[type, ...]] = {"preset": str}
    for f in fields(DqnConfig):
        ann = str(f.type)
        kinds: list[type] = [tuple, list] if ann.startswith("tuple") else \
            [base[ann.split(" |")[0]]]
        if "None" in ann:
            kinds.append(type(None))
        out[f.name] = tuple(kinds)
    return out


# ---------------------------------------------------------------------------------------------
# What the network sees and chooses


def action_nvec(inst: Instance, cfg: DqnConfig) -> list[int]:
    """Sizes of the learned action components: (move_1, sched_1, move_2, ...) with a learned
    schedule, (move_1, move_2, ...) with the rule schedule."""
    per = [inst.directions] if cfg.schedule == "rule" else [inst.directions, inst.n_devices + 1]
    return per * inst.n_uav


def obs_dim(inst: Instance, cfg: DqnConfig) -> int:
    """Length of the observation vector of one copy."""
    if cfg.obs == "geo":
        return inst.n_uav * uav_feature_dim(inst)
    return Layout.of(inst).obs_dim


def memory_bytes(inst: Instance, cfg: DqnConfig) -> int:
    """Bytes a training run of a resolved config holds at its peak, from the sizes alone (no
    table is built): the replay (obs, next obs, masks, actions), the per-instance geometry
    (`features.geometry` and `problem.geometry.cover_geometry`, [C, D] tables, and the latter's
    [n, n, D] work arrays while it is built), the per-step features of `num_envs` copies
    (float64 [B, U, D, 6] stacks, a few alive at once) and a sampled minibatch in numpy and
    torch. The interpreter and torch are `aoibench.solvers.drl_base.BASE_MB`."""
    c, d, u = inst.n_cells, inst.n_devices, inst.n_uav
    dim, k = obs_dim(inst, cfg), len(action_nvec(inst, cfg))
    mask = int(sum(action_nvec(inst, cfg)))
    per_transition = 8 * dim + mask + 8 * k + 8
    replay = (cfg.buffer_size or 1) * per_transition
    geometry = c * d * (1 + 8 + 24 + 16)  # cover; cover_geometry; features; its build arrays
    b = cfg.num_envs
    features = 4 * b * u * d * PER_DEVICE_F64 + (cfg.n_step + 2) * b * 4 * dim
    batch = 2 * (cfg.batch_size or 128) * per_transition
    return int(replay + geometry + features + batch)


PER_DEVICE_F64 = 6 * 8  # bytes of one UAV's per-device features as the float64 stack builds them


def observe(inst: Instance, cfg: DqnConfig, state: SimState) -> np.ndarray:
    """[B, obs_dim] float32: the per-UAV features flattened UAV-major, or the paper's state."""
    if cfg.obs == "geo":
        return uav_features(inst, state).reshape(state.batch, -1)
    return encode(inst, state)


def rule_schedule(inst: Instance, state: SimState) -> np.ndarray:
    """[B, U] the rule schedule: each UAV serves the covered device of largest theta_d * A_d
    that no lower-numbered UAV serves in this slot (0 when it covers none)."""
    return schedule_by_index(inst, state, weighted_age(inst, state))


def env_actions(inst: Instance, cfg: DqnConfig, state: SimState, act: np.ndarray) -> np.ndarray:
    """Learned components [B, K] -> the env's (move, sched) x U layout [B, 2U]."""
    if cfg.schedule == "learned":
        return act
    return join_actions(act, rule_schedule(inst, state))


def state_mask(inst: Instance, state: SimState, cfg: DqnConfig) -> np.ndarray:
    """[B, sum(nvec)] valid-action mask of the learned components (`features.learned_mask`)."""
    return learned_mask(inst, state, rule_schedule=cfg.schedule == "rule",
                        mask_uncovered=cfg.mask_uncovered, mask_battery=cfg.mask_battery)


# ---------------------------------------------------------------------------------------------
# Networks


def build_qnet(cfg: DqnConfig, inst: Instance) -> torch.nn.Module:
    """The Q network of a resolved config (`aoibench.drl.nets.QNet`): an MLP torso and a
    joint, factored or shared head. All heads but the joint one output branch utilities
    [B, sum(nvec)] in the action layout; the shared head is one UAV's network applied to each
    UAV's block of the observation."""
    from aoibench.drl.nets import QNet

    nvec = action_nvec(inst, cfg)
    if cfg.head == "shared":
        return QNet(uav_feature_dim(inst), cfg.hidden or (), nvec[: len(nvec) // inst.n_uav],
                    joint=False, dueling=cfg.dueling, per_uav=inst.n_uav)
    return QNet(obs_dim(inst, cfg), cfg.hidden or (), nvec, joint=cfg.head == "joint",
                dueling=cfg.dueling)


# ---------------------------------------------------------------------------------------------
# Acting, evaluating


def greedy_policy(inst: Instance, net: torch.nn.Module, cfg: DqnConfig
                  ) -> Callable[[SimState], tuple[np.ndarray, np.ndarray]]:
    """The closed-loop greedy policy of a Q network, for `aoibench.problem.rollout`."""
    import torch

    from aoibench.drl.nets import QFunction

    qf = QFunction(cfg.head == "joint", action_nvec(inst, cfg))
    dev = next(net.parameters()).device

    def policy(state: SimState) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            obs = torch.as_tensor(observe(inst, cfg, state), device=dev)
            mask = torch.as_tensor(state_mask(inst, state, cfg), device=dev)
            act = qf.greedy(net(obs), mask).cpu().numpy()
        a = env_actions(inst, cfg, state, act).reshape(state.batch, inst.n_uav, 2)
        return a[:, :, 0], a[:, :, 1]

    return policy


def greedy_plan(inst: Instance, net: torch.nn.Module, cfg: DqnConfig
                ) -> tuple[np.ndarray, np.ndarray]:
    """The open-loop plan (moves [T, U], schedule [T, U]) of the greedy rollout."""
    return plan_of(inst, greedy_policy(inst, net, cfg))


def greedy_score(inst: Instance, net: torch.nn.Module, cfg: DqnConfig) -> float:
    """weighted_aoi of the greedy plan, re-simulated by the scorer."""
    return plan_score(inst, "dqn", *greedy_plan(inst, net, cfg))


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
        self.nvec = action_nvec(inst, cfg)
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
        self.replay = Replay(cfg.buffer_size or 1, obs_dim(inst, cfg), len(self.nvec),
                             int(sum(self.nvec)))
        self.nstep = NStep(cfg.n_step, cfg.gamma)
        self.gamma_n = cfg.gamma ** cfg.n_step
        self._observe(self.env.state)
        self.env_steps = self.updates = self.vsteps = self.episodes = 0
        self.loss, self.eps, self.last_return = math.nan, cfg.eps_start, math.nan
        self.ep_return = np.zeros(cfg.num_envs)
        self.curve: list[dict[str, Any]] = []
        # The best weights and the plan of every anytime point (the harness re-simulates them).
        self.ev = Evaluations(inst, "dqn", cfg.keep_best)
        self.started = time.perf_counter()
        self.time_limit_s: float | None = None
        self.eval_s = 0.0  # how long the last evaluation took: the final one is about as long
        self.eval_vstep = -1  # the vector step of the last evaluation

    def _observe(self, state: SimState) -> None:
        self.state = state
        self.obs = observe(self.inst, self.cfg, state)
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
        state, _, r = self.env.step_state(env_actions(inst, cfg, self.state, act))
        next_obs = observe(inst, cfg, state)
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
        begin = time.perf_counter()
        deadline = None if time_limit_s is None else self.t0 + time_limit_s
        score = self.ev.score(self.online, greedy_policy(self.inst, self.online, self.cfg),
                              deadline)
        now = time.perf_counter()
        row = {
            "vector_step": self.vsteps, "env_steps": self.env_steps, "updates": self.updates,
            "episodes": self.episodes, "wall_s": round(now - self.started, 3),
            "solve_wall_s": round(now - self.t0, 4), "eps": round(self.eps, 5),
            "loss": self.loss, "episode_return": self.last_return, "greedy_weighted_aoi": score,
        }
        self.curve.append(row)
        self.eval_s, self.eval_vstep = now - begin, self.vsteps
        if on_log is not None:  # with the best plan so far, as PPO's `on_eval` rows
            best_moves, best_schedule = self.ev.plans.best()
            on_log(dict(row, best_weighted_aoi=self.ev.best[0], total_steps=self.cfg.total_steps,
                        time_limit_s=time_limit_s, best_moves=best_moves,
                        best_schedule=best_schedule))
        return row

    def _stop_reason(self, time_limit_s: float | None) -> str | None:
        if self.cfg.total_steps is not None and self.env_steps >= self.cfg.total_steps:
            return "steps"
        # Stop one evaluation's time early: the final evaluation then ends within the limit.
        if time_limit_s is not None \
                and time.perf_counter() - self.t0 + self.eval_s >= time_limit_s:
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
        if out_of_time and self.eval_vstep == self.vsteps:
            final = self.curve[-1]  # nothing trained since, and a rollout now would be all hover
        else:
            final = self.evaluate(on_log, time_limit_s)
        return self._result(stopped_by, final)

    def _result(self, stopped_by: str, final: dict[str, Any]) -> TrainResult[DqnConfig]:
        wall = time.perf_counter() - self.started
        weights = self.ev.weights(self.online, final["greedy_weighted_aoi"])
        stats = {
            "env_steps": self.env_steps, "updates": self.updates, "episodes": self.episodes,
            "wall_s": round(wall, 3), "stopped_by": stopped_by,
            "complete": stopped_by == "steps", "deadline_cuts": self.ev.cuts,
            "env_steps_per_s": round(self.env_steps / max(wall, 1e-9), 1),
            "updates_per_s": round(self.updates / max(wall, 1e-9), 1),
            "best_weighted_aoi": self.ev.best[0],
            "final_weighted_aoi": final["greedy_weighted_aoi"], "seed": self.seed,
            # The kept plan's score against time since the solve started, and its plans.
            **self.ev.stats(self.curve),
        }
        return TrainResult(weights, self.cfg, stats, self.curve)


# ---------------------------------------------------------------------------------------------
# Checkpoints (the generic file format is `aoibench.drl.checkpoint`)


@dataclass(frozen=True)
class DqnCheckpoint:
    """A loaded DQN checkpoint."""

    state_dict: dict[str, Any]
    """The weights."""
    config: DqnConfig
    """The resolved config they were trained with."""
    instance_hash: str
    """`Instance.hash` of the instance trained on."""
    instance_name: str
    """Its name."""
    seed: int
    """The training seed."""
    stats: dict[str, Any]
    """What the training run did (`TrainResult.stats`)."""
    versions: dict[str, str]
    """Library versions that produced it."""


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
                    config: DqnConfig | None = None, code: str | None = None) -> DqnCheckpoint:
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
    return DqnCheckpoint(
        state_dict=blob["state_dict"], config=DqnConfig.from_options(ident),
        instance_hash=blob["instance_hash"], instance_name=blob["instance_name"],
        seed=int(blob.get("seed", 0)), stats=dict(blob.get("stats", {})),
        versions=dict(blob.get("versions", {})),
    )


def load_net(inst: Instance, cfg: DqnConfig, state_dict: dict[str, Any],
             device: str = "cpu") -> torch.nn.Module:
    """A Q network of a resolved config with the given weights, in eval mode."""
    net = build_qnet(cfg, inst)
    net.load_state_dict(state_dict)
    return net.to(device).eval()
