"""One run per output folder: `aoibench run` holds an exclusive lock on `OUT/.run.lock`.

The lock is an `flock` on that file, so the kernel drops it when the holding process dies in
any way (SIGKILL included): a lock left behind by a dead run is simply free, and the next run
takes it over (and says so). While a run holds the file, it names that run (pid, host, start
time, command) so a second run can say who is in its way; a run that ends cleanly empties it.
The file is never deleted: unlinking it while another run waits on it would let two runs hold
two different files.

`aoibench report` and `verify` only read a folder and take no lock.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from aoibench.problem import InputError

LOCK_NAME = ".run.lock"
POLL_S = 0.2


def lock_path(out: Path) -> Path:
    return Path(out) / LOCK_NAME


def read_holder(out: Path) -> dict[str, Any]:
    """What the lock file says about its last holder ({} when unreadable)."""
    try:
        data = json.loads(lock_path(out).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def describe(holder: dict[str, Any]) -> str:
    if not holder:
        return "another process (it has not written its details yet)"
    return (f"pid {holder.get('pid')} on {holder.get('host')}, started "
            f"{holder.get('started')}: {holder.get('command', '')}").rstrip(": ")


def _try_lock(fd: int) -> bool:
    import fcntl

    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


@contextmanager
def run_lock(out: Path, *, wait: bool = False,
             notify: Callable[[str], None] | None = None) -> Iterator[dict[str, Any]]:
    """Hold the run lock of `out` (created if needed) for the `with` block.

    When another live process holds it: with `wait`, tell `notify` who and block until it is
    free; otherwise raise `InputError` naming the holder (exit code 2). Taking over the lock of
    a run that died is reported through `notify` too.
    """
    notify = notify or (lambda msg: None)
    path = lock_path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    # No O_TRUNC: opening must not wipe the holder's details before we hold the lock.
    # O_NOFOLLOW: a symbolic link planted as the lock file must not make us truncate its target.
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
    except OSError as exc:
        raise InputError(f"cannot open the run lock {path} ({exc.strerror})",
                         source=str(out)) from None
    try:
        if not _try_lock(fd):
            who = describe(read_holder(out))
            if not wait:
                raise InputError(
                    f"output folder is in use by {who}; wait for that run to finish, pass "
                    "--wait to wait for it, or choose another --out", source=str(out))
            notify(f"waiting: {out} is in use by {who}")
            while not _try_lock(fd):
                time.sleep(POLL_S)  # polling keeps Ctrl-C working while we wait
        else:
            stale = read_holder(out)
            if stale:  # a clean end empties the file: its holder died holding it
                notify(f"taking over the lock of a run that ended without releasing it "
                       f"({describe(stale)})")
        holder = {
            "pid": os.getpid(), "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "command": " ".join(["aoibench", *sys.argv[1:]])[:500],
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(holder) + "\n").encode("utf-8"), 0)
        try:
            yield holder
        finally:
            os.ftruncate(fd, 0)  # released while alive: the next run finds no stale holder
    finally:
        os.close(fd)  # closing drops the flock
