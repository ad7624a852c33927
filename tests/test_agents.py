"""Tests of the vehicle model and the potential-field agents."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import xarray as xr

from adjointdoc._kernels import agents as kern
from adjointdoc.agents import (
    ControllerParams,
    ConvexPolygon,
    Disc,
    agent_kde,
    l1_tracking_error,
    obstacle_distance,
    simulate_agents,
)
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.transport import TransportProblem
from adjointdoc.vehicle import VehicleParams, step_velocity, terminal_speed

GRID = Grid(40, 40, 40.0, 40.0)
PHI = 0.6 * GRID.gaussian((14.0, 15.0), 25.0) + 0.4 * GRID.gaussian((27.0, 26.0), 16.0)
CTRL = ControllerParams(repulsion_length_km=0.15, kde_bandwidth_km=2.0)


# ------------------------------------------------------------------- vehicle
def test_terminal_speed_is_u_max():
    vp = VehicleParams()
    assert terminal_speed(vp, 1.0) == pytest.approx(vp.u_max_kmh, rel=1e-12)
    a1, a2, f_max = vp.rates()
    v = np.zeros((1, 2))
    for _ in range(2000):
        v = step_velocity(v, np.array([[f_max, 0.0]]), 10 / 3600, vp)
    # backward Euler has the exact fixed point of the ODE
    assert v[0, 0] == pytest.approx(vp.u_max_kmh, rel=1e-12)


def test_step_velocity_never_exceeds_u_max():
    vp = VehicleParams(u_max_kmh=7.2)
    rng = np.random.default_rng(3)
    _, _, f_max = vp.rates()
    ang = rng.uniform(0, 2 * np.pi, 5000)
    v = vp.u_max_kmh * np.stack([np.cos(ang), np.sin(ang)], -1) * rng.random((5000, 1))
    f = 50 * f_max * rng.normal(size=(5000, 2))
    for dt in (1 / 3600, 10 / 3600, 0.1, 10.0):
        w = step_velocity(v, f, dt, vp)
        assert np.all(np.linalg.norm(w, axis=-1) <= vp.u_max_kmh)


def test_vehicle_validation_messages():
    with pytest.raises(ValidationError, match="u_max_kmh=-1.*must be positive"):
        VehicleParams(u_max_kmh=-1)
    with pytest.raises(ValidationError, match="without drag"):
        VehicleParams(linear_drag_kg_s=0.0, quadratic_drag_kg_m=0.0)
    with pytest.raises(ValidationError, match="thrust_fraction"):
        terminal_speed(VehicleParams(), 1.5)


# ------------------------------------------------------------ neighbour twin
@pytest.mark.parametrize("n, cut", [(300, 1.0), (1000, 0.4), (50, 7.0)])
def test_cell_list_matches_brute_force(n, cut):
    rng = np.random.default_rng(n)
    x = rng.random(n) * 20.0
    y = rng.random(n) * 13.0
    x[:10] = x[10]  # coincident points and points on cell edges
    y[:10] = y[10]
    x[10:20] = np.round(x[10:20] / cut) * cut
    cs = cut * 1.3
    ncx, ncy = max(1, int(20.0 // cs)), max(1, int(13.0 // cs))
    cap = n * n
    pc = np.empty((cap, 2), np.int64)
    pb = np.empty((cap, 2), np.int64)
    mc = kern.neighbour_pairs_cells(x, y, cs, ncx, ncy, cut, cap, pc)
    mb = kern.neighbour_pairs_brute(x, y, cut, cap, pb)
    assert mc == mb > 0
    sc = pc[:mc][np.lexsort((pc[:mc, 1], pc[:mc, 0]))]
    sb = pb[:mb][np.lexsort((pb[:mb, 1], pb[:mb, 0]))]
    np.testing.assert_array_equal(sc, sb)
    f = [np.empty(n) for _ in range(6)]
    kern.repulsion_cells(x, y, cs, ncx, ncy, 1.3, 0.3, cut, f[0], f[1], f[2])
    kern.repulsion_brute(x, y, 1.3, 0.3, cut, f[3], f[4], f[5])
    # same pairs, different summation order: equal to round-off only
    np.testing.assert_allclose(f[0], f[3], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f[1], f[4], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(f[2], f[5])


# ---------------------------------------------------------------- obstacles
def test_obstacle_signed_distance_analytic():
    sq = ConvexPolygon([(0, 0), (0, 2), (2, 2), (2, 0)])  # clockwise on input
    d = Disc((5.0, 5.0), 1.0)
    x = np.array([1.0, 3.0, 3.0, 1.0, 5.0, 7.0])
    y = np.array([1.0, 1.0, 3.0, 1.5, 5.5, 5.0])
    out = obstacle_distance(x, y, [sq, d])
    np.testing.assert_allclose(out[0, :4], [-1.0, 1.0, math.sqrt(2), -0.5])
    np.testing.assert_allclose(out[1, 4:], [-0.5, 1.0])


def test_polygon_validation():
    with pytest.raises(ValidationError, match="not strictly convex"):
        ConvexPolygon([(0, 0), (2, 0), (1, 0.2), (2, 2), (0, 2)])
    with pytest.raises(ValidationError, match="shape"):
        ConvexPolygon([(0, 0), (1, 1)])


def test_agents_never_enter_obstacles():
    obstacles = (
        Disc((14.0, 15.0), 3.0),  # on the main mode of phi: agents are pulled into it
        ConvexPolygon([(24, 22), (30, 23), (29, 29), (25, 28)], known_from=1.0),
    )
    ds = simulate_agents(
        PHI, np.array([0.0, 3.0]), GRID, 150, CTRL, initial="random", seed=4,
        obstacles=obstacles,
    )  # fmt: skip
    x = ds.agent_x.values.ravel()
    y = ds.agent_y.values.ravel()
    dist = obstacle_distance(x, y, obstacles)
    assert dist.min() > 0.0
    # the pull towards the disc is real: agents crowd its rim
    assert np.sum(dist[0] < 1.0) > 0
    assert json.loads(ds.attrs["obstacles"])[1]["known_from"] == 1.0


def test_obstacle_known_from_gates_the_repulsion():
    # the target sits inside a disc: agents that know the disc hover outside it,
    # agents that never learn of it are stopped on its rim by the hard guard
    g = Grid(30, 30, 30.0, 30.0)
    phi = g.gaussian((15.0, 15.0), 4.0)
    t = np.array([0.0, 2.0])
    dist = {}
    for label, known in (("known", None), ("unknown", 5.0)):
        disc = Disc((15.0, 15.0), 3.0, known_from=known)
        ds = simulate_agents(
            phi, t, g, 20, CTRL, initial="random", seed=1, obstacles=[disc], record_every=10
        )
        d = obstacle_distance(ds.agent_x.values[-1], ds.agent_y.values[-1], [disc])[0]
        dist[label] = (d, ds.attrs["guard_projections"])
    assert dist["known"][1] == 0 and dist["known"][0].min() > 0.3
    assert dist["unknown"][1] > 0
    assert 0.0 < dist["unknown"][0].min() < 0.01


# ------------------------------------------------------------------- safety
def test_crowded_minimum_distance_and_speed_bound():
    # 196 agents start on a 0.6 km lattice at the centre of a narrow target that
    # wants them at ~0.36 km spacing (196 / (2 pi 4 km^2) per km^2 at the peak):
    # the attraction compresses them and repulsion must hold them apart.
    g = Grid(30, 30, 30.0, 30.0)
    phi = g.gaussian((15.0, 15.0), 4.0)
    side = np.arange(-7, 7) * 0.6
    X, Y = np.meshgrid(side, side)
    pos = np.stack([X.ravel(), Y.ravel()], -1)[:196] + 15.0
    ctrl = ControllerParams(repulsion_length_km=0.5, repulsion_strength=2.0, kde_bandwidth_km=1.5)
    vp = VehicleParams(u_max_kmh=6.0)
    ds = simulate_agents(
        phi, np.array([0.0, 2.0]), g, 196, ctrl, vp, initial=pos, record_every=1
    )
    x, y = ds.agent_x.values, ds.agent_y.values
    dmin = np.inf
    for k in range(x.shape[0]):
        d = np.hypot(x[k][:, None] - x[k][None, :], y[k][:, None] - y[k][None, :])
        d[np.diag_indices_from(d)] = np.inf
        dmin = min(dmin, d.min())
    assert dmin > ctrl.repulsion_length_km
    assert ds.attrs["min_neighbour_distance_km"] > ctrl.repulsion_length_km
    # the crowd was compressed: the agents are closer than their starting lattice
    assert dmin < 0.6
    speed = np.hypot(ds.agent_vx.values, ds.agent_vy.values)
    assert speed.max() <= vp.u_max_kmh
    assert ds.attrs["max_water_speed_kmh"] <= vp.u_max_kmh
    # agents did reach full speed, so the bound was exercised
    assert speed.max() > 0.9 * vp.u_max_kmh


def test_time_varying_drift_with_static_target():
    # the current reverses at t = 1 h; a static target must still see both frames
    w = np.zeros((2, 2) + GRID.shape)
    w[0, 0] = 2.0
    w[1, 0] = -2.0
    ds = simulate_agents(
        PHI, np.array([0.0, 1.0, 2.0]), GRID, 30, CTRL, initial="sample", seed=5, drift=w,
        record_every=1,
    )  # fmt: skip
    ux = (np.diff(ds.agent_x.values, axis=0) / ds.attrs["sensor_step_hours"]
          - ds.agent_vx.values[1:])
    # ground minus water velocity is the drift, where no wall clamps the step
    inside = (ds.agent_x.values[1:] > 0.5) & (ds.agent_x.values[1:] < GRID.Lx - 0.5)
    first = np.arange(ux.shape[0]) < 360
    np.testing.assert_allclose(ux[first[:, None] & inside], 2.0, atol=1e-9)
    np.testing.assert_allclose(ux[~first[:, None] & inside], -2.0, atol=1e-9)


def test_speed_bound_with_drift():
    w = np.zeros((2,) + GRID.shape)
    w[0] = 3.0  # a 3 km/h eastward current
    vp = VehicleParams()
    ds = simulate_agents(
        PHI, np.array([0.0, 2.0]), GRID, 100, CTRL, vp, initial="random", seed=2, drift=w,
        record_every=1,
    )  # fmt: skip
    assert np.hypot(ds.agent_vx, ds.agent_vy).max() <= vp.u_max_kmh
    # ground speed exceeds the water speed bound somewhere: the drift is felt
    gx = np.diff(ds.agent_x.values, axis=0) / ds.attrs["sensor_step_hours"]
    assert np.max(gx) > vp.u_max_kmh


# ----------------------------------------------------------------- tracking
def _final_error(n, seed, hours=6.0):
    ds = simulate_agents(
        PHI, np.array([0.0, hours]), GRID, n, CTRL, initial="random", seed=seed,
        record_every=180,
    )  # fmt: skip
    frames = range(ds.sizes["agent_time"])
    return np.array(
        [l1_tracking_error(ds.agent_x[k].values, ds.agent_y[k].values, PHI, GRID, 5)
         for k in frames]
    )


def test_tracking_error_falls_and_decreases_with_n():
    ns = np.array([50, 200, 800])
    curves = np.array([np.mean([_final_error(n, s) for s in (0, 1)], axis=0) for n in ns])
    # falls from the random deployment ...
    assert np.all(curves[:, -1] < 0.5 * curves[:, 0])
    # ... and settles: the last hour changes little
    assert np.all(np.abs(curves[:, -1] - curves[:, -3]) < 0.1)
    settled = curves[:, -3:].mean(axis=1)
    tol = {50: 0.45, 200: 0.25, 800: 0.12}
    for n, e in zip(ns, settled, strict=True):
        assert e < tol[n], (n, e)
    slope = np.polyfit(np.log(ns), np.log(settled), 1)[0]
    # iid samples give about -0.5; the controlled agents do at least as well
    assert slope < -0.4, slope


def test_sample_initialisation_starts_close():
    ds = simulate_agents(
        PHI, np.array([0.0, 0.5]), GRID, 800, CTRL, initial="sample", seed=0, record_every=90
    )
    e0 = l1_tracking_error(ds.agent_x[0].values, ds.agent_y[0].values, PHI, GRID, 5)
    assert e0 < 0.25  # iid from phi: ~0.17 expected
    assert l1_tracking_error(ds.agent_x[-1].values, ds.agent_y[-1].values, PHI, GRID, 5) < e0 + 0.05


def test_time_varying_target_is_followed():
    # the target jumps at t = 3 h; agents must follow the new frame
    phi1 = GRID.gaussian((28.0, 28.0), 16.0)
    series = np.stack([PHI, phi1, phi1])
    ds = simulate_agents(
        series, np.array([0.0, 3.0, 8.0]), GRID, 200, CTRL, initial="sample", seed=1,
        record_every=180,
    )  # fmt: skip
    e = l1_tracking_error(ds.agent_x[-1].values, ds.agent_y[-1].values, phi1, GRID, 5)
    e_old = l1_tracking_error(ds.agent_x[-1].values, ds.agent_y[-1].values, PHI, GRID, 5)
    assert e < 0.3 < e_old


def test_agent_kde_mass_and_centre():
    rng = np.random.default_rng(0)
    x = 20 + rng.normal(size=4000)
    y = 20 + rng.normal(size=4000)
    rho = agent_kde(x, y, GRID, 2.0)
    assert GRID.integrate(rho) == pytest.approx(1.0, abs=1e-12)
    X, Y = GRID.mesh()
    assert np.sum(rho * X) * GRID.cell_area == pytest.approx(20.0, abs=0.1)


# ------------------------------------------------------------------ dataset
def test_dataset_round_trip(tmp_path):
    ds = simulate_agents(PHI, np.array([0.0, 0.25]), GRID, 20, CTRL, seed=0, record_every=9)
    assert ds.agent_x.dims == ("agent_time", "agent")
    assert ds.sizes["agent_time"] == 11
    assert ds.agent_time.attrs["units"] == "h"
    assert json.loads(ds.attrs["controller"])["kde_bandwidth_km"] == 2.0
    assert json.loads(ds.attrs["vehicle"])["u_max_kmh"] == 5.4
    path = tmp_path / "agents.nc"
    ds.to_netcdf(path, engine="netcdf4")
    back = xr.load_dataset(path, engine="netcdf4")
    xr.testing.assert_identical(ds, back)


def test_simulation_validation_messages():
    t = np.array([0.0, 1.0])
    with pytest.raises(ValidationError, match="initial='grid'.*allowed: 'sample'"):
        simulate_agents(PHI, t, GRID, 10, initial="grid")
    with pytest.raises(ValidationError, match="n_agents=0 must be an integer >= 1"):
        simulate_agents(PHI, t, GRID, 0)
    with pytest.raises(ValidationError, match="does not divide the horizon"):
        simulate_agents(PHI, t, GRID, 5, sensor_step_hours=0.3)
    with pytest.raises(ShapeError, match=r"expected \(3, 40, 40\)"):
        simulate_agents(np.stack([PHI, PHI]), np.array([0.0, 1.0, 2.0]), GRID, 5)
    with pytest.raises(ShapeError, match="drift has shape"):
        simulate_agents(PHI, t, GRID, 5, drift=np.zeros((3, 40, 40)))
    with pytest.raises(ValidationError, match="inside an obstacle"):
        simulate_agents(
            PHI, t, GRID, 1, initial=np.array([[5.0, 5.0]]), obstacles=[Disc((5, 5), 1.0)]
        )
    with pytest.raises(ValidationError, match="kde_bandwidth_km=0.*must be positive"):
        ControllerParams(kde_bandwidth_km=0.0)
    with pytest.raises(ValidationError, match="non-negative"):
        simulate_agents(-PHI, t, GRID, 5)


# ---------------------------------------------------------- feed-forward law
def _rotation_case(hours=4.0, speed=3.0):
    """A blob carried around the centre of GRID by a rigid rotation at ``speed`` km/h."""
    from adjointdoc.transport import Discretization, TransportProblem

    K = int(hours * 6)
    p = TransportProblem(GRID, hours / K, K, speed,
                         discretization=Discretization("muscl", "vanleer", "ssprk2"))
    X, Y = GRID.mesh()
    cx, cy = GRID.centre
    omega = speed / 15.0  # rad/h: |u| = speed at 15 km from the centre
    u = np.zeros(p.control_shape)
    u[:, 0] = -omega * (Y - cy)
    u[:, 1] = omega * (X - cx)
    u *= np.minimum(1.0, speed / np.maximum(np.hypot(u[:, 0], u[:, 1]), 1e-300))[:, None]
    phi0 = GRID.gaussian((cx + 10.0, cy), 6.0)
    return p, u, p.forward(phi0, u), omega


def test_feedforward_agents_fly_the_flow_of_the_density():
    p, u, phi, omega = _rotation_case()
    vehicle = VehicleParams(u_max_kmh=p.speed_bound)
    runs = {}
    for mode in ("feedforward", "potential"):
        ctrl = ControllerParams(repulsion_length_km=0.15, kde_bandwidth_km=2.0, mode=mode)
        runs[mode] = simulate_agents(phi, p.times, GRID, 400, ctrl, vehicle, seed=3,
                                     record_every=90, control=u)
    ff = runs["feedforward"]
    assert ff.attrs["controller_mode"] == "feedforward"
    # the swarm's mean angle about the centre advances at the rotation rate omega
    cx, cy = GRID.centre
    ang = np.unwrap(np.arctan2(ff.agent_y.mean("agent") - cy, ff.agent_x.mean("agent") - cx))
    rate = np.polyfit(ff.agent_time.values, ang, 1)[0]
    assert rate == pytest.approx(omega, rel=0.05)
    # and the agents stay distributed as the transported density at every hour
    errs = {m: [l1_tracking_error(r.agent_x.sel(agent_time=t, method="nearest").values,
                                  r.agent_y.sel(agent_time=t, method="nearest").values,
                                  phi[int(round(t * 6))], GRID, 5) for t in (1.0, 2.0, 3.0, 4.0)]
            for m, r in runs.items()}
    # 400 iid samples from the blob give ~0.25 here
    assert max(errs["feedforward"]) < 0.35, errs
    assert np.mean(errs["feedforward"]) < 0.7 * np.mean(errs["potential"]), errs
    assert float(ff.attrs["max_water_speed_kmh"]) <= p.speed_bound * (1 + 1e-12)


def test_feedforward_respects_obstacles_and_the_vehicle_speed():
    p, u, phi, _ = _rotation_case(hours=2.0)
    cx, cy = GRID.centre
    # a rock on the blob's path (0.2 rad along its arc), known from the start
    rock = Disc((cx + 9.8, cy + 2.0), 2.0)
    guards = {}
    for rule in (True, False):
        ctrl = ControllerParams(repulsion_length_km=0.15, kde_bandwidth_km=2.0,
                                **({} if rule else {"obstacle_strength": 0.0,
                                                    "obstacle_length_km": 1e-6}))
        with pytest.warns(UserWarning, match="fell inside an obstacle"):
            ds = simulate_agents(phi, p.times, GRID, 200, ctrl,
                                 VehicleParams(u_max_kmh=p.speed_bound), seed=1,
                                 record_every=1, control=u, obstacles=[rock])
        d = obstacle_distance(ds.agent_x.values.ravel(), ds.agent_y.values.ravel(), [rock])
        assert d.min() >= 0.0  # the hard guard, whatever the controller does
        guards[rule] = ds.attrs["guard_projections"]
    # the rule steers the agents around the rock: the guard never has to act, while
    # without the rule the flow carries them into it thousands of times
    assert guards[True] == 0 and guards[False] > 1000, guards
    # one vehicle, one speed: a control faster than the vehicle is refused
    with pytest.raises(ValidationError, match="above the vehicle's top speed"):
        simulate_agents(phi, p.times, GRID, 10, ctrl, VehicleParams(u_max_kmh=2.0), control=u)
    with pytest.raises(ShapeError, match="control has shape"):
        simulate_agents(phi, p.times, GRID, 10, ctrl, control=u[:-1])
    with pytest.raises(ValidationError, match="mode='feedforward' needs the optimal feedback law"):
        simulate_agents(phi, p.times, GRID, 10, ControllerParams(mode="feedforward"))
    with pytest.raises(ValidationError, match="mode='fly' is not a controller"):
        ControllerParams(mode="fly")
    with pytest.raises(ValidationError, match=r"correction_fraction=2 must lie in \[0, 1\]"):
        ControllerParams(correction_fraction=2)


def test_vehicle_for_scenario_takes_the_scenario_speed():
    from adjointdoc.scenario import Scenario

    sc = Scenario.quick(u_max_kmh=6.5)
    vp = VehicleParams.for_scenario(sc)
    assert vp.u_max_kmh == 6.5 and terminal_speed(vp) == pytest.approx(6.5, rel=1e-12)


def test_hilbert_order_is_a_space_filling_permutation():
    from adjointdoc.agents import hilbert_order

    order = hilbert_order(16, 16)
    assert np.array_equal(np.sort(order), np.arange(256))
    j, i = np.divmod(order, 16)
    # on a power-of-two square every step of the curve goes to a neighbour
    assert np.all(np.abs(np.diff(i)) + np.abs(np.diff(j)) == 1)
    odd = hilbert_order(12, 7)
    assert np.array_equal(np.sort(odd), np.arange(84))


def test_stratified_sample_puts_n_mass_agents_on_every_stretch_of_the_curve():
    from adjointdoc.agents import hilbert_order, stratified_sample

    n = 200
    rng = np.random.default_rng(4)
    pos = stratified_sample(PHI, n, GRID, rng)
    i = np.clip((pos[:, 0] / GRID.dx).astype(int), 0, GRID.nx - 1)
    j = np.clip((pos[:, 1] / GRID.dy).astype(int), 0, GRID.ny - 1)
    rank = np.empty(GRID.nx * GRID.ny, int)
    order = hilbert_order(GRID.nx, GRID.ny)
    rank[order] = np.arange(order.size)
    mass = (PHI * GRID.cell_area).ravel()[order]
    cum = np.concatenate([[0.0], np.cumsum(mass) / mass.sum()])
    at = rank[j * GRID.nx + i]
    for a, b in ((0, 400), (400, 800), (800, 1200), (1200, 1600)):
        # agents on the stretch [a, b) of the curve: n times its mass, up to one
        assert abs(np.sum((at >= a) & (at < b)) - n * (cum[b] - cum[a])) <= 1.0
    # a deployment that represents phi better than an iid one, on average
    def error(xy):
        return l1_tracking_error(xy[:, 0], xy[:, 1], PHI, GRID, 5)

    def iid(seed):
        ds = simulate_agents(PHI, np.array([0.0, 1 / 360]), GRID, n, seed=seed,
                             initial="sample")
        return np.stack([ds.agent_x.values[0], ds.agent_y.values[0]], axis=1)

    e_strat = np.mean([error(stratified_sample(PHI, n, GRID, np.random.default_rng(s)))
                       for s in range(10)])
    e_iid = np.mean([error(iid(s)) for s in range(10)])
    assert e_strat < 0.7 * e_iid, (e_strat, e_iid)


def test_density_and_agents_share_one_drift_rule():
    """The density and the agents validate a drift by one rule (Grid.check_drift)."""
    t = np.array([0.0, 0.5, 1.0])  # K = 2 intervals
    series = np.stack([PHI] * 3)

    def density(w):
        return TransportProblem(GRID, interval=0.5, n_intervals=2, speed_bound=1.0, drift=w)

    def agents(w):
        return simulate_agents(series, t, GRID, 5, drift=w)

    inf = np.zeros((2, 40, 40))
    inf[1, 3, 4] = np.inf
    for make in (density, agents):
        with pytest.raises(ValidationError, match=r"drift contains NaN or inf \(1 of 3200"):
            make(inf)
        with pytest.raises(ShapeError, match=r"drift has shape \(3, 40, 40\)"):
            make(np.zeros((3, 40, 40)))
    # a field at every control time, (K + 1, 2, ny, nx): the agents take it and use
    # the first K fields; the density (constant per interval) asks for (K, 2, ny, nx)
    w = np.random.default_rng(4).uniform(-0.5, 0.5, (3, 2, 40, 40))
    assert np.array_equal(GRID.check_drift(w, 2, control_times=True), w[:2])
    with pytest.raises(ShapeError, match=r"\(K, 2, ny, nx\) = \(2, 2, 40, 40\)$"):
        density(w)
