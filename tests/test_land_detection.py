"""P_t on a map with land: targets start on water and their tracks stay at sea."""

from __future__ import annotations

import json

import naive
import numpy as np
import pytest
import xarray as xr
from conftest import random_path, short_window_scenario
from scipy import stats

from adjointdoc._kernels import codes
from adjointdoc._kernels import detection as kd
from adjointdoc.detection import (
    SeaStarts,
    TargetModel,
    TrackDetectionObjective,
    coverage,
    detection_function,
    direct_coverage,
    probability,
    probability_and_derivative,
    start_weights,
    tracks_at_sea,
)
from adjointdoc.detection import objective as objective_module
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.montecarlo import flow_path_probability, monte_carlo_probability
from adjointdoc.scenario import Scenario
from adjointdoc.transport import Discretization, TransportProblem, cell_to_face
from adjointdoc.verification import taylor_test

FORMS = ["poisson", "binomial"]
MODELS = ["distinct", "piece_sum"]


def coast_scenario(**kw) -> Scenario:
    """24 x 20 cells of 1 km, three intervals of 30 min, 1 h windows; targets outrun sensors."""
    return short_window_scenario(**{"Lx": 24.0, "Ly": 20.0, "nx": 24, "ny": 20,
                                    "n_headings": 6, **kw})


def coast_mask(grid) -> np.ndarray:
    """A coastal strip along the north (y >= 16 km) and a 3 x 3 km island at (5..8, 6..9) km."""
    land = np.zeros(grid.shape, bool)
    land[16:, :] = True
    land[6:9, 5:8] = True
    return land


@pytest.fixture(scope="module")
def coast():
    sc = coast_scenario()
    return sc, TargetModel.from_scenario(sc), sc.grid, coast_mask(sc.grid)


def law_weights(model) -> np.ndarray:
    """w_s w_sj w_v, shape (n_windows, n_headings, n_speeds)."""
    return (model.window_weights[:, None, None] * model.heading_weights[:, :, None]
            * model.speed_weight[None, None, :])


def land_probability(c, model, grid, m, form) -> float:
    """``sum_{s,j,v} w_sjv sum_x0 m F(c) / sum_x0 m``, by loops over the nodes."""
    w = law_weights(model)
    total = 0.0
    for s in range(c.shape[0]):
        for j in range(c.shape[1]):
            for v in range(c.shape[2]):
                F, _ = detection_function(c[s, j, v], model.n_agents, model.gamma, form)
                total += w[s, j, v] * np.sum(m[j, v] * F) / np.sum(m[j, v])
    return total


def crosses_land(x0, theta, speed, hours, grid, land) -> np.ndarray:
    """Independent twin of the coast test: the chord of each track inside each land cell.

    Liang-Barsky clipping of the segment against every land cell's square, in
    cell units; a track crosses land when one chord has positive length.
    """
    p = x0 / np.array([grid.dx, grid.dy])
    d = (speed * hours)[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    d /= np.array([grid.dx, grid.dy])
    jl, il = np.nonzero(land)
    lo = np.stack([il, jl], axis=1).astype(float)  # (cells, 2) lower corners (x, y)
    out = np.zeros(p.shape[0], bool)
    for k0 in range(0, p.shape[0], 2000):
        pk, dk = p[k0:k0 + 2000, None, :], d[k0:k0 + 2000, None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = (lo - pk) / dk, (lo + 1.0 - pk) / dk
        flat = dk == 0.0
        inside = (lo < pk) & (pk < lo + 1.0)
        tmin = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(a, b))
        tmax = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(a, b))
        t0 = np.maximum(0.0, tmin.max(axis=2))
        t1 = np.minimum(1.0, tmax.min(axis=2))
        out[k0:k0 + 2000] = ((t1 - t0) > 1e-12).any(axis=1)
    return out


# ------------------------------------------------------------- no land at all
@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("cm", MODELS)
def test_an_all_water_mask_changes_nothing(coast, rng, form, cm):
    sc, model, g, _ = coast
    phi, vel = random_path(rng, sc)
    water = np.zeros(g.shape, bool)
    kw = {"velocity": vel} if cm == "distinct" else {}
    ref = probability_and_derivative(phi, model, g, form, coverage_model=cm, **kw)
    got = probability_and_derivative(phi, model, g, form, coverage_model=cm, land=water, **kw)
    assert got[0] == pytest.approx(ref[0], rel=1e-14, abs=0)
    for a, b in zip(ref[1:], got[1:], strict=True):
        if a is None:
            assert b is None
        else:
            np.testing.assert_allclose(b, a, rtol=1e-14, atol=1e-14 * np.abs(a).max())
    if cm == "piece_sum":  # the static path, one window with the whole stadia
        P, d, _ = probability_and_derivative(phi[0], model, g, form, land=water)
        P0, d0, _ = probability_and_derivative(phi[0], model, g, form)
        assert P == pytest.approx(P0, rel=1e-14, abs=0)
        np.testing.assert_allclose(d, d0, rtol=1e-14, atol=1e-14 * np.abs(d0).max())
    np.testing.assert_array_equal(coverage(phi, model, g, coverage_model=cm, land=water, **kw),
                                  coverage(phi, model, g, coverage_model=cm, **kw))


# ------------------------------------------------------------ the weights
def test_start_weights_analytic_cases(coast):
    """Starts on land weigh 0; tracks that cross the coast or the island 0; the others 1."""
    sc, model, g, land = coast
    m = start_weights(model, g, land)
    assert m.shape == (6, 2, *g.shape) and set(np.unique(m)) == {0.0, 1.0}
    assert np.all(m[:, :, land] == 0.0)  # no start on land
    deg = np.rad2deg(model.heading)
    east, west, ne = (int(np.argmin(np.abs(deg - a))) for a in (0.0, 180.0, 60.0))
    L = model.speed * model.window_hours  # 8.85 and 11.15 km
    assert np.all((L > 8.0) & (L < 12.0))
    # east along the coast, in the last row at sea (y = 15.5 km): it stays at sea
    assert np.all(m[east, :, 15, 2] == 1.0)
    # east in the island's rows from x = 0.5 km: it runs into the island at x = 5 km
    assert np.all(m[east, :, 7, 0] == 0.0)
    # east from past the island (x = 9.5 km): at sea
    assert np.all(m[east, :, 7, 9] == 1.0)
    # west from x = 4.5 km in the island's rows: it leaves the region, which is sea
    assert np.all(m[west, :, 7, 4] == 1.0)
    # at 60 degrees from (12.5, 2.5) km: the end is at y = 2.5 + L sin 60 < 16, at sea;
    # from (12.5, 8.5) km it reaches y = 8.5 + L sin 60 > 16, the coast
    assert np.all(2.5 + L * np.sin(np.pi / 3) < 16) and np.all(8.5 + L * np.sin(np.pi / 3) > 16)
    assert np.all(m[ne, :, 2, 12] == 1.0) and np.all(m[ne, :, 8, 12] == 0.0)


def test_tracks_that_only_touch_land_stay_at_sea(coast):
    """Through a corner of a land cell is at sea; into it is not."""
    _, _, g, _ = coast
    land = np.zeros(g.shape, bool)
    land[1, 2] = True  # the cell [2, 3] x [1, 2] km
    # (1.5, 0.5) -> (2.5, 1.5) at 45 degrees: through the corner (2, 1) into the cell
    assert not tracks_at_sea(np.array([[1.5, 0.5]]), np.array([np.pi / 4]),
                             np.array([np.sqrt(2.0)]), 1.0, g, land)[0]
    # (2.9, 0.1) -> (1.1, 1.9) at 135 degrees: through the same corner, past the cell
    diag = (np.array([[2.9, 0.1]]), np.array([3 * np.pi / 4]), np.array([1.8 * np.sqrt(2.0)]))
    assert tracks_at_sea(*diag, 1.0, g, land)[0]
    assert not crosses_land(*diag, 1.0, g, land)[0]
    other = land.copy()
    other[1, 1] = True  # the cell it enters after the corner
    assert not tracks_at_sea(*diag, 1.0, g, other)[0]
    # east just below the land cell's lower edge y = 1, at sea; just above it, not
    x0 = np.array([[0.5, 0.99], [0.5, 1.01]])
    assert list(tracks_at_sea(x0, np.zeros(2), np.full(2, 4.0), 1.0, g, land)) == [True, False]
    with pytest.raises(ShapeError, match="must be"):
        tracks_at_sea(x0, np.zeros(3), np.ones(3), 1.0, g, land)


def test_coast_test_equals_an_exact_clipping_twin(coast):
    sc, model, g, land = coast
    rng = np.random.default_rng(11)
    n = 6000
    x0 = rng.uniform(0, 1, (n, 2)) * [g.Lx, g.Ly]
    theta = rng.uniform(0, 2 * np.pi, n)
    speed = rng.uniform(0.5, 14.0, n)
    at_sea = tracks_at_sea(x0, theta, speed, 1.0, g, land)
    np.testing.assert_array_equal(at_sea, ~crosses_land(x0, theta, speed, 1.0, g, land))
    assert 0.2 < at_sea.mean() < 0.8  # both kinds are common


def test_a_node_without_an_admissible_start_is_refused():
    """Only a 3 km wide channel of water: no eastward track of 8.8 km stays at sea."""
    sc = coast_scenario()
    model, g = TargetModel.from_scenario(sc), sc.grid
    land = np.ones(g.shape, bool)
    land[:, 10:13] = False
    with pytest.raises(ValidationError, match=r"no water cell starts a track of heading 0\.0 "
                                              r"deg.*shorter window"):
        SeaStarts(model, g, land)
    with pytest.raises(ValidationError, match="no water cell starts"):
        probability(g.uniform(), model, g, land=land)
    other = TargetModel.from_scenario(sc)
    starts = SeaStarts(model, g, coast_mask(g))
    with pytest.raises(ValidationError, match="built for another target model"):
        probability(g.uniform(), other, g, land=starts)
    with pytest.raises(ShapeError, match=r"land has shape \(3, 3\)"):
        probability(g.uniform(), model, g, land=np.zeros((3, 3), bool))


# ---------------------------------------------------------- direct twins
@pytest.mark.parametrize("form", FORMS)
def test_land_probability_of_the_piece_sum_equals_a_loop(coast, rng, form):
    sc, model, g, land = coast
    phi, _ = random_path(rng, sc)
    phi_k = phi[: sc.n_intervals]
    c = direct_coverage(phi_k, model, g)
    m = start_weights(model, g, land)
    ref = land_probability(c, model, g, m, form)
    P = probability(phi_k, model, g, form, coverage_model="piece_sum", land=land)
    assert P == pytest.approx(ref, rel=1e-12)
    assert abs(P - probability(phi_k, model, g, form, coverage_model="piece_sum")) > 1e-3
    # the static path: the same number as its constant series
    Ps = probability(phi[0], model, g, form, land=land)
    const = np.broadcast_to(phi[0], phi_k.shape)
    assert Ps == pytest.approx(probability(const, model, g, form, coverage_model="piece_sum",
                                           land=land), rel=1e-13)


@pytest.mark.parametrize("form", FORMS)
def test_land_probability_of_the_distinct_model_equals_a_loop(coast, rng, form):
    """The coverage with the coast's faces closed, by loops, and the start weights."""
    sc, model, g, land = coast
    phi, vel = random_path(rng, sc)
    c = coverage(phi, model, g, velocity=vel, land=land)
    twin = naive.distinct_coverage(phi, vel, model, g, land=land)
    np.testing.assert_allclose(c, twin, rtol=1e-12, atol=1e-14 * np.abs(twin).max())
    # the closed faces matter: the coverage differs from the one without land
    assert np.abs(c - coverage(phi, model, g, velocity=vel)).max() > 1e-3 * np.abs(c).max()
    ref = land_probability(c, model, g, start_weights(model, g, land), form)
    assert probability(phi, model, g, form, velocity=vel, land=land) == pytest.approx(
        ref, rel=1e-12)


# ------------------------------------------------------------- derivatives
@pytest.mark.parametrize("form", FORMS)
def test_taylor_rate_of_the_distinct_model_with_land(coast, rng, form):
    sc, model, g, land = coast
    phi, vel = random_path(rng, sc)
    starts = SeaStarts(model, g, land)
    n = phi.size

    def split(x):
        return x[:n].reshape(phi.shape), x[n:].reshape(vel.shape)

    def J(x):
        p, v = split(x)
        return probability(p, model, g, form, velocity=v, land=starts)

    _, dphi, dvel = probability_and_derivative(phi, model, g, form, velocity=vel, land=starts)
    x = np.concatenate([phi.ravel(), vel.ravel()])
    d = np.concatenate([(rng.random(n) - 0.5) * phi.ravel(), rng.uniform(-1, 1, vel.size)])
    grad = np.concatenate([dphi.ravel(), dvel.ravel()])
    # a random density: its slopes are far from the limiter's switch at zero
    res = taylor_test(J, x, d, h0=1e-3, n=8, derivative=lambda _: grad)
    assert res.passed(), res.summary()
    assert 1.9 < res.rate < 2.1, res.summary()
    assert res.used.sum() >= 5
    # velocity on land moves no sensor: every face it reaches is closed
    assert np.all(dvel[:, :, land] == 0.0) and np.abs(dvel).max() > 0


@pytest.mark.parametrize("form", FORMS)
def test_taylor_rate_of_the_piece_sum_with_land(coast, rng, form):
    sc, model, g, land = coast
    phi = np.stack([g.gaussian((6.0 + 3.0 * k, 11.0), 20.0) for k in range(sc.n_intervals)])
    phi += 0.3 / g.area
    d = (rng.random(phi.shape) - 0.5) * phi

    def J(p):
        return probability(p, model, g, form, coverage_model="piece_sum", land=land)

    _, dP, _ = probability_and_derivative(phi, model, g, form, coverage_model="piece_sum",
                                          land=land)
    res = taylor_test(J, phi, d, h0=0.5, n=5, derivative=lambda _: dP)
    assert res.passed(), res.summary()
    assert 1.9 < res.rate < 2.1, res.summary()
    assert min(res.remainders) > 1e-12  # well above round-off, so the rate is meaningful


@pytest.mark.parametrize("scheme", [codes.DONOR])
def test_open_front_fields_are_transposed_exactly(scheme):
    """Donor cell: the fields are linear in the density, so <F dphi, g> = <dphi, F^T g>."""
    r = np.random.default_rng(9)
    K, ny, nx = 3, 9, 11
    land = r.random((ny, nx)) < 0.3
    ox, oy = naive.open_face_factors(land)
    phi = r.random((K + 1, ny, nx))
    vel = r.standard_normal((K, 2, ny, nx)) * 3.0
    g = r.standard_normal((6, K, ny, nx))
    out = np.empty((6, K, ny, nx))
    kd.front_fields_open(phi, vel, ox, oy, scheme, codes.MINMOD, 0.7, out)
    dphi, dvel = np.empty_like(phi), np.empty_like(vel)
    kd.front_fields_open_adjoint(phi, vel, ox, oy, g, scheme, codes.MINMOD, 0.7, dphi, dvel)
    lhs, rhs = np.sum(out * g), np.sum(phi * dphi)
    assert abs(lhs - rhs) <= 1e-12 * abs(lhs)
    # every face of a land cell touches land: no flux there, and its velocity moves nothing
    assert np.all(out[1:, :, land] == 0.0) and np.abs(out[1:]).max() > 0
    assert np.all(dvel[:, :, land] == 0.0) and np.abs(dvel).max() > 0


# ------------------------------------------------------------- the objective
def test_objective_with_land_builds_the_weights_once(coast, rng, monkeypatch):
    sc, model, g, land = coast
    p = TransportProblem(g, sc.interval_hours, sc.n_intervals, 6.0,
                         discretization=sc.discretization)
    phi, vel = random_path(rng, sc)
    built = []

    class Counting(SeaStarts):
        def __init__(self, *a):
            built.append(1)
            super().__init__(*a)

    monkeypatch.setattr(objective_module, "SeaStarts", Counting)
    for cm in MODELS:
        obj = TrackDetectionObjective(model, coverage_model=cm, land=land)
        J, dphi, du = obj.value_and_derivative(phi, vel, p)
        assert obj.value(phi, vel, p) == J
        kw = {"velocity": vel, "discretization": sc.discretization} if cm == "distinct" else {}
        P, rphi, rv = probability_and_derivative(phi if cm == "distinct" else phi[:-1], model,
                                                 g, coverage_model=cm, land=land, **kw)
        assert J == pytest.approx(-P, rel=1e-14)
        np.testing.assert_allclose(dphi[: rphi.shape[0]], -rphi, rtol=1e-14)
        if cm == "distinct":
            np.testing.assert_allclose(du, -rv, rtol=1e-14)
        assert obj.describe()["land_cells"] == int(land.sum())
    assert len(built) == 2  # once per objective, not per evaluation


# ------------------------------------------------------------ target draws
def test_conditioned_draws_stay_at_sea_and_keep_the_heading_law(coast):
    sc, model, g, land = coast
    n = 30000
    smp = model.sample(n, np.random.default_rng(4), region=g, land=land)
    x0, theta, V = smp["x0"], smp["theta"], smp["speed"]
    i = np.minimum((x0[:, 0] / g.dx).astype(int), g.nx - 1)
    j = np.minimum((x0[:, 1] / g.dy).astype(int), g.ny - 1)
    assert not land[j, i].any()  # no start on land
    assert not crosses_land(x0, theta, V, model.window_hours, g, land).any()
    # the heading law keeps its weights: chi-square of the node-cell counts
    nh = model.heading.size
    node = np.round(theta / (2 * np.pi / nh)).astype(int) % nh
    counts = np.bincount(node, minlength=nh)
    want = model.heading_weights.mean(axis=0)
    assert stats.chisquare(counts, n * want).pvalue > 1e-3
    # the test has power: drawing the start, heading and speed together until the track
    # stays at sea would favour the headings along the coast by many standard errors
    m = start_weights(model, g, land).mean(axis=(1, 2, 3))  # admissible fraction per node
    joint = want * m / np.sum(want * m)
    assert stats.chisquare(counts, n * joint).pvalue < 1e-12
    # the speed keeps its uniform law
    assert stats.kstest(V, stats.uniform(sc.speed_min_kmh, sc.speed_max_kmh
                                         - sc.speed_min_kmh).cdf).pvalue > 1e-3
    # without land the draws are those of before, bit for bit
    a = model.sample(50, np.random.default_rng(1), region=g)
    b = model.sample(50, np.random.default_rng(1), region=g, land=None)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_draws_refuse_a_mask_with_no_room():
    sc = coast_scenario()
    model, g = TargetModel.from_scenario(sc), sc.grid
    land = np.ones(g.shape, bool)
    land[10, 12] = False  # one water cell: a track of 8 km leaves it
    with pytest.raises(ValidationError, match=r"acceptance .* < 0\.001"):
        model.sample(200, np.random.default_rng(0), region=g, land=land)
    with pytest.raises(ValidationError, match="needs region=Grid"):
        model.sample(3, np.random.default_rng(0), region=(g.Lx, g.Ly), land=land)


# ---------------------------------------------------------------- Monte Carlo
def coast_swarm():
    """A static density at sea on the coast map, and a finer heading and speed quadrature."""
    sc = coast_scenario(horizon_hours=1.0, n_headings=16, n_speeds=3, kernel_supersample=4,
                        gamma=2)
    g = sc.grid
    land = coast_mask(g)
    phi = g.gaussian((12.0, 9.0), 25.0) + 0.3 * g.uniform()
    phi[land] = 0.0
    return sc, TargetModel.from_scenario(sc), g, land, g.normalize(phi)


def test_flow_paths_with_land_deliver_the_land_probability():
    """Agents at rest drawn from phi0 and targets that stay at sea: P_t within 3 errors.

    The same agents scored against targets drawn without land would not be: the
    land changes P_t by tens of standard errors.
    """
    sc, model, g, land, phi = coast_swarm()
    rest = np.zeros((model.n_intervals, 2, *g.shape))
    fp = flow_path_probability(phi, rest, model, g, land=land, seed=1)
    P = probability(phi, model, g, land=land)
    assert 0 < fp["stderr"] < 0.01
    assert abs(P - fp["P_t"]) < 3 * fp["stderr"], (P, fp["P_t"], fp["stderr"])
    assert abs(probability(phi, model, g) - fp["P_t"]) > 10 * fp["stderr"]


def test_flow_path_agents_feel_no_velocity_across_the_coast():
    """A velocity on land cells reaches only faces that touch land: the agents stay put.

    Without the coast's factors the faces between the coast and the water would
    move the agents next to it at half that velocity.
    """
    sc, model, g, land, phi = coast_swarm()
    rest = np.zeros((model.n_intervals, 2, *g.shape))
    ashore = rest.copy()
    ashore[:, 0, land] = -3.0
    ashore[:, 1, land] = -6.0  # south, out of the coastal strip onto the water
    _, ay = cell_to_face(ashore)
    assert np.all(ay[:, 16] == -3.0)  # the coast's faces, y = 16 km, would carry it
    moved = flow_path_probability(phi, ashore, model, g, land=land, seed=2, n_targets=500)
    still = flow_path_probability(phi, rest, model, g, land=land, seed=2, n_targets=500)
    np.testing.assert_array_equal(moved["counts"], still["counts"])
    bad = phi.copy()
    bad[18, 3] = 0.01
    with pytest.raises(ValidationError, match=r"phi0 has mass .* on land cells"):
        flow_path_probability(bad, rest, model, g, land=land)


@pytest.mark.parametrize("cm", MODELS)
def test_single_precision_and_threads_with_land(coast, rng, cm):
    sc, model, g, land = coast
    phi, vel = random_path(rng, sc)
    kw = {"velocity": vel} if cm == "distinct" else {}
    P, dphi, _ = probability_and_derivative(phi, model, g, coverage_model=cm, land=land,
                                            workers=1, **kw)
    for extra in ({"precision": "single"}, {"workers": 2}):
        Q, dq, _ = probability_and_derivative(phi, model, g, coverage_model=cm, land=land,
                                              **{"workers": 1, **extra}, **kw)
        assert abs(Q - P) < 1e-6 * P
        assert np.abs(dq - dphi).max() < 1e-6 * np.abs(dphi).max()


def test_monte_carlo_probability_uses_the_conditioned_targets():
    sc = coast_scenario(n_agents=30)
    model, g, land = TargetModel.from_scenario(sc), sc.grid, coast_mask(sc.grid)
    rng = np.random.default_rng(0)
    t = np.linspace(0, sc.horizon_hours, 19)
    x = np.cumsum(rng.normal(scale=0.3, size=(19, 30)), axis=0) + rng.uniform(0, 24, 30)
    y = np.cumsum(rng.normal(scale=0.3, size=(19, 30)), axis=0) + rng.uniform(0, 15, 30)
    ds = xr.Dataset({"x": (("time", "agent"), x), "y": (("time", "agent"), y)},
                    coords={"time": t, "agent": np.arange(30)},
                    attrs={"grid": json.dumps(g.to_dict())})
    phi = g.gaussian((12.0, 9.0), 25.0)
    phi[land] = 0.0
    phi = g.normalize(phi)
    out = monte_carlo_probability(ds, model, 400, seed=3, density=phi, land=land)
    tg = model.sample(400, np.random.default_rng(3), region=g, land=land)
    from adjointdoc.montecarlo import detect_tracks

    p, _, counts = detect_tracks(x, y, t, tg, model.window_hours, model.sensor_range_km,
                                 model.gamma)
    assert out["p_hat"] == p
    np.testing.assert_array_equal(out["counts"], counts)
    assert out["p_analytic"] == probability(phi, model, g, land=land)
    assert out["p_analytic"] != probability(phi, model, g)


def test_velocity_discretization_is_the_flux_of_the_land_sweep(coast, rng):
    """With land, another scheme's face states give the coverage of that scheme."""
    sc, model, g, land = coast
    phi, vel = random_path(rng, sc)
    disc = Discretization("donor", "minmod")
    c = coverage(phi, model, g, velocity=vel, land=land, discretization=disc)
    twin = naive.distinct_coverage(phi, vel, model, g, "donor", "minmod", land=land)
    np.testing.assert_allclose(c, twin, rtol=1e-12, atol=1e-14 * np.abs(twin).max())
