"""First version of the campaign runner: every (instance, solver, seed) cell, sequentially."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd
from rich.progress import Progress

from aoibench.harness.cell import solve_cell
from aoibench.problem import Instance
from aoibench.problem.plan import atomic_write_text

TABLE_COLUMNS = [
    "instance", "solver", "seed", "status", "weighted_aoi", "mean_aoi", "mean_final_energy",
    "wall_s", "time_limit_s", "instance_hash",
]


def run_campaign(
    instances: list[Instance],
    solvers: list[str],
    *,
    seeds: int = 1,
    time_limit_s: float | None = None,
    out: Path,
) -> pd.DataFrame:
    rows: list[dict[str, Any]] = []
    cells = [(i, s, seed) for i in instances for s in solvers for seed in range(seeds)]
    with Progress() as progress:
        task = progress.add_task("cells", total=len(cells))
        for inst, solver, seed in cells:
            progress.update(task, description=f"{inst.name} / {solver} / seed {seed}")
            row = solve_cell(inst, solver, seed=seed, time_limit_s=time_limit_s)
            stem = f"{inst.name}__{solver}__{seed}"
            if "plan" in row:
                atomic_write_text(out / "plans" / f"{stem}.json", json.dumps(row["plan"]) + "\n")
            atomic_write_text(out / "cells" / f"{stem}.json", json.dumps(row, default=str) + "\n")
            rows.append(row)
            progress.advance(task)
    df = pd.DataFrame(rows)
    for col in TABLE_COLUMNS:
        if col not in df:
            df[col] = None
    table = df[TABLE_COLUMNS]
    atomic_write_text(out / "results.csv", table.to_csv(index=False))
    return table
