"""The initial density of a scenario: the deployment phi0 its DOC solves start from.

The scenario key ``initial`` names it (:data:`~adjointdoc.scenario.INITIAL_DENSITIES`):

* ``"random"``: the random mixture of Section VI, the default. :func:`initial_density`
  returns None for it, so a DOC solve takes the code path it always took;
* ``"uniform"``: the uniform mixture (:func:`~adjointdoc.scenario.uniform_mixture_density`);
* ``"static_optimum"``: the best stationary density
  (:func:`~adjointdoc.doc.solve_static_optimum`);
* ``"joint"``: the deployment of the joint optimum of deployment and control
  (:func:`~adjointdoc.joint.solve_joint_optimum`); the DOC methods call that solve
  themselves and keep its control;
* the path of a NetCDF file (``*.nc``): a solution file written by adjointdoc (its
  density at the first time level) or any file with a ``density`` variable on
  ``(y, x)``, on the scenario grid, checked as an initial density is.

:func:`check_initial` checks the value a scenario names without solving anything
(a file is read and checked whole), so that a command refuses a bad one before
its work starts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from adjointdoc.doc import solve_static_optimum
from adjointdoc.errors import ValidationError
from adjointdoc.joint import solve_joint_optimum
from adjointdoc.paths import check_regular_file
from adjointdoc.scenario import (
    Scenario,
    initial_allowed,
    initial_is_file,
    random_mixture_density,
    uniform_mixture_density,
)

__all__ = ["InitialDensity", "MASS_RTOL", "COORDINATE_RTOL", "check_initial",
           "read_initial_file", "resolve_initial", "initial_density", "joint_details",
           "joint_initial"]

#: the relative mass error a density read from a file may have: that of
#: :meth:`adjointdoc.transport.TransportProblem.check_density`
MASS_RTOL = 1e-8
#: below this mass error a float32 file's rounding may be the cause
FLOAT32_MASS = 1e-5
#: a file's cell centres agree with the scenario's to this fraction of a cell
COORDINATE_RTOL = 1e-6
#: the dimensions a file's density may lie on: a solution's, or one density
_LAYOUTS = (("time", "y", "x"), ("y", "x"))


@dataclass
class InitialDensity:
    """The initial density a scenario names, and where it came from.

    Attributes
    ----------
    kind : str
        ``"random"``, ``"uniform"``, ``"static_optimum"``, ``"joint"`` or ``"file"``.
    density : ndarray, shape (ny, nx)
        On the scenario grid, unit mass, >= 0.
    source : str
        One line saying what it is, for logs.
    details : dict
        Plain numbers and words for ``summary.json``: the solve's ``P_t`` (static
        optimum) or ``J`` (joint), its ``status``, ``message`` and ``iterations``,
        or the ``path`` of the file.
    """

    kind: str
    density: np.ndarray
    source: str
    details: dict = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """``kind``, ``source`` and the details, as plain data."""
        return {"kind": self.kind, "source": self.source, **self.details}


def _bad(path: str, what: str) -> ValidationError:
    """A refusal of the file ``initial`` names: what is wrong, the allowed values, the fix."""
    return ValidationError(f"initial={path!r}: {what} (initial is {initial_allowed()})")


def _coordinate(ds, name: str, expected: np.ndarray, length: str, n_key: str, path: str,
                cell: float) -> None:
    """The file's ``name`` coordinate holds the scenario grid's cell centres."""
    if name not in ds.variables:
        raise _bad(path, f"its density has no coordinate {name!r}; write the cell centres "
                         f"(km) with it, e.g. from Scenario.grid.coords()")
    var = ds[name]
    if var.ndim != 1 or var.dtype.kind not in "fiu":
        raise _bad(path, f"its coordinate {name!r} is not a numeric 1-d list of cell centres; "
                         f"write the cell centres (km), e.g. from Scenario.grid.coords()")
    c = np.asarray(var.values, dtype=float)
    if c.shape != expected.shape:
        return  # the shape check of the density names the grid
    if not np.all(np.isfinite(c)) or np.max(np.abs(c - expected)) > COORDINATE_RTOL * cell:
        region = expected[0] + expected[-1]  # cell centres: first + last = the extent
        theirs = (f"; the file's is a region of {length}={c[0] + c[-1]:.6g} km"
                  if np.all(np.isfinite(c)) else "")
        raise _bad(path, f"its {name} cell centres run from {c[0]:.6g} to {c[-1]:.6g} km, but "
                         f"the scenario's from {expected[0]:.6g} to {expected[-1]:.6g} km "
                         f"({length}={region:g} km over {n_key}={expected.size} cells), so "
                         f"the density is on another grid{theirs}: write it on the scenario's "
                         f"grid, or set {length} to the file's region (coordinates in km)")


def read_initial_file(path: str | Path, scenario: Scenario) -> np.ndarray:
    """The initial density stored in a NetCDF file, checked against ``scenario``.

    Parameters
    ----------
    path : path
        A solution file written by adjointdoc (``density`` on ``(time, y, x)``: its
        first time level is taken) or a file with ``density`` on ``(y, x)``; either
        with the coordinates ``x`` and ``y`` (cell centres, km).
    scenario : Scenario
        The grid the density must lie on: the same ``nx``, ``ny`` and cell centres
        ``(i + 1/2) Lx / nx``, ``(j + 1/2) Ly / ny``.

    Returns
    -------
    ndarray, shape (ny, nx)
        Float64, finite, >= 0, of unit mass (within :data:`MASS_RTOL`).

    Raises
    ------
    ValidationError
        One line naming the file, what is wrong (missing, not a regular file, not
        NetCDF, no density, other dimensions or grid, NaN, negative values, a mass
        other than 1), the allowed values of ``initial`` and the fix.
    """
    shown = str(path)
    check_regular_file(path, "initial file",
                       hint=f"give the path of a NetCDF file with a density on the scenario "
                            f"grid, or another initial ({initial_allowed()})")
    try:
        ds = xr.open_dataset(path, engine="netcdf4")
    except Exception as e:  # netCDF4/xarray raise many types for a foreign file
        raise _bad(shown, f"it is not a readable NetCDF-4 file ({type(e).__name__}: "
                          f"{' '.join(str(e).split())[:120]}); give a file written by "
                          f"adjointdoc or by xarray's to_netcdf") from None
    with ds:
        if "density" not in ds.variables:
            found = sorted(map(str, ds.data_vars))[:10]
            raise _bad(shown, f"it has no variable 'density' (variables found: {found}); "
                              f"store the initial density as 'density' on (y, x)")
        var = ds["density"]
        layout = next((d for d in _LAYOUTS if set(var.dims) == set(d) and var.ndim == len(d)),
                      None)
        if layout is None:
            raise _bad(shown, f"its density lies on {tuple(map(str, var.dims))}, not on (y, x) "
                              f"or (time, y, x); store one density on (y, x)")
        if var.dtype.kind not in "fiu":
            raise _bad(shown, f"its density has dtype {var.dtype}; store real numbers (float64)")
        if layout[0] == "time":
            if var.sizes["time"] < 1:
                raise _bad(shown, "its density has no time level; store one density on (y, x)")
            var = var.isel(time=0)
        grid = scenario.grid
        ny, nx = var.sizes["y"], var.sizes["x"]
        if (ny, nx) != grid.shape:
            raise _bad(shown, f"its density is on a grid of nx={nx} x ny={ny} cells, not the "
                              f"scenario's nx={grid.nx} x ny={grid.ny}; write it on the "
                              f"scenario's grid or set nx={nx} ny={ny} (and the region Lx, Ly "
                              f"it covers)")
        _coordinate(ds, "x", grid.x, "Lx", "nx", shown, grid.dx)
        _coordinate(ds, "y", grid.y, "Ly", "ny", shown, grid.dy)
        stored = var.dtype
        phi = np.ascontiguousarray(var.transpose("y", "x").values, dtype=np.float64)
    bad = int(np.sum(~np.isfinite(phi)))
    when = " at its first time level" if layout[0] == "time" else ""
    if bad:
        raise _bad(shown, f"its density{when} has {bad} NaN or inf values; a density must be "
                          f"finite everywhere: fill or drop them before writing the file")
    if np.any(phi < 0):
        raise _bad(shown, f"its density{when} has negative values (min {phi.min():.3g} km-2); "
                          f"a density must be >= 0: clip them to 0 and renormalise to unit "
                          f"mass before writing the file")
    mass = float(grid.integrate(phi))
    if not abs(mass - 1.0) <= MASS_RTOL:
        # a single-precision file holds about 7 digits: its rounding alone can miss
        single = (" (it is stored as float32, which holds about 7 digits: store float64)"
                  if stored == np.float32 and abs(mass - 1.0) < FLOAT32_MASS else "")
        raise _bad(shown, f"its density{when} integrates to {mass:.12g} over the region, not 1 "
                          f"(allowed |mass - 1| <= {MASS_RTOL:g}){single}; divide it by its "
                          f"integral (sum times the cell area {grid.cell_area:.6g} km2) before "
                          f"writing the file")
    return phi


def check_initial(scenario: Scenario) -> None:
    """Refuse a scenario's ``initial`` before any work: a named value passes (it was
    checked with the scenario), a file is read and checked (:func:`read_initial_file`).

    Raises
    ------
    ValidationError
        As :func:`read_initial_file`.
    """
    if initial_is_file(scenario.initial):
        read_initial_file(scenario.initial, scenario)


def resolve_initial(scenario: Scenario, *, model: Any = None, maxiter: int = 300,
                    levels: int | None = None, workers: int | None = None) -> InitialDensity:
    """The initial density the scenario's ``initial`` names, on the scenario grid.

    Parameters
    ----------
    scenario : Scenario
    model : TargetModel, optional
        Of the static and the joint solve; default the scenario's.
    maxiter : int
        Iterations per level of the static or the joint solve.
    levels : int, optional
        Their continuation grids (see :func:`adjointdoc.doc.continuation_grids`).
    workers : int, optional
        Threads of their P_t transforms.

    Returns
    -------
    InitialDensity
        ``"random"`` included (the random mixture itself); a DOC solve starts from
        exactly this density.

    Raises
    ------
    ValidationError
        For a file, as :func:`read_initial_file`.
    """
    kind = scenario.initial
    if kind == "random":
        return InitialDensity("random", random_mixture_density(scenario, scenario.grid),
                              f"the random mixture (seed {scenario.seed})")
    if kind == "uniform":
        return InitialDensity("uniform", uniform_mixture_density(scenario, scenario.grid),
                              f"the uniform mixture ({scenario.n_components} components)")
    if kind == "static_optimum":
        st = solve_static_optimum(scenario, model=model, maxiter=maxiter, levels=levels,
                                  workers=workers)
        return InitialDensity("static_optimum", st.density,
                              f"the static optimum (P_t = {st.P_t:.4f}, {st.status})",
                              {"P_t": float(st.P_t), "status": st.status,
                               "message": st.message, "iterations": len(st.history),
                               "levels": st.levels, "seconds": st.seconds})
    if kind == "joint":
        res, _ = solve_joint_optimum(scenario, model=model, maxiter=maxiter, levels=levels,
                                     workers=workers)
        return InitialDensity("joint", res.phi0,
                              f"the deployment of the joint optimum (J = {res.J:.5f}, "
                              f"{res.status})", joint_details(res))
    return InitialDensity("file", read_initial_file(kind, scenario), f"the density in {kind}",
                          {"path": kind})


def joint_details(result: Any) -> dict[str, Any]:
    """The plain numbers of a joint solve's result (:class:`adjointdoc.joint.JointResult`)."""
    return {"J": float(result.J), "status": result.status, "message": result.message,
            "iterations": int(result.n_iter), "residual": float(result.residual),
            "relative_residual": float(result.relative_residual),
            "levels": list(result.levels), "seconds": float(result.seconds)}


def joint_initial(result: Any) -> dict[str, Any]:
    """The ``initial`` record of a solve whose deployment is the joint optimum's."""
    return {"kind": "joint", "source": "the deployment of the joint optimum",
            **joint_details(result)}


def initial_density(scenario: Scenario, *, model: Any = None, maxiter: int = 300,
                    levels: int | None = None, workers: int | None = None
                    ) -> np.ndarray | None:
    """The ``phi0`` to pass to :func:`~adjointdoc.doc.solve_adjoint_doc`; None for ``"random"``.

    None keeps the solve's own default, the random mixture, so a scenario without
    ``initial`` solves exactly as before. The parameters are those of
    :func:`resolve_initial`.
    """
    if scenario.initial == "random":
        return None
    return resolve_initial(scenario, model=model, maxiter=maxiter, levels=levels,
                           workers=workers).density
