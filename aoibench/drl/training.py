"""What every DRL trainer shares: the result record, the device check, the torch thread and
seed scopes, the greedy rollout to a plan, the anytime trace of a learning curve and the plans
of its points, the curve CSV.

Each algorithm (`aoibench.drl.dqn`, `aoibench.drl.ppo`) still reads top to bottom in its own
file; only what is the same in both lives here. torch is imported inside the functions, so this
module loads without it.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from aoibench.drl import features
from aoibench.problem import (
    InputError,
    Instance,
    SimState,
    evaluate,
    initial_state,
    make_plan,
    rollout,
    step,
)
from aoibench.problem.schedule import schedule_by_index, weighted_age

C = TypeVar("C")


class LearnedActions:
    """What a per-instance config (DQN, PPO) derives from its `schedule` and its observation
    kind (`observation`, a `features.observer` kind): the action layout and the length of one
    copy's observation."""

    schedule: str
    observation: str

    def action_sizes(self, inst: Instance) -> list[int]:
        """Sizes of the learned components: per UAV [directions] (rule) or [directions, D+1]."""
        return features.action_sizes(inst, self.schedule == "learned")

    def obs_dim(self, inst: Instance) -> int:
        """Length of one copy's observation (`features.obs_dim` of its kind)."""
        return features.obs_dim(inst, self.observation)

#: A closed-loop policy for `aoibench.problem.rollout`: state -> (moves [B, U], sched [B, U]).
Policy = Callable[[SimState], tuple[np.ndarray, np.ndarray]]


@dataclass
class TrainResult(Generic[C]):
    """Trained weights (CPU state dict), the resolved config and what happened."""

    state_dict: dict[str, Any]
    """The kept weights (the best evaluation's with `keep_best`, else the last)."""
    config: C
    """The resolved config the weights were trained with."""
    stats: dict[str, Any]
    """Counts, rates, why it stopped, `complete`, scores and the `anytime` trace."""
    curve: list[dict[str, Any]] = field(default_factory=list)
    """The learning curve: one row per greedy evaluation."""
    path: Path | None = None
    """Where the trainer wrote its checkpoint (the distribution PPO's resumable file), if it
    did."""


# ---------------------------------------------------------------------------------------------
# Configs: typed dataclasses built from keyword options


def option_types(cls: type) -> dict[str, type | tuple[type, ...]]:
    """The type of every field of a config dataclass (for `Solver.check_options`), read off
    its annotations: `int`, `float`, `bool`, `str`, tuples (given as lists too), `| None`."""
    base = {"int": int, "float": float, "bool": bool, "str": str}
    out: dict[str, type | tuple[type, ...]] = {}
    for f in fields(cls):
        ann = str(f.type)
        kinds: list[type] = [tuple, list] if ann.startswith("tuple") else \
            [base[ann.split(" |")[0]]]
        if "None" in ann:
            kinds.append(type(None))
        out[f.name] = tuple(kinds) if len(kinds) > 1 else kinds[0]
    return out


def config_from_options(cls: type[C], options: dict[str, Any], kind: str,
                        presets: dict[str, dict[str, Any]] | None = None) -> C:
    """A config dataclass from keyword options (with `presets`, `preset=NAME` first, which the
    other options override); an unknown option or preset is an `InputError` naming the known
    ones. Lists of widths become tuples."""
    known = {f.name for f in fields(cls)}
    opts = dict(options)
    preset = opts.pop("preset", None) if presets is not None else None
    bad = sorted(set(opts) - known)
    if bad:
        names = (["preset"] if presets is not None else []) + sorted(known)
        raise InputError(f"unknown {kind} option(s) {', '.join(bad)}; known: "
                         f"{', '.join(names)}", field=bad[0])
    if preset is not None:
        if preset not in (presets or {}):
            raise InputError(f"unknown {kind} preset {preset!r}; known: "
                             f"{', '.join(presets or {})}", field="preset")
        opts = {**(presets or {})[preset], **opts}
    if opts.get("hidden") is not None:
        opts["hidden"] = tuple(int(h) for h in opts["hidden"])
    return cls(**opts)


def config_identity(cfg: Any, skip: Sequence[str]) -> dict[str, Any]:
    """What a checkpoint must match: a config's fields less `skip` (where and how fast it runs,
    or an input whose resolved sizes are kept), tuples as lists (as JSON reads them back)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()
            if k not in skip}


def check_choices(cfg: Any, choices: dict[str, Sequence[str]]) -> None:
    """`InputError` (field: the option) for a string option outside its allowed values."""
    for name, allowed in choices.items():
        value = getattr(cfg, name)
        if value not in allowed:
            raise InputError(f"unknown {name} {value!r}; expected one of "
                             f"{', '.join(allowed)}", field=name)


def check_device(device: str) -> None:
    """Refuse a CUDA device when torch sees none (nothing requires a GPU)."""
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise InputError(f"device {device!r} asked for, but torch sees no CUDA device",
                         field="device")
    if not (device == "cpu" or device.startswith("cuda")):
        raise InputError(f"unknown device {device!r}; expected cpu or cuda", field="device")


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """torch.set_num_threads(n) for the block, then the caller's setting again (training
    leaves the process as it found it)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(max(1, n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


_TORCH_WARM: list[bool] = []  # [True] once `warm_torch` ran in this process


def warm_torch() -> None:
    """Pay, once per process, what torch loads lazily on the first training step of any
    learner here: `import torch`, then a tiny module's forward, MSE backward, gradient clip and
    foreach Adam step (the first Adam constructor imports torch._dynamo: seconds), a
    log-softmax under no_grad and an in-memory `torch.save` / `torch.load(weights_only=True)`
    round trip (the checkpoint path). Instance-independent, so a solver's `warm_up` runs it
    before any clock; a solve calls it too and pays it only when no warm-up did. The global
    torch RNG is left as it was (the module is built inside `fork_rng`), and the thread
    setting is the caller's: a warm-up sets one thread first, so no pool starts before a
    fork. Later calls return at once."""
    if _TORCH_WARM:
        return
    import io

    import torch

    with torch.random.fork_rng(devices=[]):
        net = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, eps=1e-5, foreach=True)
    x = torch.ones(3, 4)
    loss = torch.nn.functional.mse_loss(net(x), torch.zeros(3, 2))
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
    opt.step()
    with torch.no_grad():
        torch.log_softmax(net(x), dim=1).argmax(dim=1).numpy()
    buf = io.BytesIO()
    torch.save({"state_dict": net.state_dict(), "stats": {"wall_s": 0.0}}, buf)
    buf.seek(0)
    net.load_state_dict(torch.load(buf, map_location="cpu", weights_only=True)["state_dict"])
    _TORCH_WARM.append(True)


@contextmanager
def seeded_torch(seed: int) -> Iterator[None]:
    """torch.manual_seed(seed) inside `torch.random.fork_rng`: network initialisation in the
    block depends on the seed only, and the global torch RNG is left untouched."""
    import torch

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def net_policy(inst: Instance, net: Any, observe: Callable[[SimState], np.ndarray],
               mask_of: Callable[[SimState], np.ndarray], pick: Callable[[Any, Any], np.ndarray],
               learned_schedule: bool) -> Policy:
    """The closed-loop policy of a network for `aoibench.problem.rollout`: `pick(obs, mask)`
    (torch tensors on the net's device, no grad) gives the learned components [B, K]."""
    import torch

    from aoibench.drl.features import to_env_actions

    dev = next(net.parameters()).device

    def policy(state: SimState) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            comp = pick(torch.as_tensor(observe(state), device=dev),
                        torch.as_tensor(mask_of(state), device=dev))
        return to_env_actions(inst, state, comp, learned_schedule)

    return policy


def plan_of(inst: Instance, policy: Policy) -> tuple[np.ndarray, np.ndarray]:
    """The open-loop plan (moves [T, U], schedule [T, U]) of a closed-loop policy's rollout."""
    moves, sched = rollout(inst, policy, 1)
    return moves[0], sched[0]


def plan_until(inst: Instance, policy: Policy, deadline: float | None
               ) -> tuple[np.ndarray, np.ndarray, int | None]:
    """`plan_of`, stopped at `deadline` (a `time.perf_counter()` reading; None: never): from the
    first slot that starts past it the UAVs hover and serve by the max-age rule (two table
    lookups a slot, where the policy's features can cost milliseconds on a large instance), so a
    plan is always in hand by then. Returns (moves, schedule, the 1-based slot the policy
    stopped at, or None when it planned every slot)."""
    state = initial_state(inst, 1)
    t_max, u = inst.horizon, inst.n_uav
    moves = np.zeros((t_max, u), dtype=np.int64)
    sched = np.zeros_like(moves)
    hover = np.zeros((1, u), dtype=np.int64)

    def rule(s: SimState) -> np.ndarray:  # serve the covered device of largest theta * A
        return schedule_by_index(inst, s, weighted_age(inst, s))

    slot_s = 0.0
    if deadline is not None:  # what a hover slot costs: the tail after the cut must fit too
        begin = time.perf_counter()
        step(inst, state, hover, rule(state))
        slot_s = 1.5 * (time.perf_counter() - begin)
    cut: int | None = None
    for t in range(t_max):
        if cut is None and deadline is not None \
                and time.perf_counter() + (t_max - t) * slot_s >= deadline:
            cut = t + 1
        m, w = policy(state) if cut is None else (hover, rule(state))
        moves[t], sched[t] = m[0], w[0]
        state, _ = step(inst, state, m, w)
    return moves, sched, cut


def plan_score(inst: Instance, solver: str, moves: np.ndarray, sched: np.ndarray) -> float:
    """weighted_aoi of a plan, re-simulated by the scorer (the MDP is deterministic, so this
    is the plan's true score)."""
    return float(evaluate(inst, make_plan(inst, solver, moves, sched)).weighted_aoi)


def anytime_of(curve: Sequence[dict[str, Any]], keep_best: bool) -> list[list[float]]:
    """The anytime trace of a learning curve: `[solve_wall_s, score of the plan held then]` per
    evaluation; with `keep_best` the held plan is the best so far (running minimum)."""
    scores = [float(r["greedy_weighted_aoi"]) for r in curve]
    held = np.minimum.accumulate(scores) if keep_best and scores else scores
    return [[float(r["solve_wall_s"]), float(s)] for r, s in zip(curve, held, strict=True)]


class CurvePlans:
    """The plan of every anytime point of a learning curve, so the harness can re-simulate it
    (`aoibench.problem.anytime`): `add` one evaluation's greedy plan and score; the point's plan
    is the held one (the best so far with `keep_best`, else this one), as in `anytime_of`.
    Distinct plans are stored once. `stats()` gives the checkpoint's `anytime_plans`
    ([moves, schedule] lists per distinct plan) and `anytime_plan` (one index per point)."""

    def __init__(self, keep_best: bool) -> None:
        self.keep_best = keep_best
        self.plans: list[list[list[list[int]]]] = []
        self.plan_of: list[int] = []
        self._index: dict[bytes, int] = {}
        self._best: tuple[float, int] = (float("inf"), -1)
        #: Per distinct plan, the slot its rollout was stopped at by the time limit (None: the
        #: policy planned every slot; `plan_until`).
        self.cut: list[int | None] = []

    def add(self, moves: np.ndarray, sched: np.ndarray, score: float,
            cut: int | None = None) -> None:
        key = moves.astype(np.int64).tobytes() + b"|" + sched.astype(np.int64).tobytes()
        if key not in self._index:
            self._index[key] = len(self.plans)
            self.plans.append([moves.astype(int).tolist(), sched.astype(int).tolist()])
            self.cut.append(cut)
        idx = self._index[key]
        if score < self._best[0]:
            self._best = (float(score), idx)
        self.plan_of.append(self._best[1] if self.keep_best else idx)

    def best(self) -> tuple[np.ndarray, np.ndarray]:
        """(moves, schedule) of the best plan so far (an `on_eval` row's `best_moves` /
        `best_schedule`)."""
        moves, sched = self.plans[self._best[1]]
        return np.asarray(moves, dtype=np.int64), np.asarray(sched, dtype=np.int64)

    def stats(self) -> dict[str, Any]:
        return {"anytime_plans": self.plans, "anytime_plan": self.plan_of,
                "anytime_plans_cut": self.cut}


def state_copy(net: Any) -> dict[str, Any]:
    """A CPU copy of a module's state dict (what a checkpoint stores)."""
    return {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}


class Evaluations:
    """The greedy evaluations of one per-instance training run (`dqn`, `ppo`): each plays the
    current weights' greedy policy, stopped at the deadline (`plan_until`), and re-simulates
    its plan; the best weights so far, the plan of every anytime point (`CurvePlans`) and how
    many evaluations the deadline cut are kept here."""

    def __init__(self, inst: Instance, solver: str, keep_best: bool,
                 t0: float | None = None) -> None:
        self.inst, self.solver, self.keep_best = inst, solver, keep_best
        self.plans = CurvePlans(keep_best)
        self.best: tuple[float, dict[str, Any] | None] = (float("inf"), None)
        """The best score so far and the weights that gave it."""
        self.cuts = 0
        """Evaluations whose rollout the deadline cut."""
        self.started = time.perf_counter()
        self.t0 = self.started if t0 is None else t0
        """When the solve started (`solve_wall_s` counts from it)."""
        self.curve: list[dict[str, Any]] = []
        """The learning curve: one row per `record`."""
        self.eval_s = 0.0
        """How long the last `record` took: the next (the final) one is about as long."""

    def record(self, net: Any, policy: Policy, deadline: float | None,
               row: dict[str, Any]) -> dict[str, Any]:
        """`score` the greedy policy and append the curve row: the algorithm's `row`, the
        clocks, the score and the best so far."""
        begin = time.perf_counter()
        score = self.score(net, policy, deadline)
        now = time.perf_counter()
        row = {**row, "wall_s": round(now - self.started, 3),
               "solve_wall_s": round(now - self.t0, 4), "greedy_weighted_aoi": score,
               "best_weighted_aoi": self.best[0]}
        self.curve.append(row)
        self.eval_s = now - begin
        return row

    def finish(self, net: Any, counts: dict[str, Any], *, stopped_by: str, complete: bool,
               seed: int, cuts: int = 0) -> tuple[dict[str, Any], dict[str, Any]]:
        """(kept weights, stats) of a finished run, its last curve row the final evaluation:
        the algorithm's `counts` (env_steps, updates, ...), rates, why it stopped, the deadline
        cuts (`cuts` of its own plus the evaluations'), scores and the anytime trace."""
        wall = time.perf_counter() - self.started
        final = self.curve[-1]["greedy_weighted_aoi"]
        stats = {
            **counts, "wall_s": round(wall, 3), "stopped_by": stopped_by, "complete": complete,
            "deadline_cuts": cuts + self.cuts,
            "env_steps_per_s": round(counts["env_steps"] / max(wall, 1e-9), 1),
            "updates_per_s": round(counts["updates"] / max(wall, 1e-9), 2),
            "best_weighted_aoi": self.best[0], "final_weighted_aoi": final, "seed": seed,
            **self.stats(self.curve),  # the kept plan's score against time, and its plans
        }
        return self.weights(net, final), stats

    def score(self, net: Any, policy: Policy, deadline: float | None) -> float:
        """The re-simulated score of `policy` (the greedy policy of `net`); `net`'s weights are
        kept when it is the best so far."""
        moves, sched, cut = plan_until(self.inst, policy, deadline)
        score = plan_score(self.inst, self.solver, moves, sched)
        self.plans.add(moves, sched, score, cut=cut)
        self.cuts += cut is not None
        if score < self.best[0]:
            self.best = (score, state_copy(net))
        return score

    def weights(self, net: Any, final_score: float) -> dict[str, Any]:
        """The weights a run keeps: the best evaluation's with `keep_best` when it beats the
        final one, else `net`'s."""
        if self.keep_best and self.best[1] is not None and self.best[0] < final_score:
            return self.best[1]
        return state_copy(net)

    def stats(self, curve: Sequence[dict[str, Any]]) -> dict[str, Any]:
        """The anytime trace of the curve and the plan of each of its points (`anytime`,
        `anytime_plans`, `anytime_plan`, `anytime_plans_cut`), for the harness."""
        return {"anytime": anytime_of(curve, self.keep_best), **self.plans.stats()}


def write_curve(path: str | Path, curve: list[dict[str, Any]], fields: Sequence[str]) -> None:
    """A learning curve as CSV, one row per evaluation, the columns `fields`, written
    atomically (a resumed run's curve is never half a file)."""
    import io

    from aoibench.fileio import atomic_write_text

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fields), extrasaction="ignore")
    w.writeheader()
    w.writerows(curve)
    atomic_write_text(p, buf.getvalue())


# ---------------------------------------------------------------------------------------------
# The per-instance PPO's rollout pacing

#: An update pass over a sample costs about this many collection steps of it (forward and
#: backward of the actor and critic against one no-grad forward, the features and the
#: simulator; measured on 61x61 / 8 UAVs / 150 devices): it predicts an iteration's length.
UPDATE_COST = 3.0
MIN_CUT_STEPS = 8  # a rollout cut short at its deadline keeps at least this many slots


def rollout_pace(t: int, steps: int, begin: float, deadline: float | None, epochs: int,
                 least: int) -> str | None:
    """Before slot `t` of a rollout of `steps` slots whose second slot began at `begin` (the
    first one warms up): "cut" when the rollout and its update (`UPDATE_COST` per sample and
    epoch) would end past `deadline` and not one slot more fits, "give up" when not even the
    `least` slots worth an update would, else None (go on)."""
    if deadline is None or t <= 1:
        return None
    now = time.perf_counter()
    pace = (now - begin) / (t - 1)
    learn = pace * epochs * UPDATE_COST  # per collected slot
    if now + pace * (steps - t) + learn * steps <= deadline:  # the whole rollout fits
        return None
    if t < least:
        return "give up" if now + pace * (least - t) + learn * least > deadline else None
    return "cut" if now + pace + learn * (t + 1) > deadline else None


# ---------------------------------------------------------------------------------------------
# Exploring starts and sampling, shared by the PPOs


def start_states(inst: Instance, b: int, share: float, rng: np.random.Generator) -> SimState:
    """B initial states; a `share` of them (drawn per copy) at a uniformly random cell with ages
    uniform in 1..aoi_max (full battery, flying, slot 1 as in every episode)."""
    state = initial_state(inst, b)
    if share <= 0:
        return state
    pick = rng.random(b) < share
    cells = rng.integers(0, inst.n_cells, size=state.pos.shape)
    ages = rng.integers(1, inst.aoi_max + 1, size=state.age.shape)
    return SimState(pos=np.where(pick[:, None], cells, state.pos), energy=state.energy,
                    mode=state.mode, age=np.where(pick[:, None], ages, state.age), t=1)


def gumbel_argmax(logp: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """Row-wise argmax of log-probabilities [N, K], with Gumbel noise from `rng` a sample of the
    categorical (None: the greedy choice); a masked action (-inf) is never chosen."""
    if rng is not None:
        logp = logp - np.log(-np.log(rng.random(logp.shape) + 1e-300) + 1e-300)
    return logp.argmax(axis=1)


def random_actions(rng: np.random.Generator, mask: np.ndarray, nvec: list[int]) -> np.ndarray:
    """Uniform random valid action per component, [B, K] (uniform over joint valid actions)."""
    offsets = np.concatenate([[0], np.cumsum(nvec)])
    out = np.empty((mask.shape[0], len(nvec)), dtype=np.int64)
    for k in range(len(nvec)):
        m = mask[:, offsets[k]:offsets[k + 1]]
        out[:, k] = np.where(m, rng.random(m.shape), -1.0).argmax(axis=1)
    return out
