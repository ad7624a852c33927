"""The optimisers by name: :data:`METHODS` and :func:`minimize`."""

from __future__ import annotations

import numpy as np

from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.choices import OPTIMISERS
from adjointdoc.errors import ValidationError, did_you_mean
from adjointdoc.optimize.fbsm import fbsm
from adjointdoc.optimize.lbfgs import projected_lbfgs
from adjointdoc.optimize.lbfgsb import lbfgsb
from adjointdoc.optimize.spg import projected_gradient

__all__ = ["METHODS", "method_name", "minimize"]


#: optimiser names (:data:`adjointdoc.choices.OPTIMISERS`, in its order) -> functions
METHODS = dict(zip(OPTIMISERS, (projected_lbfgs, fbsm, projected_gradient, lbfgsb), strict=True))


def method_name(method: str) -> str:
    """``method`` itself, checked to be one of :data:`METHODS`."""
    if method in METHODS:
        return method
    raise ValidationError(
        f"unknown optimiser {method!r}: allowed values are {sorted(METHODS)}"
        f"{did_you_mean(method, list(METHODS))}"
    )


def minimize(J: ReducedFunctional, u0: np.ndarray, method: str = "projected_lbfgs", **kwargs):
    """Minimise J with the named optimiser (``"projected_lbfgs"`` by default)."""
    return METHODS[method_name(method)](J, u0, **kwargs)
