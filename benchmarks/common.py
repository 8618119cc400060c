"""What every benchmark script shares: the machine-load guard and the sentence that records it.

Timed figures are only comparable on a quiet machine, so a script refuses to start while the
1-minute load average is above `MAX_LOAD` unless it is given `--allow-load`, and its report
states the load under which its rows were measured. Scripts that append rows to a CSV record
the load and whether `--allow-load` was given in each row (`append_csv`, `rows_load_line`).

A script whose figures time a solver runs its cells through the harness: `harness_command`
builds the `aoibench run` command a user would type, `harness_run` issues it (printed first)
and records the load before and after it, `read_results` reads the run's results.csv (with
fields of the cells' meta), and `CONTRACT` / `warm_up_text` state the timing contract with
each solver's warm-up in its output.
"""

from __future__ import annotations

import csv
import os
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MAX_LOAD = 1.5


def machine_load(allow: bool) -> float:
    """The 1-minute load average; exit 2 above `MAX_LOAD` unless `allow`."""
    load = os.getloadavg()[0]
    if load > MAX_LOAD and not allow:
        print(f"load average {load:.2f} is above {MAX_LOAD}: timings would not be comparable; "
              f"wait for a quiet machine or pass --allow-load (the output then says so)",
              file=sys.stderr)
        raise SystemExit(2)
    print(f"load average {load:.2f}" + (" (--allow-load)" if load > MAX_LOAD else ""),
          flush=True)
    return load


def add_allow_load(parser: Any) -> None:
    """The `--allow-load` flag every benchmark script takes (an argparse parser)."""
    parser.add_argument("--allow-load", action="store_true",
                        help=f"run even above a load average of {MAX_LOAD} (the output says so)")


def start_guard(args: Any) -> float:
    """`machine_load(args.allow_load)` at a script's start; with `args.json` the load line goes
    to stderr, so that stdout is JSON only (the JSON records the load)."""
    import contextlib

    quiet = bool(getattr(args, "json", False))
    with contextlib.redirect_stdout(sys.stderr if quiet else sys.stdout):
        return machine_load(args.allow_load)


def load_line(loads: Iterable[float] | None, allowed: bool | None = None) -> str:
    """One sentence on the load the rows were measured under. `allowed`: whether the run was
    given `--allow-load` (None: it is not known, and a load above `MAX_LOAD` is taken to be
    allowed); False with a load above `MAX_LOAD` means the load rose after the check."""
    xs = [float(x) for x in (loads if loads is not None else []) if x == x]
    if not xs:
        return "Load average: not recorded."
    hi = max(xs)
    how = ("the load rose above it after the check at the start" if allowed is False else
           "run with --allow-load")
    note = ("" if hi <= MAX_LOAD else
            f" Above {MAX_LOAD} ({how}): seconds, and what budget-limited "
            f"solvers reach in their budget, are lower bounds of what a quiet machine gives.")
    return (f"Load average (1 min) while the rows were measured: median "
            f"{sorted(xs)[len(xs) // 2]:.2f}, max {hi:.2f}.{note}")


def print_rows_end(rows: list[dict[str, object]], start: float, allowed: bool,
                   as_json: bool) -> None:
    """The end of a script that printed its rows as it went: with `as_json` the rows and the
    load at the start and now as one JSON object, else the load sentence (`load_line`)."""
    import json

    loads = [start, os.getloadavg()[0]]
    if as_json:
        print(json.dumps({"rows": rows, "load_1m": loads, "allow_load": allowed}, indent=1))
    else:
        print(load_line(loads, allowed))


def rows_load_line(rows: Iterable[dict[str, str]], load: str = "load_1m",
                   allow: str = "allow_load") -> str:
    """`load_line` for rows read back from a CSV, told apart by whether they record `allow`:
    rows written before the guard existed ran without it, so for them the sentence says so
    instead of naming `--allow-load`; a row without a load counts as 'load not recorded'."""
    rows = list(rows)
    guarded = [r for r in rows if (r.get(allow) or "") != ""]
    legacy = [r for r in rows if (r.get(allow) or "") == ""]
    parts = []
    if guarded:
        allowed = any(r.get(allow) == "True" for r in guarded)
        parts.append(load_line(_floats(r.get(load) for r in guarded), allowed))
    if legacy:
        xs = _floats(r.get(load) for r in legacy)
        unknown = len(legacy) - len(xs)
        if xs:
            above = sum(x > MAX_LOAD for x in xs)
            parts.append(
                f"{len(xs)} row(s) measured before the benchmark scripts checked the load (no "
                f"`{allow}` recorded): load average (1 min) median {sorted(xs)[len(xs) // 2]:.2f}, "
                f"max {max(xs):.2f}"
                + (f"; {above} above {MAX_LOAD}, whose seconds, and what budget-limited "
                   "solvers reach in their budget, are lower bounds of what a quiet machine "
                   "gives." if above else "."))
        if unknown:
            parts.append(f"{unknown} row(s): load not recorded.")
    return " ".join(parts) if parts else "Load average: not recorded."


def _floats(values: Iterable[object]) -> list[float]:
    out = []
    for v in values:
        try:
            x = float(v)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            continue
        if x == x:
            out.append(x)
    return out


def append_csv(path: Path, rows: list[dict[str, object]], fields: Sequence[str]) -> None:
    """Append `rows` to the CSV at `path` under the header `fields`. A file written before a
    column was added is rewritten first with the full header, its rows' new cells empty, so
    one file never mixes two headers (empty reads back as 'not recorded')."""
    path.parent.mkdir(parents=True, exist_ok=True)
    old: list[dict[str, str]] = []
    rewrite = not path.exists()
    if path.exists():
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            if list(reader.fieldnames or []) != list(fields):
                rewrite, old = True, list(reader)
                extra = set(reader.fieldnames or []) - set(fields)
                if extra:
                    raise SystemExit(f"{path}: columns {sorted(extra)} unknown to this script")
    with path.open("w" if rewrite else "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(fields))
        if rewrite:
            w.writeheader()
            w.writerows(old)
        w.writerows(rows)


# ---------------------------------------------------------------------------------------------
# Driving the harness: a script whose figures time a solver runs its cells with `aoibench run`
# (the timing contract of docs/harness.md: the clock is the `solve()` call on a warm worker,
# warm-up excluded and shown), as a subprocess with the same command a user types.

ROOT = Path(__file__).resolve().parents[1]

#: One sentence of the timing contract, for reports (`{warm}`: `warm_up_text`).
CONTRACT = ("Timing contract (docs/harness.md): a cell's clock starts when its solver's "
            "`solve()` is called on a warm worker and stops when it returns; instance-"
            "independent warm-up (imports, loading a checkpoint) runs once per worker before "
            "any clock and is charged to no cell ({warm}).")


def aoibench_cmd() -> list[str]:
    """The `aoibench` program beside this Python (a virtualenv's console script), else
    `python -m aoibench`."""
    exe = Path(sys.executable).with_name("aoibench")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "aoibench"]


def shown_path(path: Path | str) -> str:
    """A path as a user in the repository root types it: relative when inside it."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(ROOT))
    except ValueError:
        return str(p)


def files_text(files: Sequence[Path]) -> str:
    """The instance files as a user types them: `DIR/*.yaml` for every file of a folder, the
    first k of a generated folder (names that differ in their trailing number only, so any
    locale sorts them alike) as `$(ls DIR/*.yaml | head -k)`, else the files one by one."""
    import re
    import shlex

    files = [Path(f) for f in files]
    folders = {f.resolve().parent for f in files}
    if len(folders) == 1:
        folder = folders.pop()
        every = sorted(folder.glob("*.yaml"))
        glob = f"{shlex.quote(shown_path(folder))}/*.yaml"
        if sorted(f.resolve() for f in files) == [f.resolve() for f in every]:
            return glob
        stems = {re.sub(r"\d+$", "", f.stem) for f in every}
        widths = {len(f.stem) for f in every}
        prefix = [f.resolve() for f in every[:len(files)]] == [f.resolve() for f in files]
        if len(stems) == 1 and len(widths) == 1 and prefix and len(files) > 8:
            return f"$(ls {glob} | head -{len(files)})"
    return " ".join(shlex.quote(shown_path(f)) for f in files)


@dataclass
class HarnessRun:
    """One `aoibench run` a script issued: what it typed, where the cells went, how long it
    took, the 1-minute load average before and after it, and which cells it ran (run.json)."""

    argv: list[str]
    shown: str
    out: Path
    seconds: float = 0.0
    load_start: float = float("nan")
    load_end: float = float("nan")
    ran: list[str] = field(default_factory=list)
    cached: list[str] = field(default_factory=list)
    warm_up: dict[str, Any] = field(default_factory=dict)


def harness_command(files: Sequence[Path], out: Path, solvers: Sequence[str], *,
                    time_limit: float, jobs: int, seeds: int | None = None,
                    options: dict[str, dict[str, Any]] | None = None,
                    force: bool = False, bound: str | None = None) -> HarnessRun:
    """The `aoibench run` command of `files` x `solvers` into `out` (not run yet); `bound`:
    its `--bound` (seconds or `off`; None: the run's default)."""
    import json
    import shlex

    args = ["run", "--solvers", ",".join(solvers), "--time-limit", f"{time_limit:g}"]
    if seeds is not None:
        args += ["--seeds", str(seeds)]
    for solver, opts in (options or {}).items():
        for k, v in opts.items():
            args += ["--option", f"{solver}.{k}={v if isinstance(v, str) else json.dumps(v)}"]
    args += ["--out", shown_path(out), "--no-report", "--jobs", str(jobs)]
    if bound is not None:
        args += ["--bound", bound]
    if force:
        args.append("--force")
    prog = aoibench_cmd()
    shown = " ".join([*map(shlex.quote, [shown_path(prog[0]), *prog[1:], "run"]),
                      files_text(files), *map(shlex.quote, args[1:])])
    return HarnessRun([*prog, "run", *map(str, files), *args[1:]], shown, Path(out))


def record_path(out: Path) -> Path:
    """OUT.json, beside a run's folder: what `harness_run` keeps of the runs into OUT."""
    out = Path(out)
    return out.parent / f"{out.name}.json"


def read_record(out: Path) -> dict[str, Any]:
    """The record of the runs into `out` (`harness_run`): the last command, per cell it ran
    the load before and after (and whether --allow-load was given), and each invocation's
    seconds, cells run and cached, and warm-up; empty when there is none."""
    import json

    path = record_path(out)
    return json.loads(path.read_text()) if path.exists() else {}


def harness_run(run: HarnessRun, env: dict[str, str] | None = None, quiet: bool = False,
                allow_load: bool = False) -> HarnessRun:
    """Issue `run` (printed first) from the repository root; its output goes to this
    process's (stderr with `quiet`, so that a script's stdout stays JSON). Exits with the
    command's status when it fails. Fills in the seconds, the load before and after and the
    cells run.json says it ran, cached and the warm-up it printed, and adds them to the
    record beside the run's folder (`read_record`): a cell found stored keeps the load of
    the run that measured it."""
    import json
    import subprocess
    import time

    where = sys.stderr if quiet else sys.stdout
    print(f"$ {run.shown}", file=where, flush=True)
    run.load_start = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.run(run.argv, cwd=ROOT, env=env, stdout=sys.stderr if quiet else None)
    run.seconds = time.perf_counter() - t0
    run.load_end = os.getloadavg()[0]
    if proc.returncode != 0:
        raise SystemExit(f"aoibench run exited {proc.returncode}: {run.shown}")
    manifest = json.loads((run.out / "run.json").read_text())
    run.ran, run.cached = list(manifest.get("ran", [])), list(manifest.get("cached", []))
    run.warm_up = dict(manifest.get("warm_up") or {})
    rec = read_record(run.out) or {"cells": {}, "invocations": []}
    rec["command"] = run.shown
    for key in run.ran:
        rec["cells"][key] = {"load_start": round(run.load_start, 2),
                             "load_end": round(run.load_end, 2), "allow_load": allow_load}
    rec["invocations"].append({"seconds": round(run.seconds, 1), "ran": len(run.ran),
                               "cached": len(run.cached), "warm_up": run.warm_up})
    record_path(run.out).write_text(json.dumps(rec, indent=1) + "\n")
    return run


def read_results(out: Path, meta: Sequence[str] = ()) -> Any:
    """OUT/results.csv of a run as a DataFrame, with the `meta` fields of each cell file
    (OUT/cells/KEY.json) as columns (None where a cell has none) and the load each cell was
    measured under: `load_start`, `load_end` (the harness's columns where it writes them,
    else the record of `harness_run`; None for a cell no recorded run measured) and
    `allow_load`."""
    import json

    import pandas as pd

    df = pd.read_csv(out / "results.csv", keep_default_na=True)
    if meta:
        values: dict[str, list[Any]] = {k: [] for k in meta}
        for key in df["key"]:
            try:
                m = json.loads((out / "cells" / f"{key}.json").read_text()).get("meta") or {}
            except (OSError, ValueError):
                m = {}
            for k in meta:
                v = m.get(k)
                values[k].append(json.dumps(v) if isinstance(v, (dict, list)) else v)
        for k, v in values.items():
            df[k] = v
    cells = read_record(out).get("cells", {})
    for col in ("load_start", "load_end", "allow_load"):
        if col not in df:
            df[col] = [cells.get(k, {}).get(col) for k in df["key"]]
    for col in ("load_start", "load_end"):
        df[col] = pd.to_numeric(df[col], errors="coerce")
    return df


def warm_up_text(df: Any, manifests: Iterable[dict[str, Any]] = ()) -> str:
    """Each solver's warm-up seconds (the rows' `warmup_s`, median per solver; a solver whose
    rows carry none: the runs' run.json `warm_up`), as `ppo-general 3.1 s · lns 0.0 s`."""
    import statistics

    found: dict[str, list[float]] = {}
    if df is not None and len(df) and "warmup_s" in df:
        for solver, w in zip(df["solver"], df["warmup_s"], strict=True):
            if w == w and w is not None:
                found.setdefault(str(solver), []).append(float(w))
    for m in manifests:
        for label, w in (m or {}).items():
            solver = label.split(" ", 1)[0]
            if solver not in found and isinstance(w, dict) and w.get("seconds") is not None:
                found.setdefault(solver, []).append(float(w["seconds"]))
    if not found:
        return "warm-up: not recorded"
    return "warm-up per worker: " + " · ".join(
        f"{s} {statistics.median(v):.2f} s" for s, v in found.items())
