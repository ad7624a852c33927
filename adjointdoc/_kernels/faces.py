"""Cell-centred velocities to face-normal velocities, and the transpose (NumPy).

The vectorised map of whole control paths; ``transport.faces_from_cells`` is
the compiled per-interval kernel of the same average. Re-exported by
:mod:`adjointdoc.transport`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["cell_to_face", "cell_to_face_adjoint", "open_faces"]


def cell_to_face(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map cell-centred velocities to face-normal velocities.

    Parameters
    ----------
    u : ndarray, shape (..., 2, ny, nx)

    Returns
    -------
    ax : ndarray, shape (..., ny, nx + 1)
    ay : ndarray, shape (..., ny + 1, nx)

    Notes
    -----
    ``a_{i-1/2} = (u_{i-1} + u_i) / 2`` on interior faces, zero on the walls.
    """
    ux, uy = u[..., 0, :, :], u[..., 1, :, :]
    lead = ux.shape[:-2]
    ny, nx = ux.shape[-2:]
    ax = np.zeros(lead + (ny, nx + 1))
    ay = np.zeros(lead + (ny + 1, nx))
    ax[..., :, 1:-1] = 0.5 * (ux[..., :, :-1] + ux[..., :, 1:])
    ay[..., 1:-1, :] = 0.5 * (uy[..., :-1, :] + uy[..., 1:, :])
    return ax, ay


def cell_to_face_adjoint(ax_bar: np.ndarray, ay_bar: np.ndarray) -> np.ndarray:
    """Transpose of :func:`cell_to_face`.

    Parameters
    ----------
    ax_bar : ndarray, shape (..., ny, nx + 1)
    ay_bar : ndarray, shape (..., ny + 1, nx)

    Returns
    -------
    ndarray, shape (..., 2, ny, nx)
    """
    lead = ax_bar.shape[:-2]
    ny, nx = ay_bar.shape[-2] - 1, ay_bar.shape[-1]
    u_bar = np.zeros(lead + (2, ny, nx))
    gx = ax_bar[..., :, 1:-1]
    u_bar[..., 0, :, :-1] += 0.5 * gx
    u_bar[..., 0, :, 1:] += 0.5 * gx
    gy = ay_bar[..., 1:-1, :]
    u_bar[..., 1, :-1, :] += 0.5 * gy
    u_bar[..., 1, 1:, :] += 0.5 * gy
    return u_bar


def open_faces(land: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which faces sensors may cross: 1 between two water cells, 0 elsewhere.

    Parameters
    ----------
    land : ndarray of bool, shape (ny, nx)
        True on land cells.

    Returns
    -------
    ox : ndarray, shape (ny, nx + 1)
    oy : ndarray, shape (ny + 1, nx)
        Float 0/1 factors of the face velocities; the walls are closed.

    Notes
    -----
    A face velocity multiplied by its factor carries no flux between water and
    land, so a density that is zero on land stays zero there and the mass on
    water is conserved.
    """
    water = ~np.asarray(land, dtype=bool)
    ny, nx = water.shape
    ox = np.zeros((ny, nx + 1))
    oy = np.zeros((ny + 1, nx))
    ox[:, 1:-1] = water[:, :-1] & water[:, 1:]
    oy[1:-1, :] = water[:-1, :] & water[1:, :]
    return ox, oy
