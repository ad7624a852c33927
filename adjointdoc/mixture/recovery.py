"""Velocities that realise a density path, and the transport residual (20).

:func:`recover_velocity` is the unconstrained minimum-energy velocity of each
interval by a weighted Poisson solve (what the paper's NLP path needs, at any
speed); :func:`transport_residual` measures how well a velocity realises a path.
:func:`realise_path` flies a path: per interval, the least-energy control on the
speed disk that carries the density flown so far to the next level, so that the
flown density is the real transport of the first level.
See ``docs/mixture.md``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.controls import optimality_residual, project
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.objectives import ControlEffort, TerminalTrackingTerm
from adjointdoc.optimize import projected_lbfgs
from adjointdoc.transport import TransportProblem

__all__ = ["VelocityRecovery", "recover_velocity", "transport_residual", "RealisedPath",
           "realise_path"]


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


# ============================================= the flown path, on the disk
@dataclass
class RealisedPath:
    """A control on the speed disk and the density it really transports, from :func:`realise_path`.

    Attributes
    ----------
    velocity : ndarray, shape (K, 2, ny, nx)
        The control of every interval, ``|u| <= u_max`` in every cell, km/h: the
        feed-forward law the agents fly.
    density : ndarray, shape (K + 1, ny, nx)
        The flown density: ``density[0]`` is the path's first level and
        ``density[k + 1]`` is ``density[k]`` transported over interval k by
        ``velocity[k]`` (the problem's own scheme and substeps).
    gap_l1 : ndarray, shape (K + 1,)
        ``dA sum |density_k - path_k|``: the mass fraction the flown path misplaces
        with respect to the planned path at every level (0 at level 0).
    rms_speed : ndarray, shape (K,)
        Mass-weighted RMS speed of each interval, ``sqrt(E_k / Dt)`` with ``E_k``
        the kinetic energy charged by :class:`adjointdoc.objectives.ControlEffort`, km/h.
    objective : ndarray, shape (K,)
        ``J_k`` at each interval's solution (see :func:`realise_path`).
    status : list of str
        The optimiser's status per interval.
    iterations : ndarray of int, shape (K,)
    converged : bool
        Every interval's solve passed its stopping test.
    message : str
    seconds : float
    """

    velocity: np.ndarray
    density: np.ndarray
    gap_l1: np.ndarray
    rms_speed: np.ndarray
    objective: np.ndarray
    status: list
    iterations: np.ndarray
    converged: bool
    message: str
    seconds: float


def _zero_residual(J, u_max: float) -> float:
    """The projected residual of J at the zero control, in the L2 norm of the optimisers."""

    w = J.problem.l2_weight
    zero = np.zeros(J.shape)
    return optimality_residual(J.derivative(zero) / w, zero, u_max, weight=w)


def realise_path(
    path: Any,
    problem: TransportProblem,
    *,
    start: Any = None,
    path_tol: float = 1e-2,
    maxiter: int = 500,
    rtol: float = 1e-2,
    ftol: float = 1e-3,
    window: int = 10,
    callback: Any = None,
) -> RealisedPath:
    """Fly a density path: per interval, the least-energy control on the disk that follows it.

    Parameters
    ----------
    path : ndarray, shape (K + 1, ny, nx)
        Planned densities at the interval boundaries, each of unit mass and
        non-negative; ``path[0]`` is where the flight starts.
    problem : TransportProblem
        K intervals of length Dt on the path's grid; its speed bound is the
        disk's radius u_max, its scheme and substeps transport the density.
        A drift must be static (one field for every interval).
    start : ndarray, shape (K, 2, ny, nx), optional
        First guess of every interval's control (projected onto the disk);
        default: the unconstrained minimum-energy velocity from the flown
        density to the next level (:func:`recover_velocity`), projected onto
        the disk.
    path_tol : float
        The relative L2 error of a level that costs as much as flying all the
        mass at u_max for a whole interval (see Notes); 0 < path_tol < 1.
    maxiter, rtol, ftol, window
        Stopping rule of each interval's :func:`adjointdoc.optimize.projected_lbfgs`:
        converged when the projected residual is at most ``rtol`` times its
        value at the zero control (the interval's own scale, whatever the
        start), or when J_k improved by at most ``ftol`` (relative) over the
        last ``window`` iterations; see ``docs/mixture.md`` for the values.
    callback : callable, optional
        ``callback(k, K, result)`` after interval k's solve.

    Returns
    -------
    RealisedPath

    Notes
    -----
    With psi_0 = path_0, interval k minimises over ``|u| <= u_max``

        J_k(u) = |T_k(u) psi_k - path_{k+1}|^2 / (2 path_tol^2 |path_{k+1}|^2)
                 + E_k(psi_k, u) / (2 u_max^2 Dt),

    with ``T_k(u)`` the discrete transport over the interval and ``E_k`` the
    kinetic energy ``int_k int psi |u|^2`` of the mass that moves (L2 norms on
    the grid). Then ``psi_{k+1} = T_k(u_k) psi_k``. The energy term is at most
    1/2, so the tracking term dominates until the relative error is of order
    path_tol; among controls that follow the path equally well, the least
    kinetic energy wins: a penalty form of the minimum-energy (Benamou-Brenier)
    transport from psi_k to path_{k+1} with the velocity constant on the
    interval and confined to the disk. Each interval starts from the density
    really flown so far, so ``density`` is by construction the transport of
    ``path[0]`` by ``velocity`` and the errors do not accumulate unseen: they
    are ``gap_l1``.
    """

    t0 = time.perf_counter()
    grid, K, dt, u_max = problem.grid, problem.n_intervals, problem.interval, problem.speed_bound
    path = grid.check_field("path", path, lead=(K + 1,))
    for k in range(K + 1):
        # every level is a density: finite, non-negative, unit mass (the Poisson first
        # guess needs equal masses, and the tracking scale a non-zero level)
        problem.check_density(path[k], f"path[{k}]")
    if not (isinstance(path_tol, int | float) and 0 < path_tol < 1):
        raise ValidationError(
            f"path_tol={path_tol!r} must lie in 0 < path_tol < 1 (a relative L2 error of a "
            f"level); use e.g. path_tol=1e-2"
        )
    if problem.drift is not None and problem.drift.ndim != 3:
        raise ValidationError(
            f"realise_path needs a static drift of shape (2, ny, nx), not "
            f"{problem.drift.shape}: a one-interval problem sizes its substeps from its own "
            f"drift, so the flight would not be the horizon's transport; pass one drift "
            f"field for every interval"
        )
    if start is not None:
        start = np.asarray(start, dtype=float)
        if start.shape != problem.control_shape:
            raise ShapeError(
                f"start has shape {start.shape}, expected (K, 2, ny, nx) = "
                f"{problem.control_shape}"
            )
    one = TransportProblem(grid, dt, 1, u_max, drift=problem.drift,
                           discretization=problem.discretization)
    effort = ControlEffort(1.0 / (u_max**2 * dt))
    velocity = np.zeros(problem.control_shape)
    density = np.empty_like(path)
    density[0] = path[0]
    rms = np.zeros(K)
    objective = np.zeros(K)
    status: list[str] = []
    iterations = np.zeros(K, dtype=int)
    for k in range(K):
        target = path[k + 1]
        scale = 1.0 / (path_tol**2 * grid.integrate(target**2))
        # a transported density may carry round-off negatives in its far tails (~1e-90):
        # the next interval starts from the flown density with those set to zero
        psi = np.maximum(density[k], 0.0)
        J = ReducedFunctional(one, psi, scale * TerminalTrackingTerm(target) + effort)
        if start is None:
            # the weighted Poisson solve is the exact minimum-energy field without the disk;
            # from it L-BFGS ends lower than from a mixture's own barycentric velocity
            # (measured: docs/devnotes/mixture.md)
            u = project(recover_velocity(np.stack([psi, target]), grid, dt).velocity, u_max)
        else:
            u = project(start[k : k + 1], u_max)
        res = projected_lbfgs(J, u, u_max=u_max, maxiter=maxiter, rtol=rtol, ftol=ftol,
                              window=window, reference_residual=_zero_residual(J, u_max))
        u = res.u
        velocity[k] = u[0]
        phi = J.state(u)
        density[k + 1] = phi[-1]
        rms[k] = np.sqrt(2.0 * effort.value(phi, u, one) * u_max**2)
        objective[k] = res.J
        status.append(res.status)
        iterations[k] = res.n_iter
        if callback is not None:
            callback(k, K, res)
    gap = np.abs(density - path).sum(axis=(1, 2)) * grid.cell_area
    n_conv = status.count("converged")
    message = (f"{n_conv} of {K} intervals converged ({int(iterations.sum())} iterations); "
               f"largest gap to the path {gap.max():.3g} of the mass")
    return RealisedPath(velocity=velocity, density=density, gap_l1=gap, rms_speed=rms,
                        objective=objective, status=status, iterations=iterations,
                        converged=n_conv == K, message=message,
                        seconds=time.perf_counter() - t0)
