"""Cost of P_t and its derivative, as ratios against one forward transport solve.

Run ``python benchmarks/bench_detection.py [--quick]``; ``benchmarks/run.py``
prints the same figures under ``detection``. ``measure`` times, side by side in
one process and interleaved, the forward solve of the scenario (the default
``Scenario()``: 128^2, 72 intervals, MUSCL van Leer + SSP-RK2) and

* P_t + derivative of its density path, double precision, ``workers=1`` and 2,
  under the paper's piece sum and under the distinct-sensor coverage (which
  also needs the path's velocity);
* the same in single precision (``precision="single"``);
* the same with the kernel spectra transformed in every call, chunk by chunk
  (``spectra_bytes=0``, on a model of its own, whose spectra are never kept):
  what a grid whose spectra exceed the memory budget pays, here at 128^2;
* P_t alone;
* a static density by the one-window path and by the full path (the constant
  series), whose ratio is the static speed-up.

Every time is the minimum of the repeats (the least noisy figure on a shared
machine), so every ratio is positive. The float32 error is the relative error
against double precision of P_t and of the derivative (max norm).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from adjointdoc.detection import TargetModel, probability, probability_and_derivative
from adjointdoc.detection.kernels import spectra
from adjointdoc.doc import transport_problem
from adjointdoc.scenario import Scenario, random_mixture_density


def _interleaved_best(cases: dict, repeat: int) -> tuple[dict, dict]:
    """Minimum wall and CPU time (s) of each case, the cases run in turn ``repeat`` times."""
    wall = {k: np.inf for k in cases}
    cpu = {k: np.inf for k in cases}
    for _ in range(repeat):
        for k, f in cases.items():
            t, c = time.perf_counter(), time.process_time()
            f()
            wall[k] = min(wall[k], time.perf_counter() - t)
            cpu[k] = min(cpu[k], time.process_time() - c)
    return wall, cpu


def field_rows(model: TargetModel) -> int:
    """Fields one sweep transforms each way: K densities (the piece sum), or the distinct
    model's three fields per interval, three window means and two caps per window."""
    if model.coverage_model == "piece_sum":
        return model.n_intervals
    return 3 * model.n_intervals + 5 * model.n_windows


def transforms_only(model: TargetModel, grid, n_rows: int, workers: int = 1):
    """A callable that runs the real 2-D transforms of one P_t + derivative, and nothing else.

    The same transforms, shapes and batches as the sweep: the forward transform
    of each of the ``n_rows`` densities (zero-padded) and the inverse of each
    row of the gradient, and for every coverage row (window x heading x speed)
    its inverse and the forward transform of its gradient weights. The
    frequency loops, F and the sums are left out, so its time is a lower bound
    of the sweep's with these transforms.
    """
    from adjointdoc.detection.transforms import batch_rows, irfft_rows, rfft_rows_into

    Py, Px = spectra(model, grid).shape
    ny, nx = grid.shape
    R = model.heading.size * model.speed.size * model.n_windows
    nb = batch_rows(Py * (Px // 2 + 1) * 16)
    rng = np.random.default_rng(0)
    dens, rows = rng.random((nb, ny, nx)), rng.random((nb, ny, Px))
    Y = np.empty((nb, Py, Px // 2 + 1), dtype=complex)
    pad = np.zeros((nb, ny, Px))
    out = np.empty((nb, ny, Px))

    def run():
        for x, count in ((dens, n_rows), (rows, R)):  # one forward + one inverse per row
            for r0 in range(0, count, nb):
                b = min(nb, count - r0)
                rfft_rows_into(x[:b], Y[:b], Px, workers, pad)
                irfft_rows(Y[:b], Px, ny, workers, out)
    return run


def measure(quick: bool = False, repeat: int | None = None) -> dict:
    """Time P_t and its derivative against the forward solve; return the figures.

    Returns
    -------
    dict
        Stable keys: ``grid``, ``n_intervals``, ``substeps``, ``fft_shape``,
        ``setup_ms`` (kernel spectra, once per model and grid), ``forward_ms``,
        ``pt_derivative_ms``, ``pt_derivative_over_forward`` (the piece sum, double,
        ``workers=1``), ``pt_derivative_over_forward_workers2``,
        ``pt_distinct_derivative_over_forward`` (the distinct-sensor coverage) and
        ``..._workers2``, ``pt_distinct_over_piece_sum`` (the two sweeps' time ratio)
        and ``..._workers2``,
        ``pt_derivative_over_forward_single`` and ``..._single_workers2``,
        ``pt_derivative_over_forward_streamed`` (spectra not kept),
        ``pt_derivative_over_forward_cpu`` (the same ratio in process CPU time,
        which load on the other cores disturbs less), ``pt_over_forward``,
        ``pt_static_over_forward``, ``pt_static_speedup`` (full path / static
        path for the same static density), ``pt_float32_rel_error`` (the larger
        of ``pt_float32_P_rel_error`` and ``pt_float32_grad_rel_error``) and
        ``load_avg`` (1-minute load before and after).
    """
    repeat = repeat or (3 if quick else 5)
    load0 = os.getloadavg()[0]
    sc = Scenario.quick() if quick else Scenario()
    problem = transport_problem(sc)
    grid = problem.grid
    phi0 = random_mixture_density(sc, grid)
    u = np.full(problem.control_shape, 0.5 * sc.u_max_kmh)
    model = TargetModel.from_scenario(sc)
    path = np.ascontiguousarray(problem.forward(phi0, u))
    phi = np.ascontiguousarray(path[:-1])
    const = np.ascontiguousarray(np.broadcast_to(phi0, phi.shape))

    t = time.perf_counter()
    spec = spectra(model, grid)
    spec.planes(False, "double")
    setup_ms = 1e3 * (time.perf_counter() - t)

    def pd(x, workers=1, precision="double", on=model, spectra_bytes=None):
        return lambda: probability_and_derivative(x, on, grid, workers=workers,
                                                  precision=precision,
                                                  spectra_bytes=spectra_bytes,
                                                  coverage_model="piece_sum")

    def distinct(workers):
        return lambda: probability_and_derivative(path, model, grid, workers=workers,
                                                  velocity=u, coverage_model="distinct",
                                                  discretization=sc.discretization)

    # a model of its own: with no kept planes in its cache, budget 0 streams them
    streamed = TargetModel.from_scenario(sc)

    cases = {
        "forward": lambda: problem.forward(phi0, u, validate=False),
        "double": pd(phi),
        "double_w2": pd(phi, 2),
        "single": pd(phi, 1, "single"),
        "single_w2": pd(phi, 2, "single"),
        "streamed": pd(phi, on=streamed, spectra_bytes=0),
        "P": lambda: probability(phi, model, grid, coverage_model="piece_sum"),
        "distinct": distinct(1),
        "distinct_w2": distinct(2),
        "static": pd(phi0),
        "static_full": pd(const),
    }
    for f in cases.values():  # compile and warm every path
        f()
    wall, cpu = _interleaved_best(cases, repeat)

    P, d, _ = probability_and_derivative(phi, model, grid, coverage_model="piece_sum")
    Ps, ds, _ = probability_and_derivative(phi, model, grid, precision="single",
                                           coverage_model="piece_sum")
    eP = abs(Ps - P) / abs(P)
    eg = float(np.max(np.abs(ds - d)) / np.max(np.abs(d)))
    tf = wall["forward"]
    return {
        "grid": f"{grid.nx}x{grid.ny}",
        "n_intervals": problem.n_intervals,
        "substeps": problem.substeps,
        "fft_shape": list(spec.shape),
        "setup_ms": setup_ms,
        "forward_ms": 1e3 * tf,
        "pt_derivative_ms": 1e3 * wall["double"],
        "pt_derivative_over_forward": wall["double"] / tf,
        "pt_derivative_over_forward_workers2": wall["double_w2"] / tf,
        "pt_derivative_over_forward_single": wall["single"] / tf,
        "pt_derivative_over_forward_single_workers2": wall["single_w2"] / tf,
        "pt_derivative_over_forward_streamed": wall["streamed"] / tf,
        "pt_derivative_over_forward_cpu": cpu["double"] / cpu["forward"],
        "pt_distinct_derivative_over_forward": wall["distinct"] / tf,
        "pt_distinct_derivative_over_forward_workers2": wall["distinct_w2"] / tf,
        "pt_distinct_over_piece_sum": wall["distinct"] / wall["double"],
        "pt_distinct_over_piece_sum_workers2": wall["distinct_w2"] / wall["double_w2"],
        "pt_over_forward": wall["P"] / tf,
        "pt_static_over_forward": wall["static"] / tf,
        "pt_static_speedup": wall["static_full"] / wall["static"],
        "pt_float32_P_rel_error": eP,
        "pt_float32_grad_rel_error": eg,
        "pt_float32_rel_error": max(eP, eg),
        "load_avg": [load0, os.getloadavg()[0]],
    }


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="Scenario.quick(), fewer repeats")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    res = measure(quick=args.quick)
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        for k, v in res.items():
            print(f"{k:>44s} : {v:.4g}" if isinstance(v, float) else f"{k:>44s} : {v}")
