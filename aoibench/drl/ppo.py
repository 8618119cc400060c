"""Proximal Policy Optimisation (Schulman et al. 2017) on the batched env, in one file, CleanRL
style (after CleanRL's ppo.py, with invalid-action masking as in Huang & Ontanon 2020).

The loop: collect `num_steps` slots from `num_envs` copies of `VecUAVEnv` (one batched simulator
call per slot), advantages by GAE(lambda), then `update_epochs` passes of the clipped surrogate
with an entropy bonus and a value loss over shuffled minibatches; until the time limit
(budget-true) or `total_steps`.

The policy is factored (one categorical per action component, log pi = their sum). With
`schedule="rule"` (default) the network chooses each UAV's move and each UAV serves its covered
device of largest theta_d * A_d: an action space, not a planner in the loop; `"learned"` is the
paper's (move, schedule) per UAV. Invalid actions get logit -inf, so sampling (Gumbel-max with
numpy noise), the argmax and the entropy never see them. Observations: `features.observer`
(`features="geometry"` adds per-UAV coverage, offsets to each device's nearest cover and a fuel
ratio). `head="field"` (default) adds to each move's logit a learned per-device urgency (one
small network shared by every device) times how much the move shortens the way to the device's
coverage: every parameter is learned, no planner in it.

`random_starts` (default 0.5): half the training copies start each episode at a random cell
with random ages; the plan is always the rollout from the instance's start (without it the
5-device Fig. 6 copy settles in a cycle that never serves one far device: 1.39x the best
planner after 300 s; with it 0.98x, reports/ppo). With `keep_best` the weights of the best
greedy evaluation are kept (the MDP is deterministic). Seeding: init by `torch.manual_seed`
inside `fork_rng`, every draw from `numpy.random.default_rng(seed)`: the same seed and step cap
give the same weights on the same machine.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from aoibench.drl import features
from aoibench.drl.buffers import Rollout
from aoibench.drl.env import VecUAVEnv, join_actions
from aoibench.drl.losses import (
    clipped_loss,
    clipped_step,
    gae,
    logp_entropy,
    masked_log_probs,
    sample,
)
from aoibench.drl.memory import DEFAULT_ENVS, MB
from aoibench.drl.memory import ppo_sample_bytes as sample_bytes
from aoibench.drl.training import (
    MIN_CUT_STEPS,
    UPDATE_COST,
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
    rollout_pace,
    seeded_torch,
    start_states,
    torch_threads,
)
from aoibench.problem import InputError, Instance, SimState

if TYPE_CHECKING:  # torch is imported lazily inside the functions that need it
    import torch

SCHEDULES = ("rule", "learned")
HEADS = ("mlp", "field")
FEATURES = ("env", "geometry")
MIN_STEPS = 16  # a memory-shortened rollout keeps at least this many slots per copy


@dataclass(frozen=True)
class PpoConfig(LearnedActions):
    """Every knob of the PPO. `None` fields resolve per instance (see `resolve`)."""

    schedule: str = "rule"
    """Who schedules: "rule" (covered device of max theta*A; the network moves) or "learned"."""
    features: str = "geometry"
    """Observation: "env" (`aoibench.drl.env.encode`) or "geometry" (plus coverage and offsets)."""
    head: str = "field"
    """Move logits: "mlp" (an MLP of the observation) or "field" (plus the learned urgency)."""
    mask_uncovered: bool = True
    """With schedule="learned", mask schedules of devices the UAV does not cover."""
    total_steps: int | None = None
    """Cap on environment transitions (None: train until the time limit)."""
    num_envs: int | None = None
    """Copies stepped together; None = 64, fewer when `MIN_STEPS` slots would not fit."""
    num_steps: int | None = None
    """Slots per copy per rollout; None = the horizon, fewer when they would not fit."""
    rollout_mb: float = 3072.0
    """MB of one rollout and its update (`memory.ppo_sample_bytes`), sizing the None shapes."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the actor and of the critic."""
    lr: float = 1e-3
    """Adam learning rate."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """lambda of generalised advantage estimation."""
    update_epochs: int = 4
    """Passes over each rollout."""
    num_minibatches: int = 4
    """Minibatches per pass."""
    clip_coef: float = 0.2
    """Clip range of the probability ratio."""
    ent_coef: float = 0.01
    """Weight of the entropy bonus."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    max_grad_norm: float = 0.5
    """Clip the gradient norm at this value."""
    target_kl: float | None = None
    """Stop an update's epochs early when the approximate KL exceeds this (None: never)."""
    reward_scale: float | None = None
    """Factor on rewards for the value function; None = 1 / (10 sum_d theta_d)."""
    random_starts: float = 0.5
    """Share of training copies that start each episode at a random cell with random ages."""
    eval_every: int = 2
    """Iterations (rollout + update) between greedy evaluations."""
    keep_best: bool = True
    """Keep the weights of the best greedy evaluation rather than the last ones."""
    device: str = "cpu"
    """Torch device (cpu or cuda); not part of a checkpoint's identity."""
    threads: int = 1
    """torch.set_num_threads for training (1 is fastest for these small nets on 2 cores)."""

    @property
    def observation(self) -> str:
        """The `features.observer` kind: flat (features="env"), geometry, or field (its head)."""
        if self.features == "env":
            return "flat"
        return "field" if self.head == "field" else "geometry"

    def check(self) -> None:
        """InputError (field: the option's name) for a value out of its range."""
        check_choices(self, {"schedule": SCHEDULES, "features": FEATURES, "head": HEADS})
        positive = ("update_epochs", "num_minibatches", "eval_every", "threads")
        for name in (*positive, "num_envs", "num_steps", "total_steps"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise InputError(f"{name} must be >= 1, got {v}", field=name)
        if not 0.0 <= self.random_starts <= 1.0:
            raise InputError("random_starts must be in [0, 1]", field="random_starts")
        for name in ("lr", "clip_coef", "max_grad_norm"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name} must be > 0", field=name)
        if not (0 < self.gamma <= 1 and 0 <= self.gae_lambda <= 1):
            raise InputError("gamma must be in (0, 1] and gae_lambda in [0, 1]", field="gamma")
        if self.head == "field" and self.features != "geometry":
            raise InputError('head="field" needs features="geometry"', field="head")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise InputError("hidden must be a non-empty list of positive widths", field="hidden")
        if not self.rollout_mb > 0:
            raise InputError("rollout_mb must be > 0", field="rollout_mb")

    def resolve(self, inst: Instance) -> PpoConfig:
        """Check the values and fill the None fields for this instance."""
        self.check()
        envs, steps = self._rollout_shape(inst)
        if envs * steps < self.num_minibatches:
            raise InputError("num_envs * num_steps must be >= num_minibatches",
                             field="num_minibatches")
        scale = self.reward_scale or 1.0 / (10.0 * float(sum(inst.weights) or 1.0))
        return replace(self, num_envs=int(envs), num_steps=int(steps), reward_scale=float(scale),
                       hidden=tuple(int(h) for h in self.hidden))

    def _rollout_shape(self, inst: Instance) -> tuple[int, int]:
        """(num_envs, num_steps): the given ones, else 64 x T shrunk to fit `rollout_mb`, slots
        first (down to `MIN_STEPS`: more copies keep the batch diverse), then copies."""
        envs = self.num_envs or DEFAULT_ENVS
        steps = self.num_steps or inst.horizon
        fit = int(self.rollout_mb * MB) // sample_bytes(inst, self)  # transitions that fit
        if self.num_steps is None and envs * steps > fit:
            steps = max(min(fit // envs, steps), min(MIN_STEPS, inst.horizon))
        if self.num_envs is None and envs * steps > fit:
            envs = max(fit // steps, 1)
        return envs, steps

    def identity(self) -> dict[str, Any]:
        """What a checkpoint must match (rollout_mb out: the sizes it gave are kept)."""
        return config_identity(self, ("device", "threads", "rollout_mb"))

    @staticmethod
    def from_options(options: dict[str, Any]) -> PpoConfig:
        """Build a config from keyword options, refusing unknown ones."""
        return config_from_options(PpoConfig, options, "PPO")


#: The type of each option (for `Solver.check_options`): one entry per `PpoConfig` field.
OPTION_TYPES: dict[str, type | tuple[type, ...]] = option_types(PpoConfig)


# ---------------------------------------------------------------------------------------------
# Network, masks, greedy policy


def policy_mask(inst: Instance, cfg: PpoConfig, state: SimState) -> np.ndarray:
    """[B, sum(action_sizes)] True for the actions the policy may take."""
    return features.learned_mask(inst, state, rule_schedule=cfg.schedule == "rule",
                        mask_uncovered=cfg.mask_uncovered)


def build_agent(inst: Instance, cfg: PpoConfig) -> torch.nn.Module:
    """Actor and critic MLPs, CleanRL's init (`nets.ActorCritic`; the field head reads
    `features.field_inputs`), built inside `fork_rng`: the global torch RNG is spared."""
    import torch

    from aoibench.drl.nets import ActorCritic, FieldLayout

    field = FieldLayout(**features.field_inputs(inst)) if cfg.head == "field" else None
    with torch.random.fork_rng(devices=[]):
        return ActorCritic(cfg.obs_dim(inst), cfg.hidden, sum(cfg.action_sizes(inst)), field)


def greedy_policy(inst: Instance, agent: torch.nn.Module, cfg: PpoConfig) -> Policy:
    """The closed-loop argmax policy, for `aoibench.problem.rollout`."""
    sizes = cfg.action_sizes(inst)
    return net_policy(inst, agent, features.observer(inst, cfg.observation),
                      lambda s: policy_mask(inst, cfg, s),
                      lambda o, m: sample(masked_log_probs(agent.logits(o), m, sizes), None),
                      cfg.schedule == "learned")


# ---------------------------------------------------------------------------------------------
# Training


CURVE_FIELDS = ("iteration", "env_steps", "updates", "wall_s", "solve_wall_s", "episode_return",
                "entropy", "approx_kl", "greedy_weighted_aoi", "best_weighted_aoi")


def collect(env: VecUAVEnv, agent: torch.nn.Module, cfg: PpoConfig, rng: np.random.Generator,
            observe: Callable[[SimState], np.ndarray], ep_return: np.ndarray,
            returns: list[float], deadline: float | None = None) -> Rollout | None:
    """Step every copy `num_steps` slots with the sampled policy (autoreset at the horizon).
    With a `deadline` the rollout ends early at the last slot whose update still fits
    (`training.rollout_pace`), bootstrapped by the critic as one that ends mid-episode; None
    when not even `MIN_CUT_STEPS` slots would fit (on a large instance one iteration can take a
    minute)."""
    import torch

    inst, s, b = env.inst, cfg.num_steps or env.inst.horizon, env.num_envs
    sizes = cfg.action_sizes(inst)
    ro = Rollout.zeros(s, b, cfg.obs_dim(inst), sum(sizes), len(sizes))
    least = max(MIN_CUT_STEPS, -(-cfg.num_minibatches // b))
    begin = time.perf_counter()
    for t in range(s):
        if t == 1:  # the pace is taken from the second step on: the first one warms up
            begin = time.perf_counter()
        pace = rollout_pace(t, s, begin, deadline, cfg.update_epochs, least)
        if pace == "give up":
            return None
        if pace == "cut":
            ro = ro.head(t)
            break
        state = env.state
        ro.obs[t], ro.mask[t] = observe(state), policy_mask(inst, cfg, state)
        with torch.no_grad():
            o = torch.as_tensor(ro.obs[t])
            m = torch.as_tensor(ro.mask[t])
            logp = masked_log_probs(agent.logits(o), m, sizes)
            ro.act[t] = sample(logp, rng)
            a = torch.as_tensor(ro.act[t])
            ro.logp[t] = sum(p.gather(1, a[:, j:j + 1])[:, 0] for j, p in enumerate(logp))
            ro.val[t] = agent.value(o).numpy()
        moves, sched = features.to_env_actions(inst, state, ro.act[t], cfg.schedule == "learned")
        nxt, _, r = env.step_state(join_actions(moves, sched))
        ro.rew[t] = r * cfg.reward_scale
        ep_return += r
        if nxt.t > inst.horizon:  # every copy ends together: a true terminal, reset all
            ro.done[t] = 1.0
            returns.append(float(ep_return.mean()))
            ep_return[:] = 0.0
            env.state = start_states(inst, b, cfg.random_starts, rng)
    if not ro.done[-1].all():
        with torch.no_grad():
            ro.last_val = agent.value(torch.as_tensor(observe(env.state))).numpy()
    return ro


def update(agent: torch.nn.Module, opt: torch.optim.Optimizer, cfg: PpoConfig, sizes: list[int],
           ro: Rollout, rng: np.random.Generator, deadline: float | None = None,
           first_mb_s: float = 0.0) -> dict[str, float]:
    """`update_epochs` passes of the clipped PPO loss over shuffled minibatches. With a
    `deadline` the passes stop early, as with `target_kl`, before a minibatch that would end
    past it (its length: the last one's, `first_mb_s` for the first)."""
    import torch

    adv, ret = gae(ro.rew, ro.val, ro.last_val, cfg.gamma, cfg.gae_lambda, ro.done)
    n = adv.size
    flat = {k: torch.as_tensor(v.reshape(n, -1) if v.ndim > 2 else v.reshape(n))
            for k, v in (("obs", ro.obs), ("mask", ro.mask), ("act", ro.act), ("logp", ro.logp),
                         ("adv", adv), ("ret", ret))}
    mb = max(n // cfg.num_minibatches, 1)
    steps, kl, ent_mean = 0, 0.0, 0.0
    mb_s, out_of_time = first_mb_s, False
    for _ in range(cfg.update_epochs):
        order = rng.permutation(n)
        for start in range(0, n - mb + 1, mb):
            begin = time.perf_counter()
            if deadline is not None and begin + mb_s > deadline:
                out_of_time = True
                break
            i = torch.as_tensor(order[start:start + mb])
            obs = flat["obs"][i]  # gathered once: a minibatch of large observations is big
            logp = masked_log_probs(agent.logits(obs), flat["mask"][i], sizes)
            new_lp, ent = logp_entropy(logp, flat["mask"][i], sizes, flat["act"][i])
            loss, kl, _ = clipped_loss(new_lp, flat["logp"][i], flat["adv"][i],
                                       agent.value(obs), flat["ret"][i], ent,
                                       clip_coef=cfg.clip_coef, ent_coef=cfg.ent_coef,
                                       vf_coef=cfg.vf_coef)
            clipped_step(opt, loss, agent, cfg.max_grad_norm)
            steps += 1
            ent_mean = float(ent.detach().mean())
            mb_s = time.perf_counter() - begin
        if out_of_time or (cfg.target_kl is not None and kl > cfg.target_kl):
            break
    return {"updates": steps, "approx_kl": kl, "entropy": ent_mean, "cut": float(out_of_time)}


def train(inst: Instance, cfg: PpoConfig | None = None, *, seed: int = 0,
          time_limit_s: float | None = None,
          on_eval: Callable[[dict[str, Any]], None] | None = None, t0: float | None = None
          ) -> TrainResult[PpoConfig]:
    """Train until `time_limit_s` (seconds from `t0`, a `time.perf_counter()` reading, default
    now) or `cfg.total_steps` transitions, whichever comes first (one must be set). `on_eval`
    gets each curve row with the best greedy plan so far (`best_moves` / `best_schedule`)."""
    cfg = (cfg or PpoConfig()).resolve(inst)
    if time_limit_s is None and cfg.total_steps is None:
        raise InputError("PPO needs a time limit or total_steps", field="total_steps")
    check_device(cfg.device)
    if cfg.device != "cpu":  # rollouts and updates here run on CPU tensors
        raise InputError("the PPO trains on cpu only (its nets are tiny)", field="device")
    with torch_threads(cfg.threads):  # the caller's setting comes back afterwards
        return _train(inst, cfg, seed, time_limit_s, on_eval,
                      time.perf_counter() if t0 is None else t0)


def _train(inst: Instance, cfg: PpoConfig, seed: int, time_limit_s: float | None,
           on_eval: Callable[[dict[str, Any]], None] | None, t0: float
           ) -> TrainResult[PpoConfig]:
    import torch

    rng = np.random.default_rng(seed)
    with seeded_torch(seed):
        agent = build_agent(inst, cfg)
    opt = torch.optim.Adam(agent.parameters(), lr=cfg.lr, eps=1e-5, foreach=True)
    sizes = cfg.action_sizes(inst)
    observe = features.observer(inst, cfg.observation)
    env = VecUAVEnv(inst, cfg.num_envs)
    env.reset(seed=seed)
    env.state = start_states(inst, cfg.num_envs, cfg.random_starts, rng)
    ep_return, returns = np.zeros(cfg.num_envs), [math.nan]
    env_steps = updates = it = 0
    info: dict[str, float] = {"approx_kl": math.nan, "entropy": math.nan}
    per_iter = cfg.num_envs * (cfg.num_steps or inst.horizon)
    stopped_by = "steps"
    last_iter_s = 0.0  # how long the last iteration took: the next one is about as long

    ev = Evaluations(inst, "ppo", cfg.keep_best, t0)  # best weights, anytime plans, curve
    deadline = None if time_limit_s is None else t0 + time_limit_s
    # Rollouts and updates the deadline cut short (evaluations: `ev.cuts`): a complete run
    # without any owes nothing to its budget (`stats["deadline_cuts"]`).
    cuts = 0

    def evaluate_now() -> None:
        # Stopped at the time limit (hover by the max-age rule from there): never past it.
        row = ev.record(agent, greedy_policy(inst, agent, cfg), deadline, {
            "iteration": it, "env_steps": env_steps, "updates": updates,
            "episode_return": returns[-1], "entropy": info["entropy"],
            "approx_kl": info["approx_kl"]})
        if on_eval is not None:  # with the best plan so far
            best_moves, best_schedule = ev.plans.best()
            on_eval(dict(row, best_moves=best_moves, best_schedule=best_schedule))

    evaluate_now()  # the untrained policy: the trace starts with a plan in hand
    while cfg.total_steps is None or env_steps + per_iter <= cfg.total_steps:
        # An iteration is coarse (a whole rollout and its update epochs), so stop before one
        # that would end past the limit rather than after: the solver's reserve stays whole.
        begin = time.perf_counter()
        if time_limit_s is not None and begin - t0 + last_iter_s + ev.eval_s > time_limit_s:
            stopped_by = "time_limit"
            break
        # The iteration must leave room for the evaluation after it (on a large instance both
        # are seconds): the rollout gives up early when its pace says it would not.
        until = None if deadline is None else deadline - ev.eval_s
        ro = collect(env, agent, cfg, rng, observe, ep_return, returns, until)
        if ro is None:
            stopped_by = "time_limit"
            break
        collect_s = time.perf_counter() - begin
        env_steps += ro.rew.size  # fewer than per_iter when the deadline cut the rollout
        cuts += ro.rew.size < per_iter
        info = update(agent, opt, cfg, sizes, ro, rng, until,
                      first_mb_s=collect_s * UPDATE_COST / cfg.num_minibatches)
        updates += int(info["updates"])
        cuts += bool(info["cut"])
        it += 1
        if it % cfg.eval_every == 0:
            evaluate_now()
        last_iter_s = time.perf_counter() - begin
    if ev.curve[-1]["iteration"] != it:
        evaluate_now()
    weights, stats = ev.finish(
        agent, {"env_steps": env_steps, "updates": updates, "iterations": it},
        stopped_by=stopped_by, complete=cfg.total_steps is not None and stopped_by == "steps",
        seed=seed, cuts=cuts)
    return TrainResult(weights, cfg, stats, ev.curve)


def load_agent(inst: Instance, cfg: PpoConfig, state_dict: dict[str, Any]) -> torch.nn.Module:
    """An agent of a resolved config with the given weights, in eval mode."""
    agent = build_agent(inst, cfg)
    agent.load_state_dict(state_dict)
    return agent.eval()
