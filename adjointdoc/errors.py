"""Exception hierarchy.

Every error raised on bad input derives from :class:`AdjointdocError`, so the
command line can catch one class and print the message without a traceback.
Messages name the parameter, the value, the allowed range and the fix.
"""

from __future__ import annotations

import difflib
import numbers

__all__ = [
    "AdjointdocError",
    "ValidationError",
    "ShapeError",
    "CFLError",
    "ConfigError",
    "NumericalError",
    "OutputError",
    "DiskFullError",
    "ResourceError",
    "did_you_mean",
    "check_count",
]


def _spelling_key(value) -> str:
    return "".join(c for c in str(value).lower() if c.isalnum())


def did_you_mean(value, allowed, *, sentence: bool = False) -> str:
    """The closest allowed spelling as a message fragment, or ``""``.

    ``"; did you mean 'x'?"`` to end a clause, or ``" Did you mean 'x'?"`` as a
    sentence of its own. A spelling that differs only in case and punctuation
    (``"L-BFGS-B"`` for ``"lbfgsb"``) is the closest of all.
    """
    allowed = [str(a) for a in allowed]
    key = _spelling_key(value)
    close = [a for a in allowed if _spelling_key(a) == key] or difflib.get_close_matches(
        str(value), allowed, n=1)
    if not close:
        return ""
    return f" Did you mean {close[0]!r}?" if sentence else f"; did you mean {close[0]!r}?"


class AdjointdocError(Exception):
    """Base class of every error adjointdoc raises on purpose."""


class ValidationError(AdjointdocError, ValueError):
    """An input value is outside its allowed range."""


class ShapeError(ValidationError):
    """An array has the wrong shape or dtype."""


class CFLError(ValidationError):
    """A time step violates the CFL (positivity) limit of the scheme."""


class ConfigError(ValidationError):
    """A scenario or study file is malformed, or has an unknown key."""


class NumericalError(AdjointdocError, FloatingPointError):
    """A forward or backward sweep produced NaN or inf."""


class OutputError(AdjointdocError, OSError):
    """An output location cannot be written, or would be overwritten."""


class DiskFullError(OutputError):
    """The device (or the user's quota) had no room left for an output.

    Attributes
    ----------
    path : str
        The output that could not be written; the previous file there, if any, is kept.
    reason : str
        What the file system reported (``"No space left on device"``, ``"Disk quota
        exceeded"``, or the library's error when the free space shows the device is full).
    free : int or None
        Bytes still free on the device after the failure (None if unknown).
    """

    def __init__(self, message: str, *, path: str = "", reason: str = "",
                 free: int | None = None):
        super().__init__(message)
        self.path, self.reason, self.free = path, reason, free

    def __str__(self) -> str:  # OSError's own __str__ would show the errno form
        return self.args[0] if self.args else ""


class ResourceError(ValidationError):
    """An input would need more memory or work than the limits allow.

    Raised before anything is allocated; the message names the key that drives
    the cost, the estimate, the limit and the option that raises it.
    """


def check_count(name: str, value, meaning: str, error: type[Exception] | None = None,
                fix: str = "") -> int:
    """``value`` as an int if it is an integer >= 0 (not a bool), else ``error``.

    The message reads ``"{name}={value!r} must be an integer >= 0 ({meaning}){fix}"``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise (error or ValidationError)(
            f"{name}={value!r} must be an integer >= 0 ({meaning}){fix}")
    return int(value)
