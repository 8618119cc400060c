"""The `aoibench` command line. Exit codes: 0 success, 2 bad input, 1 internal error."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from aoibench.harness import options as D
from aoibench.problem import InputError, evaluate, load_instance, read_plan, write_plan
from aoibench.problem.plan import validate_plan

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="aoibench: benchmark planners for multi-UAV AoI trajectory planning (problem P1).",
    pretty_exceptions_enable=False,
    # Markdown: a docstring's hard-wrapped lines join into paragraphs (the rich mode keeps
    # every line break, so the help broke its sentences mid-line).
    rich_markup_mode="markdown",
)
out = Console()
err = Console(stderr=True)


def _fail(exc: BaseException) -> None:
    if isinstance(exc, InputError):
        err.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
        raise typer.Exit(2)
    err.print(f"[bold red]internal error:[/] {type(exc).__name__}: {escape(str(exc))}",
              highlight=False)
    raise typer.Exit(1)


def _print_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj, default=str) + "\n")


@app.command()
def validate(files: Annotated[list[Path], typer.Argument(help="instance YAML files")]) -> None:
    """Check instance files; print a one-line summary of each, and a warning line for each
    device no UAV can ever serve (beyond every battery or the horizon: still a valid
    instance, exit 0)."""
    from aoibench.problem.reach import unreachable_devices

    bad = 0
    for f in files:
        try:
            inst = load_instance(f)
            out.print(inst.summary(), highlight=False, soft_wrap=True)
            for _, why in unreachable_devices(inst):
                out.print(f"warning: {inst.name}: {why}", highlight=False, soft_wrap=True)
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
    """Re-simulate a plan and print its scores (docs/problem.md §5)."""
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


SolverOptions = Annotated[
    list[str] | None,
    typer.Option("--option", help="solver option SOLVER.KEY=VALUE (repeatable)"),
]
MemoryLimit = Annotated[
    int, typer.Option("--memory-limit", help="address-space limit in MB (0: none)")
]
SolverFiles = Annotated[
    list[Path] | None,
    typer.Option("--solver-file", help="a Python file defining one Solver subclass, used "
                                       "without packaging (repeatable)"),
]


def _load_solver_files(files: list[Path] | None) -> list[str]:
    """Register the solver of each `--solver-file`; their ids, in order."""
    from aoibench.solvers.registry import load_solver_file

    return [load_solver_file(f).name for f in files or []]


@app.command()
def solve(
    instance: Annotated[Path, typer.Argument(help="instance YAML")],
    solver: Annotated[
        str | None, typer.Option("--solver", "-s", help="solver id (see `solvers`); may be "
                                                        "left out with one --solver-file")
    ] = None,
    seed: Annotated[int, typer.Option(help="seed handed to the solver")] = 0,
    time_limit: Annotated[
        float | None, typer.Option("--time-limit", help="time budget in seconds; a solver "
                                                        "still running at the limit plus "
                                                        "--grace is stopped (timeout)")
    ] = None,
    plan_path: Annotated[
        Path | None, typer.Option("--plan", help="where to write the plan")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    solver_file: SolverFiles = None,
    option: SolverOptions = None,
    memory_limit: MemoryLimit = D.DEFAULT_MEMORY_MB,
    grace: Annotated[
        float, typer.Option(help="seconds past the time limit before the solver is stopped")
    ] = D.DEFAULT_GRACE_S,
) -> None:
    """Run one solver as a run cell (own process, time and memory limit), write its plan and
    print the score of the re-simulated plan. Exit 1 when it fails (error, timeout, killed;
    not for n/a)."""
    from dataclasses import replace

    from aoibench.harness.boundcache import BoundCache
    from aoibench.harness.cell import check_row
    from aoibench.harness.cells import load_sources, plan_cells
    from aoibench.harness.isolate import run_isolated
    from aoibench.harness.lowerbound import RUN_BOUND, BoundBook
    from aoibench.harness.options import parse_options
    from aoibench.harness.row import CellRow
    from aoibench.solvers.base import PLAN_STATUSES

    try:
        solver = _one_solver(solver, _load_solver_files(solver_file), "--solver")
        _known_solvers([solver], "--solver")
        if time_limit is not None and not time_limit > 0:
            raise InputError(f"must be > 0, not {time_limit}", field="--time-limit")
        sources = load_sources([instance])
        inst = sources[0][0]
        (cell,) = plan_cells(sources, [solver], seeds=1, time_limit_s=time_limit,
                             options=parse_options(option or [], [solver]))
        _refuse_oversize(cell.solver, cell.config, inst, memory_limit)
        raw = run_isolated(replace(cell, seed=seed).to_json(), memory_mb=memory_limit,
                           grace_s=grace)
        # The same reading of the child's answer as a run's (a deadline kill is `overtime`).
        cell_row = CellRow.from_worker({"instance": inst.name, "instance_hash": inst.hash,
                                        "time_limit_s": time_limit, **raw}, time_limit)
        # the run's bound, from the bound cache when a run (or an earlier solve) computed it
        row = check_row(inst, cell_row, BoundBook(None, RUN_BOUND, BoundCache())).to_json()
        if "plan" in row and plan_path is not None:
            write_plan(plan_path, validate_plan(inst, row["plan"]))
    except Exception as exc:  # noqa: BLE001
        _fail(exc)
    # the plans of the anytime points stay in the cell (`aoibench run` keeps them for verify);
    # the traceback of a crash stays in the JSON (the cell's own, from its process)
    result = {k: v for k, v in row.items() if k not in ("plan", "anytime_plans",
                                                        "anytime_plan")}
    result.update(result.pop("meta", {}))
    for w in row.get("warnings", ()):  # e.g. anytime points without plans, dropped
        err.print(f"warning: {w}", highlight=False, soft_wrap=True)
    if as_json:
        _print_json(result)
    elif "weighted_aoi" in row:
        out.print(
            f"{inst.name} / {solver} (seed {seed}): status={row['status']} "
            f"weighted_aoi={row['weighted_aoi']:.4f} mean_aoi={row['mean_aoi']:.4f} "
            f"mean_final_energy={row['mean_final_energy']:.2f} wall={row['wall_s']:.2f}s",
            highlight=False,
        )
        if row.get("best_bound") is not None:  # what the solve spent its bound's seconds on
            budget = row.get("bound_budget") or {}
            gap = row.get("certified_gap")
            out.print(f"  lower bound: weighted_aoi >= {row['best_bound']:.4f} "
                      f"({row.get('bound_method', '?')}, budget {budget.get('seconds', '?')} s "
                      f"/ {budget.get('iters', '?')} steps); certified gap "
                      + ("—" if gap is None else f"{gap:.4f}")
                      + (f"; {row['bound_note']}" if row.get("bound_note") else ""),
                      highlight=False, soft_wrap=True)
    else:
        out.print(f"{inst.name} / {solver}: status={row['status']} {row.get('message', '')}",
                  highlight=False, soft_wrap=True)
    if not as_json and row.get("traceback"):
        err.print(row["traceback"].rstrip(), highlight=False, soft_wrap=True, markup=False)
    # error, overtime (stopped at the deadline), killed; `n/a` is an answer, not a failure.
    if row["status"] != "n/a" and (row["status"] not in PLAN_STATUSES or "plan" not in row):
        raise typer.Exit(1)


def _refuse_oversize(name: str, config: dict[str, Any], inst: Any, memory_mb: int) -> None:
    """InputError (exit 2) when the solver's memory estimate for `inst` is over the cell limit:
    an instance too large is bad input, refused with its size before any process starts."""
    from aoibench.solvers.base import memory_refusal
    from aoibench.solvers.registry import make_solver

    why = memory_refusal(make_solver(name, **config), inst, memory_mb)
    if why is not None:
        raise InputError(why, field="--memory-limit")


def _known_solvers(names: list[str], flag: str) -> None:
    """InputError naming `flag`, the one the user typed, for an unknown or refused id."""
    from aoibench.solvers.registry import get_solver

    for name in names:
        try:
            get_solver(name)
        except InputError as exc:
            raise InputError(exc.detail, source=exc.source, field=flag) from None


def _one_solver(name: str | None, from_files: list[str], field: str) -> str:
    """The solver a command runs: `name`, or the one solver of the --solver-file given."""
    if name:
        return name
    if len(from_files) == 1:
        return from_files[0]
    raise InputError("name the solver, or give exactly one --solver-file", field=field)


@app.command("check")
def check_cmd(
    args: Annotated[
        list[str] | None,
        typer.Argument(help="SOLVER [INSTANCE...]: a solver id and instance YAML files (small "
                            "built-in instances when none); with --solver-file the id may be "
                            "left out", show_default=False, metavar="SOLVER [INSTANCE...]"),
    ] = None,
    solver_file: SolverFiles = None,
    seed: Annotated[int, typer.Option(help="seed handed to the solver")] = 0,
    time_limit: Annotated[
        float, typer.Option("--time-limit", help="seconds per solve; enforced")
    ] = D.DEFAULT_CHECK_TIME_LIMIT_S,
    grace: Annotated[
        float, typer.Option(help="seconds past the time limit (plus 10%) before a solve is "
                                 "stopped; a solve that returns more than 10% + 1 s late "
                                 "fails either way")
    ] = D.DEFAULT_CHECK_GRACE_S,
    option: SolverOptions = None,
    memory_limit: MemoryLimit = D.DEFAULT_MEMORY_MB,
) -> None:
    """Check that a solver follows the interface: id, summary and family; on each instance,
    in its own process, a valid plan of the right shape within the time limit, no score of its
    own in meta, a valid anytime trace, and the same plan again for the same seed when it says
    it is deterministic. Exit 0 when every check passes, 1 listing the failures, 2 bad input."""
    from aoibench.harness.cells import load_sources
    from aoibench.harness.check import conformance, default_instances
    from aoibench.harness.options import parse_options

    args = list(args or [])
    try:
        from_files = _load_solver_files(solver_file)
        if from_files and (not args or args[0] not in from_files):
            name = _one_solver(None, from_files, "SOLVER")
        elif args:
            name = args.pop(0)
        else:
            raise InputError("name the solver to check, or give --solver-file", field="SOLVER")
        if not time_limit > 0:
            raise InputError(f"must be > 0, not {time_limit}", field="--time-limit")
        _known_solvers([name], "SOLVER")
        insts = load_sources([Path(a) for a in args]) if args else default_instances()
        rep = conformance(name, insts, seed=seed, time_limit_s=time_limit,
                          options=parse_options(option or [], [name]).get(name, {}),
                          memory_mb=memory_limit, grace_s=grace,
                          on_line=lambda line: out.print(escape(line), highlight=False,
                                                         soft_wrap=True))
    except Exception as exc:  # noqa: BLE001
        _fail(exc)
    if rep.failures:
        err.print(f"[bold red]{name}: {len(rep.failures)} check(s) failed[/]", highlight=False)
        for f in rep.failures:
            err.print(f"  - {escape(f)}", highlight=False, soft_wrap=True)
        raise typer.Exit(1)
    out.print(f"{name}: every check passed on {rep.checked} instance(s)", highlight=False)


@app.command("solvers")
def solvers_cmd(solver_file: SolverFiles = None) -> None:
    """List the registered solvers, one line each: id, family, summary, module. A solver that
    leaves `family` unset is listed as "unset" (the report never counts it as classical)."""
    from aoibench.solvers.base import family_of_solver
    from aoibench.solvers.registry import get_solver, id_problem, solver_targets

    try:
        _load_solver_files(solver_file)
    except Exception as exc:  # noqa: BLE001
        _fail(exc)
    targets = solver_targets()
    width = max(len(n) for n in targets if id_problem(n) is None) + 2
    for name, target in targets.items():
        problem = id_problem(name)
        family = ""
        try:
            if problem is not None:  # shown as repr: a refused id may hold anything
                name, summary = repr(name[:80]), f"refused, cannot run: {problem}"
            else:
                cls = get_solver(name)
                summary, family = cls.summary, family_of_solver(cls)
        except Exception as exc:  # noqa: BLE001 - a broken plugin is listed, not fatal
            summary = f"cannot load: {exc}"
        family = family or "unknown"
        out.print(f"{escape(f'{name:<{width}}')}{escape(f'{family:<11}')}{escape(summary)}  "
                  f"[dim]({escape(target.rsplit(':', 1)[0])})[/]", highlight=False,
                  soft_wrap=True)


@app.command()
def run(
    files: Annotated[list[Path] | None, typer.Argument(help="instance YAML files")] = None,
    solvers: Annotated[
        str, typer.Option(help="comma-separated solver ids, or 'all' (those that do not apply "
                               "to an instance are recorded n/a at no cost)")
    ] = D.ALL_SOLVERS,
    seeds: Annotated[
        int, typer.Option(help="seeds per (instance, solver); solvers that ignore seeds run 0")
    ] = D.DEFAULT_SEEDS,
    time_limit: Annotated[
        str, typer.Option("--time-limit", help="seconds per cell, handed to each solver; a "
                                               "comma list (10,60,300) runs one cell per budget")
    ] = D.DEFAULT_TIME_LIMIT,
    out_dir: Annotated[Path, typer.Option("--out", help="output folder")] = Path(D.DEFAULT_OUT),
    executor: Annotated[str, typer.Option(help="local (process pool) or ray")] = D.DEFAULT_EXECUTOR,
    address: Annotated[
        str | None, typer.Option(help="Ray cluster address (default: start a local Ray)")
    ] = None,
    jobs: Annotated[
        int | None, typer.Option(help="cells at once (default: 2, or 1 on a one-core machine)")
    ] = None,
    force: Annotated[bool, typer.Option(help="redo cells that are already stored")] = False,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="list the cells to run and the cached ones; run none")
    ] = False,
    memory_limit: Annotated[
        int, typer.Option("--memory-limit", help="address-space limit per cell in MB (0: none)")
    ] = D.DEFAULT_MEMORY_MB,
    grace: Annotated[
        float, typer.Option(help="seconds past the time limit before a cell is killed")
    ] = D.DEFAULT_GRACE_S,
    report: Annotated[
        bool, typer.Option(help="write the report into OUT/report/ at the end")
    ] = True,
    option: SolverOptions = None,
    wait: Annotated[
        bool, typer.Option("--wait", help="wait for another run on OUT to finish (else exit 2)")
    ] = False,
    fail_on: Annotated[
        str | None, typer.Option("--fail-on", help="comma-separated cell statuses (error, "
                                                   "timeout, killed, n/a, ...): exit 1 when "
                                                   "any cell of the run ends in one")
    ] = None,
    solver_file: SolverFiles = None,
    bound: Annotated[
        str | None, typer.Option(
            "--bound", metavar="SECONDS|off",
            help="wall seconds of each instance's lower bound (the fleet bound's budget, under "
                 "the cap of subgradient steps; default 20, AOIBENCH_BOUND=SECONDS,STEPS sets "
                 "both), computed before the cells and cached in $AOIBENCH_CACHE/bounds for "
                 "every results folder; 'off': no bound, so no certified gap and no bound "
                 "check")
    ] = None,
    library: Annotated[
        str | None, typer.Option(
            "--library", metavar="SET",
            help="also run every instance of this reference-library set (`aoibench library` "
                 "lists them; written to OUT/library/SET/); rows get their gaps to its "
                 "best-known plans and bounds")
    ] = None,
) -> None:
    """Run every (instance, solver, budget, seed) cell, each in its own process; resumable.

    Finished cells are stored under OUT/cells/ and reused by the next run with the same
    arguments once they check out against their plans (only missing or stale cells run); the
    table is OUT/results.parquet and .csv. The solver of each --solver-file runs too (it is
    added to --solvers). At most --jobs processes are busy at once: the missing lower bounds
    are computed first, then the cells, each checked in its own slot.
    """
    from aoibench.harness.cells import load_sources
    from aoibench.harness.options import parse_fail_on, parse_options
    from aoibench.harness.runner import RunOptions, prepare, run_campaign
    from aoibench.solvers.registry import solver_names

    try:
        fail_statuses = parse_fail_on(fail_on)
        from_files = _load_solver_files(solver_file)
        names = solver_names() if solvers == D.ALL_SOLVERS else [
            s.strip() for s in solvers.split(",") if s.strip()
        ]
        names += [n for n in from_files if n not in names]
        _known_solvers(names, "--solvers")
        opts = RunOptions(seeds=seeds, time_limits_s=D.parse_time_limits(time_limit),
                          executor=executor, jobs=jobs, address=address, force=force,
                          memory_mb=memory_limit, grace_s=grace,
                          options=parse_options(option or [], names), wait=wait,
                          bound=D.parse_bound(bound))
        files = list(files or [])
        if library is not None:
            from aoibench.library.improve import write_sources
            from aoibench.library.store import load_set

            files += write_sources(load_set(library), out_dir / "library" / library)
        if not files:
            raise InputError("give instance files or --library SET", field="FILES")
        insts = load_sources(files)
        plan = prepare(insts, names, opts, out_dir)
    except Exception as exc:  # noqa: BLE001
        _fail(exc)
    if dry_run:
        _print_dry_run(plan)
        return
    import signal

    def _terminate(signum: int, frame: object) -> None:
        raise KeyboardInterrupt  # SIGTERM stops a run like Ctrl-C: children killed, cells kept

    signal.signal(signal.SIGTERM, _terminate)
    try:
        df = run_campaign(insts, names, opts, out=out_dir, console=err, plan=plan)
    except KeyboardInterrupt:
        err.print("interrupted: finished cells are stored; run again to do the rest")
        raise typer.Exit(130) from None
    except Exception as exc:  # noqa: BLE001
        _fail(exc)
    counts = df["status"].value_counts().to_dict()
    stale = f", {len(plan.stale)} stale run again" if plan.stale else ""
    out.print(
        f"{len(plan.todo)} cells run{stale}, {len(plan.cached)} cached -> "
        f"{out_dir / 'results.parquet'} "
        f"({', '.join(f'{k}: {v}' for k, v in sorted(counts.items()))})",
        highlight=False, soft_wrap=True,
    )
    if report:
        _write_report(out_dir, out_dir / "report")
    _print_failed_cells(df, out_dir)
    failed = df[df["status"].isin(fail_statuses)]
    if len(failed):
        for _, r in failed.iterrows():
            err.print(f"[bold red]{escape(str(r['status']))}[/] {escape(str(r['instance']))} / "
                      f"{escape(str(r['solver']))} / seed {r['seed']}: "
                      f"{escape(str(r.get('message', '')))}", highlight=False, soft_wrap=True)
        err.print(f"[bold red]--fail-on {','.join(fail_statuses)}:[/] {len(failed)} of "
                  f"{len(df)} cells ended so", highlight=False)
        raise typer.Exit(1)


def _print_failed_cells(df: Any, out_dir: Path) -> None:
    """The run's last lines: each cell that failed (error, overtime, killed) with its message
    and the cell file that holds its traceback, so a failure is found without searching."""
    from aoibench.harness.store import cell_path, read_cell
    from aoibench.solvers.base import FAILED_STATUSES

    failed = df[df["status"].isin(FAILED_STATUSES)]
    if not len(failed):
        return
    err.print(f"[bold red]{len(failed)} failed cell(s):[/]", highlight=False)
    for _, r in failed.iterrows():
        key = str(r["key"])
        cell = read_cell(out_dir, key) or {}
        where = (f"traceback in {cell_path(out_dir, key)} (field traceback)"
                 if cell.get("traceback") else f"cell {cell_path(out_dir, key)}")
        err.print(f"  {escape(str(r['status']))} {escape(str(r['instance']))} / "
                  f"{escape(str(r['solver']))} / seed {r['seed']}: "
                  f"{escape(str(r.get('message', ''))[:200])}; {escape(where)}",
                  highlight=False, soft_wrap=True)


def _print_dry_run(plan: Any) -> None:
    table = Table("cell", "instance", "solver", "budget", "seed", "state", box=None)
    cached = {c.key for c in plan.cached}
    stale = {c.key for c, _ in plan.stale}
    for c in plan.cells:
        state = "cached" if c.key in cached else "stale" if c.key in stale else "to run"
        table.add_row(c.key, c.instance_name, c.solver, f"{c.time_limit_s:g}s"
                      if c.time_limit_s is not None else "none", str(c.seed), state)
    out.print(table)
    stale_note = f" ({len(plan.stale)} of those to run are stale)" if plan.stale else ""
    out.print(f"{len(plan.todo)} to run, {len(plan.cached)} cached, "
              f"{len(plan.cells)} cells in all{stale_note}", highlight=False, soft_wrap=True)


@app.command("verify")
def verify_cmd(
    results: Annotated[Path, typer.Argument(help="output folder of `aoibench run`")],
) -> None:
    """Re-validate and re-simulate every stored cell (and the table's rows against them).

    Exit 0 when everything checks out, 1 listing each mismatch, 2 when RESULTS is not a
    results folder.
    """
    from aoibench.harness.store import check_folder

    try:
        n, bad = check_folder(results)
    except Exception as exc:  # noqa: BLE001
        _fail(exc)
    for where, why in bad:
        err.print(f"[bold red]mismatch:[/] {where}: {why}", highlight=False, soft_wrap=True)
    out.print(f"{results}: {n} cells checked, {len(bad)} mismatch(es)", highlight=False,
              soft_wrap=True)
    if bad:
        raise typer.Exit(1)


def _write_report(results: Path, dest: Path, maps: list[str] | None = None) -> None:
    from aoibench.report import make_report

    try:
        files = make_report(results, dest, maps=maps)
    except Exception as exc:  # noqa: BLE001
        _fail(exc)
    out.print("report: " + ", ".join(str(f) for f in files), highlight=False)


@app.command("report")
def report_cmd(
    results: Annotated[Path, typer.Argument(help="output folder of `aoibench run`")],
    out_dir: Annotated[
        Path | None, typer.Option("--out", help="report folder (default RESULTS/report)")
    ] = None,
    maps: Annotated[
        str | None, typer.Option(help="comma-separated instances to draw trajectory maps of")
    ] = None,
    solver_file: SolverFiles = None,
) -> None:
    """Write the Markdown, HTML and PDF comparison report of a results folder. The report
    groups solvers by their `family`; give the --solver-file of a run's file solvers so that
    theirs is known (else they are grouped as "unknown")."""
    try:
        _load_solver_files(solver_file)
    except Exception as exc:  # noqa: BLE001
        _fail(exc)
    names = [m.strip() for m in maps.split(",") if m.strip()] if maps else None
    _write_report(results, out_dir or results / "report", names)


def greedy_max_age_score(inst: Any) -> float:
    """The generalising PPO's validation yardstick: greedy-max-age's re-simulated weighted AoI."""
    from aoibench.solvers.greedy import GreedyMaxAge

    return float(evaluate(inst, GreedyMaxAge().solve(inst).plan).weighted_aoi)


@app.command()
def train(
    instance: Annotated[Path | None, typer.Argument(
        help="instance YAML (omit with --distribution)")] = None,
    distribution: Annotated[Path | None, typer.Option(
        help="train the generalising policy over this distribution file (or a shipped name: "
             "uav-mixed)")] = None,
    steps: Annotated[
        int | None, typer.Option(help="environment transitions to train for (> 0)")
    ] = None,
    seed: Annotated[int, typer.Option(help="seed of the weights and of exploration")] = 0,
    out_path: Annotated[
        Path | None, typer.Option("--out", help="checkpoint path (default NAME-dqn-sSEED.pt)")
    ] = None,
    device: Annotated[str, typer.Option(help="torch device: cpu, cuda or cuda:N")] = "cpu",
    time_limit: Annotated[
        float | None,
        typer.Option("--time-limit", help="stop training after this many seconds (> 0)"),
    ] = None,
    head: Annotated[
        str | None, typer.Option(help="Q head: shared, auto, joint or factored (default: shared)")
    ] = None,
) -> None:
    """Train the DQN on one instance, or with --distribution the generalising PPO over a
    distribution's train split (resuming from --out when it holds that run's checkpoint);
    write a checkpoint and a learning-curve CSV.

    Bad input (steps or time limit <= 0, an unknown device) exits 2 before anything is written.
    """
    from aoibench.drl.command import train_command, train_general_command

    try:
        if distribution is not None:
            if instance is not None:
                raise InputError("give an instance or --distribution, not both",
                                 field="--distribution")
            train_general_command(distribution, steps=steps, seed=seed, out=out_path,
                                  device=device, time_limit_s=time_limit, console=err,
                                  reference=greedy_max_age_score)
            return
        if instance is None:
            raise InputError("missing INSTANCE (or --distribution FILE)", field="INSTANCE")
        train_command(instance, steps=steps, seed=seed, out=out_path, device=device,
                      time_limit_s=time_limit, options={"head": head} if head else {},
                      console=err)
    except Exception as exc:  # noqa: BLE001
        _fail(exc)


@app.command("bound")
def bound_cmd(
    instance: Annotated[Path, typer.Argument(help="instance YAML")],
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    time_limit: Annotated[float, typer.Option(
        "--time-limit", help="wall-time budget in seconds of the fleet bound, and of the pair "
        "bound where one UAV flies (default: the budget of `aoibench run`)")] = 20.0,
    window: Annotated[bool, typer.Option(
        "--window", help="also the window bound (the fleet bound with cuts that keep travel, "
        "aoibench.problem.windowbound) on a clock of the same length")] = False,
    coupled: Annotated[bool, typer.Option(
        "--coupled", help="also the coupled pair bound (one UAV: the pair bound with the "
        "pairs' walks tied together, aoibench.problem.coupledbound) on a clock of the same "
        "length")] = False,
) -> None:  # 20.0 = harness.lowerbound.RUN_BOUND.seconds
    """Print lower bounds on weighted_aoi (relaxation R, the fleet bound and, with one UAV,
    the pair bound; with --window the window bound, with --coupled the coupled pair bound)
    and the best."""
    from dataclasses import replace

    from aoibench.problem.bounds import lower_bound

    try:
        if not time_limit > 0:
            raise InputError(f"must be > 0, not {time_limit}", field="--time-limit")
        inst = load_instance(instance)
        lb = lower_bound(inst, time_limit_s=time_limit)
        extra = []
        if window:
            from aoibench.problem.windowbound import window_bound

            extra.append(window_bound(inst, time_limit_s=time_limit))
        if coupled:
            from aoibench.problem.coupledbound import coupled_bound

            extra.append(coupled_bound(inst, time_limit_s=time_limit))
        for wb in extra:
            lb = replace(lb, bounds=(*lb.bounds, wb))
            if wb.weighted_aoi is not None and wb.weighted_aoi > lb.weighted_aoi:
                lb = replace(lb, weighted_aoi=wb.weighted_aoi, exact=False,
                             method=f"{wb.method} ({wb.detail})")
    except Exception as exc:  # noqa: BLE001
        _fail(exc)
    cut = [b.method for b in lb.bounds if b.budget_hit]
    if as_json:
        _print_json({"instance": inst.name, "instance_hash": inst.hash, **lb.to_json(),
                     "bound_cut": bool(cut)})
        return
    for b in lb.bounds:
        value = "refused" if b.weighted_aoi is None else f">= {b.weighted_aoi:.4f}"
        out.print(f"  {b.method}: {value} ({b.detail}; {b.seconds:.1f} s)"
                  + (" [CUT at its time budget]" if b.budget_hit else ""), highlight=False,
                  soft_wrap=True)
    out.print(
        f"{inst.name}: weighted_aoi >= {lb.weighted_aoi:.4f} (best: {lb.method}); "
        f"Kadota steady-state {lb.kadota_steady_state:.4f}",
        highlight=False,
        soft_wrap=True,
    )
    if cut:
        out.print(f"bound cut: {', '.join(cut)} stopped at its {time_limit:g} s budget before "
                  "its steps; a larger --time-limit gives a tighter bound", highlight=False,
                  soft_wrap=True)


@app.command()
def generate(
    out_dir: Annotated[Path, typer.Option("--out", help="folder to write the YAML files to")],
    grid: Annotated[str, typer.Option(help="grid sides n (comma list)")] = "11",
    uavs: Annotated[str, typer.Option(help="UAV counts (comma list)")] = "1",
    devices: Annotated[str, typer.Option(help="device counts (comma list)")] = "5",
    radius: Annotated[str, typer.Option(help="coverage radii in metres (comma list)")] = "250",
    horizon: Annotated[str, typer.Option(help="horizons T in slots (comma list)")] = "60",
    directions: Annotated[str, typer.Option(help="move sets: 5 and/or 9 (comma list)")] = "9",
    battery: Annotated[
        str, typer.Option(help="battery sizes in quanta, 50 J each (comma list)")
    ] = "200",
    weights: Annotated[
        str, typer.Option(help="device weights: a number or 'random' (1..5) (comma list)")
    ] = "1",
    seeds: Annotated[int, typer.Option(help="device placements per combination: s0..sN-1")] = 1,
    depots: Annotated[str, typer.Option(
        help="depot layouts: corners and/or spread (a lattice over the area) (comma list)")
    ] = "corners",
    distribution: Annotated[Path | None, typer.Option(
        help="write instances of this distribution file (or shipped name) instead")] = None,
    split: Annotated[str, typer.Option(help="with --distribution: train, validation or test")
                     ] = "test",
    count: Annotated[int | None, typer.Option(
        help="with --distribution: how many (default: the split's count)")] = None,
    start: Annotated[int, typer.Option(help="with --distribution: index of the first")] = 0,
) -> None:
    """Write the Cartesian product of the option lists as instance YAML files, or with
    --distribution instances start..start+count-1 of one split of a distribution."""
    from aoibench.problem.generate import parse_specs, write_instances

    try:
        if distribution is not None:
            from aoibench.problem.distribution import SPLITS, load_distribution, write_split

            dist = load_distribution(distribution)
            if split not in SPLITS:
                raise InputError(f"unknown split {split!r}; expected one of "
                                 f"{', '.join(SPLITS)}", field="--split")
            n = count if count is not None else dist.split_count(split)
            if n is None:
                raise InputError(f"the {split} split has no count; give --count",
                                 field="--count")
            if start < 0:
                raise InputError(f"must be >= 0, got {start}", field="--start")
            paths = write_split(dist, split, n, out_dir, start=start)
        else:
            specs = parse_specs(grid=grid, uavs=uavs, devices=devices, radius=radius,
                                horizon=horizon, directions=directions, battery=battery,
                                weights=weights, seeds=seeds, depots=depots)
            paths = write_instances(specs, out_dir)
    except Exception as exc:  # noqa: BLE001
        _fail(exc)
    out.print(f"{len(paths)} instances -> {out_dir}", highlight=False)


def _register_library() -> None:
    from aoibench.library.command import leaderboard_cmd, library_app

    app.add_typer(library_app, name="library")
    app.command("leaderboard")(leaderboard_cmd)


_register_library()


def main() -> None:
    app()


if __name__ == "__main__":
    main()
