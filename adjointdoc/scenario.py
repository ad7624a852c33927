"""The reconstructed Section VI scenario and its baseline sensor densities.

:class:`Scenario` holds every number of the paper's application example (N = 50
AUVs, r = 4 km, gamma = 3, a 90 km x 82.51 km region, T = 12 h, Dt = 10 min,
z = 20 mixture components) together with the values the paper leaves open
(target speeds, observation window, heading model, AUV speed, sigma, grid). Each
open value and the reason for it is documented in ``docs/scenario.md``.

The baselines of Table I are built here as well: :func:`random_mixture_density`
(constant mixture with seeded random means and weights, also the DOC starting
point) and :func:`uniform_mixture_density` (20 equal components on a 5 x 4 grid).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from adjointdoc.atomic import atomic_write_text
from adjointdoc.choices import DETECTION_FORMS, LIMITERS, SCHEMES, STEPPERS, check_choice
from adjointdoc.discretization import Discretization
from adjointdoc.errors import ConfigError, ValidationError, did_you_mean
from adjointdoc.grid import Grid

__all__ = [
    "Scenario",
    "SCHEMES",
    "LIMITERS",
    "STEPPERS",
    "DETECTION_FORMS",
    "BOUNDS",
    "INT64_MAX",
    "read_toml",
    "gaussian_mixture",
    "random_mixture_density",
    "uniform_mixture_density",
]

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

#: the reduced grid and quadrature of :meth:`Scenario.quick` (and of ``Budget.quick()``)
QUICK_RESOLUTION = {"nx": 48, "ny": 44, "n_headings": 8, "n_speeds": 2, "kernel_supersample": 4}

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
    control_effort : float
        Weight eps of the control-effort regulariser, >= 0.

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
    control_effort: float = 1e-5

    # ---------------------------------------------------------------- checks
    def __post_init__(self) -> None:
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

    def replace(self, **overrides: Any) -> Scenario:
        """Copy with fields replaced (``dataclasses.replace`` with key checking)."""
        _check_keys(overrides)
        return dataclasses.replace(self, **overrides)

    def with_overrides(self, items: list[str] | tuple[str, ...]) -> Scenario:
        """Copy with ``"key=value"`` strings applied, values parsed to the field type.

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
                    f"override {item!r} is not of the form key=value (e.g. 'n_agents=40')"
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
                    f"override {key}={raw!r} cannot be parsed as {want.__name__}"
                ) from None
            out[key] = val
        return self.replace(**out)

    # ------------------------------------------------------------ conversion
    def to_dict(self) -> dict[str, Any]:
        """Plain-data description (all fields), for TOML and dataset attributes."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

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
        return cls(**clean)

    def to_toml(self, path: str | Path) -> None:
        """Write all fields to a TOML file (a flat table)."""
        import tomli_w

        atomic_write_text(path, tomli_w.dumps(self.to_dict()))

    @classmethod
    def from_toml(cls, path: str | Path) -> Scenario:
        """Read a TOML file written by :meth:`to_toml` (or a hand-written subset)."""
        return cls.from_dict(read_toml(path, "scenario file"))


# ------------------------------------------------------------------ helpers
def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """Parse a TOML file, turning every way it can be unreadable into a :class:`ConfigError`.

    ``what`` names the file in the messages (``"scenario file"``, ``"study file"``).
    """
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(
            f"{what} {p} is not UTF-8 text (byte {e.start} is 0x{e.object[e.start]:02x}); "
            f"TOML files are UTF-8, so save it with that encoding"
        ) from None
    except IsADirectoryError:
        raise ConfigError(f"{what} {str(p)!r} is a folder; give the path of a TOML file") \
            from None
    except FileNotFoundError:
        raise ConfigError(f"{what} {str(p)!r} does not exist; give the path of a TOML file") \
            from None
    except OSError as e:
        raise ConfigError(f"cannot read {what} {str(p)!r}: {e.strerror}") from None
    try:
        return tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError, or an integer of more than 4300 digits
        raise ConfigError(f"{what} {p} is not valid TOML: {exc}") from None


def _field_types() -> dict[str, type]:
    # The defaults fix the type of each field; annotations are strings here.
    return {f.name: type(f.default) for f in fields(Scenario)}


def _check_keys(d: dict[str, Any]) -> None:
    allowed = [f.name for f in fields(Scenario)]
    for key in d:
        if key not in allowed:
            extra = did_you_mean(key, allowed, sentence=True)
            raise ConfigError(
                f"unknown scenario key {key!r}.{extra} Allowed keys: {', '.join(allowed)}"
            )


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


# ---------------------------------------------------------------- baselines
def gaussian_mixture(
    grid: Grid, means: np.ndarray, weights: np.ndarray, sigma: float
) -> np.ndarray:
    """Isotropic Gaussian mixture truncated to the region.

    Parameters
    ----------
    grid : Grid
    means : ndarray, shape (z, 2)
        Component means (x, y), km.
    weights : ndarray, shape (z,)
        Non-negative mixing proportions (normalised here).
    sigma : float
        Common standard deviation, km.

    Returns
    -------
    ndarray, shape (ny, nx)
        Cell averages, unit mass on the grid.

    Notes
    -----
    ``phi = sum_j w_j f_j / sum_j w_j`` where each ``f_j`` is the Gaussian cell
    average truncated to A and renormalised there (the paper's "each density is
    completely within A"), see :meth:`Grid.gaussian`.
    """
    means = np.asarray(means, dtype=float)
    weights = np.asarray(weights, dtype=float)
    if means.ndim != 2 or means.shape[1] != 2:
        raise ValidationError(f"means has shape {means.shape}; expected (z, 2)")
    if weights.shape != (means.shape[0],):
        raise ValidationError(
            f"weights has shape {weights.shape}; expected ({means.shape[0]},) to match means"
        )
    if np.any(weights < 0) or not weights.sum() > 0:
        raise ValidationError("mixture weights must be non-negative with a positive sum")
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValidationError(f"sigma={sigma!r} km must be positive and finite")
    phi = np.zeros(grid.shape)
    for m, w in zip(means, weights / weights.sum(), strict=True):
        if w > 0:
            phi += w * grid.gaussian((m[0], m[1]), sigma**2)
    return grid.normalize(phi)


def random_mixture_density(
    scenario: Scenario, grid: Grid | None = None, seed: int | None = None
) -> np.ndarray:
    """The "random" baseline: seeded random means (uniform in A) and weights.

    Weights are U(0, 1) draws normalised to one; sigma is the scenario's fixed
    ``component_sigma_km``. Returns an (ny, nx) density of unit mass.
    """
    grid = grid or scenario.grid
    rng = np.random.default_rng(scenario.seed if seed is None else seed)
    z = scenario.n_components
    means = rng.uniform([0.0, 0.0], [grid.Lx, grid.Ly], size=(z, 2))
    weights = rng.uniform(0.0, 1.0, size=z)
    return gaussian_mixture(grid, means, weights, scenario.component_sigma_km)


def uniform_mixture_density(scenario: Scenario, grid: Grid | None = None) -> np.ndarray:
    """The "uniform" baseline: equal components centred on a 5 x 4 grid of cells.

    Means sit at the centres of a 5 x 4 partition of A, ``((i + 1/2) Lx / 5,
    (j + 1/2) Ly / 4)``. For a ``n_components`` other than 20 the layout is the
    most square factorisation ``a x b = z`` with ``a >= b``. Returns (ny, nx).
    """
    grid = grid or scenario.grid
    z = scenario.n_components
    b = max(d for d in range(1, int(np.sqrt(z)) + 1) if z % d == 0)
    a = z // b
    gx = (np.arange(a) + 0.5) * grid.Lx / a
    gy = (np.arange(b) + 0.5) * grid.Ly / b
    X, Y = np.meshgrid(gx, gy)
    means = np.stack([X.ravel(), Y.ravel()], axis=1)
    return gaussian_mixture(grid, means, np.ones(z), scenario.component_sigma_km)
