"""Checks of a loaded solution file before its density is evaluated.

:func:`validate_solution` checks a stored solution as strictly as the API
checks an initial density, and returns the sizes the resource estimate of
``adjointdoc evaluate`` needs. :mod:`adjointdoc.io` re-exports it.
"""

from __future__ import annotations

import json

import numpy as np

from adjointdoc.errors import AdjointdocError, ConfigError, ShapeError, ValidationError
from adjointdoc.scenario import Scenario

__all__ = ["validate_solution"]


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
