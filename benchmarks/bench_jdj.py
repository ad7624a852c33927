"""One J + dJ of the DOC functional: wall time, its parts and the peak memory.

Run ``python benchmarks/bench_jdj.py [--n 256] [--part full|transport]``; it
prints one JSON object. :func:`measure` runs it in a fresh interpreter, because
the peak resident set size (``VmHWM``) of a process only ever grows: a clean
process is the only way to see the peak of one evaluation.

* ``full``: ``doc_functional(Scenario(nx=n, ny=n))``, the paper's objective
  ``-P_t + eps * effort``;
* ``transport``: the same problem with the detection term replaced by a
  terminal potential, so what remains is the transport, the adjoint sweep and
  the control effort (the detection part is measured by ``bench_detection``).

``--precision single`` runs the detection sweep in float32 (relative error of
P_t and its derivative below 1e-6); its kernel spectra are then the only ones
held, half the size of the double-precision ones.

``--store-bytes B`` gives the memory for kept substeps (``ReducedFunctional``'s
``store_bytes``; 0 recomputes them in the backward sweep, the smallest memory).

``--serial`` runs the one-thread kernels (on a loaded 2-core machine the
threaded ones wait for the busy core at every step and lose).

The kernels are compiled (or loaded from the on-disk cache) on a small grid
first; ``baseline_gb`` is the resident size after that, before the evaluation.
``--warm`` does only that, for every kernel a measurement can run;
:func:`measure` runs it once in a process of its own before its first
measurement, so that no measured process compiles (compiling takes memory).
``seconds`` is the best of ``repeat`` evaluations; the first also computes the
kernel spectra of the grid (once per model and grid), so with the default 3 the
figure is the better of two steady-state evaluations.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _status_gb(field: str) -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024 / 1e9  # /proc's "kB" are KiB
    raise KeyError(field)


def _rss_gb() -> float:
    return _status_gb("VmRSS")


def _peak_gb() -> float:
    # VmHWM, the high-water mark of this process's own memory map. Not ru_maxrss:
    # Linux carries that over exec, so a child of a large parent reports the parent's
    return _status_gb("VmHWM")


def _functional(sc, part="full", precision="double", parallel=None, store_bytes=None):
    """The benchmark's reduced functional on scenario ``sc`` (see the module docstring).

    ``parallel`` forces the threaded (True) or one-thread (False) transport
    kernels; ``None`` leaves the choice to the grid size.
    """
    from dataclasses import replace

    from adjointdoc.adjoint import STORE_BYTES, ReducedFunctional
    from adjointdoc.doc import doc_functional
    from adjointdoc.objectives import ControlEffort, TerminalPotential
    from adjointdoc.transport import TransportProblem

    J = doc_functional(sc, precision=precision)
    obj, p = J.objective, J.problem
    if part == "transport":
        X, Y = p.grid.mesh()
        obj = TerminalPotential((X - 45.0) ** 2 / 1000) + ControlEffort(sc.control_effort)
    if parallel is not None:  # the threaded and serial kernels give the same numbers
        p = TransportProblem(p.grid, p.interval, p.n_intervals, p.speed_bound,
                             discretization=replace(p.discretization, parallel=parallel))
    return ReducedFunctional(p, J.phi0, obj,
                             store_bytes=STORE_BYTES if store_bytes is None else store_bytes)


def _control(J, sc):
    rng = np.random.default_rng(0)
    return rng.uniform(-0.5, 0.5, J.shape) * sc.u_max_kmh


def warm() -> dict:
    """Compile (or load from the on-disk cache) every kernel a measurement can run.

    One J + dJ on the small grid for each part, arithmetic and kind of transport
    kernels (one-thread and threaded, which the small grid alone would not pick).
    """
    from adjointdoc.scenario import Scenario

    small = Scenario.quick()
    t = time.perf_counter()
    # the transport part has no detection term, so its arithmetic changes nothing
    for part, precision in (("full", "double"), ("full", "single"), ("transport", "double")):
        for parallel in (False, True):
            J = _functional(small, part, precision, parallel)
            J.value_and_derivative(_control(J, small))
    return {"warm_s": time.perf_counter() - t}


def run(n: int = 256, part: str = "full", repeat: int = 3, serial: bool = False,
        precision: str = "double", store_bytes: int | None = None) -> dict:
    from adjointdoc.adjoint import backward_sweep
    from adjointdoc.scenario import Scenario

    sc = Scenario(nx=n, ny=n)
    J = _functional(sc, part, precision, False if serial else None, store_bytes)
    # the kernels this evaluation runs, compiled or loaded first (the threaded ones
    # too, which the small grid alone would not pick)
    small = Scenario.quick()
    Jw = _functional(small, part, precision, J.problem.parallel, store_bytes)
    Jw.value_and_derivative(_control(Jw, small))
    del Jw
    u = _control(J, sc)
    baseline = _rss_gb()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        J.value_and_derivative(u)
        times.append(time.perf_counter() - t)
    peak = _peak_gb()
    p = J.problem
    # the parts, each the best of two (one call each is seconds at this size)
    parts = {}
    t_fwd = []
    for _ in range(2):
        t = time.perf_counter()
        phi = J.state(u, cache=False)
        t_fwd.append(time.perf_counter() - t)
    parts["forward_s"] = min(t_fwd)
    for _, term in J.objective.terms:
        ts = []
        for _ in range(2):
            t = time.perf_counter()
            term.value_and_derivative(phi, u, p)
            ts.append(time.perf_counter() - t)
        parts[f"{term.name}_s"] = min(ts)
    _, dphi, _ = J.objective.value_and_derivative(phi, u, p)
    ts = []
    for _ in range(2):
        t = time.perf_counter()
        backward_sweep(p, phi, u, dphi, keep_costate=False)
        ts.append(time.perf_counter() - t)
    parts["backward_s"] = min(ts)
    return {"grid": f"{n}x{n}", "part": part, "serial": serial, "precision": precision,
            "store_bytes": J.store_bytes,
            "intervals": p.n_intervals,
            "substeps": p.substeps, "threaded": p.parallel, "seconds": min(times),
            "peak_gb": peak, "baseline_gb": baseline, "parts": parts}


#: whether this process has had the kernels compiled (or loaded) by :func:`warm`
_WARMED = False


def measure(n: int = 256, part: str = "full", serial: bool = False,
            precision: str = "double", store_bytes: int | None = None,
            timeout: float = 1800, omp_wait_policy: str | None = None) -> dict:
    """:func:`run` in a fresh interpreter (so that its peak memory is its own).

    The interpreter has the OpenMP layer's default wait policy, as a user has it
    (``omp_wait_policy=None``), or the one given (see ``benchmarks/fresh.py``):
    under ``benchmarks/run.py``'s passive waiting the threaded kernels pay a
    thread wake-up per parallel region (measured at 256^2: 3.07-3.29 s against
    2.51-2.53 s for one J + dJ).

    The first call runs :func:`warm` in a fresh interpreter of its own: on a new
    checkout the kernels are not yet in the on-disk cache, and a measurement that
    compiled them would count the compiler's memory in its peak (measured: 1.81
    GB at 256^2 against 0.945 GB with a warm cache).
    """
    from fresh import run_json

    global _WARMED
    if not _WARMED:
        w = run_json([__file__, "--warm"], omp_wait_policy, timeout)
        if "error" in w:
            return {"error": f"warming the kernels failed: {w['error']}"}
        _WARMED = True
    cmd = [__file__, "--n", str(n), "--part", part, "--precision", precision]
    cmd += ["--serial"] if serial else []
    cmd += [] if store_bytes is None else ["--store-bytes", str(store_bytes)]
    return run_json(cmd, omp_wait_policy, timeout)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--part", choices=("full", "transport"), default="full")
    ap.add_argument("--serial", action="store_true", help="one thread, whatever the grid")
    ap.add_argument("--precision", choices=("double", "single"), default="double",
                    help="arithmetic of the detection sweep")
    ap.add_argument("--store-bytes", type=int, default=None,
                    help="memory for kept substeps (default the ReducedFunctional's)")
    ap.add_argument("--warm", action="store_true",
                    help="only compile (or load) every kernel a measurement runs, then exit")
    a = ap.parse_args()
    from fresh import emit

    if a.warm:
        emit(warm())
        raise SystemExit(0)
    emit(run(a.n, a.part, serial=a.serial, precision=a.precision, store_bytes=a.store_bytes))
