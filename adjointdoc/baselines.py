"""The baselines of Table I: readings of the random row, and the calibration.

The paper compares DOC with a "random" density, "the PDF held constant at the
random initial value", and with a uniform one (20 equal components on a 5 x 4
grid). It does not say how the random means and weights were drawn, so
:func:`random_mixture` implements the readings in :data:`READINGS`, and
:func:`random_row` reports the distribution of P_t over seeds for each.
:func:`calibrate` sets one scenario key (by default the largest target speed) so
that the uniform baseline scores the paper's 0.2978.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq
from scipy.special import erf

from adjointdoc.detection import TargetModel, probability
from adjointdoc.errors import ValidationError
from adjointdoc.grid import Grid
from adjointdoc.scenario import Scenario, on_water, uniform_mixture_density

__all__ = ["PAPER_RANDOM", "PAPER_UNIFORM", "READINGS", "random_mixture", "RandomRow",
           "random_row", "calibrate"]

#: the paper's Table I values of the two baselines
PAPER_RANDOM = 0.2122
PAPER_UNIFORM = 0.2978

#: readings of "the means and mixing proportions are given random initial values":
#: where the means are drawn, how the weights are drawn, and what happens to the part
#: of a component that falls outside the region
READINGS = {
    "region, uniform weights, renormalised": ("region", "uniform", "renormalised"),
    "region, Dirichlet weights, renormalised": ("region", "dirichlet", "renormalised"),
    "region, equal weights, renormalised": ("region", "equal", "renormalised"),
    "region, uniform weights, mass outside lost": ("region", "uniform", "lost"),
    "region, Dirichlet weights, mass outside lost": ("region", "dirichlet", "lost"),
    "square L x L, uniform weights, renormalised": ("square", "uniform", "renormalised"),
    "square L x L, uniform weights, mass outside lost": ("square", "uniform", "lost"),
}


def random_mixture(scenario: Scenario, grid: Grid | None = None, seed: int | None = None, *,
                   means: str = "region", weights: str = "uniform",
                   truncation: str = "renormalised") -> np.ndarray:
    """A random Gaussian-mixture density under one reading of the paper.

    Parameters
    ----------
    scenario : Scenario
        ``n_components`` and ``component_sigma_km`` are used.
    grid : Grid, optional
    seed : int, optional
        Default ``scenario.seed``.
    means : {"region", "square"}
        Means uniform in the region A, or uniform in the square ``[0, Lx]^2``
        (the paper's Section V writes A = [0, L] x [0, L]); means of the square
        outside A keep only their tail inside.
    weights : {"uniform", "dirichlet", "equal"}
        U(0, 1) draws normalised, Dirichlet(1) (normalised exponentials), or all
        equal.
    truncation : {"renormalised", "lost"}
        Each component truncated to A and renormalised there (the paper's "each
        density is completely within A"), or its mass outside A lost before the
        mixture is normalised (components near a wall weigh less).

    Returns
    -------
    ndarray, shape (ny, nx)
        Unit mass on the grid, zero on the scenario's land. ``means="region", weights="uniform",
        truncation="renormalised"`` draws exactly
        :func:`adjointdoc.scenario.random_mixture_density`.
    """
    for name, value, allowed in (("means", means, ("region", "square")),
                                 ("weights", weights, ("uniform", "dirichlet", "equal")),
                                 ("truncation", truncation, ("renormalised", "lost"))):
        if value not in allowed:
            raise ValidationError(f"{name}={value!r} is not a reading; allowed: {list(allowed)}")
    grid = grid or scenario.grid
    rng = np.random.default_rng(scenario.seed if seed is None else seed)
    z, sigma = scenario.n_components, scenario.component_sigma_km
    hi_y = grid.Lx if means == "square" else grid.Ly
    mu = rng.uniform([0.0, 0.0], [grid.Lx, hi_y], size=(z, 2))
    if weights == "uniform":
        w = rng.uniform(0.0, 1.0, size=z)
    elif weights == "dirichlet":
        w = rng.dirichlet(np.ones(z))
    else:
        w = np.ones(z)
    phi = np.zeros(grid.shape)
    s2 = np.sqrt(2.0) * sigma
    for (mx, my), wj in zip(mu, w / w.sum(), strict=True):
        inside = (0.25 * (erf((grid.Lx - mx) / s2) - erf(-mx / s2))
                  * (erf((grid.Ly - my) / s2) - erf(-my / s2)))
        if inside < 1e-12:
            continue  # a mean far outside the region leaves nothing inside it
        comp = grid.gaussian((mx, my), sigma**2)
        phi += wj * (inside * comp if truncation == "lost" else comp)
    return on_water(grid.normalize(phi), grid, scenario.land_mask(grid))


@dataclass
class RandomRow:
    """P_t of the random baseline over seeds, for one reading.

    Attributes
    ----------
    reading : str
    seeds : ndarray of int
    P_t : ndarray, shape (n_seeds,)
    mean, std, low, high : float
    below_paper : float
        Fraction of the seeds scoring at or below the paper's 0.2122.
    """

    reading: str
    seeds: np.ndarray
    P_t: np.ndarray
    mean: float
    std: float
    low: float
    high: float
    below_paper: float


def random_row(scenario: Scenario, seeds=range(20), readings: dict | None = None,
               model=None) -> list[RandomRow]:
    """P_t of the random baseline for every reading and seed.

    Returns
    -------
    list of RandomRow
        One per reading, in the order of ``readings`` (default :data:`READINGS`).
    """
    model = TargetModel.from_scenario(scenario) if model is None else model
    seeds = np.asarray(list(seeds), dtype=np.int64)
    if seeds.size < 1:
        raise ValidationError("seeds is empty; give at least one seed (e.g. range(20))")
    rows = []
    for name, (means, weights, truncation) in (readings or READINGS).items():
        p = np.array([probability(random_mixture(scenario, seed=int(s), means=means,
                                                 weights=weights, truncation=truncation),
                                  model, scenario.grid) for s in seeds])
        rows.append(RandomRow(reading=name, seeds=seeds, P_t=p, mean=float(p.mean()),
                              std=float(p.std(ddof=1)) if p.size > 1 else 0.0,
                              low=float(p.min()), high=float(p.max()),
                              below_paper=float(np.mean(p <= PAPER_RANDOM))))
    return rows


def calibrate(scenario: Scenario, target: float = PAPER_UNIFORM, key: str = "speed_max_kmh",
              bracket: tuple[float, float] | None = None, xtol: float = 1e-3
              ) -> tuple[Scenario, float]:
    """Set ``key`` so that the uniform baseline scores ``target``.

    Parameters
    ----------
    scenario : Scenario
    target : float
        The uniform baseline's P_t (default the paper's 0.2978).
    key : str
        A float scenario key that P_t grows with, by default ``speed_max_kmh``
        (faster targets cross more sensors within the window).
    bracket : (float, float), optional
        Search interval for the key; default ``[0.5, 2] x`` its current value.

    Returns
    -------
    scenario : Scenario
        With the calibrated value.
    P_t : float
        The uniform baseline's P_t there.

    Notes
    -----
    A Brent root search on ``P_uniform(key) - target``; the uniform baseline is
    a static density, so each evaluation is one static P_t. The detection
    kernels are rasterised on sub-samples of the cells, so P_uniform changes in
    small steps as the key moves; the calibration is accurate to one step (about
    1e-5 on the scenario grid, a few 1e-4 on coarse test grids).
    """

    v0 = float(getattr(scenario, key))
    lo, hi = bracket if bracket is not None else (0.5 * v0, 2.0 * v0)
    if key == "speed_max_kmh":
        lo = max(lo, scenario.speed_min_kmh)

    def gap(v):
        s = scenario.replace(**{key: float(v)})
        return probability(uniform_mixture_density(s), TargetModel.from_scenario(s),
                           s.grid) - target

    g_lo, g_hi = gap(lo), gap(hi)
    if g_lo * g_hi > 0:
        raise ValidationError(
            f"calibrate: the uniform P_t is {g_lo + target:.4f} at {key}={lo:g} and "
            f"{g_hi + target:.4f} at {key}={hi:g}, both on one side of the target {target}; "
            f"give a bracket that contains it"
        )
    v = brentq(gap, lo, hi, xtol=xtol)
    s = scenario.replace(**{key: float(v)})
    return s, float(gap(v) + target)
