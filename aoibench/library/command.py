"""`aoibench library ...` and `aoibench leaderboard`: the reference library's commands."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated

import typer

library_app = typer.Typer(
    help="The reference library: fixed sets with best-known plans and certified bounds. "
         "Without a subcommand: list the sets (count, mean certified gap, proven share).",
    invoke_without_command=True, rich_markup_mode="markdown", pretty_exceptions_enable=False)

LibraryDir = Annotated[Path | None, typer.Option(
    "--library-dir", help="folder of the set files (default: $AOIBENCH_LIBRARY, else the "
                          "sets shipped with aoibench)")]


def _cli():
    from aoibench import cli  # the shared consoles and error mapping (no import cycle)

    return cli


def _print_changes(cli, changes) -> None:
    """One line per improvement a merge made (`improve.Change`)."""
    for c in changes:
        old = "none" if c.old is None else f"{c.old:.4f}"
        cli.out.print(f"  {c.instance}: {c.what} {old} -> {c.new:.4f} ({c.by})", highlight=False,
                      soft_wrap=True)


def _check_min_gap(cli, min_gap: float | None) -> None:
    """--min-gap is a ratio best-known / bound: at least 1."""
    if min_gap is not None and not min_gap >= 1:
        raise cli.InputError(f"must be >= 1 (a ratio best-known / bound), not {min_gap}",
                             field="--min-gap")


@library_app.callback()
def library_list(
    ctx: typer.Context,
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    library_dir: LibraryDir = None,
) -> None:
    """List the library's sets; every set is loaded and checked (plans re-simulated, bounds
    below their plans), so a tampered set exits 2 naming it."""
    if ctx.invoked_subcommand is not None:
        return
    from aoibench.library.tables import summaries

    cli = _cli()
    try:
        rows = summaries(library_dir)
    except Exception as exc:  # noqa: BLE001
        cli._fail(exc)
    if as_json:
        from aoibench.library.store import library_dir as where

        cli._print_json({"library": str(where(library_dir)), "sets": rows})
        return

    def pct(x: float) -> str:
        return "–" if math.isnan(x) else f"{x:.1f} %"

    for r in rows:
        cli.out.print(
            f"{r['set']}: {r['instances']} instances, {r['with_best_known']} best-known, "
            f"{r['with_bound']} bounded, {r['proven_optimal']} proven optimal "
            f"({100 * r['proven_share']:.0f} %); certified gap mean "
            f"{pct(r['mean_certified_gap_pct'])}, median {pct(r['median_certified_gap_pct'])}, "
            f"max {pct(r['max_certified_gap_pct'])}",
            highlight=False, soft_wrap=True)
    if not rows:
        cli.out.print("no library set here", highlight=False)


@library_app.command("export")
def library_export(
    set_name: Annotated[str, typer.Argument(metavar="SET", help="library set name")],
    out_dir: Annotated[Path, typer.Option("--out", help="folder to write into")],
    library_dir: LibraryDir = None,
) -> None:
    """Write the set's instance files, each best-known plan as a plan file `aoibench evaluate`
    reads, and `library.csv` (instance, file, plan, best_known, bound, bound_method,
    proven_optimal, solver, budget_s)."""
    from aoibench.library.store import load_set
    from aoibench.library.tables import export_set

    cli = _cli()
    try:
        csv = export_set(load_set(set_name, library_dir), out_dir)
    except Exception as exc:  # noqa: BLE001
        cli._fail(exc)
    cli.out.print(f"{set_name} -> {csv}", highlight=False)


@library_app.command("create")
def library_create(
    set_name: Annotated[str, typer.Argument(metavar="SET", help="name of the new set")],
    files: Annotated[list[Path], typer.Argument(help="instance YAML files")],
    description: Annotated[str, typer.Option(help="one line on what the set is")] = "",
    library_dir: LibraryDir = None,
) -> None:
    """Make a new set of these instances, with nothing known yet (`improve` fills it)."""
    from aoibench.library.improve import new_set
    from aoibench.library.store import LibraryError, save_set, set_path
    from aoibench.problem import load_instance
    from aoibench.problem.schema import name_problem

    cli = _cli()
    try:
        if name_problem(set_name) is not None:
            raise LibraryError(f"{name_problem(set_name)}; got {set_name!r}", field="SET")
        if set_path(set_name, library_dir, must_exist=False).exists():
            raise LibraryError(f"set {set_name!r} exists; `improve` it instead", field="SET")
        s = new_set(set_name, description, [load_instance(f) for f in files])
        save_set(s, library_dir)
    except Exception as exc:  # noqa: BLE001
        cli._fail(exc)
    cli.out.print(f"{set_name}: {len(s.entries)} instances", highlight=False)


@library_app.command("improve")
def library_improve(
    set_name: Annotated[str, typer.Argument(metavar="SET", help="library set name")],
    solvers: Annotated[str | None, typer.Option(
        help="comma-separated solver ids to run on the set (none: only merge --from)")] = None,
    time_limit: Annotated[str, typer.Option(
        "--time-limit", help="seconds per cell; a comma list runs one cell per budget, and "
                             "each budget's best is kept")] = "10",
    seeds: Annotated[int, typer.Option(help="seeds per (instance, solver)")] = 1,
    out_dir: Annotated[Path | None, typer.Option(
        "--out", help="results folder of the run (default results/library-SET; resumable)")
    ] = None,
    from_dirs: Annotated[list[Path] | None, typer.Option(
        "--from", help="also merge this results folder of `aoibench run` (repeatable)")
    ] = None,
    executor: Annotated[str, typer.Option(help="local or ray")] = "local",
    address: Annotated[str | None, typer.Option(help="Ray cluster address")] = None,
    jobs: Annotated[int | None, typer.Option(help="cells at once")] = None,
    bound: Annotated[str | None, typer.Option(
        "--bound", metavar="SECONDS|off", help="the fleet bound's budget per instance, as "
                                               "`run --bound` (a candidate bound)")] = None,
    option: Annotated[list[str] | None, typer.Option(
        "--option", help="solver option SOLVER.KEY=VALUE (repeatable)")] = None,
    memory_limit: Annotated[int, typer.Option("--memory-limit", help="MB per cell")] = 4096,
    subset: Annotated[int | None, typer.Option(
        help="run only the first N instances of the set (e.g. a fixed subset for long "
             "budgets); the others are kept as they are")] = None,
    skip: Annotated[int, typer.Option(
        help="leave out the first N instances (with --subset: of those after them), e.g. "
             "the rest of a set whose first N had longer budgets")] = 0,
    min_gap: Annotated[float | None, typer.Option(
        "--min-gap", help="only the instances whose best-known / bound is above this ratio, "
        "after --skip and --subset (e.g. 1.3: spend the clock where the certified gap is)")
    ] = None,
    library_dir: LibraryDir = None,
) -> None:
    """Run solvers on a set through the harness (every plan re-simulated) and keep what is
    better: a best-known plan is replaced only by a better one, a bound only by a higher valid
    one; proven optima come from exact solvers. A run that finds nothing better changes no
    byte. Resumable (the run's cells are reused), and runs on Ray like `run`."""
    from aoibench.harness import options as D
    from aoibench.harness.cells import load_sources
    from aoibench.harness.options import parse_options
    from aoibench.harness.runner import RunOptions, run_campaign
    from aoibench.library.improve import above_gap, merge_cells, read_folder, write_sources
    from aoibench.library.store import load_set, update_set

    cli = _cli()
    try:
        s = load_set(set_name, library_dir)
        folders = list(from_dirs or [])
        if solvers:
            names = [x.strip() for x in solvers.split(",") if x.strip()]
            out = out_dir or Path("results") / f"library-{set_name}"
            opts = RunOptions(seeds=seeds, time_limits_s=D.parse_time_limits(time_limit),
                              executor=executor, jobs=jobs, address=address,
                              memory_mb=memory_limit, options=parse_options(option or [], names),
                              bound=D.parse_bound(bound))
            if subset is not None and subset < 1:
                raise cli.InputError(f"must be >= 1, got {subset}", field="--subset")
            if not 0 <= skip < len(s.entries):
                raise cli.InputError(f"must be in 0..{len(s.entries) - 1}, got {skip}",
                                     field="--skip")
            _check_min_gap(cli, min_gap)
            rest = list(s.entries[skip:])
            part = s.with_entries(above_gap(rest if subset is None else rest[:subset], min_gap))
            if part.entries:
                insts = load_sources(write_sources(part, out / "library" / set_name))
                run_campaign(insts, names, opts, out=out, console=cli.err)
                folders.append(out)
            else:  # every gap is already closed below the ratio: nothing to run
                cli.err.print(f"{set_name}: no instance above --min-gap {min_gap}")
        if not folders and not solvers:
            raise cli.InputError("nothing to do: give --solvers or --from", field="--solvers")
        read = [read_folder(folder, s) for folder in folders]

        def merge_all(x):
            found = []
            for cells, bounds in read:
                x, more = merge_cells(x, cells, bounds)
                found += more
            return x, found

        changes, wrote = update_set(set_name, merge_all, library_dir)
    except Exception as exc:  # noqa: BLE001
        cli._fail(exc)
    _print_changes(cli, changes)
    cli.out.print(f"{set_name}: {len(changes)} improvements; "
                  f"{'written' if wrote else 'unchanged (no byte written)'}", highlight=False)


BOUND_METHODS = ("all", "fleet", "pair", "window", "coupled")


@library_app.command("bound")
def library_bound(
    set_name: Annotated[str, typer.Argument(metavar="SET", help="library set name")],
    time_limit: Annotated[float, typer.Option(
        "--time-limit", help="wall seconds of each instance's bound (its own clock)")] = 60.0,
    steps: Annotated[int, typer.Option(help="cap of the fleet bound's subgradient steps "
                                            "(the window and coupled methods have their own "
                                            "caps)")] = 20000,
    jobs: Annotated[int, typer.Option(help="instances at once")] = 2,
    subset: Annotated[int | None, typer.Option(help="only the first N instances")] = None,
    min_gap: Annotated[float | None, typer.Option(
        "--min-gap", help="only the instances whose best-known / bound is above this ratio "
        "(e.g. 1.1: spend the clock where the certified gap is)")] = None,
    method: Annotated[str, typer.Option(
        help="all: relaxation R and the fleet bound, and the pair bound where one UAV flies; "
             "fleet: R and the fleet bound; pair: the pair bound, one-UAV instances only; "
             "window: the fleet bound with window cuts that keep travel, any fleet; "
             "coupled: the pair bound with the pairs' walks tied together, one-UAV instances "
             "only")
    ] = "all",
    library_dir: LibraryDir = None,
) -> None:
    """Compute each instance's lower bound (relaxation R and the fleet bound, and with one UAV
    the pair bound, each instance on its own clock) and keep it where it is higher than the
    set's; a bound above a known plan is refused. Then the set is certified (`library
    certify`). Nothing better: no byte written."""
    from aoibench.library.improve import certify, compute_set_bounds, merge_cells
    from aoibench.library.store import load_set, update_set

    cli = _cli()
    try:
        if not time_limit > 0 or steps < 1 or jobs < 1:
            raise cli.InputError("--time-limit, --steps and --jobs must be positive",
                                 field="--time-limit")
        _check_min_gap(cli, min_gap)
        if method not in BOUND_METHODS:
            raise cli.InputError(f"must be one of {', '.join(BOUND_METHODS)}, not {method!r}",
                                 field="--method")
        s = load_set(set_name, library_dir)
        bounds = compute_set_bounds(s, time_limit, steps, jobs, subset, method, min_gap)

        def merge_and_certify(x):
            x, found = merge_cells(x, [], bounds)
            x, more = certify(x)
            return x, found + more

        changes, wrote = update_set(set_name, merge_and_certify, library_dir)
    except Exception as exc:  # noqa: BLE001
        cli._fail(exc)
    _print_changes(cli, changes)
    cli.out.print(f"{set_name}: {len(changes)} bounds raised; "
                  f"{'written' if wrote else 'unchanged (no byte written)'}", highlight=False)


@library_app.command("polish")
def library_polish(
    set_name: Annotated[str, typer.Argument(metavar="SET", help="library set name")],
    time_limit: Annotated[float, typer.Option(
        "--time-limit", help="wall seconds of each instance's MILP (its own clock)")] = 20.0,
    jobs: Annotated[int, typer.Option(help="instances at once")] = 2,
    subset: Annotated[int | None, typer.Option(help="only the first N instances")] = None,
    min_gap: Annotated[float | None, typer.Option(
        "--min-gap", help="only the instances whose best-known / bound is above this ratio")
    ] = None,
    library_dir: LibraryDir = None,
) -> None:
    """Re-optimise the schedule of every best-known plan with its paths fixed: the exact
    schedule of those paths, a MILP on HiGHS (aoibench.solvers.exactschedule), warm-started
    from the plan's own. A plan is replaced only where the new schedule re-simulates better;
    its provenance becomes SOLVER+exact-schedule. Nothing better: no byte written."""
    from aoibench.library.improve import exact_schedules, merge_schedules
    from aoibench.library.store import load_set, update_set

    cli = _cli()
    try:
        for field, value in (("--time-limit", time_limit), ("--jobs", jobs),
                             ("--subset", 1 if subset is None else subset)):
            if not value > 0:
                raise cli.InputError(f"must be positive, not {value}", field=field)
        _check_min_gap(cli, min_gap)
        found = exact_schedules(load_set(set_name, library_dir), time_limit, jobs, subset,
                                min_gap)
        changes, wrote = update_set(set_name, lambda x: merge_schedules(x, found, time_limit),
                                    library_dir)
    except Exception as exc:  # noqa: BLE001
        cli._fail(exc)
    _print_changes(cli, changes)
    cli.out.print(f"{set_name}: {len(changes)} plans improved; "
                  f"{'written' if wrote else 'unchanged (no byte written)'}", highlight=False)


@library_app.command("certify")
def library_certify(
    set_name: Annotated[str, typer.Argument(metavar="SET", help="library set name")],
    library_dir: LibraryDir = None,
) -> None:
    """Round every bound of the set up to the score lattice (with integer weights T times
    every score is an integer, so ceil(T bound) / T is a bound too) and mark proven optimal
    the instances whose rounded bound reaches the best-known plan (a proof:
    aoibench.problem.lattice). Already certified: no byte written."""
    from aoibench.library.improve import certify
    from aoibench.library.store import update_set

    cli = _cli()
    try:
        changes, wrote = update_set(set_name, certify, library_dir)
    except Exception as exc:  # noqa: BLE001
        cli._fail(exc)
    _print_changes(cli, changes)
    cli.out.print(f"{set_name}: {len(changes)} bounds rounded up or proven; "
                  f"{'written' if wrote else 'unchanged (no byte written)'}", highlight=False)


def leaderboard_cmd(
    results: Annotated[list[Path], typer.Argument(help="results folders of `aoibench run`")],
    library: Annotated[str, typer.Option("--library", metavar="SET",
                                         help="library set to measure the gaps against")],
    as_json: Annotated[bool, typer.Option("--json", help="print JSON rows")] = False,
    out_file: Annotated[Path | None, typer.Option(
        "--out", help="also write the Markdown tables to this file")] = None,
    library_dir: LibraryDir = None,
) -> None:
    """Gap to the best-known solution and to the certified bound per solver, one table per time
    limit: mean and IQM gap (95% bootstrap over instances), wins and mean rank by the reports'
    ranking rule, seconds. Every cell is re-simulated as it is read."""
    import pandas as pd

    from aoibench.fileio import atomic_write_text
    from aoibench.library.store import load_set
    from aoibench.library.tables import leaderboard, leaderboard_markdown
    from aoibench.report.data import load_results

    cli = _cli()
    try:
        s = load_set(library, library_dir)
        table = pd.concat([load_results(r).table for r in results], ignore_index=True)
        lb = leaderboard(table, s)
        text = leaderboard_markdown(lb, library)
        if out_file is not None:
            atomic_write_text(out_file, text + "\n")
    except Exception as exc:  # noqa: BLE001
        cli._fail(exc)
    if as_json:
        cli._print_json(json.loads(lb.to_json(orient="records")))
        return
    cli.out.print(text, highlight=False, soft_wrap=True, markup=False)
