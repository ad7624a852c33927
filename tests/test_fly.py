"""``adjointdoc fly``: agents over a solution file, their Monte Carlo P_t, and land on maps."""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr

from adjointdoc.agents import ControllerParams, simulate_agents
from adjointdoc.agents.controller import MODES
from adjointdoc.agents.flight import MC_TARGETS, fly_plan, fly_solution
from adjointdoc.cli import main
from adjointdoc.cli.parser import FLY_MODES, FLY_TARGETS
from adjointdoc.detection import TargetModel, probability
from adjointdoc.errors import ConfigError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.io import agent_tracks, read_netcdf, write_netcdf
from adjointdoc.montecarlo import monte_carlo_probability
from adjointdoc.scenario import Scenario
from adjointdoc.vehicle import VehicleParams

TINY = ["nx=12", "ny=12", "horizon_hours=2", "n_headings=4", "n_speeds=1",
        "kernel_supersample=2", "window_hours=1", "n_agents=20"]
TARGETS = "3000"


@pytest.fixture(scope="module")
def solution(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    assert main(["run", *TINY, "--out", str(out), "--maxiter", "2", "--levels", "1"]) == 0
    return out / "solution.nc"


@pytest.fixture(scope="module")
def flown(solution, tmp_path_factory):
    """``fly`` on the run's solution: (exit code, stdout, agents file)."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("fly") / "agents.nc"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["fly", str(solution), "--targets", TARGETS, "-o", str(out)])
    return code, buf.getvalue(), out


def _exit_code(argv) -> int:
    """``main(argv)``, or the code argparse exits with (usage errors end in SystemExit)."""
    try:
        return main(argv)
    except SystemExit as e:
        return e.code


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


def _plan(path):
    """The arrays of a solution file, as the paper's agents stage has them."""
    ds = read_netcdf(path)
    sc = Scenario.from_dict(json.loads(ds.attrs["scenario"]))
    control = np.stack([ds.control_x.values, ds.control_y.values], axis=1)
    return ds, sc, TargetModel.from_dataset(ds), control


# ----------------------------------------------------------------- the command
def test_fly_writes_an_agents_file_with_its_p_t(flown, solution):
    code, stdout, out = flown
    assert code == 0
    agents = read_netcdf(out)
    tracks = agent_tracks(agents, str(out))
    ds = read_netcdf(solution)
    assert tracks.n_agents == 20 and tracks.time[0] == ds.time.values[0]
    assert tracks.time[-1] == pytest.approx(ds.time.values[-1])
    p, se = agents.attrs["P_t_monte_carlo"], agents.attrs["P_t_monte_carlo_stderr"]
    assert np.isfinite(p) and 0 <= p <= 1 and 0 <= se < 0.05
    # the stderr is the binomial one of the targets
    assert se == pytest.approx(np.sqrt(p * (1 - p) / int(TARGETS)))
    assert agents.attrs["P_t_density"] == ds.attrs["P_t"]
    assert agents.attrs["controller_mode"] == "feedforward"
    line, = stdout.strip().splitlines()
    assert line == (f"P_t = {ds.attrs['P_t']:.4f} (density), {p:.4f} +- {se:.4f} (20 agents' "
                    f"Monte Carlo, {TARGETS} targets, feedforward); wrote {out}")


def test_animate_accepts_the_agents_file(flown, solution, tmp_path):
    gif = tmp_path / "swarm.gif"
    assert main(["animate", str(solution), "--agents", str(flown[2]), "-o", str(gif),
                 "--max-frames", "3"]) == 0
    assert gif.read_bytes()[:3] == b"GIF"


def test_plot_draws_the_agents_file(flown, tmp_path):
    png = tmp_path / "tracks.png"
    assert main(["plot", str(flown[2]), "-o", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_the_file_reproduces_the_paper_stage(flown, solution):
    """``fly`` with the file's seed is the paper's inline call for that seed."""
    ds, sc, model, control = _plan(solution)
    vehicle = VehicleParams.for_scenario(sc)
    ref = simulate_agents(ds.density.values, ds.time.values, sc.grid, sc.n_agents,
                          vehicle=vehicle, controller=ControllerParams(mode="feedforward"),
                          control=control, initial="sample", seed=sc.seed,
                          sensor_step_hours=sc.sensor_step_seconds / 3600.0, record_every=6)
    got = read_netcdf(flown[2])
    assert np.array_equal(got.agent_x.values, ref.agent_x.values)
    assert np.array_equal(got.agent_y.values, ref.agent_y.values)
    mc = monte_carlo_probability(ref, model, int(TARGETS), seed=sc.seed + 100)
    assert got.attrs["P_t_monte_carlo"] == mc["p_hat"]


@pytest.mark.parametrize("mode", MODES)
def test_fly_plan_is_the_paper_stage_bit_for_bit(solution, mode):
    ds, sc, model, control = _plan(solution)
    vehicle = VehicleParams.for_scenario(sc)
    i = 3  # a row of Table I: seeds scenario.seed + i and + 100 + i
    flyable = mode == "feedforward"
    step = sc.sensor_step_seconds / 3600.0
    ref = {deploy: simulate_agents(
        ds.density.values, ds.time.values, sc.grid, sc.n_agents, vehicle=vehicle,
        controller=ControllerParams(mode=mode), control=control if flyable else None,
        initial=deploy, seed=sc.seed + i, sensor_step_hours=step, record_every=6)
        for deploy in ("sample", "stratified")}
    mc = {d: monte_carlo_probability(a, model, 2000, seed=sc.seed + 100 + i)
          for d, a in ref.items()}
    agents, s = fly_plan(ds.density.values, ds.time.values, sc.grid, model,
                         control=control if flyable else None, mode=mode, seed=sc.seed + i,
                         mc_targets=2000, stratified=True, vehicle=vehicle,
                         sensor_step_hours=step, record_every=6)
    for v in ("agent_x", "agent_y", "agent_vx", "agent_vy"):
        assert np.array_equal(agents[v].values, ref["sample"][v].values)
    assert agents.attrs == ref["sample"].attrs
    assert s["P_t_monte_carlo"] == mc["sample"]["p_hat"]
    assert s["P_t_monte_carlo_stderr"] == mc["sample"]["stderr"]
    assert s["P_t_monte_carlo_stratified"] == mc["stratified"]["p_hat"]
    assert s["P_t_monte_carlo_stratified_stderr"] == mc["stratified"]["stderr"]
    assert s["controller_mode"] == mode and s["mc_seed"] == sc.seed + 100 + i


def test_the_parser_restates_the_agents_defaults():
    assert FLY_MODES == MODES and FLY_TARGETS == MC_TARGETS


# --------------------------------------------------------------------- inputs
def test_another_swarm_size_gets_the_density_p_t_of_that_size(solution):
    ds = read_netcdf(solution)
    model = TargetModel.from_dataset(ds)
    sc = Scenario.from_dict(json.loads(ds.attrs["scenario"]))
    vel = np.stack([ds.velocity_x.values, ds.velocity_y.values], axis=1)
    # the file's N without its stored P_t: computed again, the stored value
    bare = ds.copy()
    del bare.attrs["P_t"]
    _, s = fly_solution(bare, mc_targets=500)
    assert s["P_t_density"] == pytest.approx(ds.attrs["P_t"], rel=1e-10)
    _, s = fly_solution(ds, n_agents=30, mc_targets=500)
    import dataclasses

    want = probability(ds.density.values, dataclasses.replace(model, n_agents=30), sc.grid,
                       velocity=vel)
    assert s["n_agents"] == 30 and s["P_t_density"] == pytest.approx(want, rel=1e-12)
    assert s["P_t_density"] > ds.attrs["P_t"]  # more sensors detect more


def test_the_drift_is_velocity_minus_control(solution):
    ds, sc, model, control = _plan(solution)
    w = np.zeros_like(control)
    w[:, 0] = 0.8
    w[:, 1] = -0.3 * np.sin(np.arange(sc.nx) / 3.0)
    drifting = ds.assign(velocity_x=ds.control_x + w[:, 0], velocity_y=ds.control_y + w[:, 1])
    agents, _ = fly_solution(drifting, mc_targets=500)
    ref = simulate_agents(ds.density.values, ds.time.values, sc.grid, sc.n_agents,
                          vehicle=VehicleParams.for_scenario(sc), control=control, seed=sc.seed,
                          drift=w, sensor_step_hours=sc.sensor_step_seconds / 3600.0,
                          record_every=6)
    assert agents.attrs["drift"] == "gridded"
    # (u + w) - u rounds: the positions agree to the last few bits
    assert np.allclose(agents.agent_x.values, ref.agent_x.values, rtol=0, atol=1e-9)
    assert np.allclose(agents.agent_y.values, ref.agent_y.values, rtol=0, atol=1e-9)
    still, _ = fly_solution(ds, mc_targets=500)
    assert still.attrs["drift"] == "none"


def test_land_in_the_file_keeps_the_agents_off_it(solution):
    ds = read_netcdf(solution)
    land = np.zeros((ds.sizes["y"], ds.sizes["x"]), np.int8)
    land[:, :3] = 1
    land[6:9, 6:8] = 1
    ds = ds.assign(land=(("y", "x"), land, {"standard_name": "land_binary_mask"}))
    with pytest.warns(UserWarning, match="fell inside an obstacle"):
        agents, s = fly_solution(ds, mc_targets=500)
    assert s["land_cells"] == land.sum() and agents.attrs["land_cells"] == land.sum()
    g = Grid(ds.sizes["x"], ds.sizes["y"], float(ds.x[-1] + ds.x[0]), float(ds.y[-1] + ds.y[0]))
    i = np.clip((agents.agent_x.values / g.dx).astype(int), 0, g.nx - 1)
    j = np.clip((agents.agent_y.values / g.dy).astype(int), 0, g.ny - 1)
    assert not land[j, i].any()


def test_a_run_with_land_is_flown_off_the_land(tmp_path, capsys):
    """``run land=FILE`` writes the mask into solution.nc; ``fly`` keeps every agent off it."""
    sc = Scenario().with_overrides(["nx=12", "ny=12"])
    g = sc.grid
    land = np.zeros(g.shape, np.int8)
    land[:, :3] = 1
    land[7:10, 6:9] = 1
    mask = tmp_path / "land.nc"
    xr.Dataset({"land": (("y", "x"), land, {"standard_name": "land_binary_mask", "units": "1"})},
               coords={"x": ("x", (np.arange(12) + 0.5) * g.dx, {"units": "km"}),
                       "y": ("y", (np.arange(12) + 0.5) * g.dy, {"units": "km"})}
               ).to_netcdf(mask)
    out = tmp_path / "run"
    assert main(["run", *TINY, f"land={mask}", "--out", str(out), "--maxiter", "2",
                 "--levels", "1"]) == 0
    sol = read_netcdf(out / "solution.nc")
    assert np.array_equal(sol.land.values, land)
    agents_nc = tmp_path / "agents.nc"
    capsys.readouterr()
    assert main(["fly", str(out / "solution.nc"), "--targets", "2000", "-o", str(agents_nc)]) == 0
    assert capsys.readouterr().out.startswith(f"P_t = {sol.attrs['P_t']:.4f} (density), ")
    agents = read_netcdf(agents_nc)
    i = np.clip((agents.agent_x.values / g.dx).astype(int), 0, g.nx - 1)
    j = np.clip((agents.agent_y.values / g.dy).astype(int), 0, g.ny - 1)
    assert not land[j, i].any() and agents.attrs["land_cells"] == land.sum()
    assert 0 <= agents.attrs["P_t_monte_carlo"] <= 1
    # another swarm size: the density's P_t computed again, with the same land
    _, more = fly_solution(sol, n_agents=30, mc_targets=500)
    assert sol.attrs["P_t"] < more["P_t_density"] < 1
    assert main(["animate", str(out / "solution.nc"), "--agents", str(agents_nc), "-o",
                 str(tmp_path / "a.gif"), "--max-frames", "3"]) == 0


def test_a_control_faster_than_the_vehicle_needs_the_potential_mode(solution):
    ds = read_netcdf(solution)
    fast = ds.assign(control_x=ds.control_x + 10.0, velocity_x=ds.velocity_x + 10.0)
    with pytest.raises(ValidationError, match="--mode potential"):
        fly_solution(fast, mc_targets=500)
    agents, s = fly_solution(fast, mode="potential", mc_targets=500)
    assert s["controller_mode"] == "potential" == agents.attrs["controller_mode"]


def test_fly_solution_refuses_bad_values(solution):
    ds = read_netcdf(solution)
    with pytest.raises(ValidationError, match="n_agents=0 must be an integer with 1 <="):
        fly_solution(ds, n_agents=0)
    with pytest.raises(ValidationError, match="below gamma=3"):
        fly_solution(ds, n_agents=2)
    with pytest.raises(ValidationError, match="mc_targets=0"):
        fly_solution(ds, mc_targets=0)
    with pytest.raises(ValidationError, match="mode='bogus' is not a controller"):
        fly_solution(ds, mode="bogus")
    with pytest.raises(ConfigError, match="holds no control"):
        fly_solution(ds.drop_vars(["control_x", "control_y"]))


@pytest.mark.parametrize("args, match", [
    (lambda t, s: ["fly", str(t / "none.nc"), "-o", str(t / "a.nc")], "does not exist"),
    (lambda t, s: ["fly", str(_foreign(t)), "-o", str(t / "a.nc")], "lacks the variable(s)"),
    (lambda t, s: ["fly", str(s), "--agents", "0", "-o", str(t / "a.nc")],
     "--agents 0 must be >= 1"),
    (lambda t, s: ["fly", str(s), "--mode", "bogus", "-o", str(t / "a.nc")],
     "argument --mode: invalid choice: 'bogus'"),
    (lambda t, s: ["fly", str(s), "--targets", "0", "-o", str(t / "a.nc")],
     "--targets 0 must be >= 1"),
    (lambda t, s: ["fly", str(s), "-o", str(t / "a.txt")], "ending in .nc"),
    (lambda t, s: ["fly", str(s), "-o", str(s), "--overwrite"], "is the solution file"),
    (lambda t, s: ["fly", str(s), "--agents", "2", "-o", str(t / "a.nc")], "below gamma=3"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, solution, capsys, args, match):
    assert _exit_code(args(tmp_path, solution)) == 2
    line = _error_line(capsys)
    assert line.startswith("adjointdoc fly: error:") and match in line
    assert not (tmp_path / "a.nc").exists()


def test_an_existing_agents_file_needs_overwrite(tmp_path, solution, capsys):
    out = tmp_path / "a.nc"
    out.write_bytes(b"keep")
    assert main(["fly", str(solution), "-o", str(out), "--targets", "100"]) == 2
    assert "pass --overwrite" in _error_line(capsys) and out.read_bytes() == b"keep"
    assert main(["fly", str(solution), "-o", str(out), "--targets", "100", "--overwrite"]) == 0
    assert agent_tracks(read_netcdf(out)).n_agents == 20


def _foreign(tmp_path):
    p = tmp_path / "foreign.nc"
    xr.Dataset({"temperature": ("t", [1.0, 2.0])}).to_netcdf(p)
    return p


# ------------------------------------------------------------------ land on maps
def _with_land(solution):
    ds = read_netcdf(solution)
    land = np.zeros((ds.sizes["y"], ds.sizes["x"]), np.int8)
    land[:, :3] = 1
    land[7:10, 6:9] = 1
    attrs = {"standard_name": "land_binary_mask", "flag_values": np.array([0, 1], np.int8),
             "flag_meanings": "water land", "units": "1"}
    return ds, ds.assign(land=(("y", "x"), land, attrs)), land


def _pixel(fig, ax, x, y):
    """The RGB colour drawn at the data point (x, y) of ``ax``."""
    buf = np.asarray(fig.canvas.buffer_rgba())
    px, py = ax.transData.transform((x, y))
    return buf[buf.shape[0] - 1 - int(round(py)), int(round(px)), :3] / 255.0


def test_plot_draws_land_cells_in_the_land_colour(solution, tmp_path):
    from matplotlib.colors import to_rgb

    from adjointdoc.plotting import LAND_COLOUR, density_panels_figure, pyplot

    plain, ds, land = _with_land(solution)
    t = ds.time.values
    figs = {name: density_panels_figure(d, [t[0], t[-1]], scale="per_panel")
            for name, d in (("plain", plain), ("land", ds))}
    try:
        tan = np.array(to_rgb(LAND_COLOUR))
        for name, fig in figs.items():
            fig.canvas.draw()
            for ax in fig.axes[:2]:
                for j, i in [(0, 0), (5, 1), (11, 2), (8, 7), (7, 6)]:  # land cells
                    colour = _pixel(fig, ax, ds.x.values[i], ds.y.values[j])
                    assert np.allclose(colour, tan, atol=2 / 255) == (name == "land")
                for j, i in [(0, 5), (11, 11), (5, 8)]:  # water: never the land colour
                    colour = _pixel(fig, ax, ds.x.values[i], ds.y.values[j])
                    assert not np.allclose(colour, tan, atol=8 / 255)
        # the land is one more mesh per panel; the density's meshes and scales are the same
        dens = {n: [c for ax in f.axes[:2] for c in ax.collections
                    if c.get_label() != "land"] for n, f in figs.items()}
        meshes = [c for ax in figs["land"].axes[:2] for c in ax.collections
                  if c.get_label() == "land"]
        assert len(meshes) == 2 and not figs["plain"].legends
        (legend,) = figs["land"].legends
        assert [t.get_text() for t in legend.get_texts()] == ["land"]
        assert np.array_equal(~np.ma.getmaskarray(meshes[0].get_array()).reshape(land.shape),
                              land.astype(bool))
        for a, b in zip(dens["plain"], dens["land"], strict=True):
            assert (a.norm.vmin, a.norm.vmax) == (b.norm.vmin, b.norm.vmax)
            assert np.array_equal(a.get_array(), b.get_array())
    finally:
        for fig in figs.values():
            pyplot().close(fig)
    # the command line draws it too, from the file
    path = tmp_path / "land.nc"
    write_netcdf(ds, path)
    assert main(["plot", str(path), "-o", str(tmp_path / "land.png")]) == 0


def test_animation_frames_show_the_land(solution, tmp_path):
    from matplotlib.colors import to_rgb
    from matplotlib.image import imread

    from adjointdoc.animation import write_still
    from adjointdoc.plotting import LAND_COLOUR

    plain, ds, land = _with_land(solution)
    tan = np.array(to_rgb(LAND_COLOUR))
    counts = {}
    for name, d in (("plain", plain), ("land", ds)):
        png = write_still(d, None, tmp_path / f"{name}.png", dpi=60)
        rgb = imread(png)[..., :3]
        counts[name] = int(np.all(np.abs(rgb - tan) < 2 / 255, axis=-1).sum())
    assert counts["plain"] == 0
    # the map's axes are 0.7 x 0.71 of the frame, the region 1 / 1.04 of them (2 % margins)
    # a side: the land pixels are the land's share of it (45 of 144 cells)
    region_pixels = 0.7 * 0.71 * rgb.shape[0] * rgb.shape[1] / 1.04**2
    assert 0.8 < counts["land"] / (land.mean() * region_pixels) < 1.1


def test_a_bad_land_variable_is_refused(solution, tmp_path, capsys):
    from adjointdoc.solution_check import stored_land

    ds = read_netcdf(solution)
    bad = ds.assign(land=(("y", "x"), np.full((ds.sizes["y"], ds.sizes["x"]), 2, np.int8)))
    with pytest.raises(ValidationError, match="holds 0 \\(water\\) and 1 \\(land\\) only"):
        stored_land(bad)
    path = tmp_path / "bad.nc"
    write_netcdf(bad, path)
    assert main(["plot", str(path), "-o", str(tmp_path / "bad.png")]) == 2
    assert "variable land" in _error_line(capsys)
