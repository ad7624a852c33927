"""Atomic file writes: a temporary file in the target's folder, renamed over the target.

A reader sees the old file or the new one, never a half-written one, and an
interrupted write leaves the target as it was. :mod:`adjointdoc.io` re-exports
these for the NetCDF writers.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from adjointdoc.errors import OutputError

__all__ = ["atomic_path", "atomic_write_text", "publish_mode"]


def _check_target(path: Path, overwrite: bool) -> None:
    parent = path.parent
    if path.exists() and not overwrite:
        raise OutputError(
            f"output {str(path)!r} exists; pass overwrite=True (--overwrite) or choose another path"
        )
    if not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputError(f"cannot create output folder {str(parent)!r}: {e.strerror}") from e
    if not os.access(parent, os.W_OK):
        raise OutputError(
            f"output folder {str(parent)!r} is not writable; choose a folder you can write to"
        )


def _umask() -> int:
    try:  # Linux reports it without changing it
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0o022)  # elsewhere: read it by setting it, and restore it at once
    os.umask(old)
    return old


def publish_mode(path) -> None:
    """Give a finished temporary file the mode a plain ``open`` would: 0666 less the umask.

    ``tempfile.mkstemp`` creates files 0600, so results renamed from one would be
    readable by their owner only (0644 is expected under the usual umask 022).
    """
    os.chmod(path, 0o666 & ~_umask())


@contextlib.contextmanager
def atomic_path(path, *, overwrite: bool = True):
    """Yield a temporary path in the target's folder; rename it over ``path`` on success.

    On any exception, KeyboardInterrupt included, the temporary file is removed
    and ``path`` is left as it was: a reader sees the old file or the new one.
    """
    path = Path(path)
    _check_target(path, overwrite)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        publish_mode(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_text(path, text: str, *, overwrite: bool = True) -> Path:
    """Write a text file atomically."""
    with atomic_path(path, overwrite=overwrite) as tmp, open(tmp, "w") as f:
        f.write(text)
    return Path(path)
