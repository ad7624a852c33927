"""Zero-padded 2-D real transforms of the detection sweep, on ducc0 or scipy.fft.

The densities and the gradient weights live on the first ny x nx cells of the
padded Py x Px domain, and only those cells of the correlations are used. A 2-D
transform is two passes of 1-D transforms; the x pass runs on the ny live rows
only (forward) or produces the ny wanted rows only (inverse), which skips about
half of that pass.

Two backends compute the same transforms (they agree to round-off):

``"ducc0"``
    The C++ successor of pocketfft by its author, from the optional extra
    ``adjointdoc[fast]``. On this sweep's shapes it is about 1.6x faster than
    scipy.fft per transform, and it writes into given arrays, so the sweep
    allocates nothing per call. The default when it is installed.
``"scipy"``
    scipy.fft (pocketfft) and NumPy's ``rfft`` (which can write into a view).
    Always available.

:func:`use_backend` switches between them (for tests and benchmarks).
"""

from __future__ import annotations

from contextlib import contextmanager
from contextvars import ContextVar

import numpy as np
import scipy.fft as sfft

from adjointdoc.errors import ConfigError

try:  # optional extra "fast"
    import ducc0
except ImportError:  # pragma: no cover - depends on the installation
    ducc0 = None

__all__ = ["BACKENDS", "available_backends", "backend", "use_backend",
           "rfft_rows_into", "irfft_rows", "batch_rows"]

BACKENDS = ("ducc0", "scipy")
#: spectra transformed together (bytes): one spectrum at 128^2, so that a transform's
#: passes stay in a core's 2 MiB L2 (nine spectra, 3.9 MB, went out to the L3)
BATCH_BYTES = 1 << 19


def batch_rows(row_bytes: int) -> int:
    """Spectra of ``row_bytes`` each per batch of the transforms (at least one)."""
    return max(1, BATCH_BYTES // row_bytes)


# a context variable, not a module global: a use_backend block in one thread (a
# Dask worker runs tasks in threads) leaves the sweeps of the others alone
_backend = ContextVar("adjointdoc_fft_backend", default="ducc0" if ducc0 is not None else "scipy")


def available_backends() -> tuple[str, ...]:
    """The backends this installation can run, fastest first."""
    return BACKENDS if ducc0 is not None else ("scipy",)


def backend() -> str:
    """Name of the backend in use (in this thread / context)."""
    return _backend.get()


@contextmanager
def use_backend(name: str):
    """Run the sweep's transforms on backend ``name`` inside the ``with`` block.

    The choice holds for the current thread (context) only.

    Raises
    ------
    ConfigError
        If ``name`` is not a backend, or is ``"ducc0"`` and ducc0 is not installed.
    """
    if name not in BACKENDS:
        raise ConfigError(f"FFT backend {name!r} is unknown; choose one of {BACKENDS}")
    if name not in available_backends():
        raise ConfigError("FFT backend 'ducc0' is not installed; install it with "
                          "pip install 'adjointdoc[fast]', or use 'scipy'")
    token = _backend.set(name)
    try:
        yield
    finally:
        _backend.reset(token)


def rfft_rows_into(x: np.ndarray, Y: np.ndarray, Px: int, workers: int,
                   pad: np.ndarray | None = None) -> np.ndarray:
    """Spectra of real rows, zero-padded to the padded domain, written into Y.

    Parameters
    ----------
    x : ndarray, shape (B, ny, nx) with nx <= Px
        Real fields (float32 or float64).
    Y : ndarray, shape (B, Py, Px // 2 + 1)
        Complex output of the matching precision; overwritten and returned.
    Px : int
        Padded length of the x axis.
    workers : int
        Threads of the transforms.
    pad : ndarray, shape (B' >= B, ny, Px), optional
        Scratch for the zero-padded rows when nx < Px on the ducc0 backend
        (which transforms only what it is given); its columns ``nx:`` must be
        zero. Allocated on each call if not given.

    Returns
    -------
    ndarray, shape (B, Py, Px // 2 + 1)
        ``rfft2`` of x zero-padded to (Py, Px): Y itself.
    """
    B, ny, nx = x.shape
    if _backend.get() == "scipy":
        # NumPy writes into a view of Y (scipy.fft returns a new array, whose copy
        # into Y cost a fifth of the transform); the y pass runs in place on Y
        np.fft.rfft(x, n=Px, axis=-1, out=Y[:, :ny, :])
        Y[:, ny:, :] = 0.0
        r = sfft.fft(Y, axis=-2, overwrite_x=True, workers=workers)
        if r.ctypes.data != Y.ctypes.data:  # overwrite_x allows, does not promise, in place
            Y[...] = r
        return Y
    if nx != Px:
        pad = np.zeros((B, ny, Px), dtype=x.dtype) if pad is None else pad[:B]
        pad[..., :nx] = x
        x = pad
    ducc0.fft.r2c(x, axes=(2,), out=Y[:, :ny, :], nthreads=workers)
    # in place, on rows the inverse transform has just brought into cache (a
    # scratch with fixed zero rows and an out-of-place y pass was slower: 302
    # against 290 ms for the sweep)
    Y[:, ny:, :] = 0.0
    return ducc0.fft.c2c(Y, axes=(1,), forward=True, out=Y, nthreads=workers)


def irfft_rows(Y: np.ndarray, Px: int, ny: int, workers: int,
               out: np.ndarray | None = None) -> np.ndarray:
    """The first ny rows of ``irfft2`` of spectra Y; overwrites Y.

    Parameters
    ----------
    Y : ndarray, shape (B, Py, Px // 2 + 1)
        Half spectra on the padded domain (complex64 or complex128).
    Px, ny : int
        Padded length of the x axis; number of rows wanted.
    workers : int
        Threads of the transforms.
    out : ndarray, shape (B', ny, Px) with B' >= B, optional
        Real output of the matching precision (ducc0 only; scipy allocates).

    Returns
    -------
    ndarray, shape (B, ny, Px)
        Rows ``0 .. ny-1`` of the inverse transform, normalised by 1 / (Py Px).
    """
    if _backend.get() == "scipy":
        Y = sfft.ifft(Y, axis=-2, overwrite_x=True, workers=workers)
        return sfft.irfft(Y[:, :ny, :], n=Px, axis=-1, workers=workers)
    B = Y.shape[0]
    # inorm=2 divides by the length of each transformed axis: 1/Py, then 1/Px
    ducc0.fft.c2c(Y, axes=(1,), forward=False, inorm=2, out=Y, nthreads=workers)
    return ducc0.fft.c2r(Y[:, :ny, :], axes=(2,), lastsize=Px, forward=False, inorm=2,
                         out=None if out is None else out[:B], nthreads=workers,
                         allow_overwriting_input=True)
