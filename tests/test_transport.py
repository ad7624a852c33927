"""Forward transport: conservation, positivity, exact solutions, orders, twins, errors."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import DISC_IDS, DISCS
from hypothesis import given, settings
from hypothesis import strategies as st

from adjointdoc._kernels import reference as R
from adjointdoc._kernels import transport as kt
from adjointdoc.errors import CFLError, ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.transport import (
    Discretization,
    TransportProblem,
    cell_to_face,
    cell_to_face_adjoint,
    cfl_number,
)
from adjointdoc.verification import fit_order

IDS = DISC_IDS


def constant_field(problem, vx, vy):
    u = np.zeros(problem.control_shape)
    u[:, 0] = vx
    u[:, 1] = vy
    return u


# ----------------------------------------------------------------- conservation


@pytest.mark.parametrize("disc", DISCS[::2] + [DISCS[5]], ids=IDS[::2] + [IDS[5]])
def test_mass_conserved_over_10000_steps(disc, rng):
    g = Grid(32, 28, 90.0, 82.51)
    umax = 6.0
    # an interval long enough for 100 substeps, and 100 intervals
    c1 = umax * (1 / g.dx + 1 / g.dy) / (disc.cfl * disc.limit)
    p = TransportProblem(g, 100 / c1, 100, umax, discretization=disc)
    assert p.substeps * p.n_intervals == 10_000
    u = rng.uniform(-umax, umax, p.control_shape)
    phi0 = g.normalize(rng.random(g.shape))
    phi = p.forward(phi0, u)
    mass = g.integrate(phi)
    assert np.max(np.abs(mass - 1.0)) <= 1e-12
    assert phi.min() >= 0.0


@pytest.mark.parametrize("disc", [DISCS[0], DISCS[-1]], ids=[IDS[0], IDS[-1]])
def test_forward_sums_are_the_level_sums_and_carry_nan(disc, rng):
    g = Grid(19, 13, 90.0, 60.0)
    p = TransportProblem(g, 0.4, 5, 6.0, discretization=disc)
    u = rng.uniform(-6.0, 6.0, p.control_shape)
    phi0 = g.normalize(rng.random(g.shape))
    sums = np.empty(p.n_intervals + 1)
    phi = p.forward(phi0, u, sums=sums)
    np.testing.assert_allclose(sums, phi.sum(axis=(1, 2)), rtol=1e-13)
    # a non-finite control on interval 3 makes phi_4 and phi_5 non-finite, not phi_0..3
    u[3, 0, 6, 9] = np.nan
    p.forward(phi0, u, validate=False, sums=sums)
    np.testing.assert_array_equal(np.isfinite(sums), [True] * 4 + [False] * 2)
    with pytest.raises(ShapeError, match=r"sums must have shape \(K \+ 1,\) = \(6,\)"):
        p.forward(phi0, u, validate=False, sums=np.empty(5))


@settings(max_examples=40, deadline=None)
@given(
    nx=st.integers(3, 17),
    ny=st.integers(3, 17),
    which=st.integers(0, len(DISCS) - 1),
    seed=st.integers(0, 2**31 - 1),
    spike=st.booleans(),
)
def test_positivity_under_cfl(nx, ny, which, seed, spike):
    rng = np.random.default_rng(seed)
    g = Grid(nx, ny, 10.0 * rng.uniform(0.5, 2), 10.0 * rng.uniform(0.5, 2))
    p = TransportProblem(g, 0.5, 3, 4.0, discretization=DISCS[which])
    u = rng.uniform(-4.0, 4.0, p.control_shape)
    phi0 = rng.random(g.shape) ** 4
    if spike:  # a lone spike in a sea of zeros is the hardest case for a limiter
        phi0 = np.zeros(g.shape)
        phi0[rng.integers(ny), rng.integers(nx)] = 1.0
    phi = p.forward(g.normalize(phi0), u)
    assert phi.min() >= -1e-15 * phi.max()
    ax, ay = p.faces(u)
    assert cfl_number(ax, ay, p.dt, g) <= DISCS[which].limit


# --------------------------------------------------------------- exact solutions


def translate_error(n, disc, T=4.0):
    g = Grid(n, n, 90.0, 82.51)
    p = TransportProblem(g, T / 8, 8, 5.0, discretization=disc)
    phi = p.forward(g.gaussian((35, 35), 64.0), constant_field(p, 5.0, 3.0))
    exact = g.gaussian((35 + 5.0 * T, 35 + 3.0 * T), 64.0)
    return float(np.sum(np.abs(phi[-1] - exact)) * g.cell_area)


def test_translation_of_gaussian():
    disc = Discretization("muscl", "vanleer", "ssprk2")
    assert translate_error(128, disc) < 0.01


@pytest.mark.parametrize(
    "disc,lo,hi",
    [
        (Discretization("donor"), 0.85, 1.15),
        (Discretization("muscl", "vanleer", "ssprk2"), 1.8, 2.3),
        (Discretization("muscl", "minmod", "ssprk2"), 1.4, 2.3),
    ],
    ids=["donor", "muscl-vanleer", "muscl-minmod"],
)
def test_fitted_l1_order(disc, lo, hi):
    ns = np.array([64, 128, 256])
    err = [translate_error(int(n), disc) for n in ns]
    order = fit_order(90.0 / ns, np.array(err))
    print(f"{disc.scheme}/{disc.limiter}: L1 errors {err}, fitted order {order:.3f}")
    assert lo <= order <= hi


def gaussian_moments(g, phi):
    X, Y = g.mesh()
    w = phi * g.cell_area
    m = np.array([np.sum(w * X), np.sum(w * Y)])
    dx, dy = X - m[0], Y - m[1]
    C = np.array([[np.sum(w * dx * dx), np.sum(w * dx * dy)],
                  [np.sum(w * dx * dy), np.sum(w * dy * dy)]])
    return m, C


def test_rigid_rotation_returns_rotated_gaussian():
    disc = Discretization("muscl", "vanleer", "ssprk2")
    errs = []
    omega = 2 * np.pi / 12.0  # one turn in 12 h
    T = 3.0  # a quarter turn
    for n in (64, 128):
        g = Grid(n, n, 90.0, 90.0)
        c = np.array(g.centre)
        p = TransportProblem(g, T / 6, 6, omega * 45 * np.sqrt(2), discretization=disc)
        X, Y = g.mesh()
        u = np.zeros(p.control_shape)
        u[:, 0], u[:, 1] = -omega * (Y - c[1]), omega * (X - c[0])
        m0 = np.array([65.0, 45.0])
        phi = p.forward(g.gaussian(m0, 36.0), u)
        th = omega * T
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        exact = g.gaussian(c + rot @ (m0 - c), 36.0)
        errs.append(np.sum(np.abs(phi[-1] - exact)) * g.cell_area)
        m, _ = gaussian_moments(g, phi[-1])
        assert np.linalg.norm(m - (c + rot @ (m0 - c))) < 0.05 * 6.0
    assert errs[1] < 0.5 * errs[0]
    assert errs[1] < 0.05


def test_contraction_keeps_gaussian():
    """v = -a (x - c): mean c + e^{-at}(m0 - c), covariance e^{-2at} Sigma0."""
    a, T = 0.1, 4.0
    disc = Discretization("muscl", "vanleer", "ssprk2")
    errs = []
    for n in (64, 128):
        g = Grid(n, n, 90.0, 82.51)
        c = np.array(g.centre)
        p = TransportProblem(g, T / 8, 8, a * 45.0, discretization=disc)
        X, Y = g.mesh()
        u = np.zeros(p.control_shape)
        u[:, 0], u[:, 1] = -a * (X - c[0]), -a * (Y - c[1])
        m0 = np.array([30.0, 50.0])
        S0 = np.diag([90.0, 60.0])
        phi = p.forward(g.gaussian(m0, S0), u)
        m_ex = c + np.exp(-a * T) * (m0 - c)
        S_ex = np.exp(-2 * a * T) * S0
        m, C = gaussian_moments(g, phi[-1])
        errs.append(np.sum(np.abs(phi[-1] - g.gaussian(m_ex, S_ex))) * g.cell_area)
        assert np.linalg.norm(m - m_ex) < 0.1
        # numerical diffusion adds O(dx) variance; tolerance is a fraction of a cell^2
        assert np.max(np.abs(C - S_ex)) < 0.5 * g.dx**2
    assert errs[1] < 0.5 * errs[0]


# --------------------------------------------------------------- kernel twins


def random_step_inputs(rng, ny=23, nx=29):
    phi = rng.random((ny, nx))
    ax = rng.standard_normal((ny, nx + 1))
    ay = rng.standard_normal((ny + 1, nx))
    return phi, ax, ay


@pytest.mark.parametrize("par", [False, True], ids=["serial", "parallel"])
@pytest.mark.parametrize("scheme,limiter", [(0, 0), (1, 0), (1, 1)])
def test_numba_step_matches_numpy_twin(rng, scheme, limiter, par):
    phi, ax, ay = random_step_inputs(rng)
    out = np.empty_like(phi)
    if scheme == 0:
        if par:
            kt.donor_step_parallel(phi, ax, ay, 0.1, 0.07, out, None)
        else:
            kt.donor_step(phi, ax, ay, 0.1, 0.07, out)
    else:
        if par:
            kt.muscl_step_parallel(phi, ax, ay, 0.1, 0.07, limiter, out, None)
        else:
            kt.muscl_step(phi, ax, ay, 0.1, 0.07, limiter, out)
    ref = R.euler_step(phi, ax, ay, 0.1, 0.07, scheme, limiter)
    assert np.max(np.abs(out - ref)) <= 1e-14 * np.max(np.abs(ref))


@pytest.mark.parametrize("par", [False, True], ids=["serial", "parallel"])
@pytest.mark.parametrize("scheme,limiter,frozen", [(0, 0, False), (1, 0, False), (1, 1, False),
                                                   (1, 1, True)])
def test_numba_adjoint_matches_numpy_twin(rng, scheme, limiter, frozen, par):
    phi, ax, ay = random_step_inputs(rng)
    lam = rng.standard_normal(phi.shape)
    pb = np.empty_like(phi)
    axb = np.zeros_like(ax)
    ayb = np.zeros_like(ay)
    if scheme == 0:
        f = kt.donor_step_adjoint_parallel if par else kt.donor_step_adjoint
        f(phi, ax, ay, lam, 0.1, 0.07, pb, axb, ayb, None, 1.0, False)
    else:
        f = kt.muscl_step_adjoint_parallel if par else kt.muscl_step_adjoint
        f(phi, ax, ay, lam, 0.1, 0.07, limiter, frozen, pb, axb, ayb, np.empty((0, 0)), 1.0,
          False)
    rpb, raxb, rayb = R.euler_step_adjoint(phi, ax, ay, lam, 0.1, 0.07, scheme, limiter, frozen)
    for a, b in ((pb, rpb), (axb, raxb), (ayb, rayb)):
        assert np.max(np.abs(a - b)) <= 1e-14 * np.max(np.abs(b))


@pytest.mark.parametrize("stepper", [0, 1], ids=["euler", "ssprk2"])
@pytest.mark.parametrize("threaded", [False, True], ids=["serial", "threaded"])
def test_interval_driver_matches_numpy_twin(rng, stepper, threaded):
    phi, ax, ay = random_step_inputs(rng)
    ax *= 0.5
    ay *= 0.5
    run = kt.advance_threaded if threaded else kt.advance
    out = np.empty_like(phi)
    store = np.empty((3,) + phi.shape)
    stages = np.full((3,) + phi.shape, np.nan)
    run(phi, ax, ay, 0.1, 0.07, 3, 1, 1, stepper, out, store, stages)
    ref = phi
    for s in range(3):
        assert np.max(np.abs(store[s] - ref)) <= 1e-14 * np.max(np.abs(ref))
        if stepper == kt.SSPRK2:  # the kept stage is the Euler step of the substep's start
            stage = R.euler_step(ref, ax, ay, 0.1, 0.07, 1, 1)
            assert np.max(np.abs(stages[s] - stage)) <= 1e-14 * np.max(np.abs(stage))
        ref = R.substep(ref, ax, ay, 0.1, 0.07, 1, 1, stepper)
    assert np.max(np.abs(out - ref)) <= 1e-14 * np.max(np.abs(ref))
    if stepper == kt.EULER:
        assert np.all(np.isnan(stages))  # Euler has no stages to keep
    # without a store the driver ping-pongs through scratch: the same numbers
    out2 = np.empty_like(phi)
    empty = np.empty((0,) + phi.shape)
    run(phi, ax, ay, 0.1, 0.07, 3, 1, 1, stepper, out2, empty, empty)
    assert np.array_equal(out, out2)


@pytest.mark.parametrize("scheme,stepper", [(0, 0), (1, 1)], ids=["donor-euler", "muscl-ssprk2"])
@pytest.mark.parametrize("threaded", [False, True], ids=["serial", "threaded"])
def test_fresh_face_cotangents_equal_accumulating_into_zeros(rng, scheme, stepper, threaded):
    """``fresh`` overwrites the interior face cotangents: as if they had been zeroed."""
    phi, ax, ay = random_step_inputs(rng)
    ax *= 0.5
    ay *= 0.5
    lam, src = rng.standard_normal(phi.shape), rng.standard_normal(phi.shape)
    store = np.empty((3,) + phi.shape)
    fwd = kt.advance_threaded if threaded else kt.advance
    bwd = kt.advance_adjoint_threaded if threaded else kt.advance_adjoint
    no_stages = np.empty((0,) + phi.shape)
    fwd(phi, ax, ay, 0.1, 0.07, 3, scheme, 1, stepper, np.empty_like(phi), store, no_stages)
    outs = []
    for fresh in (False, True):
        axb = np.zeros_like(ax) if not fresh else rng.standard_normal(ax.shape)
        ayb = np.zeros_like(ay) if not fresh else rng.standard_normal(ay.shape)
        lam0 = np.empty_like(phi)
        bwd(store, ax, ay, lam, 0.1, 0.07, scheme, 1, stepper, False, lam0, axb, ayb, no_stages,
            src, fresh, True)
        outs.append((lam0, axb[:, 1:-1], ayb[1:-1]))
    for a, b in zip(*outs, strict=True):
        assert np.array_equal(a, b)


@pytest.mark.parametrize("par", [False, True], ids=["serial", "parallel"])
def test_fused_donor_adjoint_equals_its_three_passes(rng, par):
    """Faces, pull-back and faces' transpose fused in one pass: the same numbers, bit for bit."""
    ny, nx = 23, 29
    phi, lam, src = rng.random((ny, nx)), rng.standard_normal((ny, nx)), rng.random((ny, nx))
    u = rng.standard_normal((2, ny, nx))
    ax, ay = np.empty((ny, nx + 1)), np.empty((ny + 1, nx))
    kt.faces_from_cells(u, np.empty((0, 0, 0)), ax, ay)
    pb, axb, ayb, ub = (np.empty_like(phi), np.empty_like(ax), np.empty_like(ay),
                        np.empty_like(u))
    kt.donor_step_adjoint(phi, ax, ay, lam, 0.1, 0.07, pb, axb, ayb, src, 1.0, True)
    kt.faces_from_cells_adjoint(axb, ayb, ub, 0.5)
    lam_out, ub2 = np.empty_like(phi), np.empty_like(u)
    f = kt.donor_step_adjoint_cells_parallel if par else kt.donor_step_adjoint_cells
    total = f(phi, u, lam, 0.1, 0.07, lam_out, ub2, src)
    assert np.array_equal(lam_out, pb) and np.array_equal(ub2, ub)
    assert total == pytest.approx(ub.sum(), rel=1e-12)
    lam[3, 4] = np.nan  # the checksum reports a NaN in the costate
    assert not np.isfinite(f(phi, u, lam, 0.1, 0.07, lam_out, ub2, src))


@pytest.mark.parametrize("par", [False, True], ids=["serial", "threaded"])
@pytest.mark.parametrize("nsub", [1, 3])
def test_rk2_adjoint_unhalved_face_cotangents(rng, par, nsub):
    """SSP-RK2 transpose: ``halve=False`` leaves exactly twice the face cotangents, which the
    face transpose at weight 1/4 maps to the same u_bar, bit for bit; with a source the
    costate is the one without it plus the source."""
    ny, nx = 23, 29
    phi0, lam, src = rng.random((ny, nx)), rng.standard_normal((ny, nx)), rng.random((ny, nx))
    u = rng.standard_normal((2, ny, nx))
    ax, ay = np.empty((ny, nx + 1)), np.empty((ny + 1, nx))
    kt.faces_from_cells(u, np.empty((0, 0, 0)), ax, ay)
    fwd = kt.advance_threaded if par else kt.advance
    bwd = kt.advance_adjoint_threaded if par else kt.advance_adjoint
    store = np.empty((nsub, ny, nx))
    no_stages = np.empty((0, ny, nx))
    fwd(phi0, ax, ay, 0.1, 0.07, nsub, kt.MUSCL, kt.VANLEER, kt.SSPRK2, np.empty_like(phi0),
        store, no_stages)

    def pull(source, halve):
        out, bx, by = np.empty_like(lam), np.zeros_like(ax), np.zeros_like(ay)
        bwd(store, ax, ay, lam, 0.1, 0.07, kt.MUSCL, kt.VANLEER, kt.SSPRK2, False, out, bx, by,
            no_stages, source, True, halve)
        return out, bx, by

    out, bx, by = pull(np.empty((0, 0)), True)
    out_s, bx2, by2 = pull(src, False)
    assert np.array_equal(out_s, out + src)
    assert np.array_equal(bx2[:, 1:-1], 2.0 * bx[:, 1:-1])
    assert np.array_equal(by2[1:-1], 2.0 * by[1:-1])
    ub, ub2 = np.empty_like(u), np.empty_like(u)
    kt.faces_from_cells_adjoint(bx, by, ub, 0.5)
    kt.faces_from_cells_adjoint(bx2, by2, ub2, 0.25)
    assert np.array_equal(ub2, ub)


def test_face_kernel_matches_cell_to_face(rng):
    u = rng.standard_normal((2, 7, 9))
    w = rng.standard_normal((2, 7, 9))
    ax, ay = np.empty((7, 10)), np.empty((8, 9))
    kt.faces_from_cells(u, w, ax, ay)
    rx, ry = cell_to_face(u + w)
    assert np.max(np.abs(ax - rx)) <= 1e-15 and np.max(np.abs(ay - ry)) <= 1e-15
    bx, by = rng.standard_normal(ax.shape), rng.standard_normal(ay.shape)
    ub = np.empty_like(u)
    kt.faces_from_cells_adjoint(bx, by, ub, 0.5)
    assert np.max(np.abs(ub - cell_to_face_adjoint(bx, by))) <= 1e-15


def test_stream_kernel_matches_numpy(rng, monkeypatch):
    """The bandwidth probe of the benchmarks computes what its NumPy twin does."""
    # imported by name from the benchmarks folder: Numba's cache of the threaded kernel
    # reloads it through its module, which must therefore be importable
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    monkeypatch.delitem(sys.modules, "stream", raising=False)
    stream = importlib.import_module("stream")
    a, b, c = (rng.random((9, 11)) for _ in range(3))
    ref = np.empty_like(a)
    stream.stream_3in_1out_numpy(a, b, c, ref)
    for kernel in (stream.stream_3in_1out, stream.stream_3in_1out_parallel):
        out = np.empty_like(a)
        kernel(a, b, c, out)
        assert np.array_equal(out, ref)


def test_cell_to_face_transpose(rng):
    u = rng.standard_normal((3, 2, 7, 9))
    ax, ay = cell_to_face(u)
    bx, by = rng.standard_normal(ax.shape), rng.standard_normal(ay.shape)
    lhs = np.sum(ax * bx) + np.sum(ay * by)
    rhs = np.sum(u * cell_to_face_adjoint(bx, by))
    assert abs(lhs - rhs) <= 1e-13 * abs(lhs)
    assert np.all(ax[..., [0, -1]] == 0) and np.all(ay[..., [0, -1], :] == 0)


# ------------------------------------------------------------------ validation


@pytest.fixture
def problem():
    return TransportProblem(Grid(8, 6, 10.0, 9.0), 0.5, 2, 2.0)


def test_rejects_negative_density(problem):
    phi0 = problem.grid.uniform()
    phi0[0, 0] = -1e-3
    with pytest.raises(ValidationError, match=r"negative values .* must be >= 0"):
        problem.forward(phi0)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_rejects_nonfinite_density(problem, bad):
    phi0 = problem.grid.uniform()
    phi0[1, 1] = bad
    with pytest.raises(ValidationError, match="NaN or inf"):
        problem.forward(phi0)


def test_rejects_unnormalised_density(problem):
    with pytest.raises(ValidationError, match=r"integrates to 2.*normalise it with grid.normalize"):
        problem.forward(2 * problem.grid.uniform())


def test_rejects_wrong_shape(problem):
    with pytest.raises(ShapeError, match=r"shape \(6, 7\), expected \(6, 8\)"):
        problem.forward(np.ones((6, 7)))
    with pytest.raises(ShapeError, match=r"expected \(K, 2, ny, nx\)"):
        problem.forward(problem.grid.uniform(), np.zeros((2, 2, 6, 7)))


def test_rejects_wrong_dtype(problem):
    with pytest.raises(ShapeError, match="dtype"):
        problem.forward(np.full(problem.grid.shape, "a"))


def test_rejects_control_above_bound(problem):
    u = np.full(problem.control_shape, 3.0)
    with pytest.raises(CFLError, match=r"above the speed bound u_max = 2 km/h"):
        problem.forward(problem.grid.uniform(), u)


def test_rejects_cfl_violation():
    g = Grid(8, 6, 10.0, 9.0)
    p = TransportProblem(g, 0.5, 2, 2.0)
    ax = np.full((6, 9), 40.0)
    ay = np.zeros((7, 8))
    with pytest.raises(CFLError, match=r"CFL .* exceeds 1 for donor; use at least \d+ substeps"):
        p.check_cfl(ax, ay)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"scheme": "weno"}, r"unknown scheme 'weno': allowed values are \['donor', 'muscl'\]"),
        ({"limiter": "vanler"}, r"unknown limiter 'vanler'.*did you mean 'vanleer'"),
        ({"stepper": "rk4"}, r"unknown stepper 'rk4'"),
        ({"cfl": 1.5}, r"cfl=1.5 .* must lie in \(0, 1\]"),
    ],
)
def test_discretization_errors(kwargs, match):
    with pytest.raises(ValidationError, match=match):
        Discretization(**kwargs)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"speed_bound": 0.0}, r"u_max=0.0 km/h must be positive"),
        ({"speed_bound": -1.0}, r"u_max=-1.0 km/h must be positive"),
        ({"interval": 0.0}, r"interval Dt=0.0 h must be positive"),
        ({"n_intervals": 0}, r"n_intervals=0 must be at least 1"),
        ({"drift": np.zeros((3, 6, 8))}, r"drift has shape \(3, 6, 8\)"),
    ],
)
def test_problem_errors(kwargs, match):
    base = {"grid": Grid(8, 6, 10.0, 9.0), "interval": 0.5, "n_intervals": 2,
            "speed_bound": 2.0}
    base.update(kwargs)
    with pytest.raises(ValidationError, match=match):
        TransportProblem(**base)


@pytest.mark.parametrize(
    "args,match",
    [
        ((1, 5, 1.0, 1.0), r"nx=1 is too small.*at least 2 cells"),
        ((0, 5, 1.0, 1.0), r"nx=0 is too small"),
        ((5, 5, -1.0, 1.0), r"Lx=-1.0 km must be positive"),
        ((5.5, 5, 1.0, 1.0), r"nx=5.5 must be an integer"),
    ],
)
def test_grid_errors(args, match):
    with pytest.raises(ValidationError, match=match):
        Grid(*args)


def test_drift_adds_to_transport_and_substeps():
    g = Grid(16, 16, 10.0, 10.0)
    w = np.zeros((2,) + g.shape)
    w[0] = 1.0
    p = TransportProblem(g, 1.0, 2, 1.0, drift=w)
    p0 = TransportProblem(g, 1.0, 2, 1.0)
    assert p.substeps >= 2 * p0.substeps - 1
    phi0 = g.gaussian((4.0, 5.0), 1.0)
    # drift w plus control -w is no motion at all
    u = np.zeros(p.control_shape)
    u[:, 0] = -1.0
    assert np.allclose(p.forward(phi0, u)[-1], phi0, atol=1e-14)


@pytest.mark.parametrize("limiter", [0, 1])
@pytest.mark.parametrize("frozen", [False, True])
def test_limiters_finite_in_denormal_tails(limiter, frozen):
    """Differences of ~1e-320 must not give 0/0 or 1/denormal in the limiter derivatives."""
    n = 12
    phi = 1e-300 * np.exp(-40.0 * np.arange(n))[None, :] * np.ones((n, 1))  # down to denormals
    phi[6, 6] = 1.0
    rng = np.random.default_rng(1)
    ax, ay = rng.standard_normal((n, n + 1)), rng.standard_normal((n + 1, n))
    lam = rng.standard_normal((n, n))
    pb, axb, ayb = np.empty_like(phi), np.zeros_like(ax), np.zeros_like(ay)
    kt.muscl_step_adjoint(phi, ax, ay, lam, 0.1, 0.1, limiter, frozen, pb, axb, ayb,
                          np.empty((0, 0)), 1.0, False)
    assert np.isfinite(pb).all() and np.isfinite(axb).all() and np.isfinite(ayb).all()
    with np.errstate(invalid="raise", divide="raise", over="raise"):
        rpb, raxb, rayb = R.euler_step_adjoint(phi, ax, ay, lam, 0.1, 0.1, 1, limiter, frozen)
    assert np.max(np.abs(pb - rpb)) <= 1e-14 * np.max(np.abs(rpb))


_SIGNATURES_SCRIPT = """
import dataclasses, json
import numpy as np
from adjointdoc import verification
from adjointdoc._kernels import effort as ke, transport as kt
from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.costate import continuous_gradient
from adjointdoc.doc import doc_functional
from adjointdoc.scenario import Scenario
from adjointdoc.transport import TransportProblem

verification.dot_test()  # every registered pair, serial and threaded
sc = Scenario.quick()
J = doc_functional(sc)
for parallel in (False, True):  # the solver's gradient, both kinds of kernels
    d = dataclasses.replace(sc.discretization, parallel=parallel)
    p = TransportProblem(sc.grid, sc.interval_hours, sc.n_intervals, sc.u_max_kmh,
                         discretization=d)
    u = np.full(p.control_shape, 0.01)
    ReducedFunctional(p, J.phi0, J.objective).value_and_derivative(u)
continuous_gradient(p, J.phi0, u, J.objective)  # serial kernels whatever the problem's flag
# the public kernels only: a compiled helper they call shows no signature of its own
# when they come from the on-disk cache, so its count would not mean anything
kernels = {"advance": kt, "advance_adjoint": kt, "muscl_step_adjoint": kt,
           "muscl_step_adjoint_parallel": kt, "faces_from_cells_adjoint": kt,
           "effort_path": ke, "effort_path_parallel": ke}
print(json.dumps({n: len(getattr(m, n).signatures) for n, m in kernels.items()}))
"""


def test_the_large_kernels_compile_one_signature():
    """The solver, the dot-test registry and the costate call each large kernel with one
    signature: another (an omitted default, None for an array) would compile it again,
    tens of seconds on a first run. In a fresh process, so that no other test's calls count."""
    import json
    import subprocess

    res = subprocess.run([sys.executable, "-c", _SIGNATURES_SCRIPT], capture_output=True,
                         text=True, timeout=900)
    assert res.returncode == 0, res.stderr
    counts = json.loads(res.stdout.strip().splitlines()[-1])
    assert counts == dict.fromkeys(counts, 1)
