"""Exact discrete adjoint of the transport solve and the reduced functional J(u).

The backward sweep is the transpose of the linearised forward solve, substep
by substep, so the derivative it returns is the exact derivative of the
discrete J (to round-off). Memory is O(K grid + s grid): the forward pass keeps
the density at the K + 1 interval boundaries only, and the backward sweep
recomputes the s substeps of one interval at a time.

Names follow STYLE.md: the *derivative* is the Euclidean dJ/du (one number per
control entry, what scipy and the Taylor test need); the *gradient* is its L2
Riesz representative, the derivative divided by ``cell_area * Dt``, which is
mesh independent and is what gets plotted.
"""

from __future__ import annotations

import numpy as np

from adjointdoc.errors import NumericalError
from adjointdoc.objectives import Objective
from adjointdoc.transport import TransportProblem, cell_to_face_adjoint

__all__ = ["backward_sweep", "ReducedFunctional"]


def backward_sweep(problem: TransportProblem, phi: np.ndarray, u: np.ndarray,
                   dJ_dphi: np.ndarray, *, frozen: bool | None = None):
    """Discrete costate and the transport part of dJ/du.

    Parameters
    ----------
    problem : TransportProblem
    phi : ndarray, shape (K + 1, ny, nx)
        Forward densities at the interval boundaries (from ``problem.forward``).
    u : ndarray, shape (K, 2, ny, nx)
    dJ_dphi : ndarray, shape (K + 1, ny, nx)
        Partial derivative of J with respect to every ``phi_k`` (the adjoint source).
    frozen : bool, optional
        Freeze the limiter in the adjoint (default: the discretisation's setting).

    Returns
    -------
    lam : ndarray, shape (K + 1, ny, nx)
        Discrete costate: ``lam_k`` is the total derivative dJ/dphi_k.
    du : ndarray, shape (K, 2, ny, nx)
        ``sum_k (d phi_{k+1} / d u_k)^T lam_{k+1}``, the transport part of dJ/du.

    Notes
    -----
    ``lam_K = dJ/dphi_K`` and ``lam_k = E_k^T lam_{k+1} + dJ/dphi_k``, where
    ``E_k`` is the Jacobian of the s substeps of interval k. The face-velocity
    cotangents accumulate over the substeps and map back to the cells with the
    transpose of the cell-to-face average.
    """
    from adjointdoc._kernels import transport as kt

    g = problem.grid
    K, s = problem.n_intervals, problem.substeps
    sch, lim, stp = problem.discretization.codes()
    if frozen is None:
        frozen = problem.discretization.frozen_limiter
    ax, ay = problem.faces(u)
    ax_bar = np.zeros_like(ax)
    ay_bar = np.zeros_like(ay)
    cx, cy = problem.dt / g.dx, problem.dt / g.dy
    lam = np.empty_like(phi)
    lam[K] = dJ_dphi[K]
    store = np.empty((s,) + g.shape)
    scratch = np.empty(g.shape)
    if problem.parallel:
        fwd, bwd = kt.advance_threaded, kt.advance_adjoint_threaded
    else:
        fwd, bwd = kt.advance, kt.advance_adjoint
    for k in range(K - 1, -1, -1):
        fwd(phi[k], ax[k], ay[k], cx, cy, s, sch, lim, stp, scratch, store)
        bwd(store, ax[k], ay[k], lam[k + 1], cx, cy, sch, lim, stp, bool(frozen),
            lam[k], ax_bar[k], ay_bar[k])
        lam[k] += dJ_dphi[k]
    return lam, cell_to_face_adjoint(ax_bar, ay_bar)


class ReducedFunctional:
    """``J(u) = objective(phi(u), u)`` with phi from the transport solve.

    Parameters
    ----------
    problem : TransportProblem
    phi0 : ndarray, shape (ny, nx)
        Initial density.
    objective : Objective

    Notes
    -----
    The last forward solve is cached, so ``value`` followed by ``derivative``
    at the same control costs one forward and one backward sweep.
    """

    def __init__(self, problem: TransportProblem, phi0: np.ndarray, objective: Objective):
        self.problem = problem
        self.phi0 = problem.check_density(phi0)
        self.objective = objective
        self.n_forward = 0
        self.n_backward = 0
        self._cache_u: np.ndarray | None = None
        self._cache_phi: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return self.problem.control_shape

    def state(self, u: np.ndarray) -> np.ndarray:
        """Densities ``phi(u)``, shape (K + 1, ny, nx) (cached)."""
        u = np.asarray(u, dtype=float).reshape(self.shape)
        if self._cache_u is not None and np.array_equal(u, self._cache_u):
            return self._cache_phi
        phi = self.problem.forward(self.phi0, u, validate=False)
        self.n_forward += 1
        if not np.all(np.isfinite(phi)):
            raise NumericalError(
                "the forward sweep produced NaN or inf; check the control and drift for "
                "non-finite values and the CFL settings"
            )
        self._cache_u = u.copy()
        self._cache_phi = phi
        return phi

    def value(self, u: np.ndarray) -> float:
        """J(u)."""
        u = np.asarray(u, dtype=float).reshape(self.shape)
        return float(self.objective.value(self.state(u), u, self.problem))

    def value_and_derivative(self, u: np.ndarray) -> tuple[float, np.ndarray]:
        """``(J(u), dJ/du)``; the derivative has shape (K, 2, ny, nx)."""
        u = np.asarray(u, dtype=float).reshape(self.shape)
        phi = self.state(u)
        J, dphi, du_direct = self.objective.value_and_derivative(phi, u, self.problem)
        if dphi is None:
            dphi = np.zeros_like(phi)
        _, du = backward_sweep(self.problem, phi, u, dphi)
        self.n_backward += 1
        if du_direct is not None:
            du = du + du_direct
        if not np.all(np.isfinite(du)):
            raise NumericalError(
                "the backward sweep produced NaN or inf; the objective's derivative is "
                "not finite at this control"
            )
        return float(J), du

    def derivative(self, u: np.ndarray) -> np.ndarray:
        """Euclidean derivative dJ/du, shape (K, 2, ny, nx)."""
        return self.value_and_derivative(u)[1]

    def gradient(self, u: np.ndarray) -> np.ndarray:
        """L2 Riesz representative of dJ/du: the derivative / (cell_area * Dt)."""
        return self.derivative(u) / (self.problem.grid.cell_area * self.problem.interval)

    def costate(self, u: np.ndarray) -> np.ndarray:
        """Discrete costate scaled to a field, ``lam_k / cell_area``, shape (K + 1, ny, nx).

        Notes
        -----
        ``lam_k = dJ/dphi_k`` is per cell; dividing by the cell area gives the
        field that approximates the continuous costate ``lambda(x, t_k)``.
        """
        u = np.asarray(u, dtype=float).reshape(self.shape)
        phi = self.state(u)
        _, dphi, _ = self.objective.value_and_derivative(phi, u, self.problem)
        lam, _ = backward_sweep(self.problem, phi, u, dphi)
        return lam / self.problem.grid.cell_area
