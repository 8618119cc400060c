"""The DQN as a solver: the greedy rollout of a cached or freshly trained Q network."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from aoibench.problem import InputError, Instance
from aoibench.solvers.base import check_option_types
from aoibench.solvers.drl_base import DrlSolver


class Dqn(DrlSolver):
    """Deep Q-network (`aoibench.drl.dqn`). Options: any `DqnConfig` field, `preset=paper` for
    Table II as printed (`fast`: its factored head), `checkpoint=PATH` for a model trained by
    `aoibench train`. By default the network learns the UAV moves and each UAV serves the covered
    device of largest weighted age (`schedule=rule`; `schedule=learned` learns it too).

    Budget-true and cached as every DRL solver (`aoibench.solvers.drl_base`): without
    `checkpoint` it trains until the time limit (default 60 s) less 0.5 s + 10 %, or until
    `total_steps` when that is set, and caches the result ($AOIBENCH_CACHE, default
    ~/.cache/aoibench/dqn) under this instance hash, config, code fingerprint, seed and budget
    (a complete run also serves larger budgets). torch and the DQN are loaded by `warm_up`,
    before any clock. Every evaluation during training is an anytime point: the kept greedy
    plan (seconds since solve() started, its re-simulated weighted_aoi), re-simulated again by
    the harness; a cache hit returns the stored trace (`cached: true`). A given checkpoint of
    another instance or config is refused with an `InputError`; a cached file that does not
    read as this solver's is trained again.
    """

    name: ClassVar[str] = "dqn"
    family: ClassVar[str] = "drl"
    summary: ClassVar[str] = ("DQN: learned moves, rule schedule, shared per-UAV network "
                              "(preset=paper: Table II); budget-true, cached")
    cache_tag: ClassVar[str] = ""
    checkpoint_format: ClassVar[str] = "aoibench-dqn/1"
    checkpoint_kind: ClassVar[str] = "DQN "
    warm_modules: ClassVar[tuple[str, ...]] = ("aoibench.drl.dqn",)

    def demonstration(self, inst: Instance, cfg: Any) -> np.ndarray | None:
        """Learned components per slot [T, K] to seed the replay with; None for the pure DQN."""
        return None

    @classmethod
    def check_options(cls, options: dict[str, Any]) -> None:
        """Unknown option, wrong type, unknown preset or choice -> InputError `--option dqn.KEY`
        (raised when the harness builds the solver, before any training)."""
        from aoibench.drl.dqn import OPTION_TYPES, DqnConfig

        check_option_types(cls.name, options, {**OPTION_TYPES, "checkpoint": str})
        opts = {k: v for k, v in options.items() if k != "checkpoint"}
        try:
            DqnConfig.from_options(opts)
        except InputError as exc:
            key = exc.field or "preset"
            raise InputError(exc.detail, field=f"--option {cls.name}.{key}") from None
        except (TypeError, ValueError) as exc:
            raise InputError(str(exc), field=f"--option {cls.name}") from None

    def make_config(self, inst: Instance) -> Any:
        from aoibench.drl.dqn import DqnConfig

        opts = {k: v for k, v in self.options.items() if k != "checkpoint"}
        return DqnConfig.from_options(opts).resolve(inst)

    def train_model(self, inst: Instance, cfg: Any, *, seed: int, time_limit_s: float,
                    t0: float) -> Any:
        from aoibench.drl.dqn import train

        return train(inst, cfg, seed=seed, time_limit_s=time_limit_s, t0=t0,
                     demo=self.demonstration(inst, cfg))

    def greedy_plan(self, inst: Instance, cfg: Any, state_dict: dict[str, Any]
                    ) -> tuple[np.ndarray, np.ndarray]:
        from aoibench.drl.dqn import greedy_policy, load_net
        from aoibench.drl.training import plan_of

        return plan_of(inst, greedy_policy(inst, load_net(inst, cfg, state_dict), cfg))

    def greedy_policy(self, inst: Instance, cfg: Any, state_dict: dict[str, Any]) -> Any:
        from aoibench.drl.dqn import greedy_policy, load_net

        return greedy_policy(inst, load_net(inst, cfg, state_dict), cfg)

    def memory_bytes(self, inst: Instance, cfg: Any) -> int | None:
        from aoibench.drl.memory import dqn_bytes

        return dqn_bytes(inst, cfg)

    def extra_meta(self, cfg: Any) -> dict[str, Any]:
        return {"head": cfg.head, "obs": cfg.obs}
