"""Tests of the Section IV mixture NLP (adjointdoc.mixture)."""

from __future__ import annotations

import numpy as np
import pytest

from adjointdoc.detection import TargetModel, probability
from adjointdoc.doc import transport_problem
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.mixture import (
    barycentric_velocity,
    initial_mixture,
    knot_matrix,
    mixture_jvp,
    mixture_series,
    mixture_vjp,
    realise_path,
    recover_velocity,
    solve_flyable_mixture,
    solve_mixture,
    transport_residual,
)
from adjointdoc.mixture.nlp import KnotProblem
from adjointdoc.scenario import Scenario, gaussian_mixture, random_mixture_density
from adjointdoc.transport import Discretization, TransportProblem, cell_to_face
from adjointdoc.verification import taylor_test


@pytest.fixture(scope="module")
def small():
    """A reduced scenario: 3 h horizon (K = 18), 30 x 28 grid, coarse quadrature."""
    sc = Scenario(
        nx=30,
        ny=28,
        horizon_hours=3.0,
        window_hours=1.0,
        n_headings=4,
        n_speeds=1,
        kernel_supersample=2,
    )
    return sc, sc.grid, TargetModel.from_scenario(sc)


# ------------------------------------------------------------------ mixture
def test_initial_mixture_is_the_random_baseline(small):
    sc, grid, _ = small
    mu, w = initial_mixture(sc, grid)
    phi = mixture_series(grid, mu[None], w[None], sc.component_sigma_km)[0]
    np.testing.assert_allclose(phi, random_mixture_density(sc, grid), rtol=0, atol=1e-15)
    assert abs(w.sum() - 1) < 1e-15


def test_series_matches_gaussian_mixture_and_has_unit_mass(rng):
    grid = Grid(20, 17, 90.0, 82.51)
    # Means partly outside the region exercise the truncation.
    means = rng.uniform(-10, 100, (3, 5, 2))
    weights = rng.uniform(0, 1, (3, 5))
    phi = mixture_series(grid, means, weights, 9.0)
    for t in range(3):
        ref = gaussian_mixture(grid, means[t], weights[t], 9.0)
        np.testing.assert_allclose(phi[t], ref, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(grid.integrate(phi), 1.0, atol=1e-14)


def test_jvp_vjp_transpose_and_finite_difference(rng):
    grid = Grid(16, 14, 90.0, 82.51)
    M = rng.uniform(-5, 95, (3, 4, 2))
    W = rng.uniform(0.1, 1, (3, 4))
    dM, dW = rng.normal(size=M.shape), rng.normal(size=W.shape)
    G = rng.normal(size=(3, *grid.shape))
    lhs = np.sum(mixture_jvp(grid, M, W, 9.0, dM, dW) * G)
    mb, wb = mixture_vjp(grid, M, W, 9.0, G)
    rhs = np.sum(mb * dM) + np.sum(wb * dW)
    assert abs(lhs - rhs) <= 1e-13 * max(abs(lhs), 1e-30) + 1e-18
    h = 1e-5
    fd = (
        mixture_series(grid, M + h * dM, W + h * dW, 9.0)
        - mixture_series(grid, M - h * dM, W - h * dW, 9.0)
    ) / (2 * h)
    jv = mixture_jvp(grid, M, W, 9.0, dM, dW)
    assert np.abs(fd - jv).max() <= 1e-7 * np.abs(jv).max()


def test_taylor_rate_of_P_t_in_the_knot_variables(small):
    """Full chain: knots -> levels -> truncated mixture -> P_t, rate 2 at a generic point."""
    sc, grid, model = small
    B, _ = knot_matrix(sc.n_intervals, 6)
    mu0, w0 = initial_mixture(sc, grid)
    prob = KnotProblem(grid, model, B, sc.component_sigma_km, mu0, w0)
    rng = np.random.default_rng(3)
    # Move away from the constant start so that every term of the chain is active.
    x = prob.x0() + 0.3 * rng.uniform(-1, 1, prob.x0().size)
    x[prob.n_mu :] = np.abs(x[prob.n_mu :]) + 0.1
    d = rng.uniform(-1, 1, x.size)
    res = taylor_test(prob, x, d, h0=0.05, n=6)
    assert 2.1 >= res.rate >= 1.9, (res.rate, res.remainders)


def test_knot_matrix_interpolates_and_bounds_steps():
    B, levels = knot_matrix(10, 4)
    np.testing.assert_array_equal(levels, [0, 4, 8, 10])
    np.testing.assert_allclose(B.sum(axis=1), 1.0)
    assert B.min() >= 0
    knots = np.array([0.0, 4.0, 6.0, 7.0])
    np.testing.assert_allclose(np.diff(B @ knots), [1, 1, 1, 1, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5])


# ---------------------------------------------------------------------- NLP
@pytest.fixture(scope="module")
def solved(small):
    sc, grid, model = small
    return sc, grid, model, solve_mixture(sc, grid, model, maxiter=25, knot_every=3)


def test_nlp_satisfies_constraints_exactly(solved):
    sc, grid, _, res = solved
    K, z = sc.n_intervals, sc.n_components
    assert res.density.shape == (K + 1, *grid.shape)
    assert res.means.shape == (K + 1, z, 2) and res.weights.shape == (K + 1, z)
    assert np.abs(res.weights.sum(axis=1) - 1).max() <= 1e-10
    assert res.weight_sum_error <= 1e-10
    assert res.weights.min() >= -1e-12
    step = np.linalg.norm(np.diff(res.means, axis=0), axis=2)
    assert step.max() <= sc.u_max_kmh * sc.interval_hours * (1 + 1e-8)
    assert res.displacement_ratio <= 1 + 1e-8
    assert res.means_outside == 0.0
    # The densities are the mixture of the reported parameters, of unit mass.
    ref = mixture_series(grid, res.means, res.weights, sc.component_sigma_km)
    np.testing.assert_allclose(res.density, ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(grid.integrate(res.density), 1.0, atol=1e-13)


def test_nlp_improves_on_the_random_start(solved):
    sc, grid, model, res = solved
    P_random = probability(random_mixture_density(sc, grid), model, grid)
    assert res.P_t_initial == pytest.approx(P_random, rel=1e-12)
    assert res.P_t == pytest.approx(probability(res.density, model, grid,
                                                velocity=res.velocity), rel=1e-12)
    assert res.P_t_piece_sum == pytest.approx(
        probability(res.density[:-1], model, grid, coverage_model="piece_sum"), rel=1e-12)
    assert res.P_t > P_random + 0.01
    np.testing.assert_allclose(res.density[0], random_mixture_density(sc, grid), atol=1e-15)
    assert res.iterations >= 1 and res.message


def test_nlp_reports_transport_residual_and_speeds(solved):
    sc, grid, _, res = solved
    K = sc.n_intervals
    assert res.velocity.shape == (K, 2, *grid.shape)
    assert res.residual_l1.shape == (K,)
    # The Poisson solve realises the path to solver precision (floor effect included).
    assert res.residual_l1.max() < 1e-8
    speed = np.hypot(res.velocity[:, 0], res.velocity[:, 1])
    assert res.max_speed == pytest.approx(speed.max())
    assert 0.0 <= res.fast_mass_fraction.min() <= res.fast_mass_fraction.max() <= 1.0
    assert res.max_speed_bulk <= res.max_speed


# ----------------------------------------------------------------- velocity
def test_velocity_of_a_translating_gaussian():
    """One Gaussian moving at c = (3, -2) km/h far from the walls gives v = c.

    Tolerances: the phi-weighted mean of v within one sigma of the mean is c
    to 1 %, every cell within one sigma to 5 % of |c|; the residual (20) of the
    face velocities is below 1e-8 of the mass, and through the cell-centre
    velocity (``cell_to_face``) below 1e-4.
    """
    grid = Grid(64, 60, 90.0, 82.51)
    dt, K, sigma = 1.0 / 6.0, 4, 9.0
    c = np.array([3.0, -2.0])
    mu = np.array([45.0, 40.0]) + c * dt * np.arange(K + 1)[:, None]
    phi = mixture_series(grid, mu[:, None, :], np.ones((K + 1, 1)), sigma)
    rec = recover_velocity(phi, grid, dt)
    X, Y = grid.mesh()
    for k in range(K):
        near = np.hypot(X - mu[k, 0], Y - mu[k, 1]) < sigma
        wts = phi[k][near] / phi[k][near].sum()
        vbar = [np.sum(wts * rec.velocity[k, i][near]) for i in range(2)]
        np.testing.assert_allclose(vbar, c, rtol=0.01)
        err = np.hypot(rec.velocity[k, 0][near] - c[0], rec.velocity[k, 1][near] - c[1])
        assert err.max() < 0.05 * np.hypot(*c)
    R = transport_residual(phi, rec.face_x, rec.face_y, grid, dt)
    assert (np.abs(R).sum(axis=(1, 2)) * grid.cell_area).max() < 1e-8
    Rc = transport_residual(phi, *cell_to_face(rec.velocity), grid, dt)
    assert (np.abs(Rc).sum(axis=(1, 2)) * grid.cell_area).max() < 1e-4


def test_static_path_has_zero_velocity():
    grid = Grid(12, 10, 90.0, 82.51)
    phi = np.broadcast_to(grid.gaussian((40.0, 30.0), 81.0), (3, *grid.shape))
    rec = recover_velocity(phi, grid, 0.5)
    assert np.abs(rec.velocity).max() < 1e-10


# ------------------------------------------------------------------- errors
def test_bad_inputs_raise_with_messages(small):
    sc, grid, model = small
    mu, w = np.zeros((2, 3, 2)) + 10, np.ones((2, 3))
    with pytest.raises(ShapeError, match=r"expected \(T, z, 2\)"):
        mixture_series(grid, mu[0], w, 9.0)
    with pytest.raises(ShapeError, match=r"weights has shape \(2, 4\); expected \(T, z\)"):
        mixture_series(grid, mu, np.ones((2, 4)), 9.0)
    with pytest.raises(ValidationError, match="weights must be >= 0"):
        mixture_series(grid, mu, -w, 9.0)
    with pytest.raises(ValidationError, match=r"sigma=-1.0 km must be positive"):
        mixture_series(grid, mu, w, -1.0)
    with pytest.raises(ValidationError, match="finite"):
        mixture_series(grid, mu * np.nan, w, 9.0)
    with pytest.raises(ShapeError, match=r"phi_bar has shape"):
        mixture_vjp(grid, mu, w, 9.0, np.zeros((3, *grid.shape)))
    with pytest.raises(ValidationError, match=r"knot_every=0 must be an integer in 1 <= "):
        knot_matrix(10, 0)
    with pytest.raises(ValidationError, match=r"knot_every=11"):
        knot_matrix(10, 11)
    phi = np.broadcast_to(grid.uniform(), (3, *grid.shape))
    with pytest.raises(ValidationError, match=r"floor_rel=0 must lie in 0 < floor_rel < 1"):
        recover_velocity(phi, grid, 0.1, floor_rel=0)
    with pytest.raises(ValidationError, match=r"interval Dt=-1 h"):
        recover_velocity(phi, grid, -1)
    with pytest.raises(ShapeError, match=r"expected \(K \+ 1, ny, nx\) with K >= 1"):
        recover_velocity(phi[:1], grid, 0.1)
    with pytest.raises(ShapeError, match="face velocities have shapes"):
        transport_residual(phi, np.zeros((1, 1)), np.zeros((1, 1)), grid, 0.1)
    with pytest.raises(ValidationError, match=r"maxiter=0 must be an integer >= 1"):
        solve_mixture(sc, grid, model, maxiter=0)
    other = TargetModel.from_scenario(sc.replace(horizon_hours=2.0))
    with pytest.raises(ValidationError, match="model has n_intervals=12 but the scenario has K=18"):
        solve_mixture(sc, grid, other)


# ------------------------------------------------------ barycentric velocity
def _moving_means(rng, K, z, step, lo=20.0, hi=60.0):
    """Means (K + 1, z, 2) starting in [lo, hi]^2, each step of length <= ``step``."""
    mu = np.empty((K + 1, z, 2))
    mu[0] = rng.uniform(lo, hi, (z, 2))
    ang = rng.uniform(0, 2 * np.pi, (K, z))
    r = step * rng.uniform(0.2, 1.0, (K, z))
    mu[1:] = mu[0] + np.cumsum(np.stack([r * np.cos(ang), r * np.sin(ang)], axis=-1), axis=0)
    return mu


def test_barycentric_velocity_is_in_the_disk_and_carries_the_components_momentum(rng):
    """|v| <= max_j |c_j| (a convex combination), and dA sum phi v = sum_j w_j c_j exactly."""
    grid = Grid(30, 28, 90.0, 82.51)
    dt, u_max, K, z = 1 / 6, 6.5, 4, 5
    mu = _moving_means(rng, K, z, u_max * dt, lo=-5.0, hi=95.0)  # some truncated by the walls
    w = np.tile(rng.uniform(0.1, 1.0, z), (K + 1, 1))
    v = barycentric_velocity(grid, mu, w, 9.0, dt)
    assert v.shape == (K, 2, *grid.shape)
    c = np.diff(mu, axis=0) / dt
    assert np.hypot(v[:, 0], v[:, 1]).max() <= np.linalg.norm(c, axis=2).max() * (1 + 1e-12)
    assert np.linalg.norm(c, axis=2).max() <= u_max * (1 + 1e-12)
    phi = mixture_series(grid, mu, w, 9.0)[:K]
    momentum = grid.cell_area * np.sum(phi[:, None] * v, axis=(2, 3))
    wn = w[:K] / w[:K].sum(axis=1, keepdims=True)
    np.testing.assert_allclose(momentum, np.einsum("kj,kjc->kc", wn, c), rtol=1e-12, atol=1e-13)
    # one component: v is its mean's velocity wherever there is mass
    v1 = barycentric_velocity(grid, mu[:, :1], w[:, :1], 9.0, dt)
    np.testing.assert_allclose(v1, np.broadcast_to(c[:, 0, :, None, None], v1.shape),
                               rtol=1e-12, atol=1e-12)


def test_barycentric_velocity_solves_the_continuity_equation(rng):
    """d(phi)/dt (the exact mixture_jvp) equals -div(phi v) to the O(dx^2) of central differences.

    Fixed weights, components far from the walls (no truncation): the mixture
    is transported by v exactly; on a 0.75 km grid (sigma = 9 km) central
    differences of phi v agree to 2 % of the largest rate.
    """
    grid = Grid(120, 110, 90.0, 82.51)
    z = 3
    mu = np.array([[30.0, 35.0], [50.0, 45.0], [42.0, 30.0]])
    c = rng.uniform(-6.5, 6.5, (z, 2)) / np.sqrt(2)
    w = rng.uniform(0.2, 1.0, z)
    dt = 1e-3
    means = np.stack([mu, mu + c * dt])
    weights = np.stack([w, w])
    v = barycentric_velocity(grid, means, weights, 9.0, dt)[0]
    phi = mixture_series(grid, mu[None], w[None], 9.0)[0]
    dphi = mixture_jvp(grid, mu[None], w[None], 9.0, c[None], np.zeros((1, z)))[0]
    Fx, Fy = phi * v[0], phi * v[1]
    div = np.gradient(Fx, grid.dx, axis=1) + np.gradient(Fy, grid.dy, axis=0)
    inner = (slice(2, -2), slice(2, -2))
    assert np.abs(dphi + div)[inner].max() < 0.02 * np.abs(dphi).max()


# ----------------------------------------------------------- the flown path
@pytest.fixture(scope="module")
def flight_problem():
    """A 24 x 22 grid, 4 intervals of 10 min, MUSCL van Leer + SSP-RK2, u_max = 6.5 km/h."""
    grid = Grid(24, 22, 90.0, 82.51)
    disc = Discretization("muscl", "vanleer", "ssprk2")
    return TransportProblem(grid, 1 / 6, 4, 6.5, discretization=disc)


def _two_component_path(problem, rng, jump: bool):
    """A frozen-weight mixture path moving at <= u_max, or one whose weights jump 60 km."""
    K, dt, u = problem.n_intervals, problem.interval, problem.speed_bound
    mu = _moving_means(rng, K, 2, u * dt, lo=25.0, hi=60.0)
    w = np.tile([0.6, 0.4], (K + 1, 1))
    if jump:
        mu[:, 0], mu[:, 1] = [15.0, 40.0], [75.0, 40.0]
        w[K // 2 :] = [0.1, 0.9]  # half the mass of the left component jumps 60 km
    return mu, w, mixture_series(problem.grid, mu, w, 9.0)


def test_realised_path_is_the_transport_of_phi0_on_the_disk(flight_problem, rng):
    problem = flight_problem
    grid, K, u_max = problem.grid, problem.n_intervals, problem.speed_bound
    mu, w, path = _two_component_path(problem, rng, jump=False)
    fl = realise_path(path, problem)
    # the disk holds exactly
    assert np.hypot(fl.velocity[:, 0], fl.velocity[:, 1]).max() <= u_max * (1 + 1e-12)
    # the flown density is the transport of phi_0 by the returned velocity
    again = problem.forward(path[0], fl.velocity)
    np.testing.assert_allclose(fl.density, again, rtol=0, atol=1e-14 * path.max())
    np.testing.assert_allclose(grid.integrate(fl.density), 1.0, rtol=0, atol=1e-13)
    # the reported gap is the flown density's distance to the path
    np.testing.assert_allclose(
        fl.gap_l1, grid.cell_area * np.abs(fl.density - path).sum(axis=(1, 2)), rtol=1e-12)
    assert fl.gap_l1[0] == 0.0
    # a path that moves every component at <= u_max is flown to within 2 % of the mass
    assert fl.gap_l1.max() < 0.02, fl.gap_l1
    assert fl.converged and fl.status == ["converged"] * K, fl.message
    assert np.all(fl.rms_speed <= u_max * (1 + 1e-9))


def test_unrealisable_path_shows_its_gap_but_keeps_the_disk(flight_problem, rng):
    """Mass that jumps 60 km in one interval cannot be flown: the gap says so, the disk holds."""
    problem = flight_problem
    _, _, path = _two_component_path(problem, rng, jump=True)
    fl = realise_path(path, problem, maxiter=60)
    assert np.hypot(fl.velocity[:, 0], fl.velocity[:, 1]).max() <= problem.speed_bound * (
        1 + 1e-12)
    assert fl.gap_l1[problem.n_intervals // 2 :].min() > 0.3  # most of the jumped mass is missing
    np.testing.assert_allclose(fl.density, problem.forward(path[0], fl.velocity), rtol=0,
                               atol=1e-14 * path.max())


# --------------------------------------------------------- flyable mixture
def test_taylor_rate_of_P_t_in_the_frozen_weight_knots(small):
    """The means-only knot problem of the flyable NLP: rate 2 at a generic point."""
    sc, grid, model = small
    B, _ = knot_matrix(sc.n_intervals, 6)
    mu0, w0 = initial_mixture(sc, grid)
    prob = KnotProblem(grid, model, B, sc.component_sigma_km, mu0, w0, free_weights=False)
    assert prob.x0().size == prob.n_mu
    rng = np.random.default_rng(5)
    x = prob.x0() + 0.3 * rng.uniform(-1, 1, prob.n_mu)
    d = rng.uniform(-1, 1, x.size)
    res = taylor_test(prob, x, d, h0=0.05, n=6)
    assert 2.1 >= res.rate >= 1.9, (res.rate, res.remainders)
    np.testing.assert_array_equal(prob.unpack(x)[1], np.tile(w0, (prob.N + 1, 1)))


@pytest.fixture(scope="module")
def flyable():
    """A 1 h horizon (K = 6) on a 24 x 22 grid: NLP levels 12 x 11 and 24 x 22."""
    sc = Scenario(nx=24, ny=22, horizon_hours=1.0, window_hours=0.5, n_headings=4, n_speeds=1,
                  kernel_supersample=2)
    model = TargetModel.from_scenario(sc)
    return sc, sc.grid, model, solve_flyable_mixture(sc, model=model, knot_every=3)


def test_flyable_mixture_satisfies_its_constraints(flyable):
    sc, grid, _, res = flyable
    K, z = sc.n_intervals, sc.n_components
    mu0, w0 = initial_mixture(sc, grid)
    assert res.means.shape == (K + 1, z, 2) and res.path.shape == (K + 1, *grid.shape)
    step = np.linalg.norm(np.diff(res.means, axis=0), axis=2)
    assert step.max() <= sc.u_max_kmh * sc.interval_hours * (1 + 1e-8)
    assert res.displacement_ratio <= 1 + 1e-8 and res.means_outside == 0.0
    # the certificate: the plan's own (barycentric) transport lies in the disk
    assert res.plan_speed_over_bound <= res.displacement_ratio * (1 + 1e-12)
    np.testing.assert_allclose(res.weights, np.tile(w0, (K + 1, 1)), rtol=0, atol=1e-15)
    np.testing.assert_allclose(res.means[0], mu0, rtol=0, atol=1e-12)
    ref = mixture_series(grid, res.means, res.weights, sc.component_sigma_km)
    np.testing.assert_allclose(res.path, ref, rtol=0, atol=1e-14)


def test_flyable_mixture_is_flown_on_the_disk(flyable):
    sc, grid, model, res = flyable
    K, u_max = sc.n_intervals, sc.u_max_kmh
    speed = np.hypot(res.velocity[:, 0], res.velocity[:, 1])
    assert speed.max() <= u_max * (1 + 1e-9)
    assert res.max_speed_over_bound == pytest.approx(speed.max() / u_max, rel=1e-12)
    assert res.fast_mass_fraction_max == 0.0
    # the flown density is the scenario's transport of phi_0 by the returned velocity
    flown = transport_problem(sc).forward(random_mixture_density(sc, grid), res.velocity)
    np.testing.assert_allclose(res.density, flown, rtol=0, atol=1e-14 * flown.max())
    np.testing.assert_allclose(grid.integrate(res.density), 1.0, rtol=0, atol=1e-13)
    assert res.P_t == pytest.approx(probability(res.density, model, grid,
                                                velocity=res.velocity), rel=1e-12)
    carried = barycentric_velocity(grid, res.means, res.weights, sc.component_sigma_km,
                                   sc.interval_hours)
    assert res.P_t_path == pytest.approx(probability(res.path, model, grid, velocity=carried),
                                         rel=1e-12)
    np.testing.assert_allclose(
        res.gap_l1, grid.cell_area * np.abs(res.density - res.path).sum(axis=(1, 2)), rtol=1e-12)
    assert res.gap_l1.max() < 0.02  # the plan is flyable: the flight misplaces < 2 % of the mass
    # the flight keeps what the plan gained over the random start (9 % in this 1 h run)
    assert res.P_t > 1.05 * res.P_t_initial
    assert abs(res.P_t - res.P_t_path) < 0.02 * res.P_t_path
    # the status is honest: converged only when both the NLP and every interval converged
    both = res.nlp_status == "converged" and res.transport_status == ["converged"] * K
    assert (res.status == "converged") == both, res.message
    assert [(lv["nx"], lv["ny"]) for lv in res.levels] == [(12, 11), (24, 22)]
    assert set(res.summary()) >= {"P_t", "gap_l1_max", "max_speed_over_bound", "status"}


def test_flyable_inputs_raise_with_messages(flight_problem, small):
    problem = flight_problem
    grid, K = problem.grid, problem.n_intervals
    path = np.broadcast_to(grid.uniform(), (K + 1, *grid.shape)).copy()
    with pytest.raises(ValidationError, match=r"path_tol=0 must lie in 0 < path_tol < 1"):
        realise_path(path, problem, path_tol=0)
    with pytest.raises(ShapeError, match=r"path has shape \(4, 22, 24\), expected \(5, 22, 24\)"):
        realise_path(path[:-1], problem)
    bad = path.copy()
    bad[2, 0, 0] = -1.0
    with pytest.raises(ValidationError, match=r"path\[2\] has negative values \(min -1\)"):
        realise_path(bad, problem)
    with pytest.raises(ValidationError, match=r"path\[0\] integrates to 2, not 1"):
        realise_path(2 * path, problem)
    bad = path.copy()
    bad[3] *= 1.5
    with pytest.raises(ValidationError, match=r"path\[3\] integrates to 1.5, not 1"):
        realise_path(bad, problem)
    with pytest.raises(ShapeError, match=r"start has shape \(1, 2, 22, 24\), expected"):
        realise_path(path, problem, start=np.zeros((1, 2, *grid.shape)))
    drifting = TransportProblem(grid, 1 / 6, K, 6.5, drift=np.zeros((K, 2, *grid.shape)))
    with pytest.raises(ValidationError, match="needs a static drift"):
        realise_path(path, drifting)
    mu, w = np.full((1, 2, 2), 40.0), np.ones((1, 2))
    with pytest.raises(ShapeError, match=r"needs K \+ 1 >= 2"):
        barycentric_velocity(grid, mu, w, 9.0, 1 / 6)
    with pytest.raises(ValidationError, match=r"interval Dt=-1 h must be positive"):
        barycentric_velocity(grid, np.concatenate([mu, mu]), np.ones((2, 2)), 9.0, -1)
    sc, _, model = small
    with pytest.raises(ValidationError, match=r"window=0 must be an integer >= 1"):
        solve_flyable_mixture(sc, model=model, window=0)
    with pytest.raises(ValidationError, match=r"maxiter=0 must be an integer >= 1"):
        solve_flyable_mixture(sc, model=model, maxiter=0)
    other = TargetModel.from_scenario(sc.replace(horizon_hours=2.0))
    with pytest.raises(ValidationError, match="model has n_intervals=12 but the scenario has K=18"):
        solve_flyable_mixture(sc, model=other)
