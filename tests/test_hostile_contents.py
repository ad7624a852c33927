"""Hostile file contents: evaluate, agents files, study files, plot and animate, and the
command line's friction.

Every id in :data:`DOC_IDS` is a row of the bad-input table in ``docs/robustness.md``
(``test_robustness.test_table_matches_docs`` reads it). :data:`MAIN_ROWS` go through
``adjointdoc.cli.main`` in this process (exit 2, one line on stderr); :data:`API_ROWS`
raise in-process; the other ids are the tests named after them below.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from adjointdoc import cli
from adjointdoc.errors import AdjointdocError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.scenario import Scenario

TINY = ["nx=24", "ny=24", "horizon_hours=2", "n_headings=4", "n_speeds=1",
        "kernel_supersample=2"]


# ------------------------------------------------------------------ helpers
def _scenario(**change) -> Scenario:
    return Scenario.quick().with_overrides(TINY).replace(**change)


def _solution(sc: Scenario | None = None, *, scenario_attr: bool = True):
    """A valid solution Dataset of ``sc`` (a uniform density) with its target model."""
    import xarray as xr

    from adjointdoc.detection import TargetModel

    sc = sc or _scenario()
    model = TargetModel.from_scenario(sc)
    g, K = sc.grid, sc.n_intervals
    phi = np.broadcast_to(g.uniform(), (K + 1, *g.shape)).copy()
    ds = xr.Dataset({"density": (("time", "y", "x"), phi, {"units": "km-2"})},
                    coords={"time": ("time", np.arange(K + 1) * sc.interval_hours,
                                     {"units": "h"}), **g.coords()},
                    attrs={"scenario": json.dumps(sc.to_dict())} if scenario_attr else {})
    ds = ds.assign(model.to_dataset_vars())
    ds.attrs.update(model.to_attrs())
    return ds


def _nc(t: Path, ds, name: str = "sol.nc") -> Path:
    p = t / name
    ds.to_netcdf(p, engine="netcdf4")
    return p


def _edited(t: Path, name: str, value) -> Path:
    """The TINY solution with the target-model variable ``name`` set to ``value``."""
    ds = _solution(_scenario(n_speeds=2) if name == "speed_weight" else None)
    if name in ds.coords:
        ds = ds.assign_coords({name: (ds[name].dims, value(ds[name].values), ds[name].attrs)})
    else:
        ds[name] = (ds[name].dims, value(ds[name].values), ds[name].attrs)
    return _nc(t, ds)


def _reweighted(pdf: np.ndarray) -> np.ndarray:
    """A heading PDF with node 0 three times as likely, still of unit mass."""
    p = pdf.copy()
    p[:, 0] *= 3.0
    return p / (p.sum(axis=1, keepdims=True) * (2 * np.pi / p.shape[1]))


def _agents(sc: Scenario | None = None, n: int = 6, horizon: float | None = None):
    from adjointdoc.agents import simulate_agents

    sc = sc or _scenario()
    g = sc.grid
    T = sc.horizon_hours if horizon is None else horizon
    return simulate_agents(g.uniform(), np.array([0.0, T]), g, n, seed=0, record_every=60)


def _agents_file(t: Path, change=None, name: str = "ag.nc") -> Path:
    from adjointdoc.io import write_netcdf

    ag = _agents()
    if change is not None:
        ag = change(ag)
    return write_netcdf(ag, t / name)


def _with_nan(ag):
    ag = ag.copy(deep=True)
    ag["agent_x"].values[3, 2] = np.nan
    return ag


def _study_file(t: Path, body: str, name: str = "st.toml") -> Path:
    p = t / name
    p.write_text('name = "s"\nquick = true\nmethods = ["uniform"]\n[scenario]\n'
                 + "".join(f"{o.replace('=', ' = ')}\n" for o in TINY) + body)
    return p


def _foreign_study_result(t: Path) -> Path:
    """OUT/s.nc holding the result of another study named 's'."""
    from adjointdoc.io import json_attr, write_netcdf
    from adjointdoc.studies import load_study

    out = t / "out"
    out.mkdir()
    other = load_study(_study_file(t, "[sweep]\ngamma = [1, 2]\n", "other.toml"))
    import xarray as xr

    write_netcdf(xr.Dataset({"P_t": (("gamma", "case"), np.zeros((2, 1)))},
                            coords={"gamma": [1, 2], "case": ["uniform"]},
                            attrs={"study": json_attr(other.to_dict()), "name": "s"}),
                 out / "s.nc")
    return out


def _extra_dimension(t: Path) -> Path:
    ds = _solution()
    return _nc(t, ds.assign(density=ds.density.expand_dims(member=2, axis=1)))


# --------------------------------------------- the command line, in-process, exit 2
#: (id, callable(tmp_path) -> argv, substring of the one-line message)
MAIN_ROWS = [
    # evaluate: the stored target law is the one of the stored scenario
    ("solution-heading-pdf-edited",
     lambda t: ["evaluate", _edited(t, "heading_pdf", _reweighted)],
     "variable heading_pdf differs from the target model of its scenario by up to"),
    ("solution-speed-nodes-edited",
     lambda t: ["evaluate", _edited(t, "speed", lambda v: v * 1000)],
     "variable speed differs from the target model of its scenario by up to 2.1e+04 km h-1"),
    ("solution-speed-weight-edited",
     lambda t: ["evaluate", _edited(t, "speed_weight", lambda v: np.array([0.3, 0.7]))],
     "variable speed_weight differs from the target model of its scenario by up to 0.2"),
    ("solution-window-starts-edited",
     lambda t: ["evaluate", _edited(t, "window_start", lambda v: v + 1 / 6)],
     "variable window_start differs from the target model of its scenario"),
    ("solution-model-size-disagrees",
     lambda t: ["evaluate", _nc(t, _solution().assign_attrs(
         scenario=json.dumps(_scenario(n_headings=8).to_dict())))],
     "variable heading has 4 values but its scenario gives n_headings=8"),
    ("solution-coverage-attribute-disagrees",
     lambda t: ["evaluate", _nc(t, _solution().assign_attrs(coverage_model="piece_sum"))],
     "attribute coverage_model='piece_sum' disagrees with its scenario"),
    ("solution-speed-outside-range",
     lambda t: ["evaluate", _nc(t, _solution(scenario_attr=False).assign_coords(
         speed=("speed", [60.0], {"units": "km/h"})))],
     "variable speed holds nodes 60 .. 60 km h-1 outside the speed range"),
    # agents files drawn over a solution
    ("agents-other-region",
     lambda t: ["animate", _nc(t, _solution()), "--agents", _agents_file(
         t, lambda a: _agents(_scenario(Lx=30.0, Ly=30.0))), "-o", t / "a.gif"],
     "the agents were simulated on the region [0, 30] x [0, 30] km, but"),
    ("agents-other-horizon",
     lambda t: ["animate", _nc(t, _solution()), "--agents", _agents_file(
         t, lambda a: a.assign_coords(agent_time=a.agent_time + 10.0)), "-o", t / "a.gif"],
     "the agents cover t = 10 to 12 h but the density of"),
    ("agents-shorter-horizon",
     lambda t: ["animate", _nc(t, _solution()), "--agents", _agents_file(
         t, lambda a: _agents(horizon=0.5)), "-o", t / "a.gif"],
     "the agents cover t = 0 to 0.5 h but the density of"),
    ("agents-outside-region",
     lambda t: ["animate", _nc(t, _solution()), "--agents", _agents_file(
         t, lambda a: a.assign(agent_x=a.agent_x + 500.0)), "-o", t / "a.gif"],
     "6 of 6 agents leave the region [0, 90] x [0, 82.51] km"),
    ("agents-none",
     lambda t: ["animate", _nc(t, _solution()), "--agents", _agents_file(
         t, lambda a: a.isel(agent=slice(0, 0))), "-o", t / "a.gif"],
     "holds 0 agents and 13 recorded times; an agents file needs at least one agent"),
    ("agents-nan-position",
     lambda t: ["animate", _nc(t, _solution()), "--agents", _agents_file(t, _with_nan),
                "-o", t / "a.gif"],
     "1 agent position is NaN or inf (first: agent 2"),
    ("agents-not-an-agents-file",
     lambda t: ["animate", _nc(t, _solution()), "--agents", _nc(t, _solution(), "x.nc"),
                "-o", t / "a.gif"],
     "x.nc: holds no agent tracks (agent_x, agent_y on (agent_time, agent))"),
    ("plot-agents-outside-region",
     lambda t: ["plot", _agents_file(t, lambda a: a.assign(agent_y=a.agent_y - 200.0)),
                "-o", t / "p.png"],
     "6 of 6 agents leave the region"),
    ("plot-agents-none",
     lambda t: ["plot", _agents_file(t, lambda a: a.isel(agent=slice(0, 0))),
                "-o", t / "p.png"],
     "holds 0 agents"),
    # study files
    ("study-variant-sets-swept-key",
     lambda t: ["study", _study_file(t, "[sweep]\nn_agents = [10, 20]\n"
                                        "[variants.a]\nn_agents = 30\n"), "--out", t / "o"],
     "variant 'a' sets n_agents, which the sweep also sets (n_agents = [10, 20])"),
    ("study-override-of-swept-key",
     lambda t: ["study", _study_file(t, "[sweep]\nn_agents = [10, 20]\n"), "n_agents=5",
                "--out", t / "o"],
     "override 'n_agents=5' sets n_agents, but the sweep (n_agents = [10, 20]) sets it in "
     "every case, so the override would be ignored"),
    ("study-override-of-variant-key",
     lambda t: ["study", _study_file(t, "[sweep]\nn_agents = [10, 20]\n"
                                        "[variants.b]\ngamma = 2\n"), "gamma=1",
                "--out", t / "o"],
     "but variant 'b' ([variants.b]) sets it in every case of that variant"),
    ("study-override-of-calibrated-key",
     lambda t: ["study", _study_file(t, '[sweep]\nn_agents = [10, 20]\n[calibrate]\n'
                                        'key = "speed_max_kmh"\nuniform = 0.3\n'),
                "speed_max_kmh=30", "--out", t / "o"],
     "but the calibration ([calibrate] key) sets it in every case"),
    ("study-calibrate-key-swept",
     lambda t: ["study", _study_file(t, '[sweep]\nspeed_max_kmh = [30.0, 31.0]\n'
                                        '[calibrate]\nkey = "speed_max_kmh"\nuniform = 0.3\n'),
                "--out", t / "o"],
     "calibrate key 'speed_max_kmh' is also set by the sweep"),
    ("study-same-name-other-study",
     lambda t: ["study", _study_file(t, "[sweep]\nn_agents = [10, 20]\n"), "--out",
                _foreign_study_result(t)],
     "s.nc' holds the result of another study named 's' (it differs in sweep); this study "
     "would replace it"),
    # empty paths, extra dimensions
    ("cli-out-empty", lambda t: ["run", *TINY, "--out", ""],
     "--out '' is empty; give a folder (use '.' for the working directory)"),
    ("cli-output-empty", lambda t: ["plot", _nc(t, _solution()), "-o", ""],
     "-o '' is empty; give a file name, or leave -o out for the default"),
    ("cli-study-out-empty",
     lambda t: ["study", _study_file(t, "[sweep]\nn_agents = [10, 20]\n"), "--out", ""],
     "--out '' is empty"),
    ("plot-density-extra-dimension", lambda t: ["plot", _extra_dimension(t), "-o", t / "p.png"],
     "density has dimensions ('time', 'member', 'y', 'x'); a solution density lies on "
     "(time, y, x) (select one value of ['member'] first"),
    ("animate-density-extra-dimension",
     lambda t: ["animate", _extra_dimension(t), "-o", t / "a.gif"],
     "density has dimensions ('time', 'member', 'y', 'x')"),
    ("plot-density-nan",
     lambda t: ["plot", _nc(t, _solution().assign(density=lambda d: d.density.where(
         d.time < 1.0))), "-o", t / "p.png"],
     "density has 4032 NaN or inf values (first at time level 6)"),
]


@pytest.mark.parametrize(("make", "match"), [pytest.param(*r[1:], id=r[0]) for r in MAIN_ROWS])
def test_bad_contents_main(tmp_path, capsys, make, match):
    argv = [str(a) for a in make(tmp_path)]
    before = sorted(p.name for p in tmp_path.iterdir())
    try:
        code = cli.main(argv)
    except SystemExit as e:  # argparse's usage errors
        code = e.code
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"adjointdoc {argv[0]}: error:"), err
    assert match in lines[0], lines[0]
    # nothing drawn, no output folder made (the lone exception: a study's --out)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


# ------------------------------------------------------------ the API, in-process
def _simulate(**change):
    from adjointdoc.agents import simulate_agents

    g = Grid(8, 8, 10.0, 10.0)
    return simulate_agents(**{"density_series": g.uniform(), "times": np.array([0.0, 1 / 6]),
                              "grid": g, "n_agents": 5, **change})


#: (id, callable, exception class, message regex)
API_ROWS = [
    ("simulate-agents-seed-negative", lambda: _simulate(seed=-1), ValidationError,
     r"simulate_agents seed=-1 must be None or an integer with 0 <= seed <= 2\*\*63 - 1"),
    ("simulate-agents-obstacle-tuple", lambda: _simulate(obstacles=[(5, 5, 1)]),
     ValidationError, r"obstacles\[0\] = \(5, 5, 1\) \(tuple\) is not an obstacle; allowed: "
                      r"Disc\(centre, radius\) or ConvexPolygon\(vertices\)"),
    ("simulate-agents-one-obstacle", lambda: _simulate(obstacles=_disc()), ValidationError,
     r"is one obstacle; pass a sequence of them, e.g. obstacles=\[Disc\(\.\.\.\)\]"),
    ("simulate-agents-grid-not-a-grid", lambda: _simulate(grid=(8, 8)), ValidationError,
     r"grid must be a Grid, got tuple"),
]


def _disc():
    from adjointdoc.agents import Disc

    return Disc((5.0, 5.0), 1.0)


@pytest.mark.parametrize(("make", "exc", "match"),
                         [pytest.param(*r[1:], id=r[0]) for r in API_ROWS])
def test_bad_input_api(make, exc, match):
    with pytest.raises(exc, match=match) as info:
        make()
    assert isinstance(info.value, AdjointdocError) and "\n" not in str(info.value)


@pytest.mark.parametrize("change", [
    {"seed": 1.5}, {"seed": "a"}, {"seed": True}, {"obstacles": (5, 5, 1)},
    {"obstacles": "disc"}, {"initial": [["a", "b"]] * 5}, {"initial": object()},
    {"sensor_step_hours": "a"}, {"sensor_step_hours": None}, {"control": "x"},
    {"times": "ab"},
], ids=lambda c: "-".join(f"{k}={v!r}"[:24] for k, v in c.items()))
def test_simulate_agents_refuses_every_wrong_type_with_a_clear_error(change):
    """The class of the two defects: each argument of the wrong type is an AdjointdocError."""
    with pytest.raises(AdjointdocError) as info:
        _simulate(**change)
    assert "\n" not in str(info.value)


def test_obstacles_of_the_wrong_type_are_refused_everywhere():
    from adjointdoc.agents import ConvexPolygon, Disc, obstacle_distance

    with pytest.raises(ValidationError, match=r"obstacles\[0\] = \(1, 2\) \(tuple\)"):
        obstacle_distance([1.0], [1.0], [(1, 2)])
    with pytest.raises(AdjointdocError, match="Disc centre must be two numbers"):
        Disc("ab", 1.0)
    with pytest.raises(AdjointdocError, match="known_from='x' must be a finite time"):
        Disc((1.0, 1.0), 1.0, known_from="x")
    with pytest.raises(AdjointdocError, match="ConvexPolygon vertices must be an"):
        ConvexPolygon("abc")


# ----------------------------------------- what is accepted, and the documented fixes
def test_unedited_solution_evaluates_and_matches_its_scenario(tmp_path, capsys):
    """The recomputed target model agrees with a written one to round-off: exit 0."""
    from adjointdoc.io import write_netcdf

    path = write_netcdf(_solution(), tmp_path / "sol.nc")  # through the CF writer
    assert cli.main(["evaluate", str(path), "--coverage", "piece_sum", "--json"]) == 0
    P = json.loads(capsys.readouterr().out)["P_t"]
    assert 0.0 < P < 1.0


DOC_IDS_ACCEPTED = ["agents-legacy-layout", "agents-file-merges", "plot-metre-coordinates",
                    "plot-study-file", "solution-seconds-units", "cli-overrides-among-options",
                    "cli-version", "cli-list-keys", "study-same-name-same-study",
                    "study-dask-logs-quiet"]


def test_agents_legacy_layout(tmp_path, capsys):
    """An agents file of the earlier layout (x, y on (time, agent)) is still drawn."""
    from adjointdoc.io import agent_tracks, write_netcdf

    ag = _agents()
    old = ag.rename({"agent_x": "x", "agent_y": "y", "agent_vx": "vx", "agent_vy": "vy",
                     "agent_time": "time"})
    tracks = agent_tracks(old)
    np.testing.assert_array_equal(tracks.x, ag.agent_x.values)
    sol, agents = _nc(tmp_path, _solution()), write_netcdf(old, tmp_path / "old.nc")
    assert cli.main(["animate", str(sol), "--agents", str(agents), "-o",
                     str(tmp_path / "a.gif"), "--max-frames", "2"]) == 0
    assert (tmp_path / "a.gif").stat().st_size > 0


def test_agents_file_merges(tmp_path):
    """The agents file's names are its own: it merges with the solution it follows."""
    import xarray as xr

    from adjointdoc.io import read_netcdf, write_netcdf

    sol = read_netcdf(write_netcdf(_solution(), tmp_path / "sol.nc"))
    ag = read_netcdf(write_netcdf(_agents(), tmp_path / "ag.nc"))
    merged = xr.merge([sol, ag], join="exact", combine_attrs="override")
    assert merged.density.dims == ("time", "y", "x")
    assert merged.agent_x.dims == ("agent_time", "agent")
    np.testing.assert_array_equal(merged.x.values, sol.x.values)
    assert ag.agent_x.attrs["units"] == "km" and ag.agent_time.attrs["units"] == "h"


def test_plot_metre_coordinates(tmp_path):
    """The map's axes and colour bar are labelled in the file's units, not always km."""
    from adjointdoc.plotting import density_panels_figure

    ds = _solution()
    m = ds.assign_coords(x=("x", ds.x.values * 1000, {"units": "m"}),
                         y=("y", ds.y.values * 1000, {"units": "m"}))
    m["density"].attrs["units"] = "m-2"
    fig = density_panels_figure(m, [0.0, 1.0], scale="per_panel")
    assert fig.axes[0].get_xlabel() == "x (m)" and fig.axes[0].get_ylabel() == "y (m)"
    assert "density (m$^{-2}$)" in [ax.get_ylabel() for ax in fig.axes]
    km = density_panels_figure(ds, [0.0], scale="shared")
    assert km.axes[0].get_xlabel() == "x (km)"


def test_plot_study_file(tmp_path, capsys):
    """plot draws a study result: P_t against the swept key, a panel per variant."""
    import xarray as xr

    from adjointdoc.io import write_netcdf
    from adjointdoc.plotting import study_figure

    ds = xr.Dataset({"P_t": (("n_agents", "variant", "case"), np.random.default_rng(0)
                             .uniform(0, 1, (3, 2, 2)))},
                    coords={"n_agents": ("n_agents", [10, 20, 50], {"units": "1"}),
                            "variant": ["a", "b"], "case": ["uniform", "doc_adjoint"]},
                    attrs={"name": "s"})
    path = write_netcdf(ds, tmp_path / "s.nc")
    assert cli.main(["plot", str(path)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {tmp_path / 's.png'}"
    assert (tmp_path / "s.png").stat().st_size > 0
    fig = study_figure(ds)
    assert len(fig.axes) == 2 and [ax.get_title() for ax in fig.axes] == ["variant = a",
                                                                          "variant = b"]
    lines = fig.axes[1].get_lines()
    np.testing.assert_array_equal(lines[1].get_ydata(), ds.P_t.sel(variant="b",
                                                                    case="doc_adjoint"))


def test_solution_seconds_units():
    """The per-iteration wall time is stored in seconds (units s), not as a pure number."""
    from adjointdoc import TransportProblem
    from adjointdoc.io import solution_dataset

    g = Grid(8, 8, 10.0, 10.0)
    p = TransportProblem(g, 0.1, 2, 1.0)
    ds = solution_dataset(p, p.forward(g.uniform(), p.zero_control()), p.zero_control(),
                          history={"objective": [1.0], "seconds": [0.5]})
    assert ds.seconds.attrs["units"] == "s"
    assert ds.objective.attrs["units"] == "1"


def test_cli_overrides_among_options(tmp_path, capsys):
    """key=value overrides may come anywhere among the options."""
    from adjointdoc.cli import build_parser

    args = build_parser().parse_args(["run", "nx=24", "--levels", "1", "ny=24", "--out", "o",
                                      "horizon_hours=2"])
    assert (args.scenario, args.overrides, args.levels) == ("nx=24", ["ny=24",
                                                                       "horizon_hours=2"], 1)
    study = build_parser().parse_args(["study", "s.toml", "--workers", "1", "gamma=2"])
    assert (study.study, study.overrides, study.workers) == ("s.toml", ["gamma=2"], 1)
    out = tmp_path / "run"
    argv = ["run", TINY[0], "--levels", "1", *TINY[1:3], "--maxiter", "1", *TINY[3:],
            "--out", str(out)]
    assert cli.main(argv) == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["scenario"]["nx"], summary["scenario"]["kernel_supersample"]) == (24, 2)


def test_cli_version(capsys):
    from adjointdoc import __version__

    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"adjointdoc {__version__}"


def test_python_dash_m_adjointdoc_is_the_command():
    from adjointdoc import __version__

    res = subprocess.run([sys.executable, "-m", "adjointdoc", "--version"],
                         capture_output=True, text=True, timeout=120)
    assert (res.returncode, res.stdout.strip()) == (0, f"adjointdoc {__version__}"), res.stderr


def test_cli_list_keys(capsys):
    """run --list-keys prints every scenario key, its default and its range, and exits 0."""
    from adjointdoc.scenario import Scenario

    with pytest.raises(SystemExit) as e:
        cli.main(["run", "--list-keys"])  # no --out needed
    assert e.value.code == 0
    out = capsys.readouterr().out.splitlines()
    rows = {line.split()[0]: line.split() for line in out[1:-1]}
    assert set(rows) == set(Scenario().to_dict())
    assert rows["gamma"][:4] == ["gamma", "int", "3", "3"]
    assert " ".join(rows["gamma"][4:]) == "1 <= gamma <= 171"
    assert " ".join(rows["nx"][2:]) == "128 48 2 <= nx <= 2**63 - 1"
    assert " ".join(rows["sensor_range_km"][4:]) == "0 < sensor_range_km <= 1e+06 km"
    assert " ".join(rows["limiter"][4:]) == "one of minmod, vanleer"


def _cases_on_disk(out: Path, study) -> None:
    """Every case of ``study`` as a finished case file, so that no case is computed."""
    (out / "cases").mkdir(parents=True, exist_ok=True)
    for c in study.cases():
        (out / "cases" / f"{c['key']}.json").write_text(json.dumps(
            {"P_t": 0.5, "iterations": 0, "seconds": 0.0, "status": "converged"}))


def test_study_same_name_same_study(tmp_path, capsys):
    """A rerun of the same study replaces its merged file; another study needs --overwrite."""
    from adjointdoc.io import read_netcdf
    from adjointdoc.studies import load_study

    file = _study_file(tmp_path, "[sweep]\nn_agents = [10, 20]\n")
    out = _foreign_study_result(tmp_path)
    _cases_on_disk(out, load_study(file))
    assert cli.main(["study", str(file), "--out", str(out)]) == 2
    assert "holds the result of another study named 's'" in capsys.readouterr().err
    assert cli.main(["study", str(file), "--out", str(out), "--overwrite"]) == 0
    assert list(read_netcdf(out / "s.nc").n_agents.values) == [10, 20]
    assert cli.main(["study", str(file), "--out", str(out)]) == 0  # the same study again
    other = _study_file(tmp_path, "[sweep]\nn_agents = [10, 30]\n", "other.toml")
    assert cli.main(["study", str(other), "--out", str(out)]) == 2
    assert "(it differs in sweep)" in capsys.readouterr().err


def test_study_dask_logs_quiet(tmp_path):
    """The embedded cluster's workers log nothing below CRITICAL: no traceback on stderr."""
    script = tmp_path / "quiet.py"
    script.write_text(
        "import logging\n"
        "from adjointdoc.studies.runner import local_client\n\n"
        "def noisy():\n"
        "    logging.getLogger('distributed.worker').error('noise from the worker')\n"
        "    return 1\n\n"
        "if __name__ == '__main__':\n"
        "    with local_client(1) as client:\n"
        "        assert list(client.run(noisy).values()) == [1]\n"
        "    print('closed')\n")
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    assert res.returncode == 0 and res.stdout.strip() == "closed", res.stderr
    assert "noise from the worker" not in res.stderr and "Traceback" not in res.stderr


#: the ids of this file's rows of the bad-input table
DOC_IDS: list[str] = ([r[0] for r in MAIN_ROWS] + [r[0] for r in API_ROWS]
                      + DOC_IDS_ACCEPTED)
