"""Writing files so that readers and concurrent writers never see half of one.

Every temporary file gets a unique name (`tempfile.mkstemp`) in its target's folder, so two
writers of the same target never share a temporary file, and `os.replace` makes the switch
atomic on POSIX file systems.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def _default_mode() -> int:
    """The mode `open()` would give a new file (0o666 less the umask); `mkstemp` gives 0o600,
    which would hide results from collaborators sharing a folder."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


_MODE = _default_mode()


def atomic_write_with(path: str | Path, write: Callable[[Path], None]) -> None:
    """Call `write(tmp)` on a uniquely named temporary file beside `path`, then move it into
    place: readers see the old or the new content, never half of it."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    os.close(fd)
    try:
        os.chmod(tmp, _MODE)
        write(Path(tmp))
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes, *, sync: bool = True) -> None:
    """Write bytes atomically (see `atomic_write_with`), synced to disk before the switch
    unless `sync` is False (a file derived from a synced one, which can be written again)."""

    def _write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            fh.write(data)
            if sync:
                fh.flush()
                os.fsync(fh.fileno())

    atomic_write_with(path, _write)


def atomic_write_text(path: str | Path, text: str, *, sync: bool = True) -> None:
    """Write UTF-8 text atomically (see `atomic_write_bytes`)."""
    atomic_write_bytes(path, text.encode("utf-8"), sync=sync)
