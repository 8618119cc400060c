"""Quality and speed of the `ppo` solver on 1-UAV 5-device instances against the classical planners.

For each instance (default: the paper's Fig. 3 instance, Fig. 6's R = 350 m instance with 8
devices, and a 5-device copy of it) it
1. scores the classical planners (greedy-max-age, max-weight, whittle, tour) and the random walk,
2. runs the `ppo` solver with a wall-time budget (default 300 s; an empty cache, so it trains)
   and scores its plan with `aoibench.problem.evaluate`,
3. reports the ratio to the best classical planner, when the anytime trace first came within
   10% of it, env steps/s and gradient steps (minibatch updates)/s,
and appends to reports/ppo/results.csv, rewrites summary.md (the table of every row of
results.csv), writes one anytime-trace CSV per run and the YAML of the derived 5-device instance
(so `aoibench solve` can be pointed at it). Each row records the 1-minute load average when it
was written and whether `--allow-load` was given: above a load of 1.5 the script refuses to
start without it (benchmarks/common.py), and summary.md states the load of its rows.

    .venv/bin/python benchmarks/ppo.py                       # full run (3 x 300 s)
    .venv/bin/python benchmarks/ppo.py --budget 60 --only fig6-5dir-u1-d5-r0350
    .venv/bin/python benchmarks/ppo.py --option schedule=learned
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from common import MAX_LOAD, append_csv, machine_load, rows_load_line  # noqa: E402

from aoibench.problem import Instance, evaluate, load_instance  # noqa: E402
from aoibench.solvers.registry import make_solver  # noqa: E402

CLASSICAL = ("greedy-max-age", "max-weight", "whittle", "tour")
TARGET = 1.10  # within 10% of the best classical planner
FIELDS = ("instance", "options", "seed", "budget_s", "ppo", "best_classical", "best_planner",
          "ratio", "first_within_10pct_s", "random_walk", "train_env_steps", "train_updates",
          "train_wall_s", "env_steps_per_s", "updates_per_s", *CLASSICAL, "load_1m",
          "allow_load")


def instances(out: Path) -> list[Path]:
    """The benchmark's instance files; the 5-device copy of Fig. 6's R = 350 m instance is
    written next to the results."""
    paper = ROOT / "instances" / "paper"
    src = paper / "fig6-5dir-u1-d8-r0350.yaml"
    doc = yaml.safe_load(src.read_text())
    doc["name"] = "fig6-5dir-u1-d5-r0350"
    doc["devices"]["count"] = 5
    copy = out / "fig6-5dir-u1-d5-r0350.yaml"
    copy.parent.mkdir(parents=True, exist_ok=True)
    copy.write_text(f"# {src.name} with 5 devices (written by benchmarks/ppo.py)\n"
                    + yaml.safe_dump(doc, sort_keys=False))
    return [paper / "fig3-9dir-u1-d5.yaml", src, copy]


def planners(inst: Instance) -> dict[str, float]:
    out = {s: float(evaluate(inst, make_solver(s).solve(inst, seed=0).plan).weighted_aoi)
           for s in CLASSICAL}
    walks = [float(evaluate(inst, make_solver("random-walk").solve(inst, seed=k).plan)
                   .weighted_aoi) for k in range(10)]
    out["random_walk"] = sum(walks) / len(walks)
    return out


def run_ppo(inst: Instance, options: dict[str, Any], seed: int, budget: float
            ) -> tuple[float, dict[str, Any], list[tuple[float, float]]]:
    """Train in an empty cache and score the plan: (weighted_aoi, meta, anytime trace)."""
    old = os.environ.get("AOIBENCH_CACHE")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["AOIBENCH_CACHE"] = tmp
        try:
            res = make_solver("ppo", **options).solve(inst, seed=seed, time_limit_s=budget)
        finally:
            if old is None:
                os.environ.pop("AOIBENCH_CACHE", None)
            else:
                os.environ["AOIBENCH_CACHE"] = old
    return float(evaluate(inst, res.plan).weighted_aoi), res.meta, list(res.anytime)


def bench_one(path: Path, options: dict[str, Any], seed: int, budget: float, out: Path
              ) -> dict[str, Any]:
    inst = load_instance(path)
    ref = planners(inst)
    best_name = min(CLASSICAL, key=lambda s: ref[s])
    best = ref[best_name]
    score, meta, trace = run_ppo(inst, options, seed, budget)
    first = next((w for w, s in trace if s <= TARGET * best), None)
    tag = "-".join(f"{k}{v}" for k, v in sorted(options.items())) or "default"
    with (out / f"trace-{inst.name}-{tag}-s{seed}.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["wall_s", "weighted_aoi"])
        w.writerows(trace)
    return {
        "instance": inst.name, "options": json.dumps(options, sort_keys=True), "seed": seed,
        "budget_s": budget, "ppo": round(score, 3), "best_classical": round(best, 3),
        "best_planner": best_name, "ratio": round(score / best, 4),
        "first_within_10pct_s": first, "random_walk": round(ref["random_walk"], 3),
        "train_env_steps": meta["train_env_steps"], "train_updates": meta["train_updates"],
        "train_wall_s": meta["train_wall_s"], "env_steps_per_s": meta["env_steps_per_s"],
        "updates_per_s": meta["updates_per_s"], **{s: round(ref[s], 3) for s in CLASSICAL},
        "load_1m": round(os.getloadavg()[0], 2),
    }


def parse_option(text: str) -> tuple[str, Any]:
    key, _, value = text.partition("=")
    return key, yaml.safe_load(value)


def markdown(rows: list[dict[str, Any]]) -> str:
    """The rows (as written to results.csv, numbers or their text) as a markdown table, and
    the load they were measured under (as recorded: 'not recorded' for older rows)."""
    head = ("| instance | options | seed | budget s | ppo | best classical | ratio | within 10% "
            "after s | random walk | env steps/s | updates/s | load |")
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        first = r["first_within_10pct_s"]
        first = f"{float(first):.1f}" if first not in (None, "") else "-"
        lines.append(f"| {r['instance']} | `{r['options']}` | {r['seed']} | "
                     f"{float(r['budget_s']):.0f} | {float(r['ppo']):.2f} | "
                     f"{float(r['best_classical']):.2f} ({r['best_planner']}) | "
                     f"{float(r['ratio']):.3f} | {first} | {float(r['random_walk']):.2f} | "
                     f"{float(r['env_steps_per_s']):.0f} | {float(r['updates_per_s']):.1f} | "
                     f"{r.get('load_1m') or '-'} |")
    text = [{k: "" if v is None else str(v) for k, v in r.items()} for r in rows]
    return "\n".join(lines) + "\n\n" + rows_load_line(text) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=float, default=300.0, help="seconds per ppo solve")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--option", action="append", default=[], help="KEY=VALUE for the solver")
    ap.add_argument("--only", nargs="+", default=None, help="instance names to run")
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "ppo")
    ap.add_argument("--allow-load", action="store_true",
                    help=f"run even above a load average of {MAX_LOAD} (the rows say so)")
    args = ap.parse_args()
    machine_load(args.allow_load)  # refuses above MAX_LOAD unless --allow-load
    options = dict(parse_option(o) for o in args.option)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    results = args.out / "results.csv"
    for path in instances(args.out):
        if args.only and path.stem not in args.only:
            continue
        for seed in args.seeds:
            row = {**bench_one(path, options, seed, args.budget, args.out),
                   "allow_load": args.allow_load}
            print(json.dumps(row), flush=True)
            rows.append(row)
            append_csv(results, [row], FIELDS)  # append: several runs build one table
    print(markdown(rows))
    with results.open(newline="") as f:  # the table of every run so far
        (args.out / "summary.md").write_text(markdown(list(csv.DictReader(f))))


if __name__ == "__main__":
    main()
