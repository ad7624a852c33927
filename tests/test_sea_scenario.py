"""The scenario keys of the sea: region, land and currents, through the whole chain.

A current file and the same current as an array advect a density identically; the
baselines put no mass on land; the DOC functional with land conserves mass and keeps
the land empty; the region sets the box.
"""

from __future__ import annotations

import numpy as np
import pytest

from adjointdoc.currents import write_currents
from adjointdoc.doc import doc_functional, transport_problem
from adjointdoc.errors import ConfigError
from adjointdoc.geography import Region
from adjointdoc.grid import Grid
from adjointdoc.scenario import Scenario, random_mixture_density, uniform_mixture_density
from adjointdoc.transport import TransportProblem

#: a tiny scenario on a 30 x 24 km box: 12 x 10 cells, 6 intervals of 10 minutes
TINY = dict(Lx=30.0, Ly=24.0, nx=12, ny=10, horizon_hours=1.0, window_hours=0.5,
            n_headings=4, n_speeds=1, kernel_supersample=2, n_components=4,
            component_sigma_km=5.0, sensor_range_km=3.0, n_agents=10)
OMEGA = 0.25  # rad/h


def rotation(grid: Grid, scale: float = 1.0):
    X, Y = grid.mesh()
    return scale * -OMEGA * (Y - 12.0), scale * OMEGA * (X - 15.0)


def write_mask(path, grid: Grid, land: np.ndarray) -> None:
    import xarray as xr

    xr.Dataset({"mask": (("y", "x"), land.astype(np.int8),
                         {"standard_name": "land_binary_mask", "units": "1"})},
               coords={"x": ("x", grid.x, {"units": "km"}),
                       "y": ("y", grid.y, {"units": "km"})}).to_netcdf(path)


def coastal_land(grid: Grid) -> np.ndarray:
    land = np.zeros(grid.shape, dtype=bool)
    land[:, :3] = True          # a coast along the west wall
    land[4:6, 7:9] = True       # an island
    return land


def test_current_file_and_array_advect_the_density_identically(tmp_path):
    sc0 = Scenario(**TINY)
    grid = sc0.grid
    times = np.arange(0.0, 1.01, 0.25)
    mod = 1.0 + 0.5 * np.sin(2 * np.pi * times)
    u, v = rotation(grid)
    path = tmp_path / "rotation.nc"
    # written in m s-1 at the cell centres, so the file's field is exact on the grid
    write_currents(path, grid, times, mod[:, None, None] * u / 3.6,
                   mod[:, None, None] * v / 3.6, units="m s-1")
    sc = sc0.replace(currents=str(path))
    # the array: the exact interval means of the piecewise-linear modulation
    K, dt = sc.n_intervals, sc.interval_hours
    means = []
    for k in range(K):
        t = np.union1d([k * dt, (k + 1) * dt], times[(times > k * dt) & (times < (k + 1) * dt)])
        g = np.interp(t, times, mod)
        means.append(np.sum(0.5 * (g[1:] + g[:-1]) * np.diff(t)) / dt)
    w = np.array(means)[:, None, None, None] * np.stack([u, v])[None]
    p_file = transport_problem(sc)
    p_array = TransportProblem(grid, dt, K, sc.u_max_kmh, drift=w,
                               discretization=sc.discretization)
    np.testing.assert_allclose(p_file.drift, w, rtol=0, atol=1e-13)
    phi0 = random_mixture_density(sc)
    rng = np.random.default_rng(3)
    ctl = rng.uniform(-2, 2, p_file.control_shape)
    a = p_file.forward(phi0, ctl)
    b = p_array.forward(phi0, ctl)
    assert np.max(np.abs(a - b)) <= 1e-13 * np.max(b)
    # the current moves the density: without it the path differs
    c = TransportProblem(grid, dt, K, sc.u_max_kmh, discretization=sc.discretization).forward(
        phi0, ctl)
    assert np.max(np.abs(a - c)) > 1e-3 * np.max(c)


def test_land_from_a_file_reaches_the_transport_and_the_baselines(tmp_path):
    sc0 = Scenario(**TINY)
    grid = sc0.grid
    land = coastal_land(grid)
    path = tmp_path / "land.nc"
    write_mask(path, grid, land)
    sc = sc0.replace(land=str(path))
    np.testing.assert_array_equal(sc.land_mask(), land)
    problem = transport_problem(sc)
    np.testing.assert_array_equal(problem.land, land)
    for phi in (random_mixture_density(sc), uniform_mixture_density(sc)):
        assert np.all(phi[land] == 0.0)
        assert grid.integrate(phi) == pytest.approx(1.0, abs=1e-13)
        assert np.all(phi[~land] > 0)


def test_doc_functional_with_land_keeps_the_land_empty(tmp_path):
    sc0 = Scenario(**TINY)
    land = coastal_land(sc0.grid)
    path = tmp_path / "land.nc"
    write_mask(path, sc0.grid, land)
    J = doc_functional(sc0.replace(land=str(path)))
    rng = np.random.default_rng(5)
    u = rng.uniform(-4, 4, J.problem.control_shape)
    val, g = J.value_and_derivative(u)
    phi = J.state(u)
    assert np.isfinite(val)
    assert np.max(phi[:, land]) == 0.0
    np.testing.assert_allclose(sc0.grid.integrate(phi), 1.0, atol=1e-13)
    assert np.all(g[:, :, land] == 0.0)


def test_the_region_sets_the_box():
    box = Region.from_corner(-74.5, 39.3, 30.0, 24.0)
    sc = Scenario(**{**TINY, "land": "none"}, region=(*box.lon, *box.lat))
    assert (sc.Lx, sc.Ly) == pytest.approx((30.0, 24.0), rel=1e-12)
    assert sc.to_dict()["region"] == {"lon": list(box.lon), "lat": list(box.lat)}
    assert Scenario.from_dict(sc.to_dict()) == sc
    # the command line's four numbers
    text = ",".join(repr(v) for v in (*box.lon, *box.lat))
    assert Scenario(**{**TINY, "land": "none"}).with_overrides([f"region={text}"]) == sc
    with pytest.raises(ConfigError, match="Lx=50.0 km contradicts the region"):
        Scenario.from_dict({**sc.to_dict(), "Lx": 50.0})
    with pytest.raises(ConfigError, match="four numbers"):
        sc.with_overrides(["region=1,2"])


def test_scenario_file_round_trip_with_region(tmp_path):
    box = Region.from_corner(-74.5, 39.3, 30.0, 24.0)
    sc = Scenario(**{**TINY, "land": "none"}, region=(*box.lon, *box.lat))
    sc.to_toml(tmp_path / "s.toml")
    assert Scenario.from_toml(tmp_path / "s.toml") == sc
    # a relative land file in a scenario file is taken from the file's folder
    (tmp_path / "s2.toml").write_text('land = "coast.geojson"\n')
    assert Scenario.from_toml(tmp_path / "s2.toml").land == str(tmp_path / "coast.geojson")


@pytest.mark.parametrize("key,value,message", [
    ("land", "coast", "land=coast needs a region"),
    ("land", "somewhere", "is neither one of"),
    ("currents", "tides", "is neither one of"),
    ("currents", ".nc", "is neither one of"),
])
def test_bad_sea_keys(key, value, message):
    with pytest.raises(ConfigError, match=message):
        Scenario(**TINY).replace(**{key: value})


def test_new_jersey_box():
    pytest.importorskip("global_land_mask", reason="the coast extra is not installed")
    sc = Scenario.new_jersey(nx=32, ny=30)
    assert (sc.Lx, sc.Ly) == pytest.approx((90.0, 82.51), rel=1e-12)
    land = sc.land_mask()
    assert 0.15 < land.mean() < 0.4
    assert not land[:, -1].any()         # the open Atlantic on the east side
    assert land[-1, 0]                    # the mainland in the north-west
    phi = uniform_mixture_density(sc)
    assert np.all(phi[land] == 0) and sc.grid.integrate(phi) == pytest.approx(1.0)


def land_scenario(tmp_path) -> Scenario:
    sc0 = Scenario(**TINY)
    path = tmp_path / "land.nc"
    write_mask(path, sc0.grid, coastal_land(sc0.grid))
    return sc0.replace(land=str(path))


def test_static_optimum_with_land_stays_at_sea(tmp_path):
    from adjointdoc.detection import TargetModel, probability
    from adjointdoc.doc import solve_static_optimum

    sc = land_scenario(tmp_path)
    land = sc.land_mask()
    model = TargetModel.from_scenario(sc)
    res = solve_static_optimum(sc, model=model, levels=1, maxiter=60)
    assert np.all(res.density[land] == 0.0)
    assert sc.grid.integrate(res.density) == pytest.approx(1.0, abs=1e-12)
    # it starts from the uniform mixture at sea and ascends
    P_uniform = probability(uniform_mixture_density(sc), model, sc.grid, land=land)
    assert res.P_t > P_uniform
    assert res.P_t == pytest.approx(probability(res.density, model, sc.grid, land=land),
                                    rel=1e-12)


def test_joint_optimum_with_land_stays_at_sea(tmp_path):
    from adjointdoc.joint import solve_joint_optimum

    sc = land_scenario(tmp_path)
    land = sc.land_mask()
    res, J = solve_joint_optimum(sc, levels=1, maxiter=8)
    assert np.all(res.phi0[land] == 0.0)
    assert np.all(res.u[:, :, land] == 0.0)
    assert np.max(np.hypot(res.u[:, 0], res.u[:, 1])) <= sc.u_max_kmh * (1 + 1e-12)
    assert np.max(J.state(res.u)[:, land]) == 0.0


def test_the_mixture_nlp_refuses_land(tmp_path):
    from adjointdoc.mixture import solve_mixture

    with pytest.raises(ConfigError, match="has no model of land or currents"):
        solve_mixture(land_scenario(tmp_path))


def test_the_verify_battery_checks_land():
    from adjointdoc.battery import land_rows

    rows = land_rows(points=1)
    assert len(rows) == 18  # mass, emptiness and Taylor tests for six discretisations
    failed = [r["check"] for r in rows if not r["passed"]]
    assert not failed, failed


# ----------------------------------------------------------- the command line
#: a tiny run for the command line (24 x 24, 2 h)
CLI_TINY = ["nx=24", "ny=24", "horizon_hours=2", "n_headings=4", "n_speeds=1",
            "kernel_supersample=2"]
NJ_BOX = "region=-74.5,-73.44846750749194,39.3,40.042029232109115"

#: the documented bad inputs of the sea keys: (id, argv after "run", message excerpt)
SEA_ROWS = [
    ("sea-land-coast-without-region", ["land=coast"], "land=coast needs a region"),
    ("sea-land-unknown", ["land=island"], "is neither one of ['auto', 'coast', 'none']"),
    ("sea-currents-unknown", ["currents=tides"], "is neither one of ['none']"),
    ("sea-region-not-four-numbers", ["region=-74.5,39.3"], "must be four numbers"),
    ("sea-region-contradicts-lx", [NJ_BOX, "Lx=50"], "Lx=50.0 km contradicts the region"),
    ("sea-currents-missing-file", ["currents=no_such_file.nc"], "no_such_file.nc"),
    ("sea-land-missing-file", ["land=no_such_mask.geojson"], "no_such_mask.geojson"),
]
DOC_IDS = [r[0] for r in SEA_ROWS] + ["sea-mixture-refuses-land"]


@pytest.mark.parametrize(("argv", "match"),
                         [pytest.param(r[1], r[2], id=r[0]) for r in SEA_ROWS])
def test_bad_sea_input_on_the_command_line(tmp_path, capsys, monkeypatch, argv, match):
    from adjointdoc import cli

    monkeypatch.chdir(tmp_path)
    try:
        code = cli.main(["run", *CLI_TINY, *argv, "--out", str(tmp_path / "out")])
    except SystemExit as e:  # argparse's usage errors
        code = e.code
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("adjointdoc run: error:"), err
    assert match in lines[0], lines[0]
    assert not (tmp_path / "out" / "solution.nc").exists()


def test_list_keys_shows_the_sea_keys(capsys):
    from adjointdoc import cli

    with pytest.raises(SystemExit) as e:
        cli.main(["run", "--list-keys"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    lines = {line.split()[0]: line for line in out.splitlines() if line.strip()}
    assert "it sets Lx and Ly" in lines["region"]
    assert "auto, coast, none" in lines["land"] and "*.geojson" in lines["land"]
    assert "CF NetCDF" in lines["currents"]
