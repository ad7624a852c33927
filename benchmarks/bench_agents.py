"""Benchmark of the agent simulation: ns per agent-step at N = 10^3, 10^4, 10^5.

Run ``python benchmarks/bench_agents.py [--quick] [--full-run]``. The region and
grid are the paper's (90 km x 82.51 km, ~1 km cells, 10 s sensor step); the
target is a static 20-component Gaussian mixture with random means, like the
paper's random baseline. The repulsion length is 0.3 x the mean spacing
``sqrt(area / N)`` with a cutoff of 3 lengths, so the neighbour count per agent
is the same at every N (collision avoidance acts at the spacing scale), which is
the regime in which a flat cost per agent-step is the claim to test.

``run`` returns a dict with the per-N timings (serial and with ``prange`` on all
threads), the flatness ratio max/min over N of the best time, and the projected
wall time of 10^5 agents x 4320 steps (12 h at 10 s).
"""

from __future__ import annotations

import os

# The OpenMP layer busy-waits by default; on a shared 2-core machine that turned
# a 10^3-agent parallel step into ~15 ms. Passive waiting must be set before numba loads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

import numba  # noqa: E402
import numpy as np  # noqa: E402

from adjointdoc.agents import SENSOR_STEP_HOURS, ControllerParams, simulate_agents  # noqa: E402
from adjointdoc.grid import Grid  # noqa: E402

GRID = Grid(90, 82, 90.0, 82.51)
FULL_STEPS = 4320


def target_mixture(grid: Grid = GRID, seed: int = 0) -> np.ndarray:
    """Static 20-component Gaussian mixture with random means and weights, sigma 8 km."""
    rng = np.random.default_rng(seed)
    w = rng.random(20)
    mu = rng.uniform(0.1, 0.9, (20, 2)) * (grid.Lx, grid.Ly)
    phi = sum(wi * grid.gaussian(tuple(m), 64.0) for wi, m in zip(w, mu, strict=True))
    return grid.normalize(phi)


def controller_for(n: int, parallel: bool) -> ControllerParams:
    spacing = math.sqrt(GRID.area / n)
    return ControllerParams(
        repulsion_length_km=0.3 * spacing, repulsion_cutoff=3.0, parallel=parallel
    )


def _wall(n: int, steps: int, parallel: bool, phi: np.ndarray, seed: int) -> float:
    t = time.perf_counter()
    simulate_agents(
        phi, np.array([0.0, steps * SENSOR_STEP_HOURS]), GRID, n, controller_for(n, parallel),
        initial="sample", seed=seed, record_every=steps,
    )  # fmt: skip
    return time.perf_counter() - t


def time_run(n: int, steps: int, parallel: bool, phi: np.ndarray, repeats: int = 1):
    """Marginal ns per agent-step and the fixed per-call overhead in seconds.

    Each call has a fixed cost (deployment sampling, blurring the target,
    building the Dataset). Runs of ``steps``, ``2 steps`` and ``3 steps`` (the
    best of ``repeats`` each, the machine is shared) are fitted by
    ``t = overhead + cost * steps`` with both terms >= 0 (non-negative least
    squares): neither figure can come out negative, and the cost rests on the
    whole span of run lengths instead of on one difference of two short runs.
    """
    from scipy.optimize import nnls

    lengths = np.array([steps, 2 * steps, 3 * steps], dtype=float)
    t = np.array([min(_wall(n, int(m), parallel, phi, r) for r in range(repeats))
                  for m in lengths])
    (overhead, cost), _ = nnls(np.column_stack([np.ones(3), lengths]), t)
    return cost / n * 1e9, overhead


def steps_for(n: int, work: float) -> int:
    """Steps per timing so that one run does about ``work`` agent-steps (at least 20).

    At 10^3 agents a fixed step count would time mostly the per-call overhead;
    the same work at every N keeps the loop well above it.
    """
    return max(20, int(math.ceil(work / n)))


def run(quick: bool = False, full_run: bool = False) -> dict:
    """Measure ns per agent-step and project the 10^5 x 4320 run.

    Parameters
    ----------
    quick : bool
        Shorter runs (1.5e6 instead of 1e7 agent-steps per timing) and one repeat.
    full_run : bool
        Also run 10^5 agents x 4320 steps for real (about a minute or two).

    Returns
    -------
    dict
        ``ns_per_agent_step`` {mode: {N: ns}} (marginal cost of the time loop),
        ``overhead_s`` {mode: {N: s}} (fixed cost per call), ``best`` {N: ns}, ``flatness_ratio``,
        ``projected_1e5_x_4320_s`` and, with ``full_run``, ``measured_1e5_x_4320_s``.
    """
    phi = target_mixture()
    work = 1.5e6 if quick else 1e7  # agent-steps per timed run
    repeats = 1 if quick else 2
    # compile (or load from cache) both modes outside the timings
    for par in (False, True):
        _wall(200, 6, par, phi, 0)
    ns = [10**3, 10**4, 10**5]
    out: dict = {
        "threads": numba.get_num_threads(),
        "steps": {n: steps_for(n, work) for n in ns},
        "ns_per_agent_step": {},
        "overhead_s": {},
    }
    for mode, par in (("serial", False), ("parallel", True)):
        res = {n: time_run(n, out["steps"][n], par, phi, repeats) for n in ns}
        out["ns_per_agent_step"][mode] = {n: v[0] for n, v in res.items()}
        out["overhead_s"][mode] = {n: v[1] for n, v in res.items()}
    best = {n: min(out["ns_per_agent_step"][m][n] for m in ("serial", "parallel")) for n in ns}
    out["best"] = best
    out["flatness_ratio"] = max(best.values()) / min(best.values())
    over = min(out["overhead_s"]["serial"][10**5], out["overhead_s"]["parallel"][10**5])
    out["projected_1e5_x_4320_s"] = best[10**5] * 1e-9 * 10**5 * FULL_STEPS + over
    if full_run:
        per = out["ns_per_agent_step"]
        par = per["parallel"][10**5] < per["serial"][10**5]
        t = time.perf_counter()
        simulate_agents(
            phi, np.array([0.0, FULL_STEPS * SENSOR_STEP_HOURS]), GRID, 10**5,
            controller_for(10**5, par), initial="sample", seed=0, record_every=360,
        )  # fmt: skip
        out["measured_1e5_x_4320_s"] = time.perf_counter() - t
    return out


def _print(res: dict) -> None:
    print(f"threads={res['threads']}  steps per timing (x1, x2, x3)={res['steps']}")
    print(f"{'N':>8} {'serial ns':>10} {'parallel ns':>12} {'best ns':>9} {'setup s':>8}")
    for n, b in res["best"].items():
        s = res["ns_per_agent_step"]["serial"][n]
        p = res["ns_per_agent_step"]["parallel"][n]
        o = res["overhead_s"]["serial"][n]
        print(f"{n:>8} {s:>10.1f} {p:>12.1f} {b:>9.1f} {o:>8.3f}")
    print(f"flatness ratio (max/min best): {res['flatness_ratio']:.2f}")
    print(f"projected 1e5 agents x 4320 steps: {res['projected_1e5_x_4320_s']:.1f} s")
    if "measured_1e5_x_4320_s" in res:
        print(f"measured  1e5 agents x 4320 steps: {res['measured_1e5_x_4320_s']:.1f} s")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--full-run", action="store_true")
    a = ap.parse_args()
    _print(run(quick=a.quick, full_run=a.full_run))
