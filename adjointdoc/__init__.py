"""adjointdoc: distributed optimal control of agent densities by the adjoint method.

Importing the package compiles nothing: the Numba kernels load (or compile)
on first use. Public names are re-exported lazily so ``import adjointdoc``
stays fast.
"""

from __future__ import annotations

import importlib

from adjointdoc._version import __version__

__all__ = [
    "__version__",
    "Grid",
    "Discretization",
    "TransportProblem",
    "ReducedFunctional",
    "AdjointdocError",
]

_LAZY = {
    "Grid": "adjointdoc.grid",
    "Discretization": "adjointdoc.transport",
    "TransportProblem": "adjointdoc.transport",
    "ReducedFunctional": "adjointdoc.adjoint",
    "AdjointdocError": "adjointdoc.errors",
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'adjointdoc' has no attribute {name!r}")
