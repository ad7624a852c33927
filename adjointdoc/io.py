"""xarray datasets of solutions and their lossless, atomic NetCDF storage.

Schema: dims ``(time, y, x)`` for fields at the interval boundaries and
``(interval, y, x)`` for the piecewise-constant control; ``iteration`` for the
optimiser history. Every dimension has a coordinate, and every variable
``units`` and ``long_name``. Dict-valued metadata is stored as JSON strings,
because netCDF rejects dict attributes.

The atomic writers (:mod:`adjointdoc.atomic`) and the checks of a loaded
solution or agents file (:mod:`adjointdoc.solution_check`) are re-exported here.
An agents file holds ``agent_x``, ``agent_y``, ``agent_vx``, ``agent_vy`` on
``(agent_time, agent)``, so that it merges with the solution it follows
(``xr.merge([solution, agents])``).

Every file :func:`write_netcdf` writes follows the CF conventions (CF-1.10):

* global attributes ``Conventions``, ``title``, ``history`` (the time and the
  command line that wrote it, newest first) and ``source`` (package and
  version);
* one UDUNITS spelling per quantity, ``km``, ``h``, ``km h-1``, ``km-2``,
  ``rad-1``, and ``1`` for dimensionless numbers (given to any numeric
  variable written without units);
* ``standard_name`` and ``axis`` on the coordinates CF names (x, y, time);
* no ``_FillValue`` on coordinates (they are never missing);
* numeric data variables compressed losslessly (zlib, level 4).
"""

from __future__ import annotations

import datetime
import json
import shlex
import sys
from pathlib import Path

import numpy as np
import xarray as xr

from adjointdoc._version import __version__
from adjointdoc.atomic import atomic_path, atomic_write_text, publish_mode
from adjointdoc.errors import ValidationError
from adjointdoc.solution_check import (
    AgentTracks,
    agent_tracks,
    check_agents_over,
    check_density_layout,
    is_agents_dataset,
    validate_solution,
)

__all__ = [
    "solution_dataset",
    "optimum_dataset",
    "cf_dataset",
    "write_netcdf",
    "read_netcdf",
    "atomic_write_text",
    "atomic_path",
    "json_attr",
    "jsonable",
    "publish_mode",
    "validate_solution",
    "check_density_layout",
    "AgentTracks",
    "agent_tracks",
    "check_agents_over",
    "is_agents_dataset",
]

ENGINE = "netcdf4"

#: the CF version the files follow
CONVENTIONS = "CF-1.10"
#: lossless compression of every numeric data variable
COMPRESSION = {"zlib": True, "complevel": 4, "shuffle": True}


def jsonable(o):
    """``json.dumps`` default for numpy scalars, arrays and objects with ``to_dict``."""
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if hasattr(o, "to_dict"):
        return o.to_dict()
    raise TypeError(f"cannot store {type(o).__name__} as JSON metadata")


def json_attr(value) -> str:
    """Serialise metadata for a netCDF attribute (sorted keys, numpy-safe)."""
    return json.dumps(value, sort_keys=True, default=jsonable)


def _clean_attrs(attrs: dict) -> dict:
    out = {}
    for k, v in attrs.items():
        if v is None:
            continue
        if isinstance(v, bool | np.bool_):
            out[k] = int(v)
        elif isinstance(v, dict | list | tuple):
            out[k] = json_attr(v)
        elif isinstance(v, str | int | float | np.integer | np.floating):
            out[k] = v
        else:
            out[k] = json_attr(v)
    return out


#: units and descriptions of the optimiser history on dim ``iteration``
HISTORY_ATTRS = {
    "objective": {"units": "1", "long_name": "objective J per optimiser iteration"},
    "residual": {
        "units": "1", "long_name": "projected optimality residual per optimiser iteration",
        "comment": "L2(A x [0, T]) norm of P(u - g) - u, a velocity field: its dimension "
                   "is km2 h-1/2, which UDUNITS cannot spell (half power), so the value is "
                   "stored in the solver's units (km, h); compare it with iteration 0",
    },
    "step": {
        "units": "1", "long_name": "control change per optimiser iteration",
        "comment": "L2(A x [0, T]) norm of u_k - u_(k-1) in the solver's units (km, h), "
                   "dimension km2 h-1/2 as for residual; 0 at iteration 0",
    },
    "seconds": {
        "units": "s", "long_name": "wall time from the start of the solve to this iteration",
    },
}


#: attributes of the ``land`` variable (CF ``land_binary_mask``: 1 land, 0 sea)
LAND_ATTRS = {"standard_name": "land_binary_mask", "long_name": "land cells", "units": "1",
              "flag_values": np.array([0, 1], dtype=np.int8), "flag_meanings": "water land"}


def solution_dataset(problem, phi: np.ndarray, u: np.ndarray, *, costate: np.ndarray | None = None,
                     history: dict | None = None, title: str | None = None, **attrs):
    """Wrap a macroscopic solution as an xarray Dataset.

    Parameters
    ----------
    problem : adjointdoc.transport.TransportProblem
    phi : ndarray, shape (K + 1, ny, nx)
        Density at the interval boundaries.
    u : ndarray, shape (K, 2, ny, nx)
        Control per interval (km h-1).
    costate : ndarray, shape (K + 1, ny, nx), optional
    history : dict of 1-D arrays, optional
        Per-iteration records (``objective``, ``residual``, ``step``) on dim ``iteration``.
    title : str, optional
        The CF ``title``: what was solved. Default ``"adjointdoc solution: METHOD"``
        from the ``method`` attribute.
    **attrs
        Extra global attributes; dicts are stored as JSON.

    Returns
    -------
    xarray.Dataset
        Dims ``time`` (K + 1), ``interval`` (K), ``y``, ``x`` and, with a
        history, ``iteration``; each has a coordinate (``interval`` and
        ``iteration`` are 0-based indices). A problem with land adds ``land``
        (y, x), 1 on land cells (CF ``land_binary_mask``).
    """
    g = problem.grid
    t = problem.times
    coords = dict(g.coords())
    for name, axis in (("x", "X"), ("y", "Y")):
        coords[name].attrs.update(standard_name=f"projection_{name}_coordinate", axis=axis)
    coords["time"] = xr.Variable("time", t, {"units": "h", "long_name": "time",
                                             "standard_name": "time", "axis": "T"})
    coords["interval"] = xr.Variable("interval", np.arange(len(t) - 1),
                                     {"units": "1", "long_name": "control interval index"})
    coords["interval_start"] = xr.Variable(
        "interval", t[:-1], {"units": "h", "long_name": "start of control interval",
                             "standard_name": "time"}
    )
    v = problem.velocity(u)
    data = {
        "density": (("time", "y", "x"), phi,
                    {"units": "km-2", "long_name": "agent probability density"}),
        "control_x": (("interval", "y", "x"), u[:, 0],
                      {"units": "km h-1", "long_name": "control velocity, x component"}),
        "control_y": (("interval", "y", "x"), u[:, 1],
                      {"units": "km h-1", "long_name": "control velocity, y component"}),
        "velocity_x": (("interval", "y", "x"), v[:, 0],
                       {"units": "km h-1", "long_name": "transport velocity u + w, x"}),
        "velocity_y": (("interval", "y", "x"), v[:, 1],
                       {"units": "km h-1", "long_name": "transport velocity u + w, y"}),
    }
    land = problem.land
    if land is not None:
        data["land"] = (("y", "x"), np.asarray(land, dtype=np.int8), LAND_ATTRS)
    if costate is not None:
        data["costate"] = (("time", "y", "x"), costate,
                           {"units": "1", "long_name": "costate (discrete adjoint) lambda"})
    if history:
        n = None
        for name, values in history.items():
            values = np.asarray(values, dtype=float)
            n = len(values)
            data[name] = (("iteration",), values, dict(HISTORY_ATTRS.get(
                name, {"units": "1", "long_name": f"{name} per optimiser iteration"})))
        coords["iteration"] = xr.Variable("iteration", np.arange(n),
                                          {"units": "1", "long_name": "optimiser iteration"})
    method = attrs.get("method")
    base = {
        "title": title or ("adjointdoc solution" + (f": {method}" if method else "")),
        "adjointdoc_version": __version__,
        "problem": problem.describe(),
        "mass_error": float(np.max(np.abs(g.integrate(phi) - 1.0))),
    }
    base.update(attrs)
    return xr.Dataset(data, coords=coords, attrs=_clean_attrs(base))


def optimum_dataset(result, functional, **attrs):
    """The solution Dataset of an optimiser's result: density, costate, control, history.

    Parameters
    ----------
    result : adjointdoc.optimize.OptimizeResult
    functional : adjointdoc.adjoint.ReducedFunctional
        The functional the result minimised (its state and costate at ``result.u``).
    **attrs
        More global attributes (see :func:`solution_dataset`).
    """
    return solution_dataset(
        functional.problem, functional.state(result.u), result.u,
        costate=functional.costate(result.u), history=result.history,
        method=result.method, status=result.status, objective_value=result.J,
        optimality_residual=result.residual, objective=functional.objective.describe(),
        **attrs,
    )

def _command_line() -> str:
    """The command line of this process, as a shell would take it back."""
    argv = list(sys.argv) or [""]
    prog = Path(argv[0])
    # ``python -m adjointdoc.cli`` (argv[0] is adjointdoc/cli/__main__.py) and the
    # console script are the same command
    module = prog.parent.name == "adjointdoc" or prog.parts[-3:-1] == ("adjointdoc", "cli")
    name = "adjointdoc" if module else (prog.name or "python")
    return shlex.join([name, *argv[1:]])


def _default_title(ds, path: Path) -> str:
    if is_agents_dataset(ds):
        return f"adjointdoc agent trajectories ({ds.sizes['agent']} agents)"
    return f"adjointdoc output {path.stem}"


def cf_dataset(ds, path=None, *, title: str | None = None, history: str | None = None):
    """A copy of ``ds`` with the CF-1.10 attributes adjointdoc files carry.

    Parameters
    ----------
    ds : xarray.Dataset
        Left unchanged.
    path : path, optional
        Target file; names the default title.
    title : str, optional
        Overrides ``ds.attrs["title"]``; default a title from the content.
    history : str, optional
        What made this version; default the command line of this process. It
        is put, with the UTC time, on top of any history ``ds`` already has.

    Returns
    -------
    xarray.Dataset
        With ``Conventions``, ``title``, ``history`` and ``source``, and
        ``units = "1"`` on numeric variables that had no units (CF reads those
        as dimensionless).
    """
    out = ds.copy(deep=False)  # new Variable objects: their attrs can be replaced
    for var in out.variables.values():
        if var.attrs.get("units") is None and var.dtype.kind in "fiub":
            # CF requires units of every dimensional quantity, so a number
            # without them is dimensionless: say so explicitly
            var.attrs = {**var.attrs, "units": "1"}
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    line = f"{stamp} {history or _command_line()}"
    old = out.attrs.get("history")
    p = Path(path) if path is not None else Path("dataset")
    out.attrs = {
        "Conventions": CONVENTIONS,
        "title": title or out.attrs.get("title") or _default_title(ds, p),
        "source": f"adjointdoc {__version__}",
        **{k: v for k, v in out.attrs.items()
           if k not in ("Conventions", "title", "source", "history")},
        "history": f"{line}\n{old}" if old else line,
    }
    return out


def _encoding(ds) -> dict:
    """Compression for numeric data variables, no ``_FillValue`` on coordinates."""
    enc = {}
    for name, var in ds.variables.items():
        if name in ds.coords:
            enc[name] = {"_FillValue": None}
        elif var.ndim > 0 and var.dtype.kind in "fiub":
            enc[name] = dict(COMPRESSION)
    return enc


def write_netcdf(ds, path, *, overwrite: bool = True, title: str | None = None,
                 history: str | None = None) -> Path:
    """Write ``ds`` to ``path`` atomically (temporary file in the same folder, then rename).

    The file gets the CF attributes of :func:`cf_dataset` (``title`` and
    ``history`` are passed on) and zlib level-4 compression of its numeric data
    variables; ``ds`` itself is not changed. An interrupted write never leaves a
    half-written file at ``path``.
    """
    out = cf_dataset(ds, path, title=title, history=history)
    with atomic_path(path, overwrite=overwrite) as tmp:
        out.to_netcdf(tmp, engine=ENGINE, encoding=_encoding(out))
    return Path(path)


def read_netcdf(path, *, require: tuple[str, ...] = ()):
    """Open a NetCDF file written by adjointdoc, fully loaded into memory.

    Raises
    ------
    ValidationError
        If the file is missing, not NetCDF/HDF5, or lacks a required variable.
    """
    path = Path(path)
    if not path.is_file():
        raise ValidationError(f"file {str(path)!r} does not exist; give the path of a .nc file")
    try:
        with xr.open_dataset(path, engine=ENGINE) as ds:
            ds = ds.load()
    except Exception as e:  # netCDF4/xarray raise many types for a foreign file
        raise ValidationError(
            f"{str(path)!r} is not a readable NetCDF-4 file ({type(e).__name__}: {e}); "
            f"give a file written by adjointdoc"
        ) from e
    missing = [v for v in require if v not in ds.variables]
    if missing:
        raise ValidationError(
            f"{str(path)!r} lacks the variable(s) {missing}; it does not look like an "
            f"adjointdoc solution file (variables found: {sorted(ds.data_vars)})"
        )
    return ds
