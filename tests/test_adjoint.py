"""Discrete adjoint and reduced functional: dot tests, Taylor tests, costates, closed forms."""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from conftest import DISC_IDS, DISCS

from adjointdoc import pairs
from adjointdoc._kernels import effort as ke
from adjointdoc._kernels import transport as kt
from adjointdoc.adjoint import ReducedFunctional, backward_sweep
from adjointdoc.battery import contraction_problem, lq_problem, smooth_control, taylor_point
from adjointdoc.controls import optimality_residual
from adjointdoc.costate import continuous_costate, continuous_gradient
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.io import optimum_dataset
from adjointdoc.objectives import (
    ControlEffort,
    TerminalPotential,
    TerminalTrackingTerm,
    TrackingTerm,
)
from adjointdoc.optimize import fbsm, lbfgsb, minimize, projected_gradient, projected_lbfgs
from adjointdoc.pairs import PAIRS
from adjointdoc.transport import Discretization, TransportProblem
from adjointdoc.verification import dot_test, fit_order, taylor_test

# ------------------------------------------------------------------ dot tests


def test_dot_test_every_registered_pair():
    errs = dot_test(seed=7)
    assert len(errs) >= 15
    for name, e in errs.items():
        assert e <= 1e-12, name


def test_every_forward_kernel_has_an_adjoint_pair():
    """A new forward kernel without a registered pair fails here."""
    dot_test()  # loads the registry
    forward = {
        name for mod in (kt, ke) for name, f in vars(mod).items()
        if callable(f) and getattr(f, "__module__", "") == mod.__name__
        and not name.startswith(("_", "stream")) and "adjoint" not in name
    }
    forward.add("cell_to_face")  # the cell-to-face map lives in adjointdoc.transport
    assert forward == set(pairs.COVERS)
    for names in pairs.COVERS.values():
        assert all(n in PAIRS for n in names)


def test_tangent_twin_matches_finite_differences(rng):
    from adjointdoc._kernels import reference as R

    phi = rng.random((11, 13)) + 0.5
    ax, ay = rng.standard_normal((11, 14)), rng.standard_normal((12, 13))
    d = [rng.standard_normal(a.shape) for a in (phi, ax, ay)]
    for scheme, limiter in ((0, 0), (1, 0), (1, 1)):
        tl = R.euler_step_tlm(phi, ax, ay, *d, 0.1, 0.1, scheme, limiter)
        errs = []
        for h in (1e-3, 1e-4):
            fd = (R.euler_step(phi + h * d[0], ax + h * d[1], ay + h * d[2], 0.1, 0.1, scheme,
                               limiter)
                  - R.euler_step(phi - h * d[0], ax - h * d[1], ay - h * d[2], 0.1, 0.1,
                                 scheme, limiter)) / (2 * h)
            errs.append(np.max(np.abs(fd - tl)))
        assert errs[1] < max(1e-9, 0.05 * errs[0])


@pytest.mark.parametrize("parallel", [False, True], ids=["serial", "threaded"])
def test_fused_donor_sweep_equals_face_sweep(rng, parallel, monkeypatch):
    """One donor substep per interval takes the fused backward pass; a zero drift takes the
    face-by-face one. Both give the same costate and derivative, bit for bit."""
    name = "donor_step_adjoint_cells" + ("_parallel" if parallel else "")
    fused, calls = getattr(kt, name), []
    monkeypatch.setattr(kt, name, lambda *a: calls.append(1) or fused(*a))
    g = Grid(21, 17, 60.0, 50.0)
    disc = Discretization("donor", stepper="euler", parallel=parallel)
    kw = dict(discretization=disc)
    p = TransportProblem(g, 0.05, 6, 5.0, **kw)
    pz = TransportProblem(g, 0.05, 6, 5.0, drift=np.zeros((2,) + g.shape), **kw)
    assert p.substeps == 1
    u = rng.uniform(-3.0, 3.0, p.control_shape)
    phi = p.forward(g.gaussian((30.0, 25.0), 40.0), u)
    src = rng.standard_normal(phi.shape)
    lam, du = backward_sweep(p, phi, u, src, keep_costate=True)
    assert len(calls) == p.n_intervals  # the fused pass ran, once per interval
    lam_z, du_z = backward_sweep(pz, phi, u, src, keep_costate=True)
    assert len(calls) == p.n_intervals  # and the drift took the face-by-face path
    assert np.array_equal(lam, lam_z) and np.array_equal(du, du_z)


# ----------------------------------------------------------------- Taylor tests

def _objectives(g):
    X, Y = g.mesh()
    return {
        "tracking": TrackingTerm(g.gaussian((50, 30), 100.0)),
        "terminal_tracking": TerminalTrackingTerm(g.uniform()),
        "control_effort": ControlEffort(0.1),
        "terminal_potential": TerminalPotential(((X - 60) ** 2 + (Y - 40) ** 2) / 1000),
    }


@pytest.mark.parametrize("disc", DISCS, ids=DISC_IDS)
@pytest.mark.parametrize("name", ["tracking", "terminal_tracking", "control_effort",
                                  "terminal_potential"])
def test_taylor_rate_two(disc, name):
    g = Grid(24, 20, 90.0, 82.51)
    p = TransportProblem(g, 1 / 6, 6, 6.0, discretization=disc)
    key = f"{disc.scheme}{disc.limiter}{disc.stepper}{name}".encode()
    rng = np.random.default_rng(zlib.crc32(key))
    phi0, u = taylor_point(p, rng, g.gaussian((40, 45), 150.0))
    J = ReducedFunctional(p, phi0, _objectives(g)[name])
    r = taylor_test(J, u, h0=0.1, n=10, seed=int(rng.integers(1 << 30)))
    assert r.used.sum() >= 6
    assert 2.1 >= r.rate >= 1.9, (r.rate, r.remainders)


def test_taylor_weighted_sum_and_threaded_path():
    g = Grid(24, 20, 90.0, 82.51)
    disc = Discretization("donor", stepper="ssprk2", parallel=True)
    p = TransportProblem(g, 1 / 6, 4, 6.0, discretization=disc)
    objs = _objectives(g)
    obj = objs["tracking"] + 0.3 * objs["control_effort"] + 2.0 * objs["terminal_potential"]
    rng = np.random.default_rng(5)
    J = ReducedFunctional(p, g.gaussian((40, 45), 150.0), obj)
    assert 2.1 >= taylor_test(J, smooth_control(p, rng), h0=0.5).rate >= 1.9


def test_weighted_sum_derivative_is_the_sum_and_never_writes_into_a_term():
    from adjointdoc.objectives import Objective

    g = Grid(12, 10, 90.0, 82.51)
    p = TransportProblem(g, 1 / 6, 3, 6.0)
    rng = np.random.default_rng(8)
    phi = rng.random((4,) + g.shape)
    u = rng.standard_normal(p.control_shape)

    class Kept(Objective):
        """A term that hands out the same derivative arrays at every call."""

        def __init__(self):
            self.gp, self.gu = rng.random(phi.shape), rng.random(u.shape)

        def value(self, phi, u, problem):
            return 1.0

        def derivative(self, phi, u, problem):
            return self.gp, self.gu

    kept = Kept()
    gp0, gu0 = kept.gp.copy(), kept.gu.copy()
    objs = _objectives(g)
    terms = [(1.0, kept), (0.3, objs["control_effort"]), (2.0, objs["tracking"])]
    total = kept + 0.3 * objs["control_effort"] + 2.0 * objs["tracking"]  # kept first, w = 1
    J, dphi, du = total.value_and_derivative(phi, u, p)
    parts = [(w, *t.value_and_derivative(phi, u, p)) for w, t in terms]
    assert J == pytest.approx(sum(w * j for w, j, _, _ in parts), rel=1e-15)
    ref_phi = sum(w * gp for w, _, gp, _ in parts if gp is not None)
    ref_u = sum(w * gu for w, _, _, gu in parts if gu is not None)
    assert np.allclose(dphi, ref_phi, rtol=1e-15, atol=0)
    assert np.allclose(du, ref_u, rtol=1e-15, atol=0)
    assert np.array_equal(kept.gp, gp0) and np.array_equal(kept.gu, gu0)


def test_derivative_equals_jax_grad_of_the_same_scheme():
    """An independent reference: JAX differentiates its own donor-cell program."""
    pytest.importorskip("jax")
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_jax.py"
    spec = importlib.util.spec_from_file_location("bench_jax", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    p, J, phi0, pot, u = bench._problem(24, 12)
    d_jax, _ = bench.jax_gradient(p, phi0, pot, u)
    d = J.derivative(u)
    assert np.max(np.abs(d - d_jax)) <= 1e-12 * np.max(np.abs(d))


def test_first_order_remainder_of_a_wrong_derivative_is_caught():
    g = Grid(16, 16, 90.0, 82.51)
    p = TransportProblem(g, 1 / 6, 3, 6.0)
    J = ReducedFunctional(p, g.gaussian((40, 45), 150.0), _objectives(g)["terminal_potential"])
    rng = np.random.default_rng(2)
    u = smooth_control(p, rng)
    r = taylor_test(J.value, u, derivative=lambda v: 1.01 * J.derivative(v), h0=0.5)
    assert r.rate < 1.5


def test_gradient_is_derivative_over_cell_area_and_interval():
    g = Grid(16, 14, 90.0, 82.51)
    p = TransportProblem(g, 1 / 6, 3, 6.0)
    J = ReducedFunctional(p, g.gaussian((40, 45), 150.0), ControlEffort(1.0))
    u = smooth_control(p, np.random.default_rng(0))
    assert np.allclose(J.gradient(u), J.derivative(u) / (g.cell_area * p.interval), rtol=1e-14)


def test_backward_sweep_memory_is_one_interval_of_substeps():
    """Memory grows with K like a few grids per interval, not like s grids per interval."""
    import tracemalloc

    g = Grid(48, 48, 90.0, 82.51)
    peaks = {}
    for K in (4, 16):
        p = TransportProblem(g, 6.0, K, 6.0)
        phi = p.forward(g.gaussian((40, 45), 150.0))
        u = p.zero_control()
        backward_sweep(p, phi, u, np.ones_like(phi))  # compile outside the measurement
        tracemalloc.start()
        lam, _ = backward_sweep(p, phi, u, np.ones_like(phi))
        peaks[K] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        # with dJ/dphi_k = 1 for all k, lam_k = K - k + 1 (mass is conserved)
        for k in range(K + 1):
            assert np.allclose(lam[k], K - k + 1, rtol=1e-12)
    s = p.substeps
    assert s >= 40
    per_interval = (peaks[16] - peaks[4]) / 12 / (g.nx * g.ny * 8)
    assert per_interval < 12 < s  # storing every substep would cost s grids per interval


@pytest.mark.parametrize("disc", [DISCS[0], DISCS[5],
                                  Discretization("muscl", "minmod", "ssprk2", parallel=True)],
                         ids=[DISC_IDS[0], DISC_IDS[5], "muscl-minmod-ssprk2-threaded"])
@pytest.mark.parametrize("interval", [1 / 6, 1.0], ids=["s=1", "s>1"])
def test_kept_substeps_and_stages_give_the_same_derivative(disc, interval):
    """Keeping substep states (all, some, none) changes the cost, never a number."""
    g = Grid(20, 18, 90.0, 82.51)
    p = TransportProblem(g, interval, 4, 6.0, discretization=disc)
    rng = np.random.default_rng(3)
    u = smooth_control(p, rng)
    obj = _objectives(g)["terminal_potential"] + ControlEffort(0.1)
    phi0 = g.gaussian((40, 45), 150.0)
    J0, d0 = ReducedFunctional(p, phi0, obj, store_bytes=0).value_and_derivative(u)
    per = p.substeps * g.nx * g.ny * 8  # one interval's substeps
    plans = set()
    for store_bytes in (per, 3 * per, 6 * per, 100 * per):
        J = ReducedFunctional(p, phi0, obj, store_bytes=store_bytes)
        plans.add(J._store_plan())
        J1, d1 = J.value_and_derivative(u)
        assert J1 == J0 and np.array_equal(d1, d0)
    if p.substeps > 1 or disc.stepper == "ssprk2":  # else there is nothing to keep
        assert len(plans) >= 3  # partial and full keeping were both exercised
    # the sweep's own recompute agrees with what the forward kept
    sub = np.empty((2, p.substeps) + g.shape)
    phi = p.forward(phi0, u, substeps=sub)
    _, dphi, _ = obj.value_and_derivative(phi, u, p)
    _, du_kept = backward_sweep(p, phi, u, dphi, substeps=sub)
    _, du = backward_sweep(p, phi, u, dphi)
    assert np.array_equal(du_kept, du)


def test_reused_buffers_never_overwrite_what_a_caller_holds():
    g = Grid(16, 14, 90.0, 82.51)
    p = TransportProblem(g, 1.0, 3, 6.0)
    J = ReducedFunctional(p, g.gaussian((40, 45), 150.0), ControlEffort(1.0))
    rng = np.random.default_rng(1)
    u1, u2 = smooth_control(p, rng), smooth_control(p, rng)
    _, d1 = J.value_and_derivative(u1)
    keep = d1.copy()
    view = d1.ravel()  # a view holds the array too
    del d1
    _, d2 = J.value_and_derivative(u2)
    assert np.array_equal(view, keep.ravel()) and not np.shares_memory(view, d2)
    # once nobody holds it, the next call writes into the same memory
    addr = d2.__array_interface__["data"][0]
    del d2
    _, d3 = J.value_and_derivative(u1)
    assert d3.__array_interface__["data"][0] == addr and np.array_equal(d3, keep)
    # the same for the cached density path of state()
    phi1 = J.state(u1)
    phi1_copy = phi1.copy()
    phi2 = J.state(u2)
    assert np.array_equal(phi1, phi1_copy) and not np.shares_memory(phi1, phi2)
    assert J.state(u2) is phi2  # the cache


@pytest.mark.parametrize("disc", [DISCS[1], DISCS[2], DISCS[5]],
                         ids=[DISC_IDS[1], DISC_IDS[2], DISC_IDS[5]])
def test_threaded_and_serial_sweeps_agree_bitwise(disc):
    from dataclasses import replace

    g = Grid(40, 36, 90.0, 82.51)
    out = []
    for parallel in (False, True):
        p = TransportProblem(g, 1.0, 3, 6.0, discretization=replace(disc, parallel=parallel))
        u = smooth_control(p, np.random.default_rng(4))
        obj = _objectives(g)["tracking"] + ControlEffort(0.1)
        J = ReducedFunctional(p, g.gaussian((40, 45), 150.0), obj)
        out.append((J.value_and_derivative(u), J.costate(u)))
    (J0, d0), lam0 = out[0]
    (J1, d1), lam1 = out[1]
    assert J0 == J1 and np.array_equal(d0, d1) and np.array_equal(lam0, lam1)


@pytest.mark.parametrize(("k", "match"), [(2, r"NaN or inf in interval 1 "),
                                          (0, r"NaN or inf in the costate at t = 0")])
def test_backward_sweep_reports_a_non_finite_source(k, match):
    from adjointdoc.errors import NumericalError

    g = Grid(12, 10, 90.0, 82.51)
    p = TransportProblem(g, 1 / 6, 4, 6.0)
    phi = p.forward(g.gaussian((40, 45), 150.0))
    dphi = np.zeros_like(phi)
    dphi[k, 4, 5] = np.nan  # lam_k is NaN: the u-derivative of interval k - 1 shows it
    with pytest.raises(NumericalError, match=match):
        backward_sweep(p, phi, p.zero_control(), dphi)


def test_store_bytes_and_forward_buffers_are_validated():
    g = Grid(8, 8, 10.0, 10.0)
    p = TransportProblem(g, 1.0, 2, 1.0)
    with pytest.raises(ValidationError, match=r"store_bytes=-1 must be an integer >= 0"):
        ReducedFunctional(p, g.uniform(), ControlEffort(1.0), store_bytes=-1)
    with pytest.raises(ShapeError, match=r"out must be a C-contiguous float64 array of shape "
                                         r"\(3, 8, 8\)"):
        p.forward(g.uniform(), out=np.empty((2, 8, 8)))
    with pytest.raises(ShapeError, match=r"substeps must be .* with m <= K = 2"):
        p.forward(g.uniform(), substeps=np.empty((3, p.substeps, 8, 8)))


# ---------------------------------------------------- continuous vs discrete


def test_contraction_costate_corrected_vs_seed():
    """v = -a x: lam = g(e^{-a(T-t)} x); the seed's (16) gives g(x) e^{-2a(T-t)}."""
    errs_d, errs_c = [], []
    for n in (32, 64):
        p, u, phi0, obj, exact0, seed0, inner = contraction_problem(n)
        J = ReducedFunctional(p, phi0, obj)
        lam_d = J.costate(u)
        _, dphi, _ = obj.value_and_derivative(J.state(u), u, p)
        lam_c = continuous_costate(p, u, dphi)
        lam_s = continuous_costate(p, u, dphi, form="seed")
        errs_d.append(np.max(np.abs(lam_d[0] - exact0)[inner]))
        errs_c.append(np.max(np.abs(lam_c[0] - exact0)[inner]))
        assert np.max(np.abs(lam_s[0] - exact0)[inner]) > 0.5
        assert np.max(np.abs(lam_s[0] - seed0)[inner]) < 0.05
    assert errs_d[1] < 0.6 * errs_d[0] and errs_d[1] < 0.03
    assert errs_c[1] < 0.6 * errs_c[0] and errs_c[1] < 0.02


def test_continuous_gradient_converges_to_discrete():
    ns = np.array([32, 64, 128])
    diffs = []
    for n in ns:
        p, u, phi0, obj, *_ = contraction_problem(int(n))
        J = ReducedFunctional(p, phi0, obj)
        gd = J.gradient(u)
        gc = continuous_gradient(p, phi0, u, obj)
        diffs.append(np.linalg.norm(gd - gc) / np.linalg.norm(gd))
    order = fit_order(10.0 / ns, np.array(diffs))
    print(f"continuous vs discrete gradient: {diffs}, fitted order {order:.2f}")
    assert order > 0.6
    assert diffs[-1] < 0.06


def test_duality_identity_discrete_exact_and_continuous_to_order():
    """d/dt int lam phi = -int phi dL/dphi: exact for donor cell, O(h) for the PDE."""
    errs = []
    for n in (32, 64):
        # refine Dt with dx: the identity holds to the order of both
        p, u, phi0, _, *_ = contraction_problem(n, K=n // 4)
        g = p.grid
        track = TrackingTerm(g.gaussian((6.0, 4.0), 2.0))
        J = ReducedFunctional(p, phi0, track)
        phi = J.state(u)
        _, dphi, _ = track.value_and_derivative(phi, u, p)
        lam, _ = backward_sweep(p, phi, u, dphi)
        lhs = [np.sum(lam[k] * phi[k]) - np.sum(lam[k + 1] * phi[k + 1])
               for k in range(p.n_intervals)]
        rhs = [np.sum(dphi[k] * phi[k]) for k in range(p.n_intervals)]
        assert np.allclose(lhs, rhs, rtol=1e-12, atol=1e-15)
        lam_c = continuous_costate(p, u, dphi)
        total = np.sum(lam_c[0] * phi[0]) * g.cell_area - np.sum(lam_c[-1] * phi[-1]) * g.cell_area
        errs.append(abs(total - np.sum(rhs)) / abs(np.sum(rhs)))
    assert errs[1] < 0.7 * errs[0]


def test_unknown_costate_form():
    p, u, phi0, obj, *_ = contraction_problem(8)
    with pytest.raises(ValidationError, match=r"unknown costate form 'paper'"):
        continuous_costate(p, u, np.zeros((p.n_intervals + 1,) + p.grid.shape), form="paper")


# ----------------------------------------------------------- closed forms


def test_lq_closed_form_and_refinement():
    """LQ: J* = beta (|m0 - x*|^2 + tr S0) / (2 (1 + beta T)), u = -p(t)(x - x*)."""
    rel, uerr = [], []
    for n in (16, 24):
        J, u_exact, J_star = lq_problem(n)
        res = projected_lbfgs(J, np.zeros(J.shape), maxiter=250, rtol=1e-7)
        rel.append(abs(res.J - J_star) / J_star)
        phi = J.state(res.u)[:-1, None]
        uerr.append(np.sqrt(np.sum(phi * (res.u - u_exact) ** 2) / np.sum(phi * u_exact**2)))
        print(f"LQ n={n}: J={res.J:.5f} J*={J_star:.5f} rel {rel[-1]:.4f}, u error {uerr[-1]:.3f}"
              f" ({res.status}, {res.n_iter} it)")
    assert rel[-1] < 0.05
    assert rel[1] < rel[0]
    assert uerr[1] < 0.5


@pytest.mark.slow
def test_dynamic_optimal_transport_between_gaussians():
    """Kinetic cost + strong terminal penalty: J -> W2^2 / (2T), the gap falls with weight."""
    import math

    n, T = 20, 1.0
    g = Grid(n, n, 10.0, 10.0)
    m0, m1, s0, s1 = np.array([3.5, 4.0]), np.array([6.0, 5.5]), 0.9, 0.7
    W2sq = float(np.sum((m0 - m1) ** 2) + 2 * (s0 - s1) ** 2)
    disc = Discretization("muscl", "vanleer", "ssprk2")
    umax = 6.0
    K = math.ceil(T * umax * (1 / g.dx + 1 / g.dy) / (disc.cfl * disc.limit))
    p = TransportProblem(g, T / K, K, umax, discretization=disc)
    target = g.gaussian(m1, s1**2)
    gaps = []
    u = np.zeros(p.control_shape)
    for w in (1e3, 1e4):
        eff = ControlEffort(1.0)
        J = ReducedFunctional(p, g.gaussian(m0, s0**2), eff + w * TerminalTrackingTerm(target))
        res = projected_lbfgs(J, u, maxiter=300, rtol=1e-8)
        u = res.u
        kinetic = eff.value(J.state(u), u, p)
        gaps.append(abs(kinetic - W2sq / (2 * T)) / (W2sq / (2 * T)))
        print(f"OT weight {w}: kinetic {kinetic:.4f} vs W2^2/2T {W2sq / (2 * T):.4f}")
    assert gaps[1] < 0.3 * gaps[0]
    assert gaps[1] < 0.05


# ------------------------------------------------------------------ solvers


def _small_lq(n=12):
    J, u_exact, J_star = lq_problem(n)
    return J


@pytest.mark.parametrize("solver", [projected_lbfgs, lbfgsb, projected_gradient, fbsm])
@pytest.mark.filterwarnings("ignore:lbfgsb bounds each component")
def test_solvers_decrease_and_report_honestly(solver):
    J = _small_lq()
    res = solver(J, np.zeros(J.shape), maxiter=25, rtol=1e-12)
    hist = res.history["objective"]
    assert hist[-1] < hist[0]
    assert res.status in {"converged", "max_iterations", "line_search_failed"}
    if res.status == "converged":
        assert res.residual <= 1e-12 * res.history["residual"][0]
    assert len(res.history["residual"]) == len(hist) == len(res.history["step"])
    ds = optimum_dataset(res, J)
    assert ds.objective.dims == ("iteration",) and "costate" in ds
    assert ds.attrs["status"] == res.status


def test_converged_optimum_satisfies_projected_condition():
    """With an active speed bound, the converged point has a small projected residual."""
    g = Grid(12, 12, 10.0, 10.0)
    X, Y = g.mesh()
    p = TransportProblem(g, 0.05, 10, 1.0)
    J = ReducedFunctional(p, g.gaussian((3.0, 3.0), 0.5),
                          0.1 * ControlEffort(1.0) + TerminalPotential((X - 8) ** 2 + (Y - 8) ** 2))
    res = projected_gradient(J, np.zeros(J.shape), maxiter=400, rtol=1e-6)
    assert res.status == "converged"
    w = g.cell_area * p.interval
    r = optimality_residual(J.gradient(res.u), res.u, p.speed_bound, "disk", weight=w)
    assert r <= 1e-6 * res.history["residual"][0] * 1.0001
    speed = np.hypot(res.u[:, 0], res.u[:, 1])
    assert speed.max() <= p.speed_bound * (1 + 1e-12)
    assert np.mean(speed[J.state(res.u)[:-1] > 1e-3] > 0.99 * p.speed_bound) > 0.5  # bound active


def test_fbsm_needs_effort_and_unknown_method():
    g = Grid(8, 8, 10.0, 10.0)
    p = TransportProblem(g, 0.1, 2, 1.0)
    J = ReducedFunctional(p, g.uniform(), TerminalTrackingTerm(g.uniform()))
    with pytest.raises(ValidationError, match="FBSM needs a control-effort term"):
        fbsm(J, np.zeros(J.shape))
    with pytest.raises(ValidationError, match=r"unknown optimiser 'newton'"):
        minimize(J, np.zeros(J.shape), method="newton")
    with pytest.raises(ValidationError, match=r"unknown optimiser 'fbms'.*did you mean 'fbsm'"):
        minimize(J, np.zeros(J.shape), method="fbms")


@pytest.mark.parametrize("solver", [projected_lbfgs, projected_gradient, fbsm, lbfgsb])
@pytest.mark.filterwarnings("ignore:lbfgsb bounds each component")
def test_optimisers_reject_bad_limits_and_tolerances(solver):
    J = _small_lq(8)
    u0 = np.zeros(J.shape)
    with pytest.raises(ValidationError, match=r"maxiter=-1 must be an integer >= 0"):
        solver(J, u0, maxiter=-1)
    with pytest.raises(ValidationError, match=r"ftol=-1.0 must be a finite number >= 0"):
        solver(J, u0, ftol=-1.0)
    with pytest.raises(ValidationError, match=r"window=0 must be an integer >= 1"):
        solver(J, u0, window=0)
    with pytest.raises(ValidationError, match=r"exceeds the speed bound"):
        solver(J, u0, u_max=2 * J.problem.speed_bound)


def test_relative_change_of_j_stops_and_says_so():
    J = _small_lq(12)
    res = projected_lbfgs(J, np.zeros(J.shape), maxiter=500, rtol=0.0, ftol=1e-6, window=5)
    assert res.status == "converged" and "over the last 5 iterations" in res.message
    h = res.history["objective"]
    # the test that fired: the best J of the last 5 iterations gained at most 1e-6 |J|
    assert min(h[:-5]) - min(h) <= 1e-6 * abs(h[-1])
    assert min(h[:-6]) - min(h[:-1]) > 1e-6 * abs(h[-2])  # and not one iteration earlier
    assert len(res.history["seconds"]) == len(h) and np.all(np.diff(res.history["seconds"]) >= 0)


@pytest.mark.parametrize("spelling, name", [("L-BFGS-B", "lbfgsb"), ("FBSM", "fbsm"),
                                            ("Projected-LBFGS", "projected_lbfgs")])
def test_other_spellings_of_an_optimiser_name_it(spelling, name):
    J = _small_lq(8)
    with pytest.raises(ValidationError, match=rf"unknown optimiser '{spelling}'.*did you mean "
                                              rf"'{name}'\?"):
        minimize(J, np.zeros(J.shape), method=spelling)


def test_optimiser_kernels_match_numpy(rng):
    """The fused L-BFGS kernels against the NumPy expressions they replace."""
    from adjointdoc._kernels.linalg import axpy_dot, dot, dot_step, pair_into

    n = 10_007  # not a multiple of any vector width
    u, un, d, dn, g = (rng.normal(size=n) for _ in range(5))
    w = 0.37
    s32, y32 = np.empty(n, np.float32), np.empty(n, np.float32)
    ss, sy, s2, y2 = pair_into(un, u, dn, d, 1 / w, s32, y32)
    s_ref, y_ref = (un - u).astype(np.float32), ((dn - d) / w).astype(np.float32)
    np.testing.assert_allclose(s32, s_ref, rtol=0, atol=0)
    np.testing.assert_allclose(y32, y_ref, rtol=2e-7)  # (dn - d) / w or * (1 / w)
    s64, y64 = s32.astype(float), y32.astype(float)
    np.testing.assert_allclose([ss, sy, s2, y2],
                               [(un - u) @ (un - u), s64 @ y64, s64 @ s64, y64 @ y64],
                               rtol=1e-13)
    assert dot_step(g, un, u) == pytest.approx(g @ (un - u), rel=1e-12)
    assert dot(s32, y32) == pytest.approx(s64 @ y64, rel=1e-13)  # float64 products
    q = u.copy()
    assert axpy_dot(q, 0.3, d, g) == pytest.approx(g @ (u + 0.3 * d), rel=1e-12)
    # contract: q + alpha x may be one fused multiply-add (rounded once, not twice)
    np.testing.assert_allclose(q, u + 0.3 * d, rtol=0, atol=4e-16 * np.max(np.abs(q)))


def test_density_scaling_kernels_match_numpy(rng):
    """The start matrix H0 = gamma D of the density scaling against NumPy."""
    from adjointdoc._kernels.linalg import density_metric, dot_cells, scale_cells

    K, C = 4, 1003
    phi = rng.random((K + 1, C))
    phi[:, :50] = 0.0  # empty cells: D = 1 / shift, finite
    D = np.empty((K, C))
    density_metric(phi, 0.2, D)
    np.testing.assert_allclose(D, 1.0 / (0.5 * (phi[:-1] + phi[1:]) + 0.2), rtol=1e-15)
    np.testing.assert_array_equal(D[:, :50], 1.0 / 0.2)
    v = rng.normal(size=(K, 2, C))
    ref = 0.7 * D[:, None] * v
    scale_cells(v, 0.7, D)
    np.testing.assert_allclose(v, ref, rtol=1e-15)
    a = rng.normal(size=(K, 2, C)).astype(np.float32)
    b = rng.normal(size=(K, 2, C)).astype(np.float32)
    expected = np.sum(a.astype(float) * D[:, None] * b.astype(float))
    assert dot_cells(a, D, b) == pytest.approx(expected, rel=1e-12)


def test_active_cells_take_the_scaled_gradient_step_radially(rng):
    """Z removes the radial part in the active band; the push adds -gamma D (g . n) n there.

    Together they are the two-metric direction: tangential (quasi-Newton) part kept
    everywhere, radial part from the model in free cells and from the scaled
    gradient in active ones (which point outward, so the projection cuts them at
    the rim). Against a NumPy twin, on cells inside, in and out of the band.
    """
    from adjointdoc._kernels.linalg import free_directions, push_active_radial

    K, C, u_max, eps, gamma = 3, 997, 2.0, 0.02, 0.4
    ang = rng.uniform(0, 2 * np.pi, (K, C))
    rad = rng.choice([0.0, 0.5, u_max - 0.03, u_max - 0.01, u_max], (K, C))
    u = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)
    g = rng.normal(size=(K, 2, C))
    D = rng.uniform(0.5, 2.0, (K, C))
    v = rng.normal(size=(K, 2, C))
    s = np.hypot(u[:, 0], u[:, 1])
    gu = np.einsum("kic,kic->kc", g, u)
    active = (s >= u_max - eps) & (s > 0) & (gu < 0)
    n = u / np.where(s > 0, s, 1.0)[:, None]
    ref = v - np.where(active, np.einsum("kic,kic->kc", v, n), 0.0)[:, None] * n
    ref += np.where(active, -gamma * D * gu / np.where(s > 0, s, 1.0), 0.0)[:, None] * n
    out = np.empty_like(v)
    assert free_directions(v, u, g, u_max, eps, out) == active.sum() > 100
    assert push_active_radial(out, u, g, u_max, eps, gamma, D) == active.sum()
    np.testing.assert_allclose(out, ref, rtol=1e-13, atol=1e-14)
    # in the active cells the radial part is the scaled gradient's alone, and points out
    radial = np.einsum("kic,kic->kc", out, n)[active]
    np.testing.assert_allclose(radial, (-gamma * D * gu / s)[active], rtol=1e-12)
    assert np.all(radial > 0.0)


def test_lbfgs_density_scaling_reaches_the_optimum_in_fewer_iterations():
    """Both start matrices converge to the same J; the density scaling gets there faster.

    On the LQ problem the density ranges over orders of magnitude, so the L2
    curvature does too: the scaled start matrix must still give descent
    directions, stop on the same tolerance at the same optimum (the J test's
    resolution), and reach the scalar start's final J in well under its
    iterations (measured: 239 against 684 to the end).
    """
    J, u_exact, J_star = lq_problem(12)
    runs = {s: projected_lbfgs(J, np.zeros(J.shape), maxiter=1000, rtol=0.0, ftol=1e-7,
                               scaling=s)
            for s in ("density", "scalar")}
    a, b = runs["density"], runs["scalar"]
    assert a.status == b.status == "converged"
    assert np.all(np.diff(a.history["objective"]) <= 0)
    assert a.J == pytest.approx(b.J, rel=1e-4)
    reach = int(np.argmax(np.asarray(a.history["objective"]) <= b.J))
    assert a.history["objective"][reach] <= b.J and reach < b.n_iter / 2
    print(f"LQ: density {a.n_iter} it (scalar's J after {reach}), scalar {b.n_iter} it")


def test_lbfgs_rejects_an_unknown_scaling():
    J = _small_lq(8)
    with pytest.raises(ValidationError, match=r"unknown scaling 'diagonal'.*'density', 'scalar'"):
        projected_lbfgs(J, np.zeros(J.shape), scaling="diagonal")
    for bad in (0.0, -1.0, float("nan"), True):
        with pytest.raises(ValidationError, match=r"density_shift=.* must be a finite number > 0"):
            projected_lbfgs(J, np.zeros(J.shape), density_shift=bad)


def test_disk_projection_kernels_match_numpy(rng):
    """The projection onto the speed disk, and the fused trial point P(u + t d), against NumPy.

    The projection is bit for bit the NumPy expression ``u min(1, u_max / |u|)``
    (a zero vector stays zero), and the fused step the projection of
    ``u + t * d`` formed by NumPy, for points inside, on and outside the disk.
    """
    from adjointdoc._kernels.linalg import project_disk, step_project_disk

    K, C, u_max = 3, 1001, 1.5
    u = rng.normal(size=(K, 2, C)) * u_max
    u[:, :, :40] = 0.0  # |u| = 0
    u[:, 0, 40:80], u[:, 1, 40:80] = u_max, 0.0  # on the rim exactly
    d = rng.normal(size=(K, 2, C))
    d[:, :, 80:120] = 0.0
    out = np.empty_like(u)
    project_disk(u, u_max, out)
    speed = np.sqrt(u[:, 0] ** 2 + u[:, 1] ** 2)
    with np.errstate(divide="ignore"):
        ref = u * np.minimum(1.0, u_max / speed)[:, None]
    np.testing.assert_array_equal(out, ref)
    assert np.all(np.hypot(out[:, 0], out[:, 1]) <= u_max * (1 + 1e-15))
    np.testing.assert_array_equal(out[:, :, :40], 0.0)
    for t in (1.0, 0.5, 2.0**-7):
        v = u + t * d
        expected = np.empty_like(v)
        project_disk(v, u_max, expected)
        step_project_disk(u, t, d, u_max, out)
        np.testing.assert_array_equal(out, expected)
