"""The entry point :func:`main`: one line per error, one exit code per kind of failure.
"""

from __future__ import annotations

import os
import signal
import sys
import tempfile
import traceback
from pathlib import Path

from adjointdoc._version import __version__
from adjointdoc.cli.checks import _check_paths
from adjointdoc.cli.codes import EXIT_INPUT, EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_NUMERIC
from adjointdoc.cli.commands import CHECKPOINT
from adjointdoc.cli.parser import build_parser
from adjointdoc.errors import AdjointdocError, NumericalError
from adjointdoc.interrupts import clear_stop, request_stop

__all__ = ["main"]


def _terminate(signum, frame):
    # SIGTERM (a batch scheduler, ``kill``) gets the same orderly exit as Ctrl-C
    raise KeyboardInterrupt


def _stop_run(signum, frame):
    # ``run``: Ctrl-C and SIGTERM stop the optimiser at its next accepted iterate
    # (checkpointed there); a second signal stops it at once
    if not request_stop():
        raise KeyboardInterrupt


def _quiet(unraisable) -> None:
    # After an interrupt: Ctrl-C or SIGTERM can land inside a library's constructor
    # (Numba loading a kernel from its cache), and the half-built object's finaliser
    # then fails at exit with "Exception ignored in ...". That is noise, not news.
    pass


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
    return (f"adjointdoc {args.command}: interrupted; outputs already written are "
            f"complete{hint}")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "run":
        clear_stop()
        handler = _stop_run
    else:
        handler = _terminate
    previous = signal.signal(signal.SIGTERM, handler)
    previous_int = signal.signal(signal.SIGINT, _stop_run) if args.command == "run" else None
    try:
        _check_paths(args)
        return args.func(args)
    except NumericalError as e:
        print(f"adjointdoc {args.command}: numerical failure: {e}", file=sys.stderr)
        return EXIT_NUMERIC
    except AdjointdocError as e:
        print(f"adjointdoc {args.command}: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print(_interrupted(args), file=sys.stderr)
        sys.unraisablehook = _quiet
        return EXIT_INTERRUPTED
    except Exception as e:  # the last resort: a bug must still end in one line
        print(_internal_error(args.command, e), file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        signal.signal(signal.SIGTERM, previous)
        if previous_int is not None:
            signal.signal(signal.SIGINT, previous_int)
