"""`aoibench train`: train a DQN on one instance with a progress bar; write the checkpoint and
the learning curve (the CLI function in `aoibench.cli` only parses arguments and calls this)."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from aoibench.problem import InputError, load_instance
from aoibench.safepath import safe_join


def check_train_args(steps: int | None, time_limit_s: float | None, device: str) -> None:
    """Refuse a budget that is not positive and a device torch cannot name, before anything
    is loaded or written; each error names the command-line option."""
    if steps is not None and steps <= 0:
        raise InputError(f"must be a positive number of environment steps, got {steps}",
                         field="--steps")
    if time_limit_s is not None and not (time_limit_s > 0 and math.isfinite(time_limit_s)):
        raise InputError(f"must be a positive number of seconds, got {time_limit_s}",
                         field="--time-limit")
    head, _, index = device.partition(":")
    if head not in ("cpu", "cuda") or (index and not (head == "cuda" and index.isdigit())):
        raise InputError(f"unknown device {device!r}; expected cpu, cuda or cuda:N",
                         field="--device")

DEFAULT_TRAIN_S = 60.0  # training time when neither --steps nor --time-limit is given


def train_command(
    instance: Path,
    *,
    steps: int | None = None,
    seed: int = 0,
    out: Path | None = None,
    device: str = "cpu",
    time_limit_s: float | None = None,
    options: dict[str, Any] | None = None,
    console: Console | None = None,
) -> dict[str, Any]:
    """Train, save `<out>` (checkpoint) and `<out>.curve.csv`; return the training stats."""
    check_train_args(steps, time_limit_s, device)  # before torch loads: bad input is quick
    from aoibench.drl.dqn import CURVE_FIELDS, DqnConfig, save_checkpoint, train
    from aoibench.drl.training import check_device, write_curve

    con = console or Console(stderr=True)
    inst = load_instance(instance)
    opts = dict(options or {})
    if steps is not None:
        opts["total_steps"] = int(steps)
    opts["device"] = device
    if steps is None and time_limit_s is None and opts.get("total_steps") is None:
        time_limit_s = DEFAULT_TRAIN_S  # budget-true training needs some bound
    cfg = DqnConfig.from_options(opts).resolve(inst)
    try:
        check_device(cfg.device)
    except InputError as exc:
        raise InputError(exc.detail, field="--device") from None
    path = out or safe_join(Path("."), f"{inst.name}-dqn-s{int(seed)}.pt")
    curve_path = path.with_suffix(".curve.csv")
    con.print(f"training DQN on {inst.summary()}", highlight=False, soft_wrap=True)
    con.print(f"obs={cfg.obs} schedule={cfg.schedule} head={cfg.head} hidden={cfg.hidden} "
              f"batch={cfg.batch_size} "
              f"copies={cfg.num_envs} steps={cfg.total_steps} time_limit={time_limit_s} "
              f"device={cfg.device}",
              highlight=False)

    def fmt(x: float, spec: str) -> str:
        return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)

    with Progress(
        TextColumn("[bold]train"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
        TimeElapsedColumn(), TextColumn("{task.fields[stats]}"), console=con,
        transient=False,
    ) as bar:
        # Progress in transitions when capped, else in seconds of the time limit.
        total = cfg.total_steps or time_limit_s
        task = bar.add_task("train", total=total, stats="")

        def on_log(row: dict[str, Any]) -> None:
            rate = row["env_steps"] / max(row["wall_s"], 1e-9)
            stats = (f"ep {row['episodes']} | {rate:,.0f} steps/s | eps {row['eps']:.3f} | "
                     f"loss {fmt(row['loss'], '.4f')} | greedy aoi "
                     f"{row['greedy_weighted_aoi']:.3f} (best {row['best_weighted_aoi']:.3f})")
            done = row["env_steps"] if cfg.total_steps else row["wall_s"]
            bar.update(task, completed=done, stats=stats)

        result = train(inst, cfg, seed=seed, time_limit_s=time_limit_s, on_log=on_log)
    result.stats["budget_s"] = time_limit_s or 0.0
    save_checkpoint(path, inst, result)
    write_curve(curve_path, result.curve, CURVE_FIELDS)
    s = result.stats
    con.print(f"{s['env_steps']} env steps, {s['updates']} updates in {s['wall_s']:.1f}s "
              f"({s['env_steps_per_s']:,.0f} env steps/s, {s['updates_per_s']:,.0f} updates/s); "
              f"greedy weighted_aoi best {s['best_weighted_aoi']:.4f}", highlight=False)
    con.print(f"checkpoint -> {path}\nlearning curve -> {curve_path}", highlight=False)
    return dict(s, checkpoint=str(path), curve=str(curve_path))


DEFAULT_GENERAL_S = 7200.0  # `make train-general`: two hours on the 2-core machine


def train_general_command(
    distribution: Path,
    *,
    steps: int | None = None,
    seed: int = 0,
    out: Path | None = None,
    device: str = "cpu",
    time_limit_s: float | None = None,
    console: Console | None = None,
    reference: Callable[[Any], float] | None = None,
) -> dict[str, Any]:
    """Train the generalising PPO over a distribution's train split with a progress bar;
    resume from `out` when it holds a checkpoint of this run. Writes `out`, its
    `.curve.csv` and `.curve.png` (validation score over training time). `reference(inst)` is
    the validation curve's yardstick (the CLI passes greedy-max-age's weighted AoI; drl/ does
    not import solvers/)."""
    check_train_args(steps, time_limit_s, device)
    if device != "cpu":
        raise InputError("the generalising PPO trains on cpu only", field="--device")
    from aoibench.problem.distribution import load_distribution

    dist = load_distribution(distribution)
    from aoibench.drl.ppo_general import GeneralConfig, train

    con = console or Console(stderr=True)
    cfg = GeneralConfig(total_steps=steps)
    if steps is None and time_limit_s is None:
        time_limit_s = DEFAULT_GENERAL_S
    path = out or safe_join(Path("."), f"{dist.name}-ppo-general-s{int(seed)}.pt")
    con.print(f"training ppo-general over {dist.source} (train split seed "
              f"{dist.split_seed('train')}); steps={steps} time_limit={time_limit_s} -> {path}",
              highlight=False, soft_wrap=True)
    with Progress(
        TextColumn("[bold]train"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
        TimeElapsedColumn(), TextColumn("{task.fields[stats]}"), console=con,
        transient=False,
    ) as bar:
        total = steps or time_limit_s
        task = bar.add_task("train", total=total, stats="")
        last_val: dict[str, float] = {}

        def on_progress(row: dict[str, Any]) -> None:
            if row["event"] == "eval":
                last_val.update(aoi=row["val_weighted_aoi"], ratio=row["val_ratio_to_greedy"])
            rate = row["env_steps"] / max(row["train_s"], 1e-9)
            stats = (f"it {row['iteration']} | {rate:,.0f} steps/s | validation ÷ greedy "
                     f"{last_val.get('ratio', math.nan):.3f}")
            bar.update(task, completed=row["env_steps"] if steps else row["train_s"],
                       stats=stats)

        res = train(dist, path, cfg, seed=seed, time_limit_s=time_limit_s,
                    on_progress=on_progress, reference=reference)
    png = path.with_suffix(".curve.png")
    plot_curve(res.curve, png)
    s = res.stats
    con.print(f"{s['env_steps']} env steps, {s['updates']} updates in {s['train_s']:.0f} s of "
              f"training ({s['env_steps_per_s']:,.0f} env steps/s, {s['updates_per_s']:.2f} "
              f"updates/s); validation ÷ greedy-max-age "
              f"{res.curve[-1]['val_ratio_to_greedy']:.3f}", highlight=False)
    con.print(f"checkpoint -> {path}\ncurve -> {path.with_suffix('.curve.csv')}, {png}",
              highlight=False)
    return dict(s, checkpoint=str(path))


def plot_curve(curve: list[dict[str, Any]], path: Path) -> None:
    """Validation weighted AoI ÷ greedy-max-age against training time, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from aoibench.fileio import atomic_write_with

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([r["train_s"] / 60 for r in curve], [r["val_ratio_to_greedy"] for r in curve],
            marker="o", ms=3)
    ax.axhline(1.0, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("training time (min)")
    ax.set_ylabel("validation weighted AoI ÷ greedy-max-age")
    ax.set_title("ppo-general: validation split over training", fontsize=10)
    fig.tight_layout()
    atomic_write_with(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
