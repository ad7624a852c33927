"""Tests of the Section IV mixture NLP (adjointdoc.mixture)."""

from __future__ import annotations

import numpy as np
import pytest

from adjointdoc.detection import TargetModel, probability
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.mixture import (
    initial_mixture,
    knot_matrix,
    mixture_jvp,
    mixture_series,
    mixture_vjp,
    recover_velocity,
    solve_mixture,
    transport_residual,
)
from adjointdoc.mixture.nlp import _KnotProblem
from adjointdoc.scenario import Scenario, gaussian_mixture, random_mixture_density
from adjointdoc.transport import cell_to_face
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
    prob = _KnotProblem(grid, model, B, sc.component_sigma_km, mu0, w0)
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
    assert res.P_t == pytest.approx(probability(res.density[:-1], model, grid), rel=1e-12)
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
