"""Ocean currents from CF NetCDF files, as one drift field per control interval.

:func:`read_currents` reads the eastward and northward sea-water velocity of a
CF file (any variable names, found by ``standard_name``) on x/y km or m, or on
longitude/latitude with a :class:`~adjointdoc.geography.Region`, steady or
time-dependent, and returns the mean of each control interval on the grid's
cell centres in km/h, the drift ``w`` of the transport problem.
:func:`write_currents` writes such a file.
"""

from __future__ import annotations

import datetime
import json
import math
import numbers
import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import xarray as xr
from scipy.interpolate import RegularGridInterpolator

from adjointdoc._version import __version__
from adjointdoc.atomic import atomic_path
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.geography import (
    Region,
    check_region_grid,
    file_axes,
    find_standard_name,
    open_cf_dataset,
    squeeze_other_dims,
)

if TYPE_CHECKING:
    from adjointdoc.grid import Grid

__all__ = ["EASTWARD", "NORTHWARD", "VELOCITY_UNITS", "TIME_UNITS", "read_currents",
           "write_currents", "interval_mean_weights", "time_in_hours"]

#: the CF standard names of the two components
EASTWARD = "eastward_sea_water_velocity"
NORTHWARD = "northward_sea_water_velocity"
#: accepted spellings of the velocity units and their factor to km/h
VELOCITY_UNITS = {
    "m s-1": 3.6, "m/s": 3.6, "m s**-1": 3.6, "m s^-1": 3.6, "m.s-1": 3.6,
    "km h-1": 1.0, "km/h": 1.0, "km h**-1": 1.0, "km h^-1": 1.0, "km.h-1": 1.0,
}
#: accepted time unit words and their factor to hours
TIME_UNITS = {"hours": 1.0, "hour": 1.0, "h": 1.0, "hr": 1.0,
              "seconds": 1.0 / 3600.0, "second": 1.0 / 3600.0, "s": 1.0 / 3600.0,
              "sec": 1.0 / 3600.0, "minutes": 1.0 / 60.0, "minute": 1.0 / 60.0,
              "min": 1.0 / 60.0, "days": 24.0, "day": 24.0, "d": 24.0}
_WHAT = "currents file"
#: missing values on water cells listed by name in the message
_SHOWN = 3


def time_in_hours(units: str, name: str = "time", path="") -> tuple[float, str]:
    """The factor from a time coordinate's ``units`` to hours, and its reference date.

    ``"hours"`` (hours from the plan's start), ``"hours since <date>"`` or
    ``"seconds since <date>"`` (also minutes and days); the reference date is
    the plan's t = 0. Returns ``(factor, date)``, ``date`` empty if none.

    Raises
    ------
    ValidationError
        On other units, with the accepted forms.
    """
    m = re.fullmatch(r"\s*([A-Za-z]+)(?:\s+since\s+(\S.*?))?\s*", units or "")
    if not m or m[1].lower() not in TIME_UNITS:
        raise ValidationError(
            f"{_WHAT} {str(path)!r}: time coordinate {name!r} has units {units!r}; use "
            f"'hours' (from the plan's start), 'hours since <date>' or 'seconds since <date>' "
            f"(the date is the plan's t = 0)")
    return TIME_UNITS[m[1].lower()], m[2] or ""


def interval_mean_weights(times_h: np.ndarray, edges_h: np.ndarray) -> np.ndarray:
    """Weights of the samples in the interval means of their piecewise-linear interpolant.

    Parameters
    ----------
    times_h : ndarray, shape (N,)
        Strictly increasing sample times, N >= 2.
    edges_h : ndarray, shape (K + 1,)
        Increasing interval edges inside ``[times_h[0], times_h[-1]]``.

    Returns
    -------
    ndarray, shape (K, N)
        Row k holds the weights w such that ``w @ f`` is
        ``(1 / (b - a)) int_a^b f(t) dt`` over interval k = [a, b], for the
        function f linear between the samples. The weights are >= 0 and each
        row sums to one.

    Notes
    -----
    On the part [c, d] of the segment [t_n, t_(n+1)] inside the interval, f is
    linear, so its integral is ``(d - c) (f(c) + f(d)) / 2`` (the trapezoid
    rule is exact); with ``f(c) = (1 - s_c) f_n + s_c f_(n+1)``,
    ``s_c = (c - t_n) / (t_(n+1) - t_n)``, this adds ``(d - c) (2 - s_c - s_d) / 2``
    to the weight of sample n and ``(d - c) (s_c + s_d) / 2`` to that of n + 1.
    """
    t = np.asarray(times_h, dtype=float)
    e = np.asarray(edges_h, dtype=float)
    W = np.zeros((len(e) - 1, len(t)))
    for k in range(len(e) - 1):
        a, b = e[k], e[k + 1]
        first = max(int(np.searchsorted(t, a, side="right")) - 1, 0)
        last = min(int(np.searchsorted(t, b, side="left")), len(t) - 1)
        for n in range(first, last):
            c, d = max(a, t[n]), min(b, t[n + 1])
            if d <= c:
                continue
            h = t[n + 1] - t[n]
            sc, sd = (c - t[n]) / h, (d - t[n]) / h
            W[k, n] += 0.5 * (d - c) * (2.0 - sc - sd)
            W[k, n + 1] += 0.5 * (d - c) * (sc + sd)
        W[k] /= b - a
    return W


def _velocity_factor(var, name: str, path) -> float:
    units = var.attrs.get("units")
    key = " ".join(units.split()) if isinstance(units, str) else None
    if key not in VELOCITY_UNITS:
        raise ValidationError(
            f"{_WHAT} {str(path)!r}: {name!r} has units {units!r}; the velocity must be in "
            f"'m s-1' (also 'm/s', 'm s**-1') or 'km h-1' (also 'km/h', 'km h**-1')")
    return VELOCITY_UNITS[key]


def _time_dim(ds, var, horizontal: tuple[str, str]) -> str | None:
    for d in var.dims:
        if d in horizontal or d not in ds.variables:
            continue
        c = ds[d]
        units = c.attrs.get("units", "")
        if (c.attrs.get("standard_name") == "time" or c.attrs.get("axis") == "T"
                or str(d).lower() in ("time", "t")
                or (isinstance(units, str) and " since " in units)):
            return str(d)
    return None


def _node_range(axis: np.ndarray, lo: float, hi: float) -> slice:
    """The smallest slice of the file's nodes (file order) that brackets [lo, hi]."""
    n = axis.size
    rev = axis[0] > axis[-1]
    asc = axis[::-1] if rev else axis
    i0 = max(int(np.searchsorted(asc, lo, side="right")) - 1, 0)
    i1 = min(int(np.searchsorted(asc, hi, side="left")), n - 1)
    return slice(n - 1 - i1, n - i0) if rev else slice(i0, i1 + 1)


def _check_horizon(t_h: np.ndarray, horizon: float, units: str, tname: str, path,
                   interval_hours: float, K: int) -> None:
    tol = 1e-9 * max(1.0, horizon)
    if t_h[0] > tol or t_h[-1] < horizon - tol:
        single = (f"; a single time is a steady current only without the time dimension "
                  f"(ds.isel({tname}=0))" if t_h.size == 1 else "")
        raise ValidationError(
            f"{_WHAT} {str(path)!r} covers t in [{t_h[0]:.6g}, {t_h[-1]:.6g}] h ({tname!r} in "
            f"{units!r}, whose reference date is the plan's t = 0) but the plan needs "
            f"[0, {horizon:.6g}] h ({K} intervals of {interval_hours:g} h); give a file that "
            f"spans the whole horizon, or shift its time units{single}")


def read_currents(path, grid: Grid, interval_hours: float, n_intervals: int, *,
                  region: Region | None = None, land=None) -> np.ndarray:
    """The ocean current of each control interval on the grid's cell centres, km/h.

    Parameters
    ----------
    path : path
        A CF NetCDF file with one variable of ``standard_name``
        ``eastward_sea_water_velocity`` and one of
        ``northward_sea_water_velocity`` (any names, the same dimensions), in
        ``m s-1`` or ``km h-1`` (the spellings of :data:`VELOCITY_UNITS`); on
        projection coordinates x/y (km or m from the grid's origin) or on
        longitude/latitude (needs ``region``), see
        :func:`adjointdoc.geography.file_axes`. Optionally a time dimension:
        without one the current is steady. Other dimensions must have length 1
        (a single depth level).
    grid : Grid
    interval_hours : float
        Length of a control interval, h.
    n_intervals : int
        K, the number of control intervals; the plan spans [0, K interval_hours].
    region : Region, optional
        Projects longitude/latitude onto the grid (it must span the grid); on
        lon/lat the eastward and northward components are the grid's x and y
        components.
    land : array_like of bool, shape (ny, nx), optional
        True on land: missing values are allowed there.

    Returns
    -------
    ndarray, shape (K, 2, ny, nx)
        ``[k, 0]`` the x (eastward) and ``[k, 1]`` the y (northward) component
        of the mean current over interval k, km/h; 0 on land cells.

    Raises
    ------
    ValidationError
        If the file lacks a component, has unknown units, does not cover every
        cell centre (both extents are given) or the horizon (both time ranges
        are given), or has a missing value (NaN or ``_FillValue``) that a water
        cell needs (the cell and the interval are named).

    Notes
    -----
    Time: the time coordinate is numeric with ``units`` ``"hours"`` (hours
    from the plan's start) or ``"<hours|seconds> since <date>"``, where the
    reference date is the plan's t = 0; it must be strictly increasing and
    cover [0, K Dt]. Between samples the current is linear in time, and
    interval k gets the exact mean of that piecewise-linear function over
    [k Dt, (k + 1) Dt] (:func:`interval_mean_weights`), not a quadrature.

    Space: bilinear interpolation (``scipy.interpolate.RegularGridInterpolator``)
    of the file's nodes onto the cell centres; every centre must lie within
    the nodes. Interpolation and time mean are both linear, so the order does
    not matter. A value is missing for a cell when a missing node has a
    positive weight in its time mean or its bilinear stencil; that is allowed
    on land cells only, and the current on land is 0.
    """
    if (isinstance(interval_hours, bool) or not isinstance(interval_hours, numbers.Real)
            or not math.isfinite(interval_hours) or interval_hours <= 0):
        raise ValidationError(f"interval_hours={interval_hours!r} must be a positive finite "
                              f"number of hours")
    if isinstance(n_intervals, bool) or not isinstance(n_intervals, numbers.Integral) \
            or n_intervals < 1:
        raise ValidationError(f"n_intervals={n_intervals!r} must be an integer >= 1")
    K = int(n_intervals)
    horizon = K * float(interval_hours)
    land = None if land is None else grid.check_land(land)
    water = np.ones(grid.shape, dtype=bool) if land is None else ~land
    centres = ((grid.x[0], grid.x[-1]), (grid.y[0], grid.y[-1]))

    with open_cf_dataset(path, _WHAT) as ds:
        names = [find_standard_name(ds, sn, _WHAT, path) for sn in (EASTWARD, NORTHWARD)]
        u, v = (ds[n] for n in names)
        if u.dims != v.dims or u.shape != v.shape:
            raise ValidationError(
                f"{_WHAT} {str(path)!r}: {names[0]!r} has dimensions {dict(u.sizes)} but "
                f"{names[1]!r} {dict(v.sizes)}; both components need the same dimensions")
        factors = [_velocity_factor(ds[n], n, path) for n in names]
        axes = file_axes(ds, names[0], path, region, grid, _WHAT)
        fx0, fx1, fy0, fy1 = axes.extent()
        tol_x, tol_y = 1e-9 * grid.Lx, 1e-9 * grid.Ly
        (cx0, cx1), (cy0, cy1) = centres
        if fx0 > cx0 + tol_x or fx1 < cx1 - tol_x or fy0 > cy0 + tol_y or fy1 < cy1 - tol_y:
            raise ValidationError(
                f"{_WHAT} {str(path)!r} does not cover the grid's cell centres: the file's "
                f"nodes span x in [{fx0:.6g}, {fx1:.6g}] km, y in [{fy0:.6g}, {fy1:.6g}] km "
                f"({axes.native}); the cell centres span x in [{cx0:.6g}, {cx1:.6g}] km, y in "
                f"[{cy0:.6g}, {cy1:.6g}] km; give a file over the whole region")
        tdim = _time_dim(ds, u, (axes.x_dim, axes.y_dim))
        keep = (axes.y_dim, axes.x_dim) if tdim is None else (tdim, axes.y_dim, axes.x_dim)
        sel = {axes.x_dim: _node_range(axes.x, cx0, cx1),
               axes.y_dim: _node_range(axes.y, cy0, cy1)}
        if tdim is None:
            W = np.ones((K, 1))
        else:
            tvar = ds[tdim]
            factor, _ = time_in_hours(tvar.attrs.get("units", ""), tdim, path)
            t_h = np.asarray(tvar.values, dtype=float) * factor
            if t_h.ndim != 1 or not np.all(np.isfinite(t_h)) or np.any(np.diff(t_h) <= 0):
                raise ValidationError(f"{_WHAT} {str(path)!r}: time coordinate {tdim!r} must "
                                      f"be finite and strictly increasing")
            _check_horizon(t_h, horizon, tvar.attrs.get("units", ""), tdim, path,
                           float(interval_hours), K)
            W = interval_mean_weights(t_h, np.arange(K + 1) * float(interval_hours))
            used = np.flatnonzero(W.any(axis=0))
            W = W[:, used]
            sel[tdim] = used
        fields = []
        for var, f in zip((u, v), factors, strict=True):
            var = squeeze_other_dims(var, keep, _WHAT, path).isel(sel).transpose(*keep)
            a = np.asarray(var.values, dtype=float) * f
            fields.append(a[None] if tdim is None else a)
    # (2, N, ny_f, nx_f) samples, made ascending in x and y for the interpolator
    F = np.stack(fields)
    xs, ys = axes.x[sel[axes.x_dim]], axes.y[sel[axes.y_dim]]
    if xs[0] > xs[-1]:
        xs, F = xs[::-1], F[..., ::-1]
    if ys[0] > ys[-1]:
        ys, F = ys[::-1], F[..., ::-1, :]
    if np.any(np.isinf(F)):
        raise ValidationError(f"{_WHAT} {str(path)!r} holds infinite velocities; every value "
                              f"must be finite or missing (NaN / _FillValue)")
    missing = np.isnan(F)
    # time means on the file's nodes: (ny_f, nx_f, 2, K)
    mean = np.einsum("kn,cnyx->yxck", W, np.where(missing, 0.0, F))
    gone = np.einsum("kn,cnyx->yxck", W, missing.astype(float))
    Y, X = np.meshgrid(grid.y, grid.x, indexing="ij")
    pts = np.column_stack([np.clip(Y.ravel(), ys[0], ys[-1]),
                           np.clip(X.ravel(), xs[0], xs[-1])])
    out = RegularGridInterpolator((ys, xs), mean)(pts).reshape(grid.ny, grid.nx, 2, K)
    lost = RegularGridInterpolator((ys, xs), gone)(pts).reshape(grid.ny, grid.nx, 2, K)
    out = np.ascontiguousarray(np.transpose(out, (3, 2, 0, 1)))
    bad = (np.transpose(lost, (3, 2, 0, 1)) > 0).any(axis=1) & water
    if bad.any():
        raise ValidationError(_missing_message(path, grid, region, bad, float(interval_hours),
                                               land is None))
    if land is not None:
        out[:, :, land] = 0.0
    return out


def _missing_message(path, grid: Grid, region: Region | None, bad: np.ndarray,
                     dt: float, no_land: bool) -> str:
    ks, js, is_ = np.nonzero(bad)
    where = []
    for k, j, i in list(zip(ks, js, is_, strict=True))[:_SHOWN]:
        x, y = grid.x[i], grid.y[j]
        geo = ""
        if region is not None:
            lon, lat = region.to_lonlat(x, y)
            geo = f", lon {float(lon):.4f}, lat {float(lat):.4f}"
        where.append(f"cell (j={j}, i={i}) at x={x:.4g} km, y={y:.4g} km{geo}, interval {k} "
                     f"(t in [{k * dt:g}, {(k + 1) * dt:g}] h)")
    more = f" and {len(ks) - _SHOWN} more (cell, interval) pairs" if len(ks) > _SHOWN else ""
    fix = ("pass the land mask (land=...) if these cells are land" if no_land
           else "these cells are water in the land mask")
    return (f"{_WHAT} {str(path)!r} has no current (a NaN or _FillValue) for the water "
            f"{'; '.join(where)}{more}; missing values are allowed on land cells only: "
            f"{fix}, or fill the file there")


def write_currents(path, grid: Grid, times_h, u_east, v_north, *, units: str = "m s-1",
                   region: Region | None = None, overwrite: bool = True) -> Path:
    """Write a CF currents file that :func:`read_currents` reads.

    Parameters
    ----------
    path : path
        The NetCDF file, CF-1.10, written atomically (a temporary file in the
        same folder renamed over the target, :func:`adjointdoc.atomic.atomic_path`).
    grid : Grid
        The values are at its cell centres.
    times_h : array_like, shape (N,), or None
        Strictly increasing times, hours from the plan's start (units
        ``"h"``); None for a steady current.
    u_east, v_north : array_like, shape (N, ny, nx), or (ny, nx) if steady
        Eastward and northward velocity in ``units``; NaN marks a missing value.
    units : str
        One of :data:`VELOCITY_UNITS`; stored as ``"m s-1"`` or ``"km h-1"``.
    region : Region, optional
        Store longitude/latitude coordinates (the region must span the grid)
        instead of x/y km.
    overwrite : bool
        Replace an existing file.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ShapeError
        On arrays of another shape.
    ValidationError
        On unknown units, times that are not strictly increasing, or infinite values.
    """
    key = " ".join(units.split()) if isinstance(units, str) else None
    if key not in VELOCITY_UNITS:
        raise ValidationError(f"units={units!r} is not a velocity unit; use one of "
                              f"{sorted(VELOCITY_UNITS)}")
    stored = "m s-1" if VELOCITY_UNITS[key] == 3.6 else "km h-1"
    steady = times_h is None
    if not steady:
        t = np.asarray(times_h, dtype=float)
        if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ValidationError("times_h must be at least 2 finite, strictly increasing "
                                  "hours (or None for a steady current)")
    want = grid.shape if steady else (t.size, *grid.shape)
    arrays = []
    for name, a in (("u_east", u_east), ("v_north", v_north)):
        a = np.asarray(a, dtype=float)
        if a.shape != want:
            raise ShapeError(f"{name} has shape {a.shape}, expected {want} "
                             f"({'(ny, nx)' if steady else '(N, ny, nx), N = len(times_h)'})")
        if np.any(np.isinf(a)):
            raise ValidationError(f"{name} holds infinite values; give finite velocities "
                                  f"(NaN marks a missing value)")
        arrays.append(a)
    if region is not None:
        check_region_grid(region, grid)
        lon = region.to_lonlat(grid.x, 0.0)[0]
        lat = region.to_lonlat(0.0, grid.y)[1]
        hdims = ("lat", "lon")
        coords = {
            "lon": xr.Variable("lon", lon, {"units": "degrees_east", "standard_name":
                                            "longitude", "long_name": "longitude",
                                            "axis": "X"}),
            "lat": xr.Variable("lat", lat, {"units": "degrees_north", "standard_name":
                                            "latitude", "long_name": "latitude", "axis": "Y"}),
        }
    else:
        hdims = ("y", "x")
        coords = dict(grid.coords())
        for name, axis in (("x", "X"), ("y", "Y")):
            coords[name].attrs.update(standard_name=f"projection_{name}_coordinate", axis=axis)
    dims = hdims if steady else ("time", *hdims)
    if not steady:
        coords["time"] = xr.Variable("time", t, {"units": "h", "standard_name": "time",
                                                 "long_name": "time from the start of the plan",
                                                 "axis": "T"})
    data = {
        "u_east": (dims, arrays[0], {"units": stored, "standard_name": EASTWARD,
                                     "long_name": "eastward sea water velocity"}),
        "v_north": (dims, arrays[1], {"units": stored, "standard_name": NORTHWARD,
                                      "long_name": "northward sea water velocity"}),
    }
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    attrs = {"Conventions": "CF-1.10", "title": "adjointdoc ocean currents",
             "source": f"adjointdoc {__version__}",
             "history": f"{stamp} adjointdoc.currents.write_currents"}
    if region is not None:
        attrs["region"] = json.dumps(region.to_dict())
    ds = xr.Dataset(data, coords=coords, attrs=attrs)
    encoding = {n: {"_FillValue": None} for n in ds.coords}
    encoding.update({n: {"zlib": True, "complevel": 4, "shuffle": True} for n in data})
    with atomic_path(path, overwrite=overwrite) as tmp:
        ds.to_netcdf(tmp, engine="netcdf4", encoding=encoding)
    return Path(path)
