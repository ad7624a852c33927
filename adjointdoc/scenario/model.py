"""The :class:`Scenario`: every number of the Section VI example and the values
the paper leaves open, validated on construction.

Beside its fields: the admissible values of each key (:data:`BOUNDS`, the
bounds that tie keys together, and the type coercion, each refusal naming the
key, the allowed range and the fix), and the keys of the sea: ``region`` places
the rectangle on the globe (its longitude and latitude bounds, projected to km,
fix ``Lx`` and ``Ly``); ``land`` names the land mask (the coast of the region, a
file, or none); ``currents`` names a CF NetCDF file of sea-water velocity. The
form of each value is checked when a scenario is built, and the arrays are
made on demand for any grid (every continuation grid gets its own mask and
current from the same source).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from adjointdoc.atomic import atomic_write_text
from adjointdoc.choices import COVERAGE_MODELS, DETECTION_FORMS, check_choice
from adjointdoc.currents import read_currents
from adjointdoc.discretization import MAX_SUBSTEPS, Discretization
from adjointdoc.errors import ConfigError, ValidationError, did_you_mean
from adjointdoc.geography import Region
from adjointdoc.grid import Grid
from adjointdoc.scenario.files import read_toml

if TYPE_CHECKING:
    from adjointdoc.geography import Region

__all__ = ["Scenario", "FILE_KEYS", "resolve_file_keys", "BOUNDS", "INT64_MAX",
           "PLAUSIBLE", "INITIAL_DENSITIES", "INITIAL_FILE_SUFFIX", "initial_is_file",
           "initial_allowed", "SEA_KEYS", "sea_allowed", "LAND_NAMES",
           "LAND_FILE_SUFFIXES", "CURRENTS_NAMES", "normalise_region", "region_dict",
           "check_sea_keys", "is_sea_file", "land_mask", "currents_field"]


#: largest integer that NumPy's int64 and a NetCDF attribute hold
INT64_MAX = 2**63 - 1
#: sanity bound of lengths (km), speeds (km/h), drift rates and the effort weight: far
#: beyond any sensing problem, and small enough that every derived area, cell size and
#: step count stays a finite double
LARGE = 1e6
#: largest gamma: the Poisson detection form divides by (gamma - 1)!, which is finite
#: in double precision only up to 170!
GAMMA_MAX = 171
#: bound of (gamma - 1) ln(N M): (N c)^(gamma - 1) with coverage c <= M stays finite
_POISSON_LOG_MAX = 700.0
#: bound of kappa (1 - cos(pi / n_headings)): a von Mises peak midway between two heading
#: nodes keeps a value above e^-600 at them, so the tabulated heading PDF has mass
_KAPPA_EXPONENT_MAX = 600.0

#: The range of every numeric key on its own: ``(low, low included, high, unit)``.
#: Bounds that tie two keys together (``gamma <= n_agents``, ``window_hours <=
#: horizon_hours``, ...) are checked after these.
BOUNDS: dict[str, tuple[float, bool, float, str]] = {
    "n_agents": (1, True, INT64_MAX, ""),
    "sensor_range_km": (0.0, False, LARGE, " km"),
    "gamma": (1, True, GAMMA_MAX, ""),
    "Lx": (1e-6, True, LARGE, " km"),
    "Ly": (1e-6, True, LARGE, " km"),
    "horizon_hours": (0.0, False, math.inf, " h"),
    "interval_minutes": (0.0, False, math.inf, " min"),
    "sensor_step_seconds": (0.0, False, math.inf, " s"),
    "n_components": (1, True, INT64_MAX, ""),
    "component_sigma_km": (1e-6, True, LARGE, " km"),
    "u_max_kmh": (0.0, False, LARGE, " km/h"),
    "nx": (2, True, INT64_MAX, ""),
    "ny": (2, True, INT64_MAX, ""),
    "speed_min_kmh": (0.0, False, LARGE, " km/h"),
    "speed_max_kmh": (0.0, False, LARGE, " km/h"),
    "window_hours": (0.0, False, math.inf, " h"),
    "window_stride_intervals": (0, True, INT64_MAX, ""),
    "heading_modes": (1, True, INT64_MAX, ""),
    "heading_kappa": (0.0, True, math.inf, ""),
    "heading_drift_rad_per_sqrt_hour": (0.0, True, LARGE, " rad/sqrt(h)"),
    "heading_turn_deg_per_hour": (-360.0, True, 360.0, " deg/h"),
    "n_headings": (2, True, INT64_MAX, ""),
    "n_speeds": (1, True, INT64_MAX, ""),
    "kernel_supersample": (1, True, INT64_MAX, ""),
    "seed": (0, True, INT64_MAX, ""),
    "control_effort": (0.0, True, LARGE, ""),
}

#: The plausible range of the keys with a unit, ``(low, high, unit, why low, why high)``:
#: checked after :data:`BOUNDS` and the bounds that tie keys together, it catches a value
#: typed in another unit (metres for km, m/h for km/h, hours for seconds), which the
#: solver would otherwise take at its word. ``u_max_kmh`` is bounded by its transport
#: substeps instead (see :data:`adjointdoc.discretization.MAX_SUBSTEPS`), the times by
#: the horizon they must divide and by the resource guard.
PLAUSIBLE: dict[str, tuple[float, float, str, str, str]] = {
    "Lx": (0.01, 2e4, " km", "a region less than 10 m across",
           "larger than half the Earth's circumference, more than a flat grid can hold"),
    "Ly": (0.01, 2e4, " km", "a region less than 10 m across",
           "larger than half the Earth's circumference, more than a flat grid can hold"),
    "sensor_range_km": (1e-3, 1e3, " km", "a range below 1 m",
                        "a range beyond 1000 km, which covers any region from anywhere"),
    "speed_min_kmh": (0.0, 2e3, " km/h", "", "faster than any vessel or aircraft"),
    "speed_max_kmh": (0.0, 2e3, " km/h", "", "faster than any vessel or aircraft"),
    "sensor_step_seconds": (0.01, math.inf, " s", "an agent step below 10 ms", ""),
}
#: the unit a value outside :data:`PLAUSIBLE` was likely typed in: ``(unit, factor)``
#: with ``value * factor`` the value in the key's unit
_LIKELY_UNIT = {
    "Lx": ("metres", 1e-3), "Ly": ("metres", 1e-3), "sensor_range_km": ("metres", 1e-3),
    "speed_min_kmh": ("m/h", 1e-3),
    "speed_max_kmh": ("m/h", 1e-3), "sensor_step_seconds": ("hours", 3600.0),
}
#: a mixture component wider than this many region sizes is flat on the region
_SIGMA_REGIONS = 10.0

#: the named values of the key ``initial``, the density every DOC solve starts from; any
#: other value is the path of a NetCDF file (:data:`INITIAL_FILE_SUFFIX`)
INITIAL_DENSITIES = ("random", "uniform", "static_optimum", "joint")
#: the suffix that makes a value of ``initial`` the path of a NetCDF file (any case)
INITIAL_FILE_SUFFIX = ".nc"

_HINTS = {
    "heading_kappa": " (0 = uniform headings)",
    "seed": " (NumPy seeds are non-negative integers)",
    "window_stride_intervals": " (0 tiles the horizon with windows)",
}


#: longest text of a value or key a message repeats whole; a longer one is cut
SHOW_CHARACTERS = 60


def _show(v: Any) -> str:
    """A value (or key) for a message: its ``repr``, abbreviated beyond 60 characters.

    An integer of hundreds of digits keeps its first digits and its length, any
    other long text its first 40 characters and its length, so that a key or value
    of a megabyte keeps the message one short line.
    """
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**24:
        text = str(v)
        return f"{text[:8]}...({len(text.lstrip('-'))} digits)"
    text = repr(v)
    return text if len(text) <= SHOW_CHARACTERS else f"{text[:40]}...({len(text)} characters)"


def _range_text(name: str, lo: float, lo_in: bool, hi: float, unit: str) -> str:
    top = "< inf" if math.isinf(hi) else f"<= {hi:g}{unit}"
    if hi == INT64_MAX:
        top = "<= 2**63 - 1"
    return f"{lo:g} {'<=' if lo_in else '<'} {name} {top}"


def _check_bounds(sc: Scenario) -> None:
    """Every numeric key inside its own range (:data:`BOUNDS`), finite."""
    for name, (lo, lo_in, hi, unit) in BOUNDS.items():
        v = getattr(sc, name)
        if lo < v <= hi or (v == lo and lo_in):
            continue
        allowed = f"(allowed: {_range_text(name, lo, lo_in, hi, unit)})"
        if v == math.inf and math.isinf(hi):
            raise ValidationError(f"{name}={v!r} must be finite {allowed}")
        if v != v or v < lo or (v == lo and not lo_in):  # v != v: NaN
            if lo == 0 and not lo_in:
                what = "positive and finite"
            else:
                what = f">= {lo:g}" + (" and finite" if isinstance(v, float) else "")
            raise ValidationError(f"{name}={_show(v)} must be {what} {allowed}"
                                  f"{_HINTS.get(name, '')}")
        if v > hi:
            if hi == INT64_MAX:
                why = "the largest integer NumPy's int64 and a NetCDF attribute hold"
            elif name == "gamma":
                why = ("the Poisson detection form divides by (gamma - 1)!, which overflows "
                       "double precision above 170!")
            else:
                why = "far beyond any sensing problem; larger values overflow derived sizes"
            raise ValidationError(f"{name}={_show(v)} is above the largest allowed value "
                                  f"{allowed}: {why}; use a smaller {name}")


def _check_combinations(sc: Scenario) -> None:
    """Bounds that tie keys together, each naming the keys involved and the fix."""

    def need(cond: bool, msg: str) -> None:
        if not cond:
            raise ValidationError(msg)

    need(
        sc.gamma <= sc.n_agents,
        f"gamma={sc.gamma} must lie in 1 <= gamma <= n_agents={sc.n_agents}; "
        f"a track needs gamma distinct sensors, so lower gamma or raise n_agents",
    )
    n_int = sc.horizon_hours / sc.interval_hours
    need(
        math.isfinite(n_int) and n_int <= 2**53,
        f"horizon_hours={sc.horizon_hours} with interval_minutes={sc.interval_minutes} gives "
        f"{n_int:.3g} control intervals, more than the 2**53 a double counts exactly; "
        f"raise interval_minutes or shorten horizon_hours",
    )
    need(
        round(n_int) >= 1,
        f"horizon_hours={sc.horizon_hours} is shorter than one control interval "
        f"(interval_minutes={sc.interval_minutes}); use horizon_hours >= "
        f"{sc.interval_hours:g} or a shorter interval",
    )
    need(
        abs(n_int - round(n_int)) < 1e-9 * max(1.0, n_int),
        f"horizon_hours={sc.horizon_hours} is not a whole number of intervals of "
        f"interval_minutes={sc.interval_minutes} min; choose horizon_hours as a multiple of "
        f"{sc.interval_hours:g} h or an interval_minutes that divides it",
    )
    need(
        sc.sensor_step_seconds <= 60.0 * sc.interval_minutes,
        f"sensor_step_seconds={sc.sensor_step_seconds} exceeds the control interval "
        f"({60 * sc.interval_minutes:g} s); use sensor_step_seconds <= "
        f"{60 * sc.interval_minutes:g}",
    )
    need(
        sc.window_hours <= sc.horizon_hours + 1e-12,
        f"window_hours={sc.window_hours} is longer than the horizon "
        f"horizon_hours={sc.horizon_hours}; use window_hours <= {sc.horizon_hours}",
    )
    m = sc.window_hours / sc.interval_hours
    need(
        abs(m - round(m)) < 1e-9 * max(1.0, m) and round(m) >= 1,
        f"window_hours={sc.window_hours} is not a whole number of control intervals "
        f"({sc.interval_hours:g} h, interval_minutes={sc.interval_minutes}); the detection "
        f"pieces follow the intervals, so use e.g. "
        f"window_hours={max(1, round(m)) * sc.interval_hours:g}",
    )
    K, M = sc.n_intervals, sc.window_intervals
    # with a stride past the last window start only the window at t = 0 is scored
    last = K - M if K > M else K
    if K > M:
        where = (f"beyond the last window start ({last} intervals = horizon_hours="
                 f"{sc.horizon_hours} ({K} intervals) minus window_hours={sc.window_hours} "
                 f"({M} intervals))")
    else:  # one window fills the horizon: any stride up to K scores just it
        where = (f"longer than the horizon ({K} intervals: horizon_hours={sc.horizon_hours}, "
                 f"which one window of window_hours={sc.window_hours} fills)")
    need(
        sc.window_stride_intervals <= last,
        f"window_stride_intervals={_show(sc.window_stride_intervals)} is {where}, so only "
        f"the window at t = 0 would be scored; use window_stride_intervals <= {last}, or 0 "
        f"to tile the horizon with windows",
    )
    # the coverage factor c of a density that follows a target reaches the M intervals of
    # a window, so N c <= N M; (N c)^(gamma - 1) must stay a finite double
    # N M = 1 (one agent, windows of one interval): N c <= 1, no power overflows
    log_nm = math.log(sc.n_agents * M)
    g_max = GAMMA_MAX if log_nm <= 0 else 1 + int(_POISSON_LOG_MAX / log_nm)
    need(
        sc.gamma <= g_max,
        f"gamma={sc.gamma} with n_agents={sc.n_agents} and windows of {M} intervals is beyond "
        f"the double-precision range of the Poisson detection probability ((N c)^(gamma - 1), "
        f"with coverage c up to {M}, overflows for (gamma - 1) ln({M} N) > "
        f"{_POISSON_LOG_MAX:g}); use gamma <= {g_max}, fewer agents or shorter windows",
    )
    need(
        sc.speed_max_kmh >= sc.speed_min_kmh,
        f"speed_max_kmh={sc.speed_max_kmh} must be >= speed_min_kmh="
        f"{sc.speed_min_kmh} (allowed: Vmin <= Vmax <= {LARGE:g})",
    )
    need(
        sc.n_components <= sc.nx * sc.ny,
        f"n_components={_show(sc.n_components)} exceeds the {sc.nx * sc.ny} cells of the "
        f"{sc.nx} x {sc.ny} grid; a grid cannot resolve more mixture components than it has "
        f"cells, so use n_components <= {sc.nx * sc.ny} or a finer grid (nx, ny)",
    )
    need(
        sc.n_headings % 2 == 0,
        f"n_headings={sc.n_headings} must be even and >= 2 (the kernels of opposite "
        f"headings are reflections of each other); use e.g. n_headings=16",
    )
    gap = 2.0 * math.sin(0.5 * math.pi / sc.n_headings) ** 2  # 1 - cos(pi / n), no cancellation
    kappa_max = _KAPPA_EXPONENT_MAX / gap
    need(
        sc.heading_kappa <= kappa_max,
        f"heading_kappa={sc.heading_kappa:g} is too concentrated for n_headings="
        f"{sc.n_headings}: a von Mises peak between two heading nodes would be below "
        f"e^-{_KAPPA_EXPONENT_MAX:g} at both, so the heading PDF could not be tabulated; use "
        f"heading_kappa <= {kappa_max:.4g} or more heading nodes (n_headings)",
    )


def _coerce(name: str, v: Any, want: type, err: type[Exception]) -> Any:
    """Return ``v`` as ``want`` or raise ``err`` naming key, value and type."""
    if type(v) is want:  # the common case, checked first: Scenario() runs this per field
        return v

    def bad() -> Exception:
        return err(f"scenario key {name}={_show(v)} has type {type(v).__name__}; "
                   f"expected {want.__name__}")

    if want is int:
        if isinstance(v, bool) or not isinstance(v, int | np.integer):
            raise bad()
        return int(v)
    if want is float:
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            raise bad()
        try:
            return float(v)
        except OverflowError:
            raise err(f"scenario key {name}={_show(v)} is too large for a double-precision "
                      f"float (at most about 1.8e308); use a smaller {name}") from None
    if want is str:
        if not isinstance(v, str):
            raise bad()
        return v
    return v


def _unit_hint(name: str, v: float, lo: float, hi: float, unit: str) -> str:
    """``"; did you give metres? ..."`` when ``v`` in a likely other unit is plausible."""
    if name not in _LIKELY_UNIT:
        return ""
    other, factor = _LIKELY_UNIT[name]
    w = v * factor
    if not lo <= w <= hi:
        return ""
    return (f"; {name} is in{unit}: did you give {other}? {v:g} {other} is {w:g}{unit}, so "
            f"use {name}={w:g}")


def _check_plausible(sc: Scenario) -> None:
    """Every key with a unit inside its plausible range (:data:`PLAUSIBLE`)."""
    for name, (lo, hi, unit, why_lo, why_hi) in PLAUSIBLE.items():
        v = getattr(sc, name)
        if lo <= v <= hi:
            continue
        why = why_lo if v < lo else why_hi
        top = "< inf" if math.isinf(hi) else f"<= {hi:g}{unit}"
        raise ValidationError(
            f"{name}={v:g}{unit} is {'below' if v < lo else 'above'} the plausible range "
            f"(plausible: {lo:g} <= {name} {top}): {why}"
            f"{_unit_hint(name, v, lo, hi, unit) or f'; check its unit ({unit.strip()})'}"
        )
    size = max(sc.Lx, sc.Ly)
    if sc.component_sigma_km > _SIGMA_REGIONS * size:
        hi = _SIGMA_REGIONS * size
        raise ValidationError(
            f"component_sigma_km={sc.component_sigma_km:g} km is more than {_SIGMA_REGIONS:g} "
            f"times the region's size (Lx={sc.Lx:g}, Ly={sc.Ly:g} km), so every mixture "
            f"component would be flat on it (plausible: component_sigma_km <= {hi:g} km); "
            f"all three are in km: check their units (metres?), or use component_sigma_km "
            f"<= {hi:g}"
        )


def _check_substeps(sc: Scenario) -> None:
    """The transport's CFL substeps per interval within :data:`MAX_SUBSTEPS`.

    The substeps grow with the speed bound and the interval and with the inverse cell
    size, so the message names all of them; the most likely mistake is a speed bound in
    another unit or a region in the wrong unit.
    """
    disc = sc.discretization
    dx, dy = sc.Lx / sc.nx, sc.Ly / sc.ny
    need = disc.substeps_needed(sc.interval_hours, sc.u_max_kmh, dx, dy)
    if need <= MAX_SUBSTEPS:
        return
    top = MAX_SUBSTEPS * disc.cfl * disc.limit / (sc.interval_hours * (1 / dx + 1 / dy))
    raise ValidationError(
        f"u_max_kmh={sc.u_max_kmh:g} km/h on cells of {dx:.3g} x {dy:.3g} km (Lx={sc.Lx:g} / "
        f"nx={sc.nx}, Ly={sc.Ly:g} / ny={sc.ny}) with interval_minutes={sc.interval_minutes:g} "
        f"needs {need:.3g} transport substeps per control interval, above the limit of "
        f"{MAX_SUBSTEPS:.0e} (the paper's scenario takes 8); u_max_kmh is in km/h (an AUV "
        f"cruises at 5.4-7.2 km/h): use u_max_kmh <= {top:.3g}, or coarser cells or a "
        f"shorter interval"
    )


def initial_is_file(value: str) -> bool:
    """Whether a value of ``initial`` names a NetCDF file (it ends in ``.nc``, any case)."""
    return isinstance(value, str) and value.lower().endswith(INITIAL_FILE_SUFFIX)


def initial_allowed() -> str:
    """The allowed values of ``initial``, for messages and ``--list-keys``."""
    return (f"one of {', '.join(INITIAL_DENSITIES)}, or the path of a NetCDF file "
            f"(*{INITIAL_FILE_SUFFIX}) with a density on the scenario grid")


def _check_initial(sc: Scenario) -> None:
    """``initial`` is a named density or names a NetCDF file (its contents are read later).

    Only the form of the value is checked here: the scenario is rebuilt on every
    continuation grid, and a file holds its density on the scenario grid alone, so
    :func:`adjointdoc.initial.check_initial` reads the file, before any work starts.
    """
    v = sc.initial
    if v in INITIAL_DENSITIES:
        return
    allowed = f"allowed: {initial_allowed()}"
    if "\x00" in v:
        raise ConfigError(f"initial={_show(v)} contains a NUL byte, which no file path can "
                          f"hold ({allowed}); give the path of the file without it")
    if initial_is_file(v):
        if len(v) > len(INITIAL_FILE_SUFFIX) and not v.endswith(("/", "\\")):
            return
        raise ConfigError(f"initial={_show(v)} has no file name before {INITIAL_FILE_SUFFIX} "
                          f"({allowed}); give the path of the file, e.g. "
                          f"initial=deployment.nc")
    what = "is empty" if not v.strip() else "is neither a named initial density nor the " \
                                             "path of a NetCDF file"
    long = len(v) > 2 * max(map(len, INITIAL_DENSITIES))
    hint = "" if long else did_you_mean(v, INITIAL_DENSITIES)
    raise ConfigError(f"initial={_show(v)} {what}{hint} ({allowed}); use e.g. "
                      f"initial=static_optimum, or initial=deployment.nc for a file")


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
    land = None if land_source is None else _land(land_source, region, grid)
    w = read_currents(path, grid, interval_hours, n_intervals, region=_geo_region(region),
                      land=land)
    w = np.array(w, dtype=np.float64, order="C")
    if land is not None:
        w[:, :, land] = 0.0
    w.setflags(write=False)
    return w


#: the scenario keys whose value may be the path of a file (``initial`` and ``currents``:
#: NetCDF files; ``land``: a NetCDF or GeoJSON file)
FILE_KEYS = ("initial", "land", "currents")

#: the south-west corner (lon, lat) of :meth:`Scenario.new_jersey`'s box, off the
#: barrier islands of southern New Jersey
NEW_JERSEY_CORNER = (-74.5, 39.3)


#: the reduced grid and quadrature of :meth:`Scenario.quick` (and of ``Budget.quick()``)
QUICK_RESOLUTION = {"nx": 48, "ny": 44, "n_headings": 8, "n_speeds": 2, "kernel_supersample": 4}


@dataclass(frozen=True)
class Scenario:
    """Configuration of the cooperative track-detection example (paper Section VI).

    Parameters
    ----------
    n_agents : int
        Number of sensors N (paper: 50).
    sensor_range_km : float
        Detection range r, km (paper: 4).
    gamma : int
        Distinct detections needed to declare a track (paper: 3).
    Lx, Ly : float
        Region extent, km (paper: 90 x 82.51).
    horizon_hours : float
        Search horizon T, h (paper: 12).
    interval_minutes : float
        Control interval Dt, min (paper: 10).
    sensor_step_seconds : float
        Update step of the microscopic (agent) layer, s (paper: 10).
    n_components : int
        Gaussian mixture components z (paper: 20).
    component_sigma_km : float
        Fixed standard deviation of each mixture component, km (open; 9 km).
    u_max_kmh : float
        Largest agent speed, km/h (open; 6.5 km/h = 1.8 m/s, an AUV cruising speed).
    nx, ny : int
        Scenario grid (open; 128 x 128).
    speed_min_kmh, speed_max_kmh : float
        Target speed range, V ~ U[Vmin, Vmax], km/h (open; calibrated).
    window_hours : float
        Observation window tau of one target track, h; a whole number of
        intervals (open; calibrated).
    window_stride_intervals : int
        Control intervals between consecutive window starts; 0 means one window
        length, so that the windows tile the horizon.
    heading_modes : int
        Von Mises components of the heading PDF.
    heading_kappa : float
        Concentration of each heading component (0 = uniform).
    heading_drift_rad_per_sqrt_hour : float
        Random-walk step of each mode's mean direction, rad per sqrt(hour).
    heading_turn_deg_per_hour : float
        Steady turn of each mode's mean direction, degrees per hour (positive
        counter-clockwise; 0 = no steady turn).
    n_headings : int
        Heading quadrature nodes, equispaced on [0, 2 pi); even.
    n_speeds : int
        Gauss-Legendre speed nodes on [Vmin, Vmax].
    kernel_supersample : int
        Sub-samples per cell and direction used to rasterise the detection kernels.
    seed : int
        Seed of the heading model and of the random baseline.
    scheme, limiter, stepper : str
        Transport discretisation, used by the transport solver.
    detection_form : str
        ``"poisson"`` (paper eq. 29) or ``"binomial"`` (exact Bernoulli trials).
    coverage_model : str
        ``"distinct"`` (the expected number of distinct sensors within range of
        a target, for sensors that move) or ``"piece_sum"`` (the paper's
        eq. 28, which counts a moving sensor once per piece of the track).
    control_effort : float
        Weight eps of the control-effort regulariser, >= 0.
    initial : str
        The density phi0 the DOC methods start from: ``"random"`` (the random
        mixture, :func:`~adjointdoc.scenario.random_mixture_density`), ``"uniform"``
        (the uniform mixture), ``"static_optimum"`` (the best stationary density),
        ``"joint"`` (optimised together with the control) or the path of a NetCDF
        file (``*.nc``) with a density on the scenario grid; see
        :func:`adjointdoc.initial.resolve_initial`.
    region : tuple of float
        ``(lon0, lon1, lat0, lat1)`` in degrees, or empty for an abstract
        rectangle. In a file, ``region = {lon = [lon0, lon1], lat = [lat0, lat1]}``.
        The box is projected to km about its centre latitude
        (:class:`adjointdoc.geography.Region`) and sets ``Lx`` and ``Ly``.
    land : str
        The land mask: ``"auto"`` (the coast of the region if one is given,
        else none), ``"coast"``, ``"none"``, or the path of a NetCDF
        (``land_binary_mask``) or GeoJSON file. Sensors and targets stay on water.
    currents : str
        ``"none"`` or the path of a CF NetCDF file of eastward and northward
        sea-water velocity; it drives the density and the agents.

    Raises
    ------
    ValidationError
        On any value outside its allowed range, naming the value and the fix.
    ConfigError
        On an unknown name for a strategy field (scheme, limiter, ...).
    """

    n_agents: int = 50
    sensor_range_km: float = 4.0
    gamma: int = 3
    Lx: float = 90.0
    Ly: float = 82.51
    horizon_hours: float = 12.0
    interval_minutes: float = 10.0
    sensor_step_seconds: float = 10.0
    n_components: int = 20
    component_sigma_km: float = 9.0
    u_max_kmh: float = 6.5
    nx: int = 128
    ny: int = 128
    speed_min_kmh: float = 10.0
    speed_max_kmh: float = 32.1
    window_hours: float = 2.0
    window_stride_intervals: int = 0
    heading_modes: int = 1
    heading_kappa: float = 8.0
    heading_drift_rad_per_sqrt_hour: float = 0.45
    heading_turn_deg_per_hour: float = 0.0
    n_headings: int = 16
    n_speeds: int = 3
    kernel_supersample: int = 6
    seed: int = 2024
    scheme: str = "muscl"
    limiter: str = "vanleer"
    stepper: str = "ssprk2"
    detection_form: str = "poisson"
    coverage_model: str = "distinct"
    control_effort: float = 1e-5
    initial: str = "random"
    region: tuple = ()
    land: str = "auto"
    currents: str = "none"

    # ---------------------------------------------------------------- checks
    def __post_init__(self) -> None:
        region = normalise_region(self.region)
        object.__setattr__(self, "region", region)
        if region:
            box = self.geographic_region
            object.__setattr__(self, "Lx", box.extent_km[0])
            object.__setattr__(self, "Ly", box.extent_km[1])
        types = _field_types()
        for f in fields(self):
            v = getattr(self, f.name)
            want = types[f.name]
            object.__setattr__(self, f.name, _coerce(f.name, v, want, ValidationError))
        _check_bounds(self)
        _check_combinations(self)
        # the transport names are the Discretization's to check; a scenario file names them
        try:
            self.discretization  # noqa: B018 (built for its check)
        except ValidationError as e:
            raise ConfigError(str(e)) from None
        check_choice("detection_form", self.detection_form, DETECTION_FORMS, ConfigError)
        check_choice("coverage_model", self.coverage_model, COVERAGE_MODELS, ConfigError)
        _check_initial(self)
        check_sea_keys(self)
        # after the hard ranges: a value that passed them may still be in another unit
        _check_plausible(self)
        _check_substeps(self)

    # ------------------------------------------------------------ properties
    @property
    def interval_hours(self) -> float:
        """Control interval Dt, h."""
        return self.interval_minutes / 60.0

    @property
    def n_intervals(self) -> int:
        """Number of control intervals K = T / Dt."""
        return int(round(self.horizon_hours / self.interval_hours))

    @property
    def window_intervals(self) -> int:
        """Intervals per observation window M = tau / Dt."""
        return int(round(self.window_hours / self.interval_hours))

    @property
    def window_stride(self) -> int:
        """Intervals between window starts (the resolved ``window_stride_intervals``)."""
        return self.window_stride_intervals or self.window_intervals

    @property
    def discretization(self) -> Discretization:
        """The transport :class:`~adjointdoc.discretization.Discretization` of the scenario."""
        return Discretization(self.scheme, self.limiter, self.stepper)

    @property
    def grid(self) -> Grid:
        """The scenario :class:`~adjointdoc.grid.Grid`."""
        return Grid(self.nx, self.ny, self.Lx, self.Ly)

    @property
    def geographic_region(self):
        """The :class:`adjointdoc.geography.Region` of ``region``, or None."""
        if not self.region:
            return None

        return Region(lon=self.region[:2], lat=self.region[2:])

    def land_mask(self, grid: Grid | None = None):
        """The land cells on ``grid`` (default the scenario grid), bool (ny, nx), or None.

        Built from ``land`` (and ``region``) once per grid; read-only.
        """
        return land_mask(self, self.grid if grid is None else grid)

    def currents_field(self, grid: Grid | None = None):
        """The current ``w`` on ``grid``, (K, 2, ny, nx) km/h per control interval, or None.

        Read from the ``currents`` file once per grid; zero on land; read-only.
        """
        return currents_field(self, self.grid if grid is None else grid)

    # ---------------------------------------------------------- constructors
    @classmethod
    def quick(cls, **overrides: Any) -> Scenario:
        """A reduced scenario for smoke tests: 48 x 44 grid, coarse quadrature.

        The physics (N, r, gamma, region, horizon, Dt, tau, V) is unchanged; only
        the resolution drops, so P_t of the baselines stays within a few per cent.
        """
        return cls(**{**QUICK_RESOLUTION, **overrides})

    @classmethod
    def two_lanes(cls, **overrides: Any) -> Scenario:
        """The earlier calibration: two broad heading modes that drift slowly.

        Two von Mises modes (Dirichlet proportions) of concentration 2, drifting
        by 0.3 rad per sqrt(h), with Vmax = 33 km/h (uniform P_t 0.3008). The
        default :class:`Scenario` reads the paper's heading law as one
        concentrated mode that wanders (see ``docs/scenario.md``); this reading is
        kept for comparison.
        """
        base = dict(heading_modes=2, heading_kappa=2.0, heading_drift_rad_per_sqrt_hour=0.3,
                    speed_max_kmh=33.0)
        base.update(overrides)
        return cls(**base)

    @classmethod
    def new_jersey(cls, **overrides: Any) -> Scenario:
        """The paper's 90 x 82.51 km box on the coast off southern New Jersey.

        Its south-west corner is at :data:`NEW_JERSEY_CORNER`; the west of the box
        is the mainland and the barrier islands, the east the open Atlantic. The
        land mask is the coast of the region (``land="auto"``), from the
        ``coast`` extra's global land mask. Every other value is the default
        scenario's.
        """
        box = Region.from_corner(*NEW_JERSEY_CORNER, cls.Lx, cls.Ly)
        base = {"region": (*box.lon, *box.lat)}
        base.update(overrides)
        return cls(**base)

    def replace(self, **overrides: Any) -> Scenario:
        """Copy with fields replaced (``dataclasses.replace`` with key checking)."""
        _check_keys(overrides)
        return dataclasses.replace(self, **overrides)

    def with_overrides(self, items: list[str] | tuple[str, ...]) -> Scenario:
        """Copy with ``"key=value"`` strings applied, values parsed to the field type.

        A relative file path (``initial=deployment.nc``) is taken relative to the
        working directory, and stored as an absolute path.

        Examples
        --------
        >>> Scenario().with_overrides(["gamma=2", "detection_form=binomial"]).gamma
        2
        """
        types = _field_types()
        out: dict[str, Any] = {}
        for item in items:
            if "=" not in item:
                raise ConfigError(
                    f"override {_show(item)} is not of the form key=value (e.g. 'n_agents=40')"
                )
            key, raw = (s.strip() for s in item.split("=", 1))
            _check_keys({key: None})
            want = types[key]
            try:
                if want is int:
                    val: Any = int(raw)
                elif want is float:
                    val = float(raw)
                else:
                    val = raw.strip("'\"")
            except ValueError:
                raise ConfigError(
                    f"override {key}={_show(raw)} cannot be parsed as {want.__name__}"
                ) from None
            out[key] = val
        _check_region_extent({**out, "region": out.get("region", self.region)}
                             if "Lx" in out or "Ly" in out else out)
        return self.replace(**resolve_file_keys(out, os.getcwd()))

    # ------------------------------------------------------------ conversion
    def to_dict(self) -> dict[str, Any]:
        """Plain-data description (all fields), for TOML and dataset attributes."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["region"] = region_dict(self.region)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scenario:
        """Build from a mapping; missing keys take the defaults.

        Raises
        ------
        ConfigError
            On an unknown key (with the closest allowed key) or a value of the
            wrong type (naming key, value and expected type).
        """
        if not isinstance(d, dict):
            raise ConfigError(f"scenario must be a mapping of field names, got {type(d).__name__}")
        _check_keys(d)
        types = _field_types()
        clean = {k: _coerce(k, v, types[k], ConfigError) for k, v in d.items()}
        _check_region_extent(clean)
        return cls(**clean)

    def to_toml(self, path: str | Path) -> None:
        """Write all fields to a TOML file (a flat table)."""
        # lazy: an optional dependency (writing TOML)
        import tomli_w

        atomic_write_text(path, tomli_w.dumps(self.to_dict()))

    @classmethod
    def from_toml(cls, path: str | Path) -> Scenario:
        """Read a TOML file written by :meth:`to_toml` (or a hand-written subset).

        A relative file path in it (``initial = "deployment.nc"``) is taken
        relative to the file's folder (see :func:`resolve_file_keys`).
        """
        return cls.from_dict(resolve_file_keys(read_toml(path, "scenario file"),
                                               Path(path).parent))


def _field_types() -> dict[str, type]:
    # The defaults fix the type of each field; annotations are strings here.
    return {f.name: type(f.default) for f in fields(Scenario)}


def _check_region_extent(d: dict[str, Any]) -> None:
    """Refuse an ``Lx`` or ``Ly`` given beside a ``region`` that sets another value."""
    region = normalise_region(d.get("region"))
    if not region or not ({"Lx", "Ly"} & set(d)):
        return

    extent = Region(lon=region[:2], lat=region[2:]).extent_km
    for name, value in zip(("Lx", "Ly"), extent, strict=True):
        given = d.get(name)
        if isinstance(given, int | float) and abs(given - value) > 1e-6 * value:
            raise ConfigError(f"{name}={given!r} km contradicts the region, whose box is "
                              f"{value:.6g} km in that direction; the region sets Lx and "
                              f"Ly, so leave {name} out (or change the region)")


def _check_keys(d: dict[str, Any]) -> None:
    allowed = [f.name for f in fields(Scenario)]
    for key in d:
        if key not in allowed:
            # a key far longer than any allowed one is no misspelling of one (and difflib
            # would compare a megabyte of it with every key)
            long = not isinstance(key, str) or len(key) > 2 * max(map(len, allowed))
            extra = "" if long else did_you_mean(key, allowed, sentence=True)
            raise ConfigError(
                f"unknown scenario key {_show(key)}.{extra} Allowed keys: {', '.join(allowed)}"
            )


def resolve_file_keys(table: dict[str, Any], folder: str | Path) -> dict[str, Any]:
    """A copy of a scenario table with the relative file paths of :data:`FILE_KEYS` made
    absolute against ``folder``.

    Parameters
    ----------
    table : dict
        Scenario keys and values, as read from a file or the command line.
    folder : path
        The folder the paths are relative to: a scenario file's own folder, the
        working directory for the command line.

    Returns
    -------
    dict
        ``table`` with each such value replaced by ``folder / value`` (absolute,
        so that a study's workers, started elsewhere, find the same file); a named
        value (``initial = "uniform"``), an absolute path or a value that is no
        string is left as it is, for the scenario's own checks.
    """
    if not isinstance(table, dict):
        return table
    out = dict(table)
    for key in FILE_KEYS:
        v = out.get(key)
        is_file = initial_is_file(v) if key == "initial" else is_sea_file(key, v)
        if isinstance(v, str) and is_file and "\x00" not in v and not os.path.isabs(v):
            out[key] = os.path.abspath(os.path.join(folder, v))
    return out
