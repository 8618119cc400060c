"""The DQN as a solver: the greedy rollout of a cached or freshly trained Q network."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, ClassVar

from aoibench.problem import InputError, Instance, make_plan
from aoibench.solvers.base import Solver, SolveResult, check_option_types

DEFAULT_BUDGET_S = 60.0  # training budget when the harness gives no time limit


def anytime_points(stats: dict[str, Any]) -> tuple[Any, ...]:
    """The anytime points of a training run's stats: each evaluation's time and kept plan (and
    the score training gave it, which the harness checks against the plan's re-simulation)."""
    from aoibench.problem.anytime import AnytimePoint

    plans, plan_of = stats.get("anytime_plans"), stats.get("anytime_plan")
    trace = stats.get("anytime", ())
    if plans is None or plan_of is None:  # a checkpoint of an older release: bare scores
        return tuple((float(w), float(s)) for w, s in trace)
    return tuple(AnytimePoint.of(w, plans[i][0], plans[i][1], s)
                 for (w, s), i in zip(trace, plan_of, strict=True))


def reserve_s(budget_s: float) -> float:
    """Seconds of a budget kept back for the last evaluation, saving, loading and the rollout."""
    return 0.5 + 0.05 * budget_s


class Dqn(Solver):
    """Deep Q-network (`aoibench.drl.dqn`). Options: any `DqnConfig` field, `preset=paper` for
    Table II as printed (`fast`: its factored head), `checkpoint=PATH` for a model trained by
    `aoibench train`. By default the network learns the UAV moves and each UAV serves the covered
    device of largest weighted age (`schedule=rule`; `schedule=learned` learns it too).

    Budget-true: without `checkpoint` it trains until the time limit (default 60 s) less the
    torch import and `reserve_s`, or until `total_steps` when that is set, and caches the result
    ($AOIBENCH_CACHE, default ~/.cache/aoibench/dqn) under this instance hash, config and seed.
    A cached checkpoint is reused when it was complete (its `total_steps` trained) or trained for
    at least this budget; its stored learning curve is then returned as the anytime trace (meta
    `cached: true`, wall times of the run that trained it). Every evaluation of the greedy plan
    during training is an anytime point `[s since solve() started, re-simulated weighted_aoi]`.
    A checkpoint of another instance or config is refused with an `InputError`.
    """

    name: ClassVar[str] = "dqn"
    summary: ClassVar[str] = ("DQN: learned moves, rule schedule, shared per-UAV network "
                              "(preset=paper: Table II); budget-true, cached")
    uses_seed: ClassVar[bool] = True
    family: ClassVar[str] = "drl"
    #: Prefix of this solver's cache files (a hybrid keeps its checkpoints apart).
    cache_tag: ClassVar[str] = ""

    @classmethod
    def input_files(cls, options: dict[str, Any]) -> list[Path]:
        """A given `checkpoint` is an input: its bytes enter the cell key."""
        ck = options.get("checkpoint")
        return [Path(ck)] if ck else []

    def demonstration(self, inst: Instance, cfg: Any) -> Any:
        """Learned components per slot [T, K] to seed the replay with; None for the pure DQN."""
        return None

    @classmethod
    def check_options(cls, options: dict[str, Any]) -> None:
        """Unknown option, wrong type, unknown preset or choice -> InputError `--option dqn.KEY`
        (raised when the harness builds the solver, before any training)."""
        from aoibench.drl.dqn import DqnConfig, option_types

        check_option_types(cls.name, options, {**option_types(), "checkpoint": str})
        opts = {k: v for k, v in options.items() if k != "checkpoint"}
        try:
            DqnConfig.from_options(opts)
        except InputError as exc:
            key = exc.field or "preset"
            raise InputError(exc.detail, field=f"--option {cls.name}.{key}") from None
        except (TypeError, ValueError) as exc:
            raise InputError(str(exc), field=f"--option {cls.name}") from None

    def applicable(self, inst: Instance) -> str | None:
        from aoibench.drl.dqn import DqnConfig

        opts = {k: v for k, v in self.options.items() if k != "checkpoint"}
        try:
            DqnConfig.from_options(opts).resolve(inst)
        except InputError as exc:
            return str(exc)
        return None

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        t0 = time.perf_counter()
        import torch  # noqa: F401 - imported first so that its import time counts below

        from aoibench.drl.checkpoint import load_checkpoint
        from aoibench.drl.dqn import DqnConfig, greedy_plan, load_net

        opts: dict[str, Any] = dict(self.options)
        explicit = opts.pop("checkpoint", None)
        cfg = DqnConfig.from_options(opts).resolve(inst)
        budget = float(time_limit_s) if time_limit_s else DEFAULT_BUDGET_S
        if explicit is not None:
            path, cached = explicit, True
            ck = load_checkpoint(path, inst, cfg)
        else:
            path, ck, cached = self._cached_or_trained(inst, cfg, seed, budget, t0)
        net = load_net(inst, ck.config, ck.state_dict)
        moves, sched = greedy_plan(inst, net, ck.config)
        meta = {
            "checkpoint": str(path),
            "cached": cached,
            "head": ck.config.head,
            "obs": ck.config.obs,
            "schedule": ck.config.schedule,
            "learned": "moves" if ck.config.schedule == "rule" else "moves and schedule",
            "train_env_steps": ck.stats.get("env_steps"),
            "train_updates": ck.stats.get("updates"),
            "train_wall_s": ck.stats.get("wall_s"),
            "train_complete": ck.stats.get("complete"),
            "train_stopped_by": ck.stats.get("stopped_by"),
            "train_budget_s": ck.stats.get("budget_s"),
        }
        anytime = anytime_points(ck.stats)
        return SolveResult(make_plan(inst, self.name, moves, sched), status="feasible",
                           meta=meta, anytime=anytime)

    def _cached_or_trained(self, inst: Instance, cfg: Any, seed: int, budget: float,
                           t0: float) -> tuple[Any, Any, bool]:
        """(path, checkpoint, cached): a reusable cached checkpoint, else a freshly trained one."""
        from aoibench.drl.checkpoint import (
            cache_path,
            config_hash,
            load_checkpoint,
            save_checkpoint,
            solver_code,
        )
        from aoibench.drl.dqn import train

        code = solver_code(self)
        path = cache_path(self.cache_tag, inst, config_hash(cfg), seed, code)
        ck = load_checkpoint(path, inst, cfg, code) if path.exists() else None
        if ck is not None and (ck.stats.get("complete", False)
                               or budget <= float(ck.stats.get("budget_s", 0.0)) + 1e-9):
            return path, ck, True
        # Train until the budget less the reserve, counted from solve()'s start (torch import
        # included), so the anytime points are seconds since the solve started.
        res = train(inst, cfg, seed=seed, time_limit_s=max(budget - reserve_s(budget), 0.1),
                    t0=t0, demo=self.demonstration(inst, cfg))
        res.stats["budget_s"] = budget
        save_checkpoint(path, inst, res, code)
        return path, load_checkpoint(path, inst, cfg, code), False
