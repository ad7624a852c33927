"""Tests of Monte Carlo track detection on trajectories."""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr
from hypothesis import given, settings
from hypothesis import strategies as st

from adjointdoc.detection import TargetModel, probability
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.montecarlo import (
    closest_approach,
    detect_tracks,
    monte_carlo_probability,
    segment_segment_distance,
)
from adjointdoc.scenario import Scenario
from adjointdoc.transport import TransportProblem


# --------------------------------------------------------------- geometry
def test_segment_distance_analytic_cases():
    assert segment_segment_distance((0, 0), (2, 2), (0, 2), (2, 0)) == 0.0  # crossing
    assert segment_segment_distance((0, 0), (2, 0), (0, 1), (2, 1)) == 1.0  # parallel
    assert segment_segment_distance((0, 0), (1, 0), (3, 0), (5, 0)) == 2.0  # collinear gap
    assert segment_segment_distance((0, 0), (2, 0), (1, 0), (3, 0)) == 0.0  # collinear overlap
    assert segment_segment_distance((0, 0), (2, 0), (1, 1), (1, 3)) == 1.0  # T shape
    assert segment_segment_distance((0, 0), (0, 0), (3, 4), (3, 4)) == 5.0  # two points
    # touching at an endpoint
    assert segment_segment_distance((0, 0), (1, 1), (1, 1), (2, 0)) == 0.0


coord = st.floats(-10, 10, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(coord, min_size=8, max_size=8))
def test_segment_distance_against_dense_sampling(c):
    p0, p1, q0, q1 = np.array(c).reshape(4, 2)
    d = segment_segment_distance(p0, p1, q0, q1)
    s = np.linspace(0, 1, 401)
    P = p0 + s[:, None] * (p1 - p0)
    Q = q0 + s[:, None] * (q1 - q0)
    brute = np.min(np.hypot(P[:, None, 0] - Q[None, :, 0], P[:, None, 1] - Q[None, :, 1]))
    # the sampled minimum is above the exact one by at most half a sample spacing
    h = 0.5 * (np.linalg.norm(p1 - p0) + np.linalg.norm(q1 - q0)) / 400
    assert d <= brute + 1e-9
    assert brute - d <= h + 1e-9
    # the simultaneous-motion closest approach is never closer than the paths
    assert closest_approach(p0, p1, q0, q1) >= d - 1e-12


def test_closest_approach_is_simultaneous():
    # paths cross at the origin, but the second point gets there a full step later
    a = closest_approach((-1, 0), (1, 0), (0, -2), (0, 0))
    assert segment_segment_distance((-1, 0), (1, 0), (0, -2), (0, 0)) == 0.0
    # relative motion: (-1, 2) -> (1, 0), nearest point (0.5, 0.5)
    assert a == pytest.approx(np.sqrt(0.5), rel=1e-14)
    # head-on, meeting at mid-step
    assert closest_approach((-1, 0), (1, 0), (1, 0), (-1, 0)) == 0.0


# -------------------------------------------------------------- detector
def _naive_counts(ax, ay, times, tg, tau, r, n_sub=None):
    """Loop twin of the detector; with ``n_sub`` it samples each step densely instead."""
    T, N = ax.shape
    out = []
    for k in range(tg["t_start"].size):
        ts = tg["t_start"][k]
        te = ts + tau
        vel = tg["speed"][k] * np.array([np.cos(tg["theta"][k]), np.sin(tg["theta"][k])])
        hit = np.zeros(N, bool)
        for m in range(T - 1):
            ta, tb = max(times[m], ts), min(times[m + 1], te)
            if tb < ta:
                continue
            fr = (np.array([ta, tb]) - times[m]) / (times[m + 1] - times[m])
            if n_sub is not None:
                fr = np.linspace(fr[0], fr[1], n_sub)
            tt = times[m] + fr * (times[m + 1] - times[m])
            sx = ax[m][None, :] + fr[:, None] * (ax[m + 1] - ax[m])[None, :]
            sy = ay[m][None, :] + fr[:, None] * (ay[m + 1] - ay[m])[None, :]
            bx = tg["x0"][k, 0] + vel[0] * (tt - ts)
            by = tg["x0"][k, 1] + vel[1] * (tt - ts)
            if n_sub is None:
                d = np.array(
                    [
                        closest_approach((sx[0, j], sy[0, j]), (sx[1, j], sy[1, j]),
                                         (bx[0], by[0]), (bx[1], by[1]))
                        for j in range(N)
                    ]
                )  # fmt: skip
            else:
                d = np.hypot(sx - bx[:, None], sy - by[:, None]).min(axis=0)
            hit |= d <= r
        out.append(hit.sum())
    return np.array(out)


def _random_case(seed, T=25, N=12, n=40):
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.05, 0.15, T))
    ax = 10 + np.cumsum(rng.normal(scale=0.6, size=(T, N)), axis=0)
    ay = 10 + np.cumsum(rng.normal(scale=0.6, size=(T, N)), axis=0)
    tg = {
        "t_start": rng.uniform(times[0] - 0.5, times[-1], n),
        "x0": rng.uniform(0, 20, (n, 2)),
        "theta": rng.uniform(0, 2 * np.pi, n),
        "speed": rng.uniform(2, 15, n),
    }
    return ax, ay, times, tg


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_detector_matches_naive_twin(seed):
    ax, ay, times, tg = _random_case(seed)
    p, se, counts = detect_tracks(ax, ay, times, tg, 0.8, 2.0, 2)
    np.testing.assert_array_equal(counts, _naive_counts(ax, ay, times, tg, 0.8, 2.0))
    assert counts.max() > 0 and p == np.mean(counts >= 2)
    assert se == pytest.approx(np.sqrt(p * (1 - p) / counts.size))
    # dense sampling never finds more detections, and finds them all at a slightly larger r
    dense = _naive_counts(ax, ay, times, tg, 0.8, 2.0, n_sub=60)
    assert np.all(dense <= counts)
    dense_r = _naive_counts(ax, ay, times, tg, 0.8, 2.05, n_sub=60)
    assert np.all(dense_r >= counts)


# ----------------------------------------------------------- unbiasedness
def _scenario(n_agents=50):
    return Scenario(
        Lx=30.0, Ly=27.0, nx=30, ny=27, horizon_hours=1.5, interval_minutes=30.0,
        window_hours=1.0, window_stride_intervals=1, sensor_range_km=3.0, speed_min_kmh=4.0,
        speed_max_kmh=8.0, n_headings=16, n_speeds=4, kernel_supersample=6,
        n_agents=n_agents, gamma=3, heading_kappa=1.0,
    )  # fmt: skip


def test_iid_static_sensors_match_analytic_probability():
    """MC P_t of static sensors drawn iid from phi agrees with ``probability``.

    Each target gets its own sensor draw, so the targets are independent and
    sqrt(p (1 - p) / n) is the right standard error. Static iid sensors make the
    count of detecting sensors exactly Binomial(N, c).
    """
    sc = _scenario()
    model = TargetModel.from_scenario(sc)
    grid = sc.grid
    phi = grid.normalize(grid.gaussian((12.0, 15.0), 30.0) + 0.5 * grid.uniform())
    K = model.n_intervals
    P = probability(np.broadcast_to(phi, (K, *grid.shape)), model, grid, form="binomial",
                    coverage_model="piece_sum")
    rng = np.random.default_rng(5)
    n = 4000
    tg = model.sample(n, rng, region=grid)
    p = (phi * grid.cell_area).ravel()
    p /= p.sum()
    N = model.n_agents
    det = np.zeros(n, bool)
    for k in range(n):
        j, i = np.divmod(rng.choice(p.size, size=N, p=p), grid.nx)
        x = (i + rng.random(N)) * grid.dx
        y = (j + rng.random(N)) * grid.dy
        one = {key: val[k : k + 1] for key, val in tg.items()}
        _, _, c = detect_tracks(
            np.stack([x, x]), np.stack([y, y]), np.array([0.0, sc.horizon_hours]), one,
            model.window_hours, model.sensor_range_km, model.gamma,
        )  # fmt: skip
        det[k] = c[0] >= model.gamma
    p_mc = det.mean()
    se = np.sqrt(p_mc * (1 - p_mc) / n)
    assert 0.2 < P < 0.8  # a comparison with power
    assert abs(p_mc - P) < 3 * se, (p_mc, P, se)


def test_monte_carlo_probability_glue():
    sc = _scenario(n_agents=30)
    model = TargetModel.from_scenario(sc)
    grid = sc.grid
    rng = np.random.default_rng(0)
    t = np.linspace(0, sc.horizon_hours, 19)
    x = np.cumsum(rng.normal(scale=0.3, size=(19, 30)), axis=0) + rng.uniform(0, 30, 30)
    y = np.cumsum(rng.normal(scale=0.3, size=(19, 30)), axis=0) + rng.uniform(0, 27, 30)
    ds = xr.Dataset(
        {"x": (("time", "agent"), x), "y": (("time", "agent"), y)},
        coords={"time": t, "agent": np.arange(30)},
        attrs={"grid": json.dumps(grid.to_dict())},
    )
    out = monte_carlo_probability(ds, model, 500, seed=3)
    tg = model.sample(500, np.random.default_rng(3), region=grid)
    p, se, counts = detect_tracks(x, y, t, tg, 1.0, 3.0, 3)
    assert out["p_hat"] == p and out["stderr"] == se
    np.testing.assert_array_equal(out["counts"], counts)
    assert 0.0 < p < 1.0
    phi = grid.normalize(grid.gaussian((12.0, 15.0), 30.0))
    both = monte_carlo_probability(ds, model, 50, seed=3, density=phi)
    assert both["p_analytic"] == probability(phi, model, grid)
    with pytest.raises(ValidationError, match="model.n_agents=50 differs from the 30 agents"):
        monte_carlo_probability(ds, TargetModel.from_scenario(_scenario()), 10)


def test_detector_validation_messages():
    ax, ay, times, tg = _random_case(0)
    with pytest.raises(ShapeError, match="must be \\(T, N\\)"):
        detect_tracks(ax, ay[:-1], times, tg, 1.0, 1.0, 1)
    with pytest.raises(ValidationError, match="gamma=0 must be an integer >= 1"):
        detect_tracks(ax, ay, times, tg, 1.0, 1.0, 0)
    with pytest.raises(ValidationError, match="sensor_range_km=-1"):
        detect_tracks(ax, ay, times, tg, 1.0, -1.0, 1)
    with pytest.raises(ValidationError, match="targets lacks \\['theta'\\]"):
        detect_tracks(ax, ay, times, {k: v for k, v in tg.items() if k != "theta"}, 1, 1, 1)
    with pytest.raises(ShapeError, match="finite point of shape"):
        segment_segment_distance((0, 0, 0), (1, 1), (0, 1), (1, 0))


# ------------------------------------------------------------- flow paths
@pytest.mark.parametrize("form", ["poisson", "binomial"])
@pytest.mark.parametrize("c", [0.004, 0.03, 0.2])
def test_flow_path_detection_estimate_is_unbiased(form, c):
    """Over k ~ Bin(n, c) detecting agents, the estimate's mean is F(N c) exactly.

    Plugging the fraction k / n into F would be biased by F's curvature: that bias
    is shown to exceed the estimate's error by orders of magnitude.
    """
    from scipy import stats

    from adjointdoc.detection import detection_function
    from adjointdoc.montecarlo import _unbiased_detection

    n, N, gamma = 300, 20, 3
    k = np.arange(n + 1)
    pk = stats.binom.pmf(k, n, c)
    exact = float(detection_function(np.array(c), N, gamma, form)[0])
    mean = float(pk @ _unbiased_detection(k, n, N, gamma, form))
    assert mean == pytest.approx(exact, rel=1e-9, abs=1e-14)
    plug_in = float(pk @ detection_function(k / n, N, gamma, form)[0])
    assert abs(plug_in - exact) > 1e3 * abs(mean - exact)


def drifting_swarm():
    """A density swept east by a shear with a northward drift, and its transport."""
    sc = Scenario(Lx=40.0, Ly=30.0, nx=40, ny=30, horizon_hours=2.0, interval_minutes=20.0,
                  window_hours=1.0, sensor_range_km=3.0, speed_min_kmh=8.0, speed_max_kmh=12.0,
                  n_headings=8, n_speeds=2, kernel_supersample=4, n_agents=20, gamma=2,
                  heading_kappa=2.0)
    g = sc.grid
    p = TransportProblem(g, sc.interval_hours, sc.n_intervals, 6.0,
                         discretization=sc.discretization)
    phi0 = g.normalize(g.gaussian((12.0, 15.0), 20.0) + 0.2 * g.uniform())
    _, Y = g.mesh()
    u = np.zeros(p.control_shape)
    u[:, 0] = 4.0 * np.exp(-(((Y - 15.0) / 10.0) ** 2))
    u[:, 1] = 1.5
    return sc, TargetModel.from_scenario(sc), phi0, u, p.forward(phi0, u)


def test_flow_paths_deliver_what_the_distinct_model_promises():
    """2,000 agents flying the field: the distinct model within 3 standard errors.

    The paper's piece sum, which counts a moving sensor once per piece, promises
    more than the agents deliver, by many standard errors.
    """
    from adjointdoc.montecarlo import flow_path_probability

    sc, model, phi0, u, phi = drifting_swarm()
    fp = flow_path_probability(phi0, u, model, sc.grid, seed=1)
    assert fp["n_agents"] == 2000 and fp["n_targets"] == 20000 and fp["counts"].shape == (20000,)
    assert 0 < fp["stderr"] < 0.005
    distinct = probability(phi, model, sc.grid, velocity=u)
    pieces = probability(phi, model, sc.grid, coverage_model="piece_sum")
    assert abs(distinct - fp["P_t"]) < 3 * fp["stderr"], (distinct, fp)
    assert pieces - fp["P_t"] > 5 * fp["stderr"], (pieces, fp)


def test_flow_path_agents_keep_to_the_region_and_the_field():
    """Agents follow the face velocities: a uniform eastward field moves them east, walls hold."""
    from adjointdoc._kernels import montecarlo as km

    g = Grid(20, 10, 20.0, 10.0)
    K, sub = 3, 10
    ax = np.zeros((K, g.ny, g.nx + 1))
    ay = np.zeros((K, g.ny + 1, g.nx))
    ax[:, :, 1:-1] = 3.0  # interior faces east at 3 km/h, the walls closed
    x = np.array([2.0, 18.9, 10.0])
    y = np.array([5.0, 5.0, 0.1])
    X, Y = np.empty((K * sub + 1, 3)), np.empty((K * sub + 1, 3))
    km.fly_flow(x, y, ax, ay, 1.0, sub, g.dx, g.dy, g.Lx, g.Ly, X, Y)
    assert X[-1, 0] == pytest.approx(2.0 + 3 * 3.0, rel=1e-9)  # inside: exactly the field
    assert np.all(X <= g.Lx) and np.all(X >= 0) and np.all(np.diff(X[:, 1]) >= 0)
    np.testing.assert_allclose(Y, np.broadcast_to(y, Y.shape))


def test_flow_path_refuses_bad_input():
    from adjointdoc.montecarlo import flow_path_probability

    sc, model, phi0, u, _ = drifting_swarm()
    with pytest.raises(ValidationError, match=r"n_agents=500 is too few for N=20 sensors"):
        flow_path_probability(phi0, u, model, sc.grid, n_agents=500)
    with pytest.raises(ShapeError, match=r"velocity must be a finite array of shape"):
        flow_path_probability(phi0, u[:, 0], model, sc.grid)
    with pytest.raises(ValidationError, match="n_targets=0 must be at least 1"):
        flow_path_probability(phi0, u, model, sc.grid, n_targets=0)
