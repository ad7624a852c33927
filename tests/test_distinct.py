"""The distinct-sensor coverage: each sensor counted once, however it moves."""

from __future__ import annotations

import naive
import numpy as np
import pytest
from conftest import random_path, short_window_scenario

from adjointdoc._kernels import codes
from adjointdoc._kernels import detection as kd
from adjointdoc.detection import (
    TargetModel,
    TrackDetectionObjective,
    coverage,
    probability,
    probability_and_derivative,
)
from adjointdoc.detection.kernels import front_kernels, piece_kernels
from adjointdoc.errors import ConfigError, ShapeError, ValidationError
from adjointdoc.pairs import PAIRS
from adjointdoc.scenario import Scenario
from adjointdoc.transport import Discretization, TransportProblem

SCHEMES = [("donor", "minmod"), ("muscl", "minmod"), ("muscl", "vanleer")]


@pytest.fixture(scope="module")
def small():
    sc = short_window_scenario()
    return sc, TargetModel.from_scenario(sc), sc.grid


# ------------------------------------------------------------------ kernels
def test_front_kernels_split_the_papers_pieces(small):
    """The crossing rectangles and the two caps re-cut the paper's pieces, exactly."""
    sc, model, g = small
    M = model.window_intervals
    for j in range(model.heading.size):
        for v in range(model.speed.size):
            P, origin = piece_kernels(model, g, j, v)
            K, origin_front = front_kernels(model, g, j, v)
            assert origin == origin_front and K.shape == (M + 3, *P.shape[1:])
            np.testing.assert_array_equal(P[0], K[0] + K[M])
            np.testing.assert_array_equal(P[M - 1], K[M - 1] + K[M + 1])
            np.testing.assert_array_equal(K[M + 2], K[:M].sum(axis=0))
            assert K[M].sum() > 0 and K[M + 1].sum() > 0  # half disks behind and ahead


@pytest.mark.parametrize("scheme,limiter", SCHEMES)
def test_fft_coverage_equals_the_loop_twin(small, rng, scheme, limiter):
    sc, model, g = small
    phi, vel = random_path(rng, sc)
    disc = Discretization(scheme, limiter)
    fast = coverage(phi, model, g, velocity=vel, discretization=disc)
    slow = naive.distinct_coverage(phi, vel, model, g, scheme, limiter)
    np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=1e-14 * np.abs(slow).max())


@pytest.mark.parametrize("form", ["poisson", "binomial"])
def test_a_density_at_rest_scores_as_the_piece_sum(small, rng, form):
    """Zero velocity: the same coverage and P_t as the paper's piece sum, to round-off."""
    sc, model, g = small
    phi = g.normalize(g.gaussian((12.0, 14.0), 20.0) + 0.3 * g.gaussian((22.0, 8.0), 6.0))
    path = np.repeat(phi[None], sc.n_intervals + 1, axis=0)
    rest = np.zeros((sc.n_intervals, 2, *g.shape))
    pieces = coverage(path, model, g, coverage_model="piece_sum")
    distinct = coverage(path, model, g, velocity=rest)
    np.testing.assert_allclose(distinct, pieces, rtol=1e-12, atol=1e-15)
    P = probability(path, model, g, form, coverage_model="piece_sum")
    assert probability(path, model, g, form, velocity=rest) == pytest.approx(P, rel=1e-12)
    # a static density without a velocity is at rest under either model
    assert probability(phi, model, g, form) == pytest.approx(P, rel=1e-12)


def travelling_blob(nx: int):
    """A blob that moves east exactly with the target of heading 0 and the one speed node."""
    V, r, dt = 6.0, 3.0, 0.5
    sc = Scenario(Lx=40.0, Ly=24.0, nx=nx, ny=nx * 24 // 40, horizon_hours=1.0,
                  interval_minutes=60 * dt, window_hours=1.0, sensor_range_km=r,
                  speed_min_kmh=V, speed_max_kmh=V, n_headings=2, n_speeds=1,
                  kernel_supersample=6, n_agents=20, gamma=3, heading_kappa=0.0)
    g = sc.grid
    phi = np.stack([g.gaussian((12.0 + V * dt * k, 12.0), 6.0) for k in range(3)])
    vel = np.zeros((2, 2, *g.shape))
    vel[:, 0] = V
    return sc, TargetModel.from_scenario(sc), phi, vel


def disk_mass(g, centre, r, sigma2, x0):
    """The Gaussian's mass within r of each x0, by polar quadrature (independent of the grid)."""
    rho, ang = np.meshgrid((np.arange(200) + 0.5) * r / 200, np.arange(256) * 2 * np.pi / 256)
    w = rho * (r / 200) * (2 * np.pi / 256)
    X = x0[:, None, None, 0] + rho * np.cos(ang)
    Y = x0[:, None, None, 1] + rho * np.sin(ang)
    dens = np.exp(-((X - centre[0]) ** 2 + (Y - centre[1]) ** 2) / (2 * sigma2))
    return (dens * w).sum(axis=(1, 2)) / (2 * np.pi * sigma2)


def test_a_density_travelling_with_the_target_counts_only_its_initial_disk():
    """Co-moving sensors: the distinct model counts the mass in the disk at the start.

    The piece sum counts the same sensors once per piece. The remaining
    difference is the discretisation's (the upwind flux reconstruction and the
    rasterised kernels): it falls by more than four when the cells are halved.
    """
    errs = []
    for nx in (40, 80):
        sc, model, phi, vel = travelling_blob(nx)
        g = sc.grid
        X, Y = g.mesh()
        near = ((X - 12.0) ** 2 + (Y - 12.0) ** 2) <= 2.0**2
        x0 = np.stack([X[near], Y[near]], axis=1)
        m0 = disk_mass(g, (12.0, 12.0), 3.0, 6.0, x0)
        c = coverage(phi, model, g, velocity=vel)[0, 0, 0][near]
        pieces = coverage(phi, model, g, coverage_model="piece_sum")[0, 0, 0][near]
        # the over-count: both pieces of the window see the blob (1.8 times on average)
        assert np.all(pieces > 1.4 * m0) and np.mean(pieces / m0) > 1.7
        errs.append(np.abs(c / m0 - 1).max())
    assert errs[0] < 0.03
    assert errs[1] < errs[0] / 4


# -------------------------------------------------------------- derivatives
@pytest.mark.parametrize("scheme,limiter", SCHEMES)
@pytest.mark.parametrize("form", ["poisson", "binomial"])
def test_derivatives_in_density_and_velocity_are_exact(small, rng, scheme, limiter, form):
    sc, model, g = small
    phi, vel = random_path(rng, sc)
    disc = Discretization(scheme, limiter)
    P, dphi, dvel = probability_and_derivative(phi, model, g, form, velocity=vel,
                                               discretization=disc)
    hp = rng.standard_normal(phi.shape) * 0.05 * phi.mean()
    hv = rng.standard_normal(vel.shape)
    slope = np.sum(dphi * hp) + np.sum(dvel * hv)
    errs = []
    for e in (1e-3, 1e-4):
        up = probability(phi + e * hp, model, g, form, velocity=vel + e * hv, discretization=disc)
        dn = probability(phi - e * hp, model, g, form, velocity=vel - e * hv, discretization=disc)
        errs.append(abs((up - dn) / (2 * e) - slope))
    assert errs[1] < 1e-7 * abs(slope)
    assert errs[1] < errs[0]


def test_front_pairs_are_transposes():
    rng = np.random.default_rng(5)
    names = [n for n in PAIRS if n.startswith(("front_fields", "correlate_front"))]
    assert len(names) >= 4
    for name in names:
        lhs, rhs = PAIRS[name](rng)
        assert abs(lhs - rhs) <= 1e-12 * abs(lhs), name


def test_serial_and_threaded_front_loops_agree(small, rng):
    sc, model, g = small
    phi, vel = random_path(rng, sc)
    one = probability_and_derivative(phi, model, g, velocity=vel, workers=1)
    two = probability_and_derivative(phi, model, g, velocity=vel, workers=2)
    assert one[0] == pytest.approx(two[0], rel=1e-13)
    for a, b in zip(one[1:], two[1:], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-14 * np.abs(a).max())


def test_objective_depends_on_the_control(small, rng):
    """-P_t of the distinct model has a direct dJ/du; the piece sum's has none."""
    sc, model, g = small
    p = TransportProblem(g, sc.interval_hours, sc.n_intervals, 6.0,
                         discretization=sc.discretization)
    phi, vel = random_path(rng, sc)
    J, dphi, du = TrackDetectionObjective(model).value_and_derivative(phi, vel, p)
    P, ref_phi, ref_v = probability_and_derivative(phi, model, g, velocity=vel,
                                                   discretization=sc.discretization)
    assert J == pytest.approx(-P, rel=1e-14)
    np.testing.assert_allclose(dphi, -ref_phi, rtol=1e-14)
    np.testing.assert_allclose(du, -ref_v, rtol=1e-14)
    paper = TrackDetectionObjective(model, coverage_model="piece_sum")
    assert paper.value_and_derivative(phi, vel, p)[2] is None


# ------------------------------------------------------------------- errors
def test_bad_inputs_are_refused(small, rng):
    sc, model, g = small
    phi, vel = random_path(rng, sc)
    K = sc.n_intervals
    with pytest.raises(ValidationError, match="needs the sensors' velocity"):
        probability(phi, model, g)
    with pytest.raises(ShapeError, match=r"all K \+ 1 = 4 interval boundaries"):
        probability(phi[:K], model, g, velocity=vel)
    with pytest.raises(ShapeError, match=r"velocity has shape \(3, 14, 15\)"):
        probability(phi, model, g, velocity=vel[:, 0])
    bad = vel.copy()
    bad[1, 0, 2, 2] = np.nan
    with pytest.raises(ValidationError, match="velocity has NaN or inf"):
        probability(phi, model, g, velocity=bad)
    with pytest.raises(ConfigError, match=r"unknown coverage model 'distinkt'.*distinct"):
        probability(phi, model, g, velocity=vel, coverage_model="distinkt")
    with pytest.raises(ConfigError, match="unknown coverage_model"):
        short_window_scenario(coverage_model="pieces")
    # the paper's piece sum takes the K interval densities as before
    assert 0 < probability(phi[:K], model, g, coverage_model="piece_sum") < 1


@pytest.mark.parametrize("scheme", [codes.DONOR, codes.MUSCL])
def test_front_fields_count_gathered_sensors_as_at_rest(scheme):
    """Where the face velocities converge on a cell, its own density carries almost no flux.

    The vehicles gathered there cannot move; a cell density times a cell
    velocity would count them as moving at (6 - 4) / 2 = 1 km/h.
    """
    ny, nx = 3, 5
    phi = np.full((2, ny, nx), 0.01)
    phi[:, 1, 2] = 1.0
    vel = np.zeros((1, 2, ny, nx))
    vel[0, 0, :, :2] = 12.0  # faces +6 into the middle cell from the left, -4 from the right
    vel[0, 0, :, 3:] = -8.0
    out = np.empty((6, 1, ny, nx))
    eps = 2.0
    kd.front_fields(phi, vel, scheme, codes.VANLEER, eps, out)
    # the face states are the cells' values (no slope survives the limiter at the peak)
    expect = 0.5 * (naive.upwind_flux(0.01, 1.0, 6.0, eps)
                    + naive.upwind_flux(1.0, 0.01, -4.0, eps))
    assert out[1, 0, 1, 2] == pytest.approx(expect, rel=1e-12)
    assert abs(out[1, 0, 1, 2]) < 0.05 * 1.0 * (6.0 - 4.0) / 2
