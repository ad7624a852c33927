"""The FFT sweep over the density series: coverage, P_t and its derivative.

One sweep serves :func:`coverage` and :func:`probability_and_derivative`: the
spectra of the density series are correlated with the kernel spectra of a chunk
of heading pairs, inverse-transformed in cache-sized batches
(:func:`_row_batches`), and then either stored (the coverage) or passed
through F, summed with the quadrature weights and, for the derivative,
transformed back and convolved with the same kernel spectra.

Two coverage models run on it (``coverage_model``):

``"distinct"`` (the default)
    The expected number of *distinct* sensors that come within r of the
    target: the sensor mass in the detection disk at the window's start, plus
    the inflow of sensors across the leading half of the disk's boundary,
    relative to the moving target. It needs the sensors' velocity and is
    exact both at rest and for sensors that travel with the target. Its
    series are the six fields of :func:`adjointdoc._kernels.detection.front_fields`
    and its kernels the front pieces (:func:`~adjointdoc.detection.kernels.front_kernels`).
``"piece_sum"``
    The paper's (28): the density of each interval summed over the piece of
    the stadium the target sweeps then. It counts a sensor once per piece it
    lies in, so a sensor that moves with a target is counted several times.

For a density at rest the two are the same number (to round-off).

A land mask (``land``, bool (ny, nx), True on land) conditions the target law
on tracks that stay at sea: each heading and speed node averages F over its
admissible start cells only (:class:`~adjointdoc.detection.land.SeaStarts`), and
the distinct model's sensor flux crosses no coast. Without one, every number is
the same as before, bit for bit.
"""

from __future__ import annotations

from contextlib import contextmanager

import numba
import numpy as np

from adjointdoc._kernels import detection as kd
from adjointdoc._kernels.faces import open_faces
from adjointdoc.choices import COVERAGE_MODELS, PRECISIONS, check_choice
from adjointdoc.detection.function import check_form, detection_function
from adjointdoc.detection.kernels import SweepPlanes, check_spectra_bytes, piece_kernels, spectra
from adjointdoc.detection.land import SeaStarts
from adjointdoc.detection.model import TargetModel
from adjointdoc.detection.transforms import batch_rows, irfft_rows, rfft_rows_into
from adjointdoc.discretization import Discretization
from adjointdoc.errors import ConfigError, ShapeError, ValidationError
from adjointdoc.grid import Grid

__all__ = ["coverage", "direct_coverage", "probability", "probability_and_derivative",
           "check_precision", "check_workers", "check_coverage_model", "pairs_per_chunk"]


def check_workers(workers) -> int:
    """Refuse a thread count that is not an integer >= 1, naming the allowed values."""
    if isinstance(workers, bool) or not isinstance(workers, int | np.integer) or workers < 1:
        raise ConfigError(f"workers={workers!r}: give the threads of the P_t sweep as an "
                          f"integer >= 1, or None for as many as Numba runs (here "
                          f"{numba.get_num_threads()})")
    return int(workers)


def _sweep_workers(workers) -> int:
    # None: the threads Numba runs now (numba.set_num_threads and NUMBA_NUM_THREADS
    # decide; a study's worker processes run one), since the threaded sweep gives
    # the same iterates faster.
    return numba.get_num_threads() if workers is None else check_workers(workers)


@contextmanager
def _threads(workers: int, front: bool = False):
    """Run the compiled loops on ``workers`` threads (the parallel twins), then restore.

    Yields the (correlate, convolve) pair of the piece sum, or of the distinct
    model with ``front``.
    """
    n = max(1, min(int(workers), numba.config.NUMBA_NUM_THREADS))
    if n == 1:
        yield (kd.correlate_front, kd.convolve_front) if front else (kd.correlate, kd.convolve)
        return
    before = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield ((kd.correlate_front_parallel, kd.convolve_front_parallel) if front
               else (kd.correlate_parallel, kd.convolve_parallel))
    finally:
        numba.set_num_threads(before)


# ========================================================== coverage
def _density_series(phi_k: np.ndarray, model: TargetModel, grid: Grid) -> tuple[np.ndarray, bool]:
    """The K interval densities the piece sum runs on (the first K of a path), or a static one."""
    arr = np.asarray(phi_k)
    if arr.ndim == 2:
        grid.check_field("phi_k", arr)
        return arr, True
    K = model.n_intervals
    if arr.ndim == 3 and arr.shape[0] == K + 1:
        return grid.check_field("phi_k", arr, lead=(K + 1,))[:K], False
    return grid.check_field("phi_k", arr, lead=(K,)), False


def check_coverage_model(name: str) -> str:
    """``name`` if it names a coverage model, else a :class:`ConfigError` naming the allowed."""
    return check_choice("coverage model", name, COVERAGE_MODELS, ConfigError)


def _front_inputs(phi, velocity, model: TargetModel, grid: Grid):
    """The density path (K + 1 levels) and the sensors' velocity of the distinct model."""
    K = model.n_intervals
    arr = np.asarray(phi)
    if arr.ndim == 2:  # a density at rest under a velocity field that keeps it so
        arr = np.broadcast_to(grid.check_field("phi", arr), (K + 1, *grid.shape))
    elif arr.ndim != 3 or arr.shape[0] != K + 1:
        raise ShapeError(
            f"phi has shape {arr.shape}; the distinct-sensor coverage needs the density at "
            f"all K + 1 = {K + 1} interval boundaries, shape {(K + 1, *grid.shape)} (the "
            f"whole path, phi[:K + 1]), or coverage_model='piece_sum' for the K interval "
            f"densities")
    arr = grid.check_field("phi", arr, lead=(K + 1,))
    vel = np.asarray(velocity)
    if vel.shape != (K, 2, *grid.shape) or vel.dtype.kind not in "fiu":
        raise ShapeError(
            f"velocity has shape {vel.shape} and dtype {vel.dtype}; it must be the sensors' "
            f"velocity u + w in km/h, a real array of shape (K, 2, ny, nx) = "
            f"{(K, 2, *grid.shape)}")
    if not np.all(np.isfinite(vel)):
        raise ValidationError("velocity has NaN or inf values; every value must be finite "
                              "(km/h)")
    return (np.ascontiguousarray(arr, dtype=np.float64),
            np.ascontiguousarray(vel, dtype=np.float64))


def _resolve(phi_k, velocity, model: TargetModel, coverage_model: str | None) -> str:
    """Which sweep runs: "front" (the distinct model on a moving path) or "pieces"."""
    name = check_coverage_model(coverage_model or model.coverage_model)
    if name == "piece_sum":
        return "pieces"
    if velocity is None:
        if np.ndim(phi_k) == 2:  # at rest: the same number as the piece sum
            return "pieces"
        raise ValidationError(
            "the distinct-sensor coverage of a moving density needs the sensors' velocity: "
            "pass velocity=u + w, shape (K, 2, ny, nx) in km/h (zeros for sensors at rest), "
            "or coverage_model='piece_sum' for the paper's piece sum")
    return "front"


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


def _spectra_planes(series, shape, real, workers):
    """Real and imaginary planes (B, F) of the padded spectra of real fields (B, ny, nx).

    In cache-sized batches through one small buffer: the complex spectra of the
    whole series are never formed.
    """
    B, ny, _ = series.shape
    Py, Px = shape
    cplx = np.result_type(real, 1j)
    F = Py * (Px // 2 + 1)
    pr, pi = np.empty((B, F), dtype=real), np.empty((B, F), dtype=real)
    nb = batch_rows(F * np.dtype(cplx).itemsize)
    Y = np.empty((min(nb, B), Py, Px // 2 + 1), dtype=cplx)
    pad = np.zeros((min(nb, B), ny, Px), dtype=real)
    for r0 in range(0, B, nb):
        r1 = min(B, r0 + nb)
        x = series[r0:r1].astype(real, copy=False)
        Phi = rfft_rows_into(x, Y[: r1 - r0], Px, workers, pad)
        kd.split(Phi, pr[r0:r1], pi[r0:r1])
    return pr, pi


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
    Kt = series.shape[0]
    J, V, _, F = kernels.shape
    W = starts.size
    cplx = np.result_type(kernels.dtype, 1j)
    pr, pi = _spectra_planes(series, shape, kernels.dtype, workers)
    nj = int(pairs_per_chunk(J, V, W, Kt, F, np.dtype(cplx).itemsize))
    buf = np.empty((nj, 2, V, W, F), dtype=cplx)
    for j0 in range(0, J, nj):
        j1 = min(J, j0 + nj)
        C = buf[: j1 - j0]
        kr, ki = kernels.chunk(j0, j1)
        correlate(pr, pi, kr, ki, starts, C)
        yield j0, j1, C, kr, ki


#: the face states that carry the distinct model's flux when no discretization is given: the
#: scenario's default transport
FLUX_DISCRETIZATION = Discretization("muscl", "vanleer", "ssprk2")
#: the face speed (km/h) below which the distinct model's upwind flux rounds its switch
#: between the two face states (:func:`adjointdoc._kernels.detection.front_fields`)
UPWIND_WIDTH = 2.0


class _FrontSweep:
    """The spectra of one distinct-model sweep: its fields, window means and window ends.

    ``chunks(correlate)`` yields ``(j0, j1, C, planes)`` like
    :func:`_coverage_chunks`; ``pullback(convolve, C, planes, j0, j1)`` adds the
    chunk's transposed sweep into ``gf`` (3, K, F), ``gq`` (3, W, F) and ``gc``
    (2, W, F), and :meth:`derivatives` maps them back to the density path and
    the velocity.

    Notes
    -----
    The density ``pb`` and flux ``pb v`` enter per interval; the quadratic
    fields ``pb v v^T`` of the flank term enter as their mean over each window
    (:func:`_window_means`).
    """

    def __init__(self, phi, vel, model, grid, precision, spectra_bytes, workers, want_grad,
                 discretization, land=None):
        check_precision(precision)
        # the open-face factors of the coast, or None: without land the plain kernels run
        self.faces = None if land is None else open_faces(land)
        ks = spectra(model, grid)
        self.codes = (discretization or FLUX_DISCRETIZATION).codes()[:2]
        self.kernels = SweepPlanes(ks, False, precision, check_spectra_bytes(spectra_bytes),
                                   front=True)
        self.shape, self.workers = ks.shape, workers
        self.M = model.window_intervals
        self.starts = model.window_index
        self.ends = self.starts + self.M
        self.phi, self.vel, self.grid = phi, vel, grid
        real = self.kernels.dtype
        K, W = vel.shape[0], self.starts.size
        fields = np.empty((6, K, *grid.shape))
        if self.faces is None:
            kd.front_fields(phi, vel, *self.codes, UPWIND_WIDTH, fields)
        else:
            kd.front_fields_open(phi, vel, *self.faces, *self.codes, UPWIND_WIDTH, fields)
        pr, pi = _spectra_planes(fields[:3].reshape(3 * K, *grid.shape), ks.shape, real,
                                 workers)
        F = pr.shape[1]
        self.fr, self.fi = pr.reshape(3, K, F), pi.reshape(3, K, F)
        means = _window_means(fields[3:], self.starts, self.M)
        del fields
        qr, qi = _spectra_planes(means.reshape(3 * W, *grid.shape), ks.shape, real, workers)
        self.qr, self.qi = qr.reshape(3, W, F), qi.reshape(3, W, F)
        cr, ci = _spectra_planes(phi[np.concatenate([self.starts, self.ends])], ks.shape,
                                 real, workers)
        self.cr, self.ci = cr.reshape(2, W, F), ci.reshape(2, W, F)
        nh2 = model.heading.size // 2
        self.cs = np.cos(model.heading[:nh2]).astype(real)
        self.sn = np.sin(model.heading[:nh2]).astype(real)
        self.iv = (1.0 / model.speed).astype(real)
        if want_grad:
            self.gf = np.zeros((3, K, F), dtype=np.complex128)
            self.gq = np.zeros((3, W, F), dtype=np.complex128)
            self.gc = np.zeros((2, W, F), dtype=np.complex128)

    def chunks(self, correlate):
        J, V, _, F = self.kernels.shape
        W = self.starts.size
        cplx = np.result_type(self.kernels.dtype, 1j)
        # every chunk reads all the field planes and adds into all their gradients, so
        # chunks as large as those planes: each is passed over once or twice per sweep;
        # streamed kernel planes keep the piece sum's smaller chunks, which bound the memory
        if self.kernels.streamed:
            nj = int(pairs_per_chunk(J, V, W, self.vel.shape[0], F, np.dtype(cplx).itemsize))
        else:
            nj = max(1, min(J, 3 * self.vel.shape[0] // (2 * V * W)))
        buf = np.empty((nj, 2, V, W, F), dtype=cplx)
        for j0 in range(0, J, nj):
            j1 = min(J, j0 + nj)
            C = buf[: j1 - j0]
            kr, ki = self.kernels.chunk(j0, j1)
            correlate(self.fr, self.fi, self.qr, self.qi, self.cr, self.ci, kr, ki,
                      self.cs[j0:j1], self.sn[j0:j1], self.iv, self.starts, C)
            yield j0, j1, C, (kr, ki)

    def pullback(self, convolve, C, planes, j0, j1):
        convolve(C, *planes, self.cs[j0:j1], self.sn[j0:j1], self.iv, self.starts, self.gf,
                 self.gq, self.gc)

    def _real(self, spectra_, rows: int) -> np.ndarray:
        """The real fields (rows, ny, nx) of gradient spectra (rows, F); overwrites them."""
        ny, nx = self.grid.shape
        out = np.empty((rows, ny, nx))
        for r0, r1, batch, _ in _row_batches(spectra_.reshape(rows, -1), self.shape, ny,
                                             self.workers):
            out[r0:r1] = batch[..., :nx]
        return out

    def derivatives(self) -> tuple[np.ndarray, np.ndarray]:
        """``(dP/dphi, dP/dvel)`` of shapes (K + 1, ny, nx) and (K, 2, ny, nx)."""
        K, W = self.vel.shape[0], self.starts.size
        ny, nx = self.grid.shape
        g = np.empty((6, K, ny, nx))
        g[:3] = self._real(self.gf, 3 * K).reshape(3, K, ny, nx)
        # the transpose of the window means: each interval gets 1/M of its windows' share
        gq = self._real(self.gq, 3 * W).reshape(3, W, ny, nx) / self.M
        g[3:] = 0.0
        for w, s0 in enumerate(self.starts):
            g[3:, s0:s0 + self.M] += gq[:, w, None]
        dphi = np.empty((K + 1, ny, nx))
        dvel = np.empty((K, 2, ny, nx))
        if self.faces is None:
            kd.front_fields_adjoint(self.phi, self.vel, g, *self.codes, UPWIND_WIDTH, dphi, dvel)
        else:
            kd.front_fields_open_adjoint(self.phi, self.vel, *self.faces, g, *self.codes,
                                         UPWIND_WIDTH, dphi, dvel)
        levels = np.concatenate([self.starts, self.ends])
        for r, gl in enumerate(self._real(self.gc, 2 * W)):
            dphi[levels[r]] += gl
        return dphi, dvel


def _window_means(fields: np.ndarray, starts: np.ndarray, M: int) -> np.ndarray:
    """Mean of ``fields`` (n, K, ny, nx) over the M intervals of each window: (n, W, ny, nx)."""
    out = np.empty((fields.shape[0], starts.size, *fields.shape[2:]))
    for w, s0 in enumerate(starts):
        np.mean(fields[:, s0:s0 + M], axis=1, out=out[:, w])
    return out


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
    *,
    velocity: np.ndarray | None = None,
    coverage_model: str | None = None,
    discretization: Discretization | None = None,
    land: np.ndarray | SeaStarts | None = None,
) -> np.ndarray:
    """Coverage factors by FFT for every window, heading, speed and start cell.

    Parameters
    ----------
    phi_k : ndarray, shape (K + 1, ny, nx), (K, ny, nx) or (ny, nx)
        The density path at the interval boundaries, its K interval values
        (piece sum only) or a static density.
    model : TargetModel
    grid : Grid
    workers : int, optional
        See :func:`probability`.
    precision : {"double", "single"}
        Arithmetic of the transforms and frequency loops, see :func:`probability`.
    spectra_bytes : int, optional
        See :func:`probability`.
    velocity : ndarray, shape (K, 2, ny, nx), optional
        The sensors' velocity ``u + w``, km/h; see :func:`probability`.
    coverage_model : {"distinct", "piece_sum"}, optional
        Defaults to ``model.coverage_model``.
    discretization : Discretization, optional
        See :func:`probability`.
    land : ndarray of bool, shape (ny, nx), or SeaStarts, optional
        True on land. The distinct model's flux then crosses no coast; the piece
        sum does not depend on it. The coverage is given for every start cell:
        the land's start weights enter P_t only (see :func:`probability`).

    Returns
    -------
    ndarray, shape (n_windows, n_headings, n_speeds, ny, nx)
        ``c(s, x0, theta_j, V_v)`` with x0 at each cell centre.

    Notes
    -----
    ``c = dA sum_m IFFT( FFT(phi_{s+m}) conj(FFT(K_m)) )`` on a zero-padded
    periodic domain of size ``P >= n + max|offset|``, which makes the circular
    correlation equal the linear one for every start cell; the distinct model
    sums the correlations of its fields with its kernels in the same way
    (:func:`adjointdoc._kernels.detection.correlate_front`).
    """
    workers = _sweep_workers(workers)
    nh2 = model.heading.size // 2
    mask = _land_mask(land, grid)
    out = np.empty((model.n_windows, 2 * nh2, model.speed.size, *grid.shape))
    if _resolve(phi_k, velocity, model, coverage_model) == "front":
        phi, vel = _front_inputs(phi_k, velocity, model, grid)
        sweep = _FrontSweep(phi, vel, model, grid, precision, spectra_bytes, workers, False,
                            discretization, mask)
        shape, static, W = sweep.shape, False, sweep.starts.size
        with _threads(workers, front=True) as (correlate, _):
            for j0, j1, C, _ in sweep.chunks(correlate):
                _store_chunk(out, j0, j1, C, shape, grid, workers, nh2, W)
    else:
        series, kernels, starts, shape, static = _series(phi_k, model, grid, precision,
                                                         spectra_bytes)
        W = starts.size
        with _threads(workers) as (correlate, _):
            for j0, j1, C, _, _ in _coverage_chunks(series, kernels, starts, shape, workers,
                                                    correlate):
                _store_chunk(out, j0, j1, C, shape, grid, workers, nh2, W)
    out *= grid.cell_area
    if static:  # the same coverage in every window
        out = np.repeat(out[:1], model.n_windows, axis=0)
    return out


def _store_chunk(out, j0, j1, C, shape, grid, workers, nh2, W) -> None:
    """Write the correlation sums of a chunk's spectra into ``out[:W]`` (window, heading, ...)."""
    V = C.shape[2]
    corr = np.empty((C.size // C.shape[-1], *grid.shape))
    for r0, r1, cb, _ in _row_batches(C, shape, grid.ny, workers):
        corr[r0:r1] = cb[..., : grid.nx]
    corr = corr.reshape(j1 - j0, 2, V, W, *grid.shape)
    for h in (0, 1):
        # (j, v, w, y, x) -> (w, j, v, y, x)
        out[:W, j0 + h * nh2 : j1 + h * nh2] = corr[:, h].transpose(2, 0, 1, 3, 4)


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
            K, (oy, ox) = piece_kernels(model, grid, jh, v)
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


def _law_weights(model: TargetModel, static: bool) -> np.ndarray:
    """The law's weights w_s w_sj w_v, shape (n_windows, n_headings, n_speeds), or (1, ...).

    The weights of the land sweep: there the cells enter through the start law of
    each node (:attr:`SeaStarts.cells`) instead of ``1 / n_cells``. The static
    path folds the windows into one, as :func:`_static_weights` does.
    """
    w = (model.window_weights[:, None, None] * model.heading_weights[:, :, None]
         * model.speed_weight[None, None, :])
    return w.sum(axis=0, keepdims=True) if static else w


def _land_mask(land, grid: Grid) -> np.ndarray | None:
    """The checked mask of ``land`` (a mask or :class:`SeaStarts`), or None."""
    if land is None:
        return None
    return land.land if isinstance(land, SeaStarts) else grid.check_land(land)


def _sea_starts(land, model: TargetModel, grid: Grid) -> SeaStarts | None:
    """The start weights of ``land`` for ``model`` on ``grid`` (built from a mask), or None."""
    if land is None:
        return None
    if isinstance(land, SeaStarts):
        return land.check(model, grid)
    return SeaStarts(model, grid, land)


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
    *,
    velocity: np.ndarray | None = None,
    coverage_model: str | None = None,
    discretization: Discretization | None = None,
    land: np.ndarray | SeaStarts | None = None,
) -> float:
    """Track-detection probability P_t of a density series.

    Parameters
    ----------
    phi_k : ndarray, shape (K + 1, ny, nx), (K, ny, nx) or (ny, nx)
        The density path at the K + 1 interval boundaries, a static density,
        or (piece sum only) the K interval densities ``phi[:K]``.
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
    velocity : ndarray, shape (K, 2, ny, nx), optional
        The sensors' velocity ``u + w`` on each interval, km/h. The distinct
        model needs it for a density that moves; a static density without it
        is at rest.
    coverage_model : {"distinct", "piece_sum"}, optional
        Defaults to ``model.coverage_model``; see :mod:`adjointdoc.detection.sweep`.
    discretization : Discretization, optional
        The transport scheme whose upwind face states carry the distinct model's
        flux: that of the solve that made the path (default
        :data:`FLUX_DISCRETIZATION`, the scenario's default MUSCL).
    land : ndarray of bool, shape (ny, nx), or SeaStarts, optional
        True on land cells (checked by :meth:`Grid.check_land`). Targets start
        on water, and those whose straight track over the window would enter a
        land cell are not in the population: each heading and speed node averages
        F over its admissible start cells (:class:`SeaStarts`, which a caller
        evaluating many paths builds once and passes instead of the mask). The
        distinct model's flux crosses no coast.

    Returns
    -------
    float

    Notes
    -----
    ``P_t = sum_{s,j,v} w_s w_sj w_v mean_{x0} F(c(s, x0, theta_j, V_v))``, see
    :class:`TargetModel` and :func:`detection_function`. A 2-D (static) density
    has the same coverage in every window, so it is evaluated on one window with
    the whole-stadium kernels and the heading weights summed over the windows.

    With land the mean over the cells becomes the mean over the admissible starts,

        P_t = sum_{s,j,v} w_s w_sj w_v sum_{x0} m_{j,v}(x0) F(c) / sum_{x0} m_{j,v}(x0),

    with ``m_{j,v}(x0) = 1`` when the track of node (j, v) from the cell centre x0
    stays at sea (:func:`adjointdoc.detection.land.start_weights`), so the law of
    the heading and speed keeps its weights.
    """
    form = form or model.detection_form
    return _evaluate(phi_k, model, grid, form, workers, False, precision, spectra_bytes,
                     velocity, coverage_model, discretization, land)[0]


def probability_and_derivative(
    phi_k: np.ndarray,
    model: TargetModel,
    grid: Grid,
    form: str | None = None,
    workers: int | None = None,
    precision: str = "double",
    spectra_bytes: int | None = None,
    *,
    velocity: np.ndarray | None = None,
    coverage_model: str | None = None,
    discretization: Discretization | None = None,
    land: np.ndarray | SeaStarts | None = None,
) -> tuple[float, np.ndarray, np.ndarray | None]:
    """P_t and its exact derivatives with respect to every density and velocity entry.

    Parameters
    ----------
    phi_k : ndarray, shape (K + 1, ny, nx), (K, ny, nx) or (ny, nx)
    model : TargetModel
    grid : Grid
    form : {"poisson", "binomial"}, optional
    workers : int, optional
    precision : {"double", "single"}
    spectra_bytes : int, optional
    velocity : ndarray, shape (K, 2, ny, nx), optional
    coverage_model : {"distinct", "piece_sum"}, optional
    discretization : Discretization, optional
    land : ndarray of bool, shape (ny, nx), or SeaStarts, optional
        See :func:`probability`.

    Returns
    -------
    P : float
    dP_dphi : ndarray, shape of ``phi_k``
        Euclidean derivative ``dP/dphi_k(x)`` (no division by cell area); for a
        static density, the sum over k.
    dP_dvelocity : ndarray, shape (K, 2, ny, nx), or None
        ``dP/dv_k(x)``; None when P does not depend on the velocity (the piece
        sum, or a static density without one).

    Notes
    -----
    With ``g(s,j,v,x0) = w_sjv F'(c) dA`` the piece sum's derivative is the transposed sum

        dP/dphi_k(x) = sum_{(s,m): s+m=k} sum_{j,v} sum_{x0} g(s,j,v,x0) K_{j,v,m}(x - x0),

    evaluated as ``IFFT( sum FFT(g) FFT(K_m) )``: one forward FFT per
    (s, j, v), one inverse FFT per interval k. For a static density the same
    holds with one window and the whole-stadium kernels, which gives the sum
    over k directly. The distinct model transposes its correlations in the
    same way, into the derivatives of its six fields, and maps those back to
    the density and velocity pointwise
    (:func:`adjointdoc._kernels.detection.front_fields_adjoint`). With land,
    ``g`` takes the start weights ``w_sjv m_{j,v}(x0) / sum m_{j,v}`` instead
    of ``w_sjv / n_cells``; the transposed correlation is the same.
    """
    form = form or model.detection_form
    return _evaluate(phi_k, model, grid, form, workers, True, precision, spectra_bytes,
                     velocity, coverage_model, discretization, land)


def _score_chunk(C, j0, j1, w, shape, model, grid, form, workers, want_grad,
                 cells=None) -> float:
    """P of one chunk's coverage spectra; with ``want_grad`` C then holds the weights' spectra.

    ``cells`` (n_headings, n_speeds, ny, nx), the start law of each node on a map
    with land, makes each row's weight a map: ``w`` then holds the law's weights
    (:func:`_law_weights`).
    """
    if cells is not None:
        return _score_chunk_cells(C, j0, j1, w, shape, model, grid, form, workers, want_grad,
                                  cells)
    Px = shape[1]
    ny, nx = grid.shape
    nh2 = model.heading.size // 2
    coef, dA = model.n_agents * grid.cell_area, grid.cell_area
    # weight of row (j, h, v, w): w[w, j0 + j + h n/2, v]
    wc = np.stack([w[:, j0:j1], w[:, j0 + nh2 : j1 + nh2]], axis=1)  # (W, 2, nj, V)
    wc = np.ascontiguousarray(wc.transpose(2, 1, 3, 0)).reshape(-1)
    P = 0.0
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
    return P


def _score_chunk_cells(C, j0, j1, w, shape, model, grid, form, workers, want_grad,
                       cells) -> float:
    """:func:`_score_chunk` with a weight map per row: ``w[s, j, v] cells[j, v]``."""
    Px = shape[1]
    ny, nx = grid.shape
    nh2 = model.heading.size // 2
    coef, dA = model.n_agents * grid.cell_area, grid.cell_area
    W, _, V = w.shape
    # row r of the chunk is (j, h, v, s) in C order, heading j0 + j + h n/2
    jj, h, v, s = np.unravel_index(np.arange((j1 - j0) * 2 * V * W), (j1 - j0, 2, V, W))
    jh = j0 + jj + h * nh2
    scale = w[s, jh, v]
    P = 0.0
    for r0, r1, rows, Cb in _row_batches(C, shape, ny, workers):
        wr = scale[r0:r1, None, None] * cells[jh[r0:r1], v[r0:r1]]
        if form == "poisson":
            P += kd.poisson_terms_cells(rows, nx, coef, model.gamma, wr)
        else:
            F_, dFc = detection_function(rows[..., :nx] * dA, model.n_agents,
                                         model.gamma, form)
            P += float(np.einsum("ryx,ryx->", wr, F_))
            rows[..., :nx] = (wr * dA) * dFc
            rows[..., nx:] = 0.0
        if want_grad:
            rfft_rows_into(rows, Cb, Px, workers)
    return P


def _evaluate(phi_k, model, grid, form, workers, want_grad, precision="double",
              spectra_bytes=None, velocity=None, coverage_model=None, discretization=None,
              land=None):
    """Forward sweep over chunks of heading pairs and, if ``want_grad``, the transposed sweep."""
    check_form(form)
    workers = _sweep_workers(workers)
    sea = _sea_starts(land, model, grid)
    if _resolve(phi_k, velocity, model, coverage_model) == "front":
        return _evaluate_front(phi_k, velocity, model, grid, form, workers, want_grad,
                               precision, spectra_bytes, discretization, sea)
    series, kernels, starts, shape, static = _series(phi_k, model, grid, precision,
                                                     spectra_bytes)
    if sea is None:
        w = _static_weights(model, grid) if static else _quadrature_weights(model, grid)
        cells = None
    else:
        w, cells = _law_weights(model, static), sea.cells
    Kt, F = series.shape[0], kernels.shape[-1]
    ny, nx = grid.shape
    if want_grad:
        grad_hat = np.zeros((Kt, F), dtype=np.complex128)
    P = 0.0
    with _threads(workers) as (correlate, convolve):
        for j0, j1, C, kr, ki in _coverage_chunks(series, kernels, starts, shape, workers,
                                                  correlate):
            P += _score_chunk(C, j0, j1, w, shape, model, grid, form, workers, want_grad,
                              cells)
            if want_grad:
                convolve(C, kr, ki, starts, grad_hat)
    if not want_grad:
        return P, None, None
    dP = np.empty((Kt, ny, nx))
    for r0, r1, rows, _ in _row_batches(grad_hat, shape, ny, workers):
        dP[r0:r1] = rows[..., :nx]
    if static:
        return P, dP[0], None
    if np.shape(phi_k)[0] == Kt + 1:  # a whole path: the last level is not scored
        dP = np.concatenate([dP, np.zeros((1, ny, nx))])
    return P, dP, None


def _evaluate_front(phi_k, velocity, model, grid, form, workers, want_grad, precision,
                    spectra_bytes, discretization, sea=None):
    """The distinct-model sweep (see :class:`_FrontSweep`); ``sea`` the land's start weights."""
    phi, vel = _front_inputs(phi_k, velocity, model, grid)
    sweep = _FrontSweep(phi, vel, model, grid, precision, spectra_bytes, workers, want_grad,
                        discretization, None if sea is None else sea.land)
    if sea is None:
        w, cells = _quadrature_weights(model, grid), None
    else:
        w, cells = _law_weights(model, False), sea.cells
    P = 0.0
    with _threads(workers, front=True) as (correlate, convolve):
        for j0, j1, C, planes in sweep.chunks(correlate):
            P += _score_chunk(C, j0, j1, w, sweep.shape, model, grid, form, workers,
                              want_grad, cells)
            if want_grad:
                sweep.pullback(convolve, C, planes, j0, j1)
    if not want_grad:
        return P, None, None
    dphi, dvel = sweep.derivatives()
    if np.ndim(phi_k) == 2:  # a static density: its derivative is the sum over the path
        dphi = dphi.sum(axis=0)
    return P, dphi, dvel
