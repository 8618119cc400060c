"""What every benchmark script shares: the machine-load guard and the sentence that records it.

Timed figures are only comparable on a quiet machine, so a script refuses to start while the
1-minute load average is above `MAX_LOAD` unless it is given `--allow-load`, and its report
states the load under which its rows were measured.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable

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


def load_line(loads: Iterable[float] | None) -> str:
    """One sentence on the load the rows were measured under."""
    xs = [float(x) for x in (loads if loads is not None else []) if x == x]
    if not xs:
        return "Load average: not recorded."
    hi = max(xs)
    note = ("" if hi <= MAX_LOAD else
            f" Above {MAX_LOAD} (run with --allow-load): seconds, and what budget-limited "
            f"solvers reach in their budget, are lower bounds of what a quiet machine gives.")
    return (f"Load average (1 min) while the rows were measured: median "
            f"{sorted(xs)[len(xs) // 2]:.2f}, max {hi:.2f}.{note}")
