"""The benchmarks run against today's package: each piece at a tiny size.

The figures themselves are measured by ``benchmarks/run.py``, not asserted here
(speed is never a test); what is tested is that every piece still runs against
the package's current modules and that every figure is a positive, finite ratio.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import bench_detection  # noqa: E402
import bench_doc  # noqa: E402
import bench_jdj  # noqa: E402
import run as bench_run  # noqa: E402


def _positive(x) -> bool:
    return isinstance(x, float | int) and math.isfinite(x) and x > 0


def test_kernel_table_gradient_effort_and_fd_pieces_run():
    table = bench_run.kernel_table((32,), repeat=1)
    assert table and all(_positive(v) for ns in table.values() for v in ns.values()), table
    grad = bench_run.gradient_ratio(n=24, steps=10, repeat=1)
    assert grad and all(_positive(v["ratio"]) and _positive(v["ratio_vs_forward_into_buffer"])
                        for v in grad.values()), grad
    eff = bench_run.effort_ratio(n=16, K=4, repeat=1)
    assert _positive(eff["numpy_over_kernel"]), eff
    fd = bench_run.fd_vs_adjoint((10,), n=16, repeat=1)
    # the adjoint and finite differences agree: the same derivative, two ways
    assert all(v["max_rel_diff"] < 1e-4 for v in fd.values()), fd


def test_detection_benchmark_runs_and_single_precision_stays_close():
    res = bench_detection.measure(quick=True, repeat=1)
    assert _positive(res["pt_derivative_over_forward"]), res
    assert res["pt_float32_rel_error"] < 1e-6, res  # the documented bound of the float32 path


def test_doc_benchmark_repeats_the_same_solve_and_reports_the_best():
    res = bench_doc.measure(quick=True, repeat=2)
    runs = res["doc_converged_seconds_runs"]
    assert len(runs) == 2 and all(_positive(t) for t in runs), res
    assert res["doc_converged_seconds"] == min(runs)
    # the solve is deterministic: both runs took the same iterates to the same J
    assert res["doc_runs_identical"] and res["doc_status"] == "converged", res
    assert all(_positive(res[k]) for k in ("jdj_floor_over_forward", "jdj_transport_over_forward",
                                           "jdj_transforms_over_forward")), res


def test_floor_runs_the_transforms_of_the_sweep(monkeypatch):
    """``transforms_only`` transforms as many rows each way as P_t + derivative does."""
    import numpy as np

    from adjointdoc.detection import TargetModel, probability_and_derivative, sweep, transforms
    from adjointdoc.scenario import Scenario

    sc = Scenario.quick()
    model = TargetModel.from_scenario(sc)
    K = model.n_intervals
    phi = np.stack([sc.grid.uniform()] * (K + 1))
    vel = np.zeros((K, 2, *sc.grid.shape))
    counts = {}

    def counting(fn, key):
        def wrapped(rows, *args, **kwargs):  # real rows forward, spectra inverse
            counts[key] = counts.get(key, 0) + rows.shape[0]
            return fn(rows, *args, **kwargs)
        return wrapped

    for mod, tag in ((sweep, "sweep"), (transforms, "floor")):
        monkeypatch.setattr(mod, "rfft_rows_into", counting(transforms.rfft_rows_into,
                                                            f"{tag} forward"))
        monkeypatch.setattr(mod, "irfft_rows", counting(transforms.irfft_rows, f"{tag} inverse"))
    probability_and_derivative(phi, model, sc.grid, workers=1, velocity=vel)
    # the distinct sweep's rows: three fields per interval, three window means and two caps
    bench_detection.transforms_only(model, sc.grid, bench_detection.field_rows(model))()
    assert counts["sweep forward"] == counts["floor forward"] > 0, counts
    assert counts["sweep inverse"] == counts["floor inverse"] > 0, counts


@pytest.mark.slow
def test_jdj_benchmark_runs_in_a_fresh_process():
    res = bench_jdj.measure(32, "full")
    assert "error" not in res, res
    assert _positive(res["seconds"]) and _positive(res["peak_gb"]), res
    assert res["omp_wait_policy"] == "default"
    passive = bench_jdj.measure(32, "full", omp_wait_policy="PASSIVE")
    assert "error" not in passive and passive["omp_wait_policy"] == "PASSIVE", passive


def test_jax_race_runs_in_a_fresh_process():
    """The JAX race in its own interpreter: both gradients agree, the ratio is positive."""
    pytest.importorskip("jax")
    import bench_jax

    res = bench_jax.measure_fresh(16, 4, omp_wait_policy="PASSIVE")
    assert "error" not in res, res
    assert res["omp_wait_policy"] == "PASSIVE" and _positive(res["numba_over_jax_gradient"])
    assert res["max_rel_diff"] < 1e-12, res
