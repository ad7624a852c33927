"""How the continuity equation is discretised: scheme, limiter, stepper and CFL target.

:class:`Discretization` is the frozen configuration the transport solver, the
adjoint and :class:`~adjointdoc.scenario.Scenario` share; it validates the
names against :mod:`adjointdoc.choices`. Re-exported by :mod:`adjointdoc.transport`.
"""

from __future__ import annotations

from dataclasses import dataclass

from adjointdoc.choices import LIMITERS, SCHEMES, STEPPERS, check_choice
from adjointdoc.errors import ValidationError

__all__ = ["Discretization", "POSITIVITY_LIMIT", "PARALLEL_MIN_CELLS", "MAX_SUBSTEPS"]

#: largest CFL number (outflow rate times dt) that keeps phi >= 0
POSITIVITY_LIMIT = {"donor": 1.0, "muscl": 0.5}
#: cells above which the transport's threads are the default: below it the threads'
#: start-up outweighs the work of a step, and on busy cores they lose at every size
#: (measurements: ``docs/devnotes/kernels.md``)
PARALLEL_MIN_CELLS = 200 * 200
#: most CFL substeps per control interval a problem may need. The paper's scenario
#: takes 8 and a 1024 x 1024 grid of it 64; a million means the fastest mass crosses
#: about a million cells in one control interval, so the interval no longer resolves
#: the motion on that grid, and one forward sweep loops a million times per interval
#: (it would seem to hang). A speed in m/h or a drift in cm/s read as km/h gets here.
MAX_SUBSTEPS = 10**6


@dataclass(frozen=True)
class Discretization:
    """How the continuity equation is discretised.

    Parameters
    ----------
    scheme : {"donor", "muscl"}
        Donor cell (first-order upwind) or MUSCL (limited piecewise-linear).
    limiter : {"minmod", "vanleer"}
        Slope limiter of MUSCL (ignored by donor cell).
    stepper : {"euler", "ssprk2"}
        Forward Euler or the two-stage strong-stability-preserving Runge–Kutta.
    cfl : float
        Target CFL number as a fraction of the scheme's positivity limit, in (0, 1].
    frozen_limiter : bool
        If true, the adjoint freezes the limiter weights instead of
        differentiating them (an approximate gradient of MUSCL; exact for donor).
    parallel : bool or None
        Threaded kernels; ``None`` picks them above ``PARALLEL_MIN_CELLS`` cells.
    """

    scheme: str = "donor"
    limiter: str = "vanleer"
    stepper: str = "euler"
    cfl: float = 0.9
    frozen_limiter: bool = False
    parallel: bool | None = None

    def __post_init__(self) -> None:
        check_choice("scheme", self.scheme, SCHEMES)
        check_choice("limiter", self.limiter, LIMITERS)
        check_choice("stepper", self.stepper, STEPPERS)
        if not (isinstance(self.cfl, int | float) and 0 < self.cfl <= 1):
            raise ValidationError(
                f"cfl={self.cfl!r} is the fraction of the positivity limit to use and must "
                f"lie in (0, 1]; use e.g. cfl=0.9"
            )

    @property
    def limit(self) -> float:
        """Positivity limit of the CFL number for this scheme."""
        return POSITIVITY_LIMIT[self.scheme]

    def substeps_needed(self, interval: float, speed: float, dx: float, dy: float) -> float:
        """CFL substeps (as a float, before rounding up) that one interval needs.

        ``interval * speed * (1/dx + 1/dy) / (cfl * limit)`` for an interval in
        hours, a speed bound in km/h and cells of ``dx x dy`` km; ``inf`` when it
        overflows a double.
        """
        c = interval * speed * (1.0 / dx + 1.0 / dy)
        return c / (self.cfl * self.limit) * (1 - 1e-12)

    def codes(self) -> tuple[int, int, int]:
        """Integer codes ``(scheme, limiter, stepper)`` for the kernels."""
        return SCHEMES[self.scheme], LIMITERS[self.limiter], STEPPERS[self.stepper]

    def to_dict(self) -> dict:
        return {
            "scheme": self.scheme,
            "limiter": self.limiter,
            "stepper": self.stepper,
            "cfl": self.cfl,
            "frozen_limiter": self.frozen_limiter,
        }
