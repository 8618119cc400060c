"""`aoibench train`: train a DQN on one instance with a progress bar; write the checkpoint and
the learning curve (the CLI function in `aoibench.cli` only parses arguments and calls this)."""

from __future__ import annotations

import math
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
    from aoibench.drl.checkpoint import save_checkpoint
    from aoibench.drl.dqn import CURVE_FIELDS, DqnConfig, train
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
