"""Train a MaskablePPO policy over the train split of `small.yaml` for a few seconds and save
it as `policy.zip`, with `policy.json` saying how it was trained (read by `byo_policy.py`, which
reports it through the offline-training meta keys).

    python examples/bring-your-own-policy/train.py --seconds 10 --out /tmp/byo
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from aoibench.drl.env import UAVAoIEnv
from aoibench.problem.distribution import load_distribution

HERE = Path(__file__).resolve().parent


class TrainSplit(gym.Env):
    """The aoibench env over a distribution's train split: each episode a new instance
    (train index 0, 1, 2, ...), all of one shape, so one fixed-size policy fits them all."""

    def __init__(self, dist_path: Path) -> None:
        self.dist = load_distribution(dist_path)
        self.index = 0
        self.env = UAVAoIEnv(self.dist.instance("train", 0))
        self.observation_space = self.env.observation_space
        self.action_space = self.env.action_space

    def reset(self, *, seed=None, options=None):
        self.env = UAVAoIEnv(self.dist.instance("train", self.index))
        self.index += 1
        return self.env.reset(seed=seed)

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        return obs, r / 100.0, term, trunc, info  # the reward is about -sum θA per slot

    def action_masks(self) -> np.ndarray:
        return self.env.action_masks()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=HERE)
    args = ap.parse_args()
    import torch
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)

    class Clock(BaseCallback):  # stop at the wall-clock budget
        def _on_step(self) -> bool:
            return time.perf_counter() < stop

    env = TrainSplit(HERE / "small.yaml")
    model = MaskablePPO("MlpPolicy", env, seed=0, n_steps=240, batch_size=60, verbose=0)
    t0 = time.perf_counter()
    stop = t0 + args.seconds
    model.learn(total_timesteps=10_000_000, callback=Clock())
    wall = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    model.save(args.out / "policy.zip")
    info = {"offline_train_wall_s": round(wall, 1), "offline_env_steps": int(model.num_timesteps),
            "offline_distribution": f"{env.dist.name} train split, {env.index} instances",
            "offline_hardware": f"{os.cpu_count()} CPU cores, {platform.machine()}"}
    (args.out / "policy.json").write_text(json.dumps(info) + "\n")
    print(json.dumps(info))


if __name__ == "__main__":
    main()
