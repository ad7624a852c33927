"""xarray datasets of solutions and their lossless, atomic NetCDF storage.

Schema (DESIGN section 7): dims ``(time, y, x)`` for fields at the interval
boundaries and ``(interval, y, x)`` for the piecewise-constant control. The
coordinates carry ``units`` and ``long_name``. Dict-valued metadata is stored as
JSON strings, because netCDF rejects dict attributes.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from adjointdoc._version import __version__
from adjointdoc.errors import OutputError, ValidationError

__all__ = [
    "solution_dataset",
    "write_netcdf",
    "read_netcdf",
    "atomic_write_text",
    "atomic_path",
    "json_attr",
    "jsonable",
]

ENGINE = "netcdf4"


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


def solution_dataset(problem, phi: np.ndarray, u: np.ndarray, *, costate: np.ndarray | None = None,
                     history: dict | None = None, **attrs):
    """Wrap a macroscopic solution as an xarray Dataset.

    Parameters
    ----------
    problem : adjointdoc.transport.TransportProblem
    phi : ndarray, shape (K + 1, ny, nx)
        Density at the interval boundaries.
    u : ndarray, shape (K, 2, ny, nx)
        Control per interval (km/h).
    costate : ndarray, shape (K + 1, ny, nx), optional
    history : dict of 1-D arrays, optional
        Per-iteration records (``objective``, ``residual``, ``step``) on dim ``iteration``.
    **attrs
        Extra global attributes; dicts are stored as JSON.

    Returns
    -------
    xarray.Dataset
    """
    import xarray as xr

    g = problem.grid
    t = problem.times
    coords = dict(g.coords())
    coords["time"] = xr.Variable("time", t, {"units": "hours", "long_name": "time"})
    coords["interval_start"] = xr.Variable(
        "interval", t[:-1], {"units": "hours", "long_name": "start of control interval"}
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
    if costate is not None:
        data["costate"] = (("time", "y", "x"), costate,
                           {"units": "1", "long_name": "costate (discrete adjoint) lambda"})
    if history:
        for name, values in history.items():
            data[name] = (("iteration",), np.asarray(values, dtype=float),
                          {"long_name": f"{name} per optimiser iteration"})
    base = {
        "adjointdoc_version": __version__,
        "problem": problem.describe(),
        "mass_error": float(np.max(np.abs(g.integrate(phi) - 1.0))),
    }
    base.update(attrs)
    return xr.Dataset(data, coords=coords, attrs=_clean_attrs(base))


def _check_target(path: Path, overwrite: bool) -> None:
    parent = path.parent
    if path.exists() and not overwrite:
        raise OutputError(
            f"output {str(path)!r} exists; pass overwrite=True (--overwrite) or choose another path"
        )
    if not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputError(f"cannot create output folder {str(parent)!r}: {e.strerror}") from e
    if not os.access(parent, os.W_OK):
        raise OutputError(
            f"output folder {str(parent)!r} is not writable; choose a folder you can write to"
        )


@contextlib.contextmanager
def atomic_path(path, *, overwrite: bool = True):
    """Yield a temporary path in the target's folder; rename it over ``path`` on success.

    On any exception, KeyboardInterrupt included, the temporary file is removed
    and ``path`` is left as it was: a reader sees the old file or the new one.
    """
    path = Path(path)
    _check_target(path, overwrite)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_netcdf(ds, path, *, overwrite: bool = True) -> Path:
    """Write ``ds`` to ``path`` atomically (temporary file in the same folder, then rename).

    An interrupted write never leaves a half-written file at ``path``.
    """
    with atomic_path(path, overwrite=overwrite) as tmp:
        ds.to_netcdf(tmp, engine=ENGINE)
    return Path(path)


def atomic_write_text(path, text: str, *, overwrite: bool = True) -> Path:
    """Write a text file atomically."""
    with atomic_path(path, overwrite=overwrite) as tmp, open(tmp, "w") as f:
        f.write(text)
    return Path(path)


def read_netcdf(path, *, require: tuple[str, ...] = ()):
    """Open a NetCDF file written by adjointdoc, fully loaded into memory.

    Raises
    ------
    ValidationError
        If the file is missing, not NetCDF/HDF5, or lacks a required variable.
    """
    import xarray as xr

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
