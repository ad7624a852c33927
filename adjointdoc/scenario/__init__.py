"""The reconstructed Section VI scenario and its baseline sensor densities.

:class:`Scenario` holds every number of the paper's application example (N = 50
AUVs, r = 4 km, gamma = 3, a 90 km x 82.51 km region, T = 12 h, Dt = 10 min,
z = 20 mixture components) together with the values the paper leaves open
(target speeds, observation window, heading model, AUV speed, sigma, grid). Each
open value and the reason for it is documented in ``docs/scenario.md``.

The baselines of Table I are built here as well: :func:`random_mixture_density`
(constant mixture with seeded random means and weights, also the DOC starting
point) and :func:`uniform_mixture_density` (20 equal components on a 5 x 4 grid).
The key ``initial`` chooses the density the DOC methods start from instead
(:data:`INITIAL_DENSITIES`, or a NetCDF file; see :mod:`adjointdoc.initial`).

Modules: :mod:`~adjointdoc.scenario.model` (the Scenario, its admissible
values and its sea keys), :mod:`~adjointdoc.scenario.files` (TOML) and
:mod:`~adjointdoc.scenario.mixtures`.
"""

from adjointdoc.scenario.files import read_toml
from adjointdoc.scenario.mixtures import (
    gaussian_mixture,
    on_water,
    random_mixture_density,
    uniform_mixture_density,
)
from adjointdoc.scenario.model import (
    BOUNDS,
    FILE_KEYS,
    INITIAL_DENSITIES,
    INITIAL_FILE_SUFFIX,
    INT64_MAX,
    QUICK_RESOLUTION,
    Scenario,
    initial_allowed,
    initial_is_file,
    resolve_file_keys,
)

__all__ = [
    "Scenario",
    "BOUNDS",
    "INT64_MAX",
    "read_toml",
    "gaussian_mixture",
    "on_water",
    "random_mixture_density",
    "uniform_mixture_density",
    "QUICK_RESOLUTION",
    "INITIAL_DENSITIES",
    "INITIAL_FILE_SUFFIX",
    "initial_allowed",
    "initial_is_file",
    "FILE_KEYS",
    "resolve_file_keys",
]
