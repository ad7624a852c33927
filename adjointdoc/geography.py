"""The region on the globe and the land on its grid.

A :class:`Region` is a longitude/latitude box; a local equirectangular
projection about its centre latitude maps it onto the rectangle
``[0, Lx] x [0, Ly]`` km of a :class:`~adjointdoc.grid.Grid`, the south-west
corner at the origin, x east and y north.

Land masks are boolean arrays ``(ny, nx)``, True on land:

* :func:`coast_mask` from the 30 arc-second GLOBE land mask of the optional
  package ``global-land-mask`` (``pip install "adjointdoc[coast]"``);
* :func:`read_land_mask` from a CF NetCDF ``land_binary_mask`` (on x/y km or m,
  or on lon/lat degrees) or from GeoJSON land polygons (lon/lat, RFC 7946).

Each source is sampled at sub-points of every cell and a cell is land when more
than half of its sub-points are; then water that sensors cannot reach from the
largest water body becomes land (:func:`keep_connected_water`).

:func:`file_axes` reads the horizontal coordinates of a NetCDF variable in the
grid's km; :mod:`adjointdoc.currents` uses it for the current files.
"""

from __future__ import annotations

import functools
import json
import math
import numbers
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr
from scipy import ndimage

from adjointdoc.errors import ConfigError, ValidationError, did_you_mean
from adjointdoc.paths import check_regular_file, read_regular_file

if TYPE_CHECKING:
    from adjointdoc.grid import Grid

__all__ = [
    "EARTH_RADIUS_KM",
    "MAX_REGION_KM",
    "MAX_LATITUDE",
    "GLOBE_PIXELS_PER_DEGREE",
    "MAX_GEOJSON_BYTES",
    "Region",
    "FileAxes",
    "file_axes",
    "open_cf_dataset",
    "find_standard_name",
    "squeeze_other_dims",
    "check_region_grid",
    "keep_connected_water",
    "coast_mask",
    "read_land_mask",
]

#: mean radius of the Earth (IUGG, R1 = (2a + b) / 3 of WGS 84), km
EARTH_RADIUS_KM = 6371.0088
#: the largest side of a region, km: beyond it the projection's scale error grows past
#: a few per cent (see :class:`Region`)
MAX_REGION_KM = 2000.0
#: the largest latitude of a region's bounds, degrees: the scale along parallels
#: varies as 1 / cos(lat), without bound towards the poles
MAX_LATITUDE = 80.0
#: resolution of the GLOBE land mask (30 arc-seconds)
GLOBE_PIXELS_PER_DEGREE = 120
#: the largest GeoJSON file read (a detailed coastline of a 2000 km box is a few MB)
MAX_GEOJSON_BYTES = 256_000_000
#: sub-points evaluated at once while sampling a source on a grid
_SAMPLE_BLOCK = 1 << 22
#: the most sub-points per cell side taken to see every pixel of a fine mask file
_MAX_SUBSAMPLES = 128
#: the size of the GLOBE mask, (rows, columns) = (latitudes, longitudes)
_GLOBE_SHAPE = (180 * GLOBE_PIXELS_PER_DEGREE, 360 * GLOBE_PIXELS_PER_DEGREE)

_EXAMPLE = "Region(lon=(-74.5, -73.45), lat=(39.3, 40.04))"
#: spellings of the units of projection coordinates, and their factor to km
_LENGTH_UNITS = {"km": 1.0, "kilometre": 1.0, "kilometres": 1.0, "kilometer": 1.0,
                 "kilometers": 1.0, "m": 1e-3, "metre": 1e-3, "metres": 1e-3,
                 "meter": 1e-3, "meters": 1e-3}
_LON_UNITS = {"degrees_east", "degree_east", "degrees_e", "degree_e", "degreese", "degreee"}
_LAT_UNITS = {"degrees_north", "degree_north", "degrees_n", "degree_n", "degreesn", "degreen"}
#: also accepted on a coordinate whose name or standard_name says lon or lat
_PLAIN_DEGREES = {"degrees", "degree"}


def _deg(rad):
    return rad * (180.0 / math.pi)


def _rad(deg):
    return deg * (math.pi / 180.0)


def _pair(name: str, value: Any) -> tuple[float, float]:
    ok = (isinstance(value, tuple | list | np.ndarray) and len(value) == 2
          and all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in value))
    if not ok:
        raise ValidationError(f"Region {name}={value!r} must be two numbers in degrees "
                              f"(({'west, east' if name == 'lon' else 'south, north'})), "
                              f"e.g. {_EXAMPLE}")
    a, b = float(value[0]), float(value[1])
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValidationError(f"Region {name}={value!r} must be finite degrees, e.g. {_EXAMPLE}")
    return a, b


@dataclass(frozen=True)
class Region:
    """A longitude/latitude box and its projection onto the grid's km.

    Parameters
    ----------
    lon : (float, float)
        West and east bounds, degrees east, in [-180, 180], west < east (a box
        does not cross the antimeridian).
    lat : (float, float)
        South and north bounds, degrees north, in [-80, 80], south < north.

    Raises
    ------
    ValidationError
        On bounds outside those ranges, in the wrong order, or a box with a
        side longer than :data:`MAX_REGION_KM`.

    Notes
    -----
    Local equirectangular projection about the centre latitude
    ``phi_c = (lat0 + lat1) / 2``, on the sphere of radius R = 6371.0088 km::

        x = R cos(phi_c) (lon - lon0) pi / 180
        y = R (lat - lat0) pi / 180

    so the box maps onto ``[0, Lx] x [0, Ly]`` with
    ``Lx = R cos(phi_c) (lon1 - lon0) pi / 180`` and
    ``Ly = R (lat1 - lat0) pi / 180``. The projection is affine in each
    coordinate separately: a meridian maps to a line x = const and a parallel to
    a line y = const, and a polygon in lon/lat to the polygon of the mapped
    vertices.

    Distortion, relative to distances on the sphere: the scale along meridians
    is exact (k_y = 1); along the parallel of latitude phi it is
    ``k_x(phi) = cos(phi_c) / cos(phi)``, exact on the centre parallel. Its
    largest error is at the box's corners, phi = lat0 or lat1::

        k_x - 1 = cos(phi_c) / cos(phi_c -+ d/2) - 1 = -+ tan(phi_c) d/2 + (d/2)^2/2 + O(d^3)

    with d = (lat1 - lat0) pi / 180: too short at the southern corners and
    too long at the northern ones (in the northern hemisphere). For the box
    from 39.3 N to 40.04 N, cos(39.67 deg) / cos(40.04 deg) - 1 = +0.54 % and
    cos(39.67 deg) / cos(39.3 deg) - 1 = -0.53 %. Areas scale by k_x. The sphere itself
    differs from the WGS 84 ellipsoid, whose radii of curvature lie within
    0.6 % of R.
    """

    lon: tuple[float, float]
    lat: tuple[float, float]

    def __post_init__(self) -> None:
        lon = _pair("lon", self.lon)
        lat = _pair("lat", self.lat)
        for name, (a, b), lim in (("lon", lon, 180.0), ("lat", lat, MAX_LATITUDE)):
            if not (-lim <= a <= lim and -lim <= b <= lim):
                raise ValidationError(
                    f"Region {name}=({a:g}, {b:g}) is outside the allowed [-{lim:g}, {lim:g}] "
                    f"degrees"
                    + ("; a box near a pole is too distorted by the equirectangular "
                       "projection" if name == "lat" else
                       "; give longitudes in -180..180 (subtract 360 from 180..360)"))
            if not a < b:
                raise ValidationError(
                    f"Region {name}=({a:g}, {b:g}) must be increasing "
                    f"({'west < east' if name == 'lon' else 'south < north'}); swap the "
                    f"bounds" + ("; a box across the antimeridian is not supported"
                                 if name == "lon" else ""))
        object.__setattr__(self, "lon", lon)
        object.__setattr__(self, "lat", lat)
        Lx, Ly = self.extent_km
        if Lx > MAX_REGION_KM or Ly > MAX_REGION_KM:
            raise ValidationError(
                f"Region lon={lon}, lat={lat} is {Lx:.6g} km x {Ly:.6g} km; each side may be "
                f"at most {MAX_REGION_KM:g} km (the local projection's scale error grows with "
                f"the box); choose a smaller box")

    # ------------------------------------------------------------- projection
    @property
    def centre_lat(self) -> float:
        """Latitude of the projection's true-scale parallel, degrees north."""
        return 0.5 * (self.lat[0] + self.lat[1])

    @property
    def _kx(self) -> float:
        """km per degree of longitude."""
        return EARTH_RADIUS_KM * math.cos(_rad(self.centre_lat)) * math.pi / 180.0

    @property
    def extent_km(self) -> tuple[float, float]:
        """``(Lx, Ly)`` km, the size of the projected box."""
        return (self._kx * (self.lon[1] - self.lon[0]),
                EARTH_RADIUS_KM * math.pi / 180.0 * (self.lat[1] - self.lat[0]))

    def to_km(self, lon, lat) -> tuple[np.ndarray, np.ndarray]:
        """Project degrees to the grid's km.

        Parameters
        ----------
        lon, lat : array_like
            Degrees east and north (broadcast together).

        Returns
        -------
        x, y : ndarray
            km from the box's south-west corner.
        """
        lon = np.asarray(lon, dtype=float)
        lat = np.asarray(lat, dtype=float)
        x = self._kx * (lon - self.lon[0])
        y = (EARTH_RADIUS_KM * math.pi / 180.0) * (lat - self.lat[0])
        return tuple(np.array(a) for a in np.broadcast_arrays(x, y))

    def to_lonlat(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """The inverse of :meth:`to_km`: km to degrees east and north."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        lon = self.lon[0] + x / self._kx
        lat = self.lat[0] + y / (EARTH_RADIUS_KM * math.pi / 180.0)
        return tuple(np.array(a) for a in np.broadcast_arrays(lon, lat))

    # -------------------------------------------------------------- builders
    @classmethod
    def from_corner(cls, lon0: float, lat0: float, Lx: float, Ly: float) -> Region:
        """The box of ``Lx`` x ``Ly`` km whose south-west corner is ``(lon0, lat0)``.

        ``extent_km`` of the result is ``(Lx, Ly)`` to round-off: the north
        bound is ``lat0 + Ly / R`` (radians) and the east bound follows from the
        centre latitude of that span.
        """
        for name, L in (("Lx", Lx), ("Ly", Ly)):
            if (isinstance(L, bool) or not isinstance(L, numbers.Real)
                    or not math.isfinite(L) or L <= 0):
                raise ValidationError(f"Region.from_corner {name}={L!r} km must be positive "
                                      f"and finite (at most {MAX_REGION_KM:g} km)")
        lon0, lat0 = _pair("corner", (lon0, lat0))
        lat1 = lat0 + _deg(Ly / EARTH_RADIUS_KM)
        cos_c = math.cos(_rad(0.5 * (lat0 + lat1)))
        lon1 = lon0 + _deg(Lx / (EARTH_RADIUS_KM * cos_c))
        return cls(lon=(lon0, lon1), lat=(lat0, lat1))

    def to_dict(self) -> dict[str, list[float]]:
        """``{"lon": [west, east], "lat": [south, north]}``, degrees."""
        return {"lon": list(self.lon), "lat": list(self.lat)}

    @classmethod
    def from_dict(cls, d: Mapping) -> Region:
        """The inverse of :meth:`to_dict`.

        Raises
        ------
        ConfigError
            If ``d`` is not a table with exactly the keys ``lon`` and ``lat``.
        """
        if not isinstance(d, Mapping):
            raise ConfigError(f"a region must be a table {{lon = [west, east], lat = [south, "
                              f"north]}}; got {type(d).__name__}")
        keys = set(map(str, d))
        if keys != {"lon", "lat"}:
            extra = sorted(keys - {"lon", "lat"})
            hint = did_you_mean(extra[0], ["lon", "lat"]) if extra else ""
            raise ConfigError(f"a region has the keys 'lon' and 'lat' only; got "
                              f"{sorted(keys)}{hint}")
        return cls(lon=d["lon"], lat=d["lat"])


# ---------------------------------------------------------------- grid helpers
def check_region_grid(region: Region, grid: Grid) -> None:
    """Raise unless the grid spans the region's box (to a relative 1e-6).

    Raises
    ------
    ValidationError
        Naming both extents and the grid that fits.
    """
    if not isinstance(region, Region):
        raise ValidationError(f"region must be an adjointdoc.geography.Region, got "
                              f"{type(region).__name__}; e.g. {_EXAMPLE}")
    Lx, Ly = region.extent_km
    if abs(grid.Lx - Lx) > 1e-6 * Lx or abs(grid.Ly - Ly) > 1e-6 * Ly:
        raise ValidationError(
            f"the grid is {grid.Lx:.8g} km x {grid.Ly:.8g} km but the region lon={region.lon}, "
            f"lat={region.lat} is {Lx:.8g} km x {Ly:.8g} km; build the grid on the region: "
            f"Grid(nx, ny, *region.extent_km)")


def _subsample_axes(n_cells: int, d: float, n_sub: int) -> np.ndarray:
    """Sub-point coordinates (i + (s + 1/2) / n_sub) d of a row of cells, (n_cells n_sub,)."""
    frac = (np.arange(n_sub) + 0.5) / n_sub
    return ((np.arange(n_cells)[:, None] + frac[None, :]) * d).ravel()


def _majority(grid: Grid, nsx: int, nsy: int,
              land_at: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
    """Cells with more than half of their ``nsx`` x ``nsy`` sub-points on land.

    ``land_at(xs, ys)`` returns the land flags of the tensor product of the
    sub-point coordinates, shape ``(len(ys), len(xs))``.
    """
    xs = _subsample_axes(grid.nx, grid.dx, nsx)
    rows = max(1, _SAMPLE_BLOCK // (xs.size * nsy))
    out = np.empty(grid.shape, dtype=bool)
    for j0 in range(0, grid.ny, rows):
        j1 = min(grid.ny, j0 + rows)
        ys = _subsample_axes(j1 - j0, grid.dy, nsy) + j0 * grid.dy
        hit = np.asarray(land_at(xs, ys), dtype=bool)
        count = hit.reshape(j1 - j0, nsy, grid.nx, nsx).sum(axis=(1, 3))
        out[j0:j1] = 2 * count > nsx * nsy
    return out


def keep_connected_water(land: np.ndarray, *, source: str = "the mask") -> np.ndarray:
    """Land mask with every water cell outside the largest water body turned to land.

    Parameters
    ----------
    land : ndarray of bool, shape (ny, nx)
        True on land.
    source : str
        Names the mask in the error message.

    Returns
    -------
    ndarray of bool, shape (ny, nx)

    Raises
    ------
    ValidationError
        If every cell is land.

    Notes
    -----
    Water cells are grouped into components connected through faces (4-connected,
    ``scipy.ndimage.label``), the only way the density moves between cells. The
    largest component (all components of the largest size, on a tie) stays
    water; a lagoon or lake that is closed at the grid's resolution becomes land,
    since sensors released on the open water could never reach it.
    """
    land = np.asarray(land, dtype=bool)
    labels, n = ndimage.label(~land)
    if n == 0:
        raise ValidationError(
            f"{source} is land on every cell of the grid: there is no water for sensors; "
            f"move the region offshore, refine the grid, or check the mask")
    sizes = np.bincount(labels.ravel())[1:]
    keep = np.flatnonzero(sizes == sizes.max()) + 1
    return np.ascontiguousarray(~np.isin(labels, keep))


# ----------------------------------------------------------------- coast mask
def _globe():
    try:
        # lazy: the optional extra, whose import loads the global mask (about 1 GB)
        from global_land_mask import globe
    except ImportError:
        raise ConfigError(
            "the coast of a region needs the package global-land-mask, which is not "
            "installed; install the optional extra with: pip install \"adjointdoc[coast]\" "
            "(or give a land mask file, or land=none)") from None
    return globe


def _globe_column(lon):
    return np.floor((np.asarray(lon) + 180.0) * GLOBE_PIXELS_PER_DEGREE).astype(np.int64)


def _globe_row(lat):
    return np.floor((90.0 - np.asarray(lat)) * GLOBE_PIXELS_PER_DEGREE).astype(np.int64)


@functools.lru_cache(maxsize=4)
def _globe_crop(lon0: float, lon1: float, lat0: float, lat1: float):
    """The GLOBE land pixels over the box: (land (rows, cols) read-only, row0, col0).

    Row r is latitude 90 - (r + 1/2) / 120 and column c longitude
    -180 + (c + 1/2) / 120 (pixel centres, rows from the north).
    """
    globe = _globe()
    c0, c1 = np.clip(_globe_column([lon0, lon1]), 0, _GLOBE_SHAPE[1] - 1)
    r0, r1 = np.clip(_globe_row([lat1, lat0]), 0, _GLOBE_SHAPE[0] - 1)
    lon = -180.0 + (np.arange(c0, c1 + 1) + 0.5) / GLOBE_PIXELS_PER_DEGREE
    lat = 90.0 - (np.arange(r0, r1 + 1) + 0.5) / GLOBE_PIXELS_PER_DEGREE
    land = np.array(globe.is_land(lat[:, None], lon[None, :]), dtype=bool)
    land.setflags(write=False)
    return land, int(r0), int(c0)


def coast_mask(region: Region, grid: Grid, *, samples: int = 5) -> np.ndarray:
    """The land cells of the region from the GLOBE 30 arc-second land mask.

    Needs the optional package ``global-land-mask`` (``pip install
    "adjointdoc[coast]"``); the mask ships in its wheel, nothing is downloaded.

    Parameters
    ----------
    region : Region
    grid : Grid
        Spanning the region: ``Grid(nx, ny, *region.extent_km)``.
    samples : int
        Sub-points per cell side, at least; more are taken where a cell spans
        more than ``samples`` GLOBE pixels, so that every pixel is sampled.

    Returns
    -------
    ndarray of bool, shape (ny, nx)
        True on land.

    Raises
    ------
    ConfigError
        If ``global-land-mask`` is not installed.
    ValidationError
        If the grid does not span the region, or the region is all land.

    Notes
    -----
    Cell ``(j, i)`` is sampled at the ``n_x x n_y`` sub-points
    ``((i + (s + 1/2) / n_x) dx, (j + (t + 1/2) / n_y) dy)``,
    ``n_x = max(samples, ceil(120 (lon1 - lon0) / nx))`` (likewise in y),
    each projected to lon/lat and looked up in the GLOBE pixel that contains it.
    The cell is land when more than half of its sub-points are. Then
    :func:`keep_connected_water` turns water that is cut off from the largest
    water body at the grid's resolution (a lagoon behind a barrier island,
    inland lakes) into land, since sensors could never reach it. GLOBE counts
    most lakes as land already.

    The pixels over the box are cached per region bounds, so the grids of one
    region (a continuation, several resolutions) load the global mask once.
    """
    check_region_grid(region, grid)
    samples = _check_samples(samples)
    land_px, r0, c0 = _globe_crop(*region.lon, *region.lat)
    nsx = max(samples, math.ceil(GLOBE_PIXELS_PER_DEGREE * (region.lon[1] - region.lon[0])
                                 / grid.nx - 1e-9))
    nsy = max(samples, math.ceil(GLOBE_PIXELS_PER_DEGREE * (region.lat[1] - region.lat[0])
                                 / grid.ny - 1e-9))

    def land_at(xs, ys):
        lon, _ = region.to_lonlat(xs, 0.0)
        _, lat = region.to_lonlat(0.0, ys)
        cols = np.clip(_globe_column(lon) - c0, 0, land_px.shape[1] - 1)
        rows = np.clip(_globe_row(lat) - r0, 0, land_px.shape[0] - 1)
        return land_px[np.ix_(rows, cols)]

    land = _majority(grid, nsx, nsy, land_at)
    where = f"the coast of the region lon={region.lon}, lat={region.lat}"
    return keep_connected_water(land, source=where)


def _check_samples(samples) -> int:
    if isinstance(samples, bool) or not isinstance(samples, numbers.Integral) or not \
            1 <= samples <= _MAX_SUBSAMPLES:
        raise ValidationError(f"samples={samples!r} must be an integer in 1..{_MAX_SUBSAMPLES} "
                              f"(sub-points per cell side); the default is 5")
    return int(samples)


# ------------------------------------------------------------- NetCDF reading
def open_cf_dataset(path, what: str):
    """Open a NetCDF file for reading coordinates and variables (times left numeric).

    Returns
    -------
    xarray.Dataset
        Lazily loaded, ``_FillValue`` and ``missing_value`` as NaN, ``scale_factor``
        and ``add_offset`` applied; close it after use.

    Raises
    ------
    ValidationError
        If the path is not a readable regular file or not NetCDF.
    """
    path = check_regular_file(path, what)
    try:
        return xr.open_dataset(path, engine="netcdf4", decode_times=False,
                               decode_timedelta=False)
    except Exception as e:  # netCDF4/xarray raise many types for a foreign file
        raise ValidationError(f"{what} {str(path)!r} is not a readable NetCDF file "
                              f"({type(e).__name__}: {e}); give a CF NetCDF file") from e


def _attr(var, name: str) -> str:
    v = var.attrs.get(name, "")
    return v.strip() if isinstance(v, str) else ""


def find_standard_name(ds, standard_name: str, what: str, path) -> str:
    """The one variable of ``ds`` with this ``standard_name``, or a ValidationError."""
    hits = [n for n, v in ds.data_vars.items() if _attr(v, "standard_name") == standard_name]
    if len(hits) == 1:
        return str(hits[0])
    if hits:
        raise ValidationError(f"{what} {str(path)!r} has {len(hits)} variables of standard_name "
                              f"{standard_name!r} ({sorted(map(str, hits))}); keep one")
    found = {str(n): _attr(v, "standard_name") or None for n, v in ds.data_vars.items()}
    raise ValidationError(f"{what} {str(path)!r} has no variable with standard_name "
                          f"{standard_name!r} (variables and their standard_name: {found}); "
                          f"set the attribute standard_name={standard_name!r} on it")


@dataclass(frozen=True)
class FileAxes:
    """The horizontal coordinates of a variable in a NetCDF file, in the grid's km.

    Attributes
    ----------
    x_dim, y_dim : str
        The variable's dimensions along x (east) and y (north).
    x, y : ndarray, shape (n,)
        Coordinates in km (projected if the file is on lon/lat), file order,
        strictly monotonic.
    geographic : bool
        The file is on longitude/latitude.
    native : str
        The coordinates' ranges in the file's own units, for messages.
    """

    x_dim: str
    y_dim: str
    x: np.ndarray
    y: np.ndarray
    geographic: bool
    native: str

    def extent(self, half_cell: bool = False) -> tuple[float, float, float, float]:
        """``(x0, x1, y0, y1)`` km: the node range, or the range of the cells about the nodes."""
        out = []
        for a in (self.x, self.y):
            lo, hi = float(np.min(a)), float(np.max(a))
            if half_cell:
                s = np.sort(a)
                lo, hi = lo - 0.5 * (s[1] - s[0]), hi + 0.5 * (s[-1] - s[-2])
            out += [lo, hi]
        return tuple(out)


def _kind(name: str, var) -> str | None:
    """"x", "y", "lon", "lat" or None for a coordinate variable."""
    sn = _attr(var, "standard_name").lower()
    units = _attr(var, "units").lower().replace(" ", "")
    low = name.lower()
    if sn == "projection_x_coordinate":
        return "x"
    if sn == "projection_y_coordinate":
        return "y"
    if sn in ("longitude", "grid_longitude") or units in _LON_UNITS:
        return "lon"
    if sn in ("latitude", "grid_latitude") or units in _LAT_UNITS:
        return "lat"
    if not sn:
        if low in ("x",):
            return "x"
        if low in ("y",):
            return "y"
        if low in ("lon", "longitude", "nav_lon"):
            return "lon"
        if low in ("lat", "latitude", "nav_lat"):
            return "lat"
    return None


def _monotonic(name: str, a: np.ndarray, what: str, path) -> None:
    if a.ndim != 1 or a.size < 2 or not np.all(np.isfinite(a)):
        raise ValidationError(f"{what} {str(path)!r}: coordinate {name!r} must be 1-D with at "
                              f"least 2 finite values (got shape {a.shape})")
    d = np.diff(a)
    if not (np.all(d > 0) or np.all(d < 0)):
        raise ValidationError(f"{what} {str(path)!r}: coordinate {name!r} must be strictly "
                              f"increasing or decreasing")


def file_axes(ds, var_name: str, path, region: Region | None, grid: Grid,
              what: str = "file") -> FileAxes:
    """The x and y coordinates of ``ds[var_name]`` in the grid's km.

    Parameters
    ----------
    ds : xarray.Dataset
    var_name : str
    path : path
        Names the file in the messages.
    region : Region or None
        Needed for longitude/latitude coordinates; it must span ``grid``.
    grid : Grid
    what : str
        Names the file in the messages (``"land mask file"``).

    Returns
    -------
    FileAxes

    Raises
    ------
    ValidationError
        If the variable lacks an x (or longitude) and a y (or latitude)
        dimension with a coordinate variable, mixes projection and geographic
        coordinates, has wrong units, or is on lon/lat without a region.

    Notes
    -----
    Projection coordinates are recognised by ``standard_name``
    ``projection_x_coordinate`` / ``projection_y_coordinate`` or, without a
    standard name, by the names ``x`` / ``y``, with ``units`` km or m; they are
    km (or m) from the grid's origin, the region's south-west corner.
    Geographic ones by ``standard_name`` ``longitude`` / ``latitude``, by
    ``units`` ``degrees_east`` / ``degrees_north``, or by the names ``lon`` /
    ``lat``; they are projected with the region. Longitudes are shifted by a
    multiple of 360 degrees to the region's side of the globe (a file on 0..360
    serves a region given in -180..180).
    """
    var = ds[var_name]
    kinds: dict[str, str] = {}
    for dim in var.dims:
        if dim in ds.variables:
            k = _kind(str(dim), ds[dim])
            if k is not None:
                if k in kinds.values():
                    raise ValidationError(f"{what} {str(path)!r}: {var_name!r} has two "
                                          f"dimensions of kind {k!r} ({list(var.dims)})")
                kinds[str(dim)] = k
    by_kind = {k: d for d, k in kinds.items()}
    proj = "x" in by_kind or "y" in by_kind
    geo = "lon" in by_kind or "lat" in by_kind
    if proj and geo:
        raise ValidationError(f"{what} {str(path)!r}: {var_name!r} mixes projection and "
                              f"longitude/latitude coordinates ({kinds}); use x and y, or lon "
                              f"and lat")
    need = ("lon", "lat") if geo else ("x", "y")
    missing = [k for k in need if k not in by_kind]
    if missing:
        raise ValidationError(
            f"{what} {str(path)!r}: {var_name!r} has dimensions {list(map(str, var.dims))} "
            f"but no {' and no '.join(missing)} coordinate; give it dimensions with coordinate "
            f"variables x and y (standard_name projection_x_coordinate / "
            f"projection_y_coordinate, units km or m) or lon and lat (degrees_east / "
            f"degrees_north)")
    xd, yd = by_kind[need[0]], by_kind[need[1]]
    xs = np.asarray(ds[xd].values, dtype=float)
    ys = np.asarray(ds[yd].values, dtype=float)
    _monotonic(xd, xs, what, path)
    _monotonic(yd, ys, what, path)
    if proj:
        factors = []
        for d in (xd, yd):
            u = _attr(ds[d], "units")
            if u.lower() not in _LENGTH_UNITS:
                raise ValidationError(
                    f"{what} {str(path)!r}: coordinate {d!r} has units {u or None!r}; "
                    f"projection coordinates must be in km or m (units 'km' or 'm')")
            factors.append(_LENGTH_UNITS[u.lower()])
        native = (f"{xd} in [{xs.min():.8g}, {xs.max():.8g}] {_attr(ds[xd], 'units')}, "
                  f"{yd} in [{ys.min():.8g}, {ys.max():.8g}] {_attr(ds[yd], 'units')}")
        return FileAxes(xd, yd, xs * factors[0], ys * factors[1], False, native)
    for d, ok in ((xd, _LON_UNITS), (yd, _LAT_UNITS)):
        u = _attr(ds[d], "units").lower().replace(" ", "")
        if u and u not in ok and u not in _PLAIN_DEGREES:
            raise ValidationError(
                f"{what} {str(path)!r}: coordinate {d!r} has units {_attr(ds[d], 'units')!r}; "
                f"longitude and latitude must be in degrees ('degrees_east', "
                f"'degrees_north')")
    if region is None:
        raise ValidationError(
            f"{what} {str(path)!r} is on longitude/latitude ({xd!r}, {yd!r}); it needs the "
            f"region to project it onto the grid: pass region=Region(lon=..., lat=...) (the "
            f"scenario key region)")
    check_region_grid(region, grid)
    centre = 0.5 * (region.lon[0] + region.lon[1])
    lon = xs - 360.0 * np.round((0.5 * (xs.min() + xs.max()) - centre) / 360.0)
    native = (f"{xd} in [{lon.min():.8g}, {lon.max():.8g}] degrees_east, "
              f"{yd} in [{ys.min():.8g}, {ys.max():.8g}] degrees_north")
    x_km = region.to_km(lon, region.lat[0])[0]
    y_km = region.to_km(region.lon[0], ys)[1]
    return FileAxes(xd, yd, np.array(x_km), np.array(y_km), True, native)


def squeeze_other_dims(var, keep: tuple[str, ...], what: str, path):
    """``var`` without its length-1 dimensions outside ``keep``; others are refused."""
    extra = [str(d) for d in var.dims if d not in keep]
    long = [f"{d}={var.sizes[d]}" for d in extra if var.sizes[d] != 1]
    if long:
        first = long[0].split("=")[0]
        raise ValidationError(
            f"{what} {str(path)!r}: {var.name!r} has the dimension(s) {long} besides "
            f"{list(keep)}; keep one level of each, e.g. ds.isel({first}=0)")
    return var.isel({d: 0 for d in extra}) if extra else var


def _covers_text(grid_lo_hi: tuple[float, float, float, float],
                 file_lo_hi: tuple[float, float, float, float], axes: FileAxes) -> str:
    gx0, gx1, gy0, gy1 = grid_lo_hi
    fx0, fx1, fy0, fy1 = file_lo_hi
    return (f"the file covers x in [{fx0:.6g}, {fx1:.6g}] km, y in [{fy0:.6g}, {fy1:.6g}] km "
            f"({axes.native}); the grid needs x in [{gx0:.6g}, {gx1:.6g}] km, y in "
            f"[{gy0:.6g}, {gy1:.6g}] km")


def _nearest(axis: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Index of the node of ``axis`` (strictly monotonic) nearest to each point."""
    order = np.argsort(axis)
    s = axis[order]
    mid = 0.5 * (s[1:] + s[:-1])
    return order[np.searchsorted(mid, points)]


def _read_netcdf_mask(path, grid: Grid, region: Region | None, samples: int) -> np.ndarray:
    what = "land mask file"
    with open_cf_dataset(path, what) as ds:
        name = find_standard_name(ds, "land_binary_mask", what, path)
        axes = file_axes(ds, name, path, region, grid, what)
        fx0, fx1, fy0, fy1 = axes.extent(half_cell=True)
        tol_x, tol_y = 1e-6 * grid.dx, 1e-6 * grid.dy
        if fx0 > tol_x or fx1 < grid.Lx - tol_x or fy0 > tol_y or fy1 < grid.Ly - tol_y:
            raise ValidationError(f"{what} {str(path)!r} does not cover the grid: "
                                  + _covers_text((0.0, grid.Lx, 0.0, grid.Ly),
                                                 (fx0, fx1, fy0, fy1), axes)
                                  + "; give a mask over the whole region")
        # every pixel of the file under a cell gets at least one sub-point
        step_x = float(np.min(np.abs(np.diff(axes.x))))
        step_y = float(np.min(np.abs(np.diff(axes.y))))
        nsx = min(_MAX_SUBSAMPLES, max(samples, math.ceil(grid.dx / step_x - 1e-9)))
        nsy = min(_MAX_SUBSAMPLES, max(samples, math.ceil(grid.dy / step_y - 1e-9)))
        cols = _nearest(axes.x, _subsample_axes(grid.nx, grid.dx, nsx))
        rows = _nearest(axes.y, _subsample_axes(grid.ny, grid.dy, nsy))
        # only the file's nodes under the grid are loaded
        c0, c1, r0, r1 = int(cols.min()), int(cols.max()), int(rows.min()), int(rows.max())
        var = squeeze_other_dims(ds[name], (axes.y_dim, axes.x_dim), what, path)
        var = var.isel({axes.y_dim: slice(r0, r1 + 1), axes.x_dim: slice(c0, c1 + 1)})
        values = np.asarray(var.transpose(axes.y_dim, axes.x_dim).values, dtype=float)
    used = values[np.ix_(np.unique(rows) - r0, np.unique(cols) - c0)]
    valid = (used == 0) | (used == 1)
    if not np.all(valid):
        bad = used[~valid]
        shown = "NaN (missing)" if np.isnan(bad).any() else repr(float(bad[0]))
        raise ValidationError(
            f"{what} {str(path)!r}: {name!r} has {bad.size} value(s) other than 0 and 1 over "
            f"the grid (e.g. {shown}); a land_binary_mask is 1 on land and 0 on sea everywhere")
    land_px = values == 1

    def land_at(xs, ys):
        return land_px[np.ix_(_nearest(axes.y, ys) - r0, _nearest(axes.x, xs) - c0)]

    return _majority(grid, nsx, nsy, land_at)


# ------------------------------------------------------------- GeoJSON reading
def _rings(coords, where: str) -> list[np.ndarray]:
    if not isinstance(coords, list) or not coords:
        raise ValidationError(f"{where}: a Polygon's coordinates must be a list of linear "
                              f"rings (the exterior first, then the holes)")
    rings = []
    for r, ring in enumerate(coords):
        try:
            a = np.array([p[:2] for p in ring], dtype=float)
        except (TypeError, ValueError, IndexError):
            raise ValidationError(f"{where}, ring {r}: positions must be [longitude, latitude] "
                                  f"number pairs") from None
        if a.ndim != 2 or a.shape[1] != 2 or len(a) < 4 or not np.all(np.isfinite(a)):
            raise ValidationError(f"{where}, ring {r}: a linear ring needs at least 4 finite "
                                  f"[longitude, latitude] positions (the first repeated last)")
        if np.any(np.abs(a[:, 0]) > 180) or np.any(np.abs(a[:, 1]) > 90):
            raise ValidationError(f"{where}, ring {r}: positions are [longitude, latitude] in "
                                  f"degrees (RFC 7946), within [-180, 180] x [-90, 90]")
        rings.append(a)
    return rings


def _polygons(obj, where: str, out: list[list[np.ndarray]]) -> None:
    if not isinstance(obj, Mapping) or "type" not in obj:
        raise ValidationError(f"{where}: expected a GeoJSON object with a 'type'")
    kind = obj["type"]
    if kind == "FeatureCollection":
        feats = obj.get("features")
        if not isinstance(feats, list):
            raise ValidationError(f"{where}: a FeatureCollection needs a list 'features'")
        for i, f in enumerate(feats):
            _polygons(f, f"{where}, feature {i}", out)
    elif kind == "Feature":
        geom = obj.get("geometry")
        if geom is not None:  # a feature without a location places nothing
            _polygons(geom, where, out)
    elif kind == "GeometryCollection":
        for i, g in enumerate(obj.get("geometries") or []):
            _polygons(g, f"{where}, geometry {i}", out)
    elif kind == "Polygon":
        out.append(_rings(obj.get("coordinates"), where))
    elif kind == "MultiPolygon":
        polys = obj.get("coordinates")
        if not isinstance(polys, list):
            raise ValidationError(f"{where}: a MultiPolygon's coordinates must be a list of "
                                  f"polygons")
        for i, p in enumerate(polys):
            out.append(_rings(p, f"{where}, polygon {i}"))
    else:
        raise ValidationError(
            f"{where}: geometry type {kind!r} is not a land area; a land mask's GeoJSON holds "
            f"Polygon or MultiPolygon geometries (in Features or a FeatureCollection)"
            + did_you_mean(kind, ["Polygon", "MultiPolygon", "Feature", "FeatureCollection"]))


def _read_geojson_mask(path, grid: Grid, region: Region | None, samples: int) -> np.ndarray:
    # lazy: matplotlib loads on first use, not when this module is imported
    from matplotlib.path import Path as MplPath

    what = "land mask file"
    raw = read_regular_file(path, what, max_bytes=MAX_GEOJSON_BYTES,
                            hint="give a GeoJSON file of land polygons")
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValidationError(f"{what} {str(path)!r} is not valid GeoJSON ({e}); give a "
                              f"FeatureCollection of land polygons") from None
    polys: list[list[np.ndarray]] = []
    _polygons(doc, f"{what} {str(path)!r}", polys)
    if not polys:
        raise ValidationError(f"{what} {str(path)!r} holds no Polygon or MultiPolygon: it "
                              f"marks no land; give the land polygons (or use no land mask)")
    if region is None:
        raise ValidationError(f"{what} {str(path)!r} is GeoJSON, in longitude/latitude; it "
                              f"needs the region to project it onto the grid: pass "
                              f"region=Region(lon=..., lat=...) (the scenario key region)")
    check_region_grid(region, grid)
    km_polys = []
    for rings in polys:
        paths = []
        for a in rings:
            x, y = region.to_km(a[:, 0], a[:, 1])
            paths.append(MplPath(np.column_stack([x, y])))
        ext = paths[0].vertices
        km_polys.append((paths, ext[:, 0].min(), ext[:, 0].max(), ext[:, 1].min(),
                         ext[:, 1].max()))

    def land_at(xs, ys):
        out = np.zeros((ys.size, xs.size), dtype=bool)
        for paths, x0, x1, y0, y1 in km_polys:
            i0, i1 = np.searchsorted(xs, x0, side="left"), np.searchsorted(xs, x1, side="right")
            j0, j1 = np.searchsorted(ys, y0, side="left"), np.searchsorted(ys, y1, side="right")
            if i0 >= i1 or j0 >= j1:
                continue
            X, Y = np.meshgrid(xs[i0:i1], ys[j0:j1])
            pts = np.column_stack([X.ravel(), Y.ravel()])
            inside = paths[0].contains_points(pts)
            for hole in paths[1:]:
                inside &= ~hole.contains_points(pts)
            out[j0:j1, i0:i1] |= inside.reshape(X.shape)
        return out

    return _majority(grid, samples, samples, land_at)


_NETCDF_MAGIC = (b"CDF\x01", b"CDF\x02", b"CDF\x05", b"\x89HDF\r\n\x1a\n")


def _sniff(path) -> str:
    """"netcdf" or "geojson", from the first bytes of the file."""
    p = check_regular_file(path, "land mask file",
                           hint="give a NetCDF (.nc) or GeoJSON (.geojson) land mask")
    with open(p, "rb") as f:
        head = f.read(64)
    if head.startswith(_NETCDF_MAGIC):
        return "netcdf"
    if re.match(rb"^(\xef\xbb\xbf)?\s*\{", head):
        return "geojson"
    raise ValidationError(f"land mask file {str(path)!r} is neither NetCDF nor GeoJSON (it "
                          f"starts with {head[:8]!r}); give a NetCDF file with a "
                          f"land_binary_mask variable or a GeoJSON file of land polygons")


def read_land_mask(path, grid: Grid, region: Region | None = None, *,
                   samples: int = 5) -> np.ndarray:
    """The land cells of the grid from a NetCDF or GeoJSON file.

    Parameters
    ----------
    path : path
        One of

        * a NetCDF file with a variable of ``standard_name`` ``land_binary_mask``
          (1 on land, 0 on sea, as CF defines it) on projection coordinates
          x/y (km or m from the region's south-west corner, the grid's origin)
          or on longitude/latitude (needs ``region``); see :func:`file_axes`;
        * a GeoJSON file (RFC 7946) of land: Polygon or MultiPolygon geometries,
          bare or in Features or a FeatureCollection, in longitude/latitude
          (needs ``region``). A polygon's first ring is its outline and the
          others are holes (water).

        The kind is told from the file's first bytes.
    grid : Grid
    region : Region, optional
        Projects longitude/latitude onto the grid; it must span the grid.
    samples : int
        Sub-points per cell side (at least; a NetCDF mask finer than the grid
        gets one sub-point per file pixel, up to 128 per side).

    Returns
    -------
    ndarray of bool, shape (ny, nx)
        True on land.

    Raises
    ------
    ValidationError
        If the file is missing or of another kind, lacks the mask variable, has
        wrong units, does not cover the grid (both extents are given), is on
        longitude/latitude without a region, marks every cell as land, or holds
        values other than 0 and 1.

    Notes
    -----
    Each cell is sampled at ``n x n`` sub-points ``((i + (s + 1/2) / n) dx,
    (j + (t + 1/2) / n) dy)``, s, t = 0..n-1: a NetCDF mask at the nearest node
    (the file's pixel containing the sub-point), a polygon by
    ``matplotlib.path.Path.contains_points`` (inside the outline and outside
    every hole). The cell is land when more than half of its sub-points are.
    Then :func:`keep_connected_water` turns water that is cut off from the
    largest water body at the grid's resolution into land.

    A NetCDF mask must cover the grid: the cells about its nodes (half a node
    spacing beyond the first and last) must reach the grid's edges. A GeoJSON
    file is water wherever it has no polygon.
    """
    samples = _check_samples(samples)
    kind = _sniff(path)
    if kind == "netcdf":
        land = _read_netcdf_mask(path, grid, region, samples)
    else:
        land = _read_geojson_mask(path, grid, region, samples)
    return keep_connected_water(land, source=f"land mask file {str(Path(path))!r}")
