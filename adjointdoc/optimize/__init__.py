"""Optimisers of the reduced functional J(u) on the admissible controls.

The admissible set is the speed disk ``|u(x, t)| <= u_max`` in every cell and
interval (:mod:`adjointdoc.controls`), the top speed the vehicles obey.

* :func:`projected_lbfgs` — the default: limited-memory BFGS in the L2 metric
  with the disk as a two-metric projection (the curvature pairs act on the free
  directions, an epsilon-active set keeps cells on the rim, and a projected
  Armijo search along the arc ``P(u + t d)``).
* :func:`projected_gradient` — spectral (Barzilai–Borwein) projected gradient on
  the disk with an Armijo line search.
* :func:`fbsm` — the forward–backward sweep: forward transport, backward costate,
  and the control update from the control condition dH/du = 0 (17): the
  pointwise minimiser over the disk of the Hamiltonian augmented by a proximal
  term, with an acceptance test on J and Anderson acceleration of the sweeps.
* :func:`lbfgsb` — scipy's L-BFGS-B on the box ``|u_x|, |u_y| <= u_max``, an
  explicit opt-in that is not admissible (it warns).

Each stops on a tolerance — the relative projected residual in the L2 inner
product, or the relative decrease of J over a window of iterations — records
J, the projected residual, the step and the wall time per iteration, and
returns an :class:`OptimizeResult` whose ``status`` says honestly how it
stopped. :func:`adjointdoc.io.optimum_dataset` writes it, with its history, as
the solution Dataset.

Modules: :mod:`~adjointdoc.optimize.result`, :mod:`~adjointdoc.optimize.loop`
(the bookkeeping they share), one per optimiser family
(:mod:`~adjointdoc.optimize.lbfgs`, :mod:`~adjointdoc.optimize.spg`,
:mod:`~adjointdoc.optimize.fbsm`, :mod:`~adjointdoc.optimize.lbfgsb`) and
:mod:`~adjointdoc.optimize.registry` (the names).
"""

from adjointdoc.optimize.fbsm import fbsm
from adjointdoc.optimize.lbfgs import projected_lbfgs
from adjointdoc.optimize.lbfgsb import lbfgsb
from adjointdoc.optimize.registry import METHODS, method_name, minimize
from adjointdoc.optimize.result import OptimizeResult
from adjointdoc.optimize.spg import projected_gradient
from adjointdoc.optimize.strategies import Checkpointing, LineSearch

__all__ = ["OptimizeResult", "Checkpointing", "LineSearch", "METHODS", "method_name",
           "projected_lbfgs", "projected_gradient", "fbsm", "lbfgsb", "minimize"]
