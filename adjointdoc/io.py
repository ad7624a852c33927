"""xarray datasets of solutions and their lossless, atomic NetCDF storage.

Schema: dims ``(time, y, x)`` for fields at the interval boundaries and
``(interval, y, x)`` for the piecewise-constant control; ``iteration`` for the
optimiser history. Every dimension has a coordinate, and every variable
``units`` and ``long_name``. Dict-valued metadata is stored as JSON strings,
because netCDF rejects dict attributes.

Every file :func:`write_netcdf` writes follows the CF conventions (CF-1.10):

* global attributes ``Conventions``, ``title``, ``history`` (the time and the
  command line that wrote it, newest first) and ``source`` (package and
  version);
* one UDUNITS spelling per quantity, ``km``, ``h``, ``km h-1``, ``km-2``,
  ``rad-1`` (older spellings such as ``hours`` and ``km/h`` are rewritten on
  writing, see :data:`UNIT_SPELLINGS`), and ``1`` for dimensionless numbers;
* ``standard_name`` and ``axis`` on the coordinates CF names (x, y, time);
* no ``_FillValue`` on coordinates (they are never missing);
* numeric data variables compressed losslessly (zlib, level 4).
"""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import shlex
import sys
import tempfile
from pathlib import Path

import numpy as np

from adjointdoc._version import __version__
from adjointdoc.errors import OutputError, ValidationError

__all__ = [
    "solution_dataset",
    "cf_dataset",
    "write_netcdf",
    "read_netcdf",
    "atomic_write_text",
    "atomic_path",
    "json_attr",
    "jsonable",
    "publish_mode",
    "validate_solution",
]

ENGINE = "netcdf4"

#: the CF version the files follow
CONVENTIONS = "CF-1.10"
#: older unit spellings and the one UDUNITS spelling every file uses instead
UNIT_SPELLINGS = {
    "hours": "h", "hour": "h", "hr": "h",
    "seconds": "s", "second": "s", "sec": "s",
    "km/h": "km h-1", "km h^-1": "km h-1", "kmh": "km h-1",
    "1/km^2": "km-2", "km^-2": "km-2",
    "1/rad": "rad-1", "rad^-1": "rad-1",
}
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
}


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
        ``iteration`` are 0-based indices).
    """
    import xarray as xr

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


def _command_line() -> str:
    """The command line of this process, as a shell would take it back."""
    argv = list(sys.argv) or [""]
    prog = Path(argv[0])
    # ``python -m adjointdoc.cli`` and the console script are the same command
    name = "adjointdoc" if prog.parent.name == "adjointdoc" else (prog.name or "python")
    return shlex.join([name, *argv[1:]])


def _default_title(ds, path: Path) -> str:
    if {"x", "y"} <= set(ds.data_vars) and "agent" in ds.dims:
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
        With ``Conventions``, ``title``, ``history`` and ``source``, the unit
        spellings of :data:`UNIT_SPELLINGS` replaced, and ``units = "1"`` on
        numeric variables that had no units (CF reads those as dimensionless).
    """
    out = ds.copy(deep=False)  # new Variable objects: their attrs can be replaced
    for var in out.variables.values():
        units = var.attrs.get("units")
        if isinstance(units, str) and units.strip() in UNIT_SPELLINGS:
            var.attrs = {**var.attrs, "units": UNIT_SPELLINGS[units.strip()]}
        elif units is None and var.dtype.kind in "fiub":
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


def _umask() -> int:
    try:  # Linux reports it without changing it
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0o022)  # elsewhere: read it by setting it, and restore it at once
    os.umask(old)
    return old


def publish_mode(path) -> None:
    """Give a finished temporary file the mode a plain ``open`` would: 0666 less the umask.

    ``tempfile.mkstemp`` creates files 0600, so results renamed from one would be
    readable by their owner only (0644 is expected under the usual umask 022).
    """
    os.chmod(path, 0o666 & ~_umask())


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
        publish_mode(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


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


# ------------------------------------------------------- loaded solutions
#: attributes of a solution file and the type each must have
_INT_ATTRS = ("n_agents", "gamma", "n_intervals", "kernel_supersample")
_FLOAT_ATTRS = ("sensor_range_km", "window_hours", "speed_min_kmh", "speed_max_kmh",
                "interval_hours")
_MODEL_ATTRS = ("n_agents", "sensor_range_km", "gamma", "window_hours", "speed_min_kmh",
                "speed_max_kmh")
_MODEL_VARS = ("heading_pdf", "speed_weight", "heading", "speed", "window_start")


def _plain(v):
    """A NumPy scalar as the Python value it holds, for messages."""
    return v.item() if isinstance(v, np.generic) else v


def _attr_types(attrs: dict, where: str) -> None:
    from adjointdoc.errors import ConfigError

    for name in _INT_ATTRS:
        v = attrs.get(name)
        if v is not None and (isinstance(v, bool | np.bool_)
                              or not isinstance(v, int | np.integer) or v < 0):
            raise ConfigError(
                f"{where}: attribute {name}={_plain(v)!r} has type {type(v).__name__}; expected "
                f"a non-negative integer (the file was not written by adjointdoc, or was edited)"
            )
    for name in _FLOAT_ATTRS:
        v = attrs.get(name)
        if v is not None and (isinstance(v, bool | np.bool_)
                              or not isinstance(v, int | float | np.integer | np.floating)
                              or not np.isfinite(v)):
            raise ConfigError(
                f"{where}: attribute {name}={_plain(v)!r} has type {type(v).__name__}; expected "
                f"a finite number (the file was not written by adjointdoc, or was edited)"
            )
    form = attrs.get("detection_form")
    if form is not None and not isinstance(form, str):
        raise ConfigError(f"{where}: attribute detection_form={form!r} must be a string "
                          f"('poisson' or 'binomial')")


def _json_attr(attrs: dict, name: str, where: str):
    from adjointdoc.errors import ConfigError

    text = attrs.get(name)
    if text is None:
        return None
    try:
        value = json.loads(text) if isinstance(text, str) else None
    except ValueError:
        value = None
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: attribute {name} is not a JSON object (found "
                          f"{str(text)[:60]!r}); the file was not written by adjointdoc")
    return value


def _file_grid(ds, where: str) -> tuple[int, int, float, float]:
    """(nx, ny, Lx, Ly) from the scenario, the problem or the coordinates, each checked."""
    from adjointdoc.errors import AdjointdocError, ConfigError, ShapeError
    from adjointdoc.scenario import Scenario

    for name in ("x", "y"):
        if name not in ds.coords or ds[name].ndim != 1 or ds[name].dtype.kind not in "fiu":
            raise ShapeError(f"{where}: density needs a numeric 1-d coordinate {name!r} (cell "
                             f"centres, km); give a file written by adjointdoc")
        c = ds[name].values
        if c.size < 2 or not np.all(np.isfinite(c)):
            raise ShapeError(f"{where}: coordinate {name} must hold at least 2 finite cell "
                             f"centres")
    nx, ny = ds.sizes["x"], ds.sizes["y"]
    scenario = _json_attr(ds.attrs, "scenario", where)
    problem = _json_attr(ds.attrs, "problem", where)
    if scenario is not None:
        try:
            sc = Scenario.from_dict(scenario)
        except AdjointdocError as e:
            raise ConfigError(f"{where}: its scenario attribute is not valid: {e}") from None
        grid, origin = (sc.nx, sc.ny, sc.Lx, sc.Ly), "its scenario"
        for name in _MODEL_ATTRS + ("kernel_supersample", "detection_form", "interval_hours",
                                    "n_intervals"):
            if name in ds.attrs and ds.attrs[name] != getattr(sc, name):
                raise ConfigError(
                    f"{where}: attribute {name}={_plain(ds.attrs[name])!r} disagrees with its "
                    f"scenario ({name}={getattr(sc, name)!r}); the file was edited or mixed "
                    f"from two runs"
                )
    elif problem is not None and isinstance(problem.get("grid"), dict):
        g = problem["grid"]
        grid, origin = (g.get("nx"), g.get("ny"), g.get("Lx"), g.get("Ly")), "its problem"
    else:
        dx = float(ds["x"].values[1] - ds["x"].values[0])
        dy = float(ds["y"].values[1] - ds["y"].values[0])
        Lx = float(ds.attrs.get("Lx", nx * dx))
        Ly = float(ds.attrs.get("Ly", ny * dy))
        grid, origin = (nx, ny, Lx, Ly), "the cell-centred grid of its coordinates"
    gnx, gny, Lx, Ly = grid
    if not all(isinstance(v, int | float) and np.isfinite(v) and v > 0 for v in grid):
        raise ConfigError(f"{where}: the grid of {origin} is not valid: {grid}")
    for name, n, L in (("x", gnx, Lx), ("y", gny, Ly)):
        c = ds[name].values.astype(float)
        want = (np.arange(n) + 0.5) * (L / n)
        if c.size != n or not np.allclose(c, want, rtol=0.0, atol=1e-9 * L):
            raise ConfigError(
                f"{where}: coordinate {name} ({c.size} cells, {c[0]:.6g} .. {c[-1]:.6g} km) "
                f"disagrees with {origin} ({n} cells of {L / n:.6g} km, centres "
                f"{want[0]:.6g} .. {want[-1]:.6g} km); the file was edited or mixed from two "
                f"runs"
            )
    return int(gnx), int(gny), float(Lx), float(Ly)


def validate_solution(ds, source: str = "the dataset", *, rtol: float = 1e-8) -> dict:
    """Check a loaded solution as strictly as the API checks ``phi0``; return its sizes.

    Parameters
    ----------
    ds : xarray.Dataset
        A solution: ``density`` on (time, y, x), coordinates ``x``, ``y``, ``time``
        and the target model (variables and attributes of
        :meth:`adjointdoc.detection.TargetModel.to_dataset_vars` / ``to_attrs``).
    source : str
        The file name, for the messages.
    rtol : float
        Allowed ``|mass - 1|`` of every density level.

    Returns
    -------
    dict
        Scenario-named sizes of the evaluation (``nx``, ``ny``, ``Lx``, ``Ly``,
        ``interval_minutes``, ``horizon_hours``, ``window_hours``, ``n_windows``,
        ``n_headings``, ``n_speeds``, ``kernel_supersample``, ``gamma``,
        ``sensor_range_km``, ``speed_max_kmh``) for
        :func:`adjointdoc.resources.estimate_evaluation`.

    Raises
    ------
    ConfigError
        A missing target-model entry, an attribute of the wrong type, or
        coordinates or attributes that disagree with the file's scenario.
    ShapeError
        A density that is not on (time, y, x), or not numeric.
    ValidationError
        A density with NaN, inf or negative values, or a level whose mass is not 1.
    """
    from adjointdoc.errors import ConfigError, ShapeError

    where = str(source)
    if "density" not in ds.variables:
        raise ConfigError(f"{where}: dataset has no 'density' variable on (time, y, x)")
    dens = ds["density"]
    if set(dens.dims) != {"time", "y", "x"}:
        raise ShapeError(
            f"{where}: density has dimensions {tuple(dens.dims)}; a solution density lies on "
            f"(time, y, x) (a missing time dimension means this is not a solution file)"
        )
    if dens.dtype.kind not in "fiu":
        raise ShapeError(f"{where}: density has dtype {dens.dtype}; expected real numbers")
    missing = [v for v in _MODEL_VARS if v not in ds.variables]
    missing += [a for a in _MODEL_ATTRS if a not in ds.attrs]
    if missing:
        raise ConfigError(
            f"{where}: dataset lacks the target model entries {missing}; write it with "
            f"TargetModel.to_dataset_vars() and to_attrs()"
        )
    _attr_types(ds.attrs, where)
    for name in _MODEL_VARS:
        a = ds[name].values
        if a.dtype.kind not in "fiu" or not np.all(np.isfinite(a)):
            raise ConfigError(f"{where}: variable {name} must hold finite numbers")
    nx, ny, Lx, Ly = _file_grid(ds, where)
    phi = dens.transpose("time", "y", "x").values
    bad = int(np.sum(~np.isfinite(phi)))
    if bad:
        k = int(np.argwhere(~np.isfinite(phi))[0][0])
        raise ValidationError(f"{where}: density has {bad} NaN or inf values (first at time "
                              f"level {k}); a density must be finite everywhere")
    if phi.size and phi.min() < 0:
        k = int(np.argmin(phi.min(axis=(1, 2))))
        raise ValidationError(f"{where}: density has negative values (min {phi.min():.3g} at "
                              f"time level {k}); a density must be >= 0")
    mass = phi.sum(axis=(1, 2)) * (Lx / nx) * (Ly / ny)
    off = np.abs(mass - 1.0)
    if off.size and off.max() > rtol:
        k = int(np.argmax(off))
        raise ValidationError(
            f"{where}: density level {k} integrates to {mass[k]:.12g}, not 1 (allowed |mass - "
            f"1| <= {rtol:g}); a solution's density has unit mass at every time"
        )
    t = ds["time"].values if "time" in ds.coords else None
    if t is None or t.dtype.kind not in "fiu" or not np.all(np.isfinite(t)) \
            or np.any(np.diff(t) <= 0):
        raise ShapeError(f"{where}: the time coordinate must hold increasing finite hours")
    dt = ds.attrs.get("interval_hours")
    if dt is None:
        dt = float(t[1] - t[0]) if t.size > 1 else None
    elif not np.allclose(np.diff(t), dt, rtol=1e-9, atol=0.0):
        raise ConfigError(f"{where}: the time coordinate is not spaced by the attribute "
                          f"interval_hours={dt!r}")
    if dt is None:
        raise ConfigError(f"{where}: dataset has neither an interval_hours attribute nor a "
                          f"time axis")
    K = ds.attrs.get("n_intervals", round(float(t[-1] - t[0]) / dt))
    a = ds.attrs
    return {"nx": nx, "ny": ny, "Lx": Lx, "Ly": Ly, "interval_minutes": 60.0 * float(dt),
            "horizon_hours": float(K) * float(dt), "window_hours": float(a["window_hours"]),
            "n_windows": int(ds.sizes.get("window_start", 1)),
            "n_headings": int(ds["heading"].size), "n_speeds": int(ds["speed"].size),
            "kernel_supersample": int(a.get("kernel_supersample", 6)), "gamma": int(a["gamma"]),
            "sensor_range_km": float(a["sensor_range_km"]),
            "speed_max_kmh": float(a["speed_max_kmh"])}
