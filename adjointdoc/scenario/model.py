"""The :class:`Scenario`: every number of the Section VI example and the values
the paper leaves open, validated on construction.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from adjointdoc.atomic import atomic_write_text
from adjointdoc.choices import COVERAGE_MODELS, DETECTION_FORMS, check_choice
from adjointdoc.discretization import Discretization
from adjointdoc.errors import ConfigError, ValidationError, did_you_mean
from adjointdoc.grid import Grid
from adjointdoc.scenario.bounds import (
    _check_bounds,
    _check_combinations,
    _check_initial,
    _check_plausible,
    _check_substeps,
    _coerce,
    _show,
    initial_is_file,
)
from adjointdoc.scenario.files import read_toml
from adjointdoc.scenario.sea import (
    check_sea_keys,
    currents_field,
    is_sea_file,
    land_mask,
    normalise_region,
    region_dict,
)

__all__ = ["Scenario", "FILE_KEYS", "resolve_file_keys"]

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
        # lazy: only scenarios on the globe need the geography module
        from adjointdoc.geography import Region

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
        # lazy: only scenarios on the globe need the geography module
        from adjointdoc.geography import Region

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
    from adjointdoc.geography import Region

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
