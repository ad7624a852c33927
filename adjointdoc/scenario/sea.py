"""The scenario keys of the sea: ``region``, ``land`` and ``currents``.

``region`` places the rectangle on the globe (its longitude and latitude bounds,
projected to km, fix ``Lx`` and ``Ly``); ``land`` names the land mask (the
coast of the region, a file, or none); ``currents`` names a CF NetCDF file of
sea-water velocity. Here the form of each value is checked when a scenario is
built, and the arrays are made on demand for any grid (every continuation grid
gets its own mask and current from the same source).
"""

from __future__ import annotations

import functools
import os
from typing import TYPE_CHECKING, Any

import numpy as np

from adjointdoc.errors import ConfigError

if TYPE_CHECKING:
    from adjointdoc.geography import Region
    from adjointdoc.grid import Grid
    from adjointdoc.scenario.model import Scenario

__all__ = ["SEA_KEYS", "sea_allowed", "LAND_NAMES", "LAND_FILE_SUFFIXES", "CURRENTS_NAMES",
           "normalise_region", "region_dict", "check_sea_keys", "is_sea_file", "land_mask",
           "currents_field"]

#: the named values of ``land``: "auto" is the region's coast if a region is given
LAND_NAMES = ("auto", "coast", "none")
#: a ``land`` value ending in one of these names a mask file
LAND_FILE_SUFFIXES = (".nc", ".geojson", ".json")
#: the named value of ``currents``; any other value names a NetCDF file
CURRENTS_NAMES = ("none",)


#: the scenario keys of this module
SEA_KEYS = ("region", "land", "currents")


def sea_allowed(key: str) -> str:
    """The allowed values of a sea key, in words (for ``adjointdoc run --list-keys``)."""
    if key == "region":
        return ("empty, or {lon = [west, east], lat = [south, north]} in degrees "
                "(region=lon0,lon1,lat0,lat1); it sets Lx and Ly")
    if key == "land":
        return (", ".join(LAND_NAMES) + ", or the path of a NetCDF or GeoJSON mask ("
                + ", ".join(f"*{x}" for x in LAND_FILE_SUFFIXES) + ")")
    return ", ".join(CURRENTS_NAMES) + ", or the path of a CF NetCDF file (*.nc) of " \
        "sea-water velocity"


def normalise_region(value: Any) -> tuple[float, ...]:
    """The ``region`` key as ``(lon0, lon1, lat0, lat1)`` degrees, or ``()`` for none.

    Accepts a table ``{lon = [lon0, lon1], lat = [lat0, lat1]}``, four numbers in
    that order, the same four as a comma-separated string (the command line's
    ``region=-74.5,-73.45,39.3,40.04``), or an empty value.
    """
    example = "region = {lon = [-74.5, -73.45], lat = [39.3, 40.04]}"
    if value is None or (isinstance(value, str | tuple | list | dict) and len(value) == 0):
        return ()
    if isinstance(value, dict):
        if set(value) != {"lon", "lat"}:
            raise ConfigError(f"region has keys {sorted(map(str, value))}; it needs exactly "
                              f"'lon' and 'lat', e.g. {example}")
        parts = [value["lon"], value["lat"]]
        if not all(isinstance(p, list | tuple) and len(p) == 2 for p in parts):
            raise ConfigError(f"region lon and lat must each be two numbers (west, east) and "
                              f"(south, north), e.g. {example}")
        flat = [*parts[0], *parts[1]]
    elif isinstance(value, str):
        flat = [s.strip() for s in value.split(",")]
        try:
            flat = [float(s) for s in flat]
        except ValueError:
            raise ConfigError(f"region={value[:40]!r} must be four numbers lon0,lon1,lat0,"
                              f"lat1 in degrees, e.g. region=-74.5,-73.45,39.3,40.04") from None
    elif isinstance(value, list | tuple):
        flat = list(value)
    else:
        raise ConfigError(f"region has type {type(value).__name__}; give a table, e.g. "
                          f"{example}")
    if len(flat) != 4 or not all(isinstance(v, int | float | np.integer | np.floating)
                                 and not isinstance(v, bool) for v in flat):
        raise ConfigError(f"region must be four numbers (lon0, lon1, lat0, lat1) in degrees, "
                          f"e.g. {example}")
    return tuple(float(v) for v in flat)


def region_dict(region: tuple[float, ...]) -> dict[str, list[float]]:
    """The ``region`` key as the table a scenario file holds (empty for none)."""
    if not region:
        return {}
    return {"lon": [region[0], region[1]], "lat": [region[2], region[3]]}


def is_sea_file(key: str, value: Any) -> bool:
    """Whether a ``land`` or ``currents`` value names a file (rather than a named value)."""
    if not isinstance(value, str):
        return False
    if key == "land":
        return value.lower().endswith(LAND_FILE_SUFFIXES)
    return value not in CURRENTS_NAMES and value.lower().endswith(".nc")


def check_sea_keys(sc: Scenario) -> None:
    """The form of ``land`` and ``currents`` (files are read when a grid asks for them)."""
    for key, names, suffixes in (("land", LAND_NAMES, LAND_FILE_SUFFIXES),
                                 ("currents", CURRENTS_NAMES, (".nc",))):
        v = getattr(sc, key)
        if v in names:
            continue
        if "\x00" in v or not is_sea_file(key, v) or os.path.basename(v) in suffixes:
            shown = v if len(v) <= 40 else v[:40] + f"... ({len(v)} characters)"
            raise ConfigError(
                f"{key}={shown!r} is neither one of {list(names)} nor the path of a file "
                f"ending in {' or '.join(suffixes)}; use e.g. {key}={names[0]} or "
                f"{key}=my_{key}{suffixes[0]}")
    if sc.land == "coast" and not sc.region:
        raise ConfigError("land=coast needs a region to find the coast in; give region = "
                          "{lon = [...], lat = [...]} or use land=none (or a mask file)")


def _land_source(sc: Scenario) -> str | None:
    """Where the land mask comes from: "coast", a file path, or None (open sea)."""
    if sc.land == "none" or (sc.land == "auto" and not sc.region):
        return None
    return "coast" if sc.land == "auto" else sc.land


def land_mask(sc: Scenario, grid: Grid) -> np.ndarray | None:
    """The scenario's land mask on ``grid`` (bool (ny, nx), read-only), or None."""
    source = _land_source(sc)
    return None if source is None else _land(source, sc.region, grid)


def _geo_region(region: tuple[float, ...]) -> Region | None:
    # lazy: the geography module is only needed by scenarios with land or currents
    from adjointdoc.geography import Region

    return None if not region else Region(lon=region[:2], lat=region[2:])


@functools.lru_cache(maxsize=16)
def _land(source: str, region: tuple[float, ...], grid: Grid) -> np.ndarray:
    from adjointdoc import geography

    reg = _geo_region(region)
    if source == "coast":
        mask = geography.coast_mask(reg, grid)
    else:
        mask = geography.read_land_mask(source, grid, region=reg)
    mask = grid.check_land(mask, name=f"the land mask of land={source!r}")
    mask.setflags(write=False)
    return mask


def currents_field(sc: Scenario, grid: Grid) -> np.ndarray | None:
    """The scenario's current on ``grid``, (K, 2, ny, nx) km/h per control interval, or None.

    The current is zero on land cells.
    """
    if sc.currents in CURRENTS_NAMES:
        return None
    return _currents(sc.currents, sc.region, grid, sc.interval_hours, sc.n_intervals,
                     _land_source(sc))


@functools.lru_cache(maxsize=16)
def _currents(path: str, region: tuple[float, ...], grid: Grid, interval_hours: float,
              n_intervals: int, land_source: str | None) -> np.ndarray:
    from adjointdoc.currents import read_currents

    land = None if land_source is None else _land(land_source, region, grid)
    w = read_currents(path, grid, interval_hours, n_intervals, region=_geo_region(region),
                      land=land)
    w = np.array(w, dtype=np.float64, order="C")
    if land is not None:
        w[:, :, land] = 0.0
    w.setflags(write=False)
    return w
