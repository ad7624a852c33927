"""The baseline sensor densities of Table I: the random and the uniform constant
Gaussian mixtures (the random one is also the DOC starting point).
"""

from __future__ import annotations

import numpy as np

from adjointdoc.errors import ValidationError
from adjointdoc.grid import Grid
from adjointdoc.scenario.model import Scenario

__all__ = ["gaussian_mixture", "random_mixture_density", "uniform_mixture_density", "on_water"]


# ---------------------------------------------------------------- baselines
def on_water(phi: np.ndarray, grid: Grid, land: np.ndarray | None) -> np.ndarray:
    """``phi`` with its land cells zeroed and its mass renormalised to one on water.

    Parameters
    ----------
    phi : ndarray, shape (ny, nx)
    grid : Grid
    land : ndarray of bool, shape (ny, nx), or None
        None returns ``phi`` unchanged.

    Raises
    ------
    ValidationError
        If no mass is left on water.
    """
    if land is None:
        return phi
    out = np.where(grid.check_land(land), 0.0, phi)
    if not grid.integrate(out) > 0:
        raise ValidationError("the density has no mass on water: every component lies on "
                              "land; move the means to sea or use another land mask")
    return grid.normalize(out)


def gaussian_mixture(
    grid: Grid, means: np.ndarray, weights: np.ndarray, sigma: float,
    land: np.ndarray | None = None,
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
    land : ndarray of bool, shape (ny, nx), optional
        Land cells: the mixture is zeroed there and renormalised on water.

    Returns
    -------
    ndarray, shape (ny, nx)
        Cell averages, unit mass on the grid (on water).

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
    return on_water(grid.normalize(phi), grid, land)


def random_mixture_density(
    scenario: Scenario, grid: Grid | None = None, seed: int | None = None
) -> np.ndarray:
    """The "random" baseline: seeded random means (uniform in A) and weights.

    Weights are U(0, 1) draws normalised to one; sigma is the scenario's fixed
    ``component_sigma_km``. Returns an (ny, nx) density of unit mass, zero on the
    scenario's land (the means are drawn in the whole box, so a component on land
    keeps only its tail at sea).
    """
    grid = grid or scenario.grid
    rng = np.random.default_rng(scenario.seed if seed is None else seed)
    z = scenario.n_components
    means = rng.uniform([0.0, 0.0], [grid.Lx, grid.Ly], size=(z, 2))
    weights = rng.uniform(0.0, 1.0, size=z)
    return gaussian_mixture(grid, means, weights, scenario.component_sigma_km,
                            scenario.land_mask(grid))


def uniform_mixture_density(scenario: Scenario, grid: Grid | None = None) -> np.ndarray:
    """The "uniform" baseline: equal components centred on a 5 x 4 grid of cells.

    Means sit at the centres of a 5 x 4 partition of A, ``((i + 1/2) Lx / 5,
    (j + 1/2) Ly / 4)``. For a ``n_components`` other than 20 the layout is the
    most square factorisation ``a x b = z`` with ``a >= b``. Returns (ny, nx),
    zero on the scenario's land and renormalised on water.
    """
    grid = grid or scenario.grid
    z = scenario.n_components
    b = max(d for d in range(1, int(np.sqrt(z)) + 1) if z % d == 0)
    a = z // b
    gx = (np.arange(a) + 0.5) * grid.Lx / a
    gy = (np.arange(b) + 0.5) * grid.Ly / b
    X, Y = np.meshgrid(gx, gy)
    means = np.stack([X.ravel(), Y.ravel()], axis=1)
    return gaussian_mixture(grid, means, np.ones(z), scenario.component_sigma_km,
                            scenario.land_mask(grid))
