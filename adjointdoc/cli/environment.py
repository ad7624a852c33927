"""The environment variables the libraries below the command line read, checked first.

Numba reads ``NUMBA_*`` when it is imported (the argument parser already imports
it: the optimisers are its choices), the FFT library ``ducc0`` and the OpenMP,
MKL and OpenBLAS runtimes read their thread counts when they load, and
Matplotlib validates ``MPLBACKEND`` when it is imported. A bad value there ends
in a traceback of the library, an assertion of the FFT library, or a segfault
(a pool of 100000 threads). :func:`check_environment` runs before any of them
loads:

* a thread count (:data:`THREAD_VARIABLES`) must be a whole number from 1 to
  :func:`max_threads`, else one line naming the variable and exit 2;
* ``NUMBA_THREADING_LAYER`` must be one of Numba's layers (:data:`NUMBA_LAYERS`)
  and, for the commands that compute, one that Numba can load;
* any other ``NUMBA_*`` value Numba cannot parse, a ``TMPDIR`` that is not a
  writable folder and, for the commands that draw, an ``MPLBACKEND`` Matplotlib
  does not know and an ``MPLCONFIGDIR``, ``XDG_*`` or ``HOME`` in which
  Matplotlib cannot keep its cache are ignored (dropped from this process's
  environment, or replaced by a temporary folder) with one warning line each.

Standard library only: nothing heavy is imported until the checks have passed.
"""

from __future__ import annotations

import atexit
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Callable

from adjointdoc.errors import ValidationError

__all__ = ["THREAD_VARIABLES", "NUMBA_LAYERS", "MPL_BACKENDS", "max_threads",
           "check_environment", "check_drawing_environment", "check_numba_settings",
           "check_threading_layer"]

#: thread counts read by Numba, the FFT library, OpenMP, MKL, OpenBLAS, BLIS, Accelerate
THREAD_VARIABLES = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "DUCC0_NUM_THREADS",
                    "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "BLIS_NUM_THREADS",
                    "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
#: the values of NUMBA_THREADING_LAYER Numba knows
NUMBA_LAYERS = ("default", "safe", "forksafe", "threadsafe", "tbb", "omp", "workqueue")
#: Matplotlib's built-in backends (its names are case-insensitive; ``module://NAME`` too)
MPL_BACKENDS = ("gtk3agg", "gtk3cairo", "gtk4agg", "gtk4cairo", "macosx", "nbagg",
                "notebook", "qtagg", "qtcairo", "qt5agg", "qt5cairo", "tkagg", "tkcairo",
                "webagg", "wx", "wxagg", "wxcairo", "agg", "cairo", "pdf", "pgf", "ps", "svg",
                "template", "inline")
#: the most threads per core a count may ask for
THREADS_PER_CORE = 8
#: ... and never fewer than this many in all (a small machine may still oversubscribe)
MIN_THREAD_LIMIT = 256


def max_threads() -> int:
    """The largest thread count accepted: 8 per core ``os.cpu_count()`` reports, at least 256."""
    return max(MIN_THREAD_LIMIT, THREADS_PER_CORE * (os.cpu_count() or 1))


def _thread_count(name: str, value: str) -> None:
    top = max_threads()
    text = value.strip()
    if not text.isdigit() or not 1 <= int(text) <= top:
        raise ValidationError(
            f"environment variable {name}={value!r} must be a whole number of threads from 1 "
            f"to {top} ({os.cpu_count() or 1} cores here); set e.g. {name}=1, or "
            f"unset it"
        )


def _writable_folder(path: str) -> bool:
    return os.path.isdir(path) and os.access(path, os.W_OK | os.X_OK)


def _known_backend(value: str) -> bool:
    name = value.strip()
    if name.lower() in MPL_BACKENDS or (name.startswith("module://") and len(name) > 9):
        return True
    try:  # backends that packages register (ipympl, matplotlib-inline, ...)
        from importlib.metadata import entry_points

        return name.lower() in {e.name.lower()
                                for e in entry_points(group="matplotlib.backend")}
    except Exception:  # a broken package metadata must not stop the command
        return False


def check_environment(warn: Callable[[str], None], environ=None) -> None:
    """Check the thread counts, the threading layer and ``TMPDIR`` (before Numba loads).

    Parameters
    ----------
    warn : callable
        ``warn(message)`` for a variable that is ignored (one line each).
    environ : mapping, optional
        The environment to check and correct; default ``os.environ``.

    Raises
    ------
    ValidationError
        For a thread count or a threading layer that would stop a library: one
        line naming the variable, the allowed values and the fix.
    """
    env = os.environ if environ is None else environ
    for name in THREAD_VARIABLES:
        if name in env:
            _thread_count(name, env[name])
    layer = env.get("NUMBA_THREADING_LAYER")
    if layer is not None and layer.strip().lower() not in NUMBA_LAYERS:
        raise ValidationError(
            f"environment variable NUMBA_THREADING_LAYER={layer!r} is none of Numba's "
            f"threading layers {list(NUMBA_LAYERS)}; unset it (Numba picks one) or use e.g. "
            f"NUMBA_THREADING_LAYER=workqueue"
        )
    tmp = env.get("TMPDIR")
    if tmp and not _writable_folder(tmp):  # an empty TMPDIR is unset to tempfile
        del env["TMPDIR"]
        tempfile.tempdir = None  # found again without it
        warn(f"environment variable TMPDIR={tmp!r} is not a writable folder; ignored, "
             f"temporary files go to {tempfile.gettempdir()!r}")


def _can_create(folder: str) -> bool:
    """Whether ``mkdir -p folder`` gives a folder a file can be created in.

    Tried for real (Matplotlib would create the folder too): permission bits do
    not tell, e.g. for root in ``/proc``.
    """
    try:
        os.makedirs(folder, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".adjointdoc-probe-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except (OSError, ValueError):
        return False
    return True


def check_drawing_environment(warn: Callable[[str], None], environ=None) -> None:
    """Check what Matplotlib reads when it is imported (for the commands that draw).

    An ``MPLBACKEND`` Matplotlib does not know stops its import: it is dropped
    (adjointdoc draws into files with Agg whatever it says). Matplotlib keeps its
    font cache in ``MPLCONFIGDIR``, else in ``XDG_CONFIG_HOME`` and
    ``XDG_CACHE_HOME`` (default ``HOME/.config`` and ``HOME/.cache``); where it
    cannot create a writable folder, ``MPLCONFIGDIR`` is set to a temporary one
    (removed at exit). Each correction is one ``warn`` line.
    """
    env = os.environ if environ is None else environ
    backend = env.get("MPLBACKEND")
    if backend is not None and backend.strip() and not _known_backend(backend):
        del env["MPLBACKEND"]
        warn(f"environment variable MPLBACKEND={backend!r} is not a Matplotlib backend; "
             f"ignored (adjointdoc draws its figures into files with Agg)")
    home = env.get("HOME") or os.path.expanduser("~")
    if env.get("MPLCONFIGDIR"):
        folders = [("MPLCONFIGDIR", env["MPLCONFIGDIR"])]
    else:
        folders = [
            (var if env.get(var) else "HOME",
             os.path.join(env.get(var) or os.path.join(home, sub), "matplotlib"))
            for var, sub in (("XDG_CONFIG_HOME", ".config"), ("XDG_CACHE_HOME", ".cache"))
        ]
    bad = [(name, path) for name, path in folders if not _can_create(path)]
    if not bad:
        return
    name, path = bad[0]
    value = env.get(name, "")
    folder = tempfile.mkdtemp(prefix="adjointdoc-matplotlib-")
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    env["MPLCONFIGDIR"] = folder
    warn(f"environment variable {name}={value!r} gives Matplotlib no writable "
         f"folder for its cache ({path!r}); using {folder!r} for this run (set MPLCONFIGDIR "
         f"to a writable folder to keep the cache)")


_NUMBA_WARNING = re.compile(r"Environment variable '(NUMBA_\w+)' is defined but its "
                            r"associated value '(.*)' could not be parsed", re.S)


def check_numba_settings(warn: Callable[[str], None]) -> None:
    """Import Numba, turning its warnings about unparsable ``NUMBA_*`` values into one line each.

    Numba ignores such a value (it uses its default) and warns with the whole
    traceback of its parser; the line names the variable and the exception.
    Without any ``NUMBA_*`` variable there is nothing to warn about, and Numba
    is left for the command to load (``--help`` stays free of it).
    """
    if not any(k.startswith("NUMBA_") for k in os.environ):
        return
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        import numba  # noqa: F401
    for w in caught:
        m = _NUMBA_WARNING.search(str(w.message))
        if m is None:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
            continue
        last = [line for line in str(w.message).strip().splitlines() if line.strip()][-1]
        warn(f"environment variable {m.group(1)}={m.group(2)!r} cannot be read by Numba "
             f"({last.strip()}); ignored, Numba uses its default")


def check_threading_layer() -> None:
    """Load Numba's threading layer now, so that a layer not installed is one clear line.

    Raises
    ------
    ValidationError
        If ``NUMBA_THREADING_LAYER`` names a layer that cannot be loaded here.
    """
    layer = os.environ.get("NUMBA_THREADING_LAYER")
    if layer is None or layer.strip().lower() == "default":
        return
    import numba

    try:
        numba.get_num_threads()  # loads the threading layer and starts its threads
    except (ValueError, ImportError, OSError) as e:
        raise ValidationError(
            f"environment variable NUMBA_THREADING_LAYER={layer!r} names a threading layer "
            f"that cannot be loaded here ({' '.join(str(e).split())}); unset it, or use "
            f"NUMBA_THREADING_LAYER=workqueue"
        ) from None
