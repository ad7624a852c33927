"""DOC by the paper's Section IV NLP: a time-varying Gaussian mixture, eqs. (19)-(21).

The sensor density of control interval k is an isotropic Gaussian mixture

    phi_k = sum_j w_{j,k} f(mu_{j,k}) / sum_j w_{j,k},

each component truncated to the region and renormalised there (the paper's
"each density is completely within A"), exactly as
:func:`adjointdoc.scenario.gaussian_mixture`. ``phi_0`` is the seeded random
mixture of the "random" baseline and stays fixed. The means and weights of the
later intervals maximise the track-detection probability P_t subject to (21)
(weights on the simplex) and the speed bound on the means
(``|mu_{j,k+1} - mu_{j,k}| <= u_max Dt``).

The NLP is solved on knots every ``knot_every`` intervals with linear
interpolation in between (see :func:`knot_matrix`), by SLSQP with analytic
gradients (:func:`mixture_vjp` chained with
:func:`adjointdoc.detection.probability_and_derivative`). Afterwards the velocity
field that realises the density path is recovered by a weighted Poisson solve
(:func:`recover_velocity`) and the transport residual (20) is reported
(:func:`transport_residual`).

Public entry points: :func:`initial_mixture`, :func:`mixture_series`,
:func:`mixture_jvp`, :func:`mixture_vjp`, :func:`knot_matrix`,
:func:`recover_velocity`, :func:`transport_residual`, :class:`VelocityRecovery`,
:class:`MixtureResult`, :func:`solve_mixture`. See ``docs/mixture.md``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp
from scipy.optimize import minimize
from scipy.sparse.linalg import spsolve
from scipy.special import erf

from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid

if TYPE_CHECKING:  # pragma: no cover
    from adjointdoc.detection import TargetModel
    from adjointdoc.scenario import Scenario

__all__ = [
    "initial_mixture",
    "mixture_series",
    "mixture_jvp",
    "mixture_vjp",
    "knot_matrix",
    "VelocityRecovery",
    "recover_velocity",
    "transport_residual",
    "MixtureResult",
    "solve_mixture",
]

_SQRT2 = np.sqrt(2.0)
_SQRT2PI = np.sqrt(2.0 * np.pi)


# ================================================================ checks
def _check_params(grid: Grid, means: Any, weights: Any, sigma: float) -> tuple[np.ndarray, ...]:
    """Validate a mixture series; return float arrays (T, z, 2) and (T, z)."""
    means = np.asarray(means, dtype=float)
    weights = np.asarray(weights, dtype=float)
    if means.ndim != 3 or means.shape[2] != 2:
        raise ShapeError(
            f"means has shape {means.shape}; expected (T, z, 2) = (time levels, components, "
            f"(x, y)); add a leading axis for a single mixture: means[None]"
        )
    if weights.shape != means.shape[:2]:
        raise ShapeError(
            f"weights has shape {weights.shape}; expected (T, z) = {means.shape[:2]} to "
            f"match means"
        )
    if not (np.all(np.isfinite(means)) and np.all(np.isfinite(weights))):
        raise ValidationError("means and weights must be finite (found NaN or inf)")
    if np.any(weights < 0) or np.any(weights.sum(axis=1) <= 0):
        raise ValidationError(
            f"mixture weights must be >= 0 with a positive sum per time level (min weight "
            f"{weights.min():.3g}, min sum {weights.sum(axis=1).min():.3g}); project them "
            f"onto the simplex, e.g. np.clip(w, 0, None)"
        )
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValidationError(
            f"sigma={sigma!r} km must be positive and finite (allowed: 0 < sigma < inf); "
            f"the scenario uses component_sigma_km = 9"
        )
    return means, weights


# ======================================================== one-axis factors
def _axis_factors(edges: np.ndarray, m: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Truncated, renormalised cell masses of a 1-d Gaussian and their m-derivative.

    Parameters
    ----------
    edges : ndarray, shape (n + 1,)
        Face coordinates ``0 .. L``, km.
    m : ndarray, shape (...)
        Means, km.
    sigma : float

    Returns
    -------
    p : ndarray, shape (..., n)
        ``p_i = c_i / Z`` with ``c_i = int_{e_i}^{e_{i+1}} N(x; m, sigma^2) dx`` and
        ``Z = sum_i c_i`` (the mass inside [0, L]); ``sum_i p_i = 1``.
    dp : ndarray, shape (..., n)
        ``dp_i / dm = (dc_i - p_i dZ) / Z`` with ``dc_i = N(e_i) - N(e_{i+1})``
        and ``dZ = N(0) - N(L)``.
    """
    a = (edges - m[..., None]) / (_SQRT2 * sigma)
    c = 0.5 * np.diff(erf(a), axis=-1)
    g = np.exp(-(a * a)) / (_SQRT2PI * sigma)
    dc = g[..., :-1] - g[..., 1:]
    # Z is the sum of the cell masses, so the grid normalisation is exact (no quadrature).
    Z = c.sum(axis=-1, keepdims=True)
    dZ = g[..., :1] - g[..., -1:]
    p = c / Z
    return p, (dc - p * dZ) / Z


def _factors(grid: Grid, means: np.ndarray, sigma: float):
    px, dpx = _axis_factors(grid.x_edges, means[..., 0], sigma)
    py, dpy = _axis_factors(grid.y_edges, means[..., 1], sigma)
    return px, dpx, py, dpy


# ============================================================ the mixture
def mixture_series(grid: Grid, means: Any, weights: Any, sigma: float) -> np.ndarray:
    """Densities of a time-varying truncated Gaussian mixture.

    Parameters
    ----------
    grid : Grid
    means : ndarray, shape (T, z, 2)
        Component means (x, y) per time level, km.
    weights : ndarray, shape (T, z)
        Non-negative mixing proportions (normalised here per time level).
    sigma : float
        Common standard deviation, km.

    Returns
    -------
    ndarray, shape (T, ny, nx)
        Cell averages with unit mass on the grid; level t equals
        ``gaussian_mixture(grid, means[t], weights[t], sigma)`` to round-off.

    Notes
    -----
    Each component is separable: ``f_j(x, y) = px_j(x) py_j(y) / dA`` with the
    truncated, renormalised cell masses of :func:`_axis_factors`, so

        phi_t = (1 / (W_t dA)) sum_j w_{j,t} py_{j,t} (x) px_{j,t},  W_t = sum_j w_{j,t}.
    """
    means, weights = _check_params(grid, means, weights, sigma)
    px, _, py, _ = _factors(grid, means, sigma)
    wn = weights / weights.sum(axis=1, keepdims=True)
    return np.matmul(np.swapaxes(py, 1, 2) * wn[:, None, :], px) / grid.cell_area


def mixture_jvp(
    grid: Grid, means: Any, weights: Any, sigma: float, dmeans: Any, dweights: Any
) -> np.ndarray:
    """Directional derivative of :func:`mixture_series`.

    Parameters
    ----------
    grid : Grid
    means : ndarray, shape (T, z, 2)
    weights : ndarray, shape (T, z)
    sigma : float
    dmeans : ndarray, shape (T, z, 2)
    dweights : ndarray, shape (T, z)

    Returns
    -------
    ndarray, shape (T, ny, nx)

    Notes
    -----
    With ``W = sum_j w_j`` and ``f_j = px_j py_j / dA``,

        dphi = sum_j [ (dw_j - w_j dW / W) f_j
                       + w_j (dpx_j py_j dmx_j + px_j dpy_j dmy_j) / dA ] / W.
    """
    means, weights = _check_params(grid, means, weights, sigma)
    dmeans = np.asarray(dmeans, dtype=float).reshape(means.shape)
    dweights = np.asarray(dweights, dtype=float).reshape(weights.shape)
    px, dpx, py, dpy = _factors(grid, means, sigma)
    W = weights.sum(axis=1, keepdims=True)
    cw = (dweights - weights * dweights.sum(axis=1, keepdims=True) / W) / W
    wn = weights / W
    pyT = np.swapaxes(py, 1, 2)
    out = np.matmul(pyT * cw[:, None, :], px)
    out += np.matmul(pyT * (wn * dmeans[..., 0])[:, None, :], dpx)
    out += np.matmul(np.swapaxes(dpy, 1, 2) * (wn * dmeans[..., 1])[:, None, :], px)
    return out / grid.cell_area


def mixture_vjp(
    grid: Grid, means: Any, weights: Any, sigma: float, phi_bar: Any
) -> tuple[np.ndarray, np.ndarray]:
    """Transpose of :func:`mixture_jvp`: pull a density derivative back to the parameters.

    Parameters
    ----------
    grid : Grid
    means : ndarray, shape (T, z, 2)
    weights : ndarray, shape (T, z)
    sigma : float
    phi_bar : ndarray, shape (T, ny, nx)
        Euclidean derivative of a functional with respect to every density entry.

    Returns
    -------
    means_bar : ndarray, shape (T, z, 2)
    weights_bar : ndarray, shape (T, z)

    Notes
    -----
    With ``G = phi_bar[t]`` and ``<A, B> = sum_x A B``,

        weights_bar_j = (<G, f_j> - <G, phi>) / W,
        means_bar_{j,x} = (w_j / W) <G, dpx_j py_j> / dA   (and likewise in y).

    The weight derivative is zero along ``w`` itself (``sum_j w_j weights_bar_j
    = 0``): the density depends on the direction of ``w`` only.
    """
    means, weights = _check_params(grid, means, weights, sigma)
    G = grid.check_field("phi_bar", phi_bar, lead=(means.shape[0],))
    px, dpx, py, dpy = _factors(grid, means, sigma)
    W = weights.sum(axis=1, keepdims=True)
    wn = weights / W
    dA = grid.cell_area
    # Gx[t, y, j] = sum_x G[t, y, x] px[t, j, x]; contracting with py gives <G, f_j> dA.
    Gx = np.matmul(G, np.swapaxes(px, 1, 2))
    Gdx = np.matmul(G, np.swapaxes(dpx, 1, 2))
    gf = np.einsum("tyj,tjy->tj", Gx, py) / dA
    gphi = np.sum(wn * gf, axis=1, keepdims=True)
    weights_bar = (gf - gphi) / W
    means_bar = np.empty(means.shape)
    means_bar[..., 0] = wn * np.einsum("tyj,tjy->tj", Gdx, py) / dA
    means_bar[..., 1] = wn * np.einsum("tyj,tjy->tj", Gx, dpy) / dA
    return means_bar, weights_bar


def initial_mixture(
    scenario: Scenario, grid: Grid | None = None, seed: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Means and weights of the seeded random mixture (the "random" baseline).

    Draws exactly as :func:`adjointdoc.scenario.random_mixture_density`, so
    ``mixture_series(grid, means[None], weights[None], sigma)[0]`` equals that
    density.

    Returns
    -------
    means : ndarray, shape (z, 2)
        Uniform in A, km.
    weights : ndarray, shape (z,)
        U(0, 1) draws normalised to sum one.
    """
    grid = grid or scenario.grid
    rng = np.random.default_rng(scenario.seed if seed is None else seed)
    z = scenario.n_components
    means = rng.uniform([0.0, 0.0], [grid.Lx, grid.Ly], size=(z, 2))
    weights = rng.uniform(0.0, 1.0, size=z)
    return means, weights / weights.sum()


# ================================================================= knots
def knot_matrix(n_intervals: int, knot_every: int) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation from knots to the K + 1 time levels.

    Parameters
    ----------
    n_intervals : int
        K.
    knot_every : int
        Intervals between knots, 1 <= knot_every <= K (1: every level is a knot).

    Returns
    -------
    B : ndarray, shape (K + 1, n_knots)
        ``params_k = sum_n B[k, n] knot_n``; rows sum to one, entries in [0, 1].
    knot_levels : ndarray of int, shape (n_knots,)
        Levels ``tau_n = min(n m, K)`` of the knots; ``tau_0 = 0`` (the fixed
        initial mixture) and the last is K.

    Notes
    -----
    Between knots the means move by ``(mu_{n+1} - mu_n) / (tau_{n+1} - tau_n)``
    per interval, so the bound ``|mu_{n+1} - mu_n| <= (tau_{n+1} - tau_n) u_max Dt``
    on the knots is the displacement bound on every interval. Convex
    combinations keep the weights on the simplex and the means in the region.
    """
    if isinstance(n_intervals, bool) or not isinstance(n_intervals, int | np.integer):
        raise ValidationError(f"n_intervals={n_intervals!r} must be an integer >= 1")
    if n_intervals < 1:
        raise ValidationError(f"n_intervals={n_intervals} must be >= 1")
    if (
        isinstance(knot_every, bool)
        or not isinstance(knot_every, int | np.integer)
        or not 1 <= knot_every <= n_intervals
    ):
        raise ValidationError(
            f"knot_every={knot_every!r} must be an integer in 1 <= knot_every <= "
            f"K={n_intervals}; use e.g. knot_every=6 (a knot every hour at Dt = 10 min)"
        )
    K, m = int(n_intervals), int(knot_every)
    levels = np.unique(np.minimum(np.arange(0, K + m, m), K))
    B = np.zeros((K + 1, levels.size))
    for n in range(levels.size - 1):
        a, b = levels[n], levels[n + 1]
        k = np.arange(a, b + 1)
        s = (k - a) / (b - a)
        B[k, n] = 1.0 - s
        B[k, n + 1] = s
    return B, levels


# ====================================================== velocity recovery
@dataclass(frozen=True)
class VelocityRecovery:
    """Velocity realising a density path, from :func:`recover_velocity`.

    Attributes
    ----------
    velocity : ndarray, shape (K, 2, ny, nx)
        Cell-centre velocity (average of the two adjacent face velocities), km/h.
    face_x : ndarray, shape (K, ny, nx + 1)
        Face-normal velocity on the x faces (zero on the walls), km/h.
    face_y : ndarray, shape (K, ny + 1, nx)
        Face-normal velocity on the y faces, km/h.
    potential : ndarray, shape (K, ny, nx)
        psi with ``psi[:, 0, 0] = 0``, km^2/h.
    floor : ndarray, shape (K,)
        Density floor used in the face weights, 1/km^2.
    """

    velocity: np.ndarray
    face_x: np.ndarray
    face_y: np.ndarray
    potential: np.ndarray
    floor: np.ndarray

    def speed(self) -> np.ndarray:
        """Cell-centre speed |v|, shape (K, ny, nx), km/h."""
        return np.hypot(self.velocity[:, 0], self.velocity[:, 1])


def _face_density(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interior face averages: (ny, nx - 1) and (ny - 1, nx)."""
    return 0.5 * (phi[:, :-1] + phi[:, 1:]), 0.5 * (phi[:-1] + phi[1:])


def _difference_matrices(ny: int, nx: int) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Cell-to-interior-face differences ``psi_{i+1} - psi_i`` (row-major cells)."""
    d = lambda n: sp.diags([-np.ones(n - 1), np.ones(n - 1)], [0, 1], shape=(n - 1, n))  # noqa: E731
    Dx = sp.kron(sp.identity(ny), d(nx), format="csr")
    Dy = sp.kron(d(ny), sp.identity(nx), format="csr")
    return Dx, Dy


def recover_velocity(
    phi: Any, grid: Grid, interval: float, floor_rel: float = 1e-8
) -> VelocityRecovery:
    """Minimum kinetic-energy velocity with ``div(phi v) = -(phi_{k+1} - phi_k) / Dt``.

    Parameters
    ----------
    phi : ndarray, shape (K + 1, ny, nx)
        Density path (each level of unit mass).
    grid : Grid
    interval : float
        Dt, h.
    floor_rel : float
        Face densities are floored at ``floor_rel * max(phi_k)`` so that the
        weighted Laplacian has only the constants as kernel; 0 < floor_rel < 1.

    Returns
    -------
    VelocityRecovery

    Notes
    -----
    Among all v with ``div(phi_k v) = -dphi/dt`` the one minimising
    ``int phi_k |v|^2`` is a gradient, ``v = grad psi``; psi solves the
    weighted Poisson problem with zero-flux walls

        -div(phi_k grad psi) = -(phi_{k+1} - phi_k) / Dt.

    On the finite-volume grid, with ``D`` the difference from cells to interior
    faces and ``phi_f`` the face average of the two adjacent cells,

        (Dx^T diag(phi_fx) Dx / dx^2 + Dy^T diag(phi_fy) Dy / dy^2) psi = (phi_{k+1} - phi_k) / Dt,

    solved by sparse LU with ``psi`` fixed to 0 in cell (0, 0) (the right-hand
    side sums to zero because both levels have unit mass, so the dropped row is
    implied). The face velocities are ``a_x = Dx psi / dx`` and
    ``a_y = Dy psi / dy``; density below the floor is what makes the velocity in
    the far tails of the mixture large but irrelevant (it carries no mass).
    """
    if not (np.isfinite(interval) and interval > 0):
        raise ValidationError(f"interval Dt={interval!r} h must be positive and finite")
    if not (np.isfinite(floor_rel) and 0 < floor_rel < 1):
        raise ValidationError(
            f"floor_rel={floor_rel!r} must lie in 0 < floor_rel < 1; use e.g. 1e-8"
        )
    phi = np.asarray(phi, dtype=float)
    if phi.ndim != 3 or phi.shape[0] < 2:
        raise ShapeError(
            f"phi has shape {phi.shape}; expected (K + 1, ny, nx) with K >= 1 "
            f"(a density path of at least two levels)"
        )
    phi = grid.check_field("phi", phi, lead=(phi.shape[0],))
    if np.any(phi < 0):
        raise ValidationError(f"phi must be non-negative (min {phi.min():.3g})")
    K = phi.shape[0] - 1
    ny, nx = grid.shape
    Dx, Dy = _difference_matrices(ny, nx)
    vel = np.zeros((K, 2, ny, nx))
    ax = np.zeros((K, ny, nx + 1))
    ay = np.zeros((K, ny + 1, nx))
    psi_all = np.zeros((K, ny, nx))
    floors = np.zeros(K)
    for k in range(K):
        fx, fy = _face_density(phi[k])
        floors[k] = floor_rel * phi[k].max()
        wx = np.maximum(fx, floors[k]).ravel() / grid.dx**2
        wy = np.maximum(fy, floors[k]).ravel() / grid.dy**2
        A = (Dx.T @ sp.diags(wx) @ Dx + Dy.T @ sp.diags(wy) @ Dy).tocsc()
        b = ((phi[k + 1] - phi[k]) / interval).ravel()
        psi = np.zeros(ny * nx)
        psi[1:] = spsolve(A[1:, 1:], b[1:])
        ax[k, :, 1:-1] = (Dx @ psi).reshape(ny, nx - 1) / grid.dx
        ay[k, 1:-1, :] = (Dy @ psi).reshape(ny - 1, nx) / grid.dy
        psi_all[k] = psi.reshape(ny, nx)
    vel[:, 0] = 0.5 * (ax[:, :, :-1] + ax[:, :, 1:])
    vel[:, 1] = 0.5 * (ay[:, :-1, :] + ay[:, 1:, :])
    return VelocityRecovery(vel, ax, ay, psi_all, floors)


def transport_residual(
    phi: Any, face_x: Any, face_y: Any, grid: Grid, interval: float
) -> np.ndarray:
    """Residual of the discrete continuity equation (20), per interval.

    Parameters
    ----------
    phi : ndarray, shape (K + 1, ny, nx)
    face_x : ndarray, shape (K, ny, nx + 1)
        Face-normal velocities, km/h (e.g. from
        :func:`adjointdoc.transport.cell_to_face` or :class:`VelocityRecovery`).
    face_y : ndarray, shape (K, ny + 1, nx)
    grid : Grid
    interval : float
        Dt, h.

    Returns
    -------
    ndarray, shape (K, ny, nx)
        ``R_k = phi_{k+1} - phi_k - Dt rho_k`` with
        ``rho_k = -div(phi_k v_k)``, 1/km^2.

    Notes
    -----
    ``div(phi v)_{ij} = (F_{i+1/2} - F_{i-1/2}) / dx + (G_{j+1/2} - G_{j-1/2}) / dy``
    with the central fluxes ``F = phi_f a_x`` (face average of phi, no floor)
    and zero flux through the walls. Its L1 norm times dA is the mass
    misplaced per interval (the density has unit mass).
    """
    phi = np.asarray(phi, dtype=float)
    if phi.ndim != 3 or phi.shape[0] < 2:
        raise ShapeError(f"phi has shape {phi.shape}; expected (K + 1, ny, nx) with K >= 1")
    K = phi.shape[0] - 1
    ny, nx = grid.shape
    phi = grid.check_field("phi", phi, lead=(K + 1,))
    ax = np.asarray(face_x, dtype=float)
    ay = np.asarray(face_y, dtype=float)
    if ax.shape != (K, ny, nx + 1) or ay.shape != (K, ny + 1, nx):
        raise ShapeError(
            f"face velocities have shapes {ax.shape} and {ay.shape}; expected "
            f"{(K, ny, nx + 1)} and {(K, ny + 1, nx)}"
        )
    p = phi[:K]
    Fx = np.zeros((K, ny, nx + 1))
    Fy = np.zeros((K, ny + 1, nx))
    Fx[:, :, 1:-1] = 0.5 * (p[:, :, :-1] + p[:, :, 1:]) * ax[:, :, 1:-1]
    Fy[:, 1:-1, :] = 0.5 * (p[:, :-1, :] + p[:, 1:, :]) * ay[:, 1:-1, :]
    div = np.diff(Fx, axis=2) / grid.dx + np.diff(Fy, axis=1) / grid.dy
    return phi[1:] - phi[:-1] + interval * div


# ================================================================ result
@dataclass
class MixtureResult:
    """Solution of the mixture NLP, from :func:`solve_mixture`.

    Attributes
    ----------
    density : ndarray, shape (K + 1, ny, nx)
        phi_k for k = 0..K; P_t uses k = 0..K-1 (piecewise constant on the intervals).
    means : ndarray, shape (K + 1, z, 2)
        Component means, km.
    weights : ndarray, shape (K + 1, z)
        Mixing proportions (sum one per level).
    P_t, P_t_initial : float
        P_t of the solution and of the initial (constant random) mixture.
    weight_sum_error : float
        ``max_k |sum_j w_{j,k} - 1|`` (constraint (21)).
    min_weight : float
        ``min w`` (must be >= 0).
    displacement_ratio : float
        ``max_{j,k} |mu_{j,k+1} - mu_{j,k}| / (u_max Dt)`` (must be <= 1).
    means_outside : float
        Largest distance of a mean outside the region, km (0 when all inside).
    residual_l1 : ndarray, shape (K,)
        ``dA sum |R_k|`` of (20) with the face velocities of the Poisson solve
        (the mass misplaced per interval; the density has unit mass).
    residual_l1_cell : ndarray, shape (K,)
        The same with the cell-centre velocity mapped to faces by
        :func:`adjointdoc.transport.cell_to_face`.
    residual_max : float
        ``max |R_k|`` over all cells and intervals, 1/km^2 (face velocities).
    velocity : ndarray, shape (K, 2, ny, nx)
        Recovered cell-centre velocity, km/h.
    max_speed : float
        ``max |v|`` over all cells and intervals, km/h.
    max_speed_bulk : float
        ``max |v|`` over the cells that carry 99 % of the mass of each interval.
    fast_mass_fraction : ndarray, shape (K,)
        Mass fraction of each interval in cells with ``|v| > u_max``.
    u_max : float
        Speed bound, km/h.
    knot_every : int
        Intervals between optimisation knots.
    success : bool
    status : int
    message : str
        SLSQP's outcome, reported as is.
    iterations, evaluations : int
    seconds : float
        Wall time of the whole solve.
    seconds_velocity : float
        Part of it spent recovering the velocity.
    history : list of float
        P_t after every SLSQP iteration.
    """

    density: np.ndarray
    means: np.ndarray
    weights: np.ndarray
    P_t: float
    P_t_initial: float
    weight_sum_error: float
    min_weight: float
    displacement_ratio: float
    means_outside: float
    residual_l1: np.ndarray
    residual_l1_cell: np.ndarray
    residual_max: float
    velocity: np.ndarray
    max_speed: float
    max_speed_bulk: float
    fast_mass_fraction: np.ndarray
    u_max: float
    knot_every: int
    success: bool
    status: int
    message: str
    iterations: int
    evaluations: int
    seconds: float
    seconds_velocity: float
    history: list = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """Scalar numbers of the result, for ``summary.json`` and logs."""
        return {
            "P_t": self.P_t,
            "P_t_initial": self.P_t_initial,
            "weight_sum_error": self.weight_sum_error,
            "min_weight": self.min_weight,
            "displacement_ratio": self.displacement_ratio,
            "means_outside_km": self.means_outside,
            "residual_l1_max": float(self.residual_l1.max()),
            "residual_l1_cell_max": float(self.residual_l1_cell.max()),
            "residual_max": self.residual_max,
            "max_speed_kmh": self.max_speed,
            "max_speed_bulk_kmh": self.max_speed_bulk,
            "fast_mass_fraction_max": float(self.fast_mass_fraction.max()),
            "fast_mass_fraction_mean": float(self.fast_mass_fraction.mean()),
            "u_max_kmh": self.u_max,
            "knot_every": self.knot_every,
            "success": self.success,
            "status": self.status,
            "message": self.message,
            "iterations": self.iterations,
            "evaluations": self.evaluations,
            "seconds": self.seconds,
            "seconds_velocity": self.seconds_velocity,
        }


# ================================================================= solver
def _project_path(knots_mu: np.ndarray, knots_w: np.ndarray, step: np.ndarray, grid: Grid):
    """Make the knots feasible to round-off.

    SLSQP meets its constraints only to its tolerance. Shrinking each knot step
    to the bound and then clipping to the box keeps the bound (the box
    projection is non-expansive and the previous knot is inside), and
    renormalising the weights leaves the density unchanged (it depends on the
    direction of w only).
    """
    mu = knots_mu.copy()
    lo, hi = np.zeros(2), np.array([grid.Lx, grid.Ly])
    for n in range(1, mu.shape[0]):
        d = mu[n] - mu[n - 1]
        r = np.linalg.norm(d, axis=1)
        scale = np.where(r > step[n - 1], step[n - 1] / np.maximum(r, 1e-300), 1.0)
        mu[n] = np.clip(mu[n - 1] + d * scale[:, None], lo, hi)
    w = np.clip(knots_w, 0.0, None)
    w /= w.sum(axis=1, keepdims=True)
    return mu, w


class _KnotProblem:
    """P_t as a function of the scaled knot variables, with its exact derivative.

    ``x = [mu_{1..N} / sigma, w_{1..N} z]`` (knot 0 is the fixed initial
    mixture). Means over sigma and weights times z are both O(1), which keeps
    SLSQP's identity-started BFGS model balanced between the two blocks.
    """

    def __init__(self, grid, model, B, sigma, mu0, w0, workers=1):
        self.grid, self.model, self.B, self.sigma = grid, model, B, float(sigma)
        self.mu0, self.w0, self.workers = mu0, w0, int(workers)
        self.z = mu0.shape[0]
        self.N = B.shape[1] - 1
        self.K = B.shape[0] - 1
        self.s_mu, self.s_w = self.sigma, 1.0 / self.z
        self.n_mu = self.N * self.z * 2
        self.n_evaluations = 0
        self._key: bytes | None = None

    def x0(self) -> np.ndarray:
        """The constant initial mixture at every knot."""
        N = self.N
        return np.concatenate(
            [
                np.tile(self.mu0, (N, 1, 1)).ravel() / self.s_mu,
                np.tile(self.w0, (N, 1)).ravel() / self.s_w,
            ]
        )

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Knot means (N + 1, z, 2) and weights (N + 1, z), knot 0 included."""
        N, z = self.N, self.z
        mu = np.concatenate([self.mu0[None], x[: self.n_mu].reshape(N, z, 2) * self.s_mu])
        w = np.concatenate([self.w0[None], x[self.n_mu :].reshape(N, z) * self.s_w])
        return mu, w

    def levels(self, mu: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Means (K + 1, z, 2) and weights (K + 1, z) on every level."""
        return np.einsum("kn,nzc->kzc", self.B, mu), self.B @ w

    def value_and_derivative(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """``P_t(x)`` and ``dP_t/dx`` (cached on the last x: SLSQP asks twice)."""
        from adjointdoc.detection import probability_and_derivative

        key = np.asarray(x, dtype=float).tobytes()
        if self._key != key:
            mus, ws = self.levels(*self.unpack(np.asarray(x, dtype=float)))
            phi = mixture_series(self.grid, mus, ws, self.sigma)
            K = self.K
            P, dP = probability_and_derivative(phi[:K], self.model, self.grid, workers=self.workers)
            phi_bar = np.zeros_like(phi)
            phi_bar[:K] = dP
            mb, wb = mixture_vjp(self.grid, mus, ws, self.sigma, phi_bar)
            gmu = np.einsum("kn,kzc->nzc", self.B, mb)[1:] * self.s_mu
            gw = (self.B.T @ wb)[1:] * self.s_w
            self._val = (float(P), np.concatenate([gmu.ravel(), gw.ravel()]))
            self._key = key
            self.n_evaluations += 1
        return self._val

    def value(self, x: np.ndarray) -> float:
        return self.value_and_derivative(x)[0]

    def derivative(self, x: np.ndarray) -> np.ndarray:
        return self.value_and_derivative(x)[1]



def solve_mixture(
    scenario: Scenario,
    grid: Grid | None = None,
    model: TargetModel | None = None,
    quick: bool = False,
    maxiter: int | None = None,
    seed: int | None = None,
    knot_every: int | None = None,
    ftol: float = 1e-9,
    floor_rel: float = 1e-8,
    workers: int = 1,
    callback: Any = None,
) -> MixtureResult:
    """Solve the Section IV mixture NLP (19)-(21) from the random initial mixture.

    Parameters
    ----------
    scenario : Scenario
    grid : Grid, optional
        Defaults to ``scenario.grid``.
    model : TargetModel, optional
        Defaults to ``TargetModel.from_scenario(scenario)``.
    quick : bool
        Fewer iterations (for ``Scenario.quick()`` smoke runs, well under 30 s).
    maxiter : int, optional
        SLSQP iterations; default 120 (quick: 60).
    seed : int, optional
        Seed of the initial random mixture; default ``scenario.seed`` (the
        "random" baseline).
    knot_every : int, optional
        Intervals between knots; default 12 (2 h at Dt = 10 min), capped at K.
        SLSQP's dense QP costs O(n^3) in the n = 3 z K / knot_every variables:
        about 2 s per iteration at knot_every = 6 (720 variables) against
        0.25 s at 12 (360 variables), next to 0.85 s for P_t and its derivative
        on the 128 x 128 grid.
    ftol : float
        SLSQP tolerance on the objective ``-P_t / P_t_initial``.
    floor_rel : float
        Density floor of the velocity recovery, see :func:`recover_velocity`.
    workers : int
        Threads of scipy.fft.
    callback : callable, optional
        ``callback(iteration, P_t)`` after every SLSQP iteration (progress logs).

    Returns
    -------
    MixtureResult

    Notes
    -----
    Variables: the means and weights at the knots ``n = 1..N`` (knot 0 is the
    fixed initial mixture), interpolated linearly to every level by
    :func:`knot_matrix`. The NLP is

        max P_t(phi_0, ..., phi_{K-1})
        s.t. sum_j w_{j,n} = 1,  w_{j,n} >= 0,                         (21)
             |mu_{j,n} - mu_{j,n-1}|^2 <= ((tau_n - tau_{n-1}) u_max Dt)^2,
             0 <= mu_{j,n} <= (Lx, Ly),

    whose displacement rows imply the bound on every interval. The gradient is
    ``B^T mixture_vjp(dP/dphi)``; the displacement Jacobian has two non-zeros
    per variable pair. After SLSQP the knots are projected onto the feasible set
    (:func:`_project_path`) so that (21) holds to round-off, and P_t is
    recomputed at the projected point.
    """
    from adjointdoc.detection import TargetModel, probability

    t_start = time.perf_counter()
    grid = grid or scenario.grid
    model = model or TargetModel.from_scenario(scenario)
    K = scenario.n_intervals
    if model.n_intervals != K:
        raise ValidationError(
            f"model has n_intervals={model.n_intervals} but the scenario has K={K}; build "
            f"the TargetModel from the same scenario"
        )
    if maxiter is None:
        maxiter = 60 if quick else 120
    if isinstance(maxiter, bool) or not isinstance(maxiter, int | np.integer) or maxiter < 1:
        raise ValidationError(f"maxiter={maxiter!r} must be an integer >= 1; use e.g. 150")
    if knot_every is None:
        knot_every = min(12, K)
    if not (np.isfinite(ftol) and ftol > 0):
        raise ValidationError(f"ftol={ftol!r} must be positive and finite; use e.g. 1e-9")
    B, levels = knot_matrix(K, knot_every)
    sigma = scenario.component_sigma_km
    dt = scenario.interval_hours
    u_max = scenario.u_max_kmh
    z = scenario.n_components
    N = levels.size - 1
    step = np.diff(levels) * u_max * dt  # (N,) bound per knot segment, km
    mu0, w0 = initial_mixture(scenario, grid, seed)

    prob = _KnotProblem(grid, model, B, sigma, mu0, w0, workers)
    x0 = prob.x0()
    N, n_mu = prob.N, prob.n_mu
    s_mu, s_w = prob.s_mu, prob.s_w
    unpack, levels_of = prob.unpack, prob.levels

    def evaluate(x):
        return prob.value_and_derivative(x)

    P_init = evaluate(x0)[0]
    scale = 1.0 / P_init

    def fun(x):
        P, g = evaluate(x)
        return -P * scale, -g * scale

    # Equality (21) per knot: linear, constant Jacobian.
    A_eq = np.zeros((N, x0.size))
    for n in range(N):
        A_eq[n, n_mu + n * z : n_mu + (n + 1) * z] = s_w

    def eq_fun(x):
        return A_eq @ x - 1.0

    # Displacement rows: 1 - |mu_n - mu_{n-1}|^2 / step_n^2 >= 0 for every (n, j).
    rows = np.arange(N * z)

    def ineq_fun(x):
        mu, _ = unpack(x)
        d = np.diff(mu, axis=0)  # (N, z, 2)
        return (1.0 - np.sum(d * d, axis=2) / step[:, None] ** 2).ravel()

    def ineq_jac(x):
        mu, _ = unpack(x)
        d = np.diff(mu, axis=0)
        g = (-2.0 * d / step[:, None, None] ** 2 * s_mu).reshape(N * z, 2)
        J = np.zeros((N * z, x0.size))
        cols = 2 * rows  # variable index of mu_{n, j, x} in the means block
        J[rows, cols] = g[:, 0]
        J[rows, cols + 1] = g[:, 1]
        # mu_{n-1} enters with the opposite sign for n >= 2 (mu_0 is fixed).
        r2 = rows[z:]
        J[r2, cols[z:] - 2 * z] = -g[z:, 0]
        J[r2, cols[z:] - 2 * z + 1] = -g[z:, 1]
        return J

    bounds = [(0.0, grid.Lx / s_mu), (0.0, grid.Ly / s_mu)] * (N * z) + [(0.0, 1.0 / s_w)] * (
        N * z
    )
    history: list[float] = []

    def cb(xk):
        history.append(float(evaluate(xk)[0]))
        if callback is not None:
            callback(len(history), history[-1])

    res = minimize(
        fun,
        x0,
        jac=True,
        method="SLSQP",
        bounds=bounds,
        constraints=[
            {"type": "eq", "fun": eq_fun, "jac": lambda x: A_eq},
            {"type": "ineq", "fun": ineq_fun, "jac": ineq_jac},
        ],
        options={"maxiter": int(maxiter), "ftol": ftol},
        callback=cb,
    )

    mu_k, w_k = unpack(res.x)
    mu_k, w_k = _project_path(mu_k, w_k, step, grid)
    means, weights = levels_of(mu_k, w_k)
    weights = np.clip(weights, 0.0, None)
    weights /= weights.sum(axis=1, keepdims=True)
    density = mixture_series(grid, means, weights, sigma)
    P_final = probability(density[:K], model, grid, workers=workers)

    t_vel = time.perf_counter()
    rec = recover_velocity(density, grid, dt, floor_rel=floor_rel)
    from adjointdoc.transport import cell_to_face

    R = transport_residual(density, rec.face_x, rec.face_y, grid, dt)
    fx_c, fy_c = cell_to_face(rec.velocity)
    R_cell = transport_residual(density, fx_c, fy_c, grid, dt)
    speed = rec.speed()
    mass = density[:K] * grid.cell_area
    fast = np.sum(mass * (speed > u_max), axis=(1, 2))
    bulk = []
    for k in range(K):
        # Cells sorted by density; those making up 99 % of the mass are the bulk.
        order = np.argsort(mass[k].ravel())[::-1]
        n99 = int(np.searchsorted(np.cumsum(mass[k].ravel()[order]), 0.99)) + 1
        bulk.append(speed[k].ravel()[order[:n99]].max())
    seconds_velocity = time.perf_counter() - t_vel

    disp = np.linalg.norm(np.diff(means, axis=0), axis=2)
    outside = np.maximum(
        np.maximum(-means, means - np.array([grid.Lx, grid.Ly])), 0.0
    ).max()
    return MixtureResult(
        density=density,
        means=means,
        weights=weights,
        P_t=float(P_final),
        P_t_initial=float(P_init),
        weight_sum_error=float(np.abs(weights.sum(axis=1) - 1.0).max()),
        min_weight=float(weights.min()),
        displacement_ratio=float(disp.max() / (u_max * dt)),
        means_outside=float(outside),
        residual_l1=np.abs(R).sum(axis=(1, 2)) * grid.cell_area,
        residual_l1_cell=np.abs(R_cell).sum(axis=(1, 2)) * grid.cell_area,
        residual_max=float(np.abs(R).max()),
        velocity=rec.velocity,
        max_speed=float(speed.max()),
        max_speed_bulk=float(max(bulk)),
        fast_mass_fraction=fast,
        u_max=u_max,
        knot_every=int(knot_every),
        success=bool(res.success),
        status=int(res.status),
        message=str(res.message),
        iterations=int(res.nit),
        evaluations=prob.n_evaluations,
        seconds=time.perf_counter() - t_start,
        seconds_velocity=seconds_velocity,
        history=history,
    )
