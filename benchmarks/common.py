"""What every benchmark script shares: the machine-load guard and the sentence that records it.

Timed figures are only comparable on a quiet machine, so a script refuses to start while the
1-minute load average is above `MAX_LOAD` unless it is given `--allow-load`, and its report
states the load under which its rows were measured. Scripts that append rows to a CSV record
the load and whether `--allow-load` was given in each row (`append_csv`, `rows_load_line`).
"""

from __future__ import annotations

import csv
import os
import sys
from collections.abc import Iterable, Sequence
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
