"""Velocities that realise a density path, and the transport residual (20).

:func:`recover_velocity` is the unconstrained minimum-energy velocity of each
interval by a weighted Poisson solve (what the paper's NLP path needs, at any
speed); :func:`transport_residual` measures how well a velocity realises a path.
See ``docs/mixture.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid

__all__ = ["VelocityRecovery", "recover_velocity", "transport_residual"]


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
