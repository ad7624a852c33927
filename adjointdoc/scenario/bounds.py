"""The admissible values of the scenario keys: each numeric key's own range
(:data:`BOUNDS`), the bounds that tie keys together, and the type coercion of a
key's value, each refusal naming the key, the allowed range and the fix.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from adjointdoc.discretization import MAX_SUBSTEPS
from adjointdoc.errors import ConfigError, ValidationError, did_you_mean

if TYPE_CHECKING:  # annotations only: the model imports these checks
    from adjointdoc.scenario.model import Scenario

__all__ = ["BOUNDS", "INT64_MAX", "PLAUSIBLE", "INITIAL_DENSITIES", "INITIAL_FILE_SUFFIX",
           "initial_is_file", "initial_allowed"]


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
