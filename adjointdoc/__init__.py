"""adjointdoc: distributed optimal control of agent densities by the adjoint method.

The names below are the public API, each documented in ``docs/api.md``;
the modules hold the rest. Importing the package compiles nothing and loads
no NumPy: the names are resolved on first use, and the Numba kernels load (or
compile) when they are first called.
"""

from __future__ import annotations

import importlib

from adjointdoc._version import __version__

#: public name -> the module that defines it
_LAZY = {
    "Grid": "adjointdoc.grid",
    "Discretization": "adjointdoc.transport",
    "TransportProblem": "adjointdoc.transport",
    "cfl_number": "adjointdoc.transport",
    "ReducedFunctional": "adjointdoc.adjoint",
    "TrackingTerm": "adjointdoc.objectives",
    "ControlEffort": "adjointdoc.objectives",
    "WeightedSum": "adjointdoc.objectives",
    "project": "adjointdoc.controls",
    "optimality_residual": "adjointdoc.controls",
    "TargetModel": "adjointdoc.detection",
    "probability": "adjointdoc.detection",
    "TrackDetectionObjective": "adjointdoc.detection",
    "minimize": "adjointdoc.optimize",
    "projected_lbfgs": "adjointdoc.optimize",
    "fbsm": "adjointdoc.optimize",
    "OptimizeResult": "adjointdoc.optimize",
    "Checkpointing": "adjointdoc.optimize",
    "solve_adjoint_doc": "adjointdoc.doc",
    "solve_static_optimum": "adjointdoc.doc",
    "solve_joint_optimum": "adjointdoc.joint",
    "solve_mixture": "adjointdoc.mixture",
    "Scenario": "adjointdoc.scenario",
    "random_mixture_density": "adjointdoc.scenario",
    "uniform_mixture_density": "adjointdoc.scenario",
    "simulate_agents": "adjointdoc.agents",
    "fly_plan": "adjointdoc.agents",
    "VehicleParams": "adjointdoc.vehicle",
    "monte_carlo_probability": "adjointdoc.montecarlo",
    "flow_path_probability": "adjointdoc.montecarlo",
    "solution_dataset": "adjointdoc.io",
    "optimum_dataset": "adjointdoc.io",
    "write_netcdf": "adjointdoc.io",
    "read_netcdf": "adjointdoc.io",
    "taylor_test": "adjointdoc.verification",
    "dot_test": "adjointdoc.verification",
    "Study": "adjointdoc.studies",
    "run_study": "adjointdoc.studies",
    "AdjointdocError": "adjointdoc.errors",
    "ValidationError": "adjointdoc.errors",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'adjointdoc' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
