"""Exact discrete adjoint of the transport solve and the reduced functional J(u).

The backward sweep is the transpose of the linearised forward solve, substep
by substep, so the derivative it returns is the exact derivative of the
discrete J (to round-off). Memory is O(K grid + s grid): the forward pass keeps
the density at the K + 1 interval boundaries only, and the backward sweep
recomputes the s substeps of one interval at a time.

Names: the *derivative* is the Euclidean dJ/du (one number per
control entry, what scipy and the Taylor test need); the *gradient* is its L2
Riesz representative, the derivative divided by ``cell_area * Dt``, which is
mesh independent and is what gets plotted.
"""

from __future__ import annotations

import numpy as np

from adjointdoc.errors import NumericalError
from adjointdoc.objectives import Objective
from adjointdoc.transport import TransportProblem

__all__ = ["backward_sweep", "ReducedFunctional"]


def backward_sweep(problem: TransportProblem, phi: np.ndarray, u: np.ndarray,
                   dJ_dphi: np.ndarray, *, frozen: bool | None = None,
                   keep_costate: bool = True):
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
    keep_costate : bool
        If false, only two costate levels are kept (the derivative alone is wanted)
        and ``lam`` is returned as None.

    Returns
    -------
    lam : ndarray, shape (K + 1, ny, nx), or None
        Discrete costate: ``lam_k`` is the total derivative dJ/dphi_k.
    du : ndarray, shape (K, 2, ny, nx)
        ``sum_k (d phi_{k+1} / d u_k)^T lam_{k+1}``, the transport part of dJ/du.

    Notes
    -----
    ``lam_K = dJ/dphi_K`` and ``lam_k = E_k^T lam_{k+1} + dJ/dphi_k``, where
    ``E_k`` is the Jacobian of the s substeps of interval k. The face-velocity
    cotangents accumulate over the substeps and map back to the cells with the
    transpose of the cell-to-face average (``faces_from_cells_adjoint``).
    """
    from adjointdoc._kernels import transport as kt

    g = problem.grid
    K, s = problem.n_intervals, problem.substeps
    sch, lim, stp = problem.discretization.codes()
    if frozen is None:
        frozen = problem.discretization.frozen_limiter
    u_bar = np.empty(problem.control_shape)
    cx, cy = problem.dt / g.dx, problem.dt / g.dy
    # without keep_costate, levels k and k+1 alternate in a two-level ring
    lam = np.empty_like(phi) if keep_costate else np.empty((2,) + g.shape)
    depth = K + 1 if keep_costate else 2
    lam[K % depth] = dJ_dphi[K]
    store = np.empty((s,) + g.shape) if s > 1 else None
    scratch = np.empty(g.shape)
    if problem.parallel:
        fwd, bwd = kt.advance_threaded, kt.advance_adjoint_threaded
    else:
        fwd, bwd = kt.advance, kt.advance_adjoint
    ax, ay = np.empty((g.ny, g.nx + 1)), np.empty((g.ny + 1, g.nx))
    ax_bar, ay_bar = np.empty_like(ax), np.empty_like(ay)
    for k in range(K - 1, -1, -1):
        problem.faces_at(u, k, ax, ay)
        ax_bar[:] = 0.0
        ay_bar[:] = 0.0
        if s == 1:
            # the interval's only substep starts from the stored boundary state
            sub = phi[k : k + 1]
        else:
            fwd(phi[k], ax, ay, cx, cy, s, sch, lim, stp, scratch, store)
            sub = store
        lk = lam[k % depth]
        bwd(sub, ax, ay, lam[(k + 1) % depth], cx, cy, sch, lim, stp, bool(frozen),
            lk, ax_bar, ay_bar)
        lk += dJ_dphi[k]
        kt.faces_from_cells_adjoint(ax_bar, ay_bar, u_bar[k])
        # the sums are on data still in cache: a cheap NaN/inf check per interval
        if not (np.isfinite(lk.sum()) and np.isfinite(u_bar[k].sum())):
            raise NumericalError(
                f"the backward sweep produced NaN or inf in interval {k} (t = "
                f"{k * problem.interval:.4g} h); the objective's derivative is not finite there"
            )
    return (lam if keep_costate else None), u_bar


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

    def state(self, u: np.ndarray, *, cache: bool = True) -> np.ndarray:
        """Densities ``phi(u)``, shape (K + 1, ny, nx).

        With ``cache`` the result is kept for the next call at the same control
        (this costs a copy of ``u``; the optimisers' combined value-and-derivative
        calls skip it).
        """
        u = np.asarray(u, dtype=float).reshape(self.shape)
        if self._cache_u is not None and np.array_equal(u, self._cache_u):
            return self._cache_phi
        phi = self.problem.forward(self.phi0, u, validate=False)
        self.n_forward += 1
        # mass per interval: a cheap pass that also catches NaN and inf
        mass = phi.sum(axis=(1, 2))
        if not np.all(np.isfinite(mass)):
            k = int(np.argmin(np.isfinite(mass)))
            raise NumericalError(
                f"the forward sweep produced NaN or inf by interval {k - 1} (t = "
                f"{(k - 1) * self.problem.interval:.4g} h); check the control and drift for "
                f"non-finite values and the CFL settings"
            )
        if cache:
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
        phi = self.state(u, cache=False)
        J, dphi, du_direct = self.objective.value_and_derivative(phi, u, self.problem)
        if dphi is None:
            dphi = np.zeros_like(phi)
        _, du = backward_sweep(self.problem, phi, u, dphi, keep_costate=False)
        self.n_backward += 1
        if du_direct is not None:
            du += du_direct
            if not np.isfinite(du.sum()):
                raise NumericalError("the objective's derivative in u is not finite")
        if not np.isfinite(J):
            raise NumericalError(f"the objective value is {J} at this control")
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
