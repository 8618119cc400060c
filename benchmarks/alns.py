"""`alns` against `lns` at equal wall time on the reference library's `uav-mixed-test` set.

Every cell runs through the harness, as a user types it (printed first; resumable: a second
call reuses the stored cells, `--force` measures them again):

    aoibench library export uav-mixed-test --out runs/alns/set
    aoibench run $(ls runs/alns/set/instances/*.yaml | head -20) --solvers lns,alns \\
        --time-limit 10 --out runs/alns/10s --no-report --jobs 1 --bound off
    aoibench leaderboard runs/alns/10s --library uav-mixed-test

so each plan is the harness's re-simulation of a cell under the timing contract of
docs/harness.md (the `solve()` call on a warm worker), and the gaps are the leaderboard's: 100
(weighted AoI / best-known - 1) against the shipped best-known plans. The instances are the
first `--subset` of the set (the first 40 are the fixed subset of the library's 10 s and longer
budgets, `benchmarks/library.py`). It prints the leaderboard rows of the solvers (mean gap to
best-known, IQM, wins, mean rank, seconds), the per-instance gaps with `--per-instance`, and the
load before and after.

    .venv/bin/python benchmarks/alns.py                          # 10 s, first 20 instances
    .venv/bin/python benchmarks/alns.py --time-limit 1 --subset 60
    .venv/bin/python benchmarks/alns.py --time-limit 60 --subset 10 --json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import (  # noqa: E402
    CONTRACT,
    add_allow_load,
    aoibench_cmd,
    harness_command,
    harness_run,
    load_line,
    read_results,
    start_guard,
    warm_up_text,
)

ROOT = Path(__file__).resolve().parents[1]
SET = "uav-mixed-test"
SOLVERS = ("lns", "alns")


def export_set(folder: Path) -> list[Path]:
    """The set's instance files (exported once into `folder`)."""
    inst = folder / "instances"
    if not inst.is_dir() or not any(inst.glob("*.yaml")):
        cmd = [*aoibench_cmd(), "library", "export", SET, "--out", str(folder)]
        print("$", " ".join(cmd), flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return sorted(inst.glob("*.yaml"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--time-limit", type=float, default=10.0)
    ap.add_argument("--subset", type=int, default=20, help="first N instances of the set")
    ap.add_argument("--jobs", type=int, default=1, help="cells at once (aoibench run --jobs)")
    ap.add_argument("--out", type=Path, default=None,
                    help="the run's results folder (default runs/alns/<limit>s)")
    ap.add_argument("--force", action="store_true", help="run stored cells again")
    ap.add_argument("--per-instance", action="store_true", help="print each instance's gaps")
    ap.add_argument("--json", action="store_true")
    add_allow_load(ap)
    args = ap.parse_args()
    start_guard(args)
    files = export_set(ROOT / "runs" / "alns" / "set")[: args.subset]
    out = args.out or ROOT / "runs" / "alns" / f"{args.time_limit:g}s"
    names = [s for s in args.solvers.split(",") if s]
    run = harness_run(harness_command(files, out, names, time_limit=args.time_limit,
                                      jobs=args.jobs, force=args.force, bound="off"),
                      quiet=args.json, allow_load=args.allow_load)
    cmd = [*aoibench_cmd(), "leaderboard", str(out), "--library", SET, "--json"]
    if not args.json:
        print("$", " ".join(cmd[:-1]), flush=True)
    lb = json.loads(subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True,
                                   text=True).stdout)
    df = read_results(out)
    df = df[df["instance"].isin({f.stem for f in files}) & df["solver"].isin(names)]
    loads = [*df["load_start"].dropna(), *df["load_end"].dropna()]
    allowed = args.allow_load or any(x is True for x in df["allow_load"])
    warm = warm_up_text(df, [run.warm_up])
    rows = [r for r in lb if r["solver"] in names
            and float(r["time_limit_s"] or 0) == args.time_limit]
    if args.json:
        print(json.dumps({"set": SET, "instances": len(files), "time_limit_s": args.time_limit,
                          "leaderboard": rows, "command": run.shown, "warm_up": warm,
                          "load_1m": loads, "allow_load": allowed}, indent=1))
        return
    print(f"\n{SET}, first {len(files)} instances, {args.time_limit:g} s per cell")
    print(f"{'solver':10} {'inst':>4} {'mean gap %':>10} {'IQM %':>7} {'wins':>5} "
          f"{'rank':>5} {'wall_s':>7}")
    for r in rows:
        print(f"{r['solver']:10} {r['instances']:4d} {r['mean_gap_best_pct']:10.2f} "
              f"{r['iqm_gap_best_pct']:7.2f} {r['wins']:5d} {r['mean_rank']:5.2f} "
              f"{r['mean_wall_s']:7.2f}")
    if args.per_instance:
        piv = df.pivot_table(index="instance", columns="solver", values="weighted_aoi")
        print(piv.to_string())
    print(CONTRACT.format(warm=warm))
    print(load_line(loads, allowed))


if __name__ == "__main__":
    main()
