"""What every command checks before any work starts: its output folder and
lock, the paths it reads, the resource limits and lower bounds of options.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from adjointdoc.errors import OutputError, ValidationError
from adjointdoc.locking import OutputLock


def refuse_existing(out: Path, path: str, marker: str, overwrite: bool) -> None:
    """Refuse to write into out if it already holds marker, unless overwrite."""
    if (out / marker).exists() and not overwrite:
        raise OutputError(
            f"{path!r} already holds {marker}; pass --overwrite to replace it or choose "
            f"another --out folder"
        )


def output_lock(out: Path, command: str):
    """The output-folder lock, with a stale-lock warning printed as one line."""

    def warn(msg: str) -> None:
        print(f"adjointdoc {command}: warning: {msg}", file=sys.stderr)

    return OutputLock(out, command, warn=warn)


def path_exists(path: str | Path) -> bool:
    """Whether path exists; False also for a path the file system cannot look up."""
    try:
        return Path(path).exists()
    except (OSError, ValueError):  # a name too long for the file system, a NUL byte
        return False


def checked_path(option: str, path: str | Path) -> str:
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


#: the path arguments of the commands: (option as the messages name it, attribute, what
#: to give instead of an empty one)
PATH_ARGUMENTS = (
    ("--out", "out", "give a folder (use '.' for the working directory)"),
    ("-o", "output", "give a file name, or leave -o out for the default"),
    ("FILE", "file", "give the path of a file"),
    ("STUDY", "study", "give the path of a study TOML file"),
    ("--agents", "agents", "give the path of an agents file, or leave --agents out"),
)


def check_paths(args) -> None:
    """Every path argument of the command names something and can be looked up (before
    any work)."""
    for option, attr, instead in PATH_ARGUMENTS:
        value = getattr(args, attr, None)
        if value is None:
            continue
        if not str(value).strip():
            # an empty name would silently mean the working directory (Path('') is '.')
            raise ValidationError(f"{option} {str(value)!r} is empty; {instead}")
        checked_path(option, value)
    if getattr(args, "command", None) == "plot":
        # the figure's path first: a bad -o fails before the input file is looked at
        plot_target(args.output, args.file)


def plot_target(output: str | None, source: str) -> Path:
    """The figure path: a known image extension, in a folder that can be written."""
    # lazy: Matplotlib loads only when a figure is drawn
    from matplotlib.backend_bases import FigureCanvasBase

    option = "-o" if output else "the default output (FILE with .png)"
    out = Path(output) if output else Path(source).with_suffix(".png")
    formats = sorted(FigureCanvasBase.get_supported_filetypes())
    if out.is_dir():
        raise OutputError(f"{option} {str(out)!r} is a folder; give a file name such as "
                          f"{str(out / 'figure.png')!r}")
    ext = out.suffix.lower().lstrip(".")
    if not ext:
        raise ValidationError(f"{option} {str(out)!r} has no file extension, which picks the "
                              f"image format; add one of {formats} (e.g. "
                              f"{str(out.with_suffix('.png'))!r})")
    if ext not in formats:
        raise ValidationError(f"{option} {str(out)!r}: '.{ext}' is not an image format "
                              f"matplotlib writes; use one of {formats}")
    parent = out.parent
    while not parent.exists():  # save_figure creates the missing folders
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"cannot create the folder of {option} {str(out)!r}: "
                          f"{str(parent)!r} is a file")

    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write {option} {str(out)!r}: the folder {str(parent)!r} is "
                          f"not writable; choose another path")
    return out


def resource_limits(args):
    """The memory and work limits of the command-line options (defaults if unset)."""
    # lazy: `import adjointdoc.cli` stays free of NumPy (a command loads what it needs)
    from adjointdoc.resources import Limits

    return Limits.default(args.max_memory_gb, args.max_work)


def at_least(option: str, value: int, low: int, what: str) -> None:
    """Refuse option below low, naming what it counts."""
    if value < low:
        raise ValidationError(f"{option} {value} must be >= {low} ({what}); use e.g. "
                              f"{option} {max(low, 5)}")


def at_most(option: str, value: int, high: int, what: str) -> None:
    """Refuse option above high, naming what it counts."""
    if value > high:
        raise ValidationError(f"{option} {value} must be <= {high} ({what}); use e.g. "
                              f"{option} {high}")
