"""byo-ppo: a MaskablePPO policy trained offline (`train.py`), run as an aoibench solver.

    aoibench check byo-ppo INSTANCE.yaml --solver-file byo_policy.py \
        --option byo-ppo.checkpoint=policy.zip
    aoibench run TEST/*.yaml --solvers greedy-max-age,tour --solver-file byo_policy.py \
        --option byo-ppo.checkpoint=policy.zip

The checkpoint is an `input_files()` input: its bytes enter the cell key, so a retrained
policy reruns its cells. Its sidecar `policy.json` (beside it) holds how it was trained, which
the solver reports through the offline-training meta keys.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from aoibench.problem import Instance, make_plan
from aoibench.solvers import Solver, SolveResult

SHAPE = {"n_uav": 1, "n_devices": 4, "directions": 5}  # what the policy was trained for
_MODELS: dict[str, Any] = {}  # loaded once per worker process (warm_up or first solve)


class ByoPolicy(Solver):
    name: ClassVar[str] = "byo-ppo"
    summary: ClassVar[str] = "a MaskablePPO policy trained offline over byo-small's train split"
    family: ClassVar[str] = "drl"  # pure RL: the report's DRL against classical counts it
    deterministic: ClassVar[bool] = True  # greedy decoding of a fixed checkpoint
    uses_seed: ClassVar[bool] = False
    option_types: ClassVar[dict[str, Any]] = {"checkpoint": str}

    def __init__(self, checkpoint: str = "policy.zip") -> None:
        super().__init__(checkpoint=checkpoint)

    @classmethod
    def input_files(cls, options: dict[str, Any]) -> list[Path]:
        return [Path(options.get("checkpoint") or "policy.zip")]

    def applicable(self, inst: Instance) -> str | None:
        got = {"n_uav": inst.n_uav, "n_devices": inst.n_devices, "directions": inst.directions}
        if got != SHAPE:
            return f"trained for {SHAPE}, this instance has {got}"
        return None

    def warm_up(self) -> None:
        import torch

        torch.set_num_threads(1)  # no thread pool before the harness forks the cells
        self._model()  # importing sb3 and loading the checkpoint: charged to no cell

    def _model(self) -> Any:
        path = str(Path(self.options["checkpoint"]).resolve())
        if path not in _MODELS:
            from sb3_contrib import MaskablePPO

            _MODELS[path] = MaskablePPO.load(path, device="cpu")
        return _MODELS[path]

    def solve(self, inst: Instance, *, seed: int = 0, time_limit_s: float | None = None
              ) -> SolveResult:
        from aoibench.drl.env import UAVAoIEnv, split_actions

        model = self._model()
        env = UAVAoIEnv(inst)
        obs, _ = env.reset(seed=seed)
        moves, sched = [], []
        for _ in range(inst.horizon):  # an episode is exactly T steps
            action, _ = model.predict(obs, action_masks=env.action_masks(), deterministic=True)
            m, s = split_actions(inst, np.asarray(action)[None])
            moves.append(m[0])
            sched.append(s[0])
            obs, _, done, _, _ = env.step(action)
        plan = make_plan(inst, self.name, np.array(moves), np.array(sched))
        sidecar = Path(self.options["checkpoint"]).with_suffix(".json")
        meta = json.loads(sidecar.read_text()) if sidecar.is_file() else {}
        return SolveResult(plan, status="feasible", meta=meta)
