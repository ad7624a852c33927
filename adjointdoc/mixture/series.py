"""The time-varying truncated Gaussian mixture: the map from parameters to densities.

``phi_k = sum_j w_{j,k} f(mu_{j,k}) / sum_j w_{j,k}``, each component the cell
average of ``N(mu, sigma^2 I)`` truncated to the region and renormalised there,
with its exact directional derivative (:func:`mixture_jvp`) and transpose
(:func:`mixture_vjp`), the seeded initial mixture, the knot interpolation of
the NLP's variables, and the barycentric velocity that carries every component
with its mean (:func:`barycentric_velocity`). See ``docs/mixture.md``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.special import erf

from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid

if TYPE_CHECKING:  # pragma: no cover
    from adjointdoc.scenario import Scenario

__all__ = ["initial_mixture", "mixture_series", "mixture_jvp", "mixture_vjp", "knot_matrix",
           "barycentric_velocity"]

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


# ======================================================= barycentric velocity
def barycentric_velocity(
    grid: Grid, means: Any, weights: Any, sigma: float, interval: float
) -> np.ndarray:
    """Velocity that carries each component with its mean: the mixture's own transport.

    Parameters
    ----------
    grid : Grid
    means : ndarray, shape (K + 1, z, 2)
        Component means per level, km.
    weights : ndarray, shape (K + 1, z)
        Mixing proportions per level; those of level k weigh interval k.
    sigma : float
        Common standard deviation, km.
    interval : float
        Dt, h.

    Returns
    -------
    ndarray, shape (K, 2, ny, nx)
        Cell-centre velocity of each interval, km/h; zero where ``phi_k`` is zero.

    Notes
    -----
    With ``c_{j,k} = (mu_{j,k+1} - mu_{j,k}) / Dt`` the velocity of component j,

        v_k(x) = sum_j w_{j,k} f_{j,k}(x) c_{j,k} / sum_j w_{j,k} f_{j,k}(x),

    the mass-weighted mean of the components' velocities at x. For fixed
    weights and untruncated components, ``d phi/dt = -sum_j w_j c_j . grad f_j
    = -div(phi v)``: v transports the mixture path exactly. It is a convex
    combination of the ``c_j``, so ``|v| <= max_j |c_j|``: when every mean moves
    at most ``u_max Dt`` per interval, v lies in the speed disk. Two effects
    escape it: the renormalisation of a component truncated by a wall (mass
    that reappears inside instead of leaving), and any change of the weights
    (mass exchanged between components is not moved by v). On the grid,
    ``dA sum_x phi_k v_k = sum_j w_{j,k} c_{j,k} / W_k`` exactly, because every
    component has unit mass on the grid.
    """
    means, weights = _check_params(grid, means, weights, sigma)
    if means.shape[0] < 2:
        raise ShapeError(
            f"means has {means.shape[0]} level(s); the velocity of K intervals needs K + 1 >= 2"
        )
    if not (np.isfinite(interval) and interval > 0):
        raise ValidationError(f"interval Dt={interval!r} h must be positive and finite")
    K = means.shape[0] - 1
    px, _, py, _ = _factors(grid, means[:K], sigma)
    wn = weights[:K] / weights[:K].sum(axis=1, keepdims=True)
    c = np.diff(means, axis=0) / interval  # (K, z, 2)
    pyT = np.swapaxes(py, 1, 2)
    phi = np.matmul(pyT * wn[:, None, :], px)
    flux = [np.matmul(pyT * (wn * c[..., i])[:, None, :], px) for i in range(2)]
    safe = np.where(phi > 0, phi, 1.0)
    return np.stack([np.where(phi > 0, f / safe, 0.0) for f in flux], axis=1)
