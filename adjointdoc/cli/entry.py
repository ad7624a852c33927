"""The entry point :func:`main`: one line per error, one exit code per kind of failure.

Before the argument parser loads Numba, the environment variables the libraries
read are checked (:mod:`adjointdoc.cli.environment`). While a command runs,
its output streams cannot stop it: a closed pipe (``adjointdoc run ... | head``),
a hung-up terminal or a full disk under a redirected stdout only ends the
printing (:class:`_Guarded`), the work and its files go on. SIGINT, SIGTERM and
SIGHUP end a command the same orderly way, with exit 130.
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import sys
import tempfile
import traceback
from pathlib import Path

from adjointdoc._version import __version__
from adjointdoc.cli.checks import check_paths
from adjointdoc.cli.codes import EXIT_INPUT, EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_NUMERIC
from adjointdoc.cli.commands import CHECKPOINT, resume_method
from adjointdoc.cli.environment import (
    check_drawing_environment,
    check_environment,
    check_numba_settings,
    check_threading_layer,
)
from adjointdoc.cli.parser import build_parser
from adjointdoc.errors import AdjointdocError, DiskFullError, NumericalError
from adjointdoc.interrupts import clear_stop, request_stop
from adjointdoc.paths import check_regular_file

__all__ = ["main"]

#: the commands, for naming one in an error raised before the parser runs
COMMANDS = ("paper", "verify", "run", "study", "plot", "animate", "evaluate", "fly")
#: commands that draw with Matplotlib
DRAWING = ("plot", "animate", "paper")
#: commands that run the Numba kernels
COMPUTING = ("run", "paper", "study", "verify", "evaluate", "fly")
#: the signals that end a command in order: the checkpoint is written, the lock released
STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP")
                     if hasattr(signal, name))
#: the errors of a full device or an exhausted quota
FULL_ERRNOS = frozenset({errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)})

_SIGNAL: dict[str, str | None] = {"name": None}


def _note(signum) -> None:
    with contextlib.suppress(ValueError):
        _SIGNAL["name"] = signal.Signals(signum).name


def _terminate(signum, frame):
    # SIGTERM or SIGHUP (a batch scheduler, ``kill``, a closed terminal) gets the same
    # orderly exit as Ctrl-C
    _note(signum)
    raise KeyboardInterrupt


def _stop_run(signum, frame):
    # ``run``: Ctrl-C, SIGTERM and SIGHUP stop the optimiser at its next accepted
    # iterate (checkpointed there); a second signal stops it at once
    _note(signum)
    if not request_stop():
        raise KeyboardInterrupt


def _quiet(unraisable) -> None:
    # After an interrupt: Ctrl-C or SIGTERM can land inside a library's constructor
    # (Numba loading a kernel from its cache), and the half-built object's finaliser
    # then fails at exit with "Exception ignored in ...". That is noise, not news.
    pass


class _Guarded:
    """A text stream whose write errors end its output, never the command.

    A closed pipe (EPIPE), a hung-up terminal (EIO), a full disk under a
    redirection (ENOSPC) or a closed descriptor (EBADF) raise ``OSError`` from
    ``write`` or ``flush``. The first one turns the stream off: its descriptor is
    pointed at ``os.devnull`` (as the Python documentation's note on SIGPIPE
    does), so that the interpreter's own flush at exit succeeds too, and later
    writes are dropped. Everything else is the wrapped stream's.
    """

    def __init__(self, stream):
        self._stream = stream
        self.broken = False

    def _off(self) -> None:
        self.broken = True
        with contextlib.suppress(OSError, ValueError, AttributeError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(devnull, self._stream.fileno())
            finally:
                os.close(devnull)

    def write(self, text: str) -> int:
        if not self.broken:
            try:
                return self._stream.write(text)
            except OSError:
                self._off()
        return len(text)

    def writelines(self, lines) -> None:
        for line in lines:
            self.write(line)

    def flush(self) -> None:
        if not self.broken:
            try:
                self._stream.flush()
            except OSError:
                self._off()

    def __getattr__(self, name):
        return getattr(self._stream, name)


@contextlib.contextmanager
def _guarded_output():
    """``sys.stdout`` and ``sys.stderr`` as :class:`_Guarded` streams, flushed at the end."""
    saved = sys.stdout, sys.stderr
    wrapped = [None if s is None else _Guarded(s) for s in saved]
    sys.stdout, sys.stderr = (w if w is not None else s for w, s in zip(wrapped, saved,
                                                                         strict=True))
    try:
        yield
    finally:
        for w in wrapped:
            if w is not None:
                w.flush()
        if sys.stdout is wrapped[0]:
            sys.stdout = saved[0]
        if sys.stderr is wrapped[1]:
            sys.stderr = saved[1]


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _internal_error(command: str, exc: BaseException) -> str:
    """Write the traceback of an unexpected exception to a file; the one-line report."""

    what = f"{type(exc).__name__}: {_one_line(exc)}"[:300]
    try:
        fd, path = tempfile.mkstemp(prefix=f"adjointdoc-{command}-", suffix=".log")
        with os.fdopen(fd, "w") as f:
            f.write(f"adjointdoc {__version__}, argv {sys.argv!r}\n")
            f.write("".join(traceback.format_exception(exc)))
        where = f"the full traceback is in {path}"
    except OSError as e:
        where = f"the traceback could not be written ({e.strerror})"
    return (f"adjointdoc {command}: internal error (a bug, exit {EXIT_INTERNAL}): {what}; "
            f"{where}; please report it")


def _interrupted(args) -> str:
    hint = ""
    if args.command == "run":
        ckpt = Path(args.out) / CHECKPOINT
        if ckpt.is_file():
            hint = f"; continue with --resume from {str(ckpt)!r}"
        else:
            hint = (f"; no checkpoint was written yet (the first comes after "
                    f"{args.checkpoint_every} iterations), so start the run again")
    by = f" by {_SIGNAL['name']}" if _SIGNAL["name"] else ""
    return (f"adjointdoc {args.command}: interrupted{by}; outputs already written are "
            f"complete{hint}")


def _kept_checkpoint(args) -> str:
    """What ``run`` can continue from after a write failed: the hint ending the message."""
    ckpt = Path(args.out) / CHECKPOINT
    if not ckpt.is_file():
        return "free space, then start the run again (no checkpoint was written yet)"
    # lazy: NumPy only after a failure, and only to name the iteration
    from adjointdoc.checkpoint import load_checkpoint

    try:
        it = f", iteration {load_checkpoint(ckpt).iteration},"
    except AdjointdocError:
        it = ""
    # a solution.nc already there (written before summary.json failed, or an older one)
    # is refused by a resume without --overwrite
    again = ("--resume --overwrite" if (Path(args.out) / "solution.nc").exists()
             else "--resume")
    return (f"free space, then continue with {again} (the last good checkpoint "
            f"{str(ckpt)!r}{it} is kept)")


def _disk_full(args, e: DiskFullError) -> str:
    free = "" if e.free is None else f"; {e.free // 1024} kB free"
    if args.command != "run":
        return str(e)
    return (f"no space left on the device writing {e.path!r} ({e.reason}{free}): "
            f"{_kept_checkpoint(args)}")


def _command_of(argv: list[str] | None) -> str:
    """The command named on the command line, or "" (for errors before the parser runs)."""
    args = sys.argv[1:] if argv is None else argv
    first = next((str(a) for a in args if not str(a).startswith("-")), "")
    return first if first in COMMANDS else ""


def _check_inputs(args) -> None:
    """The files the command reads are regular files (a FIFO or a device never ends)."""
    for option, attr in (("file", "file"), ("--agents file", "agents")):
        value = getattr(args, attr, None)
        # a missing file is the command's to report, after its checks of the outputs
        if value and os.path.lexists(value):
            check_regular_file(value, option, hint="give the path of a .nc file")
    if args.command == "run" and args.resume and args.maxiter >= 1:
        ckpt = Path(args.out) / CHECKPOINT
        if os.path.lexists(ckpt):  # a missing one: cmd_run says there is nothing to resume
            # lazy: NumPy loads only to read a checkpoint
            from adjointdoc.checkpoint import check_resumable, load_checkpoint

            ck = load_checkpoint(ckpt)
            # a run of initial=joint writes its checkpoints as method "joint"
            check_resumable(ck, maxiter=args.maxiter, method=resume_method(args, ck.method),
                            path=ckpt)


def main(argv: list[str] | None = None) -> int:
    """The command line: parse, check the environment, run the command, map errors to exit codes."""
    with _guarded_output():
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    command = _command_of(argv)
    name = f"adjointdoc {command}" if command else "adjointdoc"

    def warn(msg: str) -> None:
        print(f"{name}: warning: {msg}", file=sys.stderr)

    try:
        check_environment(warn)  # before the parser: it imports Numba
        check_numba_settings(warn)
        parser = build_parser()
        args = parser.parse_args(argv)
    except AdjointdocError as e:
        print(f"{name}: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print(f"{name}: interrupted before the command started", file=sys.stderr)
        return EXIT_INTERRUPTED
    _SIGNAL["name"] = None
    if args.command == "run":
        clear_stop()
        handler = _stop_run
    else:
        handler = _terminate
    previous = {}
    for sig in STOP_SIGNALS:
        if signal.getsignal(sig) is not signal.SIG_IGN:  # ``nohup`` ignores SIGHUP: keep it
            previous[sig] = signal.signal(sig, handler)
    if args.command == "run":
        previous[signal.SIGINT] = signal.signal(signal.SIGINT, _stop_run)
    try:
        if args.command in DRAWING:  # first: the check of a figure's --out loads Matplotlib
            check_drawing_environment(warn)
        check_paths(args)
        _check_inputs(args)
        if args.command in COMPUTING:
            check_threading_layer()
        return args.func(args)
    except NumericalError as e:
        print(f"adjointdoc {args.command}: numerical failure: {e}", file=sys.stderr)
        return EXIT_NUMERIC
    except DiskFullError as e:
        print(f"adjointdoc {args.command}: error: {_disk_full(args, e)}", file=sys.stderr)
        return EXIT_INPUT
    except AdjointdocError as e:
        print(f"adjointdoc {args.command}: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print(_interrupted(args), file=sys.stderr)
        sys.unraisablehook = _quiet
        return EXIT_INTERRUPTED
    except OSError as e:
        if e.errno not in FULL_ERRNOS:  # a full disk met outside the atomic writers
            print(_internal_error(args.command, e), file=sys.stderr)
            return EXIT_INTERNAL
        where = f" writing {str(e.filename)!r}" if e.filename else ""
        fix = (_kept_checkpoint(args) if args.command == "run"
               else "free space, then run the command again")
        print(f"adjointdoc {args.command}: error: no space left on the device{where} "
              f"({e.strerror}): {fix}", file=sys.stderr)
        return EXIT_INPUT
    except Exception as e:  # the last resort: a bug must still end in one line
        print(_internal_error(args.command, e), file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        for sig, old in previous.items():
            if old is not None:  # None: a handler installed outside Python
                signal.signal(sig, old)
