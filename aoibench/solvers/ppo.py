"""PPO as a solver: the greedy rollout of a cached or freshly trained policy."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from aoibench.problem import InputError, Instance
from aoibench.solvers.base import check_option_types
from aoibench.solvers.drl_base import DrlSolver

FORMAT = "aoibench-ppo/1"


class Ppo(DrlSolver):
    """Proximal policy optimisation (`aoibench.drl.ppo`, CleanRL style) with masked factored
    categoricals; options: any `PpoConfig` field. By default the network learns the moves and
    each UAV serves its covered device of largest theta*A (`schedule="learned"`: the network
    schedules too), with the geometry features, the field head and exploring starts of
    `aoibench.drl.ppo` (reports/ppo: as good as or better than the best classical planner on
    three 1-UAV instances in 300 s).

    Budget-true and cached as every DRL solver (`aoibench.solvers.drl_base`): it trains until
    the time limit (default 60 s) less 0.5 s + 10 %, never starting an iteration that would
    end past it, or to `total_steps` when that is set (torch and the PPO are loaded by
    `warm_up`, before any clock). The checkpoint is cached in
    `aoibench.drl.checkpoint.cache_dir()` keyed on instance hash, config, code fingerprint, seed
    and budget; one serves the cells of its own budget, and a complete one that no deadline
    cut (all `total_steps` trained) also those of any larger budget; one of another instance,
    config or code is retrained. The plan is the argmax rollout;
    `anytime` holds the best greedy plan so far at each evaluation, with its score (seconds
    since the solve started; a cache hit returns the stored trace).
    """

    name: ClassVar[str] = "ppo"
    family: ClassVar[str] = "drl"
    summary: ClassVar[str] = "PPO (masked factored policy) on the batched env; greedy rollout"
    cache_tag: ClassVar[str] = "ppo-"
    checkpoint_format: ClassVar[str] = FORMAT
    checkpoint_kind: ClassVar[str] = "PPO "
    warm_modules: ClassVar[tuple[str, ...]] = ("aoibench.drl.ppo",)

    @classmethod
    def check_options(cls, options: dict[str, Any]) -> None:
        from aoibench.drl.ppo import OPTION_TYPES, PpoConfig

        check_option_types(cls.name, options, OPTION_TYPES)
        hidden = options.get("hidden")
        if hidden is not None and not all(isinstance(h, int) and not isinstance(h, bool)
                                          for h in hidden):
            raise InputError(f"expected a list of ints, got {hidden!r}",
                             field=f"--option {cls.name}.hidden")
        try:
            PpoConfig.from_options(options).check()
        except InputError as exc:
            raise InputError(exc.detail,
                             field=f"--option {cls.name}.{exc.field}") from None

    def make_config(self, inst: Instance) -> Any:
        from aoibench.drl.ppo import PpoConfig

        return PpoConfig.from_options(self.options).resolve(inst)

    def train_model(self, inst: Instance, cfg: Any, *, seed: int, time_limit_s: float,
                    t0: float) -> Any:
        from aoibench.drl.ppo import train

        return train(inst, cfg, seed=seed, time_limit_s=time_limit_s, t0=t0)

    def greedy_plan(self, inst: Instance, cfg: Any, state_dict: dict[str, Any]
                    ) -> tuple[np.ndarray, np.ndarray]:
        from aoibench.drl.ppo import greedy_policy, load_agent
        from aoibench.drl.training import plan_of

        return plan_of(inst, greedy_policy(inst, load_agent(inst, cfg, state_dict), cfg))

    def greedy_policy(self, inst: Instance, cfg: Any, state_dict: dict[str, Any]) -> Any:
        from aoibench.drl.ppo import greedy_policy, load_agent

        return greedy_policy(inst, load_agent(inst, cfg, state_dict), cfg)

    def memory_bytes(self, inst: Instance, cfg: Any) -> int | None:
        from aoibench.drl.memory import ppo_bytes

        return ppo_bytes(inst, cfg)

    def extra_meta(self, cfg: Any) -> dict[str, Any]:
        return {"head": cfg.head, "features": cfg.features}
