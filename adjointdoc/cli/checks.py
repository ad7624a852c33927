"""What every command checks before any work starts: its output folder and
lock, the paths it reads, the resource limits and lower bounds of options.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from adjointdoc.errors import OutputError, ValidationError
from adjointdoc.locking import OutputLock


def _refuse_existing(out: Path, path: str, marker: str, overwrite: bool) -> None:
    if (out / marker).exists() and not overwrite:
        raise OutputError(
            f"{path!r} already holds {marker}; pass --overwrite to replace it or choose "
            f"another --out folder"
        )


def _lock(out: Path, command: str):
    """The output-folder lock, with a stale-lock warning printed as one line."""

    def warn(msg: str) -> None:
        print(f"adjointdoc {command}: warning: {msg}", file=sys.stderr)

    return OutputLock(out, command, warn=warn)


def _exists(path: str | Path) -> bool:
    try:
        return Path(path).exists()
    except (OSError, ValueError):  # a name too long for the file system, a NUL byte
        return False


def _checked_path(option: str, path: str | Path) -> str:
    """``path`` if the file system can look it up (it need not exist); else a clear error."""

    try:
        os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        pass
    except (OSError, ValueError) as e:
        why = getattr(e, "strerror", None) or str(e)
        shown = str(path) if len(str(path)) <= 80 else f"{str(path)[:60]}...({len(str(path))} " \
                                                          f"characters)"
        raise ValidationError(f"{option} {shown!r} cannot be used as a path ({why}); give a "
                              f"shorter or valid path") from None
    return str(path)


def _check_paths(args) -> None:
    """Every path argument of the command can be looked up (before any work)."""
    for option, attr in (("--out", "out"), ("-o", "output"), ("FILE", "file"),
                         ("STUDY", "study")):
        value = getattr(args, attr, None)
        if value:
            _checked_path(option, value)


def _limits(args):
    # lazy: `import adjointdoc.cli` stays free of NumPy (a command loads what it needs)
    from adjointdoc.resources import Limits

    return Limits.default(args.max_memory_gb, args.max_work)


def _at_least(option: str, value: int, low: int, what: str) -> None:
    if value < low:
        raise ValidationError(f"{option} {value} must be >= {low} ({what}); use e.g. "
                              f"{option} {max(low, 5)}")
