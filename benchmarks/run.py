"""adjointdoc benchmarks: ratios measured side by side in one run.

Usage::

    python benchmarks/run.py            # full: grids 128^2, 512^2, 2048^2
    python benchmarks/run.py --quick    # under a minute
    python benchmarks/run.py --json     # one JSON object with every figure and ratio

The machines are shared and noisy, so every figure is the minimum of several
repeats and the targets are stated as ratios measured in the same run:

* kernel ns per cell update against the NumPy twin of the same step and against
  a streaming pass over the same arrays (3 in, 1 out: the bandwidth limit);
* one gradient (forward + adjoint sweep with the velocity derivative) against
  one forward solve, 512^2 over 100 steps;
* finite differences against the adjoint at 10, 100 and 1000 control parameters;
* P_t + its derivative against one forward solve on the scenario grid;
* agents: cost per agent-step from 10^3 to 10^5 (benchmarks/bench_agents.py);
* the import time of the package with a warm Numba cache.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def best_time(f, repeat: int = 5, min_time: float = 0.05) -> float:
    """Minimum wall time per call (s); each sample loops until ``min_time``."""
    f()  # warm (compile, caches)
    best = np.inf
    for _ in range(repeat):
        n, t0 = 0, time.perf_counter()
        while True:
            f()
            n += 1
            dt = time.perf_counter() - t0
            if dt >= min_time:
                break
        best = min(best, dt / n)
    return best


def kernel_table(sizes, repeat):
    """ns per cell update for each kernel at each size."""
    import numba

    from adjointdoc._kernels import reference as R
    from adjointdoc._kernels import transport as kt

    rows = {}
    threads = numba.get_num_threads()
    for n in sizes:
        rng = np.random.default_rng(0)
        phi = rng.random((n, n))
        ax = 0.3 * rng.standard_normal((n, n + 1))
        ay = 0.3 * rng.standard_normal((n + 1, n))
        lam = rng.standard_normal((n, n))
        out = np.empty_like(phi)
        pb = np.empty_like(phi)
        axb = np.zeros_like(ax)
        ayb = np.zeros_like(ay)
        a, b, c = phi, rng.random((n, n)), rng.random((n, n))
        cells = n * n
        rep = repeat if n < 2048 else max(2, repeat // 2)
        ns = {}

        def t(name, f):
            ns[name] = 1e9 * best_time(f, rep) / cells

        t("stream_serial", lambda: kt.stream_3in_1out(a, b, c, out))
        numba.set_num_threads(threads)
        t("stream_parallel", lambda: kt.stream_3in_1out_parallel(a, b, c, out))
        t("donor_numpy", lambda: R.euler_step(phi, ax, ay, 0.1, 0.1, 0, 0))
        t("donor_serial", lambda: kt.donor_step(phi, ax, ay, 0.1, 0.1, out))
        t("donor_parallel", lambda: kt.donor_step_parallel(phi, ax, ay, 0.1, 0.1, out))
        t("muscl_minmod_serial", lambda: kt.muscl_step(phi, ax, ay, 0.1, 0.1, 0, out))
        t("muscl_vanleer_serial", lambda: kt.muscl_step(phi, ax, ay, 0.1, 0.1, 1, out))
        t("muscl_vanleer_parallel",
          lambda: kt.muscl_step_parallel(phi, ax, ay, 0.1, 0.1, 1, out))
        t("muscl_numpy", lambda: R.euler_step(phi, ax, ay, 0.1, 0.1, 1, 1))
        store = np.empty((0, n, n))
        # ten substeps per call, so the per-call copies of the driver do not count
        t("muscl_ssprk2_substep_serial",
          lambda: kt.advance(phi, ax, ay, 0.1, 0.1, 10, 1, 1, 1, out, store))
        ns["muscl_ssprk2_substep_serial"] /= 10
        t("donor_adjoint_serial",
          lambda: kt.donor_step_adjoint(phi, ax, ay, lam, 0.1, 0.1, pb, axb, ayb))
        t("donor_adjoint_parallel",
          lambda: kt.donor_step_adjoint_parallel(phi, ax, ay, lam, 0.1, 0.1, pb, axb, ayb))
        t("muscl_adjoint_serial",
          lambda: kt.muscl_step_adjoint(phi, ax, ay, lam, 0.1, 0.1, 1, False, pb, axb, ayb))
        ns["ratio_donor_serial_vs_stream_serial"] = ns["donor_serial"] / ns["stream_serial"]
        ns["ratio_numpy_vs_donor_serial"] = ns["donor_numpy"] / ns["donor_serial"]
        ns["ratio_muscl_rk2_per_stage_vs_donor"] = (
            ns["muscl_ssprk2_substep_serial"] / 2 / ns["donor_serial"])
        ns["ratio_donor_parallel_vs_stream_parallel"] = (
            ns["donor_parallel"] / ns["stream_parallel"])
        rows[f"{n}x{n}"] = ns
    return rows


def gradient_ratio(n=512, steps=100, repeat=3):
    """One gradient against one forward solve, n^2 grid, ``steps`` substeps in all.

    Two layouts: 100 intervals of one substep (the backward sweep needs no
    recomputation) and 10 intervals of 10 substeps (the sweep recomputes each
    interval's substeps, keeping memory O(K grid + s grid)).
    """
    from adjointdoc.adjoint import ReducedFunctional
    from adjointdoc.grid import Grid
    from adjointdoc.objectives import TerminalPotential
    from adjointdoc.transport import Discretization, TransportProblem

    out = {}
    g = Grid(n, n, 90.0, 90.0)
    X, Y = g.mesh()
    for scheme, stepper, s in (("donor", "euler", 1), ("donor", "euler", 10),
                               ("muscl", "ssprk2", 1), ("muscl", "ssprk2", 10)):
        disc = Discretization(scheme, "vanleer", stepper, parallel=False)
        lim = disc.cfl * disc.limit
        Dt = s * lim / (6.0 * (1 / g.dx + 1 / g.dy)) * (1 - 1e-9)
        p = TransportProblem(g, Dt, steps // s, 6.0, discretization=disc)
        assert p.substeps * p.n_intervals == steps, (p.substeps, p.n_intervals)
        phi0 = g.gaussian((40, 45), 150.0)
        u = np.full(p.control_shape, 2.0)
        J = ReducedFunctional(p, phi0, TerminalPotential((X - 60) ** 2 / 1000))
        tf = best_time(lambda: p.forward(phi0, u, validate=False), repeat, 0.0)

        def grad():
            J._cache_u = None  # force a fresh forward solve: gradient = forward + backward
            J.value_and_derivative(u)

        tg = best_time(grad, repeat, 0.0)
        out[f"{scheme}/{stepper} {steps // s}x{s}"] = {"forward_s": tf, "gradient_s": tg,
                                                        "ratio": tg / tf}
    return out


def fd_vs_adjoint(counts=(10, 100, 1000), n=48):
    """Gradient of J(c) = J(sum_i c_i B_i) by the adjoint vs by forward differences."""
    from adjointdoc.adjoint import ReducedFunctional
    from adjointdoc.grid import Grid
    from adjointdoc.objectives import TerminalPotential
    from adjointdoc.transport import TransportProblem

    g = Grid(n, n, 90.0, 90.0)
    X, Y = g.mesh()
    p = TransportProblem(g, 1 / 6, 12, 6.0)
    J = ReducedFunctional(p, g.gaussian((40, 45), 150.0),
                          TerminalPotential(((X - 60) ** 2 + (Y - 30) ** 2) / 1000))
    rng = np.random.default_rng(0)
    res = {}
    for m in counts:
        B = rng.uniform(-1, 1, (m,) + p.control_shape) * (0.5 / np.sqrt(m))
        c = rng.uniform(0.5, 1.0, m)

        def u_of(cc, B=B):
            return 3.0 + np.tensordot(cc, B, axes=1)

        uc = u_of(c)
        t0 = time.perf_counter()
        J._cache_u = None
        _, d = J.value_and_derivative(uc)  # one forward + one adjoint sweep, whatever m is
        t_adj = time.perf_counter() - t0
        g_adj = np.tensordot(B, d, axes=([1, 2, 3, 4], [0, 1, 2, 3]))  # chain rule to c
        t0 = time.perf_counter()
        h = 1e-6
        J0 = J.value(u_of(c))
        g_fd = np.empty(m)
        for i in range(m):
            e = np.zeros(m)
            e[i] = h
            g_fd[i] = (J.value(u_of(c + e)) - J0) / h
        t_fd = time.perf_counter() - t0
        res[str(m)] = {"adjoint_s": t_adj, "fd_s": t_fd, "fd_over_adjoint": t_fd / t_adj,
                       "max_rel_diff": float(np.max(np.abs(g_fd - g_adj))
                                             / np.max(np.abs(g_adj)))}
    return res


def detection_ratio(quick):
    """P_t + derivative against one forward solve on the scenario grid, one core."""
    from adjointdoc.detection import TargetModel, probability_and_derivative
    from adjointdoc.doc import transport_problem
    from adjointdoc.scenario import Scenario, random_mixture_density

    sc = Scenario.quick() if quick else Scenario()
    p = transport_problem(sc)
    phi0 = random_mixture_density(sc, p.grid)
    u = np.full(p.control_shape, 0.5 * sc.u_max_kmh)
    model = TargetModel.from_scenario(sc)
    phi = p.forward(phi0, u)
    tf = best_time(lambda: p.forward(phi0, u, validate=False), 3, 0.0)
    tp = best_time(lambda: probability_and_derivative(phi[:-1], model, p.grid, workers=1), 3, 0.0)
    return {"grid": f"{sc.nx}x{sc.ny}", "intervals": p.n_intervals, "substeps": p.substeps,
            "forward_s": tf, "P_t_and_derivative_s": tp, "ratio": tp / tf}


def import_time():
    """Import time of adjointdoc in a fresh interpreter (warm cache), best of 5."""
    code = "import time; t=time.perf_counter(); import adjointdoc; print(time.perf_counter()-t)"
    ts = [float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                               check=True).stdout) for _ in range(5)]
    return {"import_adjointdoc_s": min(ts)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, under a minute")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import numba

    res = {"machine": {"cpus": os.cpu_count(), "numba_threads": numba.get_num_threads(),
                       "numba": numba.__version__, "numpy": np.__version__}}
    res["kernels_ns_per_cell"] = kernel_table((128, 512) if args.quick else (128, 512, 2048),
                                              repeat=3 if args.quick else 5)
    res["gradient_vs_forward"] = gradient_ratio(n=256 if args.quick else 512)
    res["fd_vs_adjoint"] = fd_vs_adjoint((10, 100) if args.quick else (10, 100, 1000))
    res["detection"] = detection_ratio(args.quick)
    res["import"] = import_time()
    try:
        import bench_agents

        res["agents"] = bench_agents.run(quick=True if args.quick else False)
    except Exception as e:  # the agents benchmark is optional here; report why it failed
        res["agents"] = {"error": f"{type(e).__name__}: {e}"}
    if args.json:
        print(json.dumps(res, indent=1, default=float))
    else:
        _print(res)
    return 0


def _print(res):
    print(f"machine: {res['machine']}")
    for size, ns in res["kernels_ns_per_cell"].items():
        print(f"\n{size}: ns per cell update")
        for k, v in ns.items():
            print(f"  {k:<42} {v:8.3f}")
    print("\ngradient / forward (one run, same machine):")
    for k, v in res["gradient_vs_forward"].items():
        print(f"  {k:<22} forward {v['forward_s'] * 1e3:8.1f} ms  gradient "
              f"{v['gradient_s'] * 1e3:8.1f} ms  ratio {v['ratio']:.2f}")
    print("\nfinite differences vs adjoint:")
    for m, v in res["fd_vs_adjoint"].items():
        print(f"  {m:>5} parameters: adjoint {v['adjoint_s'] * 1e3:7.1f} ms, FD "
              f"{v['fd_s'] * 1e3:9.1f} ms (x{v['fd_over_adjoint']:.0f}), max rel diff "
              f"{v['max_rel_diff']:.1e}")
    d = res["detection"]
    print(f"\nP_t + derivative on {d['grid']} x {d['intervals']} intervals: "
          f"{d['P_t_and_derivative_s'] * 1e3:.0f} ms = {d['ratio']:.1f} forward solves "
          f"({d['forward_s'] * 1e3:.0f} ms, {d['substeps']} substeps/interval)")
    print(f"\nimport adjointdoc: {res['import']['import_adjointdoc_s'] * 1e3:.0f} ms")
    print(f"\nagents: {res['agents']}")


if __name__ == "__main__":
    sys.exit(main())
