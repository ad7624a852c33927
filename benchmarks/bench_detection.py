"""Timing of P_t and its derivative on the scenario grid, single-threaded.

Run ``python benchmarks/bench_detection.py [--quick]``. ``run()`` returns the
timings (ms) so a driver can add the ratio against one forward transport solve.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

from adjointdoc.detection import TargetModel, probability, probability_and_derivative
from adjointdoc.scenario import Scenario, random_mixture_density, uniform_mixture_density


def _best(f, repeat: int) -> float:
    """Best wall time of ``repeat`` calls, ms (the minimum is the least noisy on a shared box)."""
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return 1e3 * best


def _reference_pass(phi: np.ndarray, u: np.ndarray, dt: float, dx: float, dy: float) -> None:
    """A NumPy donor-cell-like sweep over all intervals: a yardstick, not a solver."""
    q = phi[0].copy()
    for k in range(u.shape[0]):
        ux, uy = u[k, 0], u[k, 1]
        fx = (
            np.where(ux[:, 1:] + ux[:, :-1] > 0, q[:, :-1], q[:, 1:])
            * 0.5
            * (ux[:, 1:] + ux[:, :-1])
        )
        fy = np.where(uy[1:] + uy[:-1] > 0, q[:-1], q[1:]) * 0.5 * (uy[1:] + uy[:-1])
        q[:, :-1] -= dt / dx * fx
        q[:, 1:] += dt / dx * fx
        q[:-1] -= dt / dy * fy
        q[1:] += dt / dy * fy


def run(quick: bool = False, repeat: int = 3) -> dict:
    """Time P_t, P_t + derivative and the kernel set-up; return the timings.

    Returns
    -------
    dict
        ``nx``, ``ny``, ``n_intervals``, ``n_windows``, ``n_headings``,
        ``n_speeds``, ``fft_shape``, ``setup_ms`` (kernel rasterisation and
        spectra, once per model and grid), ``P_ms``, ``P_grad_ms``,
        ``reference_pass_ms`` and the baseline values ``P_uniform``, ``P_random``.
    """
    sc = Scenario.quick() if quick else Scenario()
    grid = sc.grid
    model = TargetModel.from_scenario(sc)
    K = sc.n_intervals
    phi0 = random_mixture_density(sc)
    phi = np.broadcast_to(phi0, (K, *grid.shape)).copy()

    t = time.perf_counter()
    spec = model._spectra(grid)
    setup_ms = 1e3 * (time.perf_counter() - t)
    probability_and_derivative(phi, model, grid, workers=1)  # JIT warm-up

    out = {
        "nx": grid.nx,
        "ny": grid.ny,
        "n_intervals": K,
        "n_windows": model.n_windows,
        "n_headings": model.heading.size,
        "n_speeds": model.speed.size,
        "fft_shape": spec.shape,
        "setup_ms": setup_ms,
        "P_ms": _best(lambda: probability(phi, model, grid, workers=1), repeat),
        "P_grad_ms": _best(lambda: probability_and_derivative(phi, model, grid, workers=1), repeat),
    }
    rng = np.random.default_rng(0)
    u = rng.uniform(-1, 1, (K, 2, *grid.shape)) * sc.u_max_kmh
    out["reference_pass_ms"] = _best(
        lambda: _reference_pass(phi, u, sc.interval_hours, grid.dx, grid.dy), repeat
    )
    out["P_uniform"] = probability(uniform_mixture_density(sc), model, grid)
    out["P_random"] = probability(phi0, model, grid)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    res = run(quick=args.quick)
    for k, v in res.items():
        print(f"{k:>18s} : {v:.4g}" if isinstance(v, float) else f"{k:>18s} : {v}")
