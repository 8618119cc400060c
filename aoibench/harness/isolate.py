"""Run one cell in its own process, under a wall-clock limit and a memory limit.

The parent starts `python -m aoibench.harness.isolate SPEC OUT` in a new session (its own
process group), waits at most `time_limit + grace` seconds, and reads the row the child wrote.
Whatever happens to the child becomes a row, never an exception:

- the solver raises -> `error` with the exception (caught inside the child by `solve_cell`);
- the solver allocates past the memory limit (RLIMIT_AS, set by the child on itself) ->
  `killed` with "out of memory" (a MemoryError, or the child dying while it allocates);
- the child is still running at the deadline -> its whole process group is killed -> `timeout`;
- the child dies from a signal (SIGKILL, SIGSEGV, ...) -> `killed` with the signal's name.

The same function runs inside the local pool's threads and inside Ray tasks, so results do not
depend on the executor.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

# Seconds a cell may run past its time limit before it is killed (solvers are expected to
# stop at their limit; the grace covers process start-up and the re-simulation), and the
# address-space limit of a cell process: defaults of `aoibench run`, kept in harness.options.
from aoibench.harness.options import DEFAULT_GRACE_S, DEFAULT_MEMORY_MB  # noqa: E402

# Live children of this process, so Ctrl-C can kill them all (see `kill_all`).
_LIVE: set[subprocess.Popen] = set()
_LIVE_LOCK = threading.Lock()
_STOPPING = threading.Event()  # set by kill_all: a cell started after it is killed at once


def hard_deadline_s(time_limit_s: float | None, grace_s: float) -> float | None:
    if time_limit_s is None:
        return None
    return time_limit_s + grace_s + 0.1 * time_limit_s


def _killpg(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def kill_all() -> None:
    """Kill every cell process this process started (used on Ctrl-C)."""
    _STOPPING.set()
    with _LIVE_LOCK:
        procs = list(_LIVE)
    for p in procs:
        _killpg(p)


def _signal_name(num: int) -> str:
    try:
        return signal.Signals(num).name
    except ValueError:
        return f"signal {num}"


def run_isolated(spec: dict[str, Any], *, memory_mb: int = DEFAULT_MEMORY_MB,
                 grace_s: float = DEFAULT_GRACE_S) -> dict[str, Any]:
    """Run the cell `spec` (a `CellSpec.to_json()`) in a child process; return its row."""
    deadline = hard_deadline_s(spec.get("time_limit_s"), grace_s)
    with tempfile.TemporaryDirectory(prefix="aoibench-cell-") as tmp:
        spec_path = Path(tmp) / "spec.json"
        out_path = Path(tmp) / "row.json"
        err_path = Path(tmp) / "stderr.txt"
        spec_path.write_text(json.dumps({**spec, "memory_mb": memory_mb}), encoding="utf-8")
        t0 = time.perf_counter()
        with open(err_path, "wb") as err:
            proc = subprocess.Popen(
                [sys.executable, "-m", "aoibench.harness.isolate", str(spec_path),
                 str(out_path)],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                start_new_session=True,  # its own group: a timeout kills the solver's children
            )
            with _LIVE_LOCK:
                _LIVE.add(proc)
            if _STOPPING.is_set():
                _killpg(proc)
            try:
                rc = proc.wait(timeout=deadline)
                timed_out = False
            except subprocess.TimeoutExpired:
                _killpg(proc)
                rc = proc.wait()
                timed_out = True
            finally:
                _killpg(proc)  # anything the solver left behind in its group
                with _LIVE_LOCK:
                    _LIVE.discard(proc)
        elapsed = time.perf_counter() - t0
        stderr_tail = err_path.read_text(encoding="utf-8", errors="replace")[-2000:]
        base = {"solver": spec["solver"], "seed": spec["seed"], "meta": {},
                "config": spec.get("config", {}), "wall_s": elapsed}
        if timed_out:
            return {**base, "status": "timeout",
                    "message": f"killed after {elapsed:.1f} s: no answer within the time limit "
                               f"of {spec['time_limit_s']:g} s plus grace"}
        if rc == 0 and out_path.is_file():
            return json.loads(out_path.read_text(encoding="utf-8"))
        if rc < 0:
            name = _signal_name(-rc)
            hint = " (possibly the kernel's out-of-memory killer)" if -rc == signal.SIGKILL else ""
            return {**base, "status": "killed",
                    "message": f"cell process killed by {name}{hint}",
                    "stderr": stderr_tail}
        oom = "MemoryError" in stderr_tail or "bad_alloc" in stderr_tail
        if oom:
            return {**base, "status": "killed",
                    "message": f"out of memory (limit {memory_mb} MB); cell process exited {rc}",
                    "stderr": stderr_tail}
        last = stderr_tail.strip().splitlines()[-1:] or [""]
        return {**base, "status": "error",
                "message": f"cell process exited with code {rc}: {last[0]}"[:500],
                "stderr": stderr_tail}


def _exit_with_parent() -> None:
    """End this cell process when its parent dies (a SIGKILLed `aoibench run` or Ray worker
    leaves no orphan solver behind: it sits in its own session, out of reach of the group)."""
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(0.5)
            if os.getppid() != parent:
                os._exit(3)

    threading.Thread(target=watch, daemon=True, name="aoibench-parent-watch").start()


def _child(spec_path: str, out_path: str) -> int:
    """The child: limit its own memory, load the instance, solve, score, write the row."""
    _exit_with_parent()
    spec = json.loads(Path(spec_path).read_text(encoding="utf-8"))
    memory_mb = int(spec.get("memory_mb") or 0)
    # The limit the solvers' own size checks hold to (`drl_base.cell_memory_mb`; 0: none).
    os.environ["AOIBENCH_CELL_MEMORY_MB"] = str(memory_mb)
    if memory_mb > 0:
        import resource

        limit = memory_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    from aoibench.fileio import atomic_write_text
    from aoibench.harness.cell import solve_cell
    from aoibench.harness.cells import CellSpec

    cell = CellSpec.from_json({k: v for k, v in spec.items() if k != "memory_mb"})
    inst = cell.instance.load()
    row = solve_cell(inst, cell.solver, seed=cell.seed, time_limit_s=cell.time_limit_s,
                     options=cell.config, bound_check=False,  # the parent checks the bound
                     solver_file=cell.solver_file)
    if row["status"] == "killed" and memory_mb > 0:
        row["message"] = f"out of memory (limit {memory_mb} MB): {row['message']}"
    atomic_write_text(out_path, json.dumps(row, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1], sys.argv[2]))
