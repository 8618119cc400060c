"""Speed and quality of the DQN on the paper's Fig. 3 instances (9 directions, 5 devices).

For 1 UAV (and 2 with `--uavs 1 2`) it
1. measures environment stepping (single env and the batched `VecUAVEnv`, random actions),
2. trains the DQN for a wall-time budget (5 min for 1 UAV, 15 min for 2 by default) and reports
   env steps/s, gradient steps/s, the greedy plan's weighted_aoi (re-simulated with
   `aoibench.problem.evaluate`) and when it first came within 5% of the best classical planner,
3. scores the classical planners (greedy-max-age, max-weight, whittle, tour) and the random walks
   (mean over 10 seeds),
4. trains Stable-Baselines3's DQN (optional; same env through `JointDiscreteAction`, the paper's
   hyper-parameters) for the same wall time and scores its greedy plan the same way,
and writes reports/dqn/summary.json, summary.md, a learning-curve CSV and PNG per UAV count.

    .venv/bin/python benchmarks/dqn.py             # full 1-UAV run (~10 min: DQN + SB3)
    .venv/bin/python benchmarks/dqn.py --uavs 2    # full 2-UAV run (~30 min)
    .venv/bin/python benchmarks/dqn.py --quick     # smoke run (~1 min)
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from aoibench.drl.dqn import DqnConfig, train, write_curve
from aoibench.drl.env import UAVAoIEnv, VecUAVEnv
from aoibench.problem import Instance, evaluate, load_instance, make_plan
from aoibench.solvers.registry import make_solver, solver_names

ROOT = Path(__file__).resolve().parents[1]
CLASSICAL = ("greedy-max-age", "max-weight", "whittle", "tour")
RANDOM = ("random-walk", "random-walk-uniform")
BUDGET_S = {1: 300.0, 2: 900.0}


def paper_instance(uavs: int, tmp: Path) -> Instance:
    """instances/paper/fig3-9dir-u{U}-d5.yaml, or the same settings in a temporary file."""
    f = ROOT / "instances" / "paper" / f"fig3-9dir-u{uavs}-d5.yaml"
    if not f.exists():
        f = tmp / f"paper-fig3-9dir-u{uavs}-d5.yaml"
        f.write_text(f"name: paper-fig3-9dir-u{uavs}-d5\nhorizon: 60\ndirections: 9\n"
                     f"uav: {{count: {uavs}}}\ndevices: {{count: 5, seed: 0}}\n")
    return load_instance(f)


def env_speed(inst: Instance, seconds: float) -> dict[str, float]:
    """Transitions per second of the single env and of the vector env (random actions)."""
    out: dict[str, float] = {}
    rng = np.random.default_rng(0)
    env = UAVAoIEnv(inst)
    env.reset(seed=0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, done, _, _ = env.step(rng.integers(0, env.action_space.nvec))
        n += 1
        if done:
            env.reset()
    out["single_env_steps_per_s"] = n / (time.perf_counter() - t0)
    for b in (16, 256):
        venv = VecUAVEnv(inst, b)
        venv.reset(seed=0)
        acts = rng.integers(0, venv.layout.nvec, size=(64, b, len(venv.layout.nvec)))
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            venv.step(acts[n % 64])
            n += 1
        out[f"vec{b}_env_steps_per_s"] = n * b / (time.perf_counter() - t0)
    return out


def planners(inst: Instance) -> dict[str, float]:
    """weighted_aoi of every available classical planner and the random walks (10 seeds)."""
    avail = set(solver_names())
    out: dict[str, float] = {}
    for name in CLASSICAL:
        if name in avail:
            res = make_solver(name).solve(inst, seed=0, time_limit_s=60)
            out[name] = evaluate(inst, res.plan).weighted_aoi
    for name in RANDOM:
        vals = [evaluate(inst, make_solver(name).solve(inst, seed=s).plan).weighted_aoi
                for s in range(10)]
        out[name] = statistics.mean(vals)
    return out


def sb3_dqn(inst: Instance, seconds: float, seed: int = 0) -> dict[str, Any]:
    """Stable-Baselines3's DQN with the paper's settings for `seconds` of wall time."""
    try:
        import torch
        from stable_baselines3 import DQN
        from stable_baselines3.common.callbacks import BaseCallback
    except ImportError:
        return {"available": False}
    import gymnasium as gym

    from aoibench.drl.env import JointDiscreteAction

    torch.set_num_threads(1)
    # The same reward scale as our DQN's TD loss (1 / (10 sum theta)): SB3 learns on the raw
    # paper reward otherwise, whose Q values of ~-1000 its Huber loss fits very slowly.
    scale = DqnConfig().resolve(inst).reward_scale or 1.0
    joint = JointDiscreteAction(UAVAoIEnv(inst))
    env = gym.wrappers.TransformReward(joint, lambda r: r * scale)

    class Stop(BaseCallback):
        def __init__(self, limit: float) -> None:
            super().__init__()
            self.t0, self.limit = time.perf_counter(), limit

        def _on_step(self) -> bool:
            return time.perf_counter() - self.t0 < self.limit

    hidden = [64, 64] if inst.n_uav == 1 else [64, 128, 256, 128, 128]

    def make(total: int) -> Any:
        return DQN("MlpPolicy", env, learning_rate=4e-4, gamma=0.99,
                   batch_size=64 if inst.n_uav == 1 else 128,
                   buffer_size=100_000 if inst.n_uav == 1 else 1_000_000,
                   learning_starts=1000, exploration_initial_eps=1.0, exploration_final_eps=0.01,
                   exploration_fraction=0.2, train_freq=4, target_update_interval=1000,
                   policy_kwargs={"net_arch": hidden}, seed=seed, verbose=0, device="cpu")

    probe = make(10**9)
    t0 = time.perf_counter()
    probe.learn(total_timesteps=10**9, callback=Stop(min(5.0, seconds / 10)))
    rate = probe.num_timesteps / (time.perf_counter() - t0)
    total = max(int(rate * seconds), 2000)  # epsilon's schedule is relative to the total
    model = make(total)
    t0 = time.perf_counter()
    model.learn(total_timesteps=total, callback=Stop(seconds))
    wall = time.perf_counter() - t0
    obs, _ = env.reset(seed=seed)
    acts = []
    for _ in range(inst.horizon):
        a, _ = model.predict(obs, deterministic=True)
        acts.append(joint.action(a))
        obs, *_ = env.step(a)
    a = np.array(acts).reshape(inst.horizon, inst.n_uav, 2)
    score = evaluate(inst, make_plan(inst, "sb3-dqn", a[:, :, 0], a[:, :, 1])).weighted_aoi
    return {"available": True, "weighted_aoi": score, "env_steps": model.num_timesteps,
            "wall_s": wall, "env_steps_per_s": model.num_timesteps / max(wall, 1e-9)}


def plot_curve(curve: list[dict[str, Any]], ref: dict[str, float], path: Path, title: str
               ) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([r["wall_s"] for r in curve], [r["greedy_weighted_aoi"] for r in curve],
            label="DQN greedy plan", lw=1)
    best = np.minimum.accumulate([r["greedy_weighted_aoi"] for r in curve])
    ax.plot([r["wall_s"] for r in curve], best, label="DQN best so far", lw=2)
    right = curve[-1]["wall_s"] if curve else 1.0
    for name, v in ref.items():
        ax.axhline(v, ls="--", lw=0.8, color="grey")
        ax.text(right, v, f"{name} ", fontsize=7, va="bottom", ha="right")
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel("weighted AoI")
    ax.set_ylim(0, max(40.0, min(ref.values()) * 2))
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def bench(uavs: int, preset: str, budget: float, quick: bool, with_sb3: bool, out: Path,
          tmp: Path) -> dict[str, Any]:
    inst = paper_instance(uavs, tmp)
    print(f"== {inst.summary()} | preset {preset}", flush=True)
    speed = env_speed(inst, 0.5 if quick else 2.0)
    print("env: " + ", ".join(f"{k}={v:,.0f}" for k, v in speed.items()), flush=True)
    ref = planners(inst)
    classical = {k: v for k, v in ref.items() if k in CLASSICAL}
    best_name = min(classical, key=classical.get) if classical else "random-walk"
    best_classical = ref[best_name]
    print("planners: " + ", ".join(f"{k}={v:.3f}" for k, v in ref.items()), flush=True)

    opts = {"preset": preset, "total_steps": 10**9}
    cfg = DqnConfig.from_options(opts)
    t0 = time.perf_counter()
    reached: list[float] = []

    def on_log(row: dict[str, Any]) -> None:
        if not reached and row["greedy_weighted_aoi"] <= 1.05 * best_classical:
            reached.append(row["wall_s"])
        if row["vector_step"] % (20 * cfg.eval_every) == 0:
            print(f"  t={row['wall_s']:6.1f}s steps={row['env_steps']:>9,} "
                  f"updates={row['updates']:>7,} eps={row['eps']:.3f} "
                  f"greedy={row['greedy_weighted_aoi']:.3f} best={row['best_weighted_aoi']:.3f}",
                  flush=True)

    res = train(inst, cfg, seed=0, time_limit_s=budget, on_log=on_log)
    wall = time.perf_counter() - t0
    st = res.stats
    dqn_aoi = st["best_weighted_aoi"]
    rwu = ref["random-walk-uniform"]
    row: dict[str, Any] = {
        "instance": inst.name, "uavs": uavs, "preset": preset, "budget_s": budget,
        "wall_s": round(wall, 1),
        "load_avg_1m_at_end": round(os.getloadavg()[0], 2), "cpus": os.cpu_count(),
        "dqn_options": {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in res.config.identity().items()},
        "head": res.config.head, "hidden": list(res.config.hidden or ()),
        "env": speed, "train_env_steps_per_s": st["env_steps_per_s"],
        "train_updates_per_s": st["updates_per_s"], "env_steps": st["env_steps"],
        "updates": st["updates"], "episodes": st["episodes"],
        "dqn_weighted_aoi": dqn_aoi, "dqn_last_weighted_aoi": st["final_weighted_aoi"],
        "planners": ref, "best_classical": best_name, "best_classical_weighted_aoi": best_classical,
        "dqn_over_best_classical": dqn_aoi / best_classical,
        "dqn_below_random_walk_uniform": 1.0 - dqn_aoi / rwu,
        "within_5pct_of_best_classical": dqn_aoi <= 1.05 * best_classical,
        "at_least_20pct_below_random_walk_uniform": dqn_aoi <= 0.8 * rwu,
        "first_within_5pct_at_s": reached[0] if reached else None,
    }
    print(f"DQN: weighted_aoi={dqn_aoi:.3f} ({row['dqn_over_best_classical']:.3f} x "
          f"{best_name}, {100 * row['dqn_below_random_walk_uniform']:.1f}% below "
          f"random-walk-uniform) env {st['env_steps_per_s']:,.0f} steps/s, "
          f"{st['updates_per_s']:,.0f} updates/s; within 5% at {row['first_within_5pct_at_s']} s",
          flush=True)
    tag = f"u{uavs}-{preset}" + ("-quick" if quick else "")
    write_curve(out / f"curve-{tag}.csv", res.curve)
    plot_curve(res.curve, {k: ref[k] for k in (best_name, "random-walk-uniform")},
               out / f"curve-{tag}.png",
               f"DQN ({preset}) on {inst.name} ({budget:.0f} s budget)")
    if with_sb3:
        try:
            sb3 = sb3_dqn(inst, budget)
        except Exception as exc:  # noqa: BLE001 - an optional comparison must not lose the row
            sb3 = {"available": False, "error": f"{type(exc).__name__}: {exc}"}
        row["sb3"] = sb3
        if sb3.get("available"):
            print(f"SB3 DQN: weighted_aoi={sb3['weighted_aoi']:.3f} after {sb3['env_steps']:,} "
                  f"steps ({sb3['env_steps_per_s']:,.0f} steps/s)", flush=True)
    return row


def markdown(rows: list[dict[str, Any]]) -> str:
    lines = ["# DQN benchmark (benchmarks/dqn.py)", "",
             "| instance | preset | budget s | DQN | SB3 DQN | best classical | "
             "random-walk-uniform | DQN / best | below RW-uniform | within 5% at s | "
             "env steps/s | updates/s | load |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        sb3 = r.get("sb3", {})
        sb3_s = f"{sb3['weighted_aoi']:.3f}" if sb3.get("available") else "-"
        lines.append(
            f"| {r['instance']} | {r['preset']} | {r['budget_s']:.0f} | "
            f"{r['dqn_weighted_aoi']:.3f} | {sb3_s} | "
            f"{r['best_classical']} {r['best_classical_weighted_aoi']:.3f} | "
            f"{r['planners']['random-walk-uniform']:.3f} | {r['dqn_over_best_classical']:.3f} | "
            f"{100 * r['dqn_below_random_walk_uniform']:.1f}% | {r['first_within_5pct_at_s']} | "
            f"{r['train_env_steps_per_s']:,.0f} | {r['train_updates_per_s']:,.0f} | "
            f"{r['load_avg_1m_at_end']} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uavs", type=int, nargs="+", default=[1])
    ap.add_argument("--budget", type=float, default=None, help="seconds of DQN training")
    ap.add_argument("--quick", action="store_true", help="30 s smoke run")
    ap.add_argument("--presets", nargs="+", default=["fast", "paper"],
                    help="DQN presets to train (aoibench.drl.dqn.PRESETS)")
    ap.add_argument("--no-sb3", action="store_true", help="skip Stable-Baselines3")
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "dqn")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for u in args.uavs:
            budget = args.budget or (20.0 if args.quick else BUDGET_S.get(u, 900.0))
            for k, preset in enumerate(args.presets):  # SB3 once per UAV count
                rows.append(bench(u, preset, budget, args.quick, not args.no_sb3 and k == 0,
                                  args.out, Path(tmp)))
    name = "summary-u" + "-".join(map(str, args.uavs)) + "-" + "-".join(args.presets)
    name += "-quick" if args.quick else ""
    (args.out / f"{name}.json").write_text(json.dumps(rows, indent=1, default=str))
    (args.out / f"{name}.md").write_text(markdown(rows))
    print(f"-> {args.out / (name + '.json')}, {args.out / (name + '.md')}")


if __name__ == "__main__":
    main()
