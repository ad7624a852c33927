"""Wall time of a converged DOC solve and of the static optimum, as the paper runs them.

Usage::

    python benchmarks/bench_doc.py            # the paper's scenario (128 x 128)
    python benchmarks/bench_doc.py --quick    # Scenario.quick() (48 x 44)

``measure(quick)`` returns a dict with stable keys; ``benchmarks/run.py`` calls it:

* ``doc_converged_seconds`` — wall time of ``solve_adjoint_doc`` (projected L-BFGS on
  the speed disk, coarse to fine, stopped on ``DOC_TOLERANCE``, the P_t sweep on its
  default threads: as many as Numba runs), set-up included: the
  best of ``repeat`` solves (default 2), each listed in ``doc_converged_seconds_runs``;
  ``doc_runs_identical`` says whether they took the same iterates (they should: the
  solve is deterministic);
* ``doc_status``, ``doc_P_t``, ``doc_levels`` (per level: grid, iterations, seconds);
* ``doc_forward_solves`` — the same time in forward solves of the finest grid,
  measured side by side (robust to the machine's load);
* ``jdj_over_forward`` — one J + dJ (``value_and_derivative``) at the optimum
  against one forward solve, interleaved, best of 5 (``jdj_seconds`` its time);
* ``jdj_floor_over_forward`` — a lower bound of the same for this design: the
  transport gradient (``jdj_transport_over_forward``) plus the P_t sweep's
  transforms alone (``jdj_transforms_over_forward``), see ``_jdj_floor``;
* ``static_optimum_seconds``, ``static_optimum_P_t``, ``static_optimum_evaluations``,
  ``static_optimum_status``;
* ``load_avg`` — the 1-minute load average at the start.

A solve takes about a minute, so the minimum is over two runs only; on this
shared machine one run can take 10 % longer than the next with the same iterates.
Compare ``doc_forward_solves`` across machines, not seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def measure(quick: bool = False, repeat: int = 2) -> dict:
    from adjointdoc.detection import TargetModel, probability
    from adjointdoc.doc import doc_functional, solve_adjoint_doc, solve_static_optimum
    from adjointdoc.scenario import Scenario

    sc = Scenario.quick() if quick else Scenario()
    out: dict = {"load_avg": os.getloadavg()[0], "grid": [sc.nx, sc.ny]}
    runs, ends = [], []
    for _ in range(max(1, repeat)):
        t = time.perf_counter()
        r, J = solve_adjoint_doc(sc)
        runs.append(time.perf_counter() - t)
        ends.append((r.J, tuple(lv.iterations for lv in r.levels)))
        if runs[-1] == min(runs):
            res = r
    out["doc_converged_seconds"] = min(runs)
    out["doc_converged_seconds_runs"] = runs
    out["doc_runs_identical"] = len(set(ends)) == 1
    model = TargetModel.from_scenario(sc)
    out["doc_P_t"] = float(probability(J.state(res.u), model, sc.grid, velocity=res.u))
    out["doc_status"] = res.status
    out["doc_message"] = res.message
    out["doc_levels"] = [{"grid": [lv.nx, lv.ny], "iterations": lv.iterations,
                          "seconds": lv.seconds, "status": lv.status} for lv in res.levels]
    # the same time in forward solves of the finest grid, measured right after
    Jf = doc_functional(sc, model=model)
    u = res.u
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        Jf.problem.forward(Jf.phi0, u, validate=False)
        best = min(best, time.perf_counter() - t0)
    out["forward_seconds"] = best
    out["doc_forward_solves"] = out["doc_converged_seconds"] / best
    # one J + dJ at the optimum against one forward solve, interleaved, best of 5 each
    jdj = fwd = np.inf
    Jf.value_and_derivative(u)  # warm (spectra, buffers)
    for _ in range(5):
        t0 = time.perf_counter()
        Jf.problem.forward(Jf.phi0, u, validate=False)
        fwd = min(fwd, time.perf_counter() - t0)
        t0 = time.perf_counter()
        Jf.value_and_derivative(u)
        jdj = min(jdj, time.perf_counter() - t0)
    out["jdj_seconds"] = jdj
    out["jdj_over_forward"] = jdj / fwd
    out.update(_jdj_floor(Jf, model, u))
    t = time.perf_counter()
    st = solve_static_optimum(sc, model=model)
    out["static_optimum_seconds"] = time.perf_counter() - t
    out["static_optimum_P_t"] = st.P_t
    out["static_optimum_status"] = st.status
    out["static_optimum_evaluations"] = st.evaluations
    return out


def _jdj_floor(J, model, u, repeat: int = 5) -> dict:
    """A lower bound of one J + dJ in forward solves, for this design and machine.

    Two parts that every evaluation runs whatever its objective's other terms
    cost: the transport gradient (a ``ReducedFunctional`` of the same problem and
    ``store_bytes`` with a zero terminal potential, whose J + dJ is the forward
    solve that keeps the substeps and the backward sweep from them) and the real
    transforms of the P_t sweep alone (``bench_detection.transforms_only``, on
    the sweep's default threads). The frequency loops, F, the control effort and
    the optimiser's passes are counted as free. Each is timed interleaved with
    the forward solve, best of ``repeat``.
    """
    import numba
    from bench_detection import field_rows, transforms_only

    from adjointdoc.adjoint import ReducedFunctional
    from adjointdoc.objectives import TerminalPotential

    p = J.problem
    transport = ReducedFunctional(p, J.phi0, TerminalPotential(np.zeros(p.grid.shape)),
                                  store_bytes=J.store_bytes)
    cases = {"forward": lambda: p.forward(J.phi0, u, validate=False),
             "transport": lambda: transport.value_and_derivative(u),
             "transforms": transforms_only(model, p.grid, field_rows(model),
                                           workers=numba.get_num_threads())}
    best = dict.fromkeys(cases, np.inf)
    for f in cases.values():
        f()
    for _ in range(repeat):
        for k, f in cases.items():
            t0 = time.perf_counter()
            f()
            best[k] = min(best[k], time.perf_counter() - t0)
    tr = best["transport"] / best["forward"]
    ff = best["transforms"] / best["forward"]
    return {"jdj_transport_over_forward": tr, "jdj_transforms_over_forward": ff,
            "jdj_floor_over_forward": tr + ff}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="Scenario.quick() (default: off)")
    ap.add_argument("--repeat", type=int, default=2,
                    help="solves timed, the best reported (default 2)")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat {args.repeat}: give at least 1 solve (e.g. --repeat 2)")
    print(json.dumps(measure(args.quick, args.repeat), indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
