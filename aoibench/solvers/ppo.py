"""PPO as a solver: the greedy rollout of a cached or freshly trained policy."""

from __future__ import annotations

from typing import Any, ClassVar

from aoibench.problem import Instance, make_plan
from aoibench.solvers.base import Solver, SolveResult

DEFAULT_BUDGET_S = 60.0  # training budget when the harness gives no time limit
FORMAT = "aoibench-ppo/1"


class Ppo(Solver):
    """Proximal policy optimisation (`aoibench.drl.ppo`, CleanRL style) with masked factored
    categoricals; options: any `PpoConfig` field. By default the network learns the moves and
    each UAV serves its covered device of largest theta*A (`schedule="learned"`: the network
    schedules too), with the geometry features, the field head and exploring starts of
    `aoibench.drl.ppo` (reports/ppo: as good as or better than the best classical planner on
    three 1-UAV instances in 300 s).

    Budget-true: it trains until the time limit (default 60 s) less the torch import, 15% and
    1 s, or to `total_steps` when that is set. The checkpoint is cached in
    `aoibench.drl.checkpoint.cache_dir()` keyed on instance hash, config and seed; a complete one
    (all `total_steps` trained) is always reused, one cut short by a time limit is reused unless
    this call has a larger budget; one of another instance or config is refused (`InputError`).
    The plan is the argmax rollout; `anytime` holds the score of the best greedy plan so far at
    each evaluation (seconds since the solve started; a cache hit has one point).
    """

    name: ClassVar[str] = "ppo"
    summary: ClassVar[str] = "PPO (masked factored policy) on the batched env; greedy rollout"
    uses_seed: ClassVar[bool] = True
    family: ClassVar[str] = "drl"

    @classmethod
    def check_options(cls, options: dict[str, Any]) -> None:
        from aoibench.drl.ppo import OPTION_TYPES
        from aoibench.problem import InputError
        from aoibench.solvers.base import check_option_types

        check_option_types(cls.name, options, OPTION_TYPES)
        hidden = options.get("hidden")
        if hidden is not None and not all(isinstance(h, int) and not isinstance(h, bool)
                                          for h in hidden):
            raise InputError(f"expected a list of ints, got {hidden!r}",
                             field=f"--option {cls.name}.hidden")
        from aoibench.drl.ppo import PpoConfig

        try:
            PpoConfig.from_options(options).check()
        except InputError as exc:
            raise InputError(exc.detail,
                             field=f"--option {cls.name}.{exc.field}") from None

    def applicable(self, inst: Instance) -> str | None:
        from aoibench.drl.ppo import PpoConfig
        from aoibench.problem import InputError

        try:
            PpoConfig.from_options(self.options).resolve(inst)
        except InputError as exc:
            return str(exc)
        return None

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        from aoibench.problem.anytime import AnytimeTrace

        trace = AnytimeTrace(inst, self.name)
        import torch

        # Imported first so that their import time counts below: torch, and what the first
        # Adam constructor pulls in (torch._dynamo, seconds on a loaded machine).
        torch.optim.Adam([torch.zeros(1, requires_grad=True)])

        from aoibench.drl.checkpoint import (
            cache_path,
            identity_hash,
            load_model_checkpoint,
            save_model_checkpoint,
            solver_code,
        )
        from aoibench.drl.ppo import PpoConfig, greedy_plan, load_agent, train

        cfg = PpoConfig.from_options(self.options).resolve(inst)
        budget = float(time_limit_s) if time_limit_s else DEFAULT_BUDGET_S
        code = solver_code(self)
        path = cache_path("ppo-", inst, identity_hash(cfg.identity()), seed, code)
        ck = (load_model_checkpoint(path, fmt=FORMAT, inst=inst, identity=cfg.identity(),
                                    code=code)
              if path.exists() else None)
        if ck is not None and not ck["stats"].get("complete", False) \
                and budget > float(ck["stats"].get("budget_s", 0.0)) + 1e-9:
            ck = None  # cut short last time and given more time now: train again
        cached = ck is not None
        if ck is None:
            # Keep ~15% of the budget for saving, the greedy rollout and the harness; the time
            # spent importing torch so far counts against the budget too.
            left = max(0.85 * budget - 1.0 - trace.elapsed(), 0.1)
            offset = trace.elapsed()
            res = train(inst, cfg, seed=seed, time_limit_s=left,
                        on_eval=lambda row: trace.record_plan(
                            row["best_moves"], row["best_schedule"], row["best_weighted_aoi"],
                            offset + row["wall_s"]))
            res.stats["budget_s"] = budget
            save_model_checkpoint(path, inst, fmt=FORMAT, state_dict=res.state_dict,
                                  identity=cfg.identity(), seed=seed, stats=res.stats,
                                  code=code)
            ck = load_model_checkpoint(path, fmt=FORMAT, inst=inst, identity=cfg.identity(),
                                       code=code)
        moves, sched = greedy_plan(inst, load_agent(inst, cfg, ck["state_dict"]), cfg)
        trace.record_plan(moves, sched)
        st = ck["stats"]
        meta = {
            "checkpoint": str(path), "cached": cached, "schedule": cfg.schedule,
            "learned": "moves" if cfg.schedule == "rule" else "moves and schedule",
            "train_env_steps": st.get("env_steps"), "train_updates": st.get("updates"),
            "train_wall_s": st.get("wall_s"), "train_complete": st.get("complete"),
            "env_steps_per_s": st.get("env_steps_per_s"), "updates_per_s": st.get("updates_per_s"),
        }
        return SolveResult(make_plan(inst, self.name, moves, sched), status="feasible",
                           meta=meta, anytime=trace.points())
