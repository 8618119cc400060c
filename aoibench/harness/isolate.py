"""Run one cell in its own process, under a wall-clock limit and a memory limit.

Each cell runs in a process of its own, in its own process group. Whatever happens to that
process becomes a row, never an exception:

- the solver raises -> `error` with the exception (caught inside the child by `solve_cell`);
- the solver allocates past the memory limit (RLIMIT_AS, set by the child on itself) ->
  `killed` with "out of memory" (a MemoryError, or the child dying while it allocates);
- the child is still running at the deadline (`time_limit + grace + 10% of time_limit`) -> its
  whole process group is killed -> `timeout`;
- the child dies from a signal (SIGKILL, SIGSEGV, ...) -> `killed` with the signal's name.

How the cell process is started (the rows are the same either way):

- The forkserver (default on POSIX): one long-lived server process per parent process
  (`python -m aoibench.harness.isolate --serve`, its own session, started on the first cell)
  imports aoibench and the light solvers once; for each cell it forks a child that puts itself
  in a process group of its own, sets RLIMIT_AS on itself, starts the parent watcher, runs the
  cell and writes its row. The server reaps the child and reports its wait status to the
  parent over a pipe; the parent enforces the deadline and kills the child's group itself. A
  cell costs a fork (milliseconds) instead of a Python start-up and its imports (~0.3 s). The
  server exits when its parent's pipe closes (the parent died or finished), killing the cells
  it still runs; a child exits when the server dies (the watcher). A server that died is
  started again by the next cell; the cells it ran when it died come back `killed` (unless
  their row was already written). The server restarts when the parent's environment changed
  since it started (solvers registered through it, thread settings), so a cell always sees the
  parent's environment.
- Spawned (`AOIBENCH_FORKSERVER=0`, or when the server cannot start): `python -m
  aoibench.harness.isolate SPEC OUT` in a new session per cell, as before.

The same function runs inside the local pool's threads and inside Ray tasks (each Ray worker
process gets its own server), so results do not depend on the executor.
"""

from __future__ import annotations

import atexit
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aoibench.harness.lowerbound import BoundBudget, StoredBound  # noqa: E402

# Seconds a cell may run past its time limit before it is killed (solvers are expected to
# stop at their limit; the grace covers process start-up and the re-simulation), and the
# address-space limit of a cell process: defaults of `aoibench run`, kept in harness.options.
from aoibench.harness.options import DEFAULT_GRACE_S, DEFAULT_MEMORY_MB  # noqa: E402

#: Set to "0" to start every cell as a fresh Python process instead of forking it.
FORKSERVER_ENV = "AOIBENCH_FORKSERVER"
#: Modules the server imports before it forks (light ones only: a preloaded torch would count
#: against every child's address-space limit; heavy solvers import theirs in the child).
PRELOAD = (
    "numpy", "aoibench.fileio", "aoibench.harness.cell", "aoibench.harness.cells",
    "aoibench.solvers.registry", "aoibench.solvers.random_walk", "aoibench.solvers.greedy",
    "aoibench.problem.bounds",
)
SERVER_START_S = 120.0  # how long the parent waits for a new server to say it is ready
#: Seconds past the warm-up limit the parent waits for a warm-up's answer before it kills the
#: server (a warm-up stuck in C code, where the server's own alarm cannot reach it).
WARM_UP_SLACK_S = 10.0


@dataclass(frozen=True)
class Warm:
    """One solver's warm-up on one worker: its seconds and, when it failed, why."""

    seconds: float
    error: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {"seconds": self.seconds, "error": self.error}


def warm_entry(spec: dict[str, Any]) -> dict[str, Any]:
    """What a warm-up needs of a cell spec: the solver, its options, its `--solver-file`."""
    entry = {"solver": spec["solver"], "config": spec.get("config") or {}}
    if spec.get("solver_file"):
        entry["solver_file"] = spec["solver_file"]
    return entry


def warm_key(entry: dict[str, Any]) -> str:
    """The identity of a warm-up: the same solver with the same options warms once."""
    import hashlib

    f = entry.get("solver_file") or {}
    source = hashlib.sha256(str(f.get("source")).encode()).hexdigest()[:16] if f else None
    return json.dumps([entry["solver"], entry.get("config") or {}, f.get("path"), source],
                      sort_keys=True, default=str)


def warm_up_solver(entry: dict[str, Any]) -> Warm:
    """Build the entry's solver and run its `warm_up` in this process, under the warm-up
    limit (an alarm: a warm-up past it is stopped with an error). Never raises."""
    from aoibench.solvers.base import WARM_UP_LIMIT_S
    from aoibench.solvers.registry import make_solver, register_solver_source

    class _Late(Exception):
        pass

    def late(*_: Any) -> None:
        raise _Late

    t0 = time.perf_counter()
    use_alarm = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGALRM, late) if use_alarm else None
    try:
        if use_alarm:
            signal.setitimer(signal.ITIMER_REAL, WARM_UP_LIMIT_S)
        try:
            f = entry.get("solver_file")
            if f:
                register_solver_source(f["path"], f["source"])
            make_solver(entry["solver"], **(entry.get("config") or {})).warm_up()
        finally:
            if use_alarm:
                signal.setitimer(signal.ITIMER_REAL, 0)
    except _Late:
        return Warm(round(time.perf_counter() - t0, 3),
                    f"warm-up took over the {WARM_UP_LIMIT_S:g} s limit")
    except BaseException as exc:  # noqa: BLE001 - a failing warm-up fails its cells, not us
        return Warm(round(time.perf_counter() - t0, 3),
                    f"warm-up raised {type(exc).__name__}: {exc}"[:500])
    finally:
        if use_alarm:
            signal.signal(signal.SIGALRM, previous)
    seconds = round(time.perf_counter() - t0, 3)
    if seconds > WARM_UP_LIMIT_S:
        return Warm(seconds, f"warm-up took {seconds:.1f} s, over the {WARM_UP_LIMIT_S:g} s "
                             "limit")
    return Warm(seconds)


def _package_dir() -> str:
    """The folder of the aoibench package this process imported."""
    import aoibench

    return str(Path(aoibench.__file__).resolve().parent)


#: How a server or a spawned cell starts: `-P` keeps the current folder off sys.path (with
#: `-m` a folder holding another aoibench tree would shadow ours), and the folder holding the
#: parent's aoibench goes first, so every cell imports exactly the parent's code.
_BOOT = ("import sys; sys.path.insert(0, sys.argv.pop(1)); "
         "from aoibench.harness.isolate import main; sys.exit(main(sys.argv[1:]))")


def _python_command() -> list[str]:
    return [sys.executable, "-P", "-c", _BOOT, str(Path(_package_dir()).parent)]

# Process groups of the live cells of this process, so Ctrl-C can kill them all (`kill_all`).
_LIVE: set[int] = set()
_LIVE_LOCK = threading.Lock()
_STOPPING = threading.Event()  # set by kill_all: a cell started after it is killed at once


def hard_deadline_s(time_limit_s: float | None, grace_s: float) -> float | None:
    if time_limit_s is None:
        return None
    return time_limit_s + grace_s + 0.1 * time_limit_s


def _killpg(pgid: int | None) -> None:
    if not pgid or pgid <= 1:
        return
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def kill_all() -> None:
    """Kill every cell process this process started, and its cell server (used on Ctrl-C)."""
    _STOPPING.set()
    with _LIVE_LOCK:
        groups = list(_LIVE)
    for g in groups:
        _killpg(g)
    server = _SERVER
    if server is not None:
        server.close(kill=True)


def _signal_name(num: int) -> str:
    try:
        return signal.Signals(num).name
    except ValueError:
        return f"signal {num}"


def _row(spec: dict[str, Any], *, rc: int | None, timed_out: bool, elapsed: float,
         out_path: Path, err_path: Path, memory_mb: int, lost: str | None = None
         ) -> dict[str, Any]:
    """The row of a finished cell process from its exit code (negative: killed by a signal),
    its row file and its stderr."""
    try:
        stderr_tail = err_path.read_text(encoding="utf-8", errors="replace")[-2000:]
    except OSError:
        stderr_tail = ""
    base = {"solver": spec["solver"], "seed": spec["seed"], "meta": {},
            "config": spec.get("config", {}), "wall_s": elapsed}
    if timed_out:
        return {**base, "status": "timeout",
                "message": f"killed after {elapsed:.1f} s: no answer within the time limit "
                           f"of {spec['time_limit_s']:g} s plus grace"}
    if (rc == 0 or lost is not None) and out_path.is_file():
        return json.loads(out_path.read_text(encoding="utf-8"))
    if lost is not None:
        return {**base, "status": "killed", "message": lost, "stderr": stderr_tail}
    assert rc is not None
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


def run_isolated(spec: dict[str, Any], *, memory_mb: int = DEFAULT_MEMORY_MB,
                 grace_s: float = DEFAULT_GRACE_S) -> dict[str, Any]:
    """Run the cell `spec` (a `CellSpec.to_json()`) in a child process; return its row.

    The timing contract: the cell is forked from a server on which its solver has been warmed
    up (`Solver.warm_up`, once per server, before any clock; its seconds go into the row as
    `warmup_s`, charged to no cell). A failed warm-up makes the cell an `error` saying so,
    without running it. Spawned cells (no server) warm up in their own process, outside the
    solve's clock and with the warm-up limit added to their deadline."""
    if os.environ.get(FORKSERVER_ENV, "1") != "0" and hasattr(os, "fork"):
        server = _server()
        if server is not None:
            entry = warm_entry(spec)
            warm = _warm_on(server, [entry])[warm_key(entry)]
            if warm.error is not None:
                return _warm_failure(spec, warm)
            row = _run_forked(server, spec, memory_mb=memory_mb, grace_s=grace_s)
            row["warmup_s"] = warm.seconds
            return row
    return _run_spawned(spec, memory_mb=memory_mb, grace_s=grace_s)


def _warm_failure(spec: dict[str, Any], warm: Warm) -> dict[str, Any]:
    return {"solver": spec["solver"], "seed": spec["seed"], "meta": {},
            "config": spec.get("config", {}), "wall_s": 0.0, "status": "error",
            "warmup_s": warm.seconds,
            "message": f"{spec['solver']}: {warm.error} (on this worker, before any cell; "
                       "no cell of this solver runs here)"}


#: Warm-ups that failed in this process, by key: a later server does not try them again.
_WARM_FAILED: dict[str, Warm] = {}


def warm_up(specs: list[dict[str, Any]]) -> dict[str, Warm]:
    """Warm up the solvers of `specs` (cell specs or `warm_entry`s) on this process's cell
    server, each once; their `Warm`s by `warm_key` (the runner prints them). Without a server
    (spawned cells) nothing is warmed here and the answer is empty: each cell warms itself."""
    if os.environ.get(FORKSERVER_ENV, "1") == "0" or not hasattr(os, "fork"):
        return {}
    server = _server()
    if server is None:
        return {}
    return _warm_on(server, [warm_entry(s) for s in specs])


def _warm_on(server: _Server, entries: list[dict[str, Any]]) -> dict[str, Warm]:
    """The warm-ups of `entries` on `server`: those it has done, and the others done now (one
    request; the server runs them in its own process, between cells)."""
    from aoibench.solvers.base import WARM_UP_LIMIT_S

    with server.warm_lock:
        keys = {warm_key(e): e for e in entries}
        todo = [e for k, e in keys.items() if k not in server.warmed and k not in _WARM_FAILED]
        if todo:
            p = server.submit({"kind": "warm", "entries": todo})
            if not p.done.wait(WARM_UP_LIMIT_S * len(todo) + WARM_UP_SLACK_S):
                server.close(kill=True)  # stuck where the server's alarm cannot reach
                for e in todo:
                    _WARM_FAILED[warm_key(e)] = Warm(
                        WARM_UP_LIMIT_S, f"warm-up took over the {WARM_UP_LIMIT_S:g} s limit "
                                         "(its worker was stopped)")
            elif p.answer is None:
                for e in todo:
                    _WARM_FAILED[warm_key(e)] = Warm(0.0, f"warm-up killed its worker: {p.lost}")
            else:
                for k, w in p.answer.items():
                    warm = Warm(float(w["seconds"]), w.get("error"))
                    if warm.error is None:
                        server.warmed[k] = warm
                    else:
                        _WARM_FAILED[k] = warm
        return {k: server.warmed.get(k) or _WARM_FAILED[k] for k in keys}


def _run_spawned(spec: dict[str, Any], *, memory_mb: int, grace_s: float) -> dict[str, Any]:
    from aoibench.solvers.base import WARM_UP_LIMIT_S

    deadline = hard_deadline_s(spec.get("time_limit_s"), grace_s)
    with tempfile.TemporaryDirectory(prefix="aoibench-cell-") as tmp:
        spec_path = Path(tmp) / "spec.json"
        out_path = Path(tmp) / "row.json"
        err_path = Path(tmp) / "stderr.txt"
        # The cell warms its solver up itself and then leaves this file: the deadline counts
        # from there (start-up and warm-up are on no clock), the warm-up limit before it.
        warm_path = Path(tmp) / "warm"
        spec_path.write_text(json.dumps({**spec, "memory_mb": memory_mb,
                                         "warm_marker": str(warm_path)}), encoding="utf-8")
        t0 = time.perf_counter()
        with open(err_path, "wb") as err:
            proc = subprocess.Popen(
                [*_python_command(), str(spec_path), str(out_path)],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                start_new_session=True,  # its own group: a timeout kills the solver's children
            )
            with _LIVE_LOCK:
                _LIVE.add(proc.pid)
            if _STOPPING.is_set():
                _killpg(proc.pid)
            try:
                warm_by = time.perf_counter() + WARM_UP_LIMIT_S + WARM_UP_SLACK_S
                while (not warm_path.exists() and proc.poll() is None
                       and time.perf_counter() < warm_by):
                    time.sleep(0.005)
                rc = proc.wait(timeout=deadline)
                timed_out = False
            except subprocess.TimeoutExpired:
                _killpg(proc.pid)
                rc = proc.wait()
                timed_out = True
            finally:
                _killpg(proc.pid)  # anything the solver left behind in its group
                with _LIVE_LOCK:
                    _LIVE.discard(proc.pid)
        return _row(spec, rc=rc, timed_out=timed_out, elapsed=time.perf_counter() - t0,
                    out_path=out_path, err_path=err_path, memory_mb=memory_mb)


# ---------------------------------------------------------------------------------------------
# The forkserver: parent side


class _Pending:
    """One cell handed to the server: its child's pid once forked, its wait status once reaped
    (or `lost` when the server died first)."""

    def __init__(self) -> None:
        self.started = threading.Event()
        self.done = threading.Event()
        self.pid: int | None = None
        self.status: int | None = None
        self.lost: str | None = None
        self.answer: Any = None  # a warm-up request's answer


class _Server:
    """The parent's handle on its cell server: a pipe each way and a reader thread."""

    def __init__(self) -> None:
        self.env = dict(os.environ)
        self.proc = subprocess.Popen(
            [*_python_command(), "--serve"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        self.lock = threading.Lock()
        self.pending: dict[int, _Pending] = {}
        self.next_id = 0
        self.ready = threading.Event()
        self.dead = False
        self.package: str | None = None  # the aoibench folder the server imported
        #: warm-up key -> Warm, for the solvers this server has warmed (or failed to)
        self.warmed: dict[str, Warm] = {}
        self.warm_lock = threading.Lock()  # one warm-up request at a time
        self.reader = threading.Thread(target=self._read, daemon=True,
                                       name="aoibench-cell-server")
        self.reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if "ready" in msg:
                self.package = msg.get("package")
                self.ready.set()
                continue
            with self.lock:
                p = self.pending.get(msg.get("id"))
                if p is None:
                    continue
                if "pid" in msg:
                    p.pid = int(msg["pid"])
                    p.started.set()
                if "warmed" in msg:
                    p.answer = msg["warmed"]
                    self.pending.pop(msg["id"], None)
                    p.started.set()
                    p.done.set()
                    continue
                if "status" in msg or "error" in msg:
                    if "error" in msg:
                        p.lost = f"the cell server could not start the cell: {msg['error']}"
                    else:
                        p.status = int(msg["status"])
                    self.pending.pop(msg["id"], None)
                    p.started.set()
                    p.done.set()
        with self.lock:  # the server is gone: nothing pending will ever be reported
            self.dead = True
            for p in self.pending.values():
                p.lost = "cell process lost: the cell server died while it ran"
                p.started.set()
                p.done.set()
            self.pending.clear()
        self.ready.set()

    def alive(self) -> bool:
        return not self.dead and self.proc.poll() is None

    def submit(self, request: dict[str, Any]) -> _Pending:
        p = _Pending()
        with self.lock:
            if self.dead:
                p.lost = "cell process lost: the cell server died before it started"
                p.started.set()
                p.done.set()
                return p
            self.next_id += 1
            self.pending[self.next_id] = p
            data = (json.dumps({**request, "id": self.next_id}) + "\n").encode("utf-8")
            try:
                assert self.proc.stdin is not None
                self.proc.stdin.write(data)
                self.proc.stdin.flush()
            except (OSError, ValueError):
                self.pending.pop(self.next_id, None)
                p.lost = "cell process lost: the cell server died before it started"
                p.started.set()
                p.done.set()
        return p

    def close(self, kill: bool = False) -> None:
        """Close the pipe (the server kills its cells and exits); `kill`: SIGKILL it too."""
        try:
            if self.proc.stdin is not None:
                self.proc.stdin.close()
        except OSError:
            pass
        if kill:
            _killpg(self.proc.pid)
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            _killpg(self.proc.pid)
            self.proc.wait()


_SERVER: _Server | None = None
_RETIRED: list[_Server] = []  # replaced servers still running cells: closed once idle
_SERVER_LOCK = threading.Lock()
_SERVER_BROKEN = False  # a server failed to start: spawn cells from now on


def _server() -> _Server | None:
    """This process's live cell server (started, or restarted when it died or the environment
    changed); None when none can start."""
    global _SERVER, _SERVER_BROKEN
    with _SERVER_LOCK:
        if _SERVER_BROKEN:
            return None
        s = _SERVER
        if s is not None and s.alive() and s.env == dict(os.environ):
            return s
        if s is not None:
            _RETIRED.append(s)  # closed once its cells are done (closing would kill them)
        try:
            s = _Server()
        except OSError:
            _SERVER_BROKEN = True
            return None
        if not s.ready.wait(SERVER_START_S) or not s.alive():
            s.close(kill=True)
            _SERVER_BROKEN = True
            _SERVER = None
            return None
        if s.package != _package_dir():  # never run cells on another aoibench tree
            s.close(kill=True)
            _SERVER_BROKEN = True
            _SERVER = None
            return None
        _SERVER = s
        return s


def _close_idle_retired() -> None:
    with _SERVER_LOCK:
        idle = [s for s in _RETIRED if not s.pending]
        for s in idle:
            _RETIRED.remove(s)
    for s in idle:
        s.close()


@atexit.register
def _stop_server() -> None:
    for s in [*_RETIRED, *([_SERVER] if _SERVER is not None else [])]:
        s.close()


def _fork_job(server: _Server, kind: str, spec: dict[str, Any], deadline: float | None,
              finish: Callable[..., Any]) -> Any:
    """Run one job (`kind` "cell" or "bound") in a forked child of `server`; kill its group at
    `deadline` seconds; return `finish(rc=, timed_out=, elapsed=, out_path=, err_path=,
    lost=)`, called before the job's temporary folder goes."""
    with tempfile.TemporaryDirectory(prefix=f"aoibench-{kind}-") as tmp:
        out_path = Path(tmp) / "row.json"
        err_path = Path(tmp) / "stderr.txt"
        p = server.submit({"kind": kind, "spec": spec, "out": str(out_path),
                           "err": str(err_path), "cwd": os.getcwd()})
        p.started.wait()
        # The deadline counts from the fork: a request queued behind another's warm-up in
        # the server has not started yet.
        t0 = time.perf_counter()
        pgid = p.pid  # the child made itself a group leader (so did the server for it)
        if pgid is not None:
            with _LIVE_LOCK:
                _LIVE.add(pgid)
        timed_out = False
        try:
            if _STOPPING.is_set():
                _killpg(pgid)
            left = None if deadline is None else max(0.0, deadline - (time.perf_counter() - t0))
            if not p.done.wait(left):
                _killpg(pgid)
                p.done.wait()
                timed_out = p.lost is None or not out_path.is_file()
        finally:
            _killpg(pgid)  # anything the solver left behind in its group
            if pgid is not None:
                with _LIVE_LOCK:
                    _LIVE.discard(pgid)
        if _RETIRED:
            _close_idle_retired()
        rc = None if p.status is None else os.waitstatus_to_exitcode(p.status)
        return finish(rc=rc, timed_out=timed_out, elapsed=time.perf_counter() - t0,
                      out_path=out_path, err_path=err_path, lost=p.lost)


def _run_forked(server: _Server, spec: dict[str, Any], *, memory_mb: int, grace_s: float
                ) -> dict[str, Any]:
    return _fork_job(server, "cell", {**spec, "memory_mb": memory_mb},
                     hard_deadline_s(spec.get("time_limit_s"), grace_s),
                     lambda **kw: _row(spec, memory_mb=memory_mb, **kw))


def bound_isolated(instance: dict[str, Any], *, budget: BoundBudget,
                   memory_mb: int = DEFAULT_MEMORY_MB, grace_s: float = DEFAULT_GRACE_S
                   ) -> StoredBound | None:
    """`lowerbound.compute_bound(inst, budget)` of `instance` (an `InstanceSource.to_json()`),
    computed in a forked child of the cell server under the same memory limit and deadline
    rule as a cell (a job of the run's bound phase, before the timed cells, out of the
    caller's process); None when there is no
    server or the child did not return a bound (the caller computes it itself then)."""
    if os.environ.get(FORKSERVER_ENV, "1") == "0" or not hasattr(os, "fork"):
        return None
    server = _server()
    if server is None:
        return None

    def finish(*, rc: int | None, out_path: Path, **_: Any) -> StoredBound | None:
        if rc != 0 or not out_path.is_file():
            return None
        return StoredBound.from_json(json.loads(out_path.read_text(encoding="utf-8")))

    spec = {"instance": instance, "budget": budget.to_json(), "memory_mb": memory_mb}
    return _fork_job(server, "bound", spec, hard_deadline_s(budget.seconds, grace_s), finish)


def bounds_isolated(instances: list[dict[str, Any]], *, budget: BoundBudget,
                    memory_mb: int = DEFAULT_MEMORY_MB, grace_s: float = DEFAULT_GRACE_S
                    ) -> list[StoredBound] | None:
    """`lowerbound.compute_bounds` of `instances` (small ones stepped together, the same
    values as one by one), in one forked child of the cell server under the memory limit and
    the deadline of one bound (they share the budget's clock); None as `bound_isolated`."""
    if os.environ.get(FORKSERVER_ENV, "1") == "0" or not hasattr(os, "fork"):
        return None
    server = _server()
    if server is None:
        return None

    def finish(*, rc: int | None, out_path: Path, **_: Any) -> list[StoredBound] | None:
        if rc != 0 or not out_path.is_file():
            return None
        found = json.loads(out_path.read_text(encoding="utf-8"))
        return [StoredBound.from_json(b) for b in found]

    spec = {"instances": instances, "budget": budget.to_json(), "memory_mb": memory_mb}
    return _fork_job(server, "bounds", spec, hard_deadline_s(budget.seconds, grace_s), finish)


# ---------------------------------------------------------------------------------------------
# The forkserver: server side


def _snapshot_entry_points() -> None:
    """Read the solver entry points once in the server, not in every child (scanning the
    installed distributions costs ~10-30 ms, as much as a cheap cell). The installed packages
    and the environment are those of the server's start; a changed environment starts a new
    server (`_server`). Only the server and its children see the snapshot."""
    try:
        from importlib.metadata import entry_points

        from aoibench.solvers import registry

        group = registry.ENTRY_POINT_GROUP
        eps = entry_points(group=group)

        def cached(**kw: Any) -> Any:
            return eps if kw == {"group": group} else entry_points(**kw)

        registry.entry_points = cached  # type: ignore[assignment]
    except Exception:  # noqa: BLE001 - without the snapshot every child reads them itself
        pass


def _serve() -> int:
    """Preload, then fork a child per request line on stdin; report pids and wait statuses on
    stdout (one JSON line each). Exits, killing its children's groups, when stdin closes."""
    import importlib
    import selectors

    for name in PRELOAD:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 - a child imports (and reports) it again
            pass
    _snapshot_entry_points()
    import gc

    gc.collect()
    gc.freeze()  # the preloaded objects: a child's collections never touch (so copy) them
    out_fd = sys.stdout.fileno()
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    children: dict[int, int] = {}  # pid -> request id

    def send(msg: dict[str, Any]) -> None:
        data = (json.dumps(msg) + "\n").encode("utf-8")
        while data:
            data = data[os.write(out_fd, data):]

    def reap() -> None:
        while children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            rid = children.pop(pid, None)
            if rid is not None:
                send({"id": rid, "status": status})

    sel = selectors.DefaultSelector()
    sel.register(0, selectors.EVENT_READ)
    sel.register(wake_r, selectors.EVENT_READ)
    send({"ready": True, "pid": os.getpid(), "package": _package_dir()})
    buf = b""
    while True:
        for key, _ in sel.select():
            if key.fd == wake_r:
                try:
                    while os.read(wake_r, 4096):
                        pass
                except BlockingIOError:
                    pass
                continue
            data = os.read(0, 1 << 16)
            if not data:  # the parent is gone or done: so are its cells
                for pid in list(children):
                    _killpg(pid)
                return 0
            buf += data
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                req = json.loads(line)
                if req.get("kind") == "warm":  # in this process: the cells inherit it
                    send({"id": req["id"], "warmed": _warm_here(req["entries"])})
                    continue
                if "instance" in req["spec"]:  # a batch of bounds parses its own, in its child
                    _preparse(req["spec"]["instance"])
                try:
                    pid = os.fork()
                except OSError as exc:
                    send({"id": req["id"], "error": f"{type(exc).__name__}: {exc}"})
                    continue
                if pid == 0:
                    _forked_child(req, (wake_r, wake_w))  # never returns
                try:
                    os.setpgid(pid, pid)  # as the child does: no race with a kill
                except OSError:
                    pass
                children[pid] = req["id"]
                send({"id": req["id"], "pid": pid})
        reap()


def _warm_here(entries: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The server's warm-ups (`warm_up_solver` of each entry), then torch held to one thread
    (an OpenMP pool started before a fork hangs the child's first parallel op) and the new
    objects frozen, as the preloaded ones are."""
    import gc

    done = {warm_key(e): warm_up_solver(e).to_json() for e in entries}
    torch = sys.modules.get("torch")
    if torch is not None:
        try:
            torch.set_num_threads(1)
        except Exception:  # noqa: BLE001 - a torch that cannot say so is left as it is
            pass
    gc.collect()
    gc.freeze()
    return done


#: Instances the server parsed (tables included) before forking, by hash: every child of the
#: server inherits them instead of parsing the YAML and building the tables again.
_PARSED: dict[str, Any] = {}
PARSED_MAX = 64


def _preparse(instance: dict[str, Any]) -> None:
    """Parse a request's instance in the server (once per hash), so the child starts with it;
    an instance that does not parse is left to the child, which reports the error."""
    h = instance.get("hash")
    if not h or h in _PARSED:
        return
    try:
        from aoibench.harness.cells import InstanceSource

        inst = InstanceSource(**instance).load()
        inst.tables  # noqa: B018 - built once here, inherited by every child
    except Exception:  # noqa: BLE001 - the child parses it again and reports what happens
        return
    if len(_PARSED) >= PARSED_MAX:
        _PARSED.pop(next(iter(_PARSED)))
    _PARSED[h] = inst


def _load_instance(instance: dict[str, Any]) -> Any:
    """The instance of a spec: the server's parsed copy when it has one, else parsed here."""
    inst = _PARSED.get(instance.get("hash", ""))
    if inst is not None:
        return inst
    from aoibench.harness.cells import InstanceSource

    return InstanceSource(**instance).load()


def _forked_child(req: dict[str, Any], close_fds: tuple[int, ...]) -> None:
    """In the forked child: become a group leader, take stdio from /dev/null and the stderr
    file, run the cell, and leave with its exit code (never back into the server's loop)."""
    code = 1
    try:
        os.setpgid(0, 0)
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        for fd in close_fds:
            os.close(fd)
        null = os.open(os.devnull, os.O_RDWR)
        os.dup2(null, 0)
        os.dup2(null, 1)
        err = os.open(req["err"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.dup2(err, 2)
        os.close(null)
        os.close(err)
        os.chdir(req["cwd"])
        run = {"bound": _run_bound, "bounds": _run_bounds}.get(req.get("kind"), _run_cell)
        code = run(req["spec"], req["out"])
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # noqa: BLE001 - reported through stderr, like an uncaught error
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stderr.flush()
        finally:
            os._exit(code)


# ---------------------------------------------------------------------------------------------
# The cell process (forked or spawned)


def _exit_with_parent() -> None:
    """End this cell process when its parent dies (a SIGKILLed `aoibench run`, Ray worker or
    cell server leaves no orphan solver behind: it sits in its own group, out of reach)."""
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(0.5)
            if os.getppid() != parent:
                os._exit(3)

    threading.Thread(target=watch, daemon=True, name="aoibench-parent-watch").start()


def _statm_mib() -> tuple[float, float]:
    """This process's address space and resident set now, in MiB (/proc/self/statm)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as fh:
            size, resident = fh.read().split()[:2]
    except (OSError, ValueError):
        return 0.0, 0.0
    page = os.sysconf("SC_PAGE_SIZE") / (1 << 20)
    return int(size) * page, int(resident) * page


#: The address space and resident set this job process had when it started (what it inherited
#: from the server at the fork: preloaded modules, warmed solvers, parsed instances).
_INHERITED: tuple[float, float] = (0.0, 0.0)


def _enter_job(spec: dict[str, Any]) -> int:
    """What every job process does first: exit with its parent, and hold itself to the spec's
    memory limit (0: none), which it returns. The limit is the job's own: RLIMIT_AS is set to
    the address space it inherited at the fork plus the limit, so the server's preloaded
    modules, warmed solvers and caches do not eat it. The same limit is the one the solvers'
    own size checks hold to (`drl_base.cell_memory_mb`)."""
    global _INHERITED
    _exit_with_parent()
    _reset_peak_rss()
    _INHERITED = _statm_mib()
    memory_mb = int(spec.get("memory_mb") or 0)
    os.environ["AOIBENCH_CELL_MEMORY_MB"] = str(memory_mb)
    if memory_mb > 0:
        import resource

        limit = int((_INHERITED[0] + memory_mb) * 1024 * 1024)
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    return memory_mb


def _reset_peak_rss() -> None:
    """Reset this process's resident high-water mark to its current resident set. A forked
    child's mark starts at the *server's* peak (the kernel copies it with the address space),
    so a server that once held a large instance or a DRL learner would inflate every later
    cell's peak; `5` in clear_refs resets it (Linux 4.0+; elsewhere the mark stays)."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        pass


def _peak_rss_mib() -> float:
    """VmHWM (which `_reset_peak_rss` resets), else ru_maxrss."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except (OSError, ValueError, IndexError):
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def own_peak_rss_mib() -> float:
    """The job's own peak resident memory in MiB: its high-water mark (reset at its start to
    the resident set inherited at the fork) less what it inherited."""
    return round(max(_peak_rss_mib() - _INHERITED[1], 0.0), 1)


def _write_result(path: str, text: str) -> None:
    """The child's result for its parent: written under another name and renamed (a child
    killed while writing leaves no half file), not synced to disk (the parent reads it as
    soon as the child exits and then deletes it; the cell file the parent stores is synced)."""
    tmp = f"{path}.part"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(tmp, path)


def _run_cell(spec: dict[str, Any], out_path: str) -> int:
    """The child: limit its own memory, load the instance, solve, score, write the row."""
    memory_mb = _enter_job(spec)

    from aoibench.harness.cell import solve_cell
    from aoibench.harness.cells import CellSpec

    cell = CellSpec.from_json({k: v for k, v in spec.items() if k != "memory_mb"})
    warm = None
    if spec.get("spawned"):  # no server warmed it: this process does, before the clock
        warm = warm_up_solver(warm_entry(spec))
        if warm.error is not None:
            _write_result(out_path, json.dumps(_warm_failure(spec, warm)) + "\n")
            return 0
        if spec.get("warm_marker"):
            Path(spec["warm_marker"]).touch()  # the parent's deadline starts now
    inst = _load_instance(spec["instance"])
    row = solve_cell(inst, cell.solver, seed=cell.seed, time_limit_s=cell.time_limit_s,
                     options=cell.config, bound_check=False,  # the parent checks the bound
                     solver_file=cell.solver_file)
    if row["status"] == "killed" and memory_mb > 0:
        row["message"] = f"out of memory (limit {memory_mb} MB): {row['message']}"
    row["peak_rss_mib"] = own_peak_rss_mib()
    if warm is not None:
        row["warmup_s"] = warm.seconds
    _write_result(out_path, json.dumps(row, default=str) + "\n")
    return 0


def _run_bound(spec: dict[str, Any], out_path: str) -> int:
    """A bound job: the instance's stored bound under its budget (`lowerbound.compute_bound`)."""
    _enter_job(spec)
    from aoibench.harness.lowerbound import BoundBudget, compute_bound

    inst = _load_instance(spec["instance"])
    bound = compute_bound(inst, BoundBudget.from_json(spec["budget"]))
    _write_result(out_path, json.dumps(bound.to_json()) + "\n")
    return 0


def _run_bounds(spec: dict[str, Any], out_path: str) -> int:
    """A batch of bounds (`lowerbound.compute_bounds`), their JSON in the instances' order."""
    _enter_job(spec)
    from aoibench.harness.lowerbound import BoundBudget, compute_bounds

    insts = [_load_instance(i) for i in spec["instances"]]
    found = compute_bounds(insts, BoundBudget.from_json(spec["budget"]))
    _write_result(out_path, json.dumps([b.to_json() for b in found]) + "\n")
    return 0


def _child(spec_path: str, out_path: str) -> int:
    """The spawned cell process: read the spec file, run the cell."""
    spec = json.loads(Path(spec_path).read_text(encoding="utf-8"))
    return _run_cell({**spec, "spawned": True}, out_path)


def main(argv: list[str]) -> int:
    """`--serve` (the cell server) or `SPEC OUT` (one spawned cell); started by
    `_python_command`, never with `-m` (which puts the current folder first on sys.path)."""
    if argv == ["--serve"]:
        return _serve()
    return _child(argv[0], argv[1])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
