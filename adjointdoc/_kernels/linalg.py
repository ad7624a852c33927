"""Numba kernels of the optimisers: fused vector updates on control-sized arrays.

Contract (shared with the other kernel modules): plain arrays in, preallocated
arrays out, no validation. A control is (K, 2, ny, nx) float64, C-contiguous;
the kernels see it flat (``ravel()`` of a contiguous array is a view) or as
(K, 2, C) with C = ny * nx.

The two-loop recursion of L-BFGS is a chain of ``dot`` and ``axpy`` over the
stored pairs; done with NumPy, each ``q -= a y`` makes a temporary and each dot
is a separate pass, so the recursion costs more memory traffic than the
transport solve. :func:`axpy_dot` does one update and the next dot in one pass.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def dot(a, b):
    """``sum(a * b)`` of two flat arrays."""
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


@njit(cache=True)
def axpy_dot(q, alpha, x, z):
    """``q += alpha x`` in place, then return ``sum(z * q)`` (the new q), in one pass."""
    acc = 0.0
    for i in range(q.shape[0]):
        v = q[i] + alpha * x[i]
        q[i] = v
        acc += z[i] * v
    return acc


@njit(cache=True)
def axpy(q, alpha, x):
    """``q += alpha x`` in place."""
    for i in range(q.shape[0]):
        q[i] += alpha * x[i]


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
    lim = u_max - eps
    for k in range(K):
        for c in range(C):
            ux = u[k, 0, c]
            uy = u[k, 1, c]
            s = np.sqrt(ux * ux + uy * uy)
            vx = v[k, 0, c]
            vy = v[k, 1, c]
            if s >= lim and s > 0.0 and g[k, 0, c] * ux + g[k, 1, c] * uy < 0.0:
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
def project_disk(u, u_max, out):
    """``out = u min(1, u_max / |u|)`` per cell: the projection onto the disk; u, out (K, 2, C)."""
    K, _, C = u.shape
    for k in range(K):
        for c in range(C):
            ux = u[k, 0, c]
            uy = u[k, 1, c]
            s = np.sqrt(ux * ux + uy * uy)
            f = u_max / s if s > u_max else 1.0
            out[k, 0, c] = ux * f
            out[k, 1, c] = uy * f


@njit(cache=True)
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
