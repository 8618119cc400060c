"""Ablation, targets and speed of the DQN (aoibench.drl.dqn); writes reports/dqn/.

Modes (each appends rows to a CSV under reports/dqn/, `readme` rewrites README.md from them):

    python benchmarks/dqn.py ablation --family hard --budget 60   # each switch on / off
    python benchmarks/dqn.py targets --budget 300 FILE...           # the default dqn vs targets
    python benchmarks/dqn.py sb3 --budget 120                        # SB3's DQN, same env
    python benchmarks/dqn.py readme                                  # README.md from the CSVs

Every row states its budget (seconds of training wall time, budget-true), the DQN's greedy
weighted AoI (re-simulated by `aoibench.problem.evaluate`), the best classical planner
(greedy-max-age, max-weight, whittle, tour) and the random walk on the same instance, env
steps/s and gradient steps/s during training, the 1-minute load average of the machine when
the row was written (the figures scale with the CPU share the run got) and whether
`--allow-load` was given: a training mode refuses to start above a load of 1.5 without it
(benchmarks/common.py), and the README states the load of its rows.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from common import MAX_LOAD, append_csv, machine_load, rows_load_line  # noqa: E402

from aoibench.drl.dqn import DqnConfig, train  # noqa: E402
from aoibench.drl.env import UAVAoIEnv  # noqa: E402
from aoibench.problem import Instance, evaluate, load_instance, make_plan  # noqa: E402
from aoibench.solvers.registry import make_solver, solver_names  # noqa: E402

OUT = ROOT / "reports" / "dqn"
CLASSICAL = ("greedy-max-age", "max-weight", "whittle", "tour")
FAMILIES = {
    "paper": ROOT / "instances" / "paper" / "fig3-9dir-u2-d5.yaml",
    "sparse1": ROOT / "instances" / "paper" / "fig6-5dir-u1-d8-r0350.yaml",
    "hard": ROOT / "instances" / "hard" / "hard-11x11-u2-d10-r150-5dir.yaml",
}
#: Each switch of the default turned off (or on, for the ones off by default), and the paper.
VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "schedule=learned": {"schedule": "learned"},
    "obs=flat (head=factored)": {"obs": "flat", "head": "factored"},
    "head=factored": {"head": "factored"},
    "double off": {"double": False},
    "dueling off": {"dueling": False},
    "n_step=1": {"n_step": 1},
    "eps per episode": {"eps_fraction": None},
    "mask_battery on": {"mask_battery": True},
    "gamma=0.95": {"gamma": 0.95},
    "preset=paper": {"preset": "paper"},
}
FIELDS = ("mode", "family", "instance", "variant", "options", "budget_s", "seed", "dqn",
          "best_classical", "best_classical_name", "dqn_over_best", "random_walk",
          "below_random_walk", "env_steps", "updates", "env_steps_per_s", "updates_per_s",
          "first_within_10pct_s", "load_1m", "allow_load")


def planners(inst: Instance) -> dict[str, float]:
    """weighted_aoi of every available classical planner and of the random walk (seed 0)."""
    avail = set(solver_names())
    out: dict[str, float] = {}
    for name in (*CLASSICAL, "random-walk"):
        if name in avail:
            res = make_solver(name).solve(inst, seed=0, time_limit_s=60)
            out[name] = float(evaluate(inst, res.plan).weighted_aoi)
    return out


def run_one(mode: str, family: str, path: Path, variant: str, options: dict[str, Any],
            budget: float, seed: int, ref: dict[str, float], hybrid: bool = False
            ) -> dict[str, Any]:
    """Train `dqn` with `options` for `budget` s (`hybrid`: as `dqn-demo`, its replay seeded
    with greedy-max-age episodes); one CSV row."""
    inst = load_instance(path)
    best_name = min((k for k in ref if k in CLASSICAL), key=ref.get)
    best = ref[best_name]
    cfg = DqnConfig.from_options(options)
    demo = None
    if hybrid:
        from aoibench.solvers.dqn_demo import DqnDemo

        demo = DqnDemo().demonstration(inst, cfg.resolve(inst))
    res = train(inst, cfg, seed=seed, time_limit_s=budget, demo=demo)
    st = res.stats
    within = next((w for w, s in st["anytime"] if s <= 1.10 * best), None)
    row = {
        "mode": mode, "family": family, "instance": inst.name, "variant": variant,
        "options": json.dumps(options), "budget_s": budget, "seed": seed,
        "dqn": round(st["best_weighted_aoi"], 3), "best_classical": round(best, 3),
        "best_classical_name": best_name,
        "dqn_over_best": round(st["best_weighted_aoi"] / best, 4),
        "random_walk": round(ref["random-walk"], 3),
        "below_random_walk": round(1.0 - st["best_weighted_aoi"] / ref["random-walk"], 4),
        "env_steps": st["env_steps"], "updates": st["updates"],
        "env_steps_per_s": st["env_steps_per_s"], "updates_per_s": st["updates_per_s"],
        "first_within_10pct_s": within, "load_1m": round(os.getloadavg()[0], 2),
    }
    print(f"{family:8s} {variant:26s} {budget:5.0f}s dqn={row['dqn']:9.2f} "
          f"/best={row['dqn_over_best']:.3f} below RW={100 * row['below_random_walk']:5.1f}% "
          f"{row['env_steps_per_s']:7.0f} steps/s {row['updates_per_s']:5.0f} upd/s", flush=True)
    return row


def append_rows(path: Path, rows: list[dict[str, Any]], allow_load: bool) -> None:
    """Append rows, each stamped with whether --allow-load was given (rows of an older file
    keep an empty `allow_load`: measured before the load guard)."""
    append_csv(path, [{**r, "allow_load": allow_load} for r in rows], FIELDS)


def ablation(args: argparse.Namespace) -> None:
    for family in args.family:
        path = FAMILIES[family]
        ref = planners(load_instance(path))
        for variant in args.variants or list(VARIANTS):
            row = run_one("ablation", family, path, variant, VARIANTS[variant], args.budget,
                          args.seed, ref)
            append_rows(args.out / "ablation.csv", [row], args.allow_load)


def targets(args: argparse.Namespace) -> None:
    opts = json.loads(args.options)
    for f in args.files:
        ref = planners(load_instance(f))
        name = ("dqn-demo (HYBRID) " if args.hybrid else "") + (args.options if opts
                                                                else "default")
        row = run_one("targets", "targets", Path(f), name, opts, args.budget, args.seed, ref,
                      hybrid=args.hybrid)
        append_rows(args.out / "targets.csv", [row], args.allow_load)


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


def sb3(args: argparse.Namespace) -> None:
    """SB3's DQN (paper hyper-parameters, joint actions) beside ours on the 1-UAV paper
    instance, the same wall-time budget each."""
    path = ROOT / "instances" / "paper" / "fig3-9dir-u1-d5.yaml"
    inst = load_instance(path)
    ref = planners(inst)
    rows = [run_one("sb3", "paper-u1", path, "aoibench dqn (default)", {}, args.budget,
                    args.seed, ref)]
    t0 = time.perf_counter()
    try:
        res = sb3_dqn(inst, args.budget, args.seed)
    except Exception as exc:  # noqa: BLE001 - an optional comparison must not lose the row
        res = {"available": False, "error": f"{type(exc).__name__}: {exc}"}
    if res.get("available"):
        best_name = min((k for k in ref if k in CLASSICAL), key=ref.get)
        rows.append({
            "mode": "sb3", "family": "paper-u1", "instance": inst.name,
            "variant": "stable-baselines3 DQN", "options": "{}", "budget_s": args.budget,
            "seed": args.seed, "dqn": round(res["weighted_aoi"], 3),
            "best_classical": round(ref[best_name], 3), "best_classical_name": best_name,
            "dqn_over_best": round(res["weighted_aoi"] / ref[best_name], 4),
            "random_walk": round(ref["random-walk"], 3),
            "below_random_walk": round(1 - res["weighted_aoi"] / ref["random-walk"], 4),
            "env_steps": res["env_steps"], "updates": None,
            "env_steps_per_s": round(res["env_steps_per_s"], 1), "updates_per_s": None,
            "first_within_10pct_s": None, "load_1m": round(os.getloadavg()[0], 2),
        })
        print(f"SB3 DQN: {res['weighted_aoi']:.3f} after {res['env_steps']} steps "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    else:
        print(f"SB3 DQN not run: {res}", flush=True)
    append_rows(args.out / "sb3.csv", rows, args.allow_load)


def read_rows(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def fmt_row(r: dict[str, str]) -> str:
    within = r["first_within_10pct_s"] or "-"
    ups = r["updates_per_s"] or "-"
    return (f"| {r['instance']} | {r['variant']} | {float(r['budget_s']):.0f} | "
            f"{float(r['dqn']):.2f} | {r['best_classical_name']} {float(r['best_classical']):.2f}"
            f" | {float(r['dqn_over_best']):.3f} | {float(r['random_walk']):.2f} | "
            f"{100 * float(r['below_random_walk']):.1f}% | {within} | "
            f"{float(r['env_steps_per_s']):,.0f} | {ups} | {r.get('load_1m') or '-'} |")


INTRO = """# DQN benchmark (benchmarks/dqn.py)

Written by `python benchmarks/dqn.py readme` from the CSVs beside it (`ablation.csv`,
`targets.csv`, `sb3.csv`; one row per training run, seed 0). Every budget is seconds of
training wall time of one budget-true run (`total_steps` unset: it trains until the budget).
DQN = weighted AoI of its best greedy plan, re-simulated by `aoibench.problem.evaluate`; best
classical = the best of greedy-max-age, max-weight, whittle and tour on the same instance;
random walk = `random-walk`, seed 0. "within 10% at s" = first anytime point within 10% of the
best classical planner (seconds since training started).

**Machine.** The 2-core development CPU, no GPU. The last column (`load`) is the 1-minute
load average when the row was written, at the end of its training run; each section below
gives the load of its own rows. A budget is wall time, so under a higher load a run does fewer
updates in it (updates/s column): rows measured under different loads are not strictly
comparable, and nothing is extrapolated from them. One seed per row: in the 60 s ablation,
differences below ~15% are within run-to-run noise.

**Load, all rows.** @LOAD@

**What the default `dqn` learns.** The UAV moves (one shared network applied per UAV, team Q =
sum of per-UAV Q, double + dueling + 3-step targets, epsilon linear over 30% of the budget,
lr 1e-3, target copy every 100 updates). The schedule is a rule, not learned: each UAV serves
the covered device of largest theta * A (`schedule=rule`; `schedule=learned` is the paper's
learned schedule). `preset=paper` is Table II as printed (flat state, joint/factored head,
learned schedule, one-step targets, lr 4e-4, per-episode epsilon decay).

Reproduce (each appends to its CSV; delete the CSVs first for a clean table):

    python benchmarks/dqn.py ablation --budget 60 --family hard sparse1 paper
    python benchmarks/dqn.py targets --budget 300 instances/paper/fig6-5dir-u1-d8-r0350.yaml
    python benchmarks/dqn.py targets --budget 900 instances/hard/hard-11x11-u2-d10-r150-5dir.yaml
    python benchmarks/dqn.py sb3 --budget 120
    python benchmarks/dqn.py readme

Families of the ablation: paper = `instances/paper/fig3-9dir-u2-d5.yaml` (the paper's radius,
2 UAVs), sparse1 = `instances/paper/fig6-5dir-u1-d8-r0350.yaml` (1 UAV, R = 350 m), hard =
`instances/hard/hard-11x11-u2-d10-r150-5dir.yaml` (2 UAVs, R = 150 m). Instances named `-s101`
are copies of a hard instance with `devices.seed: 101` (generated under /tmp for the study);
`benchmarks/instances/hard-11x11-u2-d10-r150-5dir-s303.yaml` is the sparse 2-UAV instance of our
own that the per-instance target is measured on (`devices.seed: 303`, kept in the tree; its row
comes from `python benchmarks/dqn.py targets --budget 600` with that file).
"""

HEADER = ("| instance | variant | budget s | DQN | best classical | DQN / best | random walk | "
          "below RW | within 10% at s | env steps/s | updates/s | load |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|")


def pivot(rows: list[dict[str, str]]) -> str:
    """DQN / best classical per variant (rows) and family (columns), the last run of each."""
    fams = list(dict.fromkeys(r["family"] for r in rows))
    cells = {(r["variant"], r["family"]): float(r["dqn_over_best"]) for r in rows}
    lines = ["DQN / best classical (lower is better; < 1 beats every classical planner):", "",
             "| variant | " + " | ".join(fams) + " |", "|---|" + "---|" * len(fams)]
    for v in dict.fromkeys(r["variant"] for r in rows):
        vals = [f"{cells[(v, f)]:.3f}" if (v, f) in cells else "-" for f in fams]
        lines.append(f"| {v} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def readme(args: argparse.Namespace) -> None:
    """reports/dqn/README.md from ablation.csv, targets.csv and sb3.csv."""
    sections = (("Ablation", "ablation.csv"), ("Targets (default dqn)", "targets.csv"),
                ("Stable-Baselines3 comparison", "sb3.csv"))
    tables = {name: read_rows(args.out / name) for _, name in sections}
    # The load is stated as measured (the rows' own column), never explained by anything else.
    every = [r for rows in tables.values() for r in rows]
    parts = [INTRO.rstrip().replace("@LOAD@", rows_load_line(every)), ""]
    for title, name in sections:
        rows = tables[name]
        parts += [f"## {title} (`{name}`)", ""]
        if not rows:
            parts += ["(not run)", ""]
            continue
        if name == "ablation.csv":
            parts += [pivot(rows), ""]
        parts += [HEADER, *(fmt_row(r) for r in rows), "", rows_load_line(rows), ""]
    (args.out / "README.md").write_text("\n".join(parts) + "\n")
    print(f"-> {args.out / 'README.md'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="mode", required=True)
    for name in ("ablation", "targets", "sb3", "readme"):
        p = sub.add_parser(name)
        p.add_argument("--out", type=Path, default=OUT)
        p.add_argument("--budget", type=float, default=60.0, help="seconds of training a run")
        p.add_argument("--seed", type=int, default=0)
        if name != "readme":
            p.add_argument("--allow-load", action="store_true",
                           help=f"run even above a load average of {MAX_LOAD} (rows say so)")
        if name == "ablation":
            p.add_argument("--family", nargs="+", default=list(FAMILIES), choices=FAMILIES)
            p.add_argument("--variants", nargs="+", choices=VARIANTS)
        if name == "targets":
            p.add_argument("files", nargs="+")
            p.add_argument("--options", default="{}", help="DQN options as JSON")
            p.add_argument("--hybrid", action="store_true",
                           help="train as the hybrid dqn-demo (greedy demonstrations)")
    args = ap.parse_args()
    if args.mode != "readme":
        machine_load(args.allow_load)  # refuses above MAX_LOAD unless --allow-load
    {"ablation": ablation, "targets": targets, "sb3": sb3, "readme": readme}[args.mode](args)


if __name__ == "__main__":
    main()
