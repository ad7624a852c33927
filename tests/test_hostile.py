"""Hostile input: resource guards, values that used to crash later, loaded
solutions, output paths and arguments, colliding runs, file modes and API corners.

The rows here are rows of the bad-input table in ``docs/robustness.md`` too
(``test_robustness.test_table_matches_docs`` reads :data:`ROWS` and
:data:`MAIN_ROWS`). :data:`ROWS` raise in-process; :data:`MAIN_ROWS` go through
``adjointdoc.cli.main`` in this process (exit 2, one line on stderr, nothing
written). The subprocess tests at the end draw scenario keys with hostile values
and run them through the real command line under ``ulimit -v`` 8 GB.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import zero_control_solution
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from adjointdoc import cli
from adjointdoc.errors import (
    ConfigError,
    OutputError,
    ResourceError,
    ShapeError,
    ValidationError,
)
from adjointdoc.grid import Grid
from adjointdoc.io import optimum_dataset
from adjointdoc.locking import LOCK_NAME, OutputLock
from adjointdoc.resources import Limits
from adjointdoc.scenario import BOUNDS, INT64_MAX, Scenario

TINY = ["nx=24", "ny=24", "horizon_hours=2", "n_headings=4", "n_speeds=1",
        "kernel_supersample=2"]
G = Grid(8, 8, 10.0, 10.0)


# ----------------------------------------------------------- solution files
def _solution(**change):
    """A valid solution Dataset of the TINY scenario (uniform density), then ``change``."""
    import xarray as xr

    from adjointdoc.detection import TargetModel

    sc = Scenario.quick().with_overrides(TINY)
    model = TargetModel.from_scenario(sc)
    g, K = sc.grid, sc.n_intervals
    phi = np.broadcast_to(g.uniform(), (K + 1, *g.shape)).copy()
    ds = xr.Dataset({"density": (("time", "y", "x"), phi)},
                    coords={"time": np.arange(K + 1) * sc.interval_hours, **g.coords()},
                    attrs={"scenario": json.dumps(sc.to_dict())})
    ds = ds.assign(model.to_dataset_vars())
    ds.attrs.update(model.to_attrs())
    for what, value in change.items():
        if what == "cell":  # (level, j, i, value)
            k, j, i, v = value
            ds["density"].values[k, j, i] = v
        elif what == "scale":
            ds["density"] = ds["density"] * value
        elif what == "attr":
            ds.attrs.update(value)
        elif what == "shift_x":
            ds = ds.assign_coords(x=ds.x.values + value)
        elif what == "no_time":
            ds = ds.isel(time=0, drop=True)
    return ds


def _validate(ds):
    from adjointdoc.io import validate_solution

    return validate_solution(ds, "sol.nc")


def _study(n_agents: int, seeds: int, limits: Limits):
    from adjointdoc.studies import Study

    return Study(name="big", base=Scenario.quick(), methods=("uniform",), limits=limits,
                 sweep={"n_agents": list(range(10, 10 + n_agents)),
                        "seed": list(range(seeds))})


def _toml_bytes(t: Path, data: bytes) -> Path:
    p = t / "scenario.toml"
    p.write_bytes(data)
    return p


def _held_twice(t: Path):
    with OutputLock(t, "run"):
        OutputLock(t, "paper").acquire()


#: (id, callable(tmp_path), exception class, message regex)
ROWS = [
    ("seed-negative", lambda t: Scenario(seed=-1), ValidationError,
     r"seed=-1 must be >= 0 \(allowed: 0 <= seed <= 2\*\*63 - 1\)"),
    ("integer-beyond-int64", lambda t: Scenario(n_agents=2**63, gamma=3), ValidationError,
     r"n_agents=9223372036854775808 is above the largest allowed value .* NetCDF attribute"),
    ("float-overflow-toml", lambda t: Scenario.from_toml(_toml_bytes(t, b"Lx = 1" + b"0" * 400)),
     ConfigError, r"Lx=10000000\.\.\.\(401 digits\) is too large for a double-precision float"),
    ("toml-integer-too-long",
     lambda t: Scenario.from_toml(_toml_bytes(t, b"Lx = 1" + b"0" * 5000)), ConfigError,
     r"is not valid TOML: Exceeds the limit \(4300 digits\)"),
    ("length-above-bound", lambda t: Scenario(Lx=1e7), ValidationError,
     r"Lx=10000000.0 is above the largest allowed value \(allowed: 1e-06 <= Lx <= 1e\+06 km\)"),
    ("window-stride-beyond-horizon", lambda t: Scenario(window_stride_intervals=100),
     ValidationError, r"window_stride_intervals=100 is beyond the last window start \(60 "
                      r"intervals.*only the window at t = 0 would be scored"),
    ("heading-kappa-too-concentrated", lambda t: Scenario(heading_kappa=1e5), ValidationError,
     r"heading_kappa=100000 is too concentrated for n_headings=16.*heading_kappa <= 3\.12"),
    ("gamma-poisson-overflow", lambda t: Scenario(n_agents=10**7, gamma=60), ValidationError,
     r"gamma=60 with n_agents=10000000 and windows of 12 intervals is beyond the "
     r"double-precision range of the Poisson detection probability .* use gamma <= \d+"),
    ("gamma-above-171", lambda t: Scenario(n_agents=1000, gamma=200), ValidationError,
     r"gamma=200 is above the largest allowed value .*\(gamma - 1\)!"),
    ("components-above-cells", lambda t: Scenario(n_components=10**8), ValidationError,
     r"n_components=100000000 exceeds the 16384 cells of the 128 x 128 grid"),
    ("interval-underflow", lambda t: Scenario(interval_minutes=1e-320), ValidationError,
     r"interval_minutes=1e-320 gives inf control intervals, more than the 2\*\*53"),
    ("horizon-shorter-than-interval", lambda t: Scenario(interval_minutes=1e13),
     ValidationError, r"horizon_hours=12.0 is shorter than one control interval"),
    ("scenario-not-utf8", lambda t: Scenario.from_toml(_toml_bytes(t, b"\xffgamma = 3\n")),
     ConfigError, r"scenario\.toml is not UTF-8 text \(byte 0 is 0xff\)"),
    ("scenario-is-folder", lambda t: Scenario.from_toml(t), ConfigError,
     r"is a folder; give the path of a TOML file"),
    ("study-too-many-cases", lambda t: _study(1000, 1000, Limits(4e9)), ResourceError,
     r"the study has 1000000 cases \(sweep: n_agents \(1000 values\) x seed \(1000 values\) "
     r"x 1 method\), with records of about 12 GB.*--max-memory-gb"),
    ("limit-option-invalid", lambda t: Limits.default(max_work=0), ValidationError,
     r"--max-work 0 must be a positive finite number"),
    ("solution-nan-cell", lambda t: _validate(_solution(cell=(3, 2, 2, np.nan))),
     ValidationError, r"sol\.nc: density has 1 NaN or inf values \(first at time level 3\)"),
    ("solution-negative-cell", lambda t: _validate(_solution(cell=(0, 1, 1, -1e-3))),
     ValidationError, r"density has negative values \(min -0\.001 at time level 0\)"),
    ("solution-twice-the-mass", lambda t: _validate(_solution(scale=2.0)), ValidationError,
     r"density level 0 integrates to 2, not 1"),
    ("solution-all-zero", lambda t: _validate(_solution(scale=0.0)), ValidationError,
     r"density level 0 integrates to 0, not 1"),
    ("solution-coordinates-disagree", lambda t: _validate(_solution(shift_x=0.5)), ConfigError,
     r"coordinate x \(24 cells, 2\.375 \.\. 88\.625 km\) disagrees with its scenario"),
    ("solution-no-time-dimension", lambda t: _validate(_solution(no_time=True)), ShapeError,
     r"density has dimensions \('y', 'x'\); a solution density lies on \(time, y, x\)"),
    ("solution-non-numeric-attribute", lambda t: _validate(_solution(attr={"n_agents": "fifty"})),
     ConfigError, r"attribute n_agents='fifty' has type str; expected a non-negative integer"),
    ("solution-attribute-disagrees", lambda t: _validate(_solution(attr={"gamma": 2})),
     ConfigError, r"attribute gamma=2 disagrees with its scenario \(gamma=3\)"),
    ("gaussian-centred-outside", lambda t: G.gaussian((500.0, 5.0), 4.0), ValidationError,
     r"mean \(500, 5\) km .* has no mass on the region \[0, 10\] x \[0, 10\] km: its mean lies "
     r"490 km \(245 standard deviations\) outside"),
    ("target-nan", lambda t: _terminal_target(np.full((8, 8), np.nan)), ValidationError,
     r"target has 64 NaN or inf values; a reference density must be finite"),
    ("target-wrong-shape", lambda t: _terminal_target(np.ones((5, 5))), ShapeError,
     r"target has shape \(5, 5\), expected \(ny, nx\) = \(8, 8\)"),
    ("output-folder-locked", _held_twice, OutputError,
     rf"is in use by another process \(PID {os.getpid()}, adjointdoc run"),
]


def _terminal_target(target):
    from adjointdoc.adjoint import ReducedFunctional
    from adjointdoc.objectives import TerminalTrackingTerm
    from adjointdoc.transport import TransportProblem

    p = TransportProblem(G, 0.1, 2, 1.0)
    return ReducedFunctional(p, G.uniform(), TerminalTrackingTerm(target)).value(
        p.zero_control())


@pytest.mark.parametrize(("make", "exc", "match"), [pytest.param(*r[1:], id=r[0]) for r in ROWS])
def test_bad_input_hostile(tmp_path, make, exc, match):
    from adjointdoc.errors import AdjointdocError

    with pytest.raises(exc, match=match) as info:
        make(tmp_path)
    assert isinstance(info.value, AdjointdocError)
    assert "\n" not in str(info.value)


# -------------------------------------------------- the command line, in-process
def _file(t: Path, name: str, data: bytes | str = b"") -> Path:
    p = t / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p


def _study_file(t: Path, sweep: str = "n_agents = [10, 20]") -> Path:
    return _file(t, "st.toml", f'name = "s"\nquick = true\nmethods = ["uniform"]\n'
                               f'[sweep]\n{sweep}\n')


def _nc(t: Path, ds) -> Path:
    p = t / "sol.nc"
    ds.to_netcdf(p, engine="netcdf4")
    return p


def _outputs_of(t: Path, command: str) -> Path:
    from adjointdoc.locking import OUTPUTS

    d = t / "out"
    for name in OUTPUTS[command]:
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        if name == "cases":
            (d / name).mkdir()
        else:
            (d / name).write_bytes(b"")
    return d


#: locks the rows hold while the command runs, released by the test
_HELD: list[OutputLock] = []


def _while_locked(t: Path):
    _HELD.append(OutputLock(_file(t, "out/x").parent, "run").acquire())
    return ["run", *TINY, "--out", t / "out"]


#: (id, callable(tmp_path) -> argv, substring of the one-line message)
MAIN_ROWS = [
    ("cli-run-huge-grid", lambda t: ["run", "nx=100000", "ny=100000", "--out", t / "out"],
     "drives it (at 128 it would need"),
    ("cli-run-long-horizon", lambda t: ["run", "horizon_hours=100000", "--out", t / "out"],
     "horizon_hours=100000.0 drives it"),
    ("cli-run-substeps", lambda t: ["run", "u_max_kmh=360000", "--out", t / "out"],
     "backward-sweep substeps (3.965e+05 substeps"),
    ("cli-run-many-headings", lambda t: ["run", "n_headings=1000000", "--out", t / "out"],
     "n_headings=1000000 drives it"),
    ("cli-run-many-components",
     lambda t: ["run", "n_components=100000000", "--out", t / "out"],
     "n_components=100000000 exceeds the 16384 cells"),
    ("cli-run-supersample", lambda t: ["run", "kernel_supersample=100000", "--out", t / "out"],
     "kernel_supersample=100000 drives it"),
    ("cli-run-many-speeds", lambda t: ["run", "n_speeds=100000", "--out", t / "out"],
     "n_speeds=100000 drives it"),
    ("cli-run-maxiter-huge", lambda t: ["run", "--maxiter", "1000000000", "--out", t / "out"],
     "maxiter=1000000000 drives it (at 200 it would need"),
    ("cli-run-maxiter-negative", lambda t: ["run", "--maxiter", "-3", "--out", t / "out"],
     "--maxiter -3 must be >= 1"),
    ("cli-run-usage-error", lambda t: ["run", "--maxiter", "abc", "--out", t / "out"],
     "argument --maxiter: invalid int value: 'abc' (see 'adjointdoc run --help')"),
    ("cli-run-seed-beyond-int64", lambda t: ["run", f"seed={2**63}", "--out", t / "out"],
     "the largest integer NumPy's int64 and a NetCDF attribute hold"),
    ("cli-run-fbsm-without-effort",
     lambda t: ["run", "control_effort=0", "--method", "fbsm", "--out", t / "out"],
     "the scenario has control_effort=0; set e.g. control_effort=1e-5"),
    ("cli-run-scenario-not-utf8",
     lambda t: ["run", _file(t, "s.toml", b"\xfe\xffgamma = 3"), "--out", t / "out"],
     "is not UTF-8 text"),
    ("cli-run-scenario-is-folder", lambda t: ["run", t, "--out", t / "out"],
     "is a folder; give the path of a TOML file"),
    ("cli-run-memory-limit",
     lambda t: ["run", *TINY, "--max-memory-gb", "0.001", "--out", t / "out"],
     "above the limit of 0.001 GB (--max-memory-gb)"),
    ("cli-run-into-paper-folder", lambda t: ["run", *TINY, "--out", _outputs_of(t, "paper")],
     "holds the outputs of 'adjointdoc paper' (table1.csv, fig1.nc)"),
    ("cli-run-folder-locked", _while_locked,
     f"is in use by another process (PID {os.getpid()}, adjointdoc run"),
    ("cli-paper-into-run-folder", lambda t: ["paper", "--quick", "--out", _outputs_of(t, "run")],
     "holds the outputs of 'adjointdoc run' (solution.nc, checkpoint.npz)"),
    ("cli-plot-no-extension", lambda t: ["plot", "x.nc", "-o", t / "figure"],
     "has no file extension, which picks the image format"),
    ("cli-plot-unknown-extension", lambda t: ["plot", "x.nc", "-o", t / "figure.xyz"],
     "'.xyz' is not an image format matplotlib writes"),
    ("cli-plot-output-folder", lambda t: ["plot", "x.nc", "-o", t],
     "is a folder; give a file name such as"),
    ("cli-plot-impossible-path",
     lambda t: ["plot", "x.nc", "-o", _file(t, "afile") / "sub" / "p.png"], "is a file"),
    ("cli-study-out-is-file",
     lambda t: ["study", _study_file(t), "--out", _file(t, "afile")],
     "afile' is a file; give a folder"),
    ("cli-study-out-impossible",
     lambda t: ["study", _study_file(t), "--out", _file(t, "afile") / "sub"],
     "cannot create the output folder"),
    ("cli-study-malformed-scheduler",
     lambda t: ["study", _study_file(t), "--scheduler", "tcp//head:8786"],
     "--scheduler 'tcp//head:8786' is not a Dask scheduler address"),
    ("cli-study-too-much-work",
     lambda t: ["study", _study_file(t, "n_agents = [10, 20]\nseed = [1, 2, 3]"),
                "--max-work", "1e8", "--out", t / "out"],
     "would take about"),
    ("cli-evaluate-nan-density",
     lambda t: ["evaluate", _nc(t, _solution(cell=(3, 2, 2, np.nan)))],
     "density has 1 NaN or inf values"),
    ("cli-evaluate-twice-the-mass", lambda t: ["evaluate", _nc(t, _solution(scale=2.0))],
     "integrates to 2, not 1"),
    ("cli-evaluate-non-numeric-attribute",
     lambda t: ["evaluate", _nc(t, _solution(attr={"gamma": "three"}))],
     "attribute gamma='three' has type str"),
]


@pytest.mark.parametrize(("make", "match"), [pytest.param(*r[1:], id=r[0]) for r in MAIN_ROWS])
def test_bad_input_main(tmp_path, capsys, make, match):
    argv = [str(a) for a in make(tmp_path)]
    before = sorted(p.name for p in (tmp_path / "out").glob("*")) \
        if (tmp_path / "out").is_dir() else None
    try:
        code = cli.main(argv)
    except SystemExit as e:  # argparse's usage errors
        code = e.code
    finally:
        while _HELD:
            _HELD.pop().release()
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"adjointdoc {argv[0]}: error:"), err
    assert match in lines[0], lines[0]
    after = sorted(p.name for p in (tmp_path / "out").glob("*")) \
        if (tmp_path / "out").is_dir() else None
    # nothing written, no folder made, no lock left (a held lock is released above)
    assert after == before or (after == ["x"] and before == [LOCK_NAME, "x"])


# --------------------------------------------------------- the resource model
def test_memory_estimate_bounds_what_numpy_allocates():
    """The estimate bounds the traced allocations of a small run from above, within 4x."""
    import tracemalloc

    from adjointdoc.doc import doc_functional
    from adjointdoc.optimize import minimize
    from adjointdoc.resources import estimate_run

    def solve(sc, method):
        J = doc_functional(sc)
        # enough iterations to fill the L-BFGS memory and the Anderson history
        res = minimize(J, J.problem.zero_control(), method=method, maxiter=12, rtol=0.0)
        optimum_dataset(res, J)

    # load the compiled kernels first: their code is the libraries' memory, not the run's
    for method in ("projected_lbfgs", "fbsm", "lbfgsb"):
        solve(Scenario.quick().with_overrides(["nx=16", "ny=16", "horizon_hours=2"]), method)
    sc = Scenario.quick().with_overrides(["nx=32", "ny=30", "horizon_hours=4"])
    for method in ("projected_lbfgs", "fbsm", "lbfgsb"):
        est = estimate_run(sc, method, 12)
        tracemalloc.start()
        try:
            solve(sc, method)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        print(f"{method}: traced peak {peak / 1e6:.1f} MB, estimate "
              f"{est.memory_bytes / 1e6:.1f} MB")
        assert peak <= est.memory_bytes <= 4 * peak, method


def test_memory_estimate_follows_the_kernel_spectra_budget(monkeypatch):
    """Over the budget the estimate holds one chunk of kernel spectra, as the sweep does.

    The sweep's own chunk buffers at a budget of 0 bytes (a fresh model, so no
    planes are kept) are at most the estimate's item, which is below the kept
    spectra; the streamed estimate also prices the kernel transforms of every
    sweep.
    """
    from adjointdoc.detection import TargetModel, probability_and_derivative, sweep
    from adjointdoc.detection.kernels import spectra
    from adjointdoc.resources import costs as rm
    from adjointdoc.resources import estimate_run

    sc = Scenario.quick()

    def item(est, name, work=False):
        return next(i.amount for i in (est.work if work else est.memory)
                    if i.what.startswith(name))

    kept = estimate_run(sc, maxiter=10)
    monkeypatch.setattr(rm, "SPECTRA_BYTES", 0)
    streamed = estimate_run(sc, maxiter=10)
    assert item(streamed, "kernel spectra") < item(kept, "kernel spectra")
    assert item(streamed, "detection FFTs", True) > item(kept, "detection FFTs", True)
    model, grid = TargetModel.from_scenario(sc), sc.grid
    seen = []
    chunk = sweep.SweepPlanes.chunk

    def spy(self, j0, j1):
        out = chunk(self, j0, j1)
        seen.append(self._buf[0].nbytes + self._buf[1].nbytes)
        return out

    monkeypatch.setattr(sweep.SweepPlanes, "chunk", spy)
    phi = np.full((model.n_intervals + 1, *grid.shape), 1.0 / grid.area)
    vel = np.zeros((model.n_intervals, 2, *grid.shape))
    probability_and_derivative(phi, model, grid, spectra_bytes=0, velocity=vel)
    whole = spectra(model, grid).front_nbytes("double")
    assert seen and max(seen) < whole
    assert max(seen) <= item(streamed, "kernel spectra")


@pytest.mark.parametrize("key", ["nx", "ny", "horizon_hours", "u_max_kmh", "n_headings",
                                 "n_speeds", "kernel_supersample", "heading_modes",
                                 "speed_max_kmh", "sensor_range_km"])
def test_the_key_that_drives_the_cost_is_named(key):
    """Scale one key until the run is refused: the refusal names that key and the options."""
    from adjointdoc.resources import check, estimate_run

    sc = Scenario()
    v = getattr(sc, key)
    factor = 2.0 if key != "n_headings" else 4.0
    for _ in range(200):
        v = type(v)(v * factor)
        try:
            big = sc.replace(**{key: v})
        except ValidationError:
            pytest.fail(f"{key}={v} became invalid before it became too costly")
        try:
            check(estimate_run(big), Limits(4e9, 1e14), scenario=big,
                  estimate_of=lambda d, o: estimate_run(d))
        except ResourceError as e:
            msg = str(e)
            break
    else:
        pytest.fail(f"{key} never became too costly")
    assert f"{key}={v!r} drives it" in msg and re.search(r"--max-(memory-gb|work) \S+", msg)


def test_study_plan_and_guard_are_fast_for_a_million_cases():
    """A 10^6-case study is refused (or planned) from its sweep structure, in well under 10 s."""
    from adjointdoc.studies.runner import _cost_groups, check_study

    t0 = time.perf_counter()
    st = _study(1000, 1000, Limits(100e9, 5e12))
    with pytest.raises(ResourceError, match=r"the study's 1000000 cases .* would take about"):
        check_study(st, _cost_groups(st), 2, st.limits)
    assert time.perf_counter() - t0 < 10


# ------------------------------------------------------------- locks, modes
def test_stale_lock_of_a_dead_process_is_taken_over_with_a_warning(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": dead.pid, "command": "run",
                                                  "started": time.time() - 60}))
    said = []
    with OutputLock(tmp_path, "run", warn=said.append):
        held = json.loads((tmp_path / LOCK_NAME).read_text())
        assert held["pid"] == os.getpid() and held["command"] == "run"
        with pytest.raises(OutputError, match=rf"PID {os.getpid()}"):
            OutputLock(tmp_path, "run").acquire()
    assert len(said) == 1
    assert "took over the stale lock" in said[0] and f"PID {dead.pid}" in said[0]
    assert "no longer running" in said[0]
    assert not (tmp_path / LOCK_NAME).exists()  # released: the file is gone
    with OutputLock(tmp_path, "paper", warn=said.append):  # and can be taken again
        pass
    assert len(said) == 1


def test_second_process_is_refused_with_the_holders_pid(tmp_path):
    """The lock holds across processes: a child holds it, this process is refused."""
    code = ("import sys, time; from adjointdoc.locking import OutputLock; "
            "l = OutputLock(sys.argv[1], 'run').acquire(); print('held', flush=True); "
            "time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE,
                         text=True)
    try:
        assert p.stdout.readline().strip() == "held"
        with pytest.raises(OutputError, match=rf"in use by another process \(PID {p.pid}, "
                                              r"adjointdoc run, started"):
            OutputLock(tmp_path, "run").acquire()
    finally:
        p.kill()
        p.wait()
    with OutputLock(tmp_path, "run", warn=lambda m: None):  # the kernel dropped its lock
        pass


@pytest.mark.parametrize(("umask", "mode"), [(0o022, 0o644), (0o077, 0o600)])
def test_outputs_honour_the_umask(tmp_path, umask, mode):
    from adjointdoc.checkpoint import Checkpoint, save_checkpoint
    from adjointdoc.io import atomic_write_text, write_netcdf
    from adjointdoc.transport import TransportProblem

    old = os.umask(umask)
    try:
        paths = [write_netcdf(zero_control_solution(TransportProblem(G, 0.1, 2, 1.0), G.uniform()),
                              tmp_path / "sol.nc"),
                 atomic_write_text(tmp_path / "summary.json", "{}"),
                 save_checkpoint(tmp_path / "c.npz",
                                 Checkpoint(control=np.zeros(3), iteration=1, method="fbsm",
                                            J=1.0, history={}, state={}))]
    finally:
        os.umask(old)
    assert [oct(os.stat(p).st_mode & 0o777) for p in paths] == [oct(mode)] * 3


# ---------------------------------------------------- exits of the last resort
def test_unexpected_exception_is_one_line_with_the_traceback_in_a_file(monkeypatch, capsys):
    def broken(args):
        raise RuntimeError("something\nthat spans lines")

    monkeypatch.setattr(cli.parser, "cmd_verify", broken)  # where the parser binds it
    monkeypatch.setattr(sys, "argv", ["adjointdoc", "verify"])
    assert cli.main(["verify"]) == cli.EXIT_INTERNAL == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    m = re.fullmatch(r"adjointdoc verify: internal error \(a bug, exit 4\): RuntimeError: "
                     r"something that spans lines; the full traceback is in (\S+); please "
                     r"report it", err[0])
    assert m, err[0]
    log = Path(m.group(1))
    try:
        text = log.read_text()
        assert "Traceback (most recent call last)" in text and "in broken" in text
    finally:
        log.unlink()


def test_interrupt_before_the_first_checkpoint_does_not_point_at_one(tmp_path, monkeypatch,
                                                                    capsys):
    def interrupted(*a):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli.commands, "_solve", interrupted)
    out = tmp_path / "out"
    assert cli.main(["run", *TINY, "--out", str(out), "--checkpoint-every", "7"]) == 130
    err = capsys.readouterr().err
    assert "--resume" not in err and "no checkpoint was written yet" in err
    assert "after 7 iterations" in err and not (out / "checkpoint.npz").exists()
    assert not (out / LOCK_NAME).exists()  # the lock is released on the interrupt


# ------------------------------------------ valid edges survive what comes later
def _largest_gamma(n_agents: int) -> dict:
    """The largest gamma the scenario accepts for ``n_agents`` (searched with the validator)."""
    base = Scenario.quick().with_overrides(TINY)
    g = min(n_agents, 171)
    while g > 1:
        try:
            base.replace(n_agents=n_agents, gamma=g)
            return {"n_agents": n_agents, "gamma": g}
        except ValidationError:
            g -= 1
    return {"n_agents": n_agents, "gamma": 1}


EDGES = {
    "seed": lambda: {"seed": INT64_MAX},
    "largest-gamma-of-most-agents": lambda: _largest_gamma(INT64_MAX),
    "largest-gamma": lambda: _largest_gamma(1000),
    "largest-kappa": lambda: {"heading_kappa": 600 / (1 - math.cos(math.pi / 4)) * (1 - 1e-9)},
    "largest-stride": lambda: {"horizon_hours": 3.0, "window_hours": 1.0,
                               "window_stride_intervals": 12},
    "smallest-sigma": lambda: {"component_sigma_km": 1e-6},
}


@pytest.mark.parametrize("edge", EDGES.values(), ids=EDGES.keys())
def test_valid_edge_values_survive_the_model_the_probability_and_the_file(tmp_path, edge):
    """Values at the edge of the allowed range: no NaN, no crash when the result is written."""
    import xarray as xr

    from adjointdoc._kernels.detection import poisson_terms
    from adjointdoc.detection import TargetModel, probability_and_derivative
    from adjointdoc.io import read_netcdf, write_netcdf
    from adjointdoc.scenario import random_mixture_density

    base = Scenario.quick().with_overrides(TINY).to_dict()
    sc = Scenario.from_dict({**base, **edge()})
    model = TargetModel.from_scenario(sc)
    assert np.all(np.isfinite(model.heading_pdf)) and np.all(model.heading_pdf.sum(1) > 0)
    g = sc.grid
    assert abs(g.integrate(random_mixture_density(sc)) - 1) < 1e-12
    # all the mass in one cell: coverage factors near 1
    phi = np.zeros(g.shape)
    phi[12, 12] = 1 / g.cell_area
    P, dP, _ = probability_and_derivative(np.broadcast_to(phi, (sc.n_intervals, *g.shape)),
                                          model, g, coverage_model="piece_sum")
    assert 0.0 <= P <= 1.0 and np.all(np.isfinite(dP))
    # the distinct-sensor coverage of the same cell moving at the top speed
    vel = np.full((sc.n_intervals, 2, *g.shape), sc.u_max_kmh / np.sqrt(2))
    P, dP, dv = probability_and_derivative(np.broadcast_to(phi, (sc.n_intervals + 1, *g.shape)),
                                           model, g, velocity=vel)
    assert 0.0 <= P <= 1.0 and np.all(np.isfinite(dP)) and np.all(np.isfinite(dv))
    # and the Poisson terms over the whole range of c, up to the bound M of a following density
    c = np.array([0.0, 1e-300, 1e-3, 0.5, 1.0, float(sc.window_intervals)])[None, None, :]
    N = float(sc.n_agents)
    corr = c.copy()  # overwritten with the gradient weights
    total = poisson_terms(corr, corr.shape[2], N, sc.gamma, np.ones(1))
    assert np.isfinite(total) and np.all(np.isfinite(corr))
    ds = xr.Dataset(model.to_dataset_vars(), attrs={**model.to_attrs(), "seed": sc.seed,
                                                    "scenario": json.dumps(sc.to_dict())})
    back = read_netcdf(write_netcdf(ds, tmp_path / "m.nc"))
    assert back.attrs["seed"] == sc.seed and back.attrs["n_agents"] == sc.n_agents


# ------------------------------------ drawn hostile values, through the command line
#: keys whose huge values stay valid and cheap up to 2**63 - 1
_HUGE_OK = {"n_agents", "seed"}
_CHOICES = {"scheme": ("donor", "muscl"), "limiter": ("minmod", "vanleer"),
            "stepper": ("euler", "ssprk2"), "detection_form": ("poisson", "binomial")}
_TEXT = st.text(alphabet=st.characters(blacklist_categories=("Cs", "Cc")), max_size=30)


def _invalid_for_default(key: str, v) -> bool:
    """Values of keys bounded only together with others (the default scenario's partners)."""
    if key == "horizon_hours":
        return abs(v * 6 - round(v * 6)) > 1e-6 or v < 2.0
    if key == "interval_minutes":
        n = 720.0 / v
        return abs(n - round(n)) > 1e-6 * max(1.0, n) or v > 120.0
    if key == "window_hours":
        return abs(v * 6 - round(v * 6)) > 1e-6 or v > 12.0
    if key == "sensor_step_seconds":
        return v > 600.0
    if key == "heading_kappa":
        return v > 600 / (1 - math.cos(math.pi / 16))
    if key == "speed_min_kmh":
        return v > 33.0
    if key == "speed_max_kmh":
        return v < 10.0
    if key == "gamma":
        return v > 50
    return False


#: values that are invalid with the default scenario's other keys (ranges that make it so)
_CROSS = {
    "gamma": st.integers(51, 10**6),
    "sensor_step_seconds": st.floats(600.001, 1e300),
    "heading_kappa": st.floats(31226.0, 1e300),
    "speed_min_kmh": st.floats(33.01, 1e6),
    "speed_max_kmh": st.floats(1e-3, 9.99),
}


@st.composite
def hostile(draw):
    """(key, command-line text, TOML literal) of a value the scenario must refuse."""
    key = draw(st.sampled_from(sorted(BOUNDS) + sorted(_CHOICES)))
    if key in _CHOICES:
        s = draw(_TEXT.filter(lambda s: s.strip().strip("'\"") not in _CHOICES[key]
                              and "=" not in s))
        kind = draw(st.sampled_from(["text", "number", "huge"]))
        if kind == "number":
            return key, "17", "17"
        if kind == "huge":
            s = "x" * draw(st.integers(1000, 100_000))
        return key, s, json.dumps(s)
    lo, lo_in, hi, _ = BOUNDS[key]
    is_int = isinstance(getattr(Scenario(), key), int)
    kind = draw(st.sampled_from(["type", "below", "above", "huge", "cross"]))
    if kind == "cross" and key not in ("horizon_hours", "interval_minutes", "window_hours",
                                       "sensor_step_seconds", "heading_kappa", "speed_min_kmh",
                                       "speed_max_kmh", "gamma"):
        kind = "huge"
    if kind == "type":
        text = draw(st.sampled_from(["abc", "", "1,5", "[1]", "true", "0x10", "ünï"]
                                    + (["1.5", "nan", "inf", "1e3"] if is_int else [])))
        toml = draw(st.sampled_from(['"abc"', "true", "[1, 2]", "{ a = 1 }", "1979-05-27"]
                                    + (["1.5", "nan", "-inf"] if is_int else [])))
        return key, text, toml
    if kind == "below":
        if is_int:
            v = int(lo) - 1 - draw(st.integers(0, 10**30))
            return key, str(v), str(v)
        if lo == 0 and not lo_in:
            v = -draw(st.floats(0.0, 1e300))
        elif lo == 0:
            v = -draw(st.floats(1e-300, 1e300))
        elif lo < 0:  # a negative bound (e.g. a turn rate): anything further below it
            v = draw(st.floats(-1e300, lo, exclude_max=True))
        else:
            v = draw(st.floats(0.0, lo, exclude_max=True))
        text = draw(st.sampled_from([repr(v), "nan", "-inf"]))
        return key, text, {"nan": "nan", "-inf": "-inf"}.get(text, repr(v))
    if kind == "above" and not math.isinf(hi):
        v = (int(hi) + 1 + draw(st.integers(0, 10**30))) if is_int \
            else hi * (1 + draw(st.floats(1e-9, 1e300)))
        return key, repr(v), repr(v)
    if kind == "cross":
        v = draw(_CROSS.get(key, st.floats(1e-3, 1e6)).filter(
            lambda v: _invalid_for_default(key, v)))
        return key, repr(v), repr(v)
    # huge: ten to a power beyond what the key allows or the machine affords
    k = draw(st.integers(19 if key in _HUGE_OK else 12, 400))
    text = ("1" + "0" * k) if is_int else f"1e{k}"
    return key, text, text


def _ulimit_8gb():
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (8 * 2**30, 8 * 2**30))


def _through_the_cli(tmp: Path, key: str, text: str, toml: str, via_file: bool):
    out = tmp / "out"
    if via_file:
        f = tmp / "hostile.toml"
        f.write_text(f"{key} = {toml}\n")
        args = [str(f)]
    else:
        args = [f"{key}={text}"]
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "adjointdoc.cli", "run", *args, "--out",
                          str(out)], capture_output=True, text=True, env=env, timeout=30,
                         preexec_fn=_ulimit_8gb)
    took = time.monotonic() - t0
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, (key, text, res.stderr[-2000:])
    assert "Traceback" not in res.stderr and len(lines) == 1, res.stderr[-2000:]
    assert lines[0].startswith("adjointdoc run: error:"), lines[0]
    # the message names the user's key (a TOML syntax error cannot: it precedes the keys)
    assert key in lines[0] or "is not valid TOML" in lines[0], lines[0]
    assert not out.exists() and took < 30
    return lines[0]


def _drawn_inputs_are_refused(tmp_path_factory, case, via_file):
    key, text, toml = case
    _through_the_cli(tmp_path_factory.mktemp("h"), key, text, toml, via_file)


@settings(max_examples=8, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=hostile(), via_file=st.booleans())
def test_drawn_hostile_values_are_refused_by_the_command_line(tmp_path_factory, case, via_file):
    """Exit 2, one line naming the key, no traceback, < 30 s, under ulimit -v 8 GB."""
    _drawn_inputs_are_refused(tmp_path_factory, case, via_file)


@pytest.mark.slow
@settings(max_examples=200, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=hostile(), via_file=st.booleans())
def test_drawn_hostile_values_are_refused_by_the_command_line_many(tmp_path_factory, case,
                                                                    via_file):
    _drawn_inputs_are_refused(tmp_path_factory, case, via_file)
