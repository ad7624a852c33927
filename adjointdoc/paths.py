"""Input files that must be regular files, checked before anything reads them.

A FIFO blocks the reader until a writer appears (a signal handler that only
asks the run to stop then never ends it), a character device such as
``/dev/urandom`` or ``/dev/zero`` never ends, and a folder or a socket cannot be
read at all. Every input path is therefore looked at with ``stat`` first, then
opened without blocking (``O_NONBLOCK``, ``O_NOCTTY``) and checked again on the
open descriptor (the path may have been replaced in between); only a readable
regular file of a bounded size is read.

No imports beyond the standard library: the command line checks its inputs
before NumPy loads.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from adjointdoc.errors import ValidationError

__all__ = ["MAX_SCENARIO_BYTES", "MAX_TOML_BYTES", "file_kind", "check_regular_file",
           "read_regular_file"]

#: the largest scenario file read: a scenario is a few dozen keys, well under 10 kB
MAX_SCENARIO_BYTES = 1_000_000
#: the largest other TOML file read (a study file may list long sweeps)
MAX_TOML_BYTES = 16_000_000

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
    (stat.S_ISLNK, "a symbolic link"),
)


def file_kind(mode: int) -> str:
    """``"a regular file"``, ``"a folder"``, ``"a FIFO (named pipe)"``, ... for ``st_mode``."""
    if stat.S_ISREG(mode):
        return "a regular file"
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"


def _size(n: int) -> str:
    return f"{n / 1e6:.3g} MB" if n >= 1e5 else f"{n} bytes"


def _not_regular(what: str, shown: str, mode: int, hint: str) -> str:
    if stat.S_ISDIR(mode):
        return f"{what} {shown!r} is a folder; {hint}"
    return f"{what} {shown!r} is {file_kind(mode)}, not a regular file; {hint}"


def _open_regular(path: str | Path, what: str, hint: str, error: type[Exception]) -> int:
    """An open, non-blocking descriptor of the regular file ``path``; else ``error``."""
    shown = str(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{what} {shown!r} does not exist; {hint}") from None
    except NotADirectoryError:
        raise error(f"{what} {shown!r} does not exist (a part of the path is a file); "
                    f"{hint}") from None
    except (OSError, ValueError) as e:
        why = getattr(e, "strerror", None) or str(e)
        raise error(f"{what} {shown!r} cannot be used ({why}); {hint}") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(_not_regular(what, shown, st.st_mode, hint))
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except PermissionError:
        raise error(f"{what} {shown!r} is not readable (permission denied); give a file you "
                    f"can read, or change its permissions") from None
    except OSError as e:
        raise error(f"cannot open {what} {shown!r} ({e.strerror}); {hint}") from None
    try:
        again = os.fstat(fd)
    except OSError as e:
        os.close(fd)
        raise error(f"cannot open {what} {shown!r} ({e.strerror}); {hint}") from None
    if not stat.S_ISREG(again.st_mode):  # replaced between the stat and the open
        os.close(fd)
        raise error(_not_regular(what, shown, again.st_mode, hint))
    return fd


def check_regular_file(path: str | Path, what: str = "file", *,
                       hint: str = "give the path of a .nc file",
                       error: type[Exception] = ValidationError) -> Path:
    """Check that ``path`` is an existing, readable regular file, without reading it.

    Parameters
    ----------
    path : path
        The input to check.
    what : str
        Names the input in the messages (``"file"``, ``"scenario file"``, ``"--agents"``).
    hint : str
        The fix, ending each message.
    error : exception class
        Raised on failure (default :class:`~adjointdoc.errors.ValidationError`).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    error
        If ``path`` does not exist, is a folder, a FIFO, a device, a socket, or
        cannot be opened for reading; one line naming the path, what it is and ``hint``.
        Nothing blocks: a FIFO is refused without waiting for a writer.
    """
    os.close(_open_regular(path, what, hint, error))
    return Path(path)


def read_regular_file(path: str | Path, what: str = "file", *, max_bytes: int,
                      hint: str = "give the path of a regular file",
                      error: type[Exception] = ValidationError) -> bytes:
    """The bytes of the regular file ``path``, of at most ``max_bytes``.

    Checked as :func:`check_regular_file` does, then read from the checked
    descriptor; a file larger than ``max_bytes`` (also one growing while it is
    read) is refused before it is read whole.

    Raises
    ------
    error
        As :func:`check_regular_file`, or if the file exceeds ``max_bytes``.
    """
    fd = _open_regular(path, what, hint, error)
    try:
        size = os.fstat(fd).st_size
        too_big = error(f"{what} {str(path)!r} is {_size(max(size, max_bytes + 1))}, above the "
                        f"{_size(max_bytes)} a {what} may have; {hint}")
        if size > max_bytes:
            raise too_big
        chunks, total = [], 0
        while True:
            try:
                chunk = os.read(fd, min(1 << 20, max_bytes + 1 - total))
            except OSError as e:
                if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    raise error(f"{what} {str(path)!r} cannot be read without blocking; "
                                f"{hint}") from None
                raise error(f"cannot read {what} {str(path)!r} ({e.strerror}); {hint}") \
                    from None
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > max_bytes:
                raise too_big
        return b"".join(chunks)
    finally:
        os.close(fd)
