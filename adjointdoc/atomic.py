"""Atomic file writes: a temporary file in the target's folder, renamed over the target.

A reader sees the old file or the new one, never a half-written one, and an
interrupted or failed write leaves the target as it was. :mod:`adjointdoc.io`
re-exports these for the NetCDF writers.

A full device is told apart from other faults: ``ENOSPC`` or ``EDQUOT`` from
the operating system, or any other error (HDF5 reports a full disk only as
"NetCDF: HDF error") while the folder's device has less than
:data:`FULL_BYTES` free, is a :class:`~adjointdoc.errors.DiskFullError` naming
the file, what was reported and the free space.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from pathlib import Path

from adjointdoc.errors import DiskFullError, OutputError

__all__ = ["FULL_BYTES", "atomic_path", "atomic_write_text", "disk_full", "free_bytes",
           "publish_mode"]

#: below this many free bytes on the target's device, a failed write counts as a full disk
FULL_BYTES = 1 << 20
#: the errors a full device (or an exhausted quota) gives
FULL_ERRNOS = frozenset({errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)})


def _check_target(path: Path, overwrite: bool) -> None:
    parent = path.parent
    if path.is_dir():
        raise OutputError(f"output {str(path)!r} is a folder; give a file name, or remove "
                          f"the folder")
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


def free_bytes(folder: str | os.PathLike) -> int | None:
    """Bytes an unprivileged user may still write on ``folder``'s device (None if unknown)."""
    try:
        st = os.statvfs(folder)
    except (OSError, ValueError, AttributeError):
        return None
    return st.f_bavail * st.f_frsize


def _errno_of(exc: BaseException) -> int | None:
    """The errno of ``exc`` or of an exception it was raised from (libraries wrap them)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno is not None:
            return exc.errno
        exc = exc.__cause__ or exc.__context__
    return None


def disk_full(exc: BaseException, path: str | os.PathLike) -> DiskFullError | None:
    """The :class:`DiskFullError` for a write of ``path`` that failed with ``exc``, or None.

    ``exc`` means a full device if it (or its cause) carries ``ENOSPC`` or
    ``EDQUOT``, or if ``path``'s folder has less than :data:`FULL_BYTES` free
    (a library that hides the errno, as HDF5 does).
    """
    if isinstance(exc, DiskFullError):
        return exc
    if not isinstance(exc, Exception):
        return None  # an interrupt is not a full disk
    folder = Path(path).parent
    code = _errno_of(exc)
    free = free_bytes(folder)
    if code in FULL_ERRNOS:
        reason = os.strerror(code)
    elif free is not None and free < FULL_BYTES:
        reason = f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:200]
    else:
        return None
    left = "" if free is None else f"; {free // 1024} kB free"
    return DiskFullError(
        f"no space left on the device writing {str(path)!r} ({reason}{left}): free space, "
        f"then run the command again (the previous file there, if any, is kept)",
        path=str(path), reason=reason, free=free)


def _fsync(path: str) -> None:
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_folder(folder: Path) -> None:
    # the rename itself survives a crash only once the folder is on disk
    with contextlib.suppress(OSError, AttributeError):
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_path(path, *, overwrite: bool = True):
    """Yield a temporary path in the target's folder; rename it over ``path`` on success.

    The temporary file is flushed to disk (``fsync``) before the rename. On any
    exception, KeyboardInterrupt included, the temporary file is removed and
    ``path`` is left as it was: a reader sees the old file or the new one.

    Raises
    ------
    OutputError
        If the target is a folder, exists and ``overwrite`` is False, or its folder
        cannot be created or written.
    DiskFullError
        If the device is full (see :func:`disk_full`); the previous file is kept.
    """
    path = Path(path)
    _check_target(path, overwrite)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        yield tmp
        _fsync(tmp)
        publish_mode(tmp)
        os.replace(tmp, path)
        _fsync_folder(path.parent)
    except BaseException as e:
        full = disk_full(e, path)
        if full is not None and full is not e:
            _remove(tmp)  # before the message: the space it held is free again
            raise full from e
        raise
    finally:
        _remove(tmp)


def _remove(tmp: str | None) -> None:
    if tmp is None:
        return
    with contextlib.suppress(FileNotFoundError):
        if not stat.S_ISDIR(os.lstat(tmp).st_mode):
            os.unlink(tmp)


def atomic_write_text(path, text: str, *, overwrite: bool = True) -> Path:
    """Write a text file atomically (see :func:`atomic_path`)."""
    with atomic_path(path, overwrite=overwrite) as tmp, open(tmp, "w") as f:
        f.write(text)
    return Path(path)
