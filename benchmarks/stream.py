"""The bandwidth probe: ``out = a + b + c``, three arrays in and one out.

A kernel cannot stream cells faster than this pass; ``run.py`` times it next
to the transport kernels so their ns per cell read against the memory limit.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True)
def stream_3in_1out(a, b, c, out):
    """Bandwidth reference: ``out = a + b + c`` over (ny, nx) arrays, serial."""
    ny, nx = out.shape
    for j in range(ny):
        for i in range(nx):
            out[j, i] = a[j, i] + b[j, i] + c[j, i]


@njit(cache=True, parallel=True)
def stream_3in_1out_parallel(a, b, c, out):
    """Thread-parallel twin of :func:`stream_3in_1out`."""
    ny, nx = out.shape
    for j in prange(ny):
        for i in range(nx):
            out[j, i] = a[j, i] + b[j, i] + c[j, i]


def stream_3in_1out_numpy(a, b, c, out):
    """NumPy twin of :func:`stream_3in_1out` (preallocated ``out``)."""
    np.add(a, b, out=out)
    np.add(out, c, out=out)
