"""The kernels of the track stadium, and their spectra cached per (model, grid).

``K_{theta,V,m}`` is the fraction of each cell (sampled on a jittered ``S x S``
sub-grid, :func:`subcell_points`) lying in piece ``m`` of the stadium of a
track of heading theta and speed V: the paper's piece sum. The distinct-sensor
coverage runs on the same stadium split into the rectangles swept by the
target's perpendicular diameter in each interval and the two end caps
(:func:`front_kernels`). :func:`spectra` gives the zero-padded real
FFTs the detection sweep runs on, computed once per (target model, grid), each
arithmetic on first use, and kept while the model lives, or, when they
exceed a memory budget (:data:`SPECTRA_BYTES`), transformed one chunk of
heading pairs at a time by each sweep (:meth:`KernelSpectra.pieces`).
"""

from __future__ import annotations

import weakref
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
import scipy.fft as sfft

from adjointdoc._kernels import detection as kd
from adjointdoc.detection.transforms import batch_rows
from adjointdoc.errors import ConfigError, check_count
from adjointdoc.grid import Grid

if TYPE_CHECKING:  # pragma: no cover
    from adjointdoc.detection.model import TargetModel

__all__ = ["subcell_points", "piece_kernels", "front_kernels", "spectra",
           "KernelSpectra", "SweepPlanes", "SPECTRA_BYTES", "check_spectra_bytes"]

#: the piece spectra are kept between sweeps when they take at most this many bytes
#: in the sweep's arithmetic: 125 MB at 128 cells a side are kept, the 500 MB at 256
#: (double) are transformed again by every sweep, one chunk of heading pairs at a
#: time, from the rasterised kernels (3 MB): the same numbers, bit for bit
SPECTRA_BYTES = 1 << 28


@lru_cache(maxsize=16)
def subcell_points(S: int) -> tuple[np.ndarray, np.ndarray]:
    """Sub-sample pattern of one cell: ``S*S`` jittered points, point-symmetric.

    Returns
    -------
    u, v : ndarray, shape (S*S,)
        Offsets from the cell centre in units of dx and dy, in (-1/2, 1/2).

    Notes
    -----
    The cell is split into ``S x S`` sub-cells; each sub-cell of the first half
    (row-major) gets one point uniformly at random (fixed seed), and the
    opposite sub-cell its reflection ``(u, v) -> (-u, -v)`` (the centre sub-cell
    of an odd S keeps its centre). The symmetry makes the kernels of opposite
    headings exact reflections of each other. A regular tensor pattern would
    alias straight stadium edges at 0, 45 and 90 degrees (errors of 2% at
    r = 2 dx); jittering turns that bias into a small random error that
    averages out along an edge.
    """
    n = S * S
    rng = np.random.default_rng(20240611 + S)
    cu = (np.arange(n) % S + 0.5) / S - 0.5
    cv = (np.arange(n) // S + 0.5) / S - 0.5
    ju = (rng.random(n) - 0.5) / S
    jv = (rng.random(n) - 0.5) / S
    half = np.arange(n) < n // 2
    ju[~half] = -ju[::-1][~half]
    jv[~half] = -jv[::-1][~half]
    if n % 2:
        ju[n // 2] = jv[n // 2] = 0.0
    return cu + ju, cv + jv


def _piece_box(theta, V, r, dt, M, dx, dy):
    """Cell offsets ``(iy, ix)`` of the bounding box of one stadium (see :func:`_piece_kernels`)."""
    c, s = np.cos(theta), np.sin(theta)
    L = V * dt * M
    ex, ey = L * c, L * s
    lo_x, hi_x = min(0.0, ex) - r, max(0.0, ex) + r
    lo_y, hi_y = min(0.0, ey) - r, max(0.0, ey) + r
    ix = np.arange(int(np.floor(lo_x / dx + 0.5)), int(np.ceil(hi_x / dx - 0.5)) + 1)
    iy = np.arange(int(np.floor(lo_y / dy + 0.5)), int(np.ceil(hi_y / dy - 0.5)) + 1)
    return iy, ix


def _piece_kernels(theta, V, r, dt, M, dx, dy, S):
    """Rasterise the M stadium pieces on the cell offsets (see :func:`piece_kernels`)."""
    counts, n, origin = _piece_counts(theta, V, r, dt, M, dx, dy, S)
    return counts / n, origin


def _piece_counts(theta, V, r, dt, M, dx, dy, S, caps=False):
    """Sub-samples of each cell inside each piece, shape (M, by, bx), of ``n = S*S``.

    The counts are kept in the smallest unsigned type that holds n (a byte
    for the default S = 6), an eighth of the float kernel ``counts / n``. With
    ``caps`` the two end caps get pieces of their own (shape (M + 2, by, bx)):
    the half disk behind x0 (index M) and the one ahead of the track's end
    (index M + 1), cut from pieces 0 and M - 1.
    """
    c, s = np.cos(theta), np.sin(theta)
    L = V * dt * M
    iy, ix = _piece_box(theta, V, r, dt, M, dx, dy)
    su, sv = subcell_points(S)
    X = (ix[None, :, None] + su[None, None, :]) * dx  # (1, bx, n)
    Y = (iy[:, None, None] + sv[None, None, :]) * dy  # (by, 1, n)
    a = Y * s + X * c
    b = Y * c - X * s
    inside = (a - np.clip(a, 0.0, L)) ** 2 + b**2 <= r * r
    piece = np.clip(np.floor(a / (V * dt)), 0, M - 1).astype(np.int64)
    if caps:
        piece = np.where(a < 0.0, M, np.where(a > L, M + 1, piece))
    P = M + 2 if caps else M
    by, bx, n = iy.size, ix.size, su.size
    cell = np.broadcast_to(
        (np.arange(by)[:, None] * bx + np.arange(bx)[None, :])[..., None], (by, bx, n)
    )
    key = piece * (by * bx) + cell
    counts = np.bincount(key[inside], minlength=P * by * bx).astype(np.min_scalar_type(n))
    return counts.reshape(P, by, bx), n, (int(iy[0]), int(ix[0]))


def _front_raster(theta, V, r, dt, M, dx, dy, S):
    """The crossing pieces and end caps of one stadium (see :func:`front_kernels`).

    Returns
    -------
    counts : ndarray, shape (M + 3, by, bx), unsigned
        Sub-samples of each cell in the rectangle piece m < M, the rear cap
        (index M), the front cap (index M + 1) and the whole rectangle
        (index M + 2, the sum of the pieces).
    n : int
        Sub-samples per cell, ``S * S``.
    origin : (int, int)
        Cell offset of ``[:, 0, 0]``.
    """
    counts, n, origin = _piece_counts(theta, V, r, dt, M, dx, dy, S, caps=True)
    whole = counts[:M].sum(axis=0, keepdims=True, dtype=np.int64).astype(counts.dtype)
    return np.concatenate([counts, whole]), n, origin


def _kernel_args(model: TargetModel, grid: Grid, i_heading: int, i_speed: int) -> tuple:
    """The arguments of :func:`_piece_kernels` for heading ``i_heading < n/2``."""
    return (float(model.heading[i_heading]), float(model.speed[i_speed]),
            model.sensor_range_km, model.interval_hours, model.window_intervals,
            grid.dx, grid.dy, model.kernel_supersample)


class KernelSpectra:
    """Zero-padded real FFTs of the piece kernels for one (model, grid) pair.

    Attributes
    ----------
    shape : (int, int)
        Padded FFT size ``(Py, Px)``.

    Notes
    -----
    The planes a sweep runs on (:meth:`planes`) are computed on first use for
    each arithmetic and kind (pieces or whole stadia), so a solve in single
    precision never holds the double-precision spectra: at 256 cells a side
    those are 500 MB. Once the double pieces exist, the other planes are
    derived from them (summed, rounded) instead of rasterised again.
    """

    def __init__(self, model: TargetModel, grid: Grid):
        nh, nv = model.heading.size, model.speed.size
        self._J, self._V, self._M = nh // 2, nv, model.window_intervals
        # the rasterisation parameters, not the model: the cache that holds this
        # object is keyed weakly on the model and must not keep it alive
        self._args = {(j, v): _kernel_args(model, grid, j, v)
                      for j in range(nh // 2) for v in range(nv)}
        self._n = (grid.ny, grid.nx)
        # Circular correlation is exact for |offset| < n when P >= n + max|offset|.
        ext_y = ext_x = 0
        for args in self._args.values():
            iy, ix = _piece_box(*args[:-1])  # all but the sub-sample count
            ext_y = max(ext_y, min(grid.ny - 1, max(-iy[0], iy[-1])))
            ext_x = max(ext_x, min(grid.nx - 1, max(-ix[0], ix[-1])))
        self.shape = (
            sfft.next_fast_len(grid.ny + int(ext_y), real=True),
            sfft.next_fast_len(grid.nx + int(ext_x), real=True),
        )
        self._planes: dict[tuple, tuple[np.ndarray, ...]] = {}
        # the rasterised kernels (as sub-sample counts), kept only once a sweep
        # transforms them chunk by chunk
        self._raster: dict[tuple[int, int], tuple[np.ndarray, int, tuple[int, int]]] = {}
        self._front_raster: dict[tuple[int, int], tuple] = {}

    def plane_shape(self, static: bool) -> tuple[int, int, int, int]:
        """Shape (heading pairs, speeds, pieces, F) of :meth:`planes`; one piece if static."""
        Py, Px = self.shape
        return (self._J, self._V, 1 if static else self._M, Py * (Px // 2 + 1))

    def piece_nbytes(self, precision: str) -> int:
        """Bytes of the (re, im) piece planes in ``precision`` ("double" or "single")."""
        item = 4 if precision == "single" else 8
        return 2 * item * int(np.prod(self.plane_shape(False)))

    def kept(self, precision: str) -> bool:
        """Whether the piece planes of ``precision`` are held (built by :meth:`planes`)."""
        return (False, precision) in self._planes

    def planes(self, static: bool, precision: str) -> tuple[np.ndarray, np.ndarray]:
        """The (re, im) planes a sweep runs on, computed once per (static, precision).

        Returns
        -------
        re, im : ndarray, shape (n_headings // 2, n_speeds, M, Py * (Px // 2 + 1))
            Real and imaginary planes of the piece spectra of the headings
            ``j < n_headings / 2``; the opposite heading's spectrum is the
            complex conjugate (a real kernel reflected through the origin of the
            periodic padded domain). Planes, not complex numbers, because the
            compiled frequency loops vectorise on contiguous real rows.
            ``static`` gives the spectra of the whole stadia ``sum_m K_m``
            (M = 1): a static density meets the same kernel in every interval of
            a window, so its coverage is one correlation with the summed pieces.
            ``precision="single"`` gives float32 planes (transformed and summed
            in float64 first).
        """
        key = (static, precision)
        if key not in self._planes:
            self._planes[key] = self._compute(static, np.float32 if precision == "single"
                                              else np.float64)
        return self._planes[key]

    def pieces(self, j0: int, j1: int, precision: str,
               out: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """The piece planes of heading pairs ``j0 <= j < j1``, without keeping them all.

        Parameters
        ----------
        j0, j1 : int
        precision : {"double", "single"}
        out : (ndarray, ndarray), each shape (>= j1 - j0, n_speeds, M, F)
            Real planes of the arithmetic of ``precision``, overwritten.

        Returns
        -------
        re, im : ndarray, shape (j1 - j0, n_speeds, M, F)
            ``planes(False, precision)[j0:j1]``, bit for bit.

        Notes
        -----
        A chunk is transformed from the rasterised kernels, kept as sub-sample
        counts (3 MB at 256 cells a side); kept planes are sliced by
        :class:`SweepPlanes` instead. This is what lets
        a sweep at 256 cells a side run in double precision with 62 MB of
        spectra at a time instead of 500 MB, for about 0.3 s per sweep.
        """
        re, im = out[0][: j1 - j0], out[1][: j1 - j0]
        for jj, j in enumerate(range(j0, j1)):
            for v in range(self._V):
                for m0, m1, Z in self._spectra(j, v, keep=True):
                    _split(Z, re[jj, v, m0:m1], im[jj, v, m0:m1])
        return re, im

    def _spectra(self, j: int, v: int, keep: bool = False, whole: bool = False):
        """Yield ``(m0, m1, Z)``: spectra of pieces ``m0 <= m < m1`` of pair j, speed v.

        ``Z`` (m1 - m0, F) is complex128, in a scratch of a batch of spectra
        (:func:`batch_rows`, or all M with ``whole``) that the next batch
        overwrites (see :meth:`_transforms`); with ``keep`` the rasterised
        kernel is kept for the next call.
        """
        raster = self._raster.get((j, v))
        if raster is None:
            raster = _piece_counts(*self._args[(j, v)])
            if keep:
                self._raster[(j, v)] = raster
        counts, n, origin = raster
        yield from self._transforms(counts / n, origin, whole)  # float64, as piece_kernels

    def _transforms(self, K: np.ndarray, origin: tuple[int, int], whole: bool = False):
        """Yield ``(m0, m1, Z)``: the padded spectra of ``K[m0:m1]``, (m1 - m0, F) complex128.

        The x pass transforms only the rows the kernel touches (the others are
        zero and transform to zero).
        """
        Py, Px = self.shape
        rows, block = _placed_rows(K, *origin, *self._n, Py, Px)
        M = K.shape[0]
        F = Py * (Px // 2 + 1)
        Y = np.empty((M if whole else min(batch_rows(16 * F), M), Py, Px // 2 + 1),
                     dtype=np.complex128)
        for m0 in range(0, M, Y.shape[0]):
            m1 = min(M, m0 + Y.shape[0])
            y = Y[: m1 - m0]
            y[:] = 0.0
            y[:, rows] = sfft.rfft(block[m0:m1], axis=-1, workers=1)
            r = sfft.fft(y, axis=-2, overwrite_x=True, workers=1)
            yield m0, m1, r.reshape(m1 - m0, -1)

    # ------------------------------------------------- distinct-sensor planes
    def front_shape(self) -> tuple[int, int, int, int]:
        """Shape (heading pairs, speeds, M + 3, F) of :meth:`front_planes`."""
        J, V, M, F = self.plane_shape(False)
        return (J, V, M + 3, F)

    def front_nbytes(self, precision: str) -> int:
        """Bytes of the (re, im) front planes (:meth:`front_planes`) in ``precision``."""
        item = 4 if precision == "single" else 8
        return 2 * item * int(np.prod(self.front_shape()))

    def front_kept(self, precision: str) -> bool:
        """Whether the front planes of ``precision`` are held (built by :meth:`front_planes`)."""
        return ("front", precision) in self._planes

    def front_planes(self, precision: str) -> tuple[np.ndarray, np.ndarray]:
        """The (re, im) planes of the distinct-sensor sweep, computed once per precision.

        Returns
        -------
        re, im : ndarray, shape (n_headings // 2, n_speeds, M + 3, F)
            Planes of the spectra of the crossing pieces, the end caps and the
            whole rectangle (:func:`front_kernels`) of the headings
            ``j < n_headings / 2``; those of the opposite heading are the
            complex conjugates.
        """
        key = ("front", precision)
        if key not in self._planes:
            dtype = np.float32 if precision == "single" else np.float64
            re = np.empty(self.front_shape(), dtype=dtype)
            im = np.empty_like(re)
            for j, v in self._args:
                self._front_spectra(j, v, re[j, v], im[j, v])
            self._planes[key] = (re, im)
        return self._planes[key]

    def front_pieces(self, j0: int, j1: int, precision: str,
                     out: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """The front planes of heading pairs ``j0 <= j < j1``, without keeping them all.

        Like :meth:`pieces`, with ``out`` of shape (>= j1 - j0, n_speeds, M + 3, F):
        ``front_planes(precision)`` sliced to ``[j0:j1]``, bit for bit.
        """
        re, im = out[0][: j1 - j0], out[1][: j1 - j0]
        for jj, j in enumerate(range(j0, j1)):
            for v in range(self._V):
                self._front_spectra(j, v, re[jj, v], im[jj, v], keep=True)
        return re, im

    def _front_spectra(self, j: int, v: int, re: np.ndarray, im: np.ndarray,
                       keep: bool = False) -> None:
        """Write the front planes of pair j, speed v into ``re, im`` (each (M + 3, F))."""
        raster = self._front_raster.get((j, v))
        if raster is None:
            raster = _front_raster(*self._args[(j, v)])
            if keep:
                self._front_raster[(j, v)] = raster
        counts, n, origin = raster
        for m0, m1, Z in self._transforms(counts / n, origin):
            _split(Z, re[m0:m1], im[m0:m1])

    def _compute(self, static: bool, dtype) -> tuple[np.ndarray, np.ndarray]:
        pieces = self._planes.get((False, "double"))
        if pieces is not None:  # the same numbers from the double pieces, no rasterisation
            re, im = pieces
            if static:
                re, im = re.sum(axis=2, keepdims=True), im.sum(axis=2, keepdims=True)
            return re.astype(dtype, copy=False), im.astype(dtype, copy=False)
        J, V, M = self._J, self._V, self._M
        Py, Px = self.shape
        F = Py * (Px // 2 + 1)
        re = np.empty((J, V, 1 if static else M, F), dtype=dtype)
        im = np.empty_like(re)
        for j, v in self._args:
            if static:  # summed over all pieces at once, as the pieces' planes are
                (_, _, Z), = self._spectra(j, v, whole=True)
                _split(Z.sum(axis=0, keepdims=True), re[j, v], im[j, v])
            else:
                for m0, m1, Z in self._spectra(j, v):
                    _split(Z, re[j, v, m0:m1], im[j, v, m0:m1])
        return re, im


def _split(Z: np.ndarray, re: np.ndarray, im: np.ndarray) -> None:
    """``re, im = Z.real, Z.imag`` (rounded to the planes' dtype), in one pass for float64.

    float32 planes take NumPy's copies: one more signature of the compiled
    split would be compiled for a path that runs once per model.
    """
    if re.dtype == np.float64:
        kd.split(Z, re, im)
    else:
        re[...], im[...] = Z.real, Z.imag


def _placed_rows(K: np.ndarray, oy: int, ox: int, ny: int, nx: int, Py: int,
                 Px: int) -> tuple[np.ndarray, np.ndarray]:
    """The rows of the padded domain a kernel touches, and their contents.

    Returns
    -------
    rows : ndarray, shape (R,)
        Distinct row indices ``d_y mod Py`` (offsets clipped to ``|d| < n``).
    block : ndarray, shape (M, R, Px)
        Those rows of the padded kernel: offsets d at index ``d mod P``.
    """
    by, bx = K.shape[1:]
    jy, jx = np.arange(by) + oy, np.arange(bx) + ox
    ky, kx = np.abs(jy) < ny, np.abs(jx) < nx
    # distinct rows and columns: P >= n + max|d| keeps the offsets apart mod P
    block = np.zeros((K.shape[0], int(ky.sum()), Px))
    block[:, :, jx[kx] % Px] = K[:, ky][:, :, kx]
    return jy[ky] % Py, block


def piece_kernels(model: TargetModel, grid: Grid, i_heading: int,
                  i_speed: int) -> tuple[np.ndarray, tuple[int, int]]:
    """Piece kernels ``K_{theta,V,m}`` of one heading and speed node of ``model``.

    Returns
    -------
    K : ndarray, shape (M, by, bx)
        Fraction of the cell at offset ``(oy + j, ox + i)`` cells from x0
        lying in piece m.
    origin : (int, int)
        Cell offset ``(oy, ox)`` of ``K[:, 0, 0]``.

    Notes
    -----
    Headings ``j >= n_headings / 2`` are the point reflections of heading
    ``j - n_headings / 2`` (``K_{theta+pi,m}(d) = K_{theta,m}(-d)``, exact for
    the stadium and for the symmetric sub-sample pattern).
    """
    nh = model.heading.size
    if i_heading >= nh // 2:
        K, (oy, ox) = piece_kernels(model, grid, i_heading - nh // 2, i_speed)
        by, bx = K.shape[1:]
        return K[:, ::-1, ::-1].copy(), (-(oy + by - 1), -(ox + bx - 1))
    return _piece_kernels(*_kernel_args(model, grid, i_heading, i_speed))


def front_kernels(model: TargetModel, grid: Grid, i_heading: int,
                  i_speed: int) -> tuple[np.ndarray, tuple[int, int]]:
    """The kernels of the distinct-sensor coverage of one heading and speed node.

    Returns
    -------
    K : ndarray, shape (M + 3, by, bx)
        Fraction of the cell at offset ``(oy + j, ox + i)`` from x0 lying in
        the rectangle piece m < M that the target's perpendicular diameter
        sweeps in interval m, in the rear cap (``K[M]``: the half of the
        detection disk behind x0), in the front cap (``K[M + 1]``: the half
        ahead of the track's end) and in the whole rectangle
        (``K[M + 2] = sum_m K[m]``).
    origin : (int, int)
        Cell offset ``(oy, ox)`` of ``K[:, 0, 0]``.

    Notes
    -----
    The rectangle pieces and the caps split the stadium as the paper's pieces
    do (:func:`piece_kernels`): piece 0 is ``K[0] + K[M]`` and piece M - 1 is
    ``K[M - 1] + K[M + 1]``, sub-sample for sub-sample. Headings
    ``j >= n_headings / 2`` are the point reflections of heading
    ``j - n_headings / 2``.
    """
    nh = model.heading.size
    if i_heading >= nh // 2:
        K, (oy, ox) = front_kernels(model, grid, i_heading - nh // 2, i_speed)
        by, bx = K.shape[1:]
        return K[:, ::-1, ::-1].copy(), (-(oy + by - 1), -(ox + bx - 1))
    counts, n, origin = _front_raster(*_kernel_args(model, grid, i_heading, i_speed))
    return counts / n, origin


class SweepPlanes:
    """The kernel planes of one sweep, kept between sweeps or transformed chunk by chunk.

    The piece planes are held (and cached with the spectra) when they take at
    most ``spectra_bytes``, or when they are already held; otherwise
    :meth:`chunk` transforms those of each chunk of heading pairs into one
    reused buffer. Both give the same numbers, bit for bit. The whole-stadium
    planes of a static density are M times smaller and always kept.

    Parameters
    ----------
    ks : KernelSpectra
        The spectra of the sweep's (model, grid).
    static : bool
        Whole-stadium planes (a static density) instead of the pieces.
    precision : {"double", "single"}
    spectra_bytes : int
        The budget for kept piece planes (see :data:`SPECTRA_BYTES`).
    front : bool
        The planes of the distinct-sensor sweep (:meth:`KernelSpectra.front_planes`)
        instead of those of the piece sum.

    Attributes
    ----------
    shape : (int, int, int, int)
        (heading pairs, speeds, pieces, F) of the whole set of planes (M + 3
        for the distinct model: the crossing pieces, the caps, the rectangle).
    dtype : numpy.dtype
        float64 or float32.
    streamed : bool
        Whether :meth:`chunk` transforms the planes instead of slicing kept ones.
    """

    def __init__(self, ks: KernelSpectra, static: bool, precision: str, spectra_bytes: int,
                 front: bool = False):
        self._ks, self._precision, self._front = ks, precision, front and not static
        self.shape = ks.plane_shape(static)
        self.dtype = np.dtype(np.float32 if precision == "single" else np.float64)
        if self._front:
            self.shape = ks.front_shape()
            self.streamed = (not ks.front_kept(precision)
                             and ks.front_nbytes(precision) > spectra_bytes)
            self._planes = None if self.streamed else ks.front_planes(precision)
        else:
            self.streamed = (not static and not ks.kept(precision)
                             and ks.piece_nbytes(precision) > spectra_bytes)
            self._planes = None if self.streamed else ks.planes(static, precision)
        self._buf = None

    def chunk(self, j0: int, j1: int) -> tuple[np.ndarray, np.ndarray]:
        """Planes (re, im) of heading pairs ``j0 <= j < j1``, shape (j1 - j0, V, M, F).

        For the distinct model's planes the third axis holds the M crossing
        pieces, the two caps and the whole rectangle (M + 3).
        """
        if not self.streamed:
            return self._planes[0][j0:j1], self._planes[1][j0:j1]
        if self._buf is None or self._buf[0].shape[0] < j1 - j0:
            shape = (j1 - j0, *self.shape[1:])
            self._buf = (np.empty(shape, self.dtype), np.empty(shape, self.dtype))
        if self._front:
            return self._ks.front_pieces(j0, j1, self._precision, self._buf)
        return self._ks.pieces(j0, j1, self._precision, self._buf)


def check_spectra_bytes(spectra_bytes) -> int:
    """The memory budget of the kept kernel spectra, checked (``None``: the default)."""
    if spectra_bytes is None:
        return SPECTRA_BYTES
    return check_count("spectra_bytes", spectra_bytes,
                       f"bytes of kernel spectra kept between sweeps; 0 transforms them in "
                       f"every sweep, None is the default {SPECTRA_BYTES}", ConfigError)


#: spectra per live target model, then per grid: the model is frozen data, so its
#: spectra on a grid never change; they go when the model does
_SPECTRA: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def spectra(model: TargetModel, grid: Grid) -> KernelSpectra:
    """The kernel spectra of ``model`` on ``grid``, computed on first use and cached.

    The cache is keyed on the model (by identity, while it lives) and on the
    grid's size and extent; a new grid (a refinement study) adds an entry.
    """
    per_grid = _SPECTRA.setdefault(model, {})
    key = (grid.nx, grid.ny, grid.Lx, grid.Ly)
    if key not in per_grid:
        per_grid[key] = KernelSpectra(model, grid)
    return per_grid[key]
