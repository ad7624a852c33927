"""Exception hierarchy.

Every error raised on bad input derives from :class:`AdjointdocError`, so the
command line can catch one class and print the message without a traceback.
Messages name the parameter, the value, the allowed range and the fix.
"""

from __future__ import annotations

__all__ = [
    "AdjointdocError",
    "ValidationError",
    "ShapeError",
    "CFLError",
    "ConfigError",
    "NumericalError",
    "OutputError",
]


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
