"""The value checks the agent modules share."""

from __future__ import annotations

import numpy as np

from adjointdoc.errors import ValidationError

__all__ = ["check_positive"]


def check_positive(owner: str, name: str, val: float, example: float) -> None:
    """Refuse a value that is not positive and finite, naming owner, range and an example."""
    if isinstance(val, bool) or not np.isfinite(val) or val <= 0:
        raise ValidationError(
            f"{owner} {name}={val!r} must be positive and finite "
            f"(allowed: 0 < {name} < inf); e.g. {name}={example}"
        )
