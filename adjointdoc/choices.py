"""The named choices and default limits of the configuration, each defined once.

The transport's scheme, limiter and stepper (name -> kernel code), the
detection forms, the coverage models, the arithmetic of the detection sweep,
the optimiser names, the default resource limits and the animation's defaults. :class:`Scenario`,
:class:`Discretization`, the detection functions, the optimisers, the resource
guard and the command line all take their values from here (a module free of
NumPy, so that the command line's help starts fast), and :func:`check_choice`
gives every choice the same error.
"""

from __future__ import annotations

from adjointdoc._kernels import codes
from adjointdoc.errors import ValidationError, did_you_mean

__all__ = ["SCHEMES", "LIMITERS", "STEPPERS", "DETECTION_FORMS", "COVERAGE_MODELS",
           "PRECISIONS", "OPTIMISERS", "MEMORY_FRACTION", "DEFAULT_MAX_WORK", "ANIMATION_FPS",
           "ANIMATION_MAX_FRAMES", "check_choice"]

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
#: the optimisers of :data:`adjointdoc.optimize.METHODS`, the default first
OPTIMISERS = ("projected_lbfgs", "fbsm", "projected_gradient", "lbfgsb")
#: share of the machine's memory (or of the cgroup / address-space limit) a run may plan to use
MEMORY_FRACTION = 0.5
#: default bound of the work of one command, operations of 1 ns (about 28 core-hours)
DEFAULT_MAX_WORK = 1e14
#: defaults of :func:`adjointdoc.animation.write_animation` (and of ``adjointdoc animate``):
#: frames per second, and the most frames drawn
ANIMATION_FPS, ANIMATION_MAX_FRAMES = 8, 40


def check_choice(kind: str, value, allowed, error: type[Exception] = ValidationError):
    """``value`` if it is one of ``allowed``; else ``error`` naming both and the closest name."""
    if not isinstance(value, str) or value not in allowed:
        hint = did_you_mean(value, list(allowed)) if isinstance(value, str) else ""
        shown = repr(value)
        if len(shown) > 60:  # a file may hold anything: keep the message one short line
            shown = f"{shown[:40]}...({len(shown)} characters)"
        raise error(f"unknown {kind} {shown}: allowed values are {list(allowed)}{hint}")
    return value
