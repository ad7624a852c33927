"""The optimisers by name: :data:`METHODS`, their other spellings, and :func:`minimize`."""

from __future__ import annotations

import numpy as np

from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.errors import ValidationError, did_you_mean
from adjointdoc.optimize.box import lbfgsb
from adjointdoc.optimize.gradient import projected_gradient
from adjointdoc.optimize.lbfgs import projected_lbfgs
from adjointdoc.optimize.sweep import fbsm

__all__ = ["METHODS", "ALIASES", "method_name", "minimize"]


#: optimiser names -> functions
METHODS = {"projected_lbfgs": projected_lbfgs, "fbsm": fbsm,
           "projected_gradient": projected_gradient, "lbfgsb": lbfgsb}


#: other spellings, scipy's among them -> names
ALIASES = {"plbfgs": "projected_lbfgs", "projected-lbfgs": "projected_lbfgs",
           "L-BFGS-B": "lbfgsb", "l-bfgs-b": "lbfgsb", "LBFGSB": "lbfgsb",
           "SPG": "projected_gradient", "spg": "projected_gradient",
           "projected-gradient": "projected_gradient", "FBSM": "fbsm", "sweep": "fbsm"}


def method_name(method: str) -> str:
    """The optimiser name of ``method`` (one of :data:`METHODS` or :data:`ALIASES`)."""
    if method in METHODS:
        return method
    if method in ALIASES:
        return ALIASES[method]
    raise ValidationError(
        f"unknown optimiser {method!r}: allowed values are {sorted(METHODS)} (or the spellings "
        f"{sorted(ALIASES)}){did_you_mean(method, list(METHODS) + list(ALIASES))}"
    )


def minimize(J: ReducedFunctional, u0: np.ndarray, method: str = "projected_lbfgs", **kwargs):
    """Minimise J with the named optimiser (``"projected_lbfgs"`` by default).

    ``method`` also accepts scipy's spellings (``"L-BFGS-B"``) and the aliases
    in :data:`ALIASES`.
    """
    return METHODS[method_name(method)](J, u0, **kwargs)
