"""The law of the target tracks and the detection parameters, as data.

:class:`TargetModel` holds the window starts, the tabulated heading PDF, the
speed quadrature and the sensor parameters; it is drawn from a scenario
(:meth:`TargetModel.from_scenario`), sampled (:meth:`TargetModel.sample`) and
stored in and read back from a Dataset (:meth:`TargetModel.to_dataset_vars`,
:meth:`TargetModel.from_dataset`). Its piece kernels are
:mod:`adjointdoc.detection.kernels`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr
from scipy import special

from adjointdoc._kernels import detection as kd
from adjointdoc.choices import COVERAGE_MODELS, DETECTION_FORMS, check_choice
from adjointdoc.errors import ConfigError, ShapeError, ValidationError
from adjointdoc.grid import Grid

if TYPE_CHECKING:  # pragma: no cover
    import xarray as xr

    from adjointdoc.scenario import Scenario

__all__ = ["TargetModel", "tracks_at_sea", "draw_starts_at_sea", "ACCEPTANCE_MIN"]


# =========================================================== targets at sea
#: the least fraction of candidate starts that the rejection sampler accepts before it
#: refuses: below it the mask leaves (almost) no room for the target law's tracks
ACCEPTANCE_MIN = 1e-3


def tracks_at_sea(x0: np.ndarray, theta: np.ndarray, speed: np.ndarray, hours: float,
                  grid: Grid, land: np.ndarray) -> np.ndarray:
    """Whether each straight track stays at sea over ``hours``.

    Parameters
    ----------
    x0 : ndarray, shape (n, 2)
        Starts, km.
    theta : ndarray, shape (n,)
        Headings, rad.
    speed : ndarray, shape (n,)
        Speeds, km/h.
    hours : float
        Duration of the track (the window tau), h.
    grid : Grid
    land : ndarray of bool, shape (ny, nx)
        True on land (checked by :meth:`Grid.check_land`).

    Returns
    -------
    ndarray of bool, shape (n,)

    Notes
    -----
    The track is the segment ``x0 + s V e_theta``, ``s in [0, hours]``. It is at
    sea when every cell it passes through, the start cell included, is water;
    points outside the rectangle count as sea, as tracks that leave the region
    do without land. The cells are walked exactly, in the order the segment
    crosses them: a track that only touches a land cell's corner stays at sea
    (a point on a grid line belongs to the cell above or to the right of it).
    """
    land = grid.check_land(land)
    x0 = np.asarray(x0, dtype=float)
    theta = np.asarray(theta, dtype=float).ravel()
    speed = np.asarray(speed, dtype=float).ravel()
    n = theta.size
    if x0.shape != (n, 2) or speed.shape != (n,):
        raise ShapeError(f"x0 {x0.shape}, theta {theta.shape} and speed {speed.shape} must be "
                         f"(n, 2), (n,) and (n,) with the same n")
    length = speed * float(hours)
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(theta))
            and np.all(np.isfinite(length))):
        raise ValidationError("tracks_at_sea needs finite starts, headings, speeds and hours")
    out = np.empty(n, dtype=np.bool_)
    kd.tracks_at_sea(np.ascontiguousarray(x0[:, 0]), np.ascontiguousarray(x0[:, 1]),
                     length * np.cos(theta), length * np.sin(theta), land, grid.dx, grid.dy, out)
    return out


def draw_starts_at_sea(theta: np.ndarray, speed: np.ndarray, hours: float,
                       rng: np.random.Generator, grid: Grid, land: np.ndarray) -> np.ndarray:
    """Starts uniform on the region, redrawn until each track stays at sea.

    Parameters
    ----------
    theta, speed : ndarray, shape (n,)
        The drawn headings (rad) and speeds (km/h), kept.
    hours : float
        The window tau, h.
    rng : numpy.random.Generator
    grid : Grid
    land : ndarray of bool, shape (ny, nx)

    Returns
    -------
    ndarray, shape (n, 2)
        ``x0``, km: given its heading and speed, uniform on the starts whose
        track stays at sea (:func:`tracks_at_sea`).

    Raises
    ------
    ValidationError
        If fewer than :data:`ACCEPTANCE_MIN` of the candidates keep their track at
        sea, or if none of ``16 / ACCEPTANCE_MIN`` candidates does for one of the
        headings and speeds.

    Notes
    -----
    Only the start is redrawn: the heading and speed keep their law, as the
    quadrature's weights do (:class:`SeaStarts`). Redrawing them with the start
    would favour the headings that run along the coast. Candidates are drawn
    in rounds, doubling for the targets still without a start.
    """
    land = grid.check_land(land)
    theta = np.asarray(theta, dtype=float).ravel()
    speed = np.asarray(speed, dtype=float).ravel()
    n = theta.size
    x0 = np.empty((n, 2))
    pending = np.arange(n)
    tried = accepted = 0
    per_target = 1
    limit = int(16 / ACCEPTANCE_MIN)
    while pending.size:
        k = np.repeat(pending, per_target)
        cand = np.stack([rng.uniform(0, grid.Lx, k.size), rng.uniform(0, grid.Ly, k.size)],
                        axis=1)
        ok = tracks_at_sea(cand, theta[k], speed[k], hours, grid, land)
        tried += ok.size
        accepted += int(ok.sum())
        if tried >= 10 * max(n, 1000) and accepted < ACCEPTANCE_MIN * tried:
            raise ValidationError(
                f"only {accepted} of {tried} candidate target starts keep their track at sea "
                f"(acceptance {accepted / tried:.1e} < {ACCEPTANCE_MIN:g}): the land mask "
                f"leaves almost no room for tracks of the target law; use a shorter window, "
                f"slower targets or a mask with more open water")
        ok = ok.reshape(pending.size, per_target)
        hit = ok.any(axis=1)
        first = ok.argmax(axis=1)
        cand = cand.reshape(pending.size, per_target, 2)
        x0[pending[hit]] = cand[hit, first[hit]]
        pending = pending[~hit]
        if pending.size and 2 * per_target > limit:
            q = pending[0]
            raise ValidationError(
                f"no start of {2 * per_target - 1} candidates keeps a track of heading "
                f"{np.rad2deg(theta[q]):.1f} deg at {speed[q]:.3g} km/h at sea for {hours} h "
                f"(acceptance below {ACCEPTANCE_MIN:g}); use a shorter window, slower "
                f"targets or a mask with more open water")
        per_target *= 2
    return x0


# =========================================================== target model


@dataclass(frozen=True, eq=False)
class TargetModel:
    """Distribution of target tracks and the detection parameters.

    Parameters
    ----------
    n_agents : int
        Number of sensors N.
    sensor_range_km : float
        Detection range r, km.
    gamma : int
        Distinct detections needed for a track.
    window_hours : float
        Observation window tau, h; a whole number of intervals.
    interval_hours : float
        Control interval Dt, h.
    n_intervals : int
        Number of control intervals K of the density series.
    window_start : ndarray, shape (n_windows,)
        Window start times t_s, h; multiples of Dt with ``t_s + tau <= K Dt``.
    heading : ndarray, shape (n_headings,)
        Equispaced heading nodes ``2 pi j / n_headings``, rad; n_headings even.
    heading_pdf : ndarray, shape (n_windows, n_headings)
        Heading density at the nodes, 1/rad, with ``sum_j pdf dtheta = 1``.
    speed : ndarray, shape (n_speeds,)
        Speed nodes, km/h.
    speed_weight : ndarray, shape (n_speeds,)
        Speed quadrature weights summing to one.
    speed_min_kmh, speed_max_kmh : float
        Range of the uniform speed law the nodes discretise.
    kernel_supersample : int
        Sub-samples per cell and direction for the kernel rasterisation.
    detection_form : str
        Default F: ``"poisson"`` or ``"binomial"``.
    coverage_model : str
        Default coverage factor: ``"distinct"`` (distinct sensors within range,
        for moving sensors) or ``"piece_sum"`` (the paper's (28)); see
        :mod:`adjointdoc.detection.sweep`.

    Notes
    -----
    The expectation of (29) is the quadrature

        P_t = sum_s w_s sum_j w_sj sum_v w_v (1 / n_cells) sum_{x0} F(c(s, x0, theta_j, V_v))

    with ``w_s = 1 / n_windows`` (t_s uniform on the window starts),
    ``w_sj = heading_pdf[s, j] dtheta`` and x0 on the cell centres (uniform in A).
    On a map with land the mean over the cells becomes the mean over the starts
    whose track stays at sea (:class:`~adjointdoc.detection.land.SeaStarts`).
    """

    n_agents: int
    sensor_range_km: float
    gamma: int
    window_hours: float
    interval_hours: float
    n_intervals: int
    window_start: np.ndarray
    heading: np.ndarray
    heading_pdf: np.ndarray
    speed: np.ndarray
    speed_weight: np.ndarray
    speed_min_kmh: float
    speed_max_kmh: float
    kernel_supersample: int = 6
    detection_form: str = "poisson"
    coverage_model: str = "distinct"

    def __post_init__(self) -> None:
        for name in ("window_start", "heading", "heading_pdf", "speed", "speed_weight"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=float))
        for name in ("n_agents", "gamma", "n_intervals", "kernel_supersample"):
            object.__setattr__(self, name, int(getattr(self, name)))
        if self.n_agents < 1 or not 1 <= self.gamma <= self.n_agents:
            raise ValidationError(
                f"gamma={self.gamma} must lie in 1 <= gamma <= n_agents={self.n_agents}"
            )
        if not self.sensor_range_km > 0:
            raise ValidationError(
                f"sensor_range_km={self.sensor_range_km} must be positive (allowed: r > 0)"
            )
        M = self.window_hours / self.interval_hours
        if not (self.interval_hours > 0 and abs(M - round(M)) < 1e-9 * max(M, 1) and M >= 0.5):
            raise ValidationError(
                f"window_hours={self.window_hours} must be a positive whole number of "
                f"intervals of {self.interval_hours} h"
            )
        if round(M) > self.n_intervals:
            raise ValidationError(
                f"window_hours={self.window_hours} is longer than the horizon "
                f"{self.n_intervals * self.interval_hours} h; use window_hours <= horizon"
            )
        nh = self.heading.size
        if nh < 2 or nh % 2:
            raise ValidationError(f"n_headings={nh} must be even and >= 2")
        nodes = 2 * np.pi * np.arange(nh) / nh
        if self.heading.shape != (nh,) or not np.allclose(self.heading, nodes, atol=1e-12):
            raise ValidationError("heading must be the equispaced nodes 2 pi j / n_headings")
        if self.heading_pdf.shape != (self.window_start.size, nh):
            raise ShapeError(
                f"heading_pdf has shape {self.heading_pdf.shape}, expected "
                f"(n_windows, n_headings) = ({self.window_start.size}, {nh})"
            )
        if np.any(self.heading_pdf < 0) or not np.all(self.heading_pdf.sum(1) > 0):
            raise ValidationError("heading_pdf must be non-negative with positive mass per window")
        starts = self.window_start / self.interval_hours
        if (
            np.any(np.abs(starts - np.round(starts)) > 1e-9)
            or np.any(starts < -1e-9)
            or np.any(np.round(starts) + round(M) > self.n_intervals)
        ):
            raise ValidationError(
                "window_start must hold multiples of interval_hours with t_s + tau <= horizon"
            )
        if self.speed.shape != self.speed_weight.shape or self.speed.ndim != 1:
            raise ShapeError("speed and speed_weight must be 1-d arrays of the same length")
        if np.any(self.speed <= 0) or abs(self.speed_weight.sum() - 1) > 1e-9:
            raise ValidationError("speed nodes must be positive and speed_weight must sum to one")
        check_choice("detection_form", self.detection_form, DETECTION_FORMS, ConfigError)
        check_choice("coverage_model", self.coverage_model, COVERAGE_MODELS, ConfigError)

    # ------------------------------------------------------------ build
    @classmethod
    def from_scenario(cls, scenario: Scenario, seed: int | None = None) -> TargetModel:
        """Draw the heading model of a :class:`~adjointdoc.scenario.Scenario`.

        Notes
        -----
        Window starts are ``t_s = s * stride * Dt`` for every s with
        ``t_s + tau <= T`` (by default the stride is one window, so the windows
        tile the horizon and each interval's density enters exactly one window).
        The heading PDF of window s is a von Mises mixture

            f(theta, t_s) = sum_i a_i vM(theta; mu_i(t_s), kappa)

        with Dirichlet(1) proportions a_i drawn once, mu_i(0) uniform on the
        circle, and ``mu_i`` turning at the steady rate ``heading_turn_deg_per_hour``
        (taken at the middle of each window) plus a Gaussian random walk with step
        ``drift * sqrt(stride * Dt)`` between consecutive window starts. It is
        tabulated on the nodes and renormalised so that ``sum_j f dtheta = 1``.
        Speeds use Gauss-Legendre nodes on [Vmin, Vmax] with weights / (Vmax - Vmin).
        """
        rng = np.random.default_rng(scenario.seed if seed is None else seed)
        dt = scenario.interval_hours
        K, M, stride = scenario.n_intervals, scenario.window_intervals, scenario.window_stride
        starts = np.arange(0, K - M + 1, stride) * dt
        nh = scenario.n_headings
        heading = 2 * np.pi * np.arange(nh) / nh
        p = scenario.heading_modes
        amp = rng.dirichlet(np.ones(p))
        mu0 = rng.uniform(0, 2 * np.pi, size=p)
        steps = rng.normal(
            0.0,
            scenario.heading_drift_rad_per_sqrt_hour * np.sqrt(stride * dt),
            size=(starts.size, p),
        )
        steps[0] = 0.0
        turn = np.deg2rad(scenario.heading_turn_deg_per_hour) * (starts + 0.5 * M * dt)
        mu = mu0 + np.cumsum(steps, axis=0) + turn[:, None]
        # von Mises density exp(kappa cos(th - mu)) / (2 pi I0(kappa)), scaled I0 for stability
        kap = scenario.heading_kappa
        vm = np.exp(kap * (np.cos(heading[None, None] - mu[..., None]) - 1.0)) / (
            2 * np.pi * special.i0e(kap)
        )
        pdf = np.einsum("i,sij->sj", amp, vm)
        dth = 2 * np.pi / nh
        pdf /= pdf.sum(axis=1, keepdims=True) * dth
        xg, wg = np.polynomial.legendre.leggauss(scenario.n_speeds)
        vmin, vmax = scenario.speed_min_kmh, scenario.speed_max_kmh
        speed = 0.5 * (vmin + vmax) + 0.5 * (vmax - vmin) * xg
        return cls(
            n_agents=scenario.n_agents,
            sensor_range_km=scenario.sensor_range_km,
            gamma=scenario.gamma,
            window_hours=scenario.window_hours,
            interval_hours=dt,
            n_intervals=K,
            window_start=starts,
            heading=heading,
            heading_pdf=pdf,
            speed=speed,
            speed_weight=wg / wg.sum(),
            speed_min_kmh=vmin,
            speed_max_kmh=vmax,
            kernel_supersample=scenario.kernel_supersample,
            detection_form=scenario.detection_form,
            coverage_model=scenario.coverage_model,
        )

    # ------------------------------------------------------- properties
    @property
    def window_intervals(self) -> int:
        """Intervals per window M."""
        return int(round(self.window_hours / self.interval_hours))

    @property
    def n_windows(self) -> int:
        return self.window_start.size

    @property
    def window_index(self) -> np.ndarray:
        """First interval of each window, shape (n_windows,), int."""
        return np.round(self.window_start / self.interval_hours).astype(np.int64)

    @property
    def heading_weights(self) -> np.ndarray:
        """Heading weights ``pdf dtheta``, shape (n_windows, n_headings); rows sum to 1."""
        return self.heading_pdf / self.heading_pdf.sum(axis=1, keepdims=True)

    @property
    def window_weights(self) -> np.ndarray:
        """Weights of the window starts, shape (n_windows,): uniform."""
        return np.full(self.n_windows, 1.0 / self.n_windows)

    # ------------------------------------------------------ persistence
    def to_attrs(self) -> dict[str, Any]:
        """Scalar attributes for a Dataset (the counterpart of :meth:`to_dataset_vars`)."""
        return {
            "n_agents": self.n_agents,
            "sensor_range_km": self.sensor_range_km,
            "gamma": self.gamma,
            "window_hours": self.window_hours,
            "speed_min_kmh": self.speed_min_kmh,
            "speed_max_kmh": self.speed_max_kmh,
            "interval_hours": self.interval_hours,
            "n_intervals": self.n_intervals,
            "kernel_supersample": self.kernel_supersample,
            "detection_form": self.detection_form,
            "coverage_model": self.coverage_model,
        }

    def to_dataset_vars(self) -> dict[str, xr.Variable]:
        """The realised target model as xarray variables (coordinates included).

        Returns ``window_start`` (h), ``heading`` (rad), ``speed`` (km/h),
        ``heading_pdf`` on (window_start, heading) in 1/rad and ``speed_weight``
        on (speed). Assign them to a Dataset with ``ds.assign(...)`` or
        ``xr.Dataset(vars)``.
        """
        return {
            "window_start": xr.Variable(
                "window_start", self.window_start, {"units": "h", "long_name": "window start"}
            ),
            "heading": xr.Variable(
                "heading", self.heading, {"units": "rad", "long_name": "target heading"}
            ),
            "speed": xr.Variable(
                "speed", self.speed, {"units": "km h-1", "long_name": "target speed node"}
            ),
            "heading_pdf": xr.Variable(
                ("window_start", "heading"),
                self.heading_pdf,
                {"units": "rad-1", "long_name": "heading PDF at window start"},
            ),
            "speed_weight": xr.Variable(
                "speed", self.speed_weight, {"long_name": "speed quadrature weight"}
            ),
        }

    def to_dataset(self) -> xr.Dataset:
        """A Dataset holding only the target model (variables and attributes)."""
        return xr.Dataset(self.to_dataset_vars(), attrs=self.to_attrs())

    @classmethod
    def from_dataset(cls, ds: xr.Dataset) -> TargetModel:
        """Rebuild the model stored by :meth:`to_dataset_vars` and :meth:`to_attrs`.

        ``interval_hours`` and ``n_intervals`` fall back to the ``time``
        coordinate of ``ds`` when the attributes are missing.
        """
        need = ("heading_pdf", "speed_weight")
        missing = [v for v in need if v not in ds.variables]
        missing += [
            a
            for a in (
                "n_agents",
                "sensor_range_km",
                "gamma",
                "window_hours",
                "speed_min_kmh",
                "speed_max_kmh",
            )
            if a not in ds.attrs
        ]
        if missing:
            raise ConfigError(
                f"dataset lacks the target model entries {missing}; write it with "
                f"TargetModel.to_dataset_vars() and to_attrs()"
            )
        a = ds.attrs
        if "interval_hours" in a:
            dt = float(a["interval_hours"])
        elif "time" in ds.coords and ds.sizes["time"] > 1:
            dt = float(np.diff(ds["time"].values[:2])[0])
        else:
            raise ConfigError("dataset has neither an interval_hours attribute nor a time axis")
        if "n_intervals" in a:
            K = int(a["n_intervals"])
        elif "time" in ds.coords:
            K = int(round(float(ds["time"].values[-1] - ds["time"].values[0]) / dt))
        else:
            raise ConfigError("dataset has neither an n_intervals attribute nor a time axis")
        return cls(
            n_agents=int(a["n_agents"]),
            sensor_range_km=float(a["sensor_range_km"]),
            gamma=int(a["gamma"]),
            window_hours=float(a["window_hours"]),
            interval_hours=dt,
            n_intervals=K,
            window_start=ds["window_start"].values,
            heading=ds["heading"].values,
            heading_pdf=ds["heading_pdf"].values,
            speed=ds["speed"].values,
            speed_weight=ds["speed_weight"].values,
            speed_min_kmh=float(a["speed_min_kmh"]),
            speed_max_kmh=float(a["speed_max_kmh"]),
            kernel_supersample=int(a.get("kernel_supersample", 6)),
            detection_form=str(a.get("detection_form", "poisson")),
            coverage_model=str(a.get("coverage_model", "distinct")),
        )

    # ------------------------------------------------------------ sample
    def sample(
        self, n: int, rng: np.random.Generator, region: tuple[float, float] | Grid | None = None,
        land: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """Draw ``n`` target tracks from the continuous law the quadrature discretises.

        Parameters
        ----------
        n : int
        rng : numpy.random.Generator
        region : Grid or (Lx, Ly)
            The region A; x0 is uniform on it.
        land : ndarray of bool, shape (ny, nx), optional
            True on land cells of ``region`` (then a Grid). The targets are drawn
            from the law conditioned on tracks that stay at sea over the window:
            t_s, theta and V as without land, then x0 uniform on A and redrawn
            until the track enters no land cell
            (:func:`draw_starts_at_sea`, which refuses
            an acceptance below 1e-3).

        Returns
        -------
        dict
            ``t_start`` (n,) h, ``x0`` (n, 2) km, ``theta`` (n,) rad in [0, 2 pi),
            ``speed`` (n,) km/h.

        Notes
        -----
        t_s is uniform on the window starts; theta is drawn from the tabulated
        heading PDF read as piecewise constant on the node cells
        ``[theta_j - dtheta/2, theta_j + dtheta/2)`` (node j chosen with weight
        ``pdf dtheta``, then a uniform jitter), which is the law whose midpoint
        quadrature the model uses; V is uniform on [Vmin, Vmax] and x0 is
        uniform on A. The quadrature (cell-centre x0, Gauss-Legendre V, node
        theta) converges to expectations under this law. With land, x0 is
        uniform on the starts whose track stays at sea given t_s, theta and V,
        the law whose quadrature :class:`~adjointdoc.detection.land.SeaStarts`
        weights.
        """
        if region is None:
            raise ValidationError("sample needs region=(Lx, Ly) or a Grid to draw x0 uniformly")
        if land is not None and not isinstance(region, Grid):
            raise ValidationError("sample with land needs region=Grid: the grid whose cells "
                                  "the land mask marks")
        Lx, Ly = (region.Lx, region.Ly) if isinstance(region, Grid) else region
        s = rng.integers(0, self.n_windows, size=n)
        cdf = np.cumsum(self.heading_weights, axis=1)
        j = np.minimum((cdf[s] < rng.random(n)[:, None]).sum(axis=1), self.heading.size - 1)
        dth = 2 * np.pi / self.heading.size
        theta = np.mod(self.heading[j] + (rng.random(n) - 0.5) * dth, 2 * np.pi)
        if land is not None:
            speed = rng.uniform(self.speed_min_kmh, self.speed_max_kmh, n)
            x0 = draw_starts_at_sea(theta, speed, self.window_hours, rng, region, land)
            return {"t_start": self.window_start[s], "x0": x0, "theta": theta, "speed": speed}
        return {
            "t_start": self.window_start[s],
            "x0": np.stack([rng.uniform(0, Lx, n), rng.uniform(0, Ly, n)], axis=1),
            "theta": theta,
            "speed": rng.uniform(self.speed_min_kmh, self.speed_max_kmh, n),
        }
