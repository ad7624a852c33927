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
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from adjointdoc.errors import ConfigError, ValidationError, did_you_mean
from adjointdoc.grid import Grid

__all__ = [
    "Scenario",
    "SCHEMES",
    "LIMITERS",
    "STEPPERS",
    "DETECTION_FORMS",
    "gaussian_mixture",
    "random_mixture_density",
    "uniform_mixture_density",
]

SCHEMES = ("donor", "muscl")
LIMITERS = ("minmod", "vanleer")
STEPPERS = ("euler", "ssprk2")
DETECTION_FORMS = ("poisson", "binomial")

_CHOICES = {
    "scheme": SCHEMES,
    "limiter": LIMITERS,
    "stepper": STEPPERS,
    "detection_form": DETECTION_FORMS,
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
    speed_max_kmh: float = 33.0
    window_hours: float = 2.0
    window_stride_intervals: int = 0
    heading_modes: int = 2
    heading_kappa: float = 2.0
    heading_drift_rad_per_sqrt_hour: float = 0.3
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

        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ValidationError(msg)

        need(self.n_agents >= 1, f"n_agents={self.n_agents} must be >= 1 (allowed: 1 <= n_agents)")
        need(
            1 <= self.gamma <= self.n_agents,
            f"gamma={self.gamma} must lie in 1 <= gamma <= n_agents={self.n_agents}; "
            f"a track needs gamma distinct sensors, so lower gamma or raise n_agents",
        )
        for name in (
            "sensor_range_km",
            "Lx",
            "Ly",
            "horizon_hours",
            "interval_minutes",
            "sensor_step_seconds",
            "component_sigma_km",
            "u_max_kmh",
            "window_hours",
        ):
            v = getattr(self, name)
            need(
                np.isfinite(v) and v > 0,
                f"{name}={v!r} must be positive and finite (allowed: 0 < {name} < inf)",
            )
        need(
            self.sensor_step_seconds <= 60.0 * self.interval_minutes,
            f"sensor_step_seconds={self.sensor_step_seconds} exceeds the control interval "
            f"({60 * self.interval_minutes:g} s); use sensor_step_seconds <= "
            f"{60 * self.interval_minutes:g}",
        )
        for name in ("nx", "ny"):
            need(getattr(self, name) >= 2, f"{name}={getattr(self, name)} must be >= 2")
        n_int = self.horizon_hours / self.interval_hours
        need(
            abs(n_int - round(n_int)) < 1e-9 * max(1.0, n_int),
            f"horizon_hours={self.horizon_hours} is not a whole number of intervals of "
            f"{self.interval_minutes} min; choose horizon_hours as a multiple of "
            f"{self.interval_hours:g} h",
        )
        need(
            self.window_hours <= self.horizon_hours + 1e-12,
            f"window_hours={self.window_hours} is longer than the horizon "
            f"horizon_hours={self.horizon_hours}; use window_hours <= {self.horizon_hours}",
        )
        m = self.window_hours / self.interval_hours
        need(
            abs(m - round(m)) < 1e-9 * max(1.0, m),
            f"window_hours={self.window_hours} is not a whole number of control intervals "
            f"({self.interval_hours:g} h); the detection pieces follow the intervals, so use "
            f"e.g. window_hours={max(1, round(m)) * self.interval_hours:g}",
        )
        need(
            self.window_stride_intervals >= 0,
            f"window_stride_intervals={self.window_stride_intervals} must be >= 0 "
            f"(0 tiles the horizon with windows)",
        )
        need(
            np.isfinite(self.speed_min_kmh) and self.speed_min_kmh > 0,
            f"speed_min_kmh={self.speed_min_kmh} must be positive (allowed: 0 < Vmin <= Vmax)",
        )
        need(
            np.isfinite(self.speed_max_kmh) and self.speed_max_kmh >= self.speed_min_kmh,
            f"speed_max_kmh={self.speed_max_kmh} must be >= speed_min_kmh="
            f"{self.speed_min_kmh} (allowed: Vmin <= Vmax < inf)",
        )
        need(self.n_components >= 1, f"n_components={self.n_components} must be >= 1")
        need(self.heading_modes >= 1, f"heading_modes={self.heading_modes} must be >= 1")
        need(
            np.isfinite(self.heading_kappa) and self.heading_kappa >= 0,
            f"heading_kappa={self.heading_kappa} must be >= 0 and finite (0 = uniform headings)",
        )
        need(
            np.isfinite(self.heading_drift_rad_per_sqrt_hour)
            and self.heading_drift_rad_per_sqrt_hour >= 0,
            f"heading_drift_rad_per_sqrt_hour={self.heading_drift_rad_per_sqrt_hour} "
            f"must be >= 0 and finite",
        )
        need(
            self.n_headings >= 2 and self.n_headings % 2 == 0,
            f"n_headings={self.n_headings} must be even and >= 2 (the kernels of opposite "
            f"headings are reflections of each other); use e.g. n_headings=16",
        )
        need(self.n_speeds >= 1, f"n_speeds={self.n_speeds} must be >= 1")
        need(
            self.kernel_supersample >= 1,
            f"kernel_supersample={self.kernel_supersample} must be >= 1",
        )
        need(
            np.isfinite(self.control_effort) and self.control_effort >= 0,
            f"control_effort={self.control_effort} must be >= 0 and finite",
        )
        for name, allowed in _CHOICES.items():
            v = getattr(self, name)
            if v not in allowed:
                extra = did_you_mean(v, allowed)
                raise ConfigError(f"{name}={v!r} is not one of {list(allowed)}{extra}")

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
        base = dict(nx=48, ny=44, n_headings=8, n_speeds=2, kernel_supersample=4)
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

        Path(path).write_text(tomli_w.dumps(self.to_dict()))

    @classmethod
    def from_toml(cls, path: str | Path) -> Scenario:
        """Read a TOML file written by :meth:`to_toml` (or a hand-written subset)."""
        p = Path(path)
        try:
            d = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"scenario file {p} is not valid TOML: {exc}") from None
        return cls.from_dict(d)


# ------------------------------------------------------------------ helpers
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


def _coerce(name: str, v: Any, want: type, err: type[Exception]) -> Any:
    """Return ``v`` as ``want`` or raise ``err`` naming key, value and type."""
    bad = err(f"scenario key {name}={v!r} has type {type(v).__name__}; expected {want.__name__}")
    if want is int:
        if isinstance(v, bool) or not isinstance(v, int | np.integer):
            raise bad
        return int(v)
    if want is float:
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            raise bad
        return float(v)
    if want is str:
        if not isinstance(v, str):
            raise bad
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
