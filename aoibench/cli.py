"""The `aoibench` command line. Exit codes: 0 success, 2 bad input, 1 internal error."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from aoibench.problem import InputError, evaluate, load_instance, read_plan, write_plan
from aoibench.problem.plan import validate_plan

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="aoibench: benchmark planners for multi-UAV AoI trajectory planning (problem P1).",
    pretty_exceptions_enable=False,
)
out = Console()
err = Console(stderr=True)


def _fail(exc: BaseException) -> None:
    if isinstance(exc, InputError):
        err.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        raise typer.Exit(2)
    err.print(f"[bold red]internal error:[/] {type(exc).__name__}: {exc}", highlight=False)
    raise typer.Exit(1)


def _print_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj, default=str) + "\n")


@app.command()
def validate(files: Annotated[list[Path], typer.Argument(help="instance YAML files")]) -> None:
    """Check instance files; print a one-line summary of each."""
    bad = 0
    for f in files:
        try:
            out.print(load_instance(f).summary(), highlight=False, soft_wrap=True)
        except InputError as exc:
            err.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
            bad += 1
    if bad:
        raise typer.Exit(2)


@app.command("evaluate")
def evaluate_cmd(
    instance: Annotated[Path, typer.Argument(help="instance YAML")],
    plan: Annotated[Path, typer.Argument(help="plan JSON (aoibench-plan/1)")],
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
) -> None:
    """Re-simulate a plan and print its scores (SPEC section 5)."""
    try:
        inst = load_instance(instance)
        score = evaluate(inst, read_plan(plan, inst))
    except Exception as exc:  # noqa: BLE001 - mapped to exit codes
        _fail(exc)
    if as_json:
        _print_json(score.to_json())
        return
    out.print(
        f"{inst.name}: weighted_aoi={score.weighted_aoi:.4f} mean_aoi={score.mean_aoi:.4f} "
        f"mean_final_energy={score.mean_final_energy:.2f} overrides={score.overrides} "
        f"out_of_coverage={score.out_of_coverage} clipped={score.clipped}",
        highlight=False,
    )


@app.command()
def solve(
    instance: Annotated[Path, typer.Argument(help="instance YAML")],
    solver: Annotated[str, typer.Option("--solver", "-s", help="solver id (see `solvers`)")],
    seed: Annotated[int, typer.Option(help="seed handed to the solver")] = 0,
    time_limit: Annotated[
        float | None, typer.Option("--time-limit", help="time budget in seconds")
    ] = None,
    plan_path: Annotated[Path | None, typer.Option("--plan", help="where to write the plan")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
) -> None:
    """Run one solver, write its plan and print the score of the re-simulated plan."""
    from aoibench.harness.cell import solve_cell
    from aoibench.solvers.registry import get_solver

    try:
        inst = load_instance(instance)
        get_solver(solver)
        row = solve_cell(inst, solver, seed=seed, time_limit_s=time_limit)
        if "plan" in row and plan_path is not None:
            write_plan(plan_path, validate_plan(inst, row["plan"]))
    except Exception as exc:  # noqa: BLE001
        _fail(exc)
    row.pop("traceback", None)
    result = {k: v for k, v in row.items() if k != "plan"}
    result.update(result.pop("meta", {}))
    if as_json:
        _print_json(result)
    elif "weighted_aoi" in row:
        out.print(
            f"{inst.name} / {solver} (seed {seed}): status={row['status']} "
            f"weighted_aoi={row['weighted_aoi']:.4f} mean_aoi={row['mean_aoi']:.4f} "
            f"mean_final_energy={row['mean_final_energy']:.2f} wall={row['wall_s']:.2f}s",
            highlight=False,
        )
    else:
        out.print(f"{inst.name} / {solver}: status={row['status']} {row['message']}",
                  highlight=False)
    if row["status"] == "error":
        raise typer.Exit(1)


@app.command("solvers")
def solvers_cmd() -> None:
    """List the registered solvers, one line each."""
    from aoibench.solvers.registry import get_solver, solver_targets

    table = Table("id", "summary", "source", box=None)
    for name, target in solver_targets().items():
        try:
            summary = get_solver(name).summary
        except Exception as exc:  # noqa: BLE001 - a broken plugin is listed, not fatal
            summary = f"[red]cannot load: {exc}[/]"
        table.add_row(name, summary, target.split(":")[0])
    out.print(table)


@app.command()
def run(
    files: Annotated[list[Path], typer.Argument(help="instance YAML files")],
    solvers: Annotated[str, typer.Option(help="comma-separated solver ids, or 'all'")] = "all",
    seeds: Annotated[int, typer.Option(help="seeds per (instance, solver)")] = 1,
    time_limit: Annotated[float | None, typer.Option("--time-limit")] = None,
    out_dir: Annotated[Path, typer.Option("--out", help="output folder")] = Path("results"),
) -> None:
    """Run every solver on every instance; write plans and a results table."""
    from aoibench.harness.runner import run_campaign
    from aoibench.solvers.registry import get_solver, solver_names

    try:
        insts = [load_instance(f) for f in files]
        names = solver_names() if solvers == "all" else [s.strip() for s in solvers.split(",")]
        for name in names:
            get_solver(name)
        table = run_campaign(insts, names, seeds=seeds, time_limit_s=time_limit, out=out_dir)
    except Exception as exc:  # noqa: BLE001
        _fail(exc)
    out.print(f"{len(table)} cells -> {out_dir / 'results.csv'}")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
