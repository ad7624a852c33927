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

That path moves mass faster than u_max. :func:`solve_flyable_mixture` (beyond the
paper) holds every component's mass fixed, so that the path is transported by a
velocity inside the speed disk (:func:`barycentric_velocity`), and flies it with
:func:`realise_path`: the least-energy control on the disk, interval by interval,
whose density is the real transport of phi_0.

Modules: :mod:`~adjointdoc.mixture.series` (the map and its derivatives),
:mod:`~adjointdoc.mixture.recovery` (velocities and the flight),
:mod:`~adjointdoc.mixture.nlp` (the paper's NLP, its result in :mod:`~adjointdoc.mixture.result`),
:mod:`~adjointdoc.mixture.flyable`.

Public entry points: :func:`initial_mixture`, :func:`mixture_series`,
:func:`mixture_jvp`, :func:`mixture_vjp`, :func:`knot_matrix`,
:func:`barycentric_velocity`, :func:`recover_velocity`, :func:`transport_residual`,
:class:`VelocityRecovery`, :func:`realise_path`, :class:`RealisedPath`,
:class:`MixtureResult`, :func:`solve_mixture`, :class:`FlyableResult`,
:func:`solve_flyable_mixture`. See ``docs/mixture.md``.
"""

from adjointdoc.mixture.flyable import FlyableResult, solve_flyable_mixture
from adjointdoc.mixture.nlp import solve_mixture
from adjointdoc.mixture.recovery import (
    RealisedPath,
    VelocityRecovery,
    realise_path,
    recover_velocity,
    transport_residual,
)
from adjointdoc.mixture.result import MixtureResult
from adjointdoc.mixture.series import (
    barycentric_velocity,
    initial_mixture,
    knot_matrix,
    mixture_jvp,
    mixture_series,
    mixture_vjp,
)

__all__ = [
    "initial_mixture",
    "mixture_series",
    "mixture_jvp",
    "mixture_vjp",
    "knot_matrix",
    "barycentric_velocity",
    "VelocityRecovery",
    "recover_velocity",
    "transport_residual",
    "MixtureResult",
    "solve_mixture",
    "RealisedPath",
    "realise_path",
    "FlyableResult",
    "solve_flyable_mixture",
]
