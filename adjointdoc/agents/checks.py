"""The value checks the agent modules share."""

from __future__ import annotations

import numbers

import numpy as np

from adjointdoc.errors import ShapeError, ValidationError

__all__ = ["check_positive", "check_seed", "float_array"]


def check_positive(owner: str, name: str, val: float, example: float) -> None:
    """Refuse a value that is not a positive finite number, naming owner, range and an example."""
    if isinstance(val, bool | np.bool_) or not isinstance(val, numbers.Real) \
            or not np.isfinite(val) or val <= 0:
        raise ValidationError(
            f"{owner} {name}={val!r} must be positive and finite "
            f"(allowed: 0 < {name} < inf); e.g. {name}={example}"
        )


def check_seed(seed) -> int | None:
    """A deployment seed: None or an integer ``0 <= seed <= 2**63 - 1`` (as NumPy takes it)."""
    if seed is None:
        return None
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, numbers.Integral) \
            or not 0 <= seed <= 2**63 - 1:
        raise ValidationError(
            f"simulate_agents seed={seed!r} must be None or an integer with 0 <= seed <= "
            f"2**63 - 1 (NumPy seeds are non-negative integers); e.g. seed=0"
        )
    return int(seed)


def float_array(name: str, value, what: str) -> np.ndarray:
    """``value`` as a float array, or a :class:`ShapeError` naming what it must be."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise ShapeError(f"{name} must be {what}, not {type(value).__name__} ({e})") from None
