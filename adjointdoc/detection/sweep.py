"""The FFT sweep over the density series: coverage, P_t and its derivative.

One sweep serves :func:`coverage` and :func:`probability_and_derivative`: the
density spectra are correlated with the kernel spectra of a chunk of heading
pairs (:func:`_coverage_chunks`), inverse-transformed in cache-sized batches
(:func:`_row_batches`), and then either stored (the coverage) or passed
through F, summed with the quadrature weights and, for the derivative,
transformed back and convolved with the same kernel spectra.
"""

from __future__ import annotations

from contextlib import contextmanager

import numba
import numpy as np

from adjointdoc._kernels import detection as kd
from adjointdoc.choices import PRECISIONS, check_choice
from adjointdoc.detection.function import check_form, detection_function
from adjointdoc.detection.kernels import SweepPlanes, check_spectra_bytes, spectra
from adjointdoc.detection.model import TargetModel
from adjointdoc.detection.transforms import batch_rows, irfft_rows, rfft_rows_into
from adjointdoc.errors import ConfigError
from adjointdoc.grid import Grid

__all__ = ["coverage", "direct_coverage", "probability", "probability_and_derivative",
           "check_precision", "check_workers", "pairs_per_chunk"]


def check_workers(workers) -> int:
    """Refuse a thread count that is not an integer >= 1, naming the allowed values."""
    if isinstance(workers, bool) or not isinstance(workers, int | np.integer) or workers < 1:
        raise ConfigError(f"workers={workers!r}: give the threads of the P_t sweep as an "
                          f"integer >= 1, or None for as many as Numba runs (here "
                          f"{numba.get_num_threads()})")
    return int(workers)


def _sweep_workers(workers) -> int:
    # None: the threads Numba runs now (numba.set_num_threads and NUMBA_NUM_THREADS
    # decide; a study's worker processes run one). On a 2-core AMD EPYC two threads
    # made the paper solve 12-16 % faster than one, with the same iterates.
    return numba.get_num_threads() if workers is None else check_workers(workers)


@contextmanager
def _threads(workers: int):
    """Run the compiled loops on ``workers`` threads (the parallel twins), then restore."""
    n = max(1, min(int(workers), numba.config.NUMBA_NUM_THREADS))
    if n == 1:
        yield kd.correlate, kd.convolve
        return
    before = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield kd.correlate_parallel, kd.convolve_parallel
    finally:
        numba.set_num_threads(before)


# ========================================================== coverage
def _density_series(phi_k: np.ndarray, model: TargetModel, grid: Grid) -> tuple[np.ndarray, bool]:
    arr = np.asarray(phi_k)
    if arr.ndim == 2:
        grid.check_field("phi_k", arr)
        return arr, True
    return grid.check_field("phi_k", arr, lead=(model.n_intervals,)), False


def check_precision(precision: str) -> None:
    """Refuse an unknown arithmetic of the sweep, naming the allowed ones."""
    try:
        check_choice("precision", precision, PRECISIONS, ConfigError)
    except ConfigError as e:
        raise ConfigError(f"{e}; 'double' is exact to round-off, 'single' runs float32 "
                          f"transforms (relative error < 1e-6)") from None


def _series(phi_k: np.ndarray, model: TargetModel, grid: Grid, precision: str,
            spectra_bytes: int | None = None):
    """The density series and kernel planes the sweep runs on, and whether phi is static.

    A static density meets the same kernel in all M intervals of every window, so
    its coverage is one correlation with the whole stadium, the same for every
    window: one interval against the summed spectra, with one window start.
    """
    check_precision(precision)
    budget = check_spectra_bytes(spectra_bytes)
    phi, static = _density_series(phi_k, model, grid)
    ks = spectra(model, grid)
    kernels = SweepPlanes(ks, static, precision, budget)
    if static:
        return phi[None], kernels, np.zeros(1, dtype=np.int64), ks.shape, True
    return phi, kernels, model.window_index, ks.shape, False


#: the coverage spectra of one chunk of heading pairs, at most (bytes): at 256
#: cells a side two pairs in double precision are 125 MB, one pair 62 MB, which
#: lowers the peak and was faster too (1.63 against 1.84 s for the sweep)
_CHUNK_BYTES = 1 << 25


def pairs_per_chunk(J, V, W, Kt, F, itemsize):
    """Heading pairs whose coverage spectra one chunk of the sweep holds.

    At most the density spectra's size and ``_CHUNK_BYTES``, but one pair at
    least. Works on floats too (the resource estimate's sizes, ``inf`` included).
    """
    return max(1, min(J, min(Kt * F * itemsize, _CHUNK_BYTES) // (2 * V * W * F * itemsize)))


def _coverage_chunks(series, kernels, starts, shape, workers, correlate):
    """Yield ``(j0, j1, C, kr, ki)``: the coverage spectra of heading pairs ``j0 <= j < j1``.

    ``C`` has shape (j1 - j0, 2, n_speeds, n_windows, F): the spectra of the
    correlation sums ``c / dA`` of heading j (index 1 = 0) and of its opposite
    ``j + n/2`` (index 1 = 1). The buffer is reused by the next chunk and is at
    most the size of the density spectra and at most ``_CHUNK_BYTES`` (but one
    pair), so memory stays O(K grid) whatever the number of headings and speeds.
    ``kr, ki`` are the chunk's kernel planes (:meth:`SweepPlanes.chunk`), valid
    until the next chunk.
    """
    Kt, ny, nx = series.shape
    J, V, _, F = kernels.shape
    W = starts.size
    Py, Px = shape
    real = kernels.dtype
    cplx = np.result_type(real, 1j)
    pr, pi = np.empty((Kt, F), dtype=real), np.empty((Kt, F), dtype=real)
    # in cache-sized batches through one small buffer: the complex spectra of the
    # whole series are never formed
    nb = batch_rows(Py * (Px // 2 + 1) * np.dtype(cplx).itemsize)
    Y = np.empty((min(nb, Kt), Py, Px // 2 + 1), dtype=cplx)
    pad = np.zeros((min(nb, Kt), ny, Px), dtype=real)
    for r0 in range(0, Kt, nb):
        r1 = min(Kt, r0 + nb)
        x = series[r0:r1].astype(real, copy=False)
        Phi = rfft_rows_into(x, Y[: r1 - r0], Px, workers, pad)
        kd.split(Phi, pr[r0:r1], pi[r0:r1])
    nj = int(pairs_per_chunk(J, V, W, Kt, F, np.dtype(cplx).itemsize))
    buf = np.empty((nj, 2, V, W, F), dtype=cplx)
    for j0 in range(0, J, nj):
        j1 = min(J, j0 + nj)
        C = buf[: j1 - j0]
        kr, ki = kernels.chunk(j0, j1)
        correlate(pr, pi, kr, ki, starts, C)
        yield j0, j1, C, kr, ki


def _row_batches(C, shape, ny, workers):
    """Yield ``(r0, r1, corr, Cb)`` over batches of the rows of a chunk's spectra.

    ``corr`` (r1 - r0, ny, Px) holds the correlation sums of rows ``r0 .. r1-1``
    of ``C`` flattened to (rows, F) (valid in the first nx columns); ``Cb`` is
    the batch's slice of C (Py, Px // 2 + 1 per row), overwritten by the
    inverse transform and free for the forward transform of the gradient
    weights. Batching keeps every intermediate of the transforms in cache.
    """
    Py, Px = shape
    R = C.size // (Py * (Px // 2 + 1))
    rows = C.reshape(R, Py, Px // 2 + 1)
    nb = batch_rows(rows[0].nbytes)
    out = np.empty((min(nb, R), ny, Px), dtype=np.empty(0, C.dtype).real.dtype)
    for r0 in range(0, R, nb):
        r1 = min(R, r0 + nb)
        yield r0, r1, irfft_rows(rows[r0:r1], Px, ny, workers, out), rows[r0:r1]


def coverage(
    phi_k: np.ndarray,
    model: TargetModel,
    grid: Grid,
    workers: int | None = None,
    precision: str = "double",
    spectra_bytes: int | None = None,
) -> np.ndarray:
    """Coverage factors by FFT for every window, heading, speed and start cell.

    Parameters
    ----------
    phi_k : ndarray, shape (K, ny, nx) or (ny, nx)
        Density on each control interval (or a static density).
    model : TargetModel
    grid : Grid
    workers : int, optional
        See :func:`probability`.
    precision : {"double", "single"}
        Arithmetic of the transforms and frequency loops, see :func:`probability`.
    spectra_bytes : int, optional
        See :func:`probability`.

    Returns
    -------
    ndarray, shape (n_windows, n_headings, n_speeds, ny, nx)
        ``c(s, x0, theta_j, V_v)`` with x0 at each cell centre.

    Notes
    -----
    ``c = dA sum_m IFFT( FFT(phi_{s+m}) conj(FFT(K_m)) )`` on a zero-padded
    periodic domain of size ``P >= n + max|offset|``, which makes the circular
    correlation equal the linear one for every start cell.
    """
    workers = _sweep_workers(workers)
    series, kernels, starts, shape, static = _series(phi_k, model, grid, precision,
                                                     spectra_bytes)
    nh2 = model.heading.size // 2
    W = starts.size
    out = np.empty((W, 2 * nh2, model.speed.size, *grid.shape))
    with _threads(workers) as (correlate, _):
        for j0, j1, C, _, _ in _coverage_chunks(series, kernels, starts, shape, workers,
                                                correlate):
            corr = np.empty((C.size // C.shape[-1], *grid.shape))
            for r0, r1, cb, _ in _row_batches(C, shape, grid.ny, workers):
                corr[r0:r1] = cb[..., : grid.nx]
            corr = corr.reshape(j1 - j0, 2, model.speed.size, W, *grid.shape)
            for h in (0, 1):
                # (j, v, w, y, x) -> (w, j, v, y, x)
                out[:, j0 + h * nh2 : j1 + h * nh2] = corr[:, h].transpose(2, 0, 1, 3, 4)
    out *= grid.cell_area
    if static:  # the same coverage in every window
        out = np.repeat(out, model.n_windows, axis=0)
    return out


def direct_coverage(phi_k: np.ndarray, model: TargetModel, grid: Grid) -> np.ndarray:
    """Direct-summation twin of :func:`coverage` (loops; small grids only).

    Returns the same array, shape (n_windows, n_headings, n_speeds, ny, nx),
    computed as ``dA sum_m sum_{offsets d} phi_{s+m}(x0 + d) K_m(d)`` with the
    offsets falling outside the grid skipped.
    """
    phi, static = _density_series(phi_k, model, grid)
    if static:
        phi = np.broadcast_to(phi, (model.n_intervals, *grid.shape))
    ny, nx = grid.shape
    nh, nv = model.heading.size, model.speed.size
    out = np.zeros((model.n_windows, nh, nv, ny, nx))
    for jh in range(nh):
        for v in range(nv):
            K, (oy, ox) = model.kernels(grid, jh, v)
            by, bx = K.shape[1:]
            for w, s0 in enumerate(model.window_index):
                for y0 in range(ny):
                    for x0 in range(nx):
                        total = 0.0
                        for m in range(K.shape[0]):
                            for a in range(by):
                                yy = y0 + oy + a
                                if yy < 0 or yy >= ny:
                                    continue
                                for b in range(bx):
                                    xx = x0 + ox + b
                                    if 0 <= xx < nx and K[m, a, b] != 0.0:
                                        total += phi[s0 + m, yy, xx] * K[m, a, b]
                        out[w, jh, v, y0, x0] = total * grid.cell_area
    return out


# ======================================================= probability
def _quadrature_weights(model: TargetModel, grid: Grid) -> np.ndarray:
    """w[s, j, v] / n_cells, shape (n_windows, n_headings, n_speeds)."""
    return (
        model.window_weights[:, None, None]
        * model.heading_weights[:, :, None]
        * model.speed_weight[None, None, :]
        / (grid.nx * grid.ny)
    )


def _static_weights(model: TargetModel, grid: Grid) -> np.ndarray:
    """Weights of the static path, shape (1, n_headings, n_speeds).

    A static density has the same coverage in every window, so the window sum
    folds into the heading weights averaged over the windows,
    ``sum_s w_s w_sj``.
    """
    return _quadrature_weights(model, grid).sum(axis=0, keepdims=True)


def probability(
    phi_k: np.ndarray,
    model: TargetModel,
    grid: Grid,
    form: str | None = None,
    workers: int | None = None,
    precision: str = "double",
    spectra_bytes: int | None = None,
) -> float:
    """Track-detection probability P_t of a density series.

    Parameters
    ----------
    phi_k : ndarray, shape (K, ny, nx) or (ny, nx)
        Density on each control interval (``phi[:K]`` in the objective
        convention) or a static density.
    model : TargetModel
    grid : Grid
    form : {"poisson", "binomial"}, optional
        Defaults to ``model.detection_form``.
    workers : int, optional
        Threads of the transforms and of the compiled frequency loops; default (None)
        as many as Numba runs (``numba.get_num_threads()``: the machine's cores, 1 in
        a study's worker processes). Any count gives the same numbers to round-off.
    precision : {"double", "single"}
        ``"double"`` is exact to round-off. ``"single"`` runs the transforms
        and frequency loops in float32 (the sums over cells and the final
        gradient transform stay float64): faster, with a relative error of
        P_t and of its derivative below 1e-6.
    spectra_bytes : int, optional
        Memory for the kernel spectra kept between calls (default
        :data:`~adjointdoc.detection.kernels.SPECTRA_BYTES`, 256 MiB). Spectra
        that need more are transformed again in every call, one chunk of
        heading pairs at a time: the same numbers, bit for bit, with less
        memory (at 256 cells a side in double precision, 62 MB at a time
        instead of 500 MB) and about 0.3 s more per call there.

    Returns
    -------
    float

    Notes
    -----
    ``P_t = sum_{s,j,v} w_s w_sj w_v mean_{x0} F(c(s, x0, theta_j, V_v))``, see
    :class:`TargetModel` and :func:`detection_function`. A 2-D (static) density
    has the same coverage in every window, so it is evaluated on one window with
    the whole-stadium kernels and the heading weights summed over the windows.
    """
    form = form or model.detection_form
    return _evaluate(phi_k, model, grid, form, workers, False, precision, spectra_bytes)[0]


def probability_and_derivative(
    phi_k: np.ndarray,
    model: TargetModel,
    grid: Grid,
    form: str | None = None,
    workers: int | None = None,
    precision: str = "double",
    spectra_bytes: int | None = None,
) -> tuple[float, np.ndarray]:
    """P_t and its exact derivative with respect to every density entry.

    Parameters
    ----------
    phi_k : ndarray, shape (K, ny, nx) or (ny, nx)
    model : TargetModel
    grid : Grid
    form : {"poisson", "binomial"}, optional
    workers : int, optional
    precision : {"double", "single"}
        See :func:`probability`.
    spectra_bytes : int, optional
        See :func:`probability`.

    Returns
    -------
    P : float
    dP_dphi : ndarray, shape of ``phi_k``
        Euclidean derivative ``dP/dphi_k(x)`` (no division by cell area); for a
        static density, the sum over k.

    Notes
    -----
    With ``g(s,j,v,x0) = w_sjv F'(c) dA`` the derivative is the transposed sum

        dP/dphi_k(x) = sum_{(s,m): s+m=k} sum_{j,v} sum_{x0} g(s,j,v,x0) K_{j,v,m}(x - x0),

    evaluated as ``IFFT( sum FFT(g) FFT(K_m) )``: one forward FFT per
    (s, j, v), one inverse FFT per interval k. For a static density the same
    holds with one window and the whole-stadium kernels, which gives the sum
    over k directly.
    """
    form = form or model.detection_form
    return _evaluate(phi_k, model, grid, form, workers, True, precision, spectra_bytes)


def _evaluate(phi_k, model, grid, form, workers, want_grad, precision="double",
              spectra_bytes=None):
    """Forward sweep over chunks of heading pairs and, if ``want_grad``, the transposed sweep."""
    check_form(form)
    workers = _sweep_workers(workers)
    series, kernels, starts, shape, static = _series(phi_k, model, grid, precision,
                                                     spectra_bytes)
    w = _static_weights(model, grid) if static else _quadrature_weights(model, grid)
    Kt, F = series.shape[0], kernels.shape[-1]
    Py, Px = shape
    ny, nx = grid.shape
    nh2 = model.heading.size // 2
    coef, dA = model.n_agents * grid.cell_area, grid.cell_area
    if want_grad:
        grad_hat = np.zeros((Kt, F), dtype=np.complex128)
    P = 0.0
    with _threads(workers) as (correlate, convolve):
        for j0, j1, C, kr, ki in _coverage_chunks(series, kernels, starts, shape, workers,
                                                  correlate):
            # weight of row (j, h, v, w): w[w, j0 + j + h n/2, v]
            wc = np.stack([w[:, j0:j1], w[:, j0 + nh2 : j1 + nh2]], axis=1)  # (W, 2, nj, V)
            wc = np.ascontiguousarray(wc.transpose(2, 1, 3, 0)).reshape(-1)
            for r0, r1, rows, Cb in _row_batches(C, shape, ny, workers):
                wr = wc[r0:r1]
                if form == "poisson":
                    # exp(-lambda) in the kernel: a correlation sum below zero by
                    # round-off is clipped at lambda = 0 before it, so nothing overflows
                    P += kd.poisson_terms(rows, nx, coef, model.gamma, wr)
                else:
                    F_, dFc = detection_function(rows[..., :nx] * dA, model.n_agents,
                                                 model.gamma, form)
                    P += float(np.einsum("r,ryx->", wr, F_))
                    rows[..., :nx] = (wr * dA)[:, None, None] * dFc
                    rows[..., nx:] = 0.0
                if want_grad:
                    rfft_rows_into(rows, Cb, Px, workers)
            if want_grad:
                convolve(C, kr, ki, starts, grad_hat)
    if not want_grad:
        return P, None
    dP = np.empty((Kt, ny, nx))
    for r0, r1, rows, _ in _row_batches(grad_hat, shape, ny, workers):
        dP[r0:r1] = rows[..., :nx]
    return P, (dP[0] if static else dP)
