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
from scipy import special

from adjointdoc.choices import COVERAGE_MODELS, DETECTION_FORMS, check_choice
from adjointdoc.detection.kernels import piece_kernels
from adjointdoc.detection.land import draw_starts_at_sea
from adjointdoc.errors import ConfigError, ShapeError, ValidationError
from adjointdoc.grid import Grid

if TYPE_CHECKING:  # pragma: no cover
    import xarray as xr

    from adjointdoc.scenario import Scenario

__all__ = ["TargetModel"]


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
        import xarray as xr  # lazy: only the dataset round trip needs xarray (~0.3 s)

        return {
            "window_start": xr.Variable(
                "window_start", self.window_start, {"units": "h", "long_name": "window start"}
            ),
            "heading": xr.Variable(
                "heading", self.heading, {"units": "rad", "long_name": "target heading"}
            ),
            "speed": xr.Variable(
                "speed", self.speed, {"units": "km/h", "long_name": "target speed node"}
            ),
            "heading_pdf": xr.Variable(
                ("window_start", "heading"),
                self.heading_pdf,
                {"units": "1/rad", "long_name": "heading PDF at window start"},
            ),
            "speed_weight": xr.Variable(
                "speed", self.speed_weight, {"long_name": "speed quadrature weight"}
            ),
        }

    def to_dataset(self) -> xr.Dataset:
        """A Dataset holding only the target model (variables and attributes)."""
        import xarray as xr  # lazy: only the dataset round trip needs xarray (~0.3 s)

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
            (:func:`adjointdoc.detection.land.draw_starts_at_sea`, which refuses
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

    # ----------------------------------------------------------- kernels
    def kernels(self, grid: Grid, i_heading: int, i_speed: int) -> tuple[np.ndarray, tuple]:
        """Piece kernels ``K_{theta,V,m}`` of one heading and speed node on ``grid``.

        See :func:`adjointdoc.detection.kernels.piece_kernels`.
        """
        return piece_kernels(self, grid, i_heading, i_speed)
