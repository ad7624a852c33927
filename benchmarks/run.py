"""adjointdoc benchmarks: ratios measured side by side in one run.

Usage::

    python benchmarks/run.py            # full: grids 128^2, 512^2, 2048^2
    python benchmarks/run.py --quick    # a few minutes: smaller grids, no 256^2 J + dJ
    python benchmarks/run.py --json     # one JSON object with every figure and ratio

The machines are shared and noisy, so every figure is the minimum of several
repeats, the targets are stated as ratios measured in the same run (the calls
of a ratio interleaved), one-thread figures are CPU time of the process (not
counting the time other jobs get), and a cost is never the difference of two
short timings (the agents' cost per step is a non-negative least-squares slope
over several run lengths). The load average before and after the run is
recorded with the results.

* kernel ns per cell update against the NumPy twin of the same step and against
  a streaming pass over the same arrays (3 in, 1 out: the bandwidth limit);
* one gradient (forward + adjoint sweep with the velocity derivative) against
  one forward solve, 512^2 over 100 steps, in two layouts;
* the control-effort kernels against their NumPy twin;
* finite differences against the adjoint at 10, 100 and 1000 control parameters;
* P_t + its derivative against one forward solve on the scenario grid;
* one J + dJ of the DOC functional at 256^2 in a fresh process with the user's
  OpenMP wait policy: time, parts and peak memory (benchmarks/bench_jdj.py), in
  double precision with the default kept substeps (also under passive waiting),
  and with the detection sweep in float32, with and without them;
* the Numba gradient against ``jax.grad`` of the same discretisation
  (benchmarks/bench_jax.py, in a fresh process with the OpenMP layer's default wait
  policy; skipped with a message when JAX is not installed);
* agents: cost per agent-step from 10^3 to 10^5 (benchmarks/bench_agents.py);
* the import time of the package with a warm Numba cache;
* the converged DOC solve of the paper's scenario: wall time, the same in forward
  solves, one J + dJ against one forward solve, and the static optimum
  (benchmarks/bench_doc.py; ``--quick`` solves ``Scenario.quick()``);
* the race of DOC against classical control (``studies/doc_vs_classical.py``, 12
  minutes with CasADi + IPOPT): ``--race`` runs it; otherwise the crossovers are read
  from its last result file, with the time it was written (``race`` says which).

``targets`` in the output holds one figure per target under a stable key;
:data:`TARGETS` gives each key's meaning and limit.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fresh  # noqa: E402

#: key -> (what it is, comparison, limit); "x over y" of two programs is a speed-up
TARGETS = {
    "gradient_over_forward_donor_100x1": ("gradient / forward into a reused buffer, donor, "
                                          "100 intervals x 1 substep, 512^2", "<=", 3.0),
    "gradient_over_forward_donor_10x10": ("gradient / forward, donor, 10 x 10", "<=", 3.0),
    "gradient_over_forward_muscl_100x1": ("gradient / forward, MUSCL van Leer + SSP-RK2, 100 x 1",
                                          "<=", 3.5),
    "gradient_over_forward_muscl_10x10": ("gradient / forward, MUSCL + SSP-RK2, 10 x 10",
                                          "<=", 3.5),
    "muscl_adjoint_over_forward_step": ("MUSCL van Leer adjoint step / forward step, serial",
                                        "<=", 3.0),
    "effort_kernel_over_numpy": ("control effort + derivatives: NumPy twin time / kernel time",
                                 ">=", 1.0),
    "jdj_256_seconds": ("one J + dJ of the DOC functional at 256^2, default threads, s",
                        "<=", 4.0),
    "jdj_256_peak_gb": ("peak resident memory of that process, GB", "<=", 1.0),
    "jdj_256_single_lowmem_seconds": ("the same J + dJ with the detection sweep in float32 "
                                      "(precision='single', error < 1e-6) and no kept "
                                      "substeps (store_bytes=0), s", "<=", 4.0),
    "jdj_256_single_lowmem_peak_gb": ("peak resident memory of that process, GB", "<=", 1.0),
    "numba_over_jax_gradient": ("jax.grad time / Numba gradient time, donor 256^2 x 100",
                                ">=", 5.0),
    "doc_converged_seconds": ("wall time of the paper's converged adjoint DOC (projected "
                              "L-BFGS on the disk, coarse to fine), s", "<=", 60.0),
    "jdj_128_over_forward": ("one J + dJ of the DOC functional / one forward solve, 128^2",
                             "<=", 6.0),
    "pt_derivative_over_forward": ("P_t + derivative / one forward solve, scenario grid",
                                   "<=", 5.0),
    "pt_distinct_over_piece_sum": ("P_t + derivative of the distinct-sensor coverage / that "
                                   "of the piece sum, scenario grid, 2 threads", "<=", 2.0),
}


#: the clock of one-thread figures: the CPU time of this process, which does not
#: count the time the scheduler gives to other jobs on a loaded machine (wall time
#: does). Threaded figures use wall time (CPU time would add up the threads).
CPU = time.process_time
WALL = time.perf_counter


def best_time(f, repeat: int = 5, min_time: float = 0.05, clock=WALL) -> float:
    """Minimum time per call (s) on ``clock``; each sample loops until ``min_time``."""
    f()  # warm (compile, caches)
    best = np.inf
    for _ in range(repeat):
        n, t0 = 0, clock()
        while True:
            f()
            n += 1
            dt = clock() - t0
            if dt >= min_time:
                break
        best = min(best, dt / n)
    return best


def best_times(fs: dict, repeat: int = 5, clock=WALL) -> dict:
    """Minimum time of each callable on ``clock``, the calls interleaved.

    One call of each per round, so that a change of the machine's load falls
    on all of them alike and their ratios stay fair.
    """
    for f in fs.values():
        f()  # warm
    best = dict.fromkeys(fs, np.inf)
    for _ in range(repeat):
        for name, f in fs.items():
            t0 = clock()
            f()
            best[name] = min(best[name], clock() - t0)
    return best


def kernel_table(sizes, repeat):
    """ns per cell update for each kernel at each size."""
    import numba
    from stream import stream_3in_1out, stream_3in_1out_parallel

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
            clock = WALL if "parallel" in name else CPU
            ns[name] = 1e9 * best_time(f, rep, clock=clock) / cells

        t("stream_serial", lambda: stream_3in_1out(a, b, c, out))
        numba.set_num_threads(threads)
        t("stream_parallel", lambda: stream_3in_1out_parallel(a, b, c, out))
        t("donor_numpy", lambda: R.euler_step(phi, ax, ay, 0.1, 0.1, 0, 0))
        t("donor_serial", lambda: kt.donor_step(phi, ax, ay, 0.1, 0.1, out))
        t("donor_parallel", lambda: kt.donor_step_parallel(phi, ax, ay, 0.1, 0.1, out, None))
        t("muscl_minmod_serial", lambda: kt.muscl_step(phi, ax, ay, 0.1, 0.1, 0, out))
        t("muscl_vanleer_serial", lambda: kt.muscl_step(phi, ax, ay, 0.1, 0.1, 1, out))
        t("muscl_vanleer_parallel",
          lambda: kt.muscl_step_parallel(phi, ax, ay, 0.1, 0.1, 1, out, None))
        t("muscl_numpy", lambda: R.euler_step(phi, ax, ay, 0.1, 0.1, 1, 1))
        none = np.empty((0, n, n))  # no substeps or stages kept
        no_extra = np.empty((0, 0))  # the MUSCL step adjoint's "no source"
        # ten substeps per call, so the per-call copies of the driver do not count
        t("muscl_ssprk2_substep_serial",
          lambda: kt.advance(phi, ax, ay, 0.1, 0.1, 10, 1, 1, 1, out, none, none))
        ns["muscl_ssprk2_substep_serial"] /= 10
        t("donor_adjoint_serial",
          lambda: kt.donor_step_adjoint(phi, ax, ay, lam, 0.1, 0.1, pb, axb, ayb, None, 1.0,
                                        False))
        t("donor_adjoint_parallel",
          lambda: kt.donor_step_adjoint_parallel(phi, ax, ay, lam, 0.1, 0.1, pb, axb, ayb, None,
                                                 1.0, False))
        t("muscl_adjoint_serial",
          lambda: kt.muscl_step_adjoint(phi, ax, ay, lam, 0.1, 0.1, 1, False, pb, axb, ayb,
                                        no_extra, 1.0, False))
        t("muscl_adjoint_parallel",
          lambda: kt.muscl_step_adjoint_parallel(phi, ax, ay, lam, 0.1, 0.1, 1, False, pb, axb,
                                                 ayb, no_extra, 1.0, False))
        ns["ratio_muscl_adjoint_vs_forward_serial"] = (
            ns["muscl_adjoint_serial"] / ns["muscl_vanleer_serial"])
        ns["ratio_muscl_adjoint_vs_forward_parallel"] = (
            ns["muscl_adjoint_parallel"] / ns["muscl_vanleer_parallel"])
        ns["ratio_donor_adjoint_vs_forward_serial"] = (
            ns["donor_adjoint_serial"] / ns["donor_serial"])
        ns["ratio_donor_serial_vs_stream_serial"] = ns["donor_serial"] / ns["stream_serial"]
        ns["ratio_numpy_vs_donor_serial"] = ns["donor_numpy"] / ns["donor_serial"]
        ns["ratio_muscl_rk2_per_stage_vs_donor"] = (
            ns["muscl_ssprk2_substep_serial"] / 2 / ns["donor_serial"])
        ns["ratio_donor_parallel_vs_stream_parallel"] = (
            ns["donor_parallel"] / ns["stream_parallel"])
        rows[f"{n}x{n}"] = ns
    return rows


def gradient_ratio(n=512, steps=100, repeat=7):
    """One gradient against one forward solve, n^2 grid, ``steps`` substeps in all.

    Two layouts: 100 intervals of one substep (no substep to keep) and 10
    intervals of 10 substeps (the forward keeps them within
    ``ReducedFunctional.store_bytes``, the sweep recomputes the rest). The
    forward is ``problem.forward``, which returns a new (K + 1) n^2 array;
    ``ratio_vs_forward_into_buffer`` divides by a forward that writes into a
    reused one instead (the kernel work alone), which is the stricter figure.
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
        pot = TerminalPotential((X - 60) ** 2 / 1000)
        J = ReducedFunctional(p, phi0, pot)  # the default store_bytes
        J_all = ReducedFunctional(p, phi0, pot, store_bytes=2**40)  # keeps every substep
        buf = np.empty((p.n_intervals + 1,) + g.shape)

        def grad(F):
            F._cache_u = None  # force a fresh forward solve: gradient = forward + backward
            F.value_and_derivative(u)

        t = best_times({"forward": lambda: p.forward(phi0, u, validate=False),
                        "buffer": lambda: p.forward(phi0, u, validate=False, out=buf),
                        "gradient": lambda: grad(J), "all_kept": lambda: grad(J_all)},
                       repeat, clock=CPU)  # one thread: CPU time
        tf, tb, tg = t["forward"], t["buffer"], t["gradient"]
        out[f"{scheme}/{stepper} {steps // s}x{s}"] = {
            "forward_s": tf, "forward_into_buffer_s": tb, "gradient_s": tg,
            "gradient_all_kept_s": t["all_kept"], "ratio": tg / tf,
            "ratio_vs_forward_into_buffer": tg / tb,
            "all_kept_ratio_vs_forward_into_buffer": t["all_kept"] / tb,
            # intervals whose (substeps, stages) are kept, and the bytes that keeping all takes
            "kept": J._store_plan(),
            "all_kept_bytes": sum(J_all._store_plan()) * p.substeps * n * n * 8}
    return out


def effort_ratio(n=128, K=72, repeat=3):
    """Control effort with both derivatives: the Numba kernels against the NumPy twin."""
    from adjointdoc._kernels import reference as R
    from adjointdoc.grid import Grid
    from adjointdoc.objectives import ControlEffort
    from adjointdoc.transport import Discretization, TransportProblem

    g = Grid(n, n, 90.0, 90.0)
    res = {}
    rng = np.random.default_rng(0)
    for parallel in (False, True):
        disc = Discretization("muscl", "vanleer", "ssprk2", parallel=parallel)
        p = TransportProblem(g, 1 / 6, K, 6.0, discretization=disc)
        u = rng.uniform(-6.0, 6.0, p.control_shape)
        phi = rng.random((K + 1,) + g.shape)
        E = ControlEffort(1e-5)
        res["threaded_s" if parallel else "serial_s"] = best_time(
            lambda: E.value_and_derivative(phi, u, p), repeat, 0.0,
            clock=WALL if parallel else CPU)
    res["numpy_s"] = best_time(lambda: R.control_effort(phi[:-1], u, None, 1.0, 1, 1), 2, 0.0,
                               clock=CPU)
    res["grid"] = f"{n}x{n}"
    res["intervals"] = K
    res["numpy_over_kernel"] = res["numpy_s"] / min(res["serial_s"], res["threaded_s"])
    return res


def fd_vs_adjoint(counts=(10, 100, 1000), n=48, repeat=3):
    """Gradient of J(c) = J(sum_i c_i B_i) by the adjoint vs by forward differences.

    The adjoint figure is the best of ``repeat`` gradients; the finite-difference
    one is ``m + 1`` times the best single evaluation of J (it is m + 1 of them).
    """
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

        def adjoint_gradient():
            J._cache_u = None  # one forward + one adjoint sweep, whatever m is
            return J.value_and_derivative(uc)[1]

        t_adj = best_time(adjoint_gradient, repeat, 0.0)
        g_adj = np.tensordot(B, adjoint_gradient(), axes=([1, 2, 3, 4], [0, 1, 2, 3]))
        h = 1e-6
        J0 = J.value(uc)
        g_fd = np.empty(m)
        for i in range(m):
            e = np.zeros(m)
            e[i] = h
            g_fd[i] = (J.value(u_of(c + e)) - J0) / h

        def one_value():
            J._cache_u = None
            J.value(uc)

        t_fd = (m + 1) * best_time(one_value, repeat, 0.0)
        res[str(m)] = {"adjoint_s": t_adj, "fd_s": t_fd, "fd_over_adjoint": t_fd / t_adj,
                       "max_rel_diff": float(np.max(np.abs(g_fd - g_adj))
                                             / np.max(np.abs(g_adj)))}
    return res


def detection_ratio(quick):
    """P_t + derivative against one forward solve on the scenario grid (bench_detection)."""
    import bench_detection

    res = bench_detection.measure(quick)
    # the names the summary printer reads
    res.update(intervals=res["n_intervals"], forward_s=res["forward_ms"] / 1e3,
               P_t_and_derivative_s=res["pt_derivative_ms"] / 1e3,
               ratio=res["pt_derivative_over_forward"])
    return res


def import_time():
    """Import time of adjointdoc in a fresh interpreter (warm cache), best of 5."""
    code = "import time; t=time.perf_counter(); import adjointdoc; print(time.perf_counter()-t)"
    ts = [float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                               check=True).stdout) for _ in range(5)]
    return {"import_adjointdoc_s": min(ts)}


def targets(res: dict) -> dict:
    """One figure per target (``TARGETS``), None where it was not measured."""
    grad = res["gradient_vs_forward"]

    def g(key):
        # against a forward that writes into a reused buffer, as ReducedFunctional.state
        # does from the second call on: the kernel work alone, and steady where the
        # first touch of a fresh (K + 1) n^2 array (the kernel's page faults) is not
        return next((v["ratio_vs_forward_into_buffer"] for k, v in grad.items()
                     if k.startswith(key)), None)

    big = "512x512"  # in both the quick and the full table
    jdj = res.get("jdj_256", {})
    low = res.get("jdj_256_single_lowmem", {})
    jax = res.get("jax", {})
    doc = res.get("doc", {})
    quick = doc.get("grid") != [128, 128]
    return {
        "gradient_over_forward_donor_100x1": g("donor/euler 100x1"),
        "gradient_over_forward_donor_10x10": g("donor/euler 10x10"),
        "gradient_over_forward_muscl_100x1": g("muscl/ssprk2 100x1"),
        "gradient_over_forward_muscl_10x10": g("muscl/ssprk2 10x10"),
        "muscl_adjoint_over_forward_step":
            res["kernels_ns_per_cell"][big]["ratio_muscl_adjoint_vs_forward_serial"],
        "effort_kernel_over_numpy": res["effort"]["numpy_over_kernel"],
        "jdj_256_seconds": jdj.get("seconds"),
        "jdj_256_peak_gb": jdj.get("peak_gb"),
        "jdj_256_single_lowmem_seconds": low.get("seconds"),
        "jdj_256_single_lowmem_peak_gb": low.get("peak_gb"),
        "numba_over_jax_gradient": jax.get("numba_over_jax_gradient"),
        # the quick run solves Scenario.quick(), not the paper's grid: no figure
        "doc_converged_seconds": doc.get("doc_converged_seconds") if not quick else None,
        "jdj_128_over_forward": doc.get("jdj_over_forward") if not quick else None,
        "pt_derivative_over_forward": res["detection"].get("pt_derivative_over_forward"),
        "pt_distinct_over_piece_sum":
            res["detection"].get("pt_distinct_over_piece_sum_workers2"),
    }


#: the repository root, where ``studies/doc_vs_classical.py`` runs
ROOT = Path(__file__).resolve().parent.parent
#: the race's result file, as that study writes it
RACE_FILE = ROOT / "study_output/doc_vs_classical/race.nc"
#: the race's figures reported under stable keys (no limit: what is reported is where they fall)
RACE_KEYS = {
    "race_crossover_n_own_best": ("crossover_n_agents", "N above which classical needs longer "
                                  "than DOC to 95 % of its own best P_t (fresh tracks)"),
    "race_crossover_n_gain": ("crossover_n_agents_gain", "the same for 95 % of the gain over "
                              "the start"),
    "race_crossover_n_common": ("crossover_n_agents_common", "the same for 95 % of the lower "
                                "of the two bests"),
}


def race(run: bool) -> dict:
    """The race's crossovers: run the study (``run``) or read its last result file."""
    if run:
        done = subprocess.run([sys.executable, str(ROOT / "studies" / "doc_vs_classical.py")],
                              cwd=ROOT, capture_output=True, text=True)
        if done.returncode != 0:
            return {"error": fresh.failure(done)}
    if not RACE_FILE.exists():
        return {"skipped": f"no race result at {RACE_FILE}; run python benchmarks/run.py "
                           f"--race (or python studies/doc_vs_classical.py, 12 min, needs "
                           f"pip install -e .[classical])"}
    from adjointdoc.classical import summarize
    from adjointdoc.io import read_netcdf

    ds = summarize(read_netcdf(RACE_FILE), 0.95)
    shown = RACE_FILE.relative_to(ROOT) if RACE_FILE.is_relative_to(ROOT) else RACE_FILE
    out = {"source": "measured in this run" if run else
           f"read from {shown}, written "
           f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime(RACE_FILE.stat().st_mtime))}",
           "n_agents": [int(n) for n in ds.n_agents.values],
           "load_average": ds.attrs.get("load_average")}
    for key, (attr, _) in RACE_KEYS.items():
        out[key] = float(ds.attrs[attr])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, a few minutes")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--race", action="store_true",
                    help="run the DOC-vs-classical race (12 min) instead of reading its result")
    args = ap.parse_args(argv)
    user_omp = os.environ.get("OMP_WAIT_POLICY")  # the JAX race runs with the user's policy
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import bench_doc
    import bench_jax
    import bench_jdj
    import numba

    res = {"machine": {"cpus": os.cpu_count(), "numba_threads": numba.get_num_threads(),
                       "numba": numba.__version__, "numpy": np.__version__,
                       "load_average_before": os.getloadavg()}}
    res["kernels_ns_per_cell"] = kernel_table((128, 512) if args.quick else (128, 512, 2048),
                                              repeat=3 if args.quick else 5)
    res["gradient_vs_forward"] = gradient_ratio(n=256 if args.quick else 512)
    res["effort"] = effort_ratio(n=64 if args.quick else 128)
    res["fd_vs_adjoint"] = fd_vs_adjoint((10, 100) if args.quick else (10, 100, 1000))
    res["detection"] = detection_ratio(args.quick)
    if args.quick:
        res["jdj_256"] = {"skipped": "--quick: run without it for the 256^2 J + dJ"}
    else:
        # in fresh processes with the user's OpenMP wait policy (the default unless set)
        jdj = partial(bench_jdj.measure, 256, omp_wait_policy=user_omp)
        res["jdj_256"] = jdj("full")
        res["jdj_256_serial"] = jdj("full", serial=True)
        # the threaded figure under passive waiting, as run.py's own figures run
        res["jdj_256_passive"] = bench_jdj.measure(256, "full", omp_wait_policy="PASSIVE")
        # the detection sweep in float32: half the kernel spectra, the only ones held
        res["jdj_256_single"] = jdj("full", precision="single")
        # ... and the substeps recomputed instead of kept: the smallest-memory setting
        res["jdj_256_single_lowmem"] = jdj("full", precision="single", store_bytes=0)
        res["jdj_256_transport"] = jdj("transport")
        res["jdj_256_transport_serial"] = jdj("transport", serial=True)
    res["jax"] = bench_jax.measure_fresh(n=128 if args.quick else 256, omp_wait_policy=user_omp)
    res["import"] = import_time()
    res["doc"] = bench_doc.measure(args.quick)
    try:
        import bench_agents

        res["agents"] = bench_agents.run(quick=True if args.quick else False)
    except Exception as e:  # the agents benchmark is optional here; report why it failed
        res["agents"] = {"error": f"{type(e).__name__}: {e}"}
    res["race"] = race(args.race)
    res["machine"]["load_average_after"] = os.getloadavg()
    res["targets"] = targets(res)
    res["targets"].update({k: res["race"].get(k) for k in RACE_KEYS})
    res["target_limits"] = {k: f"{op} {lim}" for k, (_, op, lim) in TARGETS.items()}
    res["target_limits"].update(dict.fromkeys(RACE_KEYS, "reported"))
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
              f"{v['gradient_s'] * 1e3:8.1f} ms  ratio {v['ratio']:.2f} "
              f"(vs forward into a buffer {v['ratio_vs_forward_into_buffer']:.2f})")
    e = res["effort"]
    print(f"\ncontrol effort {e['grid']} x {e['intervals']}: kernels {e['serial_s'] * 1e3:.1f} ms "
          f"serial, {e['threaded_s'] * 1e3:.1f} ms threaded, "
          f"NumPy twin {e['numpy_s'] * 1e3:.0f} ms")
    print("\nfinite differences vs adjoint:")
    for m, v in res["fd_vs_adjoint"].items():
        print(f"  {m:>5} parameters: adjoint {v['adjoint_s'] * 1e3:7.1f} ms, FD "
              f"{v['fd_s'] * 1e3:9.1f} ms (x{v['fd_over_adjoint']:.0f}), max rel diff "
              f"{v['max_rel_diff']:.1e}")
    d = res["detection"]
    print(f"\nP_t + derivative on {d['grid']} x {d['intervals']} intervals: "
          f"{d['P_t_and_derivative_s'] * 1e3:.0f} ms = {d['ratio']:.1f} forward solves "
          f"({d['forward_s'] * 1e3:.0f} ms, {d['substeps']} substeps/interval); the "
          f"distinct-sensor coverage {d['pt_distinct_derivative_over_forward']:.1f} forward "
          f"solves, {d['pt_distinct_over_piece_sum']:.2f} x the piece sum "
          f"({d['pt_distinct_over_piece_sum_workers2']:.2f} x on 2 threads)")
    for key in ("jdj_256", "jdj_256_serial", "jdj_256_passive", "jdj_256_single",
                "jdj_256_single_lowmem",
                "jdj_256_transport", "jdj_256_transport_serial", "jax"):
        print(f"\n{key}: {res.get(key)}")
    print(f"\nimport adjointdoc: {res['import']['import_adjointdoc_s'] * 1e3:.0f} ms")
    print(f"\nagents: {res['agents']}")
    dc = res["doc"]
    print(f"\nconverged DOC on {dc['grid']}: {dc['doc_converged_seconds']:.1f} s = "
          f"{dc['doc_forward_solves']:.0f} forward solves, {dc['doc_status']}, "
          f"P_t {dc['doc_P_t']:.4f}; one J + dJ = {dc['jdj_over_forward']:.1f} forward solves "
          f"(at least {dc['jdj_floor_over_forward']:.1f} by this design: the transport gradient "
          f"{dc['jdj_transport_over_forward']:.1f} + the P_t transforms alone "
          f"{dc['jdj_transforms_over_forward']:.1f}); "
          f"static optimum {dc['static_optimum_seconds']:.1f} s, {dc['static_optimum_status']}")
    print("\ntargets:")
    for k, (what, op, lim) in TARGETS.items():
        v = res["targets"][k]
        shown = "not measured" if v is None else f"{v:.3g}"
        print(f"  {k:<36} {shown:>12}  (target {op} {lim}: {what})")
    r = res["race"]
    print(f"\nthe race against classical control ({r.get('source', r)}):")
    for k, (_, what) in RACE_KEYS.items():
        v = res["targets"][k]
        print(f"  {k:<36} {'not measured' if v is None else f'{v:.3g}':>12}  ({what})")


if __name__ == "__main__":
    sys.exit(main())
