"""Numba kernels of the track-detection probability (:mod:`adjointdoc.detection`).

Contract (as in :mod:`adjointdoc._kernels.transport`): plain C-contiguous arrays
in, results written into preallocated outputs, no validation.

Layout
------
``pr, pi``   (K, F)          real and imaginary planes of the density spectra
``kr, ki``   (J, V, M, F)    planes of the piece-kernel spectra of J heading pairs
``starts``   (W,)            first interval of each window
``out``      (J, 2, V, W, F) coverage spectra; index 1 is the opposite heading
``grad``     (K, F)          gradient spectra, complex (accumulated)

F is the flattened half-spectrum ``Py * (Px // 2 + 1)``.

Why this shape: the frequency loop is blocked (``BLOCK`` frequencies) so that the
density rows and kernel rows of one block stay in cache while every window,
speed and heading of the chunk reuses them. Within a block every innermost loop
runs over contiguous frequencies and touches few distinct arrays: that is
what LLVM vectorises (too many pointers exceed its budget of runtime alias
checks and it falls back to scalar code; twelve rows, as in the correlation,
still vectorise). The correlation forms all four products of two pieces in one
pass, so each density and kernel row is loaded once per pass and each
accumulator row once per two pieces. The kernel of heading
``j + n/2`` is the point reflection of heading j, so its spectrum is the complex
conjugate: both headings come from the same four real products

    A = pr kr,  B = pi ki,  C = pi kr,  D = pr ki,
    phi conj(k) = (A + B) + i (C - D),   phi k = (A - B) + i (C + D).

Every forward kernel is followed by its transpose ("Transpose of ...").
Kernels are module-level functions, one per flag set, so the on-disk cache works.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from adjointdoc._kernels.effort import face_states, face_states_adjoint
from adjointdoc._kernels.exp import exp_neg
from adjointdoc._kernels.transport import faces_from_cells, faces_from_cells_adjoint

BLOCK = 512  # frequencies per cache block: 72 density rows x 512 x 16 B ~ 0.6 MB


# ----------------------------------------------------------------- row helpers
@njit(cache=True, fastmath=True, inline="always")
def _products2(acc, a0, a1, b0, b1, r0, r1, k0, k1, n):
    """acc += (A, D, C, B) = (pr kr, pr ki, pi kr, pi ki) of two pieces, one pass.

    One pass over the four products, not one per density plane: each kernel
    row is loaded once for both planes and each accumulator row once per two
    pieces, which is what bounds this loop (its data come from L2).
    """
    for i in range(n):
        x0 = a0[i]
        x1 = a1[i]
        y0 = b0[i]
        y1 = b1[i]
        p0 = r0[i]
        p1 = r1[i]
        q0 = k0[i]
        q1 = k1[i]
        acc[0, i] += x0 * p0 + x1 * p1
        acc[1, i] += x0 * q0 + x1 * q1
        acc[2, i] += y0 * p0 + y1 * p1
        acc[3, i] += y0 * q0 + y1 * q1


@njit(cache=True, fastmath=True, inline="always")
def _products1(acc, a0, b0, r0, k0, n):
    for i in range(n):
        acc[0, i] += a0[i] * r0[i]
        acc[1, i] += a0[i] * k0[i]
        acc[2, i] += b0[i] * r0[i]
        acc[3, i] += b0[i] * k0[i]


# ------------------------------------------------------------------ correlate
@njit(cache=True, fastmath=True, inline="always")
def _correlate_block(pr, pi, kr, ki, starts, out, f0, f1, acc):
    J, V, M = kr.shape[0], kr.shape[1], kr.shape[2]
    n = f1 - f0
    for j in range(J):
        for v in range(V):
            for w in range(starts.size):
                s0 = starts[w]
                acc[:, :n] = 0.0  # (A, D, C, B) = (pr kr, pr ki, pi kr, pi ki)
                m = 0
                while m + 2 <= M:
                    q = s0 + m
                    _products2(acc, pr[q, f0:f1], pr[q + 1, f0:f1], pi[q, f0:f1],
                               pi[q + 1, f0:f1], kr[j, v, m, f0:f1], kr[j, v, m + 1, f0:f1],
                               ki[j, v, m, f0:f1], ki[j, v, m + 1, f0:f1], n)
                    m += 2
                if m < M:
                    q = s0 + m
                    _products1(acc, pr[q, f0:f1], pi[q, f0:f1], kr[j, v, m, f0:f1],
                               ki[j, v, m, f0:f1], n)
                oa = out[j, 0, v, w, f0:f1]
                ob = out[j, 1, v, w, f0:f1]
                for i in range(n):
                    A, D, C, B = acc[0, i], acc[1, i], acc[2, i], acc[3, i]
                    oa[i] = complex(A + B, C - D)
                    ob[i] = complex(A - B, C + D)


@njit(cache=True, fastmath=True)
def correlate(pr, pi, kr, ki, starts, out):
    """Coverage spectra of J heading pairs.

    ``out[j, 0, v, w] = sum_m Phi[s_w + m] conj(K[j, v, m])`` (correlation with
    heading j) and ``out[j, 1, v, w] = sum_m Phi[s_w + m] K[j, v, m]`` (its
    opposite heading).
    """
    F = pr.shape[1]
    acc = np.empty((4, BLOCK), dtype=kr.dtype)
    for f0 in range(0, F, BLOCK):
        _correlate_block(pr, pi, kr, ki, starts, out, f0, min(F, f0 + BLOCK), acc)


@njit(cache=True, fastmath=True, parallel=True)
def correlate_parallel(pr, pi, kr, ki, starts, out):
    """Thread-parallel twin of :func:`correlate` (frequency blocks split over threads)."""
    F = pr.shape[1]
    nb = (F + BLOCK - 1) // BLOCK
    for b in prange(nb):
        acc = np.empty((4, BLOCK), dtype=kr.dtype)
        _correlate_block(pr, pi, kr, ki, starts, out, b * BLOCK, min(F, (b + 1) * BLOCK), acc)


@njit(cache=True)
def split(z, re, im):
    """Planes of a complex array in one pass: ``re, im = z.real, z.imag``."""
    zf, rf, jf = z.reshape(-1), re.reshape(-1), im.reshape(-1)
    for i in range(zf.size):
        rf[i] = zf[i].real
        jf[i] = zf[i].imag


# ------------------------------------------------------------------- convolve
@njit(cache=True, fastmath=True, inline="always")
def _update(out, a, b, t0, t1, t2, t3, n):
    """out += (a t0 - b t3) + i (a t1 + b t2): one complex row, six real rows read."""
    for i in range(n):
        z = out[i]
        out[i] = complex(z.real + a[i] * t0[i] - b[i] * t3[i], z.imag + a[i] * t1[i] + b[i] * t2[i])


@njit(cache=True, fastmath=True, inline="always")
def _sums_and_differences(G, sd, f0, f1):
    """``sd[j, v, w] = (Sr, Si, Dr, Di)``: S = G_a + G_b and D = G_a - G_b of a block, as planes."""
    J, V, W = G.shape[0], G.shape[2], G.shape[3]
    n = f1 - f0
    for j in range(J):
        for v in range(V):
            for w in range(W):
                ga = G[j, 0, v, w, f0:f1]
                gb = G[j, 1, v, w, f0:f1]
                t = sd[j, v, w]
                for i in range(n):
                    a, b = ga[i], gb[i]
                    t[0, i] = a.real + b.real
                    t[1, i] = a.imag + b.imag
                    t[2, i] = a.real - b.real
                    t[3, i] = a.imag - b.imag


@njit(cache=True, fastmath=True, inline="always")
def _convolve_block(G, kr, ki, starts, grad, f0, f1, sd):
    J, V, M = kr.shape[0], kr.shape[1], kr.shape[2]
    W = starts.size
    n = f1 - f0
    _sums_and_differences(G, sd, f0, f1)
    # grad[s_w + m] += G_a K + G_b conj(K) = (kr Sr - ki Di) + i (kr Si + ki Dr)
    for w in range(W):
        for m in range(M):
            row = grad[starts[w] + m, f0:f1]
            for j in range(J):
                for v in range(V):
                    t = sd[j, v, w]
                    _update(row, kr[j, v, m, f0:f1], ki[j, v, m, f0:f1], t[0], t[1], t[2], t[3],
                            n)


@njit(cache=True, fastmath=True)
def convolve(G, kr, ki, starts, grad):
    """Transpose of :func:`correlate`: ``grad[s_w + m] += G[j,0,v,w] K + G[j,1,v,w] conj(K)``.

    ``grad`` (K, F) is complex and accumulated (complex128 also for float32 input).
    """
    J, V = kr.shape[0], kr.shape[1]
    F = grad.shape[1]
    sd = np.empty((J, V, starts.size, 4, BLOCK))
    for f0 in range(0, F, BLOCK):
        _convolve_block(G, kr, ki, starts, grad, f0, min(F, f0 + BLOCK), sd)


@njit(cache=True, fastmath=True, parallel=True)
def convolve_parallel(G, kr, ki, starts, grad):
    """Thread-parallel twin of :func:`convolve` (blocks write disjoint frequencies)."""
    J, V = kr.shape[0], kr.shape[1]
    F = grad.shape[1]
    nb = (F + BLOCK - 1) // BLOCK
    for b in prange(nb):
        sd = np.empty((J, V, starts.size, 4, BLOCK))
        _convolve_block(G, kr, ki, starts, grad, b * BLOCK, min(F, (b + 1) * BLOCK), sd)


# ------------------------------------------------ distinct-sensor coverage
#: frequencies per cache block of the distinct model's loops: their window scratch (the
#: along-track and quadratic rows of M levels) stays in a core's L2
FRONT_BLOCK = 128


@njit(cache=True, inline="always")
def _upwind_weights(a, eps):
    """The weights ``(w_left, w_right, dA)`` of the face flux ``F = w_left S_L + w_right S_R``.

    ``F = a (S_L + S_R) / 2 + A(a) (S_L - S_R) / 2`` with ``A(a) = a tanh(a / eps)``,
    a smooth ``|a|``: the upwind state once ``|a|`` is a few ``eps`` (within 0.5 %
    at 3 eps) and no kink where the face velocity changes sign. ``dA = A'(a)``
    (the weights' derivatives in a are ``(1 + dA) / 2`` and ``(1 - dA) / 2``).
    """
    r = np.sqrt(a * a + eps * eps)
    A = a * a / r
    return 0.5 * (a + A), 0.5 * (a - A), a * (a * a + 2.0 * eps * eps) / (r * r * r)


@njit(cache=True, error_model="numpy")
def _front_states(pb, scheme, limiter, lx, ly, rx, ry, up_x, up_y, dn_x, dn_y):
    """Both face states of ``pb``: from the left/lower cell (l) and the right/upper one (r)."""
    face_states(pb, up_x, up_y, scheme, limiter, lx, ly)
    face_states(pb, dn_x, dn_y, scheme, limiter, rx, ry)


@njit(cache=True, error_model="numpy", inline="always")
def _close_faces(ax, ay, ox, oy):
    """Multiply the face velocities by the open-face factors: no sensor crosses a coast."""
    for j in range(ax.shape[0]):
        for i in range(ax.shape[1]):
            ax[j, i] *= ox[j, i]
    for j in range(ay.shape[0]):
        for i in range(ay.shape[1]):
            ay[j, i] *= oy[j, i]


@njit(cache=True, error_model="numpy")
def _front_interval(pb, vel, ox, oy, scheme, limiter, eps, w, out):
    """The six fields of one interval from its mean density ``pb`` and velocity ``vel``.

    ``ox, oy`` are the open-face factors of a land mask, or (0, 0) arrays for none.
    """
    ny, nx = pb.shape
    ax, ay, lx, ly, rx, ry, up_x, up_y, dn_x, dn_y = w
    faces_from_cells(vel, np.empty((0, 0, 0)), ax, ay)
    if ox.shape[0] > 0:
        _close_faces(ax, ay, ox, oy)
    _front_states(pb, scheme, limiter, lx, ly, rx, ry, up_x, up_y, dn_x, dn_y)
    for j in range(ny):
        for i in range(nx):
            wl, wr, _ = _upwind_weights(ax[j, i], eps)
            f0 = wl * lx[j, i] + wr * rx[j, i]
            wl, wr, _ = _upwind_weights(ax[j, i + 1], eps)
            f1 = wl * lx[j, i + 1] + wr * rx[j, i + 1]
            wl, wr, _ = _upwind_weights(ay[j, i], eps)
            g0 = wl * ly[j, i] + wr * ry[j, i]
            wl, wr, _ = _upwind_weights(ay[j + 1, i], eps)
            g1 = wl * ly[j + 1, i] + wr * ry[j + 1, i]
            fx = 0.5 * (f0 + f1)
            fy = 0.5 * (g0 + g1)
            vx = 0.5 * (ax[j, i] + ax[j, i + 1])
            vy = 0.5 * (ay[j, i] + ay[j + 1, i])
            out[0, j, i] = pb[j, i]
            out[1, j, i] = fx
            out[2, j, i] = fy
            out[3, j, i] = fx * vx
            out[4, j, i] = 0.5 * (fx * vy + fy * vx)
            out[5, j, i] = fy * vy


@njit(cache=True, error_model="numpy")
def _front_work(ny, nx):
    """Face arrays of one interval, the fixed ``+1`` and ``-1`` velocities that pick the states."""
    fx = (ny, nx + 1)
    fy = (ny + 1, nx)
    return (np.empty(fx), np.empty(fy), np.empty(fx), np.empty(fy), np.empty(fx), np.empty(fy),
            np.ones(fx), np.ones(fy), -np.ones(fx), -np.ones(fy))


@njit(cache=True, error_model="numpy", parallel=True)
def front_fields(phi, vel, scheme, limiter, eps, out):
    """The six fields of the distinct-sensor coverage, per interval.

    ``phi`` (K + 1, ny, nx) is the density at the interval boundaries, ``vel``
    (K, 2, ny, nx) the sensors' velocity; ``scheme`` and ``limiter`` are the
    transport's codes and ``eps`` (km/h) the width of the upwind switch. With
    ``pb = (phi_k + phi_{k+1}) / 2``, the face velocities ``a`` of ``vel_k`` and
    the transport's face states of ``pb`` from either side (``S_L``, ``S_R``,
    :func:`adjointdoc._kernels.effort.face_states`), the face flux is
    ``F = a (S_L + S_R) / 2 + A(a) (S_L - S_R) / 2`` with the smooth
    ``A(a) = a tanh(a / eps)`` of ``|a|``. ``out`` (6, K, ny, nx) is
    written with ``pb``, the cell flux ``f`` (the mean of the face fluxes on
    either side of a cell) and ``f_x c_x``, ``(f_x c_y + f_y c_x) / 2``,
    ``f_y c_y``, where ``c`` is the mean of the face velocities on either side.

    Notes
    -----
    The flux is the one the transport carries, upwind: sensors gathered where
    the face velocities converge have no outflow face, so they count as at rest,
    as the vehicles there are (a cell density times a cell velocity would count
    them as moving). ``A`` rounds the upwind switch over ``|a| < eps`` so that
    the objective has no kink where a face velocity changes sign, which would
    make a quasi-Newton step overshoot at every such face. Threaded over the
    intervals (as many threads as Numba runs).
    """
    K, _, ny, nx = vel.shape
    none = np.empty((0, 0))
    for k in prange(K):  # the intervals are independent
        pb = np.empty((ny, nx))
        w = _front_work(ny, nx)
        for j in range(ny):
            for i in range(nx):
                pb[j, i] = 0.5 * (phi[k, j, i] + phi[k + 1, j, i])
        _front_interval(pb, vel[k], none, none, scheme, limiter, eps, w, out[:, k])


@njit(cache=True, error_model="numpy", parallel=True)
def front_fields_open(phi, vel, ox, oy, scheme, limiter, eps, out):
    """:func:`front_fields` with the face velocities multiplied by open-face factors.

    ``ox`` (ny, nx + 1) and ``oy`` (ny + 1, nx) are the 0/1 factors of a land mask
    (:func:`adjointdoc._kernels.faces.open_faces`): the faces that touch land
    carry no flux, and the cell velocities ``c`` of the quadratic fields are the
    means of the closed faces too.
    """
    K, _, ny, nx = vel.shape
    for k in prange(K):  # the intervals are independent
        pb = np.empty((ny, nx))
        w = _front_work(ny, nx)
        for j in range(ny):
            for i in range(nx):
                pb[j, i] = 0.5 * (phi[k, j, i] + phi[k + 1, j, i])
        _front_interval(pb, vel[k], ox, oy, scheme, limiter, eps, w, out[:, k])


@njit(cache=True, error_model="numpy")
def _front_interval_adjoint(pb, vel, ox, oy, g, scheme, limiter, eps, w, bl, br, cx, cy, p2,
                            pbar, vbar):
    """Transpose of the linearised :func:`_front_interval`: ``pbar`` and ``vbar`` written."""
    ny, nx = pb.shape
    ax, ay, lx, ly, rx, ry, up_x, up_y, dn_x, dn_y = w
    blx, bly = bl
    brx, bry = br
    faces_from_cells(vel, np.empty((0, 0, 0)), ax, ay)
    if ox.shape[0] > 0:
        _close_faces(ax, ay, ox, oy)
    _front_states(pb, scheme, limiter, lx, ly, rx, ry, up_x, up_y, dn_x, dn_y)
    for a in (blx, bly, brx, bry, cx, cy):
        a[:] = 0.0
    for j in range(ny):
        for i in range(nx):
            vx = 0.5 * (ax[j, i] + ax[j, i + 1])
            vy = 0.5 * (ay[j, i] + ay[j + 1, i])
            wl0, wr0, d0 = _upwind_weights(ax[j, i], eps)
            wl1, wr1, d1 = _upwind_weights(ax[j, i + 1], eps)
            vl0, vr0, e0 = _upwind_weights(ay[j, i], eps)
            vl1, vr1, e1 = _upwind_weights(ay[j + 1, i], eps)
            fx = 0.5 * (wl0 * lx[j, i] + wr0 * rx[j, i] + wl1 * lx[j, i + 1] + wr1 * rx[j, i + 1])
            fy = 0.5 * (vl0 * ly[j, i] + vr0 * ry[j, i] + vl1 * ly[j + 1, i] + vr1 * ry[j + 1, i])
            g3 = g[3, j, i]
            g4 = 0.5 * g[4, j, i]
            g5 = g[5, j, i]
            dfx = 0.5 * (g[1, j, i] + g3 * vx + g4 * vy)
            dfy = 0.5 * (g[2, j, i] + g5 * vy + g4 * vx)
            dvx = 0.5 * (g3 * fx + g4 * fy)
            dvy = 0.5 * (g5 * fy + g4 * fx)
            # F = wl S_L + wr S_R: the states take the weights, the velocity their derivative
            blx[j, i] += wl0 * dfx
            brx[j, i] += wr0 * dfx
            blx[j, i + 1] += wl1 * dfx
            brx[j, i + 1] += wr1 * dfx
            cx[j, i] += dvx + dfx * 0.5 * ((1.0 + d0) * lx[j, i] + (1.0 - d0) * rx[j, i])
            cx[j, i + 1] += dvx + dfx * 0.5 * ((1.0 + d1) * lx[j, i + 1]
                                               + (1.0 - d1) * rx[j, i + 1])
            bly[j, i] += vl0 * dfy
            bry[j, i] += vr0 * dfy
            bly[j + 1, i] += vl1 * dfy
            bry[j + 1, i] += vr1 * dfy
            cy[j, i] += dvy + dfy * 0.5 * ((1.0 + e0) * ly[j, i] + (1.0 - e0) * ry[j, i])
            cy[j + 1, i] += dvy + dfy * 0.5 * ((1.0 + e1) * ly[j + 1, i]
                                               + (1.0 - e1) * ry[j + 1, i])
    face_states_adjoint(pb, up_x, up_y, blx, bly, scheme, limiter, False, pbar)
    face_states_adjoint(pb, dn_x, dn_y, brx, bry, scheme, limiter, False, p2)
    for j in range(ny):
        for i in range(nx):
            pbar[j, i] += p2[j, i] + g[0, j, i]
    if ox.shape[0] > 0:  # the transpose of the closed faces' factors
        _close_faces(cx, cy, ox, oy)
    faces_from_cells_adjoint(cx, cy, vbar, 0.5)


@njit(cache=True, error_model="numpy", parallel=True)
def front_fields_adjoint(phi, vel, g, scheme, limiter, eps, dphi, dvel):
    """Transpose of the linearisation of :func:`front_fields`.

    ``g`` (6, K, ny, nx) holds the derivatives with respect to the six fields;
    ``dphi`` (K + 1, ny, nx) and ``dvel`` (K, 2, ny, nx) are written with the
    derivatives with respect to the density and the velocity (each interval's
    mean density passes half of its derivative to either boundary level).
    Threaded over the intervals.
    """
    K, _, ny, nx = vel.shape
    pbars = np.empty((K, ny, nx))
    none = np.empty((0, 0))
    for k in prange(K):
        pb = np.empty((ny, nx))
        p2 = np.empty((ny, nx))
        w = _front_work(ny, nx)
        bl = (np.empty((ny, nx + 1)), np.empty((ny + 1, nx)))
        br = (np.empty((ny, nx + 1)), np.empty((ny + 1, nx)))
        cx = np.empty((ny, nx + 1))
        cy = np.empty((ny + 1, nx))
        for j in range(ny):
            for i in range(nx):
                pb[j, i] = 0.5 * (phi[k, j, i] + phi[k + 1, j, i])
        _front_interval_adjoint(pb, vel[k], none, none, g[:, k], scheme, limiter, eps, w, bl,
                                br, cx, cy, p2, pbars[k], dvel[k])
    for k in prange(K + 1):
        for j in range(ny):
            for i in range(nx):
                left = pbars[k - 1, j, i] if k > 0 else 0.0
                right = pbars[k, j, i] if k < K else 0.0
                dphi[k, j, i] = 0.5 * (left + right)


@njit(cache=True, error_model="numpy", parallel=True)
def front_fields_open_adjoint(phi, vel, ox, oy, g, scheme, limiter, eps, dphi, dvel):
    """Transpose of the linearisation of :func:`front_fields_open`.

    As :func:`front_fields_adjoint`; the derivatives in the face velocities are
    multiplied by the same open-face factors before they reach the cells, so a
    closed face passes nothing to the velocity.
    """
    K, _, ny, nx = vel.shape
    pbars = np.empty((K, ny, nx))
    for k in prange(K):
        pb = np.empty((ny, nx))
        p2 = np.empty((ny, nx))
        w = _front_work(ny, nx)
        bl = (np.empty((ny, nx + 1)), np.empty((ny + 1, nx)))
        br = (np.empty((ny, nx + 1)), np.empty((ny + 1, nx)))
        cx = np.empty((ny, nx + 1))
        cy = np.empty((ny + 1, nx))
        for j in range(ny):
            for i in range(nx):
                pb[j, i] = 0.5 * (phi[k, j, i] + phi[k + 1, j, i])
        _front_interval_adjoint(pb, vel[k], ox, oy, g[:, k], scheme, limiter, eps, w, bl, br,
                                cx, cy, p2, pbars[k], dvel[k])
    for k in prange(K + 1):
        for j in range(ny):
            for i in range(nx):
                left = pbars[k - 1, j, i] if k > 0 else 0.0
                right = pbars[k, j, i] if k < K else 0.0
                dphi[k, j, i] = 0.5 * (left + right)


@njit(cache=True, fastmath=True, inline="always")
def _along_rows(fxr, fxi, fyr, fyi, c, s, ar, ai, n):
    """a = c fx + s fy: the along-track flux row of heading (c, s)."""
    for i in range(n):
        ar[i] = c * fxr[i] + s * fyr[i]
        ai[i] = c * fxi[i] + s * fyi[i]


@njit(cache=True, fastmath=True, inline="always")
def _quadratic_rows(xxr, xxi, xyr, xyi, yyr, yyi, qa, qb, qc, qr, qi, n):
    """q = qa qxx + qb qxy + qc qyy: the density times the squared across-track speed."""
    for i in range(n):
        qr[i] = qa * xxr[i] + qb * xyr[i] + qc * yyr[i]
        qi[i] = qa * xxi[i] + qb * xyi[i] + qc * yyi[i]


@njit(cache=True, fastmath=True, inline="always")
def _front_products2(acc, p0r, p0i, p1r, p1i, a0r, a0i, a1r, a1i, k0r, k0i, k1r, k1i, n):
    """The eight real products of two crossing pieces in one pass.

    K with the density row p and with the along-track row a, summed over the two
    pieces: each accumulator row is loaded once per two pieces.
    """
    for i in range(n):
        x0 = k0r[i]
        y0 = k0i[i]
        x1 = k1r[i]
        y1 = k1i[i]
        pr0 = p0r[i]
        pi0 = p0i[i]
        pr1 = p1r[i]
        pi1 = p1i[i]
        ar0 = a0r[i]
        ai0 = a0i[i]
        ar1 = a1r[i]
        ai1 = a1i[i]
        acc[0, i] += x0 * pr0 + x1 * pr1
        acc[1, i] += y0 * pi0 + y1 * pi1
        acc[2, i] += x0 * pi0 + x1 * pi1
        acc[3, i] += y0 * pr0 + y1 * pr1
        acc[4, i] += x0 * ar0 + x1 * ar1
        acc[5, i] += y0 * ai0 + y1 * ai1
        acc[6, i] += x0 * ai0 + x1 * ai1
        acc[7, i] += y0 * ar0 + y1 * ar1


@njit(cache=True, fastmath=True, inline="always")
def _front_products(acc, pr, pi, ar, ai, kr, ki, n):
    """The eight real products of one crossing piece: K with the density row p and with a."""
    for i in range(n):
        k0 = kr[i]
        k1 = ki[i]
        p0 = pr[i]
        p1 = pi[i]
        a0 = ar[i]
        a1 = ai[i]
        acc[0, i] += k0 * p0
        acc[1, i] += k1 * p1
        acc[2, i] += k0 * p1
        acc[3, i] += k1 * p0
        acc[4, i] += k0 * a0
        acc[5, i] += k1 * a1
        acc[6, i] += k0 * a1
        acc[7, i] += k1 * a0


@njit(cache=True, fastmath=True, inline="always")
def _front_out(oa, ob, acc, br, bi, er, ei, rr, ri, sr, si, tr, ti, qr, qi, g, x, n):
    """Coverage spectra of heading j (oa) and its opposite (ob) from the pieces and caps.

    With the products of the density ``p`` and the along-track flux ``a`` in
    ``acc``, the rear cap ``b`` on the density ``s`` at the window's start, the
    front cap ``e`` on the density ``t`` at its end and the whole rectangle ``R``
    on the window's quadratic row ``q``:
    ``oa = conj(K) (p - x a) + conj(b) s + conj(e) t + g conj(R) q`` and
    ``ob = K (p + x a) + b s + e t + g R q``.
    """
    for i in range(n):
        b0 = br[i]
        b1 = bi[i]
        e0 = er[i]
        e1 = ei[i]
        r0 = g * rr[i]
        r1 = g * ri[i]
        s0 = sr[i]
        s1 = si[i]
        t0 = tr[i]
        t1 = ti[i]
        q0 = qr[i]
        q1 = qi[i]
        a1 = acc[0, i] + b0 * s0 + e0 * t0 + r0 * q0
        a2 = acc[1, i] + b1 * s1 + e1 * t1 + r1 * q1
        a3 = acc[2, i] + b0 * s1 + e0 * t1 + r0 * q1
        a4 = acc[3, i] + b1 * s0 + e1 * t0 + r1 * q0
        d1 = acc[4, i]
        d2 = acc[5, i]
        d3 = acc[6, i]
        d4 = acc[7, i]
        oa[i] = complex(a1 + a2 - x * (d1 + d2), a3 - a4 - x * (d3 - d4))
        ob[i] = complex(a1 - a2 + x * (d1 - d2), a3 + a4 + x * (d3 + d4))


@njit(cache=True, fastmath=True, inline="always")
def _correlate_front_block(fr, fi, qr, qi, cr, ci, kr, ki, cs, sn, iv, starts, out, f0, f1,
                           along, quad, acc):
    J, V, M = kr.shape[0], kr.shape[1], kr.shape[2] - 3
    n = f1 - f0
    for w in range(starts.size):
        s0 = starts[w]
        # the along-track rows of every heading pair for the window's levels: each
        # field row is read once per block and window
        for m in range(M):
            q = s0 + m
            for j in range(J):
                _along_rows(fr[1, q, f0:f1], fi[1, q, f0:f1], fr[2, q, f0:f1], fi[2, q, f0:f1],
                            cs[j], sn[j], along[j, m, 0], along[j, m, 1], n)
        for j in range(J):
            c = cs[j]
            s = sn[j]
            _quadratic_rows(qr[0, w, f0:f1], qi[0, w, f0:f1], qr[1, w, f0:f1], qi[1, w, f0:f1],
                            qr[2, w, f0:f1], qi[2, w, f0:f1], s * s, -2.0 * s * c, c * c,
                            quad[0], quad[1], n)
            for v in range(V):
                x = iv[v]
                acc[:, :n] = 0.0
                m = 0
                while m + 2 <= M:
                    q = s0 + m
                    _front_products2(acc, fr[0, q, f0:f1], fi[0, q, f0:f1],
                                     fr[0, q + 1, f0:f1], fi[0, q + 1, f0:f1], along[j, m, 0],
                                     along[j, m, 1], along[j, m + 1, 0], along[j, m + 1, 1],
                                     kr[j, v, m, f0:f1], ki[j, v, m, f0:f1],
                                     kr[j, v, m + 1, f0:f1], ki[j, v, m + 1, f0:f1], n)
                    m += 2
                if m < M:
                    q = s0 + m
                    _front_products(acc, fr[0, q, f0:f1], fi[0, q, f0:f1], along[j, m, 0],
                                    along[j, m, 1], kr[j, v, m, f0:f1], ki[j, v, m, f0:f1], n)
                _front_out(out[j, 0, v, w, f0:f1], out[j, 1, v, w, f0:f1], acc,
                           kr[j, v, M, f0:f1], ki[j, v, M, f0:f1], kr[j, v, M + 1, f0:f1],
                           ki[j, v, M + 1, f0:f1], kr[j, v, M + 2, f0:f1],
                           ki[j, v, M + 2, f0:f1], cr[0, w, f0:f1], ci[0, w, f0:f1],
                           cr[1, w, f0:f1], ci[1, w, f0:f1], quad[0], quad[1], 0.5 * x * x,
                           x, n)


@njit(cache=True, fastmath=True)
def correlate_front(fr, fi, qr, qi, cr, ci, kr, ki, cs, sn, iv, starts, out):
    """Coverage spectra of the distinct-sensor model for J heading pairs.

    ``fr, fi`` (3, K, F) are the planes of the spectra of the density ``pb`` and
    the flux ``fx, fy`` of each interval (:func:`front_fields`); ``qr, qi``
    (3, W, F) those of the window means of ``pb vx^2, pb vx vy, pb vy^2``;
    ``cr, ci`` (2, W, F) those of the density at the window starts (0) and ends
    (1); ``kr, ki`` (J, V, M + 3, F) those of the M crossing pieces ``K_m``, the
    rear cap ``B``, the front cap ``E`` and the whole rectangle ``R``; ``cs, sn``
    (J,) the cosine and sine of heading j; ``iv`` (V,) the inverse speeds. With
    ``a = c fx + s fy`` at interval ``s_w + m`` and ``q = s^2 qxx - 2 s c qxy +
    c^2 qyy`` of window w, heading j gets

        out[j, 0, v, w] = conj(B) Phi_s + conj(E) Phi_t + conj(R) q / (2 V^2)
                          + sum_m conj(K_m) (pb - a / V)

    and the opposite heading (``a`` changes sign, ``q`` does not)

        out[j, 1, v, w] = B Phi_s + E Phi_t + R q / (2 V^2) + sum_m K_m (pb + a / V).
    """
    J, M, F = kr.shape[0], kr.shape[2] - 3, fr.shape[2]
    along = np.empty((J, M, 2, FRONT_BLOCK), dtype=kr.dtype)
    quad = np.empty((2, FRONT_BLOCK), dtype=kr.dtype)
    acc = np.empty((8, FRONT_BLOCK), dtype=kr.dtype)
    for f0 in range(0, F, FRONT_BLOCK):
        _correlate_front_block(fr, fi, qr, qi, cr, ci, kr, ki, cs, sn, iv, starts, out, f0,
                               min(F, f0 + FRONT_BLOCK), along, quad, acc)


@njit(cache=True, fastmath=True, parallel=True)
def correlate_front_parallel(fr, fi, qr, qi, cr, ci, kr, ki, cs, sn, iv, starts, out):
    """Thread-parallel twin of :func:`correlate_front` (frequency blocks split over threads)."""
    J, M, F = kr.shape[0], kr.shape[2] - 3, fr.shape[2]
    nb = (F + FRONT_BLOCK - 1) // FRONT_BLOCK
    for b in prange(nb):
        along = np.empty((J, M, 2, FRONT_BLOCK), dtype=kr.dtype)
        quad = np.empty((2, FRONT_BLOCK), dtype=kr.dtype)
        acc = np.empty((8, FRONT_BLOCK), dtype=kr.dtype)
        _correlate_front_block(fr, fi, qr, qi, cr, ci, kr, ki, cs, sn, iv, starts, out,
                               b * FRONT_BLOCK, min(F, (b + 1) * FRONT_BLOCK), along, quad, acc)


@njit(cache=True, fastmath=True, inline="always")
def _front_pullback(lv, acc, sr, si, er, ei, kr, ki, x, n):
    """Add one speed's share of the transposed piece of a heading pair.

    With S = G_a + G_b and E = G_a - G_b: ``K G_a + conj(K) G_b = kr S + i ki E``
    goes to the density rows ``lv[0:2]`` and ``-x (kr E + i ki S)`` to the
    pair's along-track rows ``acc[0:2]``.
    """
    for i in range(n):
        k0 = kr[i]
        k1 = ki[i]
        s0 = sr[i]
        s1 = si[i]
        e0 = er[i]
        e1 = ei[i]
        lv[0, i] += k0 * s0 - k1 * e1
        lv[1, i] += k0 * s1 + k1 * e0
        acc[0, i] -= x * (k0 * e0 - k1 * s1)
        acc[1, i] -= x * (k0 * e1 + k1 * s0)


@njit(cache=True, fastmath=True, inline="always")
def _even_pullback(lv, sr, si, er, ei, kr, ki, g, n):
    """lv += g (K G_a + conj(K) G_b) = g (kr S + i ki E): a kernel both headings share."""
    for i in range(n):
        lv[0, i] += g * (kr[i] * sr[i] - ki[i] * ei[i])
        lv[1, i] += g * (kr[i] * si[i] + ki[i] * er[i])


@njit(cache=True, fastmath=True, inline="always")
def _front_scatter(acc, c, s, lv, n):
    """Add a heading pair's along-track rows to the flux rows ``lv[2:6]`` (fx, fy)."""
    for i in range(n):
        ar = acc[0, i]
        ai = acc[1, i]
        lv[2, i] += c * ar
        lv[3, i] += c * ai
        lv[4, i] += s * ar
        lv[5, i] += s * ai


@njit(cache=True, fastmath=True, inline="always")
def _add_rows(row, re, im, n):
    """row += re + i im, one complex row."""
    for i in range(n):
        z = row[i]
        row[i] = complex(z.real + re[i], z.imag + im[i])


@njit(cache=True, fastmath=True, inline="always")
def _convolve_front_block(G, kr, ki, cs, sn, iv, starts, gf, gq, gc, f0, f1, sd, acc, lv):
    J, V, M = kr.shape[0], kr.shape[1], kr.shape[2] - 3
    W = starts.size
    n = f1 - f0
    _sums_and_differences(G, sd, f0, f1)
    for w in range(W):
        # the caps and the window's quadratic rows, with kernels both headings share
        for h in range(2):
            lv[:2, :n] = 0.0
            for j in range(J):
                for v in range(V):
                    t = sd[j, v, w]
                    _even_pullback(lv, t[0], t[1], t[2], t[3], kr[j, v, M + h, f0:f1],
                                   ki[j, v, M + h, f0:f1], 1.0, n)
            _add_rows(gc[h, w, f0:f1], lv[0], lv[1], n)
        lv[:6, :n] = 0.0
        for j in range(J):
            acc[:2, :n] = 0.0
            for v in range(V):
                t = sd[j, v, w]
                x = iv[v]
                _even_pullback(acc, t[0], t[1], t[2], t[3], kr[j, v, M + 2, f0:f1],
                               ki[j, v, M + 2, f0:f1], 0.5 * x * x, n)
            c = cs[j]
            s = sn[j]
            qa = s * s
            qb = -2.0 * s * c
            qc = c * c
            for i in range(n):
                a0 = acc[0, i]
                a1 = acc[1, i]
                lv[0, i] += qa * a0
                lv[1, i] += qa * a1
                lv[2, i] += qb * a0
                lv[3, i] += qb * a1
                lv[4, i] += qc * a0
                lv[5, i] += qc * a1
        for k in range(3):
            _add_rows(gq[k, w, f0:f1], lv[2 * k], lv[2 * k + 1], n)
        for m in range(M):
            q = starts[w] + m
            lv[:6, :n] = 0.0
            for j in range(J):
                acc[:2, :n] = 0.0
                for v in range(V):
                    t = sd[j, v, w]
                    _front_pullback(lv, acc, t[0], t[1], t[2], t[3], kr[j, v, m, f0:f1],
                                    ki[j, v, m, f0:f1], iv[v], n)
                _front_scatter(acc, cs[j], sn[j], lv, n)
            for k in range(3):
                _add_rows(gf[k, q, f0:f1], lv[2 * k], lv[2 * k + 1], n)


@njit(cache=True, fastmath=True)
def convolve_front(G, kr, ki, cs, sn, iv, starts, gf, gq, gc):
    """Transpose of :func:`correlate_front`.

    ``G`` (J, 2, V, W, F) are the spectra of the gradient weights of both
    headings of each pair; ``gf`` (3, K, F), ``gq`` (3, W, F) and ``gc``
    (2, W, F), complex, are accumulated with the spectra of the derivatives with
    respect to the fields of ``fr``, of ``qr`` and of ``cr`` of
    :func:`correlate_front`.
    """
    J, V, W, F = kr.shape[0], kr.shape[1], starts.size, gf.shape[2]
    sd = np.empty((J, V, W, 4, FRONT_BLOCK))
    acc = np.empty((2, FRONT_BLOCK))
    lv = np.empty((6, FRONT_BLOCK))
    for f0 in range(0, F, FRONT_BLOCK):
        _convolve_front_block(G, kr, ki, cs, sn, iv, starts, gf, gq, gc, f0,
                              min(F, f0 + FRONT_BLOCK), sd, acc, lv)


@njit(cache=True, fastmath=True, parallel=True)
def convolve_front_parallel(G, kr, ki, cs, sn, iv, starts, gf, gq, gc):
    """Thread-parallel twin of :func:`convolve_front` (blocks write disjoint frequencies)."""
    J, V, W, F = kr.shape[0], kr.shape[1], starts.size, gf.shape[2]
    nb = (F + FRONT_BLOCK - 1) // FRONT_BLOCK
    for b in prange(nb):
        sd = np.empty((J, V, W, 4, FRONT_BLOCK))
        acc = np.empty((2, FRONT_BLOCK))
        lv = np.empty((6, FRONT_BLOCK))
        _convolve_front_block(G, kr, ki, cs, sn, iv, starts, gf, gq, gc, b * FRONT_BLOCK,
                              min(F, (b + 1) * FRONT_BLOCK), sd, acc, lv)


# -------------------------------------------------------------- Poisson terms
TAIL_BELOW = 0.25  # below this lambda, F is summed as its series tail
TAIL_TERMS = 12  # lambda < 1/4: 12 more terms leave less than 0.25^12 / 13! ~ 2e-17 of the tail


@njit(cache=True, fastmath=True)
def poisson_terms(corr, nx, coef, gamma, weight):
    """``sum_r weight[r] sum F(lambda[r])``; overwrites ``corr`` with the gradient weights.

    Parameters
    ----------
    corr : (R, ny, P) correlation sums; the first ``nx`` columns are used,
        ``lambda = coef * corr`` clipped at zero. On return
        ``corr[r, :, :nx] = weight[r] coef dF/dlambda`` and the other columns
        are zero, ready for the padded forward transform.
    nx : int, the live columns (the grid's), nx <= P
    coef : float, ``N dA`` (lambda per unit correlation sum)
    gamma : int
    weight : (R,) quadrature weights

    Notes
    -----
    With ``e = exp(-lambda)``,
    ``F = P(Poisson(lambda) >= gamma) = 1 - e sum_{z<gamma} lambda^z / z!`` and
    ``dF/dlambda = e lambda^(gamma-1) / (gamma-1)!``. For small lambda the
    difference cancels, so below ``TAIL_BELOW`` F is the tail
    ``e sum_{z>=gamma} lambda^z / z!`` (fixed length); it is only computed for
    rows that need it. Each loop runs over contiguous cells with a fixed trip
    count, so it vectorises, the exponential included (:func:`exp_neg`).
    """
    R, ny, P = corr.shape
    lam = np.empty(nx)
    er = np.empty(nx)
    t = np.empty(nx)
    s = np.empty(nx)
    # the tail's Horner factors 1 / (gamma + k), k = 1 .. TAIL_TERMS
    q = 1.0 / (gamma + np.arange(1.0, TAIL_TERMS + 1.0))
    inv_g = 1.0 / gamma
    total = 0.0
    for r in range(R):
        sub = 0.0
        gw = weight[r] * coef
        for y in range(ny):
            c = corr[r, y]
            small = False
            for x in range(nx):
                lam[x] = max(coef * c[x], 0.0)  # a NaN stays NaN (and reaches the total)
                er[x] = exp_neg(lam[x])
                t[x] = 1.0
                s[x] = 1.0
                small |= lam[x] < TAIL_BELOW
            for z in range(1, gamma):
                inv = 1.0 / z
                for x in range(nx):
                    t[x] *= lam[x] * inv
                    s[x] += t[x]
            if small:
                # tail = sum_{z = gamma .. gamma + TAIL_TERMS} lambda^z / z!, by Horner:
                # t lambda / gamma (1 + lambda / (gamma + 1) (1 + ...)); the inner loop has a
                # fixed trip count, so LLVM unrolls it and vectorises the loop over x
                for x in range(nx):
                    a = lam[x]
                    h = 1.0
                    for k in range(TAIL_TERMS - 1, -1, -1):
                        h = 1.0 + a * q[k] * h
                    tail = t[x] * a * inv_g * h
                    sub += er[x] * tail if a < TAIL_BELOW else 1.0 - er[x] * s[x]
            else:
                for x in range(nx):
                    sub += 1.0 - er[x] * s[x]
            for x in range(nx):
                c[x] = gw * er[x] * t[x]
            for x in range(nx, P):
                c[x] = 0.0
        total += weight[r] * sub
    return total


@njit(cache=True, fastmath=True)
def poisson_terms_cells(corr, nx, coef, gamma, weight):
    """:func:`poisson_terms` with a weight per cell: ``sum_r sum_x weight[r, x] F(lambda[r, x])``.

    Parameters
    ----------
    corr : (R, ny, P) correlation sums, as in :func:`poisson_terms`; on return
        ``corr[r, :, :nx] = weight[r] coef dF/dlambda`` and the other columns zero.
    nx : int, the live columns (the grid's), nx <= P
    coef : float, ``N dA``
    gamma : int
    weight : (R, ny, nx) quadrature weights of each row's start cells (zero on the
        starts a land mask excludes)

    Notes
    -----
    The same arithmetic as :func:`poisson_terms` cell by cell; only the weight
    moves inside the sum over the cells.
    """
    R, ny, P = corr.shape
    lam = np.empty(nx)
    er = np.empty(nx)
    t = np.empty(nx)
    s = np.empty(nx)
    q = 1.0 / (gamma + np.arange(1.0, TAIL_TERMS + 1.0))
    inv_g = 1.0 / gamma
    total = 0.0
    for r in range(R):
        for y in range(ny):
            c = corr[r, y]
            wy = weight[r, y]
            small = False
            for x in range(nx):
                lam[x] = max(coef * c[x], 0.0)
                er[x] = exp_neg(lam[x])
                t[x] = 1.0
                s[x] = 1.0
                small |= lam[x] < TAIL_BELOW
            for z in range(1, gamma):
                inv = 1.0 / z
                for x in range(nx):
                    t[x] *= lam[x] * inv
                    s[x] += t[x]
            if small:
                for x in range(nx):
                    a = lam[x]
                    h = 1.0
                    for k in range(TAIL_TERMS - 1, -1, -1):
                        h = 1.0 + a * q[k] * h
                    tail = t[x] * a * inv_g * h
                    total += wy[x] * (er[x] * tail if a < TAIL_BELOW else 1.0 - er[x] * s[x])
            else:
                for x in range(nx):
                    total += wy[x] * (1.0 - er[x] * s[x])
            for x in range(nx):
                c[x] = wy[x] * coef * er[x] * t[x]
            for x in range(nx, P):
                c[x] = 0.0
    return total


# ------------------------------------------------------------- tracks at sea
#: two crossings of grid lines closer than this fraction of a track count as one
#: crossing through a cell corner: a track through a vertex enters neither of the
#: two cells that only touch it there, whatever the round-off of cos and sin
CORNER_TIE = 1e-10


@njit(cache=True)
def _segment_at_sea(px, py, qx, qy, land):
    """Whether the segment from p to q (in cell units) enters no land cell.

    Walks the cells the segment passes through, in order (Amanatides and Woo);
    cells outside the grid are sea. A segment through a cell corner enters
    neither of the cells that only touch it there; a point on a grid line
    belongs to the cell above or to the right of it.
    """
    ny, nx = land.shape
    ix = int(np.floor(px))
    iy = int(np.floor(py))
    ddx = qx - px
    ddy = qy - py
    sx = 1 if ddx > 0.0 else -1
    sy = 1 if ddy > 0.0 else -1
    if ddx != 0.0:
        tx = ((ix + 1.0 if ddx > 0.0 else float(ix)) - px) / ddx
        dtx = 1.0 / abs(ddx)
    else:
        tx = np.inf
        dtx = np.inf
    if ddy != 0.0:
        ty = ((iy + 1.0 if ddy > 0.0 else float(iy)) - py) / ddy
        dty = 1.0 / abs(ddy)
    else:
        ty = np.inf
        dty = np.inf
    while True:
        if 0 <= ix < nx and 0 <= iy < ny and land[iy, ix]:
            return False
        t = min(tx, ty)
        if not t < 1.0:  # the end is in this cell (a NaN ends the walk too)
            return True
        if abs(tx - ty) <= CORNER_TIE:
            ix += sx
            iy += sy
            tx += dtx
            ty += dty
        elif tx < ty:
            ix += sx
            tx += dtx
        else:
            iy += sy
            ty += dty


@njit(cache=True, parallel=True)
def tracks_at_sea(x0, y0, ex, ey, land, dx, dy, out):
    """``out[k]``: whether the track from ``(x0, y0)[k]`` to ``+ (ex, ey)[k]`` stays at sea.

    Positions and displacements in km; ``land`` (ny, nx) bool on cells of
    ``dx`` x ``dy`` km. A track is at sea when every cell it passes through,
    its start cell included, is water or outside the grid.
    """
    for k in prange(x0.shape[0]):
        px = x0[k] / dx
        py = y0[k] / dy
        out[k] = _segment_at_sea(px, py, px + ex[k] / dx, py + ey[k] / dy, land)
