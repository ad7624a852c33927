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

from adjointdoc._kernels.exp import exp_neg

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
def _convolve_block(G, kr, ki, starts, grad, f0, f1, sd):
    J, V, M = kr.shape[0], kr.shape[1], kr.shape[2]
    W = starts.size
    n = f1 - f0
    # S = G_a + G_b and D = G_a - G_b of the block, as planes (Sr, Si, Dr, Di)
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
