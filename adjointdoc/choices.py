"""The named choices of the configuration, each defined once.

The transport's scheme, limiter and stepper (name -> kernel code), the
detection forms, the coverage models and the arithmetic of the detection sweep. :class:`Scenario`,
:class:`Discretization`, the detection functions and the command line all take
their allowed values from here, and :func:`check_choice` gives every one the
same error.
"""

from __future__ import annotations

from adjointdoc._kernels import codes
from adjointdoc.errors import ValidationError, did_you_mean

__all__ = ["SCHEMES", "LIMITERS", "STEPPERS", "DETECTION_FORMS", "COVERAGE_MODELS",
           "PRECISIONS", "check_choice"]

#: spatial schemes: donor cell (first-order upwind) and MUSCL (limited, second order)
SCHEMES = {"donor": codes.DONOR, "muscl": codes.MUSCL}
#: slope limiters of MUSCL
LIMITERS = {"minmod": codes.MINMOD, "vanleer": codes.VANLEER}
#: time steppers: forward Euler and the two-stage SSP Runge-Kutta
STEPPERS = {"euler": codes.EULER, "ssprk2": codes.SSPRK2}
#: the detection function F: the paper's Poisson form (29) and the exact binomial one
DETECTION_FORMS = ("poisson", "binomial")
#: the coverage factor: distinct sensors within range (the default), or the paper's piece
#: sum (28), which counts a moving sensor once per piece of the track it lies in
COVERAGE_MODELS = ("distinct", "piece_sum")
#: arithmetic of the detection sweep: float64, or float32 transforms
PRECISIONS = ("double", "single")


def check_choice(kind: str, value, allowed, error: type[Exception] = ValidationError):
    """``value`` if it is one of ``allowed``; else ``error`` naming both and the closest name."""
    if not isinstance(value, str) or value not in allowed:
        hint = did_you_mean(value, list(allowed)) if isinstance(value, str) else ""
        shown = repr(value)
        if len(shown) > 60:  # a file may hold anything: keep the message one short line
            shown = f"{shown[:40]}...({len(shown)} characters)"
        raise error(f"unknown {kind} {shown}: allowed values are {list(allowed)}{hint}")
    return value
