"""The paper's DQN as a solver: the greedy rollout of a cached or freshly trained Q network."""

from __future__ import annotations

import re
import time
from typing import Any, ClassVar

from aoibench.problem import Instance, make_plan
from aoibench.solvers.base import Solver, SolveResult

DEFAULT_BUDGET_S = 60.0  # training budget when the harness gives no time limit


class Dqn(Solver):
    """Deep Q-network of Eldeeb et al. (Table II defaults; options: any `DqnConfig` field,
    `preset="fast"` for the factored head that benchmarks/dqn.py found to learn fastest, and
    `checkpoint=PATH` to use a model trained by `aoibench train`).

    Without `checkpoint`, it looks in the cache ($AOIBENCH_CACHE, default ~/.cache/aoibench/dqn)
    for a checkpoint of this instance hash, config and seed; a complete one (all `total_steps`
    trained) is always reused, one cut short by a time limit is reused unless this call has a
    larger budget. Otherwise it trains for `total_steps` transitions or until the time limit
    (default 60 s) less the torch import, 15% and 1 s, and caches the result. The plan is the
    greedy rollout; a checkpoint of another instance or config is refused with an `InputError`.
    """

    name: ClassVar[str] = "dqn"
    summary: ClassVar[str] = "the paper's DQN (Table II); greedy rollout of a cached/trained model"
    uses_seed: ClassVar[bool] = True

    def applicable(self, inst: Instance) -> str | None:
        from aoibench.drl.dqn import DqnConfig
        from aoibench.problem import InputError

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

        from aoibench.drl.checkpoint import (
            cache_dir,
            config_hash,
            load_checkpoint,
            save_checkpoint,
        )
        from aoibench.drl.dqn import DqnConfig, greedy_plan, load_net, train

        opts: dict[str, Any] = dict(self.options)
        explicit = opts.pop("checkpoint", None)
        cfg = DqnConfig.from_options(opts).resolve(inst)
        budget = float(time_limit_s) if time_limit_s else DEFAULT_BUDGET_S
        cached = True
        if explicit is not None:
            path = explicit
            ck = load_checkpoint(path, inst, cfg)
        else:
            stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", inst.name)
            path = cache_dir() / f"{stem}-{inst.hash}-{config_hash(cfg)}-s{seed}.pt"
            ck = load_checkpoint(path, inst, cfg) if path.exists() else None
            if ck is not None and not ck.stats.get("complete", False) \
                    and budget > float(ck.stats.get("budget_s", 0.0)) + 1e-9:
                ck = None  # cut short last time and given more time now: train again
            if ck is None:
                cached = False
                # Keep ~15% of the budget for saving, the greedy rollout and the harness; the time
                # spent importing torch so far counts against the budget too.
                left = 0.85 * budget - 1.0 - (time.perf_counter() - t0)
                res = train(inst, cfg, seed=seed, time_limit_s=max(left, 0.1))
                res.stats["budget_s"] = budget
                save_checkpoint(path, inst, res)
                ck = load_checkpoint(path, inst, cfg)
        net = load_net(inst, ck.config, ck.state_dict)
        moves, sched = greedy_plan(inst, net, ck.config)
        meta = {
            "checkpoint": str(path),
            "cached": cached,
            "head": ck.config.head,
            "train_env_steps": ck.stats.get("env_steps"),
            "train_updates": ck.stats.get("updates"),
            "train_wall_s": ck.stats.get("wall_s"),
            "train_complete": ck.stats.get("complete"),
        }
        return SolveResult(make_plan(inst, self.name, moves, sched), status="feasible", meta=meta)
