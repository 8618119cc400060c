"""The generalising policy (`ppo-general`, the shipped checkpoint) against the classical planners
on instances it never trained on, written to reports/general/.

Every row is a cell of `aoibench run`: the script writes each set's instances as YAML files
(`aoibench generate --distribution uav-mixed --split test --count N --out OUT/instances/test`,
the same for `uav-ood`; `instances/hard/*.yaml` and `instances/paper/*.yaml` as they are) and
then, for each (set, row label), issues

    aoibench run FILES --solvers S --time-limit T [--option S.KEY=VALUE] \\
        --out OUT/runs/SET/LABEL --no-report --jobs J

as a subprocess (printed first; the same command a user types), and builds its tables from
each run's results.csv. So every figure is what `aoibench run` gives, under its timing
contract (docs/harness.md): each cell in its own forked process on a warm worker, its clock
the `solve()` call, warm-up (imports, the checkpoint's load) once per worker before any clock
and charged to no cell (the report shows it), every plan re-simulated and checked.

Sets: the `uav-mixed` test split (default 200 instances; never drawn for training, checked by
content hash against the checkpoint's record), `instances/hard/`, `instances/paper/`, and the
out-of-distribution `uav-ood` test split (40). Row labels (`ROWS`), by part:
- `classical`: the one-shot planners (greedy-max-age, max-weight, whittle, tour; "best
  classical" is the best of the four) and the random walk, on every instance;
- `general`: `ppo-general` with greedy decoding, and with sampling + symmetries at 0.1 s and
  1 s, on every instance; at 10 s on the fixed subset (the first `--subset` test instances)
  and instances/hard;
- `lns`: `lns` at 1 s and 10 s on the subset (equal wall time);
- `per-instance`: `dqn` and `ppo` trained for 30 s each on the first `--drl-subset` test
  instances, from an empty checkpoint cache (AOIBENCH_CACHE a fresh temporary folder);
- `report`: OUT/README.md and OUT/rows.csv (every row of every run, a plain export) from the
  runs' results.

Resumable as `aoibench run` is: a run started again reuses its stored cells whose code
fingerprint matches and runs only the missing or stale ones, so the parts can run at
different times (`--parts`) and a killed regeneration goes on where it stopped; `--redo
SOLVERS` passes `--force` to those solvers' runs; `--fresh` deletes OUT/runs and
OUT/instances first. The runs compute no lower bound (`--bound off`, the default of `--bound`):
the tables are ratios to the best classical planner, not certified gaps, and 240 bounds would
cost 25 min of a regeneration; `--bound SECONDS` computes them (once: the harness caches
bounds under $AOIBENCH_CACHE, shared by every run).

`--sets` picks the sets to run and report on, `--test-count`, `--ood-count`, `--hard-count`,
`--paper-count`, `--subset` and `--drl-subset` their sizes (a smaller regeneration), `--jobs`
the cells at once (`aoibench run --jobs`; each solver here uses one thread), `--dry-run`
prints the commands without running them.

The 1-minute load average before and after each run is recorded per cell it ran (in
OUT/runs/SET/LABEL.json beside the run's folder, with the command; the results'
`load_start`/`load_end` columns where the harness writes them) and stated in the report;
above 1.5 the script refuses to run unless `--allow-load` is given, and the report then says
so.

    .venv/bin/python benchmarks/general.py                       # everything (15 min)
    .venv/bin/python benchmarks/general.py --parts classical,per-instance --allow-load
    .venv/bin/python benchmarks/general.py --parts report        # tables from the runs only
    .venv/bin/python benchmarks/general.py --test-count 3 --subset 1 --drl-subset 1 \\
        --ood-count 2 --sets test,hard,ood --hard-count 1 --out /tmp/general  # a quick look
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from common import (  # noqa: E402
    CONTRACT,
    add_allow_load,
    aoibench_cmd,
    harness_command,
    harness_run,
    load_line,
    read_record,
    read_results,
    shown_path,
    start_guard,
    warm_up_text,
)

CLASSICAL = ("greedy-max-age", "max-weight", "whittle", "tour")
PARTS = ("classical", "general", "lns", "per-instance", "report")
SETS = ("test", "hard", "paper", "ood")
#: Test instances of the 10 s rows and of the per-instance DRL (the first ones of the split): the
#: default report's sizes, 15 min in all at --jobs 2.
SUBSET, DRL_SUBSET = 20, 10
TITLES = {"test": "uav-mixed test split (never trained on)", "hard": "instances/hard",
          "paper": "instances/paper", "ood": "out of distribution: uav-ood test split"}
GRID_BANDS = ((11, 13), (15, 17), (19, 21))
UAV_BANDS = ((1, 1), (2, 2), (3, 4))
#: Fields of a cell's meta kept in rows.csv.
META = ("rounds", "plans_tried", "out_of_distribution", "train_env_steps",
        "checkpoint_env_steps", "stopped_at_slot")
#: Statuses of a cell with a plan (aoibench.solvers.base).
PLAN = ("optimal", "feasible", "timeout")


@dataclass(frozen=True)
class Row:
    """A row label of the report: one `aoibench run` of `solver` (with `options`) at `limit`
    seconds per set its `scope` covers: `all` every instance of every set, `subset` the test
    subset and instances/hard, `lns` the test subset, `drl` the first `--drl-subset` test
    instances (from an empty checkpoint cache)."""

    label: str
    solver: str
    limit: float
    part: str
    scope: str = "all"
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def slug(self) -> str:
        return self.label.replace(" ", "-")


ROWS = (
    *(Row(s, s, 60.0, "classical") for s in (*CLASSICAL, "random-walk")),
    Row("ppo-general greedy", "ppo-general", 10.0, "general", options={"search": "greedy"}),
    Row("ppo-general 0.1 s", "ppo-general", 0.1, "general"),
    Row("ppo-general 1 s", "ppo-general", 1.0, "general"),
    Row("ppo-general 10 s", "ppo-general", 10.0, "general", "subset"),
    Row("lns 1 s", "lns", 1.0, "lns", "lns"),
    Row("lns 10 s", "lns", 10.0, "lns", "lns"),
    Row("dqn 30 s", "dqn", 30.0, "per-instance", "drl"),
    Row("ppo 30 s", "ppo", 30.0, "per-instance", "drl"),
)
BY_LABEL = {r.label: r for r in ROWS}
GENERAL = [r.label for r in ROWS if r.solver == "ppo-general"]
OTHERS = [r.label for r in ROWS if r.part in ("lns", "per-instance")]
DRL = [r.label for r in ROWS if r.part == "per-instance"]
#: How each kind of row spends its budget (the report states every budget).
BUDGETS = (
    "`ppo-general greedy` 10 s (greedy decoding only: it returns when its one rollout ends); "
    "`ppo-general` 0.1 s, 1 s and 10 s (greedy, then the grid's symmetries and sampled "
    "rollouts while the budget lasts; the greedy rollout itself hovers the UAVs for the slots "
    "left once 80% of the budget is gone: status `timeout`); `lns` 1 s and 10 s; `dqn` and "
    "`ppo` 30 s each (training on the instance from an empty checkpoint cache and the final "
    "rollout, all inside the cell's 30 s); the classical planners 60 s (one-shot, far inside "
    "it).")


# ---------------------------------------------------------------------------------------------
# The instances and the runs


def materialise(distribution: str, count: int, folder: Path) -> list[Path]:
    """The first `count` instances of a distribution's test split as YAML files in `folder`,
    written by `aoibench generate` (into a temporary folder first; a file whose content is
    already there is left alone, so a run reading the folder meanwhile sees no change), and
    nothing else in the folder."""
    if count <= 0:
        return []
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [*aoibench_cmd(), "generate", "--distribution", distribution, "--split", "test",
               "--count", str(count), "--out", tmp]
        print(f"$ {shown_path(cmd[0])} {' '.join(cmd[1:-1])} {shown_path(folder)}", flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        made = sorted(Path(tmp).glob("*.yaml"))
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.glob("*.yaml"):
            if not (Path(tmp) / old.name).exists():
                old.unlink()
        for p in made:
            dest = folder / p.name
            if not dest.exists() or dest.read_bytes() != p.read_bytes():
                shutil.copyfile(p, dest)
    return [folder / p.name for p in made]


def instance_files(a: argparse.Namespace) -> dict[str, list[Path]]:
    """The instance files of every selected set (in their order)."""
    files: dict[str, list[Path]] = {}
    for name in a.sets:
        if name == "test":
            files[name] = materialise("uav-mixed", a.test_count, a.out / "instances" / "test")
        elif name == "ood":
            files[name] = materialise("uav-ood", a.ood_count, a.out / "instances" / "ood")
        else:
            every = sorted((ROOT / "instances" / name).glob("*.yaml"))
            count = getattr(a, f"{name}_count")
            files[name] = every if count is None else every[:count]
    return files


def row_files(row: Row, set_name: str, files: list[Path], subset: int,
              drl_subset: int) -> list[Path]:
    """The instances `row` runs on in a set (its scope)."""
    if row.scope == "all":
        return files
    if row.scope == "subset":
        return files[:subset] if set_name == "test" else files if set_name == "hard" else []
    if set_name != "test":
        return []
    return files[:subset] if row.scope == "lns" else files[:drl_subset]


def run_dir(out: Path, set_name: str, row: Row) -> Path:
    return out / "runs" / set_name / row.slug


def run_parts(a: argparse.Namespace, parts: set[str], files: dict[str, list[Path]]) -> None:
    redo = set(filter(None, a.redo.split(",")))
    for set_name, set_files in files.items():
        for row in ROWS:
            if row.part not in parts:
                continue
            chosen = row_files(row, set_name, set_files, a.subset, a.drl_subset)
            if not chosen:
                continue
            target = run_dir(a.out, set_name, row)
            options = dict(row.options)
            if row.solver == "ppo-general" and a.checkpoint is not None:
                options["checkpoint"] = shown_path(a.checkpoint)
            run = harness_command(chosen, target, [row.solver], time_limit=row.limit,
                                  jobs=a.jobs, options={row.solver: options}
                                  if options else None, force=row.solver in redo,
                                  bound=a.bound)
            if a.dry_run:
                print(f"$ {run.shown}")
                continue
            if row.scope == "drl":  # train afresh: no checkpoint of an earlier run
                with tempfile.TemporaryDirectory(prefix="general-drl-") as cache:
                    harness_run(run, env={**os.environ, "AOIBENCH_CACHE": cache},
                                allow_load=a.allow_load)
            else:
                harness_run(run, allow_load=a.allow_load)


# ---------------------------------------------------------------------------------------------
# The rows: every run's results.csv


def load_rows(out: Path, files: dict[str, list[Path]]) -> tuple[pd.DataFrame, list[dict]]:
    """Every row of every run of the selected sets, limited to the instances of this
    configuration, with the load it ran under; and the runs' records (command, invocations)."""
    frames, records = [], []
    for set_name, set_files in files.items():
        names = _names(set_files)
        for row in ROWS:
            target = run_dir(out, set_name, row)
            if not (target / "results.csv").exists():
                continue
            df = read_results(target, META)
            rec = read_record(target)
            if rec:
                records.append(rec)
            df = df[df["instance"].isin(names)]
            frames.append(df.assign(set=set_name, label=row.label))
    if not frames:
        return pd.DataFrame(), records
    df = pd.concat(frames, ignore_index=True).rename(
        columns={"grid": "n", "n_uav": "uavs", "n_devices": "devices",
                 "time_limit_s": "budget_s"})
    for col in ("wall_s", "weighted_aoi", "warmup_s"):
        df[col] = pd.to_numeric(df[col], errors="coerce")
    return df, records


_NAME = re.compile(r"^name:\s*(\S+)", re.M)


def _names(files: list[Path]) -> set[str]:
    """The instance names of `files` (a file's `name:` field, else its stem)."""
    out = set()
    for f in files:
        m = _NAME.search(f.read_text(encoding="utf-8")) if f.exists() else None
        out.add(m.group(1).strip("'\"") if m else f.stem)
    return out


# ---------------------------------------------------------------------------------------------
# Tables


def ratios(df: pd.DataFrame, set_name: str) -> pd.DataFrame:
    """One row per instance of a set: each label's weighted AoI ÷ the best classical planner."""
    d = df[(df["set"] == set_name) & df["weighted_aoi"].notna()]
    if not len(d):
        return pd.DataFrame()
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


def iqm_ci(x: np.ndarray) -> str:
    from aoibench.report.stats import iqm_interval

    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if len(x) < 2:
        return "-"
    e = iqm_interval([x], reps=4000)
    return f"{e.point:.3f} [{e.lo:.3f}, {e.hi:.3f}]"


def _median(xs: pd.Series, digits: int) -> float | None:
    xs = pd.to_numeric(xs, errors="coerce").dropna()
    return round(float(xs.median()), digits) if len(xs) else None


def summary_table(r: pd.DataFrame, d: pd.DataFrame, labels: list[str],
                  instances: set[str] | None = None) -> pd.DataFrame:
    """Per label: its budget, its cells on the table's instances (`instances`, default every
    instance of its runs) with the share whose status is `timeout` (a plan, but the budget
    stopped the solver) and those without a plan, the median `wall_s` of its cells, then the
    ratio statistics over the instances where it has a plan."""
    out = []
    for lab in labels:
        cells = d[d["label"] == lab]
        if instances is not None:
            cells = cells[cells["instance"].isin(instances)]
        if not len(cells):
            continue
        ran = cells[cells["status"] != "n/a"]
        x = (r[lab].reindex(sorted(set(cells["instance"]))).dropna() if lab in r
             else pd.Series(dtype=float))
        beats_each = {p: float((r.loc[x.index, lab] < r.loc[x.index, p] - 1e-9).mean())
                      for p in CLASSICAL if p in r and len(x)}
        loads = pd.concat([ran["load_start"], ran["load_end"]])
        out.append({
            "solver": lab, "budget": f"{BY_LABEL[lab].limit:g} s", "cells": len(cells),
            "timeout": f"{(cells['status'] == 'timeout').mean():.0%}",
            "no plan": int((~cells["status"].isin(PLAN)).sum()),
            "median s": _median(ran["wall_s"], 3),
            "instances": len(x),
            "median ratio": round(float(x.median()), 4) if len(x) else None,
            "mean ratio": round(float(x.mean()), 4) if len(x) else None,
            "IQM [95% CI]": iqm_ci(x.to_numpy()),
            "ties or beats best": f"{(x <= 1 + 1e-9).mean():.0%}" if len(x) else "-",
            "beats each planner (min share)": f"{min(beats_each.values()):.0%}"
            if beats_each else "-",
            "load (median)": _median(loads, 2),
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
    """A table as Markdown, a missing value as –."""
    return df.astype(object).fillna("–").to_markdown(index=False) if len(df) else "(no rows)"


def regenerate_command(a: argparse.Namespace, parts: Sequence[str] = PARTS) -> str:
    """The command that regenerates this report (its configuration and the `parts` whose rows
    it holds; `make general-report` when it is the default one)."""
    shown_parts = ",".join(p for p in PARTS if p in parts or p == "report")
    flags = [("--out", shown_path(a.out), shown_path(ROOT / "reports" / "general")),
             ("--checkpoint", a.checkpoint and shown_path(a.checkpoint), None),
             ("--parts", shown_parts, ",".join(PARTS))]
    for name, default in (("sets", ",".join(SETS)), ("test_count", 200), ("ood_count", 40),
                          ("hard_count", None), ("paper_count", None), ("subset", SUBSET),
                          ("drl_subset", DRL_SUBSET), ("jobs", 2)):
        v = getattr(a, name)
        v = ",".join(v) if name == "sets" else v
        flags.append((f"--{name.replace('_', '-')}", v, default))
    text = ".venv/bin/python benchmarks/general.py " + " ".join(
        f"{k} {v}" for k, v, d in flags if k == "--out" or v != d)
    default = all(v == d for k, v, d in flags)
    return f"`{text}`" + (" (`make general-report`)" if default else "")


def write_report(a: argparse.Namespace, files: dict[str, list[Path]]) -> None:
    out = a.out
    df, records = load_rows(out, files)
    if not len(df):
        print("no runs to report on", file=sys.stderr)
        return
    allowed = any(c.get("allow_load") for rec in records for c in rec.get("cells", {}).values())
    manifests = [inv.get("warm_up") for rec in records for inv in rec.get("invocations", [])]
    took = sum(inv.get("seconds", 0) for rec in records for inv in rec.get("invocations", [])
               if inv.get("ran"))
    loads = pd.concat([df["load_start"], df["load_end"]]).dropna()
    held = {BY_LABEL[lab].part for lab in df["label"].unique()}  # the parts with rows here
    jobs = sorted({int(m.group(1)) for rec in records
                   for m in [re.search(r"--jobs (\d+)", rec.get("command", ""))] if m})
    lines = [
        "# The generalising policy on instances it never trained on", "",
        f"Regenerate: {regenerate_command(a, held)}. Every row below is a cell of `aoibench run` "
        f"(the commands are listed at the end): each cell in its own forked process, "
        f"{' or '.join(map(str, jobs)) or 'two'} at once (`--jobs`), each solver on one "
        f"thread, every plan re-simulated and checked by the harness; the runs took "
        f"{took / 60:.1f} min of wall time in all (bounds and start-up included).", "",
        CONTRACT.format(warm=warm_up_text(df, manifests)), "",
        f"Budgets (`--time-limit`, held from the `solve()` call): {BUDGETS} Ratios are "
        "weighted AoI ÷ the best one-shot classical planner (best of greedy-max-age, "
        "max-weight, whittle, tour) on the same instance; below 1 the row is better. Per "
        "row: `cells` on the table's instances, `timeout` the share of them the budget "
        "stopped (a plan all the same: a ratio does not show it), `no plan` those that ended "
        "without one (error, overtime, killed, n/a), `median s` the median `wall_s` of "
        "those that ran (not n/a); the ratio columns are over the instances with a plan.", "",
        load_line(loads, allowed if len(loads) else None), ""]
    ck = training_note(out, a.checkpoint)
    if ck:
        lines += ["## The checkpoint", "", ck, "", "![validation curve](curve.png)", ""]
    for set_name in files:
        r = ratios(df, set_name)
        d = df[df["set"] == set_name]
        if not len(r):
            continue
        labels = GENERAL + OTHERS
        lines += [f"## {TITLES[set_name]}", "", md(summary_table(r, d, labels)), ""]
        n_strong, n_ok = random_walk_check(r, "ppo-general 1 s")
        lines += [f"Where the best planner is at least 25% below the random walk ({n_strong} "
                  f"instances), `ppo-general` at 1 s is too on {n_ok}.", ""]
        if set_name == "test":
            lines += ["### Per stratum (grid side × UAVs)", "",
                      md(strata_table(r, ["ppo-general greedy", "ppo-general 1 s"])), ""]
            drl_cells = set(d[d["label"].isin(DRL)]["instance"])
            if drl_cells:
                lines += ["### Against the per-instance DRL (each trained 30 s on the "
                          "instance)", "",
                          md(summary_table(r, d, [*GENERAL, *DRL], drl_cells)), ""]
        if set_name in ("hard", "paper"):
            cols = [c for c in ["best_planner", "best_classical", "ppo-general greedy",
                                "ppo-general 1 s", "ppo-general 10 s"] if c in r]
            t = r[cols].round(3).reset_index()
            lines += [f"<details><summary>per instance ({len(t)})</summary>", "", md(t), "",
                      "</details>", ""]
    lines += ["<details><summary>the `aoibench run` commands</summary>", "", "```bash"]
    lines += [rec["command"] for rec in records if rec.get("command")]
    lines += ["```", "", "</details>", ""]
    (out / "README.md").write_text("\n".join(lines))
    keep = ["set", "label", "instance", "solver", "seed", "budget_s", "status", "weighted_aoi",
            "wall_s", "warmup_s", "peak_rss_mib", "message", "n", "uavs", "devices", "horizon",
            "load_start", "load_end", "allow_load", "key", "version", *META]
    df[[c for c in keep if c in df]].to_csv(out / "rows.csv", index=False)
    old = out / "rows.jsonl"  # the row cache of the script before it drove `aoibench run`
    if old.exists():
        old.unlink()
        print(f"removed {old} (the old row cache; the rows are the runs' now)")
    print(f"report -> {out / 'README.md'}")


def training_note(out: Path, checkpoint: Path | None = None) -> str:
    """What the policy's checkpoint (`checkpoint`, default the shipped one) records of its
    training, and its validation curve drawn to OUT/curve.png."""
    import torch

    from aoibench.drl.command import plot_curve
    from aoibench.problem.distribution import content_hash, load_distribution
    from aoibench.solvers.ppo_general import SHIPPED

    path = checkpoint or SHIPPED
    if not path.exists():
        return ""
    blob = torch.load(path, map_location="cpu", weights_only=True)
    st = dict(blob["stats"])
    for k, v in (("env_steps_per_s", "env_steps"), ("updates_per_s", "updates")):
        st.setdefault(k, st[v] / max(st["train_s"], 1e-9))  # a checkpoint saved mid-run
    plot_curve(blob["curve"], out / "curve.png")
    test = load_distribution("uav-mixed")
    hashes = {content_hash(test.instance("test", i)) for i in range(test.split_count("test"))}
    clash = len(hashes & set(blob["drawn"]))
    last = blob["curve"][-1]
    # A checkpoint from before `GeneralConfig.sequential` existed was trained simultaneously.
    decoding = "sequential" if blob["run"]["config"].get("sequential") else "simultaneous"
    return (f"`{shown_path(path)}`: {st['train_s'] / 60:.0f} min of training on one "
            f"core ({st['iteration']} rollouts, {st['env_steps']:,} environment steps, "
            f"{st['updates']:,} minibatch updates; {st.get('env_steps_per_s', 0):,.0f} env "
            f"steps/s, {st.get('updates_per_s', 0):.2f} updates/s; peak memory "
            f"{st.get('peak_rss_mb', float('nan')):,.0f} MB in its last segment), "
            f"{len(blob['drawn']):,} training instances drawn, {clash} of them in the test "
            f"split; training rollouts with {decoding} decoding (UAVs in one state choosing "
            f"{'in turn, as the solver plays' if decoding == 'sequential' else 'at once'}). "
            f"Validation split ({len(blob['reference'])} instances) at the end: weighted "
            f"AoI ÷ greedy-max-age {last['val_ratio_to_greedy']:.3f}.")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "general",
                    help="report folder; the runs go to OUT/runs/SET/LABEL, the generated "
                         "instances to OUT/instances/SET")
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma list of {', '.join(PARTS)}")
    ap.add_argument("--sets", default=",".join(SETS), help=f"comma list of {', '.join(SETS)}")
    ap.add_argument("--test-count", type=int, default=200, help="uav-mixed test instances")
    ap.add_argument("--ood-count", type=int, default=40, help="uav-ood test instances")
    ap.add_argument("--hard-count", type=int, default=None,
                    help="the first N of instances/hard (default: all)")
    ap.add_argument("--paper-count", type=int, default=None,
                    help="the first N of instances/paper (default: all)")
    ap.add_argument("--subset", type=int, default=SUBSET,
                    help="test instances of `ppo-general 10 s` and `lns`")
    ap.add_argument("--drl-subset", type=int, default=DRL_SUBSET,
                    help="test instances of the per-instance `dqn` and `ppo`")
    ap.add_argument("--jobs", type=int, default=2, help="cells at once (aoibench run --jobs)")
    ap.add_argument("--checkpoint", type=Path, default=None,
                    help="the ppo-general rows' checkpoint (`--option ppo-general.checkpoint`; "
                         "default the shipped one)")
    ap.add_argument("--bound", default="off",
                    help="the runs' --bound: off (default: the tables need none) or seconds")
    ap.add_argument("--fresh", action="store_true",
                    help="delete OUT/runs and OUT/instances first")
    ap.add_argument("--redo", default="",
                    help="solvers whose runs get --force (comma list): every cell again")
    ap.add_argument("--dry-run", action="store_true",
                    help="print the commands the parts would issue; run none")
    add_allow_load(ap)
    args = ap.parse_args()
    args.out = args.out.resolve()
    if args.checkpoint is not None:
        args.checkpoint = args.checkpoint.resolve()
        if not args.checkpoint.is_file():
            ap.error(f"--checkpoint {args.checkpoint}: no such file")
    parts = {p.strip() for p in args.parts.split(",") if p.strip()}
    args.sets = [s.strip() for s in args.sets.split(",") if s.strip()]
    for what, got, known in (("part", parts, PARTS), ("set", set(args.sets), SETS)):
        if set(got) - set(known):
            ap.error(f"unknown {what}(s) {sorted(set(got) - set(known))}; expected "
                     f"{', '.join(known)}")
    if args.jobs < 1:
        ap.error("--jobs must be at least 1")
    runs = parts - {"report"}
    if runs and not args.dry_run:
        start_guard(args)
    if args.fresh and not args.dry_run:
        for sub in ("runs", "instances"):
            shutil.rmtree(args.out / sub, ignore_errors=True)
    files = instance_files(args)
    if runs:
        run_parts(args, runs, files)
    if "report" in parts and not args.dry_run:
        write_report(args, files)


if __name__ == "__main__":
    main()
