"""Numba kernel of the grid transfer of coarse-to-fine continuation.

Contract (shared with the other kernel modules): plain arrays in, preallocated
arrays out, no validation. :func:`prolong_bilinear` is what
:func:`adjointdoc.controls.prolong` runs: NumPy's fancy indexing along the last
axis gathered one element at a time through temporaries and took 27 ms for a
(72, 2, 64, 64) -> 128^2 control; a continuation prolongs the control and all its
curvature pairs at every level. The arithmetic is NumPy's, in the same order and
without contraction, so the result is the same bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def prolong_bilinear(field, jy0, jy1, ty, ix0, ix1, tx, out):
    """Bilinear interpolation of each coarse plane to the fine grid.

    Parameters
    ----------
    field : (L, ny_c, nx_c) float32 or float64
    jy0, jy1, ty : (ny_f,) rows below and above each fine centre, and the weight of the upper
    ix0, ix1, tx : (nx_f,) the same for the columns
    out : (L, ny_f, nx_f) float64

    Notes
    -----
    ``row = f[jy0] (1 - ty) + f[jy1] ty``, then ``out = row[ix0] (1 - tx) + row[ix1] tx``:
    rows first, as the NumPy expression it replaces.
    """
    L, _, nxc = field.shape
    nyf, nxf = jy0.size, ix0.size
    row = np.empty(nxc)
    for p in range(L):
        for j in range(nyf):
            a = field[p, jy0[j]]
            b = field[p, jy1[j]]
            t = ty[j]
            s = 1.0 - t
            for i in range(nxc):
                row[i] = np.float64(a[i]) * s + np.float64(b[i]) * t
            o = out[p, j]
            for i in range(nxf):
                o[i] = row[ix0[i]] * (1.0 - tx[i]) + row[ix1[i]] * tx[i]
