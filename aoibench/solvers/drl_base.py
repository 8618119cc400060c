"""The one base of the DRL solvers (`dqn`, `dqn-demo`, `ppo`): the same share of the same time
limit, one checkpoint cache rule, one anytime trace, one device check and the same meta fields.

Before any clock (the timing contract, `Solver.warm_up`): `warm_up` sets torch to one thread,
imports torch and the learner's modules and takes one tiny Adam step
(`aoibench.drl.training.warm_torch`: the first Adam constructor imports torch._dynamo, seconds
on a loaded machine), once per worker; the cells forked from it inherit all of it. None of it
sees an instance, so none of it is charged to a cell.

A solve, for every learner:
1. The clock starts at the call. What `warm_up` does is done again only if no warm-up ran in
   this process (a test or a notebook calling `solve` directly then pays the imports inside
   its own limit, before training starts).
2. The options resolve into the algorithm's config for this instance; its device is checked.
3. The checkpoint: `checkpoint=PATH` when the solver takes that option and it is given (an
   input file of the cell key, `input_files`), else a cache file in
   `aoibench.drl.checkpoint.cache_dir()`,
   `<tag><instance>-<hash>-<config identity hash>-<code>-s<seed>-b<budget>.pt`, `<code>` being
   the solver's code fingerprint (`solver_code` here: its import closure,
   library versions and input files), also stored in the file, and `<budget>` the budget it
   was trained for. A cell's result never depends on what ran before it: a cached checkpoint
   serves a cell of the budget it was trained for, or, when its training was budget-free
   (`budget_free`: it completed its `total_steps` and no deadline cut a rollout, an update or
   an evaluation), any cell of at least that budget, since that cell would train the same
   weights (same seed, same steps). Anything else is trained afresh and written under this
   budget's name, beside the others. A cached file that cannot be read, or is of another
   format, instance, config or code, is never trusted: it is trained again and overwritten
   (meta `cache_refused` says why). A given `checkpoint=PATH` of another instance or config
   is refused with an `InputError` (`load_model_checkpoint`).
4. Training runs until `train_limit_s(budget)` seconds after the clock started (or until
   `total_steps`): the budget (the time limit, `DEFAULT_BUDGET_S` without one) less
   `reserve_s(budget)` = 0.5 s + 10 %, kept for the last evaluation, saving and reloading the
   checkpoint and the greedy rollout.
5. The plan is the greedy rollout of the checkpoint's weights, stopped at `finish_s(budget)`
   before the budget ends (`aoibench.drl.training.plan_until`: from there the UAVs hover and
   serve by the max-age rule). A rollout cut so is replaced by the plan the trainer's last
   evaluation kept when that one is whole (the same weights' plan); a plan still cut short is
   returned with status `timeout` and a message naming the slot. So on an instance too large
   to train in the budget (a rollout of 101x101 / 16 UAVs / 500 devices takes seconds) the
   solve still answers within its limit, with the untrained or hovering plan.
6. Memory: `memory_mb` estimates the peak from the sizes (the algorithm's `memory_bytes` plus
   `BASE_MB`); `applicable` refuses an instance whose estimate is over the cell's memory limit
   (`cell_memory_mb`), so it is `n/a`, never killed for memory halfway. The replay (DQN) and
   the rollout (PPO) are sized to their configs' memory budgets (`replay_mb`, `rollout_mb`).
   The anytime trace is the one
   stored with the checkpoint, one plan per evaluation (`AnytimeTrace.record_plan`: seconds
   since the training solve started, the plan held then, i.e. the best so far with
   `keep_best`, and its score), so the harness re-simulates every point. A cache hit returns
   the same trace (meta `cached: true`; the wall times are those of the run that trained it),
   so a report does not depend on the cache.

The algorithm itself stays in its own module of `aoibench.drl`, imported lazily by the hooks
(`make_config`, `train_model`, `greedy_plan`): listing solvers never loads torch.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from aoibench.problem import Instance, make_plan
from aoibench.solvers.base import Solver, SolveResult

DEFAULT_BUDGET_S = 60.0  # training budget when the harness gives no time limit
RESERVE_FIXED_S = 0.5  # seconds every solve keeps back from training ...
RESERVE_SHARE = 0.10  # ... plus this share of its budget
FINISH_FIXED_S = 0.25  # the final rollout stops this long before the budget ends ...
FINISH_SHARE = 0.02  # ... plus this share of it (building the plan and the meta, returning)
#: MB of address space a DRL solve has before its own arrays: the interpreter with numpy and
#: torch loaded (~650 MB of address space measured) and the instance's tables, with room for
#: the allocator's arenas and torch's threads.
BASE_MB = 1200.0
MB = 1 << 20
CELL_MEMORY_ENV = "AOIBENCH_CELL_MEMORY_MB"  # the cell's --memory-limit, set by the cell process


def solver_code(solver: Any) -> str:
    """The code fingerprint of a solver instance with its options (what a cached checkpoint is
    keyed and checked on). Computed here, in solvers/, and handed down: drl/ imports nothing
    above it (`aoibench.fingerprint` reads the solver registry)."""
    from aoibench.fingerprint import code_fingerprint

    return code_fingerprint(type(solver), dict(getattr(solver, "options", {}) or {}))


def finish_s(budget_s: float) -> float:
    """Seconds before the end of the budget at which the final rollout stops planning."""
    return FINISH_FIXED_S + FINISH_SHARE * budget_s


def cell_memory_mb() -> float:
    """The memory limit a solve is held to, in MB (0: none): the cell's `--memory-limit`, which
    a cell process finds in $AOIBENCH_CELL_MEMORY_MB (`aoibench.harness.isolate`), else this
    process's address-space limit (RLIMIT_AS) when there is one, else the harness's default
    cell limit (8 GB), so that a solve run in-process (a test, a notebook) is refused where
    its cell would be, rather than growing until the machine kills it."""
    import os
    import resource

    from aoibench.harness.options import DEFAULT_MEMORY_MB

    given = os.environ.get(CELL_MEMORY_ENV)
    if given is not None:
        try:
            return max(float(given), 0.0)
        except ValueError:
            pass
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft == resource.RLIM_INFINITY or soft <= 0:
        return float(DEFAULT_MEMORY_MB)
    return soft / MB


def reserve_s(budget_s: float) -> float:
    """Seconds of a budget kept back from training, the same for every DRL solver: 0.5 s plus
    10 % (the last evaluation, saving and reloading, the final rollout, returning)."""
    return RESERVE_FIXED_S + RESERVE_SHARE * budget_s


def train_limit_s(budget_s: float) -> float:
    """Seconds from the solve's start that training may run: the budget less `reserve_s`
    (at least 0.1 s, so a tiny budget still yields a trained-for-a-moment plan)."""
    return max(budget_s - reserve_s(budget_s), 0.1)


def budget_free(stats: dict[str, Any]) -> bool:
    """Whether a training run's weights owe nothing to its budget: it completed its
    `total_steps` and no deadline cut a rollout, an update or an evaluation (`deadline_cuts`
    0, no cut anytime plan). Such a checkpoint is what a cell of any larger budget would train
    too (the same seed and steps give the same weights), so it serves those cells; any other
    serves only the budget it was trained for."""
    cuts = stats.get("anytime_plans_cut") or []
    return (stats.get("complete") is True and stats.get("deadline_cuts") == 0
            and all(c is None for c in cuts))


def serves(stats: dict[str, Any], budget_s: float) -> bool:
    """Whether a checkpoint trained with these stats is the result of a cell of `budget_s`:
    trained for that very budget, or budget-free (`budget_free`) with a budget at most this."""
    from aoibench.drl.checkpoint import budget_tag

    trained = stats.get("budget_s")
    if not isinstance(trained, (int, float)) or isinstance(trained, bool):
        return False
    if budget_tag(trained) == budget_tag(budget_s):
        return True
    return budget_free(stats) and float(trained) <= budget_s


class DrlSolver(Solver):
    """Base of the solvers that train a network per instance and seed (see the module doc).

    Subclasses set `name`, `summary`, `cache_tag`, `checkpoint_format`, `checkpoint_kind` and
    implement `make_config`, `train_model` and `greedy_plan` (and may add `extra_meta`). The config
    they resolve has `identity()` (what a checkpoint must match), `device`, `threads` and
    `schedule`.
    """

    uses_seed: ClassVar[bool] = True
    family: ClassVar[str] = "drl"
    #: Prefix of this solver's cache files (e.g. "ppo-"; a hybrid keeps its checkpoints apart).
    cache_tag: ClassVar[str] = ""
    #: The checkpoint format tag ("aoibench-dqn/1"); a file of another format is refused.
    checkpoint_format: ClassVar[str] = ""
    #: The algorithm's name in checkpoint errors, with a trailing space ("DQN ").
    checkpoint_kind: ClassVar[str] = ""
    #: Modules the solve imports lazily (the learner's: "aoibench.drl.dqn"), imported by
    #: `warm_up` so that no cell pays for them.
    warm_modules: ClassVar[tuple[str, ...]] = ()

    def warm_up(self) -> None:
        """Torch at one thread (a pool started before the harness forks a cell hangs it), the
        learner's modules and what the solve itself imports (checkpoints, the anytime trace,
        the cell memory limit), one tiny Adam step (`aoibench.drl.training.warm_torch`), and
        this solver's code fingerprint once, so the caches of `aoibench.fingerprint` are warm.
        Nothing here sees an instance, and the device is not touched: a CUDA context made
        before a fork is unusable in the child."""
        import importlib

        import torch

        torch.set_num_threads(1)  # before any op: no OpenMP pool in the forking process
        from aoibench.drl.training import warm_torch

        for name in ("aoibench.problem.anytime", "aoibench.harness.options",
                     *self.warm_modules):
            importlib.import_module(name)
        warm_torch()
        solver_code(self)

    # -- the algorithm's hooks ---------------------------------------------------------------

    def make_config(self, inst: Instance) -> Any:
        """The resolved config of this solver's options (all but `checkpoint`) for `inst`."""
        raise NotImplementedError

    def train_model(self, inst: Instance, cfg: Any, *, seed: int, time_limit_s: float,
                    t0: float) -> Any:
        """Train until `time_limit_s` seconds after `t0` (or `total_steps`); return the
        algorithm's `aoibench.drl.training.TrainResult` with `stats["anytime"]` filled."""
        raise NotImplementedError

    def greedy_plan(self, inst: Instance, cfg: Any, state_dict: dict[str, Any]
                    ) -> tuple[np.ndarray, np.ndarray]:
        """(moves [T, U], schedule [T, U]) of the greedy rollout of these weights."""
        raise NotImplementedError

    def greedy_policy(self, inst: Instance, cfg: Any, state_dict: dict[str, Any]) -> Any:
        """The closed-loop greedy policy of these weights (state -> (moves, schedule)), which
        the solve rolls out against its deadline. Default: None, and the solve calls
        `greedy_plan` instead (a subclass of an older release)."""
        return None

    def memory_bytes(self, inst: Instance, cfg: Any) -> int | None:
        """Peak bytes of the algorithm's own arrays for this resolved config (replay, rollout,
        tables), from the sizes alone; None: no estimate."""
        return None

    def memory_mb(self, inst: Instance) -> float | None:
        """`BASE_MB` plus the algorithm's `memory_bytes`, in MB (None without an estimate or
        when the options do not resolve: `applicable` says why)."""
        from aoibench.problem import InputError

        try:
            need = self.memory_bytes(inst, self.make_config(inst))
        except InputError:
            return None
        return None if need is None else BASE_MB + need / MB

    def applicable(self, inst: Instance) -> str | None:
        """Options that do not resolve for `inst` (the message), or an estimated peak memory
        over the cell's limit (`memory_refusal` against `cell_memory_mb`); None otherwise."""
        from aoibench.problem import InputError
        from aoibench.solvers.base import memory_refusal

        try:
            self.make_config(inst)
        except InputError as exc:
            return str(exc)
        return memory_refusal(self, inst, cell_memory_mb())

    def extra_meta(self, cfg: Any) -> dict[str, Any]:
        """Algorithm-specific meta fields (head, observation, ...)."""
        return {}

    @classmethod
    def input_files(cls, options: dict[str, Any]) -> list[Path]:
        """A given `checkpoint` is an input: its bytes enter the cell key."""
        ck = options.get("checkpoint")
        return [Path(ck)] if ck else []

    # -- the shared solve ------------------------------------------------------------------

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        t0 = time.perf_counter()  # the cell's clock (warm_up ran before it, if at all)
        from aoibench.drl.checkpoint import load_model_checkpoint
        from aoibench.drl.training import check_device, warm_torch

        warm_torch()  # free after a warm-up; without one this solve pays it, before training

        cfg = self.make_config(inst)
        check_device(cfg.device)
        budget = float(time_limit_s) if time_limit_s else DEFAULT_BUDGET_S
        explicit = self.options.get("checkpoint")
        refused = None
        if explicit is not None:
            path, cached = str(explicit), True
            ck = load_model_checkpoint(path, fmt=self.checkpoint_format, inst=inst,
                                       identity=cfg.identity(), kind=self.checkpoint_kind)
        else:
            path, ck, cached, refused = self._cached_or_trained(inst, cfg, seed, budget, t0)
        # The rollout under the trainer's thread setting: as fast as its evaluations were (the
        # default thread count makes these tiny nets many times slower on a busy machine), and
        # the same arithmetic, so the plan scores what the last stored evaluation said.
        st = ck.get("stats", {})
        moves, sched, cut = self._final_plan(inst, cfg, ck["state_dict"], st,
                                             t0 + budget - finish_s(budget))
        meta: dict[str, Any] = {
            "checkpoint": str(path), "cached": cached, "schedule": cfg.schedule,
            "learned": "moves" if cfg.schedule == "rule" else "moves and schedule",
            **self.extra_meta(cfg),
            "train_env_steps": st.get("env_steps"), "train_updates": st.get("updates"),
            "train_wall_s": st.get("wall_s"), "train_complete": st.get("complete"),
            "train_stopped_by": st.get("stopped_by"), "train_budget_s": st.get("budget_s"),
            "train_limit_s": st.get("limit_s"),
            "env_steps_per_s": st.get("env_steps_per_s"),
            "updates_per_s": st.get("updates_per_s"),
        }
        if refused is not None:
            meta["cache_refused"] = f"a cached checkpoint was retrained: {refused}"
        status = "feasible"
        # Not one gradient step within the budget (a large instance's first PPO iteration is
        # predicted to end past it, or the DQN never reached learning_starts): the plan is a
        # placeholder, the untrained policy's, and says so.
        untrained = not st.get("updates") and st.get("stopped_by") == "time_limit"
        what = "the untrained policy" if untrained else "the policy"
        if cut is not None:
            status = "timeout"
            meta["rollout_cut_at"] = cut
            done = f"planned slots 1-{cut - 1}" if cut > 1 else "planned no slot"
            meta["message"] = (f"time limit: {what} {done} of {inst.horizon}; the UAVs hover "
                               f"from slot {cut} on, serving by the max-age rule")
        elif untrained:
            status = "timeout"
            meta["message"] = ("time limit: no training step fit in the budget; the plan is "
                               "the untrained policy's greedy rollout")
        return SolveResult(make_plan(inst, self.name, moves, sched), status=status,
                           meta=meta, anytime=self.anytime_points(inst, st))

    def _final_plan(self, inst: Instance, cfg: Any, state_dict: dict[str, Any],
                    stats: dict[str, Any], deadline: float
                    ) -> tuple[np.ndarray, np.ndarray, int | None]:
        """(moves, schedule, slot the rollout was cut at or None): the greedy rollout of the
        weights until `deadline`; when it is cut, the plan of the trace's last point instead
        if that one is whole or was cut later (it is these weights' plan: the trainer kept
        the weights of the evaluation it kept)."""
        from aoibench.drl.training import plan_until, torch_threads

        with torch_threads(cfg.threads):
            policy = self.greedy_policy(inst, cfg, state_dict)
            if policy is None:
                moves, sched = self.greedy_plan(inst, cfg, state_dict)
                return moves, sched, None
            moves, sched, cut = plan_until(inst, policy, deadline)
        plans, plan_of = stats.get("anytime_plans"), stats.get("anytime_plan")
        if cut is None or not plans or not plan_of:
            return moves, sched, cut
        i = plan_of[-1]
        cuts = stats.get("anytime_plans_cut") or [None] * len(plans)
        if cuts[i] is None or cuts[i] > cut:
            m, w = plans[i]
            return np.asarray(m, dtype=np.int64), np.asarray(w, dtype=np.int64), cuts[i]
        return moves, sched, cut

    def anytime_points(self, inst: Instance, stats: dict[str, Any]) -> tuple[Any, ...]:
        """The stored trace as plans: each evaluation's time, kept plan and the score training
        gave it (which the harness checks against the plan's re-simulation). A checkpoint
        without plans (an older release) gives bare scores, which the harness drops with a
        warning."""
        from aoibench.problem.anytime import AnytimeTrace

        trace = AnytimeTrace(inst, self.name)
        pairs = stats.get("anytime", ())
        plans, plan_of = stats.get("anytime_plans"), stats.get("anytime_plan")
        if plans is None or plan_of is None:
            for w, s in pairs:
                trace.record_score(float(s), wall_s=float(w))
        else:
            for (w, s), i in zip(pairs, plan_of, strict=True):
                trace.record_plan(plans[i][0], plans[i][1], float(s), wall_s=float(w))
        return trace.points()

    def cache_file(self, inst: Instance, cfg: Any, seed: int, code: str, budget_s: float
                   ) -> Path:
        """The cache path of this solver's checkpoint for (instance, config identity, code
        fingerprint, seed, budget)."""
        from aoibench.drl.checkpoint import cache_path, identity_hash

        return cache_path(self.cache_tag, inst, identity_hash(cfg.identity()), seed, code,
                          budget_s=budget_s)

    def _read_cached(self, path: Path, inst: Instance, cfg: Any, code: str
                     ) -> tuple[dict[str, Any] | None, str | None]:
        """(checkpoint dict, None) of a cache file that reads as this solver's for this
        instance, config and code, else (None, why): a cached file is never trusted past
        that, whatever it holds (garbage bytes, a truncated write, another format)."""
        from aoibench.drl.checkpoint import load_model_checkpoint
        from aoibench.problem import InputError

        try:
            ck = load_model_checkpoint(path, fmt=self.checkpoint_format, inst=inst,
                                       identity=cfg.identity(), kind=self.checkpoint_kind,
                                       code=code)
        except InputError as exc:
            return None, exc.detail
        if not isinstance(ck.get("state_dict"), dict) or not isinstance(ck.get("stats"), dict):
            return None, "not a checkpoint of weights and stats"
        return ck, None

    def _cached_or_trained(self, inst: Instance, cfg: Any, seed: int, budget: float,
                           t0: float) -> tuple[Path, dict[str, Any], bool, str | None]:
        """(path, checkpoint dict, cached, why a cached file was refused or None): the cached
        checkpoint that serves this budget (`serves`: this budget's own file, else the
        budget-free one of the largest smaller budget), else a fresh one, written under this
        budget's name."""
        from aoibench.drl.checkpoint import (
            cached_budgets,
            identity_hash,
            load_model_checkpoint,
            save_model_checkpoint,
        )

        fmt, kind, identity = self.checkpoint_format, self.checkpoint_kind, cfg.identity()
        code = solver_code(self)  # a checkpoint of other code is never found, and refused
        path = self.cache_file(inst, cfg, seed, code, budget)
        refused = None
        if path.exists():
            ck, refused = self._read_cached(path, inst, cfg, code)
            if ck is not None and serves(ck["stats"], budget):
                return path, ck, True, None
        others = cached_budgets(self.cache_tag, inst, identity_hash(identity), seed, code)
        for trained, other in reversed(others):
            if trained < budget and other != path:
                ck, _ = self._read_cached(other, inst, cfg, code)
                if ck is not None and serves(ck["stats"], budget):
                    return other, ck, True, refused
        limit = train_limit_s(budget)
        res = self.train_model(inst, cfg, seed=seed, time_limit_s=limit, t0=t0)
        res.stats["budget_s"], res.stats["limit_s"] = budget, round(limit, 4)
        save_model_checkpoint(path, inst, fmt=fmt, state_dict=res.state_dict,
                              identity=identity, seed=seed, stats=res.stats, code=code)
        # Read back what was written, so a fresh solve and a cache hit return the same thing.
        return path, load_model_checkpoint(path, fmt=fmt, inst=inst, identity=identity,
                                           kind=kind, code=code), False, refused
