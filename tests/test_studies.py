"""Parameter studies: study-file validation, a 2 x 2 study on a real LocalCluster, resuming."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from conftest import assert_cf_file

from adjointdoc import studies
from adjointdoc.errors import ConfigError
from adjointdoc.io import read_netcdf
from adjointdoc.studies import Study, StudyError, load_study, run_study, runner

TINY = """
name = "tiny"
quick = true
methods = ["uniform", "random"]
maxiter = 2

[scenario]
nx = 24
ny = 24
horizon_hours = 2.0
n_headings = 4
n_speeds = 1

[sweep]
n_agents = [20, 50]
sensor_range_km = [3.0, 4.0]
"""


@pytest.fixture
def tiny_file(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    return p


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


# ------------------------------------------------------------------ loading
def test_load_tiny_study(tiny_file):
    st = load_study(tiny_file)
    assert st.name == "tiny"
    assert st.dims == ("n_agents", "sensor_range_km")
    assert st.shape == (2, 2, 2)
    assert st.n_cases == 8
    # quick resolution under the inline table
    assert st.base.nx == 24 and st.base.kernel_supersample == 4
    keys = {c["key"] for c in st.cases()}
    assert len(keys) == 8


def test_scenario_file_and_overrides(tmp_path):
    write(tmp_path, "nx = 30\nny = 28\ngamma = 2\n", "base.toml")
    p = write(tmp_path, 'scenario_file = "base.toml"\n[scenario]\nny = 26\n'
                        '[sweep]\nn_agents = [10, 20]\n')
    st = load_study(p, overrides=["gamma=3"])
    assert (st.base.nx, st.base.ny, st.base.gamma) == (30, 26, 3)
    assert st.name == "s" and st.methods == ("uniform", "random", "doc_adjoint")


@pytest.mark.parametrize(
    "text, match",
    [
        ("methds = ['uniform']", r"unknown study key 'methds'.*Did you mean 'methods'"),
        ("methods = ['uniform', 'doc_adjiont']",
         r"'doc_adjiont' is not one of .*did you mean 'doc_adjoint'"),
        ("methods = 'uniform'", r"methods='uniform' must be a non-empty list"),
        ("methods = []", r"methods=\[\] must be a non-empty list"),
        ("maxiter = 'ten'", r"maxiter='ten' must be an integer >= 1"),
        ("maxiter = 0", r"maxiter=0 must be an integer >= 1"),
        ("quick = 1", r"quick=1 must be true or false"),
        ("output = 3", r"output=3 must be a folder name"),
        ("[sweep]\nn_agent = [1, 2]", r"sweep key 'n_agent' is not a scenario key.*'n_agents'"),
        ("[sweep]\nn_agents = []", r"sweep key n_agents=\[\] must be a non-empty list"),
        ("[sweep]\nn_agents = 10", r"sweep key n_agents=10 must be a non-empty list"),
        ("[sweep]\nn_agents = [10, 10]", r"n_agents=\[10, 10\] repeats a value"),
        ("[sweep]\nn_agents = [10, 'many']", r"sweep key n_agents: .*'many'.*expected int"),
        ("[sweep]\nn_agents = [0, 10]", r"sweep point \{'n_agents': 0\}.*n_agents=0 must be >= 1"),
        ("[sweep]\ngamma = [2, 60]", r"sweep point \{'gamma': 60\}.*1 <= gamma <= n_agents=50"),
        ("[sweep]\nscheme = ['donor', 'upwind']", r"unknown scheme 'upwind'"),
        ("[scenario]\nn_agnts = 3", r"unknown scenario key 'n_agnts'.*'n_agents'"),
        ("[scenario]\nnx = 2.5", r"nx=2.5 has type float; expected int"),
        ("scenario = 3", r"scenario=3 must be a table"),
        ("scenario_file = 'missing.toml'", r"scenario_file='missing.toml'.*does not exist"),
        ("sweep = [1]", r"sweep=\[1\] must be a table"),
        ("name = = 2", r"not valid TOML"),
    ],
)
def test_bad_study_files(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match):
        load_study(write(tmp_path, text))


def test_missing_study_file(tmp_path):
    with pytest.raises(ConfigError, match=r"does not exist; give the path of a .toml file"):
        load_study(tmp_path / "nope.toml")


def test_study_dataclass_is_checked():
    st = Study.from_dict({"sweep": {"gamma": [1, 2]}})
    with pytest.raises(ConfigError, match="maxiter=-1"):
        Study(name="x", base=st.base, maxiter=-1)
    with pytest.raises(ConfigError, match="not both"):
        run_study(st, scheduler="tcp://127.0.0.1:1", workers=1)


def test_case_key_depends_on_every_input(tiny_file):
    st = load_study(tiny_file)
    c = st.cases()[0]
    k = studies.case_key(c["scenario"], c["method"], 2)
    assert k == c["key"]
    assert studies.case_key(c["scenario"], c["method"], 3) != k
    assert studies.case_key({**c["scenario"], "seed": 1}, c["method"], 2) != k
    other = "random" if c["method"] != "random" else "uniform"
    assert studies.case_key(c["scenario"], other, 2) != k


# ------------------------------------------------------------------ running
def test_two_by_two_on_local_cluster_and_resume(tiny_file, tmp_path):
    st = load_study(tiny_file)
    out = tmp_path / "out"
    ds = run_study(st, workers=2, out=out, progress=False)
    assert ds.P_t.dims == ("n_agents", "sensor_range_km", "case")
    assert ds.P_t.shape == (2, 2, 2)
    assert list(ds.case.values) == ["uniform", "random"]
    # keyword selection works on every dimension (a dim named "method" would be
    # taken by sel() as its own nearest-neighbour option and select nothing)
    uniform = ds.P_t.sel(case="uniform")
    assert uniform.dims == ("n_agents", "sensor_range_km")
    np.testing.assert_array_equal(uniform.values, ds.P_t.values[..., 0])
    assert (ds.n_agents.units, ds.sensor_range_km.units) == ("1", "km")
    np.testing.assert_array_equal(ds.n_agents.values, [20, 50])
    assert ds.attrs["n_computed"] == 8
    assert np.all(np.isfinite(ds.P_t)) and np.all((ds.P_t > 0) & (ds.P_t < 1))
    # more sensors and a larger range detect more
    assert np.all(ds.P_t.sel(n_agents=50) > ds.P_t.sel(n_agents=20))
    assert np.all(ds.P_t.sel(sensor_range_km=4.0) > ds.P_t.sel(sensor_range_km=3.0))
    assert set(np.unique(ds.status.values)) == {"evaluated"}

    assert assert_cf_file(out / "tiny.nc")["title"] == "adjointdoc parameter study tiny"
    stored = read_netcdf(out / "tiny.nc")
    table = studies.summary_table(stored).splitlines()
    assert table[0] == ("P_t of study tiny (8 cases: 8 computed now, 0 from the case files, "
                        "0 failed)")
    assert table[1].split() == ["n_agents", "sensor_range_km", "uniform", "random"]
    rows = [line.split() for line in table[2:]]
    assert [(int(r[0]), float(r[1])) for r in rows] == [(20, 3), (20, 4), (50, 3), (50, 4)]
    for r in rows:
        for case, text in zip(("uniform", "random"), r[2:], strict=True):
            p = stored.P_t.sel(n_agents=int(r[0]), sensor_range_km=float(r[1]), case=case)
            assert text == f"{float(p):.4f}"
    holed = stored.copy(deep=True)
    holed.P_t.values[0, 0, 1] = np.nan  # a failed case
    short = studies.summary_table(holed, max_rows=2).splitlines()
    assert short[2].split()[2:] == [f"{float(stored.P_t[0, 0, 0]):.4f}", "failed"]
    assert short[-1] == "... 2 more rows in the NetCDF file" and len(short) == 5
    np.testing.assert_array_equal(stored.P_t.values, ds.P_t.values)
    assert json.loads(stored.attrs["study"])["sweep"]["n_agents"] == [20, 50]

    files = sorted((out / "cases").glob("*.json"))
    assert len(files) == 8
    files[3].unlink()
    again = run_study(st, workers=2, out=out, progress=False)
    assert again.attrs["n_computed"] == 1
    np.testing.assert_allclose(again.P_t.values, ds.P_t.values, rtol=1e-12)

    # nothing to do: no cluster is started and nothing is recomputed
    third = run_study(st, out=out, progress=False)
    assert third.attrs["n_computed"] == 0


def test_large_study_gets_a_zarr_copy(tiny_file, tmp_path, monkeypatch):
    """At ZARR_MIN_CASES cases or more the merged result is also a Zarr store."""
    import xarray as xr
    from distributed import Client, LocalCluster

    monkeypatch.setattr(runner, "ZARR_MIN_CASES", 8)
    st = load_study(tiny_file)
    out = tmp_path / "out"
    with Client(LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                             dashboard_address=None)) as client:
        ds = run_study(st, client=client, out=out, progress=False)
        ds2 = run_study(st, client=client, out=out, progress=False)  # rewrites the store
    assert (out / "tiny.zarr").is_dir() and ds2.attrs["zarr_path"] == str(out / "tiny.zarr")
    z = xr.open_zarr(out / "tiny.zarr").load()
    for v in ("P_t", "iterations", "seconds"):
        np.testing.assert_array_equal(z[v].values, ds[v].values)
    assert not [p for p in out.iterdir() if p.name.startswith(".tiny.zarr")]


def test_existing_scheduler_and_failed_case(tiny_file, tmp_path, monkeypatch):
    """A case that raises is reported, not stored, and is the only one rerun."""
    from distributed import Client, LocalCluster

    st = load_study(tiny_file)
    out = tmp_path / "out"
    real = studies.run_case

    def flaky(scenario, method, maxiter=30):
        if method == "random" and scenario["n_agents"] == 50 and scenario["sensor_range_km"] == 4:
            raise FloatingPointError("boom")
        return real(scenario, method, maxiter)

    # processes=False: the workers live in this process and see the patched function
    # (patched where the runner submits it)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster:
        monkeypatch.setattr(runner, "run_case", flaky)
        with pytest.raises(StudyError, match=r"1 of 8 cases failed.*FloatingPointError: boom"):
            run_study(st, scheduler=cluster.scheduler_address, out=out, progress=False)
        partial = read_netcdf(out / "tiny.nc")
        bad = partial.sel(n_agents=50, sensor_range_km=4.0, case="random")
        assert np.isnan(bad.P_t) and str(bad.status.values) == "failed"
        assert int(np.isfinite(partial.P_t).sum()) == 7
        assert len(list((out / "cases").glob("*.json"))) == 7
        monkeypatch.setattr(runner, "run_case", real)
        with Client(cluster) as client:
            ds = run_study(st, client=client, out=out, progress=False)
    assert ds.attrs["n_computed"] == 1
    assert np.all(np.isfinite(ds.P_t))


def test_killed_worker_case_is_retried(tmp_path):
    """Kill a worker process while it solves a case: the study still completes."""
    import threading
    import time

    import psutil
    from distributed import Client, LocalCluster

    st = Study.from_dict({
        "name": "kill", "quick": True, "methods": ["doc_adjoint"], "maxiter": 6,
        "scenario": {"nx": 24, "ny": 22, "horizon_hours": 4.0, "window_hours": 1.0},
        "sweep": {"n_agents": [20, 30, 40, 50]},
    }, default_name="kill")
    out = tmp_path / "out"
    killed = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      env={"NUMBA_NUM_THREADS": "1"}) as cluster, Client(cluster) as client:
        client.run(lambda: None)  # workers up

        def killer():
            # wait until a case is running, then kill that worker's process
            for _ in range(400):
                busy = [w for w, tasks in client.processing().items() if tasks]
                if busy:
                    pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                    psutil.Process(pid).kill()
                    killed.append(pid)
                    return
                time.sleep(0.05)

        t = threading.Thread(target=killer)
        t.start()
        ds = run_study(st, client=client, out=out, progress=False)
        t.join()
    assert killed, "no worker was killed"
    assert np.all(np.isfinite(ds.P_t)) and ds.attrs["n_failed"] == 0
    assert len(list((out / "cases").glob("*.json"))) == 4


def test_run_case_doc_adjoint_two_iterations():
    sc = load_study_text_base()
    rec = studies.run_case(sc, "doc_adjoint", maxiter=2)
    assert rec["iterations"] == 2 and 0 < rec["P_t"] < 1
    assert set(rec) == {"P_t", "iterations", "seconds", "status"}


def load_study_text_base():
    from adjointdoc.scenario import Scenario

    return Scenario.quick(nx=24, ny=24, horizon_hours=2.0, n_headings=4, n_speeds=1).to_dict()


# ----------------------------------------------------- classical comparison
def test_classical_small_solve_and_crossover():
    pytest.importorskip("casadi")
    from adjointdoc.classical import crossover, solve_classical
    from adjointdoc.scenario import Scenario

    sc = Scenario.quick(n_agents=5, horizon_hours=4.0)
    r = solve_classical(sc, n_tracks=40, coarsen=6, maxiter=200, n_eval_tracks=2000)
    assert r.positions.shape == (sc.n_intervals // 6 + 1, 5, 2)
    assert r.max_speed <= sc.u_max_kmh * (1 + 1e-4)
    assert r.P_t_surrogate >= r.P_t_surrogate_initial
    np.testing.assert_allclose(r.positions[1:] - r.positions[:-1],
                               r.controls * sc.interval_hours * 6, atol=1e-6)
    with pytest.raises(ConfigError, match=r"coarsen=5 must be a positive divisor of the K=24"):
        solve_classical(sc, coarsen=5)
    assert crossover([5, 10, 20], [1.0, 4.0, 16.0], [2.0, 2.0, 2.0]) == pytest.approx(
        np.sqrt(50), rel=1e-12)
    assert np.isnan(crossover([5, 10], [1.0, 1.0], [2.0, 2.0]))
    # a flip back and forth: the crossover is the last change of sign (between 20 and
    # 40, where log(tc / td) goes from log(1/4) to log(4): the geometric midpoint)
    assert crossover([5, 10, 20, 40], [3.0, 1.0, 1.0, 8.0], [2.0, 2.0, 4.0, 2.0]) == pytest.approx(
        np.sqrt(800), rel=1e-12)
    assert crossover([5, 10], [3.0, 3.0], [2.0, 2.0]) == 5.0  # slower everywhere
    assert np.isnan(crossover([5, 10, 20], [3.0, 3.0, 1.0], [2.0, 2.0, 2.0]))  # not at the end


def test_classical_without_casadi(monkeypatch):
    import sys

    from adjointdoc.classical.solve import _casadi

    monkeypatch.setitem(sys.modules, "casadi", None)
    with pytest.raises(ConfigError, match=r"pip install adjointdoc\[classical\]"):
        _casadi()


# --------------------------------------------------------------- plot script
def test_plot_script_ticks_integer_keys_at_their_values(tmp_path):
    """studies/plot_study.py: an integer key gets ticks at its swept values only."""
    import importlib.util
    from pathlib import Path

    import xarray as xr

    path = Path(__file__).parents[1] / "studies" / "plot_study.py"
    spec = importlib.util.spec_from_file_location("plot_study", path)
    plot_study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(plot_study)
    n = np.array([10, 20, 50, 100, 200])
    ds = xr.Dataset({"P_t": (("n_agents", "case"), np.linspace(0.1, 0.9, 10).reshape(5, 2))},
                    coords={"n_agents": n, "case": ["uniform", "random"]})
    ax = plot_study.figure(ds).axes[0]
    np.testing.assert_array_equal(ax.get_xticks(), n)
    ax.figure.canvas.draw()
    assert [t.get_text() for t in ax.get_xticklabels()] == [str(v) for v in n]
    assert ax.get_xscale() == "log" and not len(ax.xaxis.get_minorticklocs())
    lines = {line.get_label(): line.get_ydata() for line in ax.get_lines()}
    np.testing.assert_array_equal(lines["random"], ds.P_t.sel(case="random").values)
    # a float key keeps matplotlib's own ticks
    r = ds.rename(n_agents="sensor_range_km").assign_coords(sensor_range_km=n / 40.0)
    ax = plot_study.figure(r).axes[0]
    assert not np.array_equal(ax.get_xticks(), n / 40.0)


def test_case_estimate_prices_the_iterations_the_method_runs():
    """The sweep runs five times the study's maxiter; its estimate must price as many."""
    from adjointdoc.methods import METHODS, Budget
    from adjointdoc.methods.budget import SWEEP_ITERATION_FACTOR
    from adjointdoc.resources import estimate_case
    from adjointdoc.scenario import Scenario

    sc = Scenario.quick()
    n = 30 * SWEEP_ITERATION_FACTOR
    assert METHODS["doc_fbsm"].iterations(Budget.for_study(30)) == n
    assert METHODS["doc_adjoint"].iterations(Budget.for_study(30)) == 30
    fbsm = estimate_case(sc, "doc_fbsm", 30).operations
    assert fbsm == pytest.approx(
        estimate_case(sc, "doc_adjoint", n, optimiser="fbsm").operations, rel=1e-12)
    assert fbsm > 2 * estimate_case(sc, "doc_adjoint", 30, optimiser="fbsm").operations
