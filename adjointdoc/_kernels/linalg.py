"""Numba kernels of the optimisers: fused vector updates on control-sized arrays.

Contract (shared with the other kernel modules): plain arrays in, preallocated
arrays out, no validation. A control is (K, 2, ny, nx) float64, C-contiguous;
the kernels see it flat (``ravel()`` of a contiguous array is a view) or as
(K, 2, C) with C = ny * nx.

The two-loop recursion of L-BFGS is a chain of ``dot`` and ``axpy`` over the
stored pairs; done with NumPy, each ``q -= a y`` makes a temporary and each dot
is a separate pass, so the recursion costs more memory traffic than the
transport solve. :func:`axpy_dot` does one update and the next dot in one pass.
:func:`pair_into` writes a new pair in single precision and its inner
products in one pass, :func:`dot_step` is the Armijo test's inner product
without the difference array, and :func:`step_project_disk` forms the trial
point ``P(u + t d)`` in one pass (three with NumPy and two temporaries).
:func:`field_sum`, a reduction like the others, is the transport forward's
check for NaN and inf.

Reductions are compiled with ``reassoc`` (and ``contract``): without it LLVM
must keep the order of a floating-point sum and the loop runs scalar, bound by
the latency of one add. The result is still deterministic for a given build,
which is what the exact resume of a run needs.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_REASSOC = {"reassoc", "contract"}  # vectorised sums; no assumption about NaN or inf


@njit(cache=True, fastmath=_REASSOC)
def dot(a, b):
    """``sum(a * b)`` of two flat arrays (float64 products, also for float32 input)."""
    acc = 0.0
    for i in range(a.shape[0]):
        acc += np.float64(a[i]) * b[i]
    return acc


@njit(cache=True, fastmath=_REASSOC)
def field_sum(phi):
    """Sum of the cells of one density (ny, nx); NaN or inf when any entry is.

    The forward sweep's finite-value check: taken right after the transport kernel
    wrote the field, while it is in cache, it replaces a pass over the whole
    (K + 1) n^2 path from memory (4.4 against 13-19 ms for 101 fields of 512^2).
    """
    acc = 0.0
    ny, nx = phi.shape
    for j in range(ny):
        for i in range(nx):
            acc += phi[j, i]
    return acc


@njit(cache=True, fastmath=_REASSOC)
def dot_step(g, a, b):
    """``sum(g * (a - b))`` of three flat arrays, without forming ``a - b``."""
    acc = 0.0
    for i in range(g.shape[0]):
        acc += g[i] * (a[i] - b[i])
    return acc


@njit(cache=True, fastmath=_REASSOC)
def pair_into(u_new, u, d_new, d, inv_w, s, y):
    """Write the pair ``s = u_new - u``, ``y = (d_new - d) inv_w`` (float32) in one pass.

    Returns ``(s64 . s64, s . y, s . s, y . y)``: the first from the float64
    step (its length), the others from the stored float32 pair.
    """
    ss64 = 0.0
    sy = 0.0
    ss = 0.0
    yy = 0.0
    for i in range(u.shape[0]):
        ds = u_new[i] - u[i]
        ss64 += ds * ds
        a = np.float32(ds)
        b = np.float32((d_new[i] - d[i]) * inv_w)
        s[i] = a
        y[i] = b
        fa = np.float64(a)
        fb = np.float64(b)
        sy += fa * fb
        ss += fa * fa
        yy += fb * fb
    return ss64, sy, ss, yy


@njit(cache=True, fastmath=_REASSOC)
def axpy_dot(q, alpha, x, z):
    """``q += alpha x`` in place, then return ``sum(z * q)`` (the new q), in one pass."""
    acc = 0.0
    for i in range(q.shape[0]):
        v = q[i] + alpha * x[i]
        q[i] = v
        acc += z[i] * v
    return acc


@njit(cache=True, fastmath=_REASSOC)
def axpy(q, alpha, x):
    """``q += alpha x`` in place."""
    for i in range(q.shape[0]):
        q[i] += alpha * x[i]


# The density scaling of the L-BFGS start matrix, H0 = gamma D, with one factor per
# interval and cell for both components: D commutes with the rim projections of
# the free directions, and with the disk projection.
@njit(cache=True)
def density_metric(phi, shift, out):
    """``out[k, c] = 1 / ((phi[k, c] + phi[k + 1, c]) / 2 + shift)``; phi (K + 1, C), out (K, C)."""
    K, C = out.shape
    for k in range(K):
        a, b, o = phi[k], phi[k + 1], out[k]
        for c in range(C):
            o[c] = 1.0 / (0.5 * (a[c] + b[c]) + shift)


@njit(cache=True)
def scale_cells(v, gamma, D):
    """``v[k, i, c] *= gamma D[k, c]`` in place; v (K, 2, C), D (K, C)."""
    K, _, C = v.shape
    for k in range(K):
        x, y, d = v[k, 0], v[k, 1], D[k]
        for c in range(C):
            f = gamma * d[c]
            x[c] *= f
            y[c] *= f


@njit(cache=True, fastmath=_REASSOC)
def dot_cells(a, D, b):
    """``sum a[k, i, c] D[k, c] b[k, i, c]`` (float64 products); a, b (K, 2, C), D (K, C)."""
    K, _, C = a.shape
    acc = 0.0
    for k in range(K):
        ax, ay, bx, by, d = a[k, 0], a[k, 1], b[k, 0], b[k, 1], D[k]
        for c in range(C):
            acc += d[c] * (np.float64(ax[c]) * bx[c] + np.float64(ay[c]) * by[c])
    return acc


@njit(cache=True, inline="always")
def _rim_cell(u, g, k, c, lim):
    """``(ux, uy, |u|, g . u, active)`` of cell c of interval k (the test of both below)."""
    ux = u[k, 0, c]
    uy = u[k, 1, c]
    s = np.sqrt(ux * ux + uy * uy)
    gu = g[k, 0, c] * ux + g[k, 1, c] * uy
    return ux, uy, s, gu, (s >= lim and s > 0.0 and gu < 0.0)


@njit(cache=True)
def free_directions(v, u, g, u_max, eps, out):
    """``out = Z v``: v with its radial part removed in the active cells of the disk.

    ``v, u, g, out`` are (K, 2, C). A cell is active when ``|u| >= u_max - eps``
    and ``g . u < 0`` (the descent direction -g points out of the disk); there
    ``out = v - (v . n) n`` with ``n = u / |u|``, elsewhere ``out = v``. ``out``
    may be ``v``. Returns the number of active cells.
    """
    K, _, C = u.shape
    n_active = 0
    for k in range(K):
        for c in range(C):
            ux, uy, s, _, active = _rim_cell(u, g, k, c, u_max - eps)
            vx = v[k, 0, c]
            vy = v[k, 1, c]
            if active:
                nx = ux / s
                ny = uy / s
                r = vx * nx + vy * ny
                vx -= r * nx
                vy -= r * ny
                n_active += 1
            out[k, 0, c] = vx
            out[k, 1, c] = vy
    return n_active


@njit(cache=True)
def push_active_radial(d, u, g, u_max, eps, gamma, D):
    """``d += -gamma D (g . n) n`` in the active cells of :func:`free_directions`.

    The diagonal part of the two-metric projection: an active cell (``|u| >=
    u_max - eps``, ``g . u < 0``) has no radial part in ``Z H Z g``, and takes the
    scaled gradient step outward instead, which the disk projection then cuts at
    the rim. ``d, u, g`` (K, 2, C), ``D`` (K, C). Returns the number of active cells.
    """
    K, _, C = u.shape
    n_active = 0
    for k in range(K):
        for c in range(C):
            ux, uy, s, gu, active = _rim_cell(u, g, k, c, u_max - eps)
            if active:
                f = -gamma * D[k, c] * gu / (s * s)  # -gamma D (g . n) / |u|, along u
                d[k, 0, c] += f * ux
                d[k, 1, c] += f * uy
                n_active += 1
    return n_active


# The projections take the rows of one interval as 1-D views and write the factor
# as min(1, u_max / |u|): LLVM then vectorises the loop (2.4x faster at 128^2 than
# with a branch), and the factor is the same number in every case, so are the
# results (|u| = 0 gives u_max / 0 = inf under NumPy's error model, and f = 1).
@njit(cache=True, inline="always", error_model="numpy")
def _disk_factor(ux, uy, u_max):
    return min(1.0, u_max / np.sqrt(ux * ux + uy * uy))


@njit(cache=True, error_model="numpy")
def project_disk(u, u_max, out):
    """``out = u min(1, u_max / |u|)`` per cell: the projection onto the disk; u, out (K, 2, C)."""
    K, _, C = u.shape
    for k in range(K):
        ux_, uy_, ox, oy = u[k, 0], u[k, 1], out[k, 0], out[k, 1]
        for c in range(C):
            ux = ux_[c]
            uy = uy_[c]
            f = _disk_factor(ux, uy, u_max)
            ox[c] = ux * f
            oy[c] = uy * f


@njit(cache=True, error_model="numpy")
def step_project_disk(u, t, d, u_max, out):
    """``out = P(u + t d)`` per cell, in one pass: the trial point of a projected line search.

    The same numbers as ``project_disk(u + t * d)`` bit for bit (the product
    and the sum are rounded separately, as NumPy does; no contraction to FMA),
    without the two temporaries. u, d, out (K, 2, C).
    """
    K, _, C = u.shape
    for k in range(K):
        ux_, uy_, dx_, dy_, ox, oy = u[k, 0], u[k, 1], d[k, 0], d[k, 1], out[k, 0], out[k, 1]
        for c in range(C):
            ux = ux_[c] + t * dx_[c]
            uy = uy_[c] + t * dy_[c]
            f = _disk_factor(ux, uy, u_max)
            ox[c] = ux * f
            oy[c] = uy * f


@njit(cache=True, fastmath=_REASSOC)
def disk_residual_squared(u, g, u_max):
    """``sum |P(u - g) - u|^2`` over the cells, P the disk projection; u, g (K, 2, C)."""
    K, _, C = u.shape
    acc = 0.0
    for k in range(K):
        for c in range(C):
            vx = u[k, 0, c] - g[k, 0, c]
            vy = u[k, 1, c] - g[k, 1, c]
            s = np.sqrt(vx * vx + vy * vy)
            f = u_max / s if s > u_max else 1.0
            rx = vx * f - u[k, 0, c]
            ry = vy * f - u[k, 1, c]
            acc += rx * rx + ry * ry
    return acc
