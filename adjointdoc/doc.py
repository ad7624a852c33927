"""Distributed optimal control of the paper's sensor network by the adjoint method.

:func:`solve_adjoint_doc` maximises the track-detection probability P_t over
the 12 h horizon: the density starts from the random initial mixture and moves
under the shared control ``u`` with ``|u_x|, |u_y| <= u_max`` (the AUV speed),
subject to the continuity equation. The reduced gradient comes from the exact
discrete adjoint, and the optimiser is one of :mod:`adjointdoc.optimize`.

:func:`solve_static_optimum` finds the best *stationary* density for the same
target model, optimised without dynamics: the reference that tells how much the
time-varying control adds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.detection import TargetModel, TrackDetectionObjective, probability_and_derivative
from adjointdoc.grid import Grid
from adjointdoc.objectives import ControlEffort
from adjointdoc.optimize import OptimizeResult, minimize
from adjointdoc.scenario import Scenario, random_mixture_density
from adjointdoc.transport import Discretization, TransportProblem

__all__ = ["transport_problem", "doc_functional", "solve_adjoint_doc", "StaticResult",
           "solve_static_optimum"]


def transport_problem(scenario: Scenario, grid: Grid | None = None) -> TransportProblem:
    """The continuity-equation problem of a scenario (grid, Dt, K, u_max, scheme)."""
    grid = scenario.grid if grid is None else grid
    disc = Discretization(scenario.scheme, scenario.limiter, scenario.stepper)
    return TransportProblem(grid, scenario.interval_hours, scenario.n_intervals,
                            scenario.u_max_kmh, discretization=disc)


def doc_functional(scenario: Scenario, *, model: TargetModel | None = None,
                   phi0: np.ndarray | None = None, eps: float | None = None,
                   workers: int = 1) -> ReducedFunctional:
    """Reduced functional ``J(u) = -P_t(phi(u)) + eps * effort(u)``.

    Parameters
    ----------
    eps : float, optional
        Weight of the control effort ``(eps/2) int phi |u|^2``; default
        ``scenario.control_effort``.
    """
    problem = transport_problem(scenario)
    model = TargetModel.from_scenario(scenario) if model is None else model
    phi0 = random_mixture_density(scenario, problem.grid) if phi0 is None else phi0
    eps = scenario.control_effort if eps is None else eps
    objective = TrackDetectionObjective(model, workers=workers)
    if eps > 0:
        objective = objective + ControlEffort(eps)
    return ReducedFunctional(problem, phi0, objective)


def solve_adjoint_doc(scenario: Scenario, *, method: str = "lbfgsb", maxiter: int = 60,
                      rtol: float = 1e-4, eps: float | None = None,
                      model: TargetModel | None = None, u0: np.ndarray | None = None,
                      workers: int = 1, callback=None) -> tuple[OptimizeResult, ReducedFunctional]:
    """Maximise P_t by the adjoint method.

    Returns
    -------
    result : OptimizeResult
        ``result.J`` is ``-P_t + effort``; the history holds J per iteration.
    functional : ReducedFunctional
        For the density path (``functional.state(result.u)``) and the dataset.
    """
    J = doc_functional(scenario, model=model, eps=eps, workers=workers)
    u0 = J.problem.zero_control() if u0 is None else u0
    result = minimize(J, u0, method=method, maxiter=maxiter, rtol=rtol, callback=callback)
    return result, J


@dataclass
class StaticResult:
    """Best stationary density for a target model.

    Attributes
    ----------
    density : ndarray, shape (ny, nx)
    P_t : float
    history : list of float
        P_t per L-BFGS iteration.
    status, message : str
    seconds : float
    """

    density: np.ndarray
    P_t: float
    history: list
    status: str
    message: str
    seconds: float


def solve_static_optimum(scenario: Scenario, *, model: TargetModel | None = None,
                         start: np.ndarray | None = None, maxiter: int = 150,
                         workers: int = 1) -> StaticResult:
    """Maximise P_t over stationary densities (no dynamics).

    Notes
    -----
    The density is the softmax ``phi = e^theta / (dA sum e^theta)`` of free
    logits, so it stays positive with unit mass, and
    ``dP/dtheta = phi (g - <g, phi> dA)`` with ``g = dP/dphi``. L-BFGS works on
    theta. The start (default: the uniform mixture) only sets the basin.
    """
    from scipy.optimize import minimize as sp_minimize

    from adjointdoc.scenario import uniform_mixture_density

    grid = scenario.grid
    model = TargetModel.from_scenario(scenario) if model is None else model
    start = uniform_mixture_density(scenario, grid) if start is None else start
    theta0 = np.log(np.maximum(start, 1e-300 + 1e-12 * start.max())).ravel()
    dA = grid.cell_area
    hist: list[float] = []

    def phi_of(theta):
        e = np.exp(theta - theta.max())
        return (e / (e.sum() * dA)).reshape(grid.shape)

    def fun(theta):
        phi = phi_of(theta)
        P, g = probability_and_derivative(phi, model, grid, workers=workers)
        gt = phi * (g - np.sum(g * phi) * dA)
        return -P, -gt.ravel()

    t0 = time.perf_counter()
    res = sp_minimize(fun, theta0, jac=True, method="L-BFGS-B",
                      callback=lambda th: hist.append(-fun(th)[0]),
                      options={"maxiter": maxiter, "ftol": 1e-10, "gtol": 1e-9})
    phi = phi_of(res.x)
    status = "converged" if res.success else ("max_iterations" if res.nit >= maxiter
                                              else "line_search_failed")
    return StaticResult(density=phi, P_t=float(-res.fun), history=hist, status=status,
                        message=str(res.message), seconds=time.perf_counter() - t0)
