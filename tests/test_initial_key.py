"""The scenario key ``initial``: the density the DOC methods start from.

Each value through the API (the DOC functional's ``phi0`` is the density the value
names), the command line (``run initial=static_optimum``, ``run initial=joint`` and
its ``--resume``), the refusals of bad values (exit 2, one line naming the allowed
values), the path resolution of a file and the resource guard.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from adjointdoc import cli
from adjointdoc.detection import TargetModel, probability
from adjointdoc.doc import solve_adjoint_doc, solve_static_optimum
from adjointdoc.errors import ConfigError, ValidationError
from adjointdoc.initial import check_initial, initial_density, read_initial_file, resolve_initial
from adjointdoc.io import read_netcdf
from adjointdoc.methods import Budget, Case, get_method
from adjointdoc.scenario import (
    INITIAL_DENSITIES,
    Scenario,
    random_mixture_density,
    uniform_mixture_density,
)

TINY = ["nx=24", "ny=24", "horizon_hours=2", "n_headings=4", "n_speeds=1",
        "kernel_supersample=2"]
#: the allowed values, as every refusal of a bad ``initial`` ends
ALLOWED = ("initial is one of random, uniform, static_optimum, joint, or the path of a "
           "NetCDF file (*.nc) with a density on the scenario grid")


def tiny(**kw) -> Scenario:
    """The command line's TINY scenario (the defaults with TINY applied), then ``kw``."""
    return Scenario().with_overrides(TINY).replace(**kw)


@pytest.fixture(scope="module")
def model() -> TargetModel:
    return TargetModel.from_scenario(tiny())


def _doc(sc: Scenario, model: TargetModel, iterations: int = 3, static: int = 20, **options):
    """``doc_adjoint`` of ``sc`` on its own grid (one level)."""
    return get_method("doc_adjoint")(Case(sc, model, Budget(iterations=iterations,
                                                            static_iterations=static),
                                          options={"levels": 1, **options}))


def _write_density(path: Path, phi: np.ndarray, grid, *, time: bool = False, x=None, y=None,
                   **variables) -> Path:
    """A NetCDF file holding ``phi`` as ``density`` on (y, x), or on (time, y, x)."""
    import xarray as xr

    coords = {"x": grid.x if x is None else x, "y": grid.y if y is None else y}
    if time:
        data = {"density": (("time", "y", "x"), np.stack([phi, np.roll(phi, 3)]))}
        coords["time"] = [0.0, 1.0]
    else:
        data = {"density": (("y", "x"), phi)}
    xr.Dataset({**data, **variables}, coords=coords).to_netcdf(path, engine="netcdf4")
    return path


def _main(capsys, argv) -> tuple[int, list[str]]:
    """``adjointdoc ARGV`` in this process: (exit code, the lines written to stderr)."""
    try:
        code = cli.main([str(a) for a in argv])
    except SystemExit as e:  # argparse's usage errors
        code = e.code
    return code, capsys.readouterr().err.strip().splitlines()


# ----------------------------------------------------------------- the API
def test_random_is_the_start_of_before_exactly(model):
    sc = tiny()
    assert sc.initial == "random" and initial_density(sc) is None
    found = _doc(sc, model)
    np.testing.assert_array_equal(found.functional.phi0, random_mixture_density(sc, sc.grid))
    # the same solve as one that never heard of the key: phi0=None, bit for bit
    res, _ = solve_adjoint_doc(sc, model=model, maxiter=3, levels=1)
    np.testing.assert_array_equal(found.control, res.u)
    assert found.solution.J == res.J
    assert "initial" not in found.extras  # the extras of before, too


def test_uniform_starts_from_the_uniform_mixture(model):
    sc = tiny(initial="uniform")
    want = uniform_mixture_density(sc, sc.grid)
    np.testing.assert_array_equal(initial_density(sc), want)
    found = _doc(sc, model)
    np.testing.assert_array_equal(found.functional.phi0, want)
    np.testing.assert_array_equal(found.density[0], want)
    assert found.extras["initial"]["kind"] == "uniform"


def test_static_optimum_starts_from_the_static_solve(model):
    sc = tiny(initial="static_optimum")
    static = solve_static_optimum(sc, model=model, maxiter=20, levels=1)
    found = _doc(sc, model, static=20)
    np.testing.assert_array_equal(found.functional.phi0, static.density)
    np.testing.assert_array_equal(found.density[0], static.density)
    info = found.extras["initial"]
    assert (info["kind"], info["P_t"], info["status"]) == ("static_optimum", static.P_t,
                                                           static.status)
    # zero control holds the static density still: the DOC from it can only gain
    assert found.P_t >= static.P_t - 1e-12


@pytest.mark.parametrize("time", [False, True], ids=["y-x", "solution-layout"])
def test_a_file_round_trips(tmp_path, model, time):
    sc = tiny()
    rng = np.random.default_rng(7)
    phi = sc.grid.normalize(rng.random(sc.grid.shape) + 0.2)
    path = _write_density(tmp_path / "phi0.nc", phi, sc.grid, time=time)
    sc = sc.replace(initial=str(path))
    np.testing.assert_array_equal(read_initial_file(path, sc), phi)
    start = resolve_initial(sc)
    assert (start.kind, start.details) == ("file", {"path": str(path)})
    found = _doc(sc, model)
    np.testing.assert_array_equal(found.functional.phi0, phi)
    np.testing.assert_array_equal(found.density[0], phi)


def test_a_solution_file_of_a_run_starts_the_next_run(tmp_path, capsys):
    """``initial`` = a solution.nc written by ``run``: its density at t = 0."""
    code, err = _main(capsys, ["run", *TINY, "--levels", "1", "--maxiter", "2",
                               "--out", tmp_path / "a"])
    assert code == 0, err
    first = read_netcdf(tmp_path / "a" / "solution.nc")["density"].values[0]
    code, err = _main(capsys, ["run", *TINY, f"initial={tmp_path / 'a' / 'solution.nc'}",
                               "--levels", "1", "--maxiter", "2", "--out", tmp_path / "b"])
    assert code == 0, err
    again = read_netcdf(tmp_path / "b" / "solution.nc")
    np.testing.assert_array_equal(again["density"].values[0], first)
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["initial_density"]["kind"] == "file"


def test_joint_through_the_method(model):
    from adjointdoc.joint import JointResult

    sc = tiny(initial="joint")
    found = _doc(sc, model, iterations=4)
    res, J = found.solution, found.functional
    assert isinstance(res, JointResult)
    np.testing.assert_array_equal(found.density[0], res.phi0)
    np.testing.assert_array_equal(found.functional.phi0, res.phi0)
    np.testing.assert_array_equal(found.control, res.u)
    np.testing.assert_array_equal(found.density, J.state(res.u))
    assert (found.status, found.message, found.iterations) == (res.status, res.message,
                                                                res.n_iter)
    assert found.P_t == float(probability(found.density, model, sc.grid, velocity=res.u))
    assert found.extras["initial"]["kind"] == "joint"
    assert found.extras["initial"]["J"] == res.J
    assert abs(sc.grid.integrate(res.phi0) - 1.0) < 1e-12


def test_the_sweep_row_of_a_joint_scenario_is_the_joint_solve(model):
    sc = tiny(initial="joint")
    a = _doc(sc, model, iterations=2)
    b = get_method("doc_fbsm")(Case(sc, model, Budget(iterations=2), options={"levels": 1}))
    np.testing.assert_array_equal(a.control, b.control)


def test_the_baselines_ignore_the_key(model):
    for initial in INITIAL_DENSITIES[1:3]:
        sc = tiny(initial=initial)
        for name, phi in (("random", random_mixture_density(sc, sc.grid)),
                          ("uniform", uniform_mixture_density(sc, sc.grid))):
            np.testing.assert_array_equal(get_method(name)(Case(sc, model)).density[0], phi)


# ---------------------------------------------------------- the command line
def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_run_from_the_static_optimum(tmp_path, capsys, model):
    out = tmp_path / "out"
    code, err = _main(capsys, ["run", *TINY, "initial=static_optimum", "--out", out])
    assert code == 0, err
    ds = read_netcdf(out / "solution.nc")
    sc = tiny(initial="static_optimum")
    static = solve_static_optimum(sc, model=model, maxiter=200)
    np.testing.assert_array_equal(ds["density"].values[0], static.density)
    assert abs(sc.grid.integrate(ds["density"].values[0]) - 1.0) < 1e-12
    s = _summary(out)
    assert s["status"] == "converged", s["message"]
    assert s["initial_density"]["kind"] == "static_optimum"
    assert s["initial_density"]["P_t"] == static.P_t
    assert s["scenario"]["initial"] == "static_optimum"
    assert json.loads(ds.attrs["scenario"])["initial"] == "static_optimum"
    assert s["P_t"] >= static.P_t


def test_run_joint(tmp_path, capsys, monkeypatch):
    import adjointdoc.joint

    solved = []
    solve = adjointdoc.joint.solve_joint_optimum

    def spy(*args, **kwargs):
        solved.append(solve(*args, **kwargs))
        return solved[-1]

    monkeypatch.setattr(adjointdoc.joint, "solve_joint_optimum", spy)
    out = tmp_path / "out"
    code, err = _main(capsys, ["run", *TINY, "initial=joint", "--out", out])
    assert code == 0, err
    (res, J), = solved
    ds = read_netcdf(out / "solution.nc")
    phi = ds["density"].values
    np.testing.assert_array_equal(phi[0], res.phi0)
    np.testing.assert_array_equal(phi, J.state(res.u))
    np.testing.assert_array_equal(np.stack([ds["control_x"].values, ds["control_y"].values],
                                           axis=1), res.u)
    sc = tiny(initial="joint")
    assert abs(sc.grid.integrate(phi[0]) - 1.0) < 1e-12 and phi[0].min() >= 0
    # the deployment was optimised: it is not the static optimum the joint solve starts from
    start = solve_static_optimum(sc, model=TargetModel.from_scenario(sc)).density
    assert np.max(np.abs(phi[0] - start)) > 1e-3 * start.max()
    assert ds.attrs["method"] == "joint"
    assert ds.attrs["title"].startswith("Joint optimum of deployment and control")
    s = _summary(out)
    assert s["status"] == res.status == "converged", s["message"]
    assert (s["J"], s["iterations"], s["message"]) == (res.J, res.n_iter, res.message)
    assert s["P_t"] == float(probability(phi, TargetModel.from_scenario(sc), sc.grid,
                                         velocity=res.u))
    assert s["initial_density"]["kind"] == "joint"
    assert s["scenario"]["initial"] == "joint"
    assert not (out / "checkpoint.npz").exists()


def test_resume_of_a_joint_run_takes_the_iterates_of_an_uninterrupted_one(
        tmp_path, capsys, monkeypatch):
    from adjointdoc.interrupts import request_stop
    from adjointdoc.progress import RunProgress

    args = [*TINY, "initial=joint", "--levels", "1", "--maxiter", "8", "--checkpoint-every",
            "2"]
    code, err = _main(capsys, ["run", *args, "--out", tmp_path / "whole"])
    assert code == 0, err

    step = RunProgress.__call__

    def stop_at_three(self, it, u, J, r):
        step(self, it, u, J, r)
        if it == 3:
            request_stop()  # as SIGINT does: honoured after the accepted iterate

    out = tmp_path / "out"
    monkeypatch.setattr(RunProgress, "__call__", stop_at_three)
    code, err = _main(capsys, ["run", *args, "--out", out])
    monkeypatch.undo()
    assert code == 130, err
    from adjointdoc.checkpoint import load_checkpoint

    ck = load_checkpoint(out / "checkpoint.npz")
    assert (ck.method, ck.iteration, ck.reason) == ("joint", 3, "interrupted")
    # the same checkpoint, resumed as a run from the random mixture: refused, with the fix
    code, err = _main(capsys, ["run", *TINY, "--levels", "1", "--maxiter", "8", "--resume",
                               "--out", out])
    assert code == 2 and len(err) == 1, err
    assert "was written by a joint solve of deployment and control (initial=joint), but the " \
           "scenario has initial='random'; resume with initial=joint" in err[0], err[0]
    code, err = _main(capsys, ["run", *args, "--resume", "--out", out])
    assert code == 0, err
    whole, resumed = (read_netcdf(p / "solution.nc") for p in (tmp_path / "whole", out))
    for name in ("density", "control_x", "control_y", "objective"):
        np.testing.assert_array_equal(resumed[name].values, whole[name].values)
    assert _summary(out)["iterations"] == _summary(tmp_path / "whole")["iterations"]
    assert not (out / "checkpoint.npz").exists()


def _run_stopped_at_three(capsys, monkeypatch, args, out) -> None:
    """``run ARGS --out OUT``, interrupted (exit 130) after its iteration 3."""
    from adjointdoc.interrupts import request_stop
    from adjointdoc.progress import RunProgress

    step = RunProgress.__call__

    def stop_at_three(self, it, u, J, r):
        step(self, it, u, J, r)
        if it == 3:
            request_stop()

    monkeypatch.setattr(RunProgress, "__call__", stop_at_three)
    code, err = _main(capsys, ["run", *args, "--out", out])
    monkeypatch.undo()
    assert code == 130, err


def test_resume_of_a_run_from_the_static_optimum(tmp_path, capsys, monkeypatch):
    """The resumed run solves the same static optimum again and continues the DOC."""

    args = [*TINY, "initial=static_optimum", "--levels", "1", "--maxiter", "6",
            "--checkpoint-every", "2"]
    code, err = _main(capsys, ["run", *args, "--out", tmp_path / "whole"])
    assert code == 0, err
    out = tmp_path / "out"
    _run_stopped_at_three(capsys, monkeypatch, args, out)
    code, err = _main(capsys, ["run", *args, "--resume", "--out", out])
    assert code == 0, err
    whole, resumed = (read_netcdf(p / "solution.nc") for p in (tmp_path / "whole", out))
    for name in ("density", "control_x", "control_y", "objective"):
        np.testing.assert_array_equal(resumed[name].values, whole[name].values)


def test_a_doc_checkpoint_does_not_resume_as_joint(tmp_path, capsys, monkeypatch):
    from adjointdoc.interrupts import request_stop
    from adjointdoc.progress import RunProgress

    step = RunProgress.__call__

    def stop_at_two(self, it, u, J, r):
        step(self, it, u, J, r)
        if it == 2:
            request_stop()

    out = tmp_path / "out"
    monkeypatch.setattr(RunProgress, "__call__", stop_at_two)
    code, err = _main(capsys, ["run", *TINY, "--levels", "1", "--maxiter", "6", "--out", out])
    monkeypatch.undo()
    assert code == 130, err
    code, err = _main(capsys, ["run", *TINY, "initial=joint", "--levels", "1", "--maxiter",
                               "6", "--resume", "--out", out])
    assert code == 2 and len(err) == 1, err
    assert "was written by a DOC solve by 'projected_lbfgs', but the scenario has " \
           "initial='joint'" in err[0], err[0]


def test_list_keys_shows_initial(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["run", "--list-keys"])
    assert e.value.code == 0
    rows = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()[1:-1]}
    assert rows["initial"].split()[:4] == ["initial", "str", "'random'", "'random'"]
    assert "one of random, uniform, static_optimum, joint, or the path of a NetCDF file" \
        in rows["initial"]


# -------------------------------------------------------------- bad values
def _grid_file(t: Path, **change) -> Path:
    """A density file of the TINY scenario's grid, with ``change`` applied."""
    sc = tiny()
    g = sc.grid
    phi = change.pop("phi", g.uniform())
    return _write_density(t / "phi0.nc", phi, g, **change)


def _other_grid(t: Path) -> Path:
    g = tiny(nx=30).grid
    return _write_density(t / "phi0.nc", g.uniform(), g)


def _other_region(t: Path) -> Path:
    g = tiny(Lx=60.0).grid
    return _write_density(t / "phi0.nc", g.uniform(), g)


def _nan(t: Path) -> Path:
    phi = tiny().grid.uniform()
    phi[3, 4] = np.nan
    return _grid_file(t, phi=phi)


def _negative(t: Path) -> Path:
    g = tiny().grid
    phi = g.uniform()
    phi[0, 0], phi[0, 1] = -phi[0, 0], 3 * phi[0, 1]  # mass 1, one negative cell
    return _grid_file(t, phi=phi)


def _not_netcdf(t: Path) -> Path:
    (t / "phi0.nc").write_text("density = 1\n")
    return t / "phi0.nc"


def _no_density(t: Path) -> Path:
    import xarray as xr

    g = tiny().grid
    xr.Dataset({"phi": (("y", "x"), g.uniform())}, coords=g.coords()).to_netcdf(t / "phi0.nc")
    return t / "phi0.nc"


def _no_coordinates(t: Path) -> Path:
    import xarray as xr

    xr.Dataset({"density": (("y", "x"), tiny().grid.uniform())}).to_netcdf(t / "phi0.nc")
    return t / "phi0.nc"


def _three_dims(t: Path) -> Path:
    import xarray as xr

    g = tiny().grid
    xr.Dataset({"density": (("z", "y", "x"), g.uniform()[None])},
               coords=g.coords()).to_netcdf(t / "phi0.nc")
    return t / "phi0.nc"


def _float32(t: Path) -> Path:
    import xarray as xr

    g = tiny().grid
    rng = np.random.default_rng(3)
    # a mass that misses 1 by 5e-8: within single precision, beyond the tolerance
    phi = ((1 + 5e-8) * g.normalize(rng.random(g.shape) + 0.5)).astype(np.float32)
    xr.Dataset({"density": (("y", "x"), phi)}, coords=g.coords()).to_netcdf(t / "phi0.nc")
    return t / "phi0.nc"


#: (id, argv maker(tmp_path), excerpt of the one error line; {p} is the file)
BAD_ROWS = [
    ("initial-unknown-word", lambda t: "static", "initial='static' is neither a named initial "
     "density nor the path of a NetCDF file; did you mean 'static_optimum'? (allowed: one of "
     "random, uniform, static_optimum, joint, or the path of a NetCDF file (*.nc)"),
    ("initial-empty", lambda t: "", "initial='' is empty (allowed: one of random, uniform"),
    ("initial-missing-file", lambda t: t / "missing.nc",
     "initial file '{p}' does not exist; give the path of a NetCDF file with a density on the "
     "scenario grid, or another initial (one of random, uniform, static_optimum, joint"),
    ("initial-folder", lambda t: (t / "dir.nc").mkdir() or t / "dir.nc",
     "initial file '{p}' is a folder; give the path of a NetCDF file"),
    ("initial-other-grid", _other_grid, "initial='{p}': its density is on a grid of nx=30 x "
     "ny=24 cells, not the scenario's nx=24 x ny=24; write it on the scenario's grid or set "
     "nx=30 ny=24"),
    ("initial-other-region", _other_region, "initial='{p}': its x cell centres run from 1.25 to "
     "58.75 km, but the scenario's from 1.875 to 88.125 km (Lx=90 km over nx=24 cells), so the "
     "density is on another grid; the file's is a region of Lx=60 km"),
    ("initial-negative", _negative, "initial='{p}': its density has negative values (min "),
    ("initial-unnormalised", lambda t: _grid_file(t, phi=2 * tiny().grid.uniform()),
     "initial='{p}': its density integrates to 2 over the region, not 1 (allowed |mass - 1| "
     "<= 1e-08); divide it by its integral"),
    ("initial-nan", _nan, "initial='{p}': its density has 1 NaN or inf values"),
    ("initial-float32", _float32, "(it is stored as float32, which holds about 7 digits: "
     "store float64)"),
    ("initial-not-netcdf", _not_netcdf, "initial='{p}': it is not a readable NetCDF-4 file"),
    ("initial-no-density", _no_density, "initial='{p}': it has no variable 'density' "
     "(variables found: ['phi'])"),
    ("initial-no-coordinates", _no_coordinates, "initial='{p}': its density has no coordinate "
     "'x'; write the cell centres (km) with it"),
    ("initial-three-dims", _three_dims, "initial='{p}': its density lies on ('z', 'y', 'x'), "
     "not on (y, x) or (time, y, x)"),
]


@pytest.mark.parametrize(("value", "excerpt"), [r[1:] for r in BAD_ROWS],
                         ids=[r[0] for r in BAD_ROWS])
def test_a_bad_initial_is_refused_before_any_work(tmp_path, capsys, value, excerpt):
    v = str(value(tmp_path))
    out = tmp_path / "out"
    code, err = _main(capsys, ["run", *TINY, f"initial={v}", "--out", out])
    assert code == 2, err
    assert len(err) == 1, err
    assert err[0].startswith("adjointdoc run: error: "), err[0]
    assert excerpt.format(p=v) in err[0], err[0]
    assert "one of random, uniform, static_optimum, joint" in err[0], err[0]
    assert not out.exists()  # refused before the output folder was made


def test_the_api_refuses_the_same(tmp_path):
    with pytest.raises(ConfigError, match="did you mean 'joint'"):
        tiny(initial="jiont")
    with pytest.raises(ValidationError, match=re.escape(ALLOWED)):
        check_initial(tiny(initial=str(_other_grid(tmp_path))))
    # the form is checked with the scenario, the file only when it is read: a scenario
    # rebuilt on a coarser continuation grid keeps it
    sc = tiny(initial=str(tmp_path / "later.nc"))
    assert sc.replace(nx=12).initial == sc.initial


def test_joint_takes_no_other_optimiser(tmp_path, capsys):
    code, err = _main(capsys, ["run", *TINY, "initial=joint", "--method", "fbsm",
                               "--out", tmp_path / "out"])
    assert code == 2 and len(err) == 1, err
    assert "--method fbsm does not apply to initial=joint" in err[0], err[0]


def test_joint_refuses_options_of_the_doc(model):
    with pytest.raises(ConfigError, match=r"takes none of the options \[.m.\]"):
        _doc(tiny(initial="joint"), model, m=5)


# ------------------------------------------------------------ file paths
def test_a_relative_path_in_a_scenario_file_is_relative_to_its_folder(tmp_path, monkeypatch):
    folder = tmp_path / "cfg"
    folder.mkdir()
    _grid_file(folder)
    (folder / "s.toml").write_text('initial = "phi0.nc"\nnx = 24\nny = 24\n')
    monkeypatch.chdir(tmp_path)  # the working directory holds no phi0.nc
    sc = Scenario.from_toml("cfg/s.toml")
    assert sc.initial == str(folder / "phi0.nc")
    check_initial(sc)


def test_a_relative_path_on_the_command_line_is_relative_to_the_working_directory(
        tmp_path, monkeypatch):
    _grid_file(tmp_path)
    monkeypatch.chdir(tmp_path)
    sc = Scenario().with_overrides([*TINY, "initial=phi0.nc"])
    assert sc.initial == str(tmp_path / "phi0.nc")
    check_initial(sc)


def test_a_relative_path_in_a_study_is_relative_to_its_file(tmp_path, monkeypatch):
    from adjointdoc.studies import load_study

    folder = tmp_path / "studies"
    (folder / "scenarios").mkdir(parents=True)
    (folder / "scenarios" / "s.toml").write_text('initial = "a.nc"\n')
    (folder / "one.toml").write_text('scenario_file = "scenarios/s.toml"\n'
                                     '[sweep]\nseed = [1]\n')
    (folder / "two.toml").write_text('[scenario]\ninitial = "b.nc"\n[sweep]\nseed = [1]\n')
    monkeypatch.chdir(tmp_path)
    assert load_study("studies/one.toml").base.initial == str(folder / "scenarios" / "a.nc")
    assert load_study("studies/two.toml").base.initial == str(folder / "b.nc")


def test_a_study_sweeps_the_initial_density(tmp_path):
    from adjointdoc.studies import load_study

    (tmp_path / "s.toml").write_text('methods = ["doc_adjoint"]\n'
                                     '[sweep]\ninitial = ["random", "static_optimum", "joint"]\n')
    cases = load_study(tmp_path / "s.toml").cases()
    assert [c["scenario"]["initial"] for c in cases] == ["random", "static_optimum", "joint"]
    assert len({c["key"] for c in cases}) == 3
    (tmp_path / "bad.toml").write_text('[sweep]\ninitial = ["random", "statc"]\n')
    with pytest.raises(ConfigError, match="sweep key initial: initial='statc' is neither a "
                                          "named initial density"):
        load_study(tmp_path / "bad.toml")


def test_the_default_keeps_the_case_keys_of_before():
    from adjointdoc.studies import case_key

    sc = Scenario().to_dict()
    before = {k: v for k, v in sc.items() if k != "initial"}
    assert case_key(sc, "doc_adjoint", 30) == case_key(before, "doc_adjoint", 30)
    assert case_key({**sc, "initial": "uniform"}, "doc_adjoint", 30) \
        != case_key(sc, "doc_adjoint", 30)


# ------------------------------------------------------------ resources
def test_the_resource_guard_counts_the_initial_work():
    from adjointdoc import resources

    sc = Scenario.quick()
    base = resources.estimate_run(sc)
    static = resources.estimate_run(sc.replace(initial="static_optimum"))
    joint = resources.estimate_run(sc.replace(initial="joint"))
    assert static.operations > base.operations
    assert joint.operations > base.operations
    assert any("initial static optimum" in w.what for w in static.work)
    assert any("joint deployment" in m.what for m in joint.memory)
    # a study prices the key too: it is one of the keys its cases' cost depends on
    assert "initial" in resources.COST_KEYS


@pytest.mark.parametrize("initial", ["static_optimum", "joint"])
def test_a_huge_grid_is_refused_before_the_initial_solve(tmp_path, capsys, initial):
    code, err = _main(capsys, ["run", "nx=100000", "ny=100000", f"initial={initial}",
                               "--out", tmp_path / "out"])
    assert code == 2 and len(err) == 1, err
    assert "the run would need about" in err[0] and "drives it" in err[0], err[0]
    assert not (tmp_path / "out").exists()


def test_a_checkpoint_without_the_initial_key_resumes_as_random(tmp_path, capsys, monkeypatch):
    """A checkpoint whose stored scenario predates a key reads the key's default."""
    from adjointdoc.checkpoint import load_checkpoint, save_checkpoint

    args = [*TINY, "--levels", "1", "--maxiter", "6", "--checkpoint-every", "2"]
    out = tmp_path / "out"
    _run_stopped_at_three(capsys, monkeypatch, args, out)
    path = out / "checkpoint.npz"
    ck = load_checkpoint(path)
    assert ck.scenario.pop("initial") == "random"
    save_checkpoint(path, ck)
    code, err = _main(capsys, ["run", *args, "--resume", "--out", out])
    assert code == 0, err
