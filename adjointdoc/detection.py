"""Cooperative track-detection probability P_t (paper eqs. 26-29) and its derivative.

A target appears at a window start ``t_s`` at ``x0`` (uniform in the region A),
moves in a straight line at speed ``V`` and heading ``theta`` and is observed for
``tau`` hours, i.e. over the ``M = tau / Dt`` control intervals ``s .. s+M-1``. A
sensor within ``r`` of the target detects it; a track is detected when at least
``gamma`` distinct sensors detect it.

The detection region of the track is the stadium of half-width ``r`` around the
segment ``x0 + [0, V tau] e_theta``. It is split by the lines perpendicular to
the track at the interval boundaries into ``M`` pieces; piece ``m`` is what the
sensors present during interval ``s + m`` can detect (piece 0 keeps the rear cap
and piece ``M - 1`` the front cap). The coverage factor (28) is

    c(s, x0, theta, V) = sum_m sum_x phi_{s+m}(x) K_{theta,V,m}(x - x0) dA,

where ``K_{theta,V,m}`` is the fraction of each cell (sampled on a regular
``S x S`` sub-grid) lying in piece ``m``. This is a sum of cross-correlations,
evaluated with zero-padded real FFTs; the derivative is the transposed sum of
convolutions with the same kernel spectra.

Public entry points: :class:`TargetModel`, :func:`coverage`,
:func:`direct_coverage`, :func:`detection_function`, :func:`probability`,
:func:`probability_and_derivative`, :class:`TrackDetectionObjective` and
:func:`evaluate_dataset` (also ``python -m adjointdoc.detection FILE.nc``).
"""

from __future__ import annotations

import argparse
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import numba
import numpy as np
import scipy.fft as sfft
from scipy import special

from adjointdoc._kernels import detection as kd
from adjointdoc.choices import DETECTION_FORMS, PRECISIONS
from adjointdoc.errors import ConfigError, ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.objectives import Objective
from adjointdoc.solution_check import validate_solution

if TYPE_CHECKING:  # pragma: no cover
    import xarray as xr

    from adjointdoc.scenario import Scenario

__all__ = [
    "TargetModel",
    "coverage",
    "direct_coverage",
    "detection_function",
    "subcell_points",
    "probability",
    "probability_and_derivative",
    "TrackDetectionObjective",
    "evaluate_dataset",
    "main",
]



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

    Notes
    -----
    The expectation of (29) is the quadrature

        P_t = sum_s w_s sum_j w_sj sum_v w_v (1 / n_cells) sum_{x0} F(c(s, x0, theta_j, V_v))

    with ``w_s = 1 / n_windows`` (t_s uniform on the window starts),
    ``w_sj = heading_pdf[s, j] dtheta`` and x0 on the cell centres (uniform in A).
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
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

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
        if self.detection_form not in DETECTION_FORMS:
            raise ConfigError(
                f"detection_form={self.detection_form!r} is not one of {list(DETECTION_FORMS)}"
            )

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
        """Scalar attributes for a Dataset (issue item 6)."""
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
        }

    def to_dataset_vars(self) -> dict[str, xr.Variable]:
        """The realised target model as xarray variables (coordinates included).

        Returns ``window_start`` (h), ``heading`` (rad), ``speed`` (km/h),
        ``heading_pdf`` on (window_start, heading) in 1/rad and ``speed_weight``
        on (speed). Assign them to a Dataset with ``ds.assign(...)`` or
        ``xr.Dataset(vars)``.
        """
        import xarray as xr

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
        import xarray as xr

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
        )

    # ------------------------------------------------------------ sample
    def sample(
        self, n: int, rng: np.random.Generator, region: tuple[float, float] | Grid | None = None
    ) -> dict[str, np.ndarray]:
        """Draw ``n`` target tracks from the continuous law the quadrature discretises.

        Parameters
        ----------
        n : int
        rng : numpy.random.Generator
        region : Grid or (Lx, Ly)
            The region A; x0 is uniform on it.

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
        theta) converges to expectations under this law.
        """
        if region is None:
            raise ValidationError("sample needs region=(Lx, Ly) or a Grid to draw x0 uniformly")
        Lx, Ly = (region.Lx, region.Ly) if isinstance(region, Grid) else region
        s = rng.integers(0, self.n_windows, size=n)
        cdf = np.cumsum(self.heading_weights, axis=1)
        j = np.minimum((cdf[s] < rng.random(n)[:, None]).sum(axis=1), self.heading.size - 1)
        dth = 2 * np.pi / self.heading.size
        theta = np.mod(self.heading[j] + (rng.random(n) - 0.5) * dth, 2 * np.pi)
        return {
            "t_start": self.window_start[s],
            "x0": np.stack([rng.uniform(0, Lx, n), rng.uniform(0, Ly, n)], axis=1),
            "theta": theta,
            "speed": rng.uniform(self.speed_min_kmh, self.speed_max_kmh, n),
        }

    # ----------------------------------------------------------- kernels
    def kernels(self, grid: Grid, i_heading: int, i_speed: int) -> tuple[np.ndarray, tuple]:
        """Piece kernels ``K_{theta,V,m}`` of one heading and speed node.

        Returns
        -------
        K : ndarray, shape (M, by, bx)
            Fraction of the cell at offset ``(oy + j, ox + i)`` cells from x0
            lying in piece m.
        origin : (int, int)
            Cell offset ``(oy, ox)`` of ``K[:, 0, 0]``.

        Notes
        -----
        Headings ``j >= n_headings / 2`` are the point reflections of heading
        ``j - n_headings / 2`` (``K_{theta+pi,m}(d) = K_{theta,m}(-d)``, exact for
        the stadium and for the symmetric sub-sample pattern).
        """
        nh = self.heading.size
        if i_heading >= nh // 2:
            K, (oy, ox) = self.kernels(grid, i_heading - nh // 2, i_speed)
            by, bx = K.shape[1:]
            return K[:, ::-1, ::-1].copy(), (-(oy + by - 1), -(ox + bx - 1))
        return _piece_kernels(
            float(self.heading[i_heading]),
            float(self.speed[i_speed]),
            self.sensor_range_km,
            self.interval_hours,
            self.window_intervals,
            grid.dx,
            grid.dy,
            self.kernel_supersample,
        )

    def _spectra(self, grid: Grid) -> _KernelSpectra:
        key = (grid.nx, grid.ny, grid.Lx, grid.Ly)
        if key not in self._cache:
            # one set per grid; a new grid (refinement study) adds a set
            self._cache[key] = _KernelSpectra(self, grid)
        return self._cache[key]


@lru_cache(maxsize=16)
def subcell_points(S: int) -> tuple[np.ndarray, np.ndarray]:
    """Sub-sample pattern of one cell: ``S*S`` jittered points, point-symmetric.

    Returns
    -------
    u, v : ndarray, shape (S*S,)
        Offsets from the cell centre in units of dx and dy, in (-1/2, 1/2).

    Notes
    -----
    The cell is split into ``S x S`` sub-cells; each sub-cell of the first half
    (row-major) gets one point uniformly at random (fixed seed), and the
    opposite sub-cell its reflection ``(u, v) -> (-u, -v)`` (the centre sub-cell
    of an odd S keeps its centre). The symmetry makes the kernels of opposite
    headings exact reflections of each other. A regular tensor pattern would
    alias straight stadium edges at 0, 45 and 90 degrees (errors of 2% at
    r = 2 dx); jittering turns that bias into a small random error that
    averages out along an edge.
    """
    n = S * S
    rng = np.random.default_rng(20240611 + S)
    cu = (np.arange(n) % S + 0.5) / S - 0.5
    cv = (np.arange(n) // S + 0.5) / S - 0.5
    ju = (rng.random(n) - 0.5) / S
    jv = (rng.random(n) - 0.5) / S
    half = np.arange(n) < n // 2
    ju[~half] = -ju[::-1][~half]
    jv[~half] = -jv[::-1][~half]
    if n % 2:
        ju[n // 2] = jv[n // 2] = 0.0
    return cu + ju, cv + jv


def _piece_kernels(theta, V, r, dt, M, dx, dy, S):
    """Rasterise the M stadium pieces on the cell offsets (see TargetModel.kernels)."""
    c, s = np.cos(theta), np.sin(theta)
    L = V * dt * M
    ex, ey = L * c, L * s
    lo_x, hi_x = min(0.0, ex) - r, max(0.0, ex) + r
    lo_y, hi_y = min(0.0, ey) - r, max(0.0, ey) + r
    ix = np.arange(int(np.floor(lo_x / dx + 0.5)), int(np.ceil(hi_x / dx - 0.5)) + 1)
    iy = np.arange(int(np.floor(lo_y / dy + 0.5)), int(np.ceil(hi_y / dy - 0.5)) + 1)
    su, sv = subcell_points(S)
    X = (ix[None, :, None] + su[None, None, :]) * dx  # (1, bx, n)
    Y = (iy[:, None, None] + sv[None, None, :]) * dy  # (by, 1, n)
    a = Y * s + X * c
    b = Y * c - X * s
    inside = (a - np.clip(a, 0.0, L)) ** 2 + b**2 <= r * r
    piece = np.clip(np.floor(a / (V * dt)), 0, M - 1).astype(np.int64)
    by, bx, n = iy.size, ix.size, su.size
    cell = np.broadcast_to(
        (np.arange(by)[:, None] * bx + np.arange(bx)[None, :])[..., None], (by, bx, n)
    )
    key = piece * (by * bx) + cell
    counts = np.bincount(key[inside], minlength=M * by * bx).astype(float)
    return counts.reshape(M, by, bx) / n, (int(iy[0]), int(ix[0]))


class _KernelSpectra:
    """Zero-padded real FFTs of the piece kernels for one (model, grid) pair.

    Attributes
    ----------
    shape : (int, int)
        Padded FFT size ``(Py, Px)``.
    re, im : ndarray, shape (n_headings // 2, n_speeds, M, Py * (Px // 2 + 1))
        Real and imaginary planes of the piece spectra of the headings
        ``j < n_headings / 2``; the opposite heading's spectrum is the complex
        conjugate (a real kernel reflected through the origin of the periodic
        padded domain). Planes, not complex numbers, because the compiled
        frequency loops vectorise on contiguous real rows.
    """

    def __init__(self, model: TargetModel, grid: Grid):
        nh, nv, M = model.heading.size, model.speed.size, model.window_intervals
        raw = {(j, v): model.kernels(grid, j, v) for j in range(nh // 2) for v in range(nv)}
        # Circular correlation is exact for |offset| < n when P >= n + max|offset|.
        ext_y = ext_x = 0
        for K, (oy, ox) in raw.values():
            by, bx = K.shape[1:]
            ext_y = max(ext_y, min(grid.ny - 1, max(-oy, oy + by - 1)))
            ext_x = max(ext_x, min(grid.nx - 1, max(-ox, ox + bx - 1)))
        self.shape = (
            sfft.next_fast_len(grid.ny + ext_y, real=True),
            sfft.next_fast_len(grid.nx + ext_x, real=True),
        )
        Py, Px = self.shape
        F = Py * (Px // 2 + 1)
        self.re = np.empty((nh // 2, nv, M, F))
        self.im = np.empty((nh // 2, nv, M, F))
        pad = np.zeros((M, Py, Px))
        for (j, v), (K, (oy, ox)) in raw.items():
            pad[:] = 0.0
            _place(pad, K, oy, ox, grid.ny, grid.nx)
            spec = sfft.rfft2(pad, workers=1).reshape(M, F)
            self.re[j, v] = spec.real
            self.im[j, v] = spec.imag
        self._planes: dict[tuple[bool, str], tuple[np.ndarray, np.ndarray]] = {}

    def planes(self, static: bool, precision: str) -> tuple[np.ndarray, np.ndarray]:
        """The (re, im) planes a sweep runs on, cached per (static, precision).

        ``static`` gives the spectra of the whole stadia ``sum_m K_m``, shape
        (n_headings // 2, n_speeds, 1, F): a static density meets the same
        kernel in every interval of a window, so its coverage is one
        correlation with the summed pieces. ``precision="single"`` gives float32
        copies (summed in float64 first).
        """
        key = (static, precision)
        if key not in self._planes:
            re, im = self.re, self.im
            if static:
                re, im = re.sum(axis=2, keepdims=True), im.sum(axis=2, keepdims=True)
            if precision == "single":
                re, im = re.astype(np.float32), im.astype(np.float32)
            self._planes[key] = (re, im)
        return self._planes[key]


def _place(pad: np.ndarray, K: np.ndarray, oy: int, ox: int, ny: int, nx: int) -> None:
    """Write kernel offsets d (clipped to |d| < n) at index d mod P of ``pad``."""
    Py, Px = pad.shape[-2:]
    by, bx = K.shape[1:]
    jy = np.arange(by) + oy
    jx = np.arange(bx) + ox
    ky, kx = np.abs(jy) < ny, np.abs(jx) < nx
    sub = K[:, ky][:, :, kx]
    pad[:, (jy[ky] % Py)[:, None], (jx[kx] % Px)[None, :]] += sub


# ============================================================ padded FFTs
# The densities and the gradient weights live on the first ny x nx cells of the
# padded Py x Px domain, and only those cells of the correlations are used. A 2-D
# transform is two passes of 1-D transforms; the x pass runs on the ny live rows
# only (forward) or produces the ny wanted rows only (inverse), which skips about
# half of that pass. The padding is done into reused buffers, because scipy's own
# zero-padding allocates and fills a fresh array on every call.
def _rfft_rows_into(x: np.ndarray, Y: np.ndarray, workers: int) -> np.ndarray:
    """Spectra ``rfft2`` of real rows x (..., ny, Px), zero beyond the live columns,
    written into Y (..., Py, Px // 2 + 1), which is returned."""
    ny = x.shape[-2]
    Y[..., :ny, :] = sfft.rfft(x, axis=-1, workers=workers)
    Y[..., ny:, :] = 0.0
    return sfft.fft(Y, axis=-2, overwrite_x=True, workers=workers)


def _irfft_rows(Y: np.ndarray, Px: int, ny: int, workers: int) -> np.ndarray:
    """The first ny rows (..., ny, Px) of ``irfft2`` of spectra Y; overwrites Y."""
    Y = sfft.ifft(Y, axis=-2, overwrite_x=True, workers=workers)
    return sfft.irfft(Y[..., :ny, :], n=Px, axis=-1, workers=workers)


@contextmanager
def _threads(workers: int):
    """Run the compiled loops on ``workers`` threads (the parallel twins), then restore."""
    n = max(1, min(int(workers), numba.config.NUMBA_NUM_THREADS))
    if n == 1:
        yield kd.correlate, kd.convolve
        return
    before = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield kd.correlate_parallel, kd.convolve_parallel
    finally:
        numba.set_num_threads(before)


# ================================================= detection function F
def detection_function(
    c: np.ndarray, n_agents: int, gamma: int, form: str = "poisson"
) -> tuple[np.ndarray, np.ndarray]:
    """Track-detection probability of a coverage factor and its derivative.

    Parameters
    ----------
    c : ndarray
        Coverage factor (probability that one sensor detects the track).
    n_agents, gamma : int
    form : {"poisson", "binomial"}

    Returns
    -------
    F, dF_dc : ndarray, shape of ``c``

    Notes
    -----
    Poisson (29): ``F = 1 - e^{-Nc} sum_{z<gamma} (Nc)^z / z! = P(gamma, Nc)``
    (regularised lower incomplete gamma), ``dF/dc = N e^{-Nc} (Nc)^{gamma-1} /
    (gamma-1)!``.

    Binomial: ``F = P(Bin(N, c) >= gamma) = I_c(gamma, N - gamma + 1)``,
    ``dF/dc = N binom.pmf(gamma - 1; N - 1, c)``. c is clipped to [0, 1]
    (a density that follows the target can push the summed coverage above one);
    the derivative is zero where clipping is active.
    """
    c = np.asarray(c, dtype=float)
    N, g = int(n_agents), int(gamma)
    if form == "poisson":
        lam = N * np.maximum(c, 0.0)
        F = special.gammainc(g, lam)
        dF = N * np.exp(special.xlogy(g - 1, lam) - lam - special.gammaln(g))
        return F, np.where(c >= 0, dF, 0.0)
    if form == "binomial":
        p = np.clip(c, 0.0, 1.0)
        F = special.betainc(g, N - g + 1, p) if g <= N else np.zeros_like(p)
        logpmf = (
            special.gammaln(N)
            - special.gammaln(g)
            - special.gammaln(N - g + 1)
            + special.xlogy(g - 1, p)
            + special.xlog1py(N - g, -p)
        )
        dF = N * np.exp(logpmf)
        return F, np.where((c >= 0) & (c <= 1), dF, 0.0)
    raise ConfigError(f"detection form {form!r} is not one of {list(DETECTION_FORMS)}")


# ========================================================== coverage
def _density_series(phi_k: np.ndarray, model: TargetModel, grid: Grid) -> tuple[np.ndarray, bool]:
    arr = np.asarray(phi_k)
    if arr.ndim == 2:
        grid.check_field("phi_k", arr)
        return arr, True
    return grid.check_field("phi_k", arr, lead=(model.n_intervals,)), False


def _check_precision(precision: str) -> None:
    if precision not in PRECISIONS:
        raise ConfigError(
            f"precision={precision!r} is not one of {list(PRECISIONS)}; use 'double' "
            f"(exact to round-off) or 'single' (float32 transforms, relative error < 1e-6)"
        )


def _series(phi_k: np.ndarray, model: TargetModel, grid: Grid, precision: str):
    """The density series and spectra the sweep runs on, and whether phi is static.

    A static density meets the same kernel in all M intervals of every window, so
    its coverage is one correlation with the whole stadium, the same for every
    window: one interval against the summed spectra, with one window start.
    """
    _check_precision(precision)
    phi, static = _density_series(phi_k, model, grid)
    ks = model._spectra(grid)
    re, im = ks.planes(static, precision)
    if static:
        return phi[None], re, im, np.zeros(1, dtype=np.int64), ks.shape, True
    return phi, re, im, model.window_index, ks.shape, False


_BATCH_BYTES = 1 << 22  # spectra transformed together: small enough to stay in cache


def _coverage_chunks(series, re, im, starts, shape, workers, correlate):
    """Yield ``(j0, j1, C)``: the coverage spectra of heading pairs ``j0 <= j < j1``.

    ``C`` has shape (j1 - j0, 2, n_speeds, n_windows, F): the spectra of the
    correlation sums ``c / dA`` of heading j (index 1 = 0) and of its opposite
    ``j + n/2`` (index 1 = 1). The buffer is reused by the next chunk and is at
    most the size of the density spectra, so memory stays O(K grid) whatever the
    number of headings and speeds.
    """
    Kt, ny, nx = series.shape
    J, V, _, F = re.shape
    W = starts.size
    Py, Px = shape
    real = re.dtype
    cplx = np.result_type(real, 1j)
    x = np.zeros((Kt, ny, Px), dtype=real)
    x[..., :nx] = series
    Phi = _rfft_rows_into(x, np.empty((Kt, Py, Px // 2 + 1), dtype=cplx), workers)
    del x
    pr, pi = np.empty((Kt, F), dtype=real), np.empty((Kt, F), dtype=real)
    kd.split(Phi, pr, pi)
    del Phi
    nj = max(1, min(J, Kt // (2 * V * W)))
    buf = np.empty((nj, 2, V, W, F), dtype=cplx)
    for j0 in range(0, J, nj):
        j1 = min(J, j0 + nj)
        C = buf[: j1 - j0]
        correlate(pr, pi, re[j0:j1], im[j0:j1], starts, C)
        yield j0, j1, C


def _row_batches(C, shape, ny, workers):
    """Yield ``(r0, r1, corr, Cb)`` over batches of the rows of a chunk's spectra.

    ``corr`` (r1 - r0, ny, Px) holds the correlation sums of rows ``r0 .. r1-1``
    of ``C`` flattened to (rows, F) (valid in the first nx columns); ``Cb`` is
    the batch's slice of C (Py, Px // 2 + 1 per row), overwritten by the
    inverse transform and free for the forward transform of the gradient
    weights. Batching keeps every intermediate of the transforms in cache.
    """
    Py, Px = shape
    R = C.size // (Py * (Px // 2 + 1))
    rows = C.reshape(R, Py, Px // 2 + 1)
    nb = max(1, _BATCH_BYTES // rows[0].nbytes)
    for r0 in range(0, R, nb):
        r1 = min(R, r0 + nb)
        yield r0, r1, _irfft_rows(rows[r0:r1], Px, ny, workers), rows[r0:r1]


def coverage(
    phi_k: np.ndarray,
    model: TargetModel,
    grid: Grid,
    workers: int = 1,
    precision: str = "double",
) -> np.ndarray:
    """Coverage factors by FFT for every window, heading, speed and start cell.

    Parameters
    ----------
    phi_k : ndarray, shape (K, ny, nx) or (ny, nx)
        Density on each control interval (or a static density).
    model : TargetModel
    grid : Grid
    workers : int
        Threads of scipy.fft and of the compiled frequency loops.
    precision : {"double", "single"}
        Arithmetic of the transforms and frequency loops, see :func:`probability`.

    Returns
    -------
    ndarray, shape (n_windows, n_headings, n_speeds, ny, nx)
        ``c(s, x0, theta_j, V_v)`` with x0 at each cell centre.

    Notes
    -----
    ``c = dA sum_m IFFT( FFT(phi_{s+m}) conj(FFT(K_m)) )`` on a zero-padded
    periodic domain of size ``P >= n + max|offset|``, which makes the circular
    correlation equal the linear one for every start cell.
    """
    series, re, im, starts, shape, static = _series(phi_k, model, grid, precision)
    nh2 = model.heading.size // 2
    W = starts.size
    out = np.empty((W, 2 * nh2, model.speed.size, *grid.shape))
    with _threads(workers) as (correlate, _):
        for j0, j1, C in _coverage_chunks(series, re, im, starts, shape, workers, correlate):
            corr = np.empty((C.size // C.shape[-1], *grid.shape))
            for r0, r1, cb, _ in _row_batches(C, shape, grid.ny, workers):
                corr[r0:r1] = cb[..., : grid.nx]
            corr = corr.reshape(j1 - j0, 2, model.speed.size, W, *grid.shape)
            for h in (0, 1):
                # (j, v, w, y, x) -> (w, j, v, y, x)
                out[:, j0 + h * nh2 : j1 + h * nh2] = corr[:, h].transpose(2, 0, 1, 3, 4)
    out *= grid.cell_area
    if static:  # the same coverage in every window
        out = np.repeat(out, model.n_windows, axis=0)
    return out


def direct_coverage(phi_k: np.ndarray, model: TargetModel, grid: Grid) -> np.ndarray:
    """Direct-summation twin of :func:`coverage` (loops; small grids only).

    Returns the same array, shape (n_windows, n_headings, n_speeds, ny, nx),
    computed as ``dA sum_m sum_{offsets d} phi_{s+m}(x0 + d) K_m(d)`` with the
    offsets falling outside the grid skipped.
    """
    phi, static = _density_series(phi_k, model, grid)
    if static:
        phi = np.broadcast_to(phi, (model.n_intervals, *grid.shape))
    ny, nx = grid.shape
    nh, nv = model.heading.size, model.speed.size
    out = np.zeros((model.n_windows, nh, nv, ny, nx))
    for jh in range(nh):
        for v in range(nv):
            K, (oy, ox) = model.kernels(grid, jh, v)
            by, bx = K.shape[1:]
            for w, s0 in enumerate(model.window_index):
                for y0 in range(ny):
                    for x0 in range(nx):
                        total = 0.0
                        for m in range(K.shape[0]):
                            for a in range(by):
                                yy = y0 + oy + a
                                if yy < 0 or yy >= ny:
                                    continue
                                for b in range(bx):
                                    xx = x0 + ox + b
                                    if 0 <= xx < nx and K[m, a, b] != 0.0:
                                        total += phi[s0 + m, yy, xx] * K[m, a, b]
                        out[w, jh, v, y0, x0] = total * grid.cell_area
    return out


# ======================================================= probability
def _quadrature_weights(model: TargetModel, grid: Grid) -> np.ndarray:
    """w[s, j, v] / n_cells, shape (n_windows, n_headings, n_speeds)."""
    return (
        model.window_weights[:, None, None]
        * model.heading_weights[:, :, None]
        * model.speed_weight[None, None, :]
        / (grid.nx * grid.ny)
    )


def _static_weights(model: TargetModel, grid: Grid) -> np.ndarray:
    """Weights of the static path, shape (1, n_headings, n_speeds).

    A static density has the same coverage in every window, so the window sum
    folds into the heading weights averaged over the windows,
    ``sum_s w_s w_sj``.
    """
    return _quadrature_weights(model, grid).sum(axis=0, keepdims=True)


def probability(
    phi_k: np.ndarray,
    model: TargetModel,
    grid: Grid,
    form: str | None = None,
    workers: int = 1,
    precision: str = "double",
) -> float:
    """Track-detection probability P_t of a density series.

    Parameters
    ----------
    phi_k : ndarray, shape (K, ny, nx) or (ny, nx)
        Density on each control interval (``phi[:K]`` in the objective
        convention) or a static density.
    model : TargetModel
    grid : Grid
    form : {"poisson", "binomial"}, optional
        Defaults to ``model.detection_form``.
    workers : int
        Threads of scipy.fft and of the compiled frequency loops.
    precision : {"double", "single"}
        ``"double"`` is exact to round-off. ``"single"`` runs the transforms
        and frequency loops in float32 (the sums over cells and the final
        gradient transform stay float64): faster, with a relative error of
        P_t and of its derivative below 1e-6.

    Returns
    -------
    float

    Notes
    -----
    ``P_t = sum_{s,j,v} w_s w_sj w_v mean_{x0} F(c(s, x0, theta_j, V_v))``, see
    :class:`TargetModel` and :func:`detection_function`. A 2-D (static) density
    has the same coverage in every window, so it is evaluated on one window with
    the whole-stadium kernels and the heading weights summed over the windows.
    """
    form = form or model.detection_form
    return _evaluate(phi_k, model, grid, form, workers, False, precision)[0]


def probability_and_derivative(
    phi_k: np.ndarray,
    model: TargetModel,
    grid: Grid,
    form: str | None = None,
    workers: int = 1,
    precision: str = "double",
) -> tuple[float, np.ndarray]:
    """P_t and its exact derivative with respect to every density entry.

    Parameters
    ----------
    phi_k : ndarray, shape (K, ny, nx) or (ny, nx)
    model : TargetModel
    grid : Grid
    form : {"poisson", "binomial"}, optional
    workers : int
    precision : {"double", "single"}
        See :func:`probability`.

    Returns
    -------
    P : float
    dP_dphi : ndarray, shape of ``phi_k``
        Euclidean derivative ``dP/dphi_k(x)`` (no division by cell area); for a
        static density, the sum over k.

    Notes
    -----
    With ``g(s,j,v,x0) = w_sjv F'(c) dA`` the derivative is the transposed sum

        dP/dphi_k(x) = sum_{(s,m): s+m=k} sum_{j,v} sum_{x0} g(s,j,v,x0) K_{j,v,m}(x - x0),

    evaluated as ``IFFT( sum FFT(g) FFT(K_m) )``: one forward FFT per
    (s, j, v), one inverse FFT per interval k. For a static density the same
    holds with one window and the whole-stadium kernels, which gives the sum
    over k directly.
    """
    form = form or model.detection_form
    return _evaluate(phi_k, model, grid, form, workers, True, precision)


def _evaluate(phi_k, model, grid, form, workers, want_grad, precision="double"):
    """Forward sweep over chunks of heading pairs and, if ``want_grad``, the transposed sweep."""
    if form not in DETECTION_FORMS:
        raise ConfigError(f"detection form {form!r} is not one of {list(DETECTION_FORMS)}")
    series, re, im, starts, shape, static = _series(phi_k, model, grid, precision)
    w = _static_weights(model, grid) if static else _quadrature_weights(model, grid)
    Kt, F = series.shape[0], re.shape[-1]
    Py, Px = shape
    ny, nx = grid.shape
    nh2 = model.heading.size // 2
    coef, dA = model.n_agents * grid.cell_area, grid.cell_area
    if want_grad:
        grad_hat = np.zeros((Kt, F), dtype=np.complex128)
    P = 0.0
    with _threads(workers) as (correlate, convolve):
        for j0, j1, C in _coverage_chunks(series, re, im, starts, shape, workers, correlate):
            # weight of row (j, h, v, w): w[w, j0 + j + h n/2, v]
            wc = np.stack([w[:, j0:j1], w[:, j0 + nh2 : j1 + nh2]], axis=1)  # (W, 2, nj, V)
            wc = np.ascontiguousarray(wc.transpose(2, 1, 3, 0)).reshape(-1)
            for r0, r1, rows, Cb in _row_batches(C, shape, ny, workers):
                wr = wc[r0:r1]
                if form == "poisson":
                    e = np.multiply(rows[..., :nx], -coef)
                    np.exp(e, out=e)
                    P += kd.poisson_terms(rows, e, coef, model.gamma, wr)
                else:
                    F_, dFc = detection_function(rows[..., :nx] * dA, model.n_agents,
                                                 model.gamma, form)
                    P += float(np.einsum("r,ryx->", wr, F_))
                    rows[..., :nx] = (wr * dA)[:, None, None] * dFc
                    rows[..., nx:] = 0.0
                if want_grad:
                    _rfft_rows_into(rows, Cb, workers)
            if want_grad:
                convolve(C, re[j0:j1], im[j0:j1], starts, grad_hat)
    if not want_grad:
        return P, None
    grad_hat = grad_hat.reshape(Kt, Py, Px // 2 + 1)
    dP = np.ascontiguousarray(_irfft_rows(grad_hat, Px, ny, workers)[..., :nx])
    return P, (dP[0] if static else dP)


# ========================================================= objective
class TrackDetectionObjective(Objective):
    """``J = -P_t`` of the density path, for the adjoint solvers.

    Parameters
    ----------
    model : TargetModel
    form : {"poisson", "binomial"}, optional
        Defaults to ``model.detection_form``.
    workers : int
        Threads of scipy.fft and of the compiled frequency loops.
    precision : {"double", "single"}
        See :func:`probability`.

    Notes
    -----
    With the path convention of :mod:`adjointdoc.objectives`, the density of
    interval k is the left endpoint ``phi[k]``, k < K, so ``dJ/dphi[:K] =
    -dP/dphi_k`` and ``dJ/dphi[K] = 0``; the term does not depend on u.
    """

    name = "track_detection"

    def __init__(self, model: TargetModel, form: str | None = None, workers: int = 1,
                 precision: str = "double"):
        form = form or model.detection_form
        if form not in DETECTION_FORMS:
            raise ConfigError(f"detection form {form!r} is not one of {list(DETECTION_FORMS)}")
        _check_precision(precision)
        self.model, self.form, self.workers = model, form, int(workers)
        self.precision = precision

    def _check(self, phi, problem):
        K = self.model.n_intervals
        if problem.n_intervals != K or abs(problem.interval - self.model.interval_hours) > 1e-12:
            raise ValidationError(
                f"problem has {problem.n_intervals} intervals of {problem.interval} h but the "
                f"target model expects {K} of {self.model.interval_hours} h; build the "
                f"TargetModel from the same scenario"
            )
        return problem.grid.check_field("phi", phi, lead=(K + 1,))

    def value(self, phi, u, problem):
        phi = self._check(phi, problem)
        K = self.model.n_intervals
        return -probability(phi[:K], self.model, problem.grid, self.form, self.workers,
                            self.precision)

    def derivative(self, phi, u, problem):
        return self.value_and_derivative(phi, u, problem)[1:]

    def value_and_derivative(self, phi, u, problem):
        phi = self._check(phi, problem)
        K = self.model.n_intervals
        P, dP = probability_and_derivative(
            phi[:K], self.model, problem.grid, self.form, self.workers, self.precision
        )
        g = np.zeros_like(phi)
        g[:K] = -dP
        return -P, g, None

    def describe(self):
        return {"name": self.name, "form": self.form, "precision": self.precision,
                **self.model.to_attrs()}


# ========================================================== datasets
def _grid_from_dataset(ds: xr.Dataset) -> Grid:
    x, y = ds["x"].values, ds["y"].values
    dx, dy = float(x[1] - x[0]), float(y[1] - y[0])
    Lx = float(ds.attrs.get("Lx", x.size * dx))
    Ly = float(ds.attrs.get("Ly", y.size * dy))
    return Grid(x.size, y.size, Lx, Ly)


def evaluate_dataset(ds: xr.Dataset, form: str | None = None, workers: int = 1) -> dict[str, Any]:
    """P_t of the ``density`` series stored in a solution Dataset.

    Parameters
    ----------
    ds : xarray.Dataset
        Holds ``density`` on (time, y, x) with K + 1 boundary values or K
        interval values, coordinates ``x``, ``y`` in km, and the target model
        written by :meth:`TargetModel.to_dataset_vars` / :meth:`TargetModel.to_attrs`.
    form : {"poisson", "binomial"}, optional
        Defaults to the stored ``detection_form``.
    workers : int

    Returns
    -------
    dict
        ``P_t``, ``form``, ``P_t_poisson``, ``P_t_binomial`` and the sizes used.
    """
    validate_solution(ds)
    if "density" not in ds.variables:
        raise ConfigError("dataset has no 'density' variable on (time, y, x)")
    model = TargetModel.from_dataset(ds)
    grid = _grid_from_dataset(ds)
    dens = ds["density"].transpose("time", "y", "x").values
    K = model.n_intervals
    if dens.shape[0] == K + 1:
        dens = dens[:K]
    elif dens.shape[0] != K:
        raise ShapeError(
            f"density has {dens.shape[0]} time levels; the target model needs K={K} "
            f"interval values or K+1={K + 1} boundary values"
        )
    out: dict[str, Any] = {"n_intervals": K, "nx": grid.nx, "ny": grid.ny}
    for f in DETECTION_FORMS:
        out[f"P_t_{f}"] = probability(dens, model, grid, form=f, workers=workers)
    out["form"] = form or model.detection_form
    out["P_t"] = out[f"P_t_{out['form']}"]
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m adjointdoc.detection FILE.nc [--form binomial]``: print P_t."""
    import xarray as xr

    ap = argparse.ArgumentParser(description="Track-detection probability of a solution file")
    ap.add_argument("path")
    ap.add_argument("--form", choices=DETECTION_FORMS, default=None)
    args = ap.parse_args(argv)
    with xr.open_dataset(args.path) as ds:
        res = evaluate_dataset(ds.load(), form=args.form)
    for k, v in res.items():
        print(f"{k} = {v}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
