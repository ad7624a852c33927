"""The initial density as an input: its derivative (the costate at t = 0) and DOC from a
given deployment."""

from __future__ import annotations

import numpy as np
import pytest

from adjointdoc.battery import taylor_point
from adjointdoc.controls import restrict
from adjointdoc.doc import doc_functional, solve_adjoint_doc, solve_static_optimum
from adjointdoc.errors import ValidationError
from adjointdoc.scenario import Scenario
from adjointdoc.verification import taylor_test

DISCS = [("donor", "minmod", "euler"), ("muscl", "minmod", "ssprk2"),
         ("muscl", "vanleer", "ssprk2")]


def small_scenario(**kw) -> Scenario:
    """Three intervals of 30 min, 1 h windows starting every interval; targets outrun sensors."""
    base = dict(Lx=30.0, Ly=27.0, nx=15, ny=14, horizon_hours=1.5, interval_minutes=30.0,
                window_hours=1.0, window_stride_intervals=1, sensor_range_km=3.0,
                speed_min_kmh=8.0, speed_max_kmh=12.0, n_headings=4, n_speeds=2,
                kernel_supersample=3, n_agents=20, gamma=3, heading_kappa=1.0,
                n_components=4, component_sigma_km=4.0, control_effort=1e-4)
    return Scenario(**{**base, **kw})


def _point(sc: Scenario, seed: int):
    """A generic (phi0, u) of the scenario's functional, away from the limiters' kinks."""
    J = doc_functional(sc)
    rng = np.random.default_rng(seed)
    phi0, u = taylor_point(J.problem, rng, J.phi0)
    if sc.scheme == "donor":  # a generic positive density, not the smooth mixture
        phi0 = sc.grid.normalize(rng.random(sc.grid.shape) + 0.5)
    J.set_initial(phi0)
    return J, phi0, u, rng


def _zero_mass(rng, phi0) -> np.ndarray:
    """A relative perturbation phi0 w of zero mass: phi0 + h d stays positive for h < 1/2,
    and a density ramp doubling per cell stays monotone for h < 1/3."""
    d = phi0 * rng.uniform(-1.0, 1.0, phi0.shape)
    return d - phi0 * d.sum() / phi0.sum()


@pytest.mark.parametrize(("scheme", "limiter", "stepper"), DISCS)
def test_initial_derivative_has_taylor_rate_two(scheme, limiter, stepper):
    sc = small_scenario(scheme=scheme, limiter=limiter, stepper=stepper)
    J, phi0, u, rng = _point(sc, seed=len(scheme) + len(limiter) + len(stepper))

    def value(phi):
        J.set_initial(phi)
        return J.value(u)

    def derivative(phi):
        J.set_initial(phi)
        return J.value_and_derivatives(u)[2]

    r = taylor_test(value, phi0, _zero_mass(rng, phi0), derivative=derivative, h0=0.05, n=10)
    assert r.used.sum() >= 5, r.summary()
    assert 2.1 >= r.rate >= 1.9, (r.rate, r.remainders)


def test_initial_derivative_agrees_with_central_differences():
    sc = small_scenario(scheme="donor", limiter="minmod", stepper="euler")
    J, phi0, u, rng = _point(sc, seed=11)
    g = J.value_and_derivatives(u)[2].copy()
    h = 1e-4 * phi0.min()
    for _ in range(6):
        # a mass-preserving pair of cells: the density stays admissible
        i, j = rng.choice(phi0.size, size=2, replace=False)
        d = np.zeros(phi0.size)
        d[i], d[j] = 1.0, -1.0
        d = d.reshape(phi0.shape)
        J.set_initial(phi0 + h * d)
        up = J.value(u)
        J.set_initial(phi0 - h * d)
        down = J.value(u)
        fd = (up - down) / (2 * h)
        exact = g.flat[i] - g.flat[j]
        assert abs(fd - exact) <= 1e-6 * np.abs(g).max(), (fd, exact)
    J.set_initial(phi0)


def test_initial_derivative_is_the_costate_at_the_start_and_leaves_du_alone():
    sc = small_scenario(scheme="muscl", limiter="vanleer", stepper="ssprk2")
    J, phi0, u, _ = _point(sc, seed=3)
    Jv, du, dphi0 = J.value_and_derivatives(u)
    du = du.copy()
    Jw, du_only = J.value_and_derivative(u)
    assert Jv == Jw
    np.testing.assert_array_equal(du, du_only)
    lam0 = J.costate(u)[0] * sc.grid.cell_area
    np.testing.assert_allclose(dphi0, lam0, rtol=1e-12, atol=1e-15 * np.abs(lam0).max())


def test_doc_starts_every_level_from_the_given_density():
    sc = small_scenario(nx=24, ny=22)
    rng = np.random.default_rng(4)
    phi0 = sc.grid.normalize(rng.random(sc.grid.shape) + 0.1)
    seen = []
    res, J = solve_adjoint_doc(sc, phi0=phi0, levels=2, maxiter=3,
                               on_level=lambda i, n, f: seen.append(f.phi0.copy()))
    np.testing.assert_array_equal(J.phi0, phi0)
    coarse = sc.replace(nx=12, ny=11).grid
    np.testing.assert_allclose(seen[0], restrict(phi0, sc.grid, coarse), rtol=1e-14)
    assert abs(coarse.integrate(seen[0]) - 1.0) < 1e-13
    with pytest.raises(ValidationError, match="phi0 integrates to"):
        solve_adjoint_doc(sc, phi0=2 * phi0, levels=1, maxiter=1)
    with pytest.raises(ValidationError, match="phi0"):
        solve_adjoint_doc(sc, phi0=phi0[:-1], levels=1, maxiter=1)


def test_doc_from_the_static_optimum_is_at_least_the_static_optimum():
    # zero control is feasible from that start and holds the static density still,
    # scoring exactly its P_t; a converged descent from it can only do better
    sc = small_scenario()
    static = solve_static_optimum(sc, levels=1)
    assert static.status == "converged"
    J = doc_functional(sc, phi0=static.density)
    zero = J.problem.zero_control()
    assert abs(-J.value(zero) - static.P_t) <= 1e-12
    res, _ = solve_adjoint_doc(sc, phi0=static.density, levels=1, maxiter=100)
    assert res.status == "converged", res.message
    # -J = P_t - effort <= P_t: P_t itself gains at least this much
    assert -res.J >= static.P_t, (-res.J, static.P_t)


def test_time_averaged_plan_is_planned_on_the_average_and_scored_on_the_true_law():
    from adjointdoc.detection import TargetModel, probability
    from adjointdoc.methods import Budget, Case
    from adjointdoc.methods.builtin import doc_time_averaged, time_averaged_model

    sc = small_scenario(heading_turn_deg_per_hour=60.0)  # a heading law that turns
    model = TargetModel.from_scenario(sc)
    avg = time_averaged_model(model)
    assert np.ptp(model.heading_pdf, axis=0).max() > 0.1 * model.heading_pdf.max()
    np.testing.assert_allclose(avg.heading_pdf, np.broadcast_to(
        model.heading_pdf.mean(axis=0), model.heading_pdf.shape), rtol=1e-15)
    res = doc_time_averaged(Case(sc, model, Budget.quick(), options={"levels": 1}))
    assert res.status == "converged", res.message
    true = probability(res.density, model, sc.grid, velocity=res.control)
    planned = probability(res.density, avg, sc.grid, velocity=res.control)
    assert (res.P_t, res.extras["P_t_planned"]) == (true, planned)
    assert abs(true - planned) > 1e-5  # the two laws score the plan differently (round-off: 1e-16)
