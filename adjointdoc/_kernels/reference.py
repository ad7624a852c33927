"""Vectorised NumPy twins of the transport kernels.

These are the readable specification of :mod:`adjointdoc._kernels.transport`
and :mod:`adjointdoc._kernels.effort`:
the tests check every Numba kernel against its twin here to 1e-14, and the
benchmarks time them side by side. Each direction is written once, along the
last axis; the y direction reuses it on the transposed arrays.

Also here: the tangent-linear (Jacobian-vector) maps, which the dot-product
tests pair with the Numba adjoints.
"""

from __future__ import annotations

import numpy as np

from adjointdoc._kernels.faces import cell_to_face, cell_to_face_adjoint
from adjointdoc._kernels.transport import DONOR, EULER, MINMOD

# ------------------------------------------------------------------ limiters


def _same_sign(a, b):
    # comparisons, not a*b: products of ~1e-200 differences underflow to 0
    return ((a > 0) & (b > 0)) | ((a < 0) & (b < 0))


def limiter_value(a, b, limiter):
    if limiter == MINMOD:
        return 0.5 * (np.sign(a) + np.sign(b)) * np.minimum(np.abs(a), np.abs(b))
    d = np.abs(a) + np.abs(b)
    return np.where(d > 0, (a * np.abs(b) + np.abs(a) * b) / np.where(d > 0, d, 1.0), 0.0)


def limiter_partials(a, b, limiter, frozen=False):
    """``(ds/da, ds/db)`` where smooth (or the frozen weights); zero unless a, b share a sign."""
    pos = _same_sign(a, b)
    if limiter == MINMOD:
        small = np.abs(a) < np.abs(b)
        return (pos & small).astype(float), (pos & ~small).astype(float)
    if frozen:
        d = np.where(pos, np.abs(a) + np.abs(b), 1.0)
        return np.where(pos, np.abs(b) / d, 0.0), np.where(pos, np.abs(a) / d, 0.0)
    d = np.where(pos, a + b, 1.0)  # divide: 1/denormal overflows
    return np.where(pos, 2 * (b / d) ** 2, 0.0), np.where(pos, 2 * (a / d) ** 2, 0.0)


# ------------------------------------------------- one direction, last axis


def _slopes(phi, limiter):
    s = np.zeros_like(phi)
    s[..., 1:-1] = limiter_value(
        phi[..., 1:-1] - phi[..., :-2], phi[..., 2:] - phi[..., 1:-1], limiter
    )
    return s


def _states(phi, scheme, limiter):
    """Left and right face states on the interior faces, shape (..., n - 1)."""
    if scheme == DONOR:
        return phi[..., :-1], phi[..., 1:]
    s = _slopes(phi, limiter)
    return phi[..., :-1] + 0.5 * s[..., :-1], phi[..., 1:] - 0.5 * s[..., 1:]


def _div(F, c):
    """``-c (F_{i+1/2} - F_{i-1/2})`` from interior-face fluxes, zero wall flux."""
    pad = np.zeros(F.shape[:-1] + (F.shape[-1] + 2,))
    pad[..., 1:-1] = F
    return -c * np.diff(pad, axis=-1)


def _rhs_1d(phi, a, c, scheme, limiter):
    L, R = _states(phi, scheme, limiter)
    ai = a[..., 1:-1]
    return _div(np.maximum(ai, 0) * L + np.minimum(ai, 0) * R, c)


def _states_tlm(phi, dphi, scheme, limiter, frozen):
    """Tangent of the face-state map ``phi -> (L, R)`` at ``phi``."""
    if scheme == DONOR:
        return dphi[..., :-1], dphi[..., 1:]
    p, q = limiter_partials(
        phi[..., 1:-1] - phi[..., :-2], phi[..., 2:] - phi[..., 1:-1], limiter, frozen
    )
    ds = np.zeros_like(phi)
    ds[..., 1:-1] = p * (dphi[..., 1:-1] - dphi[..., :-2]) + q * (dphi[..., 2:] - dphi[..., 1:-1])
    return dphi[..., :-1] + 0.5 * ds[..., :-1], dphi[..., 1:] - 0.5 * ds[..., 1:]


def _tlm_1d(phi, a, dphi, da, c, scheme, limiter, frozen):
    L, R = _states(phi, scheme, limiter)
    dL, dR = _states_tlm(phi, dphi, scheme, limiter, frozen)
    ai = a[..., 1:-1]
    dF = np.maximum(ai, 0) * dL + np.minimum(ai, 0) * dR + da[..., 1:-1] * np.where(ai >= 0, L, R)
    return _div(dF, c)


def _states_adjoint(phi, Lb, Rb, scheme, limiter, frozen):
    """Transpose of the face-state map ``phi -> (L, R)`` linearised at ``phi``."""
    phi_bar = np.zeros_like(phi)
    phi_bar[..., :-1] += Lb
    phi_bar[..., 1:] += Rb
    if scheme != DONOR:
        sb = np.zeros_like(phi)
        sb[..., :-1] += 0.5 * Lb
        sb[..., 1:] -= 0.5 * Rb
        p, q = limiter_partials(
            phi[..., 1:-1] - phi[..., :-2], phi[..., 2:] - phi[..., 1:-1], limiter, frozen
        )
        sbi = sb[..., 1:-1]
        phi_bar[..., 1:-1] += sbi * (p - q)
        phi_bar[..., :-2] -= sbi * p
        phi_bar[..., 2:] += sbi * q
    return phi_bar


def _adjoint_1d(phi, a, lam, c, scheme, limiter, frozen):
    """Transpose of ``_tlm_1d``: returns ``(phi_bar, a_bar)`` of this direction only."""
    L, R = _states(phi, scheme, limiter)
    ai = a[..., 1:-1]
    g = c * (lam[..., 1:] - lam[..., :-1])
    a_bar = np.zeros_like(a)
    a_bar[..., 1:-1] = g * np.where(ai >= 0, L, R)
    phi_bar = _states_adjoint(phi, np.maximum(ai, 0) * g, np.minimum(ai, 0) * g, scheme,
                              limiter, frozen)
    return phi_bar, a_bar


def upwind_states(phi, ax, ay, scheme=DONOR, limiter=MINMOD):
    """The face states the flux uses, upwind of the face velocity.

    Returns
    -------
    sx : ndarray, shape (..., ny, nx - 1)
        On the interior x faces.
    sy : ndarray, shape (..., ny - 1, nx)
        On the interior y faces.
    """
    L, R = _states(phi, scheme, limiter)
    sx = np.where(ax[..., 1:-1] >= 0, L, R)
    Lt, Rt = _states(np.swapaxes(phi, -1, -2), scheme, limiter)
    sy = np.swapaxes(np.where(np.swapaxes(ay, -1, -2)[..., 1:-1] >= 0, Lt, Rt), -1, -2)
    return sx, sy


def upwind_states_adjoint(phi, ax, ay, bx, by, scheme=DONOR, limiter=MINMOD, frozen=False):
    """Transpose of :func:`upwind_states` (linearised at ``phi``) applied to ``(bx, by)``."""
    px = ax[..., 1:-1] >= 0
    out = _states_adjoint(phi, np.where(px, bx, 0.0), np.where(px, 0.0, bx), scheme, limiter,
                          frozen)
    pt = np.swapaxes(phi, -1, -2)
    py = np.swapaxes(ay, -1, -2)[..., 1:-1] >= 0
    byt = np.swapaxes(by, -1, -2)
    out += np.swapaxes(_states_adjoint(pt, np.where(py, byt, 0.0), np.where(py, 0.0, byt),
                                       scheme, limiter, frozen), -1, -2)
    return out


def upwind_states_tlm(phi, ax, ay, dphi, scheme=DONOR, limiter=MINMOD, frozen=False):
    """Jacobian-vector product of :func:`upwind_states` in ``phi``: ``(dsx, dsy)``."""
    dL, dR = _states_tlm(phi, dphi, scheme, limiter, frozen)
    dsx = np.where(ax[..., 1:-1] >= 0, dL, dR)
    dLt, dRt = _states_tlm(np.swapaxes(phi, -1, -2), np.swapaxes(dphi, -1, -2), scheme, limiter,
                           frozen)
    dsy = np.swapaxes(np.where(np.swapaxes(ay, -1, -2)[..., 1:-1] >= 0, dLt, dRt), -1, -2)
    return dsx, dsy


def control_effort(phi, u, w, c, scheme=DONOR, limiter=MINMOD, frozen=False):
    """Twin of ``effort.effort_path``: ``(J, dJ/dphi, dJ/du)`` of the face-charged effort.

    ``phi`` (K, ny, nx) are the densities at the interval starts, ``u`` (K, 2, ny, nx)
    the control, ``w`` None, (2, ny, nx) or (K, 2, ny, nx) the drift and ``c = eps Dt dA / 2``.
    """
    au_x, au_y = cell_to_face(u)
    av_x, av_y = cell_to_face(u if w is None else u + w)
    sx, sy = upwind_states(phi, av_x, av_y, scheme, limiter)
    ax2 = au_x[..., 1:-1] ** 2
    ay2 = au_y[..., 1:-1, :] ** 2
    J = c * float(np.sum(sx * ax2) + np.sum(sy * ay2))
    gphi = c * upwind_states_adjoint(phi, av_x, av_y, ax2, ay2, scheme, limiter, frozen)
    gx = np.zeros_like(au_x)
    gy = np.zeros_like(au_y)
    gx[..., 1:-1] = 2 * c * sx * au_x[..., 1:-1]
    gy[..., 1:-1, :] = 2 * c * sy * au_y[..., 1:-1, :]
    return J, gphi, cell_to_face_adjoint(gx, gy)


# ------------------------------------------------------------ Euler steps


def euler_step(phi, ax, ay, cx, cy, scheme=DONOR, limiter=MINMOD):
    """Twin of ``donor_step``/``muscl_step``: ``phi + dt R(phi)``."""
    return phi + _rhs_1d(phi, ax, cx, scheme, limiter) + _rhs_1d(phi.T, ay.T, cy, scheme, limiter).T


def euler_step_tlm(phi, ax, ay, dphi, dax, day, cx, cy, scheme=DONOR, limiter=MINMOD,
                   frozen=False):
    """Jacobian-vector product of :func:`euler_step` in ``(phi, ax, ay)``."""
    return (
        dphi
        + _tlm_1d(phi, ax, dphi, dax, cx, scheme, limiter, frozen)
        + _tlm_1d(phi.T, ay.T, dphi.T, day.T, cy, scheme, limiter, frozen).T
    )


def euler_step_adjoint(phi, ax, ay, lam, cx, cy, scheme=DONOR, limiter=MINMOD, frozen=False):
    """Twin of ``*_step_adjoint``: returns ``(phi_bar, ax_bar, ay_bar)``."""
    pbx, ax_bar = _adjoint_1d(phi, ax, lam, cx, scheme, limiter, frozen)
    pby, ay_bar_t = _adjoint_1d(phi.T, ay.T, lam.T, cy, scheme, limiter, frozen)
    return lam + pbx + pby.T, ax_bar, ay_bar_t.T


# ---------------------------------------------------------------- steppers


def substep(phi, ax, ay, cx, cy, scheme=DONOR, limiter=MINMOD, stepper=EULER):
    """Twin of the Numba ``substep``."""
    e = euler_step(phi, ax, ay, cx, cy, scheme, limiter)
    if stepper == EULER:
        return e
    return 0.5 * (phi + euler_step(e, ax, ay, cx, cy, scheme, limiter))


def substep_tlm(phi, ax, ay, dphi, dax, day, cx, cy, scheme=DONOR, limiter=MINMOD,
                stepper=EULER, frozen=False):
    """Jacobian-vector product of :func:`substep`."""
    d1 = euler_step_tlm(phi, ax, ay, dphi, dax, day, cx, cy, scheme, limiter, frozen)
    if stepper == EULER:
        return d1
    e = euler_step(phi, ax, ay, cx, cy, scheme, limiter)
    d2 = euler_step_tlm(e, ax, ay, d1, dax, day, cx, cy, scheme, limiter, frozen)
    return 0.5 * (dphi + d2)


def substep_adjoint(phi, ax, ay, lam, cx, cy, scheme=DONOR, limiter=MINMOD, stepper=EULER,
                    frozen=False):
    """Twin of the Numba ``substep_adjoint``: ``(phi_bar, ax_bar, ay_bar)``."""
    if stepper == EULER:
        return euler_step_adjoint(phi, ax, ay, lam, cx, cy, scheme, limiter, frozen)
    e = euler_step(phi, ax, ay, cx, cy, scheme, limiter)
    eb, axb2, ayb2 = euler_step_adjoint(e, ax, ay, 0.5 * lam, cx, cy, scheme, limiter, frozen)
    pb, axb1, ayb1 = euler_step_adjoint(phi, ax, ay, eb, cx, cy, scheme, limiter, frozen)
    return pb + 0.5 * lam, axb1 + axb2, ayb1 + ayb2
