"""Output folders: preparation, ownership and an advisory lock held for the run.

Two commands writing into one folder lose work silently: two ``run`` commands
share one ``checkpoint.npz`` and one ``solution.nc``, and ``paper`` replaces a
run's ``summary.json``. Every command that writes a folder therefore

1. prepares it with :func:`prepare_folder` (it must be a folder, creatable and
   writable);
2. holds :class:`OutputLock` while it works: an advisory ``flock`` on
   ``FOLDER/.adjointdoc.lock``, which records the holder's PID, host, command
   and start time. A second command refuses with the holder's PID. The kernel
   drops the lock when its process dies, so a lock file left by a killed run is
   taken over, with a warning naming the dead holder;
3. refuses, with :func:`check_owner`, a folder holding another command's
   outputs unless ``--overwrite`` is given.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import socket
import stat
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

from adjointdoc.errors import OutputError
from adjointdoc.paths import file_kind

__all__ = ["LOCK_NAME", "OUTPUTS", "OutputLock", "StaleLockWarning", "prepare_folder",
           "check_owner"]

LOCK_NAME = ".adjointdoc.lock"
#: files that mark a folder as holding one command's outputs
OUTPUTS = {
    "run": ("solution.nc", "checkpoint.npz"),
    "paper": ("table1.csv", "fig1.nc"),
    "study": ("cases",),
}


class StaleLockWarning(UserWarning):
    """A lock file of a process that no longer holds it was taken over."""


def prepare_folder(path: str | Path, option: str = "--out") -> Path:
    """Create ``path`` if needed and check that it is a writable folder.

    Raises
    ------
    OutputError
        If ``path`` is a file, cannot be created or is not writable; the message
        names ``option``.
    """
    out = Path(path)
    try:
        if out.exists() and not out.is_dir():
            raise OutputError(f"{option} {str(path)!r} is a file; give a folder")
        out.mkdir(parents=True, exist_ok=True)
    except OutputError:
        raise
    except OSError as e:
        raise OutputError(
            f"cannot create the output folder {str(path)!r}: {e.strerror}; choose another "
            f"{option}"
        ) from e
    try:
        # a fresh name (O_EXCL): a planted symbolic link cannot redirect the probe
        fd, probe = tempfile.mkstemp(prefix=".adjointdoc-write-test-", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputError(
            f"the output folder {str(path)!r} is not writable ({e.strerror}); choose another "
            f"{option}"
        ) from e
    return out


def check_owner(folder: str | Path, command: str, overwrite: bool) -> None:
    """Refuse a folder that holds another command's outputs, unless ``overwrite``.

    Raises
    ------
    OutputError
        Naming the other command, the files found and the fix.
    """
    folder = Path(folder)
    for other, names in OUTPUTS.items():
        found = [n for n in names if other != command and (folder / n).exists()]
        if found and not overwrite:
            fix = ("pass --overwrite to write there anyway or choose another --out"
                   if command != "study" else "choose another --out")
            raise OutputError(
                f"{str(folder)!r} holds the outputs of 'adjointdoc {other}' "
                f"({', '.join(found)}); 'adjointdoc {command}' would mix its own outputs with "
                f"them (both write summary.json or NetCDF files there): {fix}"
            )


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, under another user
        return True
    except OSError:
        return False
    return True


def _describe(holder: dict) -> str:
    what = f"adjointdoc {holder.get('command', '?')}"
    started = holder.get("started")
    if isinstance(started, int | float):
        what += f", started {time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(started))}"
    host = holder.get("host")
    if host and host != socket.gethostname():
        what += f", on {host}"
    return what


class OutputLock:
    """Advisory lock on an output folder, held while a command writes there.

    Parameters
    ----------
    folder : path
        An existing folder (see :func:`prepare_folder`).
    command : str
        The command taking the lock, recorded for the messages.
    warn : callable, optional
        ``warn(message)`` when a stale lock is taken over; default
        :func:`warnings.warn` with :class:`StaleLockWarning`.

    Raises
    ------
    OutputError
        On entry, if another live process holds the lock; the message names its
        PID and command.

    Notes
    -----
    The lock is ``fcntl.flock(LOCK_EX | LOCK_NB)`` on ``FOLDER/.adjointdoc.lock``.
    The file is removed on release. A process that opened the file just before
    the release could lock the removed inode, so after locking, the inode of the
    open file is compared with the one at the path and the attempt repeated if
    they differ. Where ``flock`` is not supported (some network file systems),
    the recorded PID decides: a live PID on this host holds the folder.
    """

    def __init__(self, folder: str | Path, command: str,
                 warn: Callable[[str], None] | None = None):
        self.path = Path(folder) / LOCK_NAME
        self.command = command
        self._warn = warn or (lambda m: warnings.warn(m, StaleLockWarning, stacklevel=3))
        self._fd: int | None = None

    # ---------------------------------------------------------------- helpers
    def _read(self, fd: int) -> dict:
        try:
            os.lseek(fd, 0, os.SEEK_SET)
            text = os.read(fd, 4096).decode("utf-8", "replace")
            holder = json.loads(text) if text.strip() else {}
        except (OSError, ValueError):
            return {"unreadable": True}
        return holder if isinstance(holder, dict) else {"unreadable": True}

    def _refuse(self, holder: dict) -> OutputError:
        pid = holder.get("pid", "unknown")
        return OutputError(
            f"the output folder {str(self.path.parent)!r} is in use by another process (PID "
            f"{pid}, {_describe(holder)}); wait for it to finish or choose another --out "
            f"(the lock is {str(self.path)!r})"
        )

    def _record(self, fd: int) -> None:
        me = {"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
              "started": time.time()}
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, json.dumps(me).encode())
        os.fsync(fd)

    def _take_over(self, holder: dict) -> None:
        pid = holder.get("pid")
        if holder and pid != os.getpid():
            state = "no longer running" if not isinstance(pid, int) or not _alive(pid) \
                else "no longer holding it"
            self._warn(
                f"took over the stale lock {str(self.path)!r} of PID {pid} "
                f"({_describe(holder)}), which is {state}; its outputs in the folder may be "
                f"incomplete"
            )

    def _open(self) -> int:
        """The lock file, opened without following a link and checked to be a regular file.

        A symbolic link at the lock's path could point outside the folder, and the
        lock record would overwrite its target; a FIFO or a device cannot hold a
        record. Either is refused, naming the fix.
        """
        flags = (os.O_RDWR | os.O_CREAT | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0)
                 | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0))
        try:
            fd = os.open(self.path, flags, 0o644)
        except OSError as e:
            if os.path.islink(self.path):
                raise OutputError(
                    f"the lock file {str(self.path)!r} is a symbolic link (to "
                    f"{os.readlink(self.path)!r}); adjointdoc writes its lock only inside the "
                    f"output folder, so remove the link"
                ) from None
            if os.path.isdir(self.path):
                raise OutputError(
                    f"the lock file {str(self.path)!r} is a folder; remove it (adjointdoc "
                    f"creates the lock file itself)"
                ) from None
            raise OutputError(
                f"cannot create the lock file {str(self.path)!r}: {e.strerror}; choose a "
                f"writable --out"
            ) from e
        try:
            mode = os.fstat(fd).st_mode
        except OSError as e:
            os.close(fd)
            raise OutputError(f"cannot open the lock file {str(self.path)!r}: {e.strerror}") \
                from e
        if not stat.S_ISREG(mode):
            os.close(fd)
            raise OutputError(
                f"the lock file {str(self.path)!r} is {file_kind(mode)}, not a regular file; "
                f"remove it (adjointdoc creates the lock file itself)"
            )
        return fd

    # ----------------------------------------------------------------- acquire
    def acquire(self) -> OutputLock:
        """Take the lock (see the class Notes)."""
        # lazy: POSIX only
        import fcntl

        for _ in range(20):
            fd = self._open()
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                holder = self._read(fd)
                os.close(fd)
                if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise self._refuse(holder) from None
                return self._acquire_by_pid()
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path, follow_symlinks=False).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the file was released and removed meanwhile: try again
                os.close(fd)
                continue
            self._take_over(self._read(fd))
            self._record_or_refuse(fd)
            self._fd = fd
            return self
        raise OutputError(f"could not lock {str(self.path)!r}: it keeps being replaced")

    def _acquire_by_pid(self) -> OutputLock:
        # no flock on this file system: a live PID on this host holds the folder
        fd = self._open()
        holder = self._read(fd)
        pid = holder.get("pid")
        if (isinstance(pid, int) and pid != os.getpid() and _alive(pid)
                and holder.get("host") in (None, socket.gethostname())):
            os.close(fd)
            raise self._refuse(holder)
        self._take_over(holder)
        self._record_or_refuse(fd)
        self._fd = fd
        return self

    def _record_or_refuse(self, fd: int) -> None:
        # lazy: the atomic writers' disk-full test, only on a failed write
        from adjointdoc.atomic import disk_full

        try:
            self._record(fd)
        except OSError as e:
            os.close(fd)
            with contextlib.suppress(OSError):
                os.unlink(self.path)
            full = disk_full(e, self.path)
            if full is not None:
                raise full from e
            raise OutputError(f"cannot write the lock file {str(self.path)!r}: {e.strerror}; "
                              f"choose a writable --out") from e

    def release(self) -> None:
        """Remove the lock file and drop the lock (idempotent)."""
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            # only the lock file this process holds, not one put at the path since
            if os.stat(self.path, follow_symlinks=False).st_ino == os.fstat(self._fd).st_ino:
                os.unlink(self.path)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
