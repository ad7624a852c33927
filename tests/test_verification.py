"""The Taylor test itself: it must pass exact derivatives at generic points and tell why."""

from __future__ import annotations

import numpy as np
import pytest

from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.battery import ALL_DISCRETIZATIONS, generic_point, generic_taylor_rows
from adjointdoc.errors import ValidationError
from adjointdoc.grid import Grid
from adjointdoc.objectives import TerminalPotential, TrackingTerm
from adjointdoc.transport import Discretization, TransportProblem
from adjointdoc.verification import taylor_test

IDS = [f"{d.scheme}-{d.limiter}-{d.stepper}" for d in ALL_DISCRETIZATIONS]


@pytest.mark.parametrize("disc", ALL_DISCRETIZATIONS, ids=IDS)
def test_exact_derivatives_pass_at_twenty_generic_points(disc):
    # every objective (four transport terms, -P_t of the distinct-sensor coverage, which
    # depends on u directly, and of the paper's piece sum) at 20 random smooth points each
    rows = generic_taylor_rows(points=20, seed=11, discretizations=(disc,))
    assert len(rows) == 6 and any(r["check"].startswith("taylor -P_t ") for r in rows)
    for row in rows:
        assert row["passed"], row


def _potential_problem(disc: Discretization | None = None):
    disc = Discretization("donor") if disc is None else disc
    g = Grid(20, 18, 90.0, 82.51)
    X, Y = g.mesh()
    p = TransportProblem(g, 1 / 6, 4, 6.0, discretization=disc)
    return p, TerminalPotential(((X - 60) ** 2 + (Y - 40) ** 2) / 1000)


@pytest.mark.parametrize("factor", [1.01, 0.99, 1.001])
def test_a_wrong_derivative_is_first_order_at_generic_points(factor):
    p, obj = _potential_problem(Discretization("muscl", "vanleer", "ssprk2"))
    rng = np.random.default_rng(4)
    for _ in range(5):
        phi0, u, d = generic_point(p, rng)
        J = ReducedFunctional(p, phi0, obj)
        r = taylor_test(J.value, u, d, derivative=lambda v, J=J: factor * J.derivative(v))
        assert not r.passed()
        assert r.diagnosis == "first order", (r.diagnosis, r.local_rates)
        assert r.rate < 1.5


def test_crossing_an_upwind_switch_is_diagnosed_not_failed():
    # every x face velocity is 1e-4 u_max and the direction reverses it: steps above
    # h = 1e-4 u_max cross the donor-cell switch at a = 0, smaller ones do not
    p, obj = _potential_problem()
    g = p.grid
    phi0 = g.gaussian((45.0, 40.0), 150.0)
    u = np.zeros(p.control_shape)
    u[:, 0] = 1e-4 * p.speed_bound
    u[:, 1] = 0.3 * p.speed_bound
    d = np.zeros_like(u)
    d[:, 0] = -1.0
    J = ReducedFunctional(p, phi0, obj)
    r = taylor_test(J, u, d, h0=0.05, n=20)
    assert r.diagnosis == "kink crossed", (r.diagnosis, r.local_rates)
    assert r.passed()
    assert 2.1 >= r.rate >= 1.9
    # the switch sits at h = 1e-4 * u_max = 6.5e-4: the regime starts below it
    assert r.kink_h >= 6.5e-4 > r.h[r.used].max()
    assert "crossed a kink" in r.summary()


def test_smooth_point_is_smooth_and_linear_functional_is_exact():
    p, obj = _potential_problem()
    g = p.grid
    rng = np.random.default_rng(0)
    phi0 = g.gaussian((45.0, 40.0), 150.0)
    # one sign per interval and component: no face velocity crosses zero
    u = rng.choice([-1.0, 1.0], (p.n_intervals, 2, 1, 1)) * rng.uniform(
        0.2, 0.6, p.control_shape) * p.speed_bound
    r = taylor_test(ReducedFunctional(p, phi0, obj), u)
    assert r.diagnosis == "smooth" and r.passed()
    # a linear functional of u: every remainder is round-off, the derivative exact
    c = rng.standard_normal(u.shape)
    lin = taylor_test(lambda v: float(np.sum(c * v)), u, derivative=lambda v: c)
    assert lin.diagnosis == "linear" and lin.passed()


def test_taylor_test_rejects_useless_arguments():
    p, obj = _potential_problem()
    J = ReducedFunctional(p, p.grid.uniform(), obj)
    u = np.zeros(p.control_shape)
    with pytest.raises(ValidationError, match="direction is zero everywhere"):
        taylor_test(J, u, np.zeros_like(u))
    with pytest.raises(ValidationError, match="n=2 steps cannot fit a rate"):
        taylor_test(J, u, n=2)
    with pytest.raises(ValidationError, match="must match u"):
        taylor_test(J, u, np.ones(3))
    with pytest.raises(ValidationError, match="NaN or inf"):
        taylor_test(J, u, np.full(u.shape, np.nan))
    with pytest.raises(ValidationError, match="h0=-1"):
        taylor_test(J, u, h0=-1.0)


def test_tracking_generic_point_fixture_is_what_it_claims():
    p, _ = _potential_problem()
    phi0, u, d = generic_point(p, np.random.default_rng(1))
    g = p.grid
    assert abs(g.integrate(phi0) - 1.0) < 1e-12 and phi0.min() >= 0
    assert np.hypot(u[:, 0], u[:, 1]).max() <= 0.9 * p.speed_bound * (1 + 1e-12)
    # generic: the control changes sign in space, so the path meets upwind switches
    assert (u[:, 0] > 0).any() and (u[:, 0] < 0).any()
    assert TrackingTerm(phi0).value(np.repeat(phi0[None], p.n_intervals + 1, 0), u, p) == 0.0
