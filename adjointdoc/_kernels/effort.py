"""Numba kernels of the control effort: the upwind face states and their transpose.

Contract (shared with :mod:`adjointdoc._kernels.transport`): plain float64
C-contiguous arrays in, results written into preallocated outputs, no
validation. :class:`adjointdoc.objectives.ControlEffort` calls them.

The effort charges ``eps/2 phi_f a^2`` on every interior face, where ``a`` is
the face velocity of the control and ``phi_f`` the face state the flux carries:
the donor cell value, or the limited MUSCL reconstruction, upwind of the
*transport* velocity ``u + w``. So the kernels are

* :func:`face_states`: ``phi -> (S_x, S_y)``, the face states on the x and y
  faces (walls zero), nonlinear in ``phi`` for MUSCL through the limiter;
* :func:`face_states_adjoint`: the transpose of its linearisation;
* :func:`effort_path` / :func:`effort_path_parallel`: the effort of every
  interval with its derivatives in ``phi`` and ``u``.

NumPy twins: ``reference.upwind_states`` / ``upwind_states_adjoint`` /
``upwind_states_tlm`` and ``reference.control_effort``.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from adjointdoc._kernels.transport import (
    DONOR,
    _cell_cotangents_y,
    _gather_row_y,
    _pullback_buffers,
    _slope_pullback_x,
    _slope_row_x,
    _slope_row_y,
    faces_from_cells,
    faces_from_cells_adjoint,
)


@njit(cache=True, error_model="numpy")
def _face_states(phi, ax, ay, scheme, limiter, sx, sy):
    ny, nx = phi.shape
    s = np.zeros(nx)  # x slopes of row j (donor: zero, so one loop serves both schemes)
    for j in range(ny):
        sx[j, 0] = 0.0
        sx[j, nx] = 0.0
        if scheme != DONOR:
            _slope_row_x(phi, j, limiter, s)
        for i in range(1, nx):
            left = phi[j, i - 1] + 0.5 * s[i - 1]
            right = phi[j, i] - 0.5 * s[i]
            sx[j, i] = left if ax[j, i] >= 0.0 else right
    lo = np.zeros(nx)  # y slopes of row j - 1 and row j
    hi = np.zeros(nx)
    sy[0, :] = 0.0
    sy[ny, :] = 0.0
    for j in range(1, ny):  # y face j lies between rows j - 1 and j
        if scheme != DONOR:
            _slope_row_y(phi, j, limiter, hi)
        for i in range(nx):
            lower = phi[j - 1, i] + 0.5 * lo[i]
            upper = phi[j, i] - 0.5 * hi[i]
            sy[j, i] = lower if ay[j, i] >= 0.0 else upper
        lo[:] = hi


@njit(cache=True)
def face_states(phi, ax, ay, scheme, limiter, sx, sy):
    """Face states of the flux, upwind of the face velocities ``ax``/``ay``.

    Parameters
    ----------
    phi : (ny, nx)
    ax, ay : (ny, nx + 1), (ny + 1, nx)
        Face velocities that decide the upwind side (``a >= 0``: the left/lower cell).
    sx, sy : (ny, nx + 1), (ny + 1, nx)
        Overwritten with the states; wall faces get zero.

    Notes
    -----
    Donor cell: ``S = phi_upwind``. MUSCL: ``S = phi_i + s_i / 2`` from the left
    or ``phi_{i+1} - s_{i+1} / 2`` from the right, with the limited slopes of the
    transport kernels (twin: ``reference.upwind_states``).
    """
    _face_states(phi, ax, ay, scheme, limiter, sx, sy)


@njit(cache=True, error_model="numpy")
def _face_states_adjoint(phi, ax, ay, bx, by, scheme, limiter, frozen, phi_bar):
    ny, nx = phi.shape
    # lb: cotangent of the left state of the face right of each cell, rb: of the right
    # state of the face left of it (the ring's dm/dp stay zero for donor cell)
    lb, rb, acc, sb, dmx, dpx, lr, dmy, dpy, zero = _pullback_buffers(nx)
    donor = scheme == DONOR
    _states_cotangents_y(phi, ay, by, 0, limiter, frozen, donor, lb, rb, lr, dmy, dpy, sb)
    for j in range(ny):
        if j + 1 < ny:
            _states_cotangents_y(phi, ay, by, j + 1, limiter, frozen, donor, lb, rb, lr, dmy,
                                 dpy, sb)
        # wall faces carry no state: their cotangents are ignored
        for i in range(nx - 1):
            lb[i] = bx[j, i + 1] if ax[j, i + 1] >= 0.0 else 0.0
        lb[nx - 1] = 0.0
        rb[0] = 0.0
        for i in range(1, nx):
            rb[i] = bx[j, i] if ax[j, i] < 0.0 else 0.0
        if donor:
            for i in range(nx):
                acc[i] = lb[i] + rb[i]
        else:
            _slope_pullback_x(phi, j, limiter, frozen, lb, rb, acc, sb, dmx, dpx)
        _gather_row_y(j, ny, zero, acc, lr, dmy, dpy, zero, phi_bar[j])


@njit(cache=True, inline="always")
def _states_cotangents_y(phi, ay, by, r, limiter, frozen, donor, lb, rb, lr, dmy, dpy, sb):
    # row r into ring slot r % 3: lb/rb from the y faces above and below it
    ny, nx = phi.shape
    if r + 1 < ny:
        for i in range(nx):
            lb[i] = by[r + 1, i] if ay[r + 1, i] >= 0.0 else 0.0
    else:
        lb[:] = 0.0
    if r > 0:
        for i in range(nx):
            rb[i] = by[r, i] if ay[r, i] < 0.0 else 0.0
    else:
        rb[:] = 0.0
    k = r % 3
    if donor:
        for i in range(nx):
            lr[k, i] = lb[i] + rb[i]
    else:
        _cell_cotangents_y(phi, r, limiter, frozen, lb, rb, lr[k], dmy[k], dpy[k], sb)


@njit(cache=True, error_model="numpy")
def face_states_adjoint(phi, ax, ay, bx, by, scheme, limiter, frozen, phi_bar):
    """Transpose of :func:`face_states` linearised at ``phi``, applied to ``(bx, by)``.

    ``bx`` (ny, nx + 1) and ``by`` (ny + 1, nx) are cotangents of the states (their
    wall entries are ignored); ``phi_bar`` (ny, nx) is overwritten. ``frozen``
    freezes the van Leer weights as in the transport adjoint.
    """
    _face_states_adjoint(phi, ax, ay, bx, by, scheme, limiter, frozen, phi_bar)


@njit(cache=True, error_model="numpy")
def _effort_interval(phi, u, w, scheme, limiter, frozen, c, phi_bar, u_bar):
    # c sum_faces S a^2 for one interval; phi_bar = S'^T (c a^2) and u_bar from the
    # face cotangent 2 c S a (the upwind side is piecewise constant in u)
    ny, nx = phi.shape
    aux = np.empty((ny, nx + 1))
    auy = np.empty((ny + 1, nx))
    faces_from_cells(u, np.empty((0, 0, 0)), aux, auy)
    if w.shape[0] > 0:
        avx = np.empty((ny, nx + 1))
        avy = np.empty((ny + 1, nx))
        faces_from_cells(u, w, avx, avy)
    else:
        avx = aux
        avy = auy
    sx = np.empty((ny, nx + 1))
    sy = np.empty((ny + 1, nx))
    _face_states(phi, avx, avy, scheme, limiter, sx, sy)
    bx = np.empty((ny, nx + 1))
    by = np.empty((ny + 1, nx))
    e = 0.0
    for j in range(ny):
        for i in range(nx + 1):
            a = aux[j, i]
            e += sx[j, i] * a * a
            bx[j, i] = c * a * a
            sx[j, i] = 2.0 * c * sx[j, i] * a
    for j in range(ny + 1):
        for i in range(nx):
            a = auy[j, i]
            e += sy[j, i] * a * a
            by[j, i] = c * a * a
            sy[j, i] = 2.0 * c * sy[j, i] * a
    _face_states_adjoint(phi, avx, avy, bx, by, scheme, limiter, frozen, phi_bar)
    faces_from_cells_adjoint(sx, sy, u_bar, 0.5)
    return c * e


@njit(cache=True, error_model="numpy")
def effort_path(phi, u, w, scheme, limiter, frozen, c, phi_bar, u_bar, energy):
    """Control effort of every interval and its derivatives, serial.

    Parameters
    ----------
    phi : (K + 1, ny, nx) or (K, ny, nx)
        Densities; interval k charges ``phi[k]``, the one at its start.
    u : (K, 2, ny, nx)
        Control.
    w : (Kw, 2, ny, nx)
        Drift: Kw = 0 (none), 1 (static) or K (one per interval); it only picks
        the upwind side.
    c : float
        ``eps Dt dA / 2``.
    phi_bar : (K, ny, nx)
        Overwritten with ``dJ/dphi_k``.
    u_bar : (K, 2, ny, nx)
        Overwritten with ``dJ/du_k``.
    energy : (K,)
        Overwritten with the effort of each interval (sum them in order: the
        total does not depend on the number of threads).
    """
    K = u.shape[0]
    for k in range(K):
        wk = w[k] if w.shape[0] > 1 else (w[0] if w.shape[0] == 1 else np.empty((0, 0, 0)))
        energy[k] = _effort_interval(phi[k], u[k], wk, scheme, limiter, frozen, c, phi_bar[k],
                                     u_bar[k])


@njit(cache=True, parallel=True, error_model="numpy")
def effort_path_parallel(phi, u, w, scheme, limiter, frozen, c, phi_bar, u_bar, energy):
    """Thread-parallel twin of :func:`effort_path` (the intervals are independent)."""
    K = u.shape[0]
    for k in prange(K):
        wk = w[k] if w.shape[0] > 1 else (w[0] if w.shape[0] == 1 else np.empty((0, 0, 0)))
        energy[k] = _effort_interval(phi[k], u[k], wk, scheme, limiter, frozen, c, phi_bar[k],
                                     u_bar[k])
