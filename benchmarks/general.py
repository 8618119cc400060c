"""The generalising policy (`ppo-general`, the shipped checkpoint) against the classical planners
on instances it never trained on, written to reports/general/.

Sets: the `uav-mixed` test split (default 200 instances; never drawn for training, checked by
content hash against the checkpoint's record), `instances/hard/`, `instances/paper/`, and the
out-of-distribution `uav-ood` test split (40). For every instance:
- the one-shot classical planners (greedy-max-age, max-weight, whittle, tour) and the random
  walk; "best classical" is the best of the four planners;
- `ppo-general` with greedy decoding, and with sampling + symmetries at 1 s (every instance)
  and 10 s (the fixed subset: the first `--subset` test instances); at 0.1 s (greedy, then
  what fits);
- on the subset, `lns` at 1 s and 10 s (equal wall time), and the per-instance `dqn` and `ppo`
  trained for 30 s each (`--drl-subset` instances, an empty checkpoint cache).
Every plan is scored by `aoibench.problem.evaluate` (re-simulation); seconds are the solve's
wall time in this process (checkpoint load included, process start and imports excluded).

Rows are cached in OUT/rows.jsonl keyed on (set, instance, solver, budget), so the parts can
run at different times (`--parts`), and a rerun only computes what is missing or was solved by
other code (each row records its solver's code fingerprint; `--redo ppo-general` also redoes
rows from before the fingerprint was recorded); `--fresh` starts again. The machine's load
average is recorded beside the figures; above 1.5 the script refuses to run unless
`--allow-load` is given, and the report then says so.

    .venv/bin/python benchmarks/general.py                       # everything (about an hour)
    .venv/bin/python benchmarks/general.py --parts classical,per-instance --allow-load
    .venv/bin/python benchmarks/general.py --parts report        # tables from the cache only
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from common import add_allow_load, load_line, machine_load  # noqa: E402

from aoibench.fingerprint import code_fingerprint as _fingerprint  # noqa: E402
from aoibench.problem import Instance, evaluate, load_instance  # noqa: E402
from aoibench.problem.distribution import content_hash, load_distribution  # noqa: E402
from aoibench.solvers.registry import make_solver  # noqa: E402

_CODES: dict[tuple[type, str], str] = {}


def code_fingerprint(cls: type, options: dict[str, Any]) -> str:
    """`aoibench.fingerprint.code_fingerprint`, once per solver class and options."""
    key = (cls, json.dumps(options, sort_keys=True, default=str))
    if key not in _CODES:
        _CODES[key] = _fingerprint(cls, options)
    return _CODES[key]

CLASSICAL = ("greedy-max-age", "max-weight", "whittle", "tour")
PARTS = ("classical", "general", "lns", "per-instance", "report")
GRID_BANDS = ((11, 13), (15, 17), (19, 21))
UAV_BANDS = ((1, 1), (2, 2), (3, 4))
#: (row label, solver, options, time limit): what `general` runs on every instance of a set.
GENERAL_RUNS = (("ppo-general greedy", "ppo-general", {"search": "greedy"}, 10.0),
                ("ppo-general 0.1 s", "ppo-general", {}, 0.1),
                ("ppo-general 1 s", "ppo-general", {}, 1.0))
SUBSET_RUNS = (("ppo-general 10 s", "ppo-general", {}, 10.0),
               ("lns 1 s", "lns", {}, 1.0), ("lns 10 s", "lns", {}, 10.0))
DRL_RUNS = (("dqn 30 s", "dqn", {}, 30.0), ("ppo 30 s", "ppo", {}, 30.0))


def instance_sets(test_count: int, ood_count: int) -> dict[str, list[Instance]]:
    mixed, ood = load_distribution("uav-mixed"), load_distribution("uav-ood")
    return {
        "test": [mixed.instance("test", i) for i in range(test_count)],
        "hard": [load_instance(p) for p in sorted((ROOT / "instances/hard").glob("*.yaml"))],
        "paper": [load_instance(p) for p in sorted((ROOT / "instances/paper").glob("*.yaml"))],
        "ood": [ood.instance("test", i) for i in range(ood_count)],
    }


class Rows:
    """The cache of solved cells: one JSON line each, keyed on (set, instance, label). A row
    records its solver's code fingerprint (`aoibench.fingerprint.code_fingerprint`) and is
    solved again when the code differs; rows written before the fingerprint was recorded are
    kept unless `redo` names their solver (a later line of a key replaces an earlier one)."""

    def __init__(self, path: Path, fresh: bool, redo: frozenset[str] = frozenset()) -> None:
        self.path = path
        self.rows: dict[tuple[str, str, str], dict[str, Any]] = {}
        self.redo = redo
        if path.exists() and not fresh:
            for line in path.read_text().splitlines():
                r = json.loads(line)
                self.rows[(r["set"], r["instance"], r["label"])] = r
        elif path.exists():
            path.unlink()

    def have(self, key: tuple[str, str, str], solver: str, code: str) -> bool:
        r = self.rows.get(key)
        if r is None or solver in self.redo and r.get("code") != code:
            return False
        return r.get("code") in (None, code)

    def add(self, row: dict[str, Any]) -> None:
        self.rows[(row["set"], row["instance"], row["label"])] = row
        with self.path.open("a") as f:
            f.write(json.dumps(row) + "\n")

    def frame(self) -> pd.DataFrame:
        return pd.DataFrame(list(self.rows.values()))


def solve(rows: Rows, set_name: str, inst: Instance, label: str, solver: str,
          options: dict[str, Any], limit: float, seed: int = 0) -> None:
    key = (set_name, inst.name, label)
    s = make_solver(solver, **options)
    code = code_fingerprint(type(s), options)
    if rows.have(key, solver, code):
        return
    inst.tables  # noqa: B018 - the instance's tables are the loader's work, not the solver's
    why = s.applicable(inst)
    row: dict[str, Any] = {"set": set_name, "instance": inst.name, "label": label,
                           "solver": solver, "code": code, "budget_s": limit, "n": inst.n,
                           "uavs": inst.n_uav,
                           "devices": inst.n_devices, "horizon": inst.horizon,
                           "load": round(os.getloadavg()[0], 2)}
    if why:
        rows.add({**row, "status": "n/a", "weighted_aoi": None, "wall_s": None, "why": why})
        return
    start = time.perf_counter()
    try:
        res = s.solve(inst, seed=seed, time_limit_s=limit)
    except Exception as exc:  # noqa: BLE001 - a failing solver never takes the run down
        rows.add({**row, "status": "error", "weighted_aoi": None, "wall_s": None,
                  "why": f"{type(exc).__name__}: {exc}"})
        return
    wall = time.perf_counter() - start
    score = float(evaluate(inst, res.plan).weighted_aoi)
    keep = {k: res.meta.get(k) for k in ("rounds", "plans_tried", "out_of_distribution",
                                          "train_env_steps", "checkpoint_env_steps",
                                          "stopped_at_slot")
            if k in res.meta}
    rows.add({**row, "status": res.status, "weighted_aoi": score, "wall_s": round(wall, 4),
              **keep})
    print(f"{set_name:5s} {inst.name:32s} {label:20s} {score:10.3f} {wall:7.2f}s "
          f"{res.status}", flush=True)


def run_parts(parts: Iterable[str], sets: dict[str, list[Instance]], rows: Rows, subset: int,
              drl_subset: int) -> None:
    parts = set(parts)
    if "general" in parts:  # imports and the checkpoint's first load are not solving
        warm = sets["paper"][0] if sets.get("paper") else next(iter(sets.values()))[0]
        make_solver("ppo-general", search="greedy").solve(warm, time_limit_s=60)
    for name, insts in sets.items():
        if "classical" in parts:
            for inst in insts:
                for solver in (*CLASSICAL, "random-walk"):
                    solve(rows, name, inst, solver, solver, {}, 60.0)
        if "general" in parts:
            for inst in insts:
                for label, solver, opts, limit in GENERAL_RUNS:
                    solve(rows, name, inst, label, solver, opts, limit)
            # 10 s runs on the fixed test subset and instances/hard only: an hour in all.
            for inst in {"test": insts[:subset], "hard": insts}.get(name, []):
                solve(rows, name, inst, *SUBSET_RUNS[0])
        if "lns" in parts:
            for inst in insts[:subset] if name == "test" else ():
                for run in SUBSET_RUNS[1:]:
                    solve(rows, name, inst, *run)
        if "per-instance" in parts and name == "test":
            with tempfile.TemporaryDirectory() as cache:
                os.environ["AOIBENCH_CACHE"] = cache  # train afresh: no checkpoint reuse
                for inst in insts[:drl_subset]:
                    for run in DRL_RUNS:
                        solve(rows, name, inst, *run)


# ---------------------------------------------------------------------------------------------
# Tables


def ratios(df: pd.DataFrame, set_name: str) -> pd.DataFrame:
    """One row per instance of a set: each label's weighted AoI ÷ the best classical planner."""
    d = df[(df["set"] == set_name) & df["weighted_aoi"].notna()]
    wide = d.pivot_table(index="instance", columns="label", values="weighted_aoi")
    meta = d.groupby("instance")[["n", "uavs", "devices", "horizon"]].first()
    have = [c for c in CLASSICAL if c in wide]
    if not have:
        return pd.DataFrame()
    best = wide[have].min(axis=1)
    out = wide.div(best, axis=0)
    out["best_classical"] = best
    out["best_planner"] = wide[have].idxmin(axis=1)
    return out.join(meta)


def seconds(df: pd.DataFrame, set_name: str) -> pd.DataFrame:
    d = df[(df["set"] == set_name) & df["wall_s"].notna()]
    return d.pivot_table(index="instance", columns="label", values="wall_s")


def iqm_ci(x: np.ndarray) -> str:
    from aoibench.report.stats import iqm_interval

    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if len(x) < 2:
        return "-"
    e = iqm_interval([x], reps=4000)
    return f"{e.point:.3f} [{e.lo:.3f}, {e.hi:.3f}]"


def summary_table(r: pd.DataFrame, s: pd.DataFrame, labels: list[str],
                  loads: dict[str, float] | None = None) -> pd.DataFrame:
    out = []
    for lab in labels:
        if lab not in r:
            continue
        x = r[lab].dropna()
        if not len(x):
            continue
        beats_each = {p: float((r.loc[x.index, lab] < r.loc[x.index, p] - 1e-9).mean())
                      for p in CLASSICAL if p in r}
        out.append({
            "solver": lab, "instances": len(x), "median ratio": round(float(x.median()), 4),
            "mean ratio": round(float(x.mean()), 4), "IQM [95% CI]": iqm_ci(x.to_numpy()),
            "ties or beats best": f"{(x <= 1 + 1e-9).mean():.0%}",
            "beats each planner (min share)": f"{min(beats_each.values()):.0%}"
            if beats_each else "-",
            "median s": round(float(s[lab].reindex(x.index).median()), 3) if lab in s else None,
            "load (median)": (loads or {}).get(lab),
        })
    return pd.DataFrame(out)


def strata_table(r: pd.DataFrame, labels: list[str]) -> pd.DataFrame:
    out = []
    for glo, ghi in GRID_BANDS:
        for ulo, uhi in UAV_BANDS:
            m = r[(r["n"] >= glo) & (r["n"] <= ghi) & (r["uavs"] >= ulo) & (r["uavs"] <= uhi)]
            row: dict[str, Any] = {"grid": f"{glo}-{ghi}",
                                   "UAVs": f"{ulo}" if ulo == uhi else f"{ulo}-{uhi}",
                                   "instances": len(m)}
            for lab in labels:
                if lab in m and m[lab].notna().any():
                    row[f"{lab} mean"] = round(float(m[lab].mean()), 3)
                    row[f"{lab} ≤ 1"] = f"{(m[lab] <= 1 + 1e-9).mean():.0%}"
            out.append(row)
    return pd.DataFrame(out)


def random_walk_check(r: pd.DataFrame, lab: str) -> tuple[int, int]:
    """(instances where the best planner is >= 25% below the random walk, of those the ones
    where `lab` is too)."""
    if "random-walk" not in r or lab not in r:
        return 0, 0
    strong = r[r["random-walk"] >= 1 / 0.75]  # best = 1 in ratio units
    ok = strong[lab] <= 0.75 * strong["random-walk"]
    return len(strong), int(ok.sum())


def md(df: pd.DataFrame) -> str:
    return df.to_markdown(index=False) if len(df) else "(no rows)"


def write_report(out: Path, rows: Rows, load_note: str) -> None:
    df = rows.frame()
    general = [g[0] for g in GENERAL_RUNS] + [SUBSET_RUNS[0][0]]
    lines = ["# The generalising policy on instances it never trained on", "",
             "Regenerated by `.venv/bin/python benchmarks/general.py` (`make general-report`). "
             "Ratios are weighted AoI ÷ the best one-shot classical planner (best of "
             "greedy-max-age, max-weight, whittle, tour) on the same instance; below 1 the "
             "policy is better. Every plan re-simulated by `aoibench.problem.evaluate`. "
             "Seconds: the solve's wall time in one process (checkpoint load included, imports "
             "excluded), one core.", "", load_note, ""]
    ck = training_note()
    if ck:
        lines += ["## The checkpoint", "", ck, "", "![validation curve](curve.png)", ""]
    for set_name, title in (("test", "uav-mixed test split (never trained on)"),
                            ("hard", "instances/hard"), ("paper", "instances/paper"),
                            ("ood", "out of distribution: uav-ood test split")):
        r = ratios(df, set_name)
        if not len(r):
            continue
        s = seconds(df, set_name)
        labels = general + [x[0] for x in SUBSET_RUNS[1:] + DRL_RUNS]
        d = df[df["set"] == set_name]
        loads = {k: round(float(v), 2) for k, v in d.groupby("label")["load"].median().items()}
        lines += [f"## {title}", "", md(summary_table(r, s, labels, loads)), ""]
        n_strong, n_ok = random_walk_check(r, "ppo-general 1 s")
        lines += [f"Where the best planner is at least 25% below the random walk ({n_strong} "
                  f"instances), `ppo-general` at 1 s is too on {n_ok}.", ""]
        if set_name == "test":
            lines += ["### Per stratum (grid side × UAVs)", "",
                      md(strata_table(r, ["ppo-general greedy", "ppo-general 1 s"])), ""]
            sub = r.dropna(subset=[x[0] for x in DRL_RUNS if x[0] in r] or ["best_classical"])
            if any(x[0] in r for x in DRL_RUNS):
                lines += ["### Against the per-instance DRL (each trained 30 s on the "
                          "instance)", "",
                          md(summary_table(sub, s, [*general, *[x[0] for x in DRL_RUNS]],
                                           loads)), ""]
        if set_name in ("hard", "paper"):
            cols = [c for c in ["best_planner", "best_classical", "ppo-general greedy",
                                "ppo-general 1 s", "ppo-general 10 s"] if c in r]
            t = r[cols].round(3).reset_index()
            lines += [f"<details><summary>per instance ({len(t)})</summary>", "", md(t), "",
                      "</details>", ""]
    (out / "README.md").write_text("\n".join(lines))
    df.to_csv(out / "rows.csv", index=False)
    print(f"report -> {out / 'README.md'}")


def training_note() -> str:
    import torch

    from aoibench.drl.command import plot_curve
    from aoibench.solvers.ppo_general import SHIPPED

    if not SHIPPED.exists():
        return ""
    blob = torch.load(SHIPPED, map_location="cpu", weights_only=True)
    st = dict(blob["stats"])
    for k, v in (("env_steps_per_s", "env_steps"), ("updates_per_s", "updates")):
        st.setdefault(k, st[v] / max(st["train_s"], 1e-9))  # a checkpoint saved mid-run
    plot_curve(blob["curve"], OUT / "curve.png")
    test = load_distribution("uav-mixed")
    hashes = {content_hash(test.instance("test", i)) for i in range(test.split_count("test"))}
    clash = len(hashes & set(blob["drawn"]))
    last = blob["curve"][-1]
    return (f"`{SHIPPED.relative_to(ROOT)}`: {st['train_s'] / 60:.0f} min of training on one "
            f"core ({st['iteration']} rollouts, {st['env_steps']:,} environment steps, "
            f"{st['updates']:,} minibatch updates; {st.get('env_steps_per_s', 0):,.0f} env "
            f"steps/s, {st.get('updates_per_s', 0):.2f} updates/s; peak memory "
            f"{st.get('peak_rss_mb', float('nan')):,.0f} MB in its last segment), "
            f"{len(blob['drawn']):,} training instances drawn, {clash} of them in the test "
            f"split. Validation split ({len(blob['reference'])} instances) at the end: weighted "
            f"AoI ÷ greedy-max-age {last['val_ratio_to_greedy']:.3f}.")


OUT = ROOT / "reports" / "general"


def main() -> None:
    global OUT
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--parts", default=",".join(PARTS))
    ap.add_argument("--test-count", type=int, default=200)
    ap.add_argument("--ood-count", type=int, default=40)
    ap.add_argument("--subset", type=int, default=40)
    ap.add_argument("--drl-subset", type=int, default=40)
    ap.add_argument("--fresh", action="store_true")
    ap.add_argument("--redo", default="", help="solvers whose cached rows without this code's "
                    "fingerprint are solved again (comma list)")
    add_allow_load(ap)
    a = ap.parse_args()
    OUT = a.out
    parts = [p.strip() for p in a.parts.split(",") if p.strip()]
    bad = sorted(set(parts) - set(PARTS))
    if bad:
        ap.error(f"unknown part(s) {bad}; expected {', '.join(PARTS)}")
    if [p for p in parts if p != "report"]:
        machine_load(a.allow_load)
    OUT.mkdir(parents=True, exist_ok=True)
    rows = Rows(OUT / "rows.jsonl", a.fresh, frozenset(filter(None, a.redo.split(","))))
    sets = instance_sets(a.test_count, a.ood_count)
    run_parts(parts, sets, rows, a.subset, a.drl_subset)
    df = rows.frame()
    write_report(OUT, rows, load_line(df["load"] if "load" in df else None))


if __name__ == "__main__":
    main()
