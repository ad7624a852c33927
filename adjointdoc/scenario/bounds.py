"""The admissible values of the scenario keys: each numeric key's own range
(:data:`BOUNDS`), the bounds that tie keys together, and the type coercion of a
key's value, each refusal naming the key, the allowed range and the fix.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from adjointdoc.errors import ValidationError

if TYPE_CHECKING:  # annotations only: the model imports these checks
    from adjointdoc.scenario.model import Scenario

__all__ = ["BOUNDS", "INT64_MAX"]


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

_HINTS = {
    "heading_kappa": " (0 = uniform headings)",
    "seed": " (NumPy seeds are non-negative integers)",
    "window_stride_intervals": " (0 tiles the horizon with windows)",
}


def _show(v: Any) -> str:
    """A value for a message; an integer of hundreds of digits is abbreviated."""
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**24:
        text = str(v)
        return f"{text[:8]}...({len(text.lstrip('-'))} digits)"
    text = repr(v)
    return text if len(text) <= 60 else f"{text[:40]}...({len(text)} characters)"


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
    need(
        sc.window_stride_intervals <= last,
        f"window_stride_intervals={_show(sc.window_stride_intervals)} is beyond the last "
        f"window start ({last} intervals: horizon_hours={sc.horizon_hours} less "
        f"window_hours={sc.window_hours}), so only the window at t = 0 would be scored; use "
        f"window_stride_intervals <= {last}, or 0 to tile the horizon with windows",
    )
    # the coverage factor c of a density that follows a target reaches the M intervals of
    # a window, so N c <= N M; (N c)^(gamma - 1) must stay a finite double
    g_max = 1 + int(_POISSON_LOG_MAX / math.log(sc.n_agents * M))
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
