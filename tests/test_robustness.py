"""Robustness: the bad-input table of docs/robustness.md, injected faults,
checkpoint and resume, interrupts, reproducibility and input safety.

Every row of the table in ``docs/robustness.md`` is one test id of
:func:`test_bad_input` (in-process) or :func:`test_bad_input_cli` (through a
subprocess); ``test_table_matches_docs`` keeps the two lists in step.
"""

from __future__ import annotations

import functools
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_clean_error, cli, zero_control_solution

from adjointdoc.agents import ConvexPolygon, Disc, simulate_agents
from adjointdoc.battery import lq_problem
from adjointdoc.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from adjointdoc.errors import (
    CFLError,
    ConfigError,
    NumericalError,
    OutputError,
    ShapeError,
    ValidationError,
)
from adjointdoc.grid import Grid
from adjointdoc.io import read_netcdf, write_netcdf
from adjointdoc.montecarlo import detect_tracks
from adjointdoc.objectives import Objective
from adjointdoc.optimize import (
    Checkpointing,
    LineSearch,
    fbsm,
    lbfgsb,
    minimize,
    projected_gradient,
    projected_lbfgs,
)
from adjointdoc.scenario import Scenario
from adjointdoc.transport import Discretization, TransportProblem

# the box optimiser is exercised on purpose here
pytestmark = pytest.mark.filterwarnings("ignore:lbfgsb bounds each component")

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "robustness.md"
TINY = ["nx=24", "ny=24", "horizon_hours=2", "n_headings=4", "n_speeds=1",
        "kernel_supersample=2"]

G = Grid(8, 8, 10.0, 10.0)
P = TransportProblem(G, 0.1, 2, 1.0)


def _phi(**change) -> np.ndarray:
    phi = G.uniform().copy()
    for where, val in change.items():
        j, i = (int(c) for c in where[1:].split("_"))
        phi[j, i] = val
    return phi


def _toml(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "scenario.toml"
    p.write_text(text)
    return p


def _foreign_nc(tmp_path: Path) -> Path:
    import xarray as xr

    p = tmp_path / "foreign.nc"
    xr.Dataset({"temperature": (("t",), np.arange(3.0))}).to_netcdf(p)
    return p


def _corrupt_nc(tmp_path: Path) -> Path:
    p = tmp_path / "broken.nc"
    p.write_bytes(b"CDF\x01 this is not a netCDF file" * 10)
    return p


def _agents(tmp_path, *, obstacles, initial="sample", n=10):
    times = np.array([0.0, 2 * 10 / 3600])
    return simulate_agents(G.uniform(), times, G, n, initial=initial, obstacles=obstacles,
                           seed=1)


def _resume_wrong_shape(tmp_path):
    J, _, _ = lq_problem(8)
    ck = tmp_path / "ck.npz"
    save_checkpoint(ck, Checkpoint(control=np.zeros((1, 2, 3, 3)), iteration=1,
                                   method="projected_gradient", J=0.0,
                                   history={"objective": [0.0], "residual": [1.0],
                                            "step": [0.0]}, state={"alpha": 1.0}))
    projected_gradient(J, np.zeros(J.shape), checkpointing=Checkpointing(resume=ck))


def _existing_output(tmp_path):
    ds = zero_control_solution(P, G.uniform())
    path = tmp_path / "sol.nc"
    write_netcdf(ds, path)
    write_netcdf(ds, path, overwrite=False)


def _cfl_violation(tmp_path):
    ax, ay = P.faces(np.full(P.control_shape, 1.0))
    P.check_cfl(ax * 50, ay * 50)


# (id, callable(tmp_path), exception class, message regex). Mirrors the docs table.
ROWS = [
    ("phi0-negative", lambda t: P.check_density(_phi(c3_3=-1.0)), ValidationError,
     r"phi0 has negative values \(min -1\).*clip"),
    ("phi0-nan", lambda t: P.check_density(_phi(c0_0=np.nan)), ValidationError,
     r"phi0 has 1 NaN or inf values"),
    ("phi0-inf", lambda t: P.check_density(_phi(c0_0=np.inf)), ValidationError,
     r"phi0 has 1 NaN or inf values"),
    ("phi0-unnormalised", lambda t: P.check_density(2 * G.uniform()), ValidationError,
     r"phi0 integrates to 2, not 1 .*grid.normalize"),
    ("phi0-wrong-shape", lambda t: P.check_density(np.ones((8, 9))), ShapeError,
     r"phi0 has shape \(8, 9\), expected \(8, 8\)"),
    ("phi0-complex-dtype", lambda t: P.check_density(G.uniform().astype(complex)), ShapeError,
     r"phi0 has dtype complex128; it must be a real float array"),
    ("phi0-string-dtype", lambda t: P.check_density(np.full((8, 8), "a")), ShapeError,
     r"phi0 has dtype <U1"),
    ("control-wrong-shape", lambda t: P.check_control(np.zeros((2, 8, 8))), ShapeError,
     r"u has shape \(2, 8, 8\), expected \(K, 2, ny, nx\) = \(2, 2, 8, 8\)"),
    ("control-nan", lambda t: P.check_control(np.full(P.control_shape, np.nan)),
     ValidationError, r"u contains NaN or inf"),
    ("control-above-u_max", lambda t: P.check_control(np.full(P.control_shape, 3.0)), CFLError,
     r"u has a component of size 3 km/h above the speed bound u_max = 1"),
    ("grid-size-zero", lambda t: Grid(0, 8, 1.0, 1.0), ValidationError,
     r"grid nx=0 is too small.*nx >= 2"),
    ("grid-size-one", lambda t: Grid(8, 1, 1.0, 1.0), ValidationError,
     r"grid ny=1 is too small.*ny >= 2"),
    ("grid-non-integer", lambda t: Grid(8.5, 8, 1.0, 1.0), ValidationError,
     r"grid nx=8.5 must be an integer >= 2"),
    ("grid-negative-length", lambda t: Grid(8, 8, -1.0, 1.0), ValidationError,
     r"grid Lx=-1.0 km must be positive and finite"),
    ("cfl-violation", _cfl_violation, CFLError,
     r"CFL \S+ exceeds 1 for donor; use at least \d+ substeps or dt <= "),
    ("cfl-fraction-above-1", lambda t: Discretization(cfl=1.5), ValidationError,
     r"cfl=1.5 .* must lie in \(0, 1\]"),
    ("u_max-zero", lambda t: TransportProblem(G, 0.1, 2, 0.0), ValidationError,
     r"speed bound u_max=0.0 km/h must be positive and finite"),
    ("u_max-negative-scenario", lambda t: Scenario(u_max_kmh=-1.0), ValidationError,
     r"u_max_kmh=-1.0 must be positive and finite \(allowed: 0 < u_max_kmh <= 1e\+06 km/h\)"),
    ("gamma-above-N", lambda t: Scenario(gamma=60), ValidationError,
     r"gamma=60 must lie in 1 <= gamma <= n_agents=50.*lower gamma or raise n_agents"),
    ("range-zero", lambda t: Scenario(sensor_range_km=0.0), ValidationError,
     r"sensor_range_km=0.0 must be positive and finite"),
    ("window-longer-than-horizon", lambda t: Scenario(window_hours=13.0), ValidationError,
     r"window_hours=13.0 is longer than the horizon.*use window_hours <= 12.0"),
    ("window-not-whole-intervals", lambda t: Scenario(window_hours=1.05), ValidationError,
     r"window_hours=1.05 is not a whole number of control intervals"),
    ("horizon-zero-intervals", lambda t: TransportProblem(G, 0.1, 0, 1.0), ValidationError,
     r"n_intervals=0 must be at least 1"),
    ("unknown-scheme", lambda t: Discretization(scheme="donr"), ValidationError,
     r"unknown scheme 'donr': allowed values are \['donor', 'muscl'\]; did you mean 'donor'"),
    ("unknown-limiter", lambda t: Scenario(limiter="vanler"), ConfigError,
     r"unknown limiter 'vanler': allowed values are \['minmod', 'vanleer'\]; did you mean "
     r"'vanleer'"),
    ("unknown-stepper", lambda t: Discretization(stepper="rk4"), ValidationError,
     r"unknown stepper 'rk4': allowed values are \['euler', 'ssprk2'\]"),
    ("misspelled-key", lambda t: Scenario.from_dict({"gama": 3}), ConfigError,
     r"unknown scenario key 'gama'. Did you mean 'gamma'\?"),
    ("malformed-toml", lambda t: Scenario.from_toml(_toml(t, "gamma = = 3\n")), ConfigError,
     r"scenario\.toml is not valid TOML"),
    ("wrong-type-toml", lambda t: Scenario.from_toml(_toml(t, 'gamma = "three"\n')),
     ConfigError, r"scenario key gamma='three' has type str; expected int"),
    ("malformed-override", lambda t: Scenario().with_overrides(["n_agents40"]), ConfigError,
     r"override 'n_agents40' is not of the form key=value"),
    ("drift-nan", lambda t: TransportProblem(G, 0.1, 2, 1.0, drift=np.full((2, 8, 8), np.nan)),
     ValidationError, r"drift contains NaN or inf"),
    ("drift-wrong-shape", lambda t: TransportProblem(G, 0.1, 2, 1.0, drift=np.zeros((8, 8))),
     ShapeError, r"drift has shape \(8, 8\); expected \(2, ny, nx\)"),
    ("obstacle-outside-region", lambda t: _agents(t, obstacles=[Disc((50.0, 5.0), 2.0)]),
     ValidationError, r"obstacles\[0\] .* lies outside the region \[0, 10\] x \[0, 10\] km"),
    ("obstacle-polygon-outside-region",
     lambda t: _agents(t, obstacles=[ConvexPolygon([(-9, -9), (-5, -9), (-5, -5)])]),
     ValidationError, r"obstacles\[0\] .* lies outside the region"),
    ("obstacle-radius-zero", lambda t: Disc((5.0, 5.0), 0.0), ValidationError,
     r"radius"),
    ("initial-position-in-obstacle",
     lambda t: _agents(t, obstacles=[Disc((5.0, 5.0), 2.0)], initial=np.full((10, 2), 5.0)),
     ValidationError, r"an initial position lies inside an obstacle"),
    ("obstacle-covers-deployment",
     lambda t: _agents(t, obstacles=[ConvexPolygon([(-1, -1), (11, -1), (11, 11), (-1, 11)])]),
     ValidationError, r"could not place agents outside the obstacles"),
    ("existing-output-no-overwrite", _existing_output, OutputError,
     r"sol\.nc' exists; pass overwrite=True \(--overwrite\)"),
    ("netcdf-corrupt", lambda t: read_netcdf(_corrupt_nc(t)), ValidationError,
     r"is not a readable NetCDF-4 file"),
    ("netcdf-foreign", lambda t: read_netcdf(_foreign_nc(t), require=("density",)),
     ValidationError, r"lacks the variable\(s\) \['density'\]"),
    ("netcdf-missing", lambda t: read_netcdf(t / "nope.nc"), ValidationError,
     r"nope\.nc' does not exist"),
    ("unknown-optimiser", lambda t: minimize(lq_problem(8)[0], None, method="newton"),
     ValidationError, r"unknown optimiser 'newton': allowed values are"),
    ("checkpoint-every-zero",
     lambda t: Checkpointing(t / "ck.npz", every=0),
     ValidationError, r"checkpoint every=0 must be an integer >= 1"),
    ("resume-missing-checkpoint",
     lambda t: projected_gradient(lq_problem(8)[0], None,
                                  checkpointing=Checkpointing(resume=t / "none.npz")),
     ValidationError, r"checkpoint .*none\.npz' does not exist"),
    ("resume-corrupt-checkpoint",
     lambda t: load_checkpoint(_corrupt_nc(t)), ValidationError,
     r"is not a readable adjointdoc checkpoint"),
    ("resume-other-problem", _resume_wrong_shape, ShapeError,
     r"the checkpoint control has shape \(1, 2, 3, 3\), but this problem needs"),
    ("detect-gamma-zero",
     lambda t: detect_tracks(np.zeros((2, 3)), np.zeros((2, 3)), np.array([0.0, 1.0]),
                             {"t_start": [0.0], "x0": [[0.0, 0.0]], "theta": [0.0],
                              "speed": [1.0]}, 1.0, 4.0, 0),
     ValidationError, r"gamma=0 must be an integer >= 1"),
]

#: rows run through ``python -m adjointdoc.cli`` (exit 2, one line, no traceback)
CLI_ROWS = [
    ("cli-evaluate-corrupt-netcdf", "evaluate", "corrupt", "is not a readable NetCDF-4 file"),
    ("cli-plot-corrupt-netcdf", "plot", "corrupt", "is not a readable NetCDF-4 file"),
    ("cli-evaluate-foreign-netcdf", "evaluate", "foreign", "lacks the variable(s)"),
    ("cli-plot-foreign-netcdf", "plot", "foreign", "holds neither a density"),
    ("cli-run-existing-output", "run", "existing", "already holds solution.nc; pass --overwrite"),
    ("cli-run-unwritable-out", "run", "unwritable", "cannot create the output folder"),
    ("cli-run-out-is-file", "run", "outfile", "is a file; give a folder"),
    ("cli-run-malformed-toml", "run", "badtoml", "is not valid TOML"),
    ("cli-run-misspelled-key", "run", "misspelled", "unknown scenario key 'n_agent'"),
    ("cli-run-missing-scenario", "run", "missing", "scenario file 'missing.toml' does not exist"),
    ("cli-run-resume-without-checkpoint", "run", "noresume", "there is no interrupted run"),
    ("cli-run-leftover-checkpoint", "run", "leftover", "pass --resume to continue it"),
    ("cli-run-checkpoint-every-zero", "run", "every0", "--checkpoint-every 0 must be >= 1"),
]


@pytest.mark.filterwarnings("ignore:.*were redrawn outside it:UserWarning")
@pytest.mark.parametrize(("make", "exc", "match"), [pytest.param(*r[1:], id=r[0]) for r in ROWS])
def test_bad_input(tmp_path, make, exc, match):
    with pytest.raises(exc, match=match) as info:
        make(tmp_path)
    # one class for the CLI to catch, and a message that fits on one line
    from adjointdoc.errors import AdjointdocError

    assert isinstance(info.value, AdjointdocError)
    assert "\n" not in str(info.value)


def test_sampled_agents_inside_obstacle_are_redrawn_with_a_warning(tmp_path):
    """Documented correction: iid samples inside an obstacle are redrawn, with a warning."""
    obstacles = [Disc((5.0, 5.0), 3.0)]
    with pytest.warns(UserWarning, match=r"fell inside an obstacle and were redrawn"):
        ds = _agents(tmp_path, obstacles=obstacles, n=40)
    d = np.hypot(ds.agent_x.values[0] - 5.0, ds.agent_y.values[0] - 5.0)
    assert np.all(d > 3.0)


def _cli_args(case: str, tmp: Path) -> list:
    out = tmp / "out"
    if case == "corrupt":
        return [_corrupt_nc(tmp)]
    if case == "foreign":
        return [_foreign_nc(tmp)]
    if case == "existing":
        out.mkdir()
        (out / "solution.nc").write_bytes(b"")
        return [*TINY, "--out", out]
    if case == "unwritable":
        (tmp / "afile").write_text("")
        return [*TINY, "--out", tmp / "afile" / "sub"]
    if case == "outfile":
        (tmp / "afile").write_text("")
        return [*TINY, "--out", tmp / "afile"]
    if case == "badtoml":
        return [_toml(tmp, "[broken\n"), "--out", out]
    if case == "misspelled":
        return [_toml(tmp, "n_agent = 40\n"), "--out", out]
    if case == "missing":
        return ["missing.toml", "--out", out]
    if case == "noresume":
        return [*TINY, "--out", out, "--resume"]
    if case == "leftover":
        out.mkdir()
        (out / "checkpoint.npz").write_bytes(b"")
        return [*TINY, "--out", out]
    if case == "every0":
        return [*TINY, "--out", out, "--checkpoint-every", "0"]
    raise AssertionError(case)


@pytest.mark.parametrize(("command", "case", "match"),
                         [pytest.param(*r[1:], id=r[0]) for r in CLI_ROWS])
def test_bad_input_cli(tmp_path, command, case, match):
    res = cli(command, *_cli_args(case, tmp_path), cwd=tmp_path)
    assert_clean_error(res, command, match)
    assert not (tmp_path / "out" / "solution.nc").exists() or case == "existing"


def test_table_matches_docs():
    """Every test row is a row of the docs tables, and the other way round."""
    import test_hostile
    import test_hostile_contents
    import test_hostile_files
    import test_hostile_numerics
    import test_sea_scenario

    text = DOC.read_text()
    documented = set(re.findall(r"^\| `([a-z][A-Za-z0-9_.-]*)` \|", text, flags=re.M))
    tested = {r[0] for r in ROWS} | {r[0] for r in CLI_ROWS} | {"agents-sampled-in-obstacle"}
    tested |= {r[0] for r in test_hostile.ROWS} | {r[0] for r in test_hostile.MAIN_ROWS}
    for module in (test_hostile_numerics, test_hostile_files, test_hostile_contents,
                   test_sea_scenario):
        tested |= set(module.DOC_IDS)
    assert documented == tested, (documented ^ tested)
    assert len(tested) >= 25


# ------------------------------------------------------------------ faults
class FaultAfter(Objective):
    """Wraps an objective; from evaluation ``n`` on, J (or dJ/dphi) is NaN."""

    name = "fault"

    def __init__(self, inner: Objective, n: int, where: str = "value"):
        self.inner, self.n, self.where, self.calls = inner, n, where, 0

    def _tick(self) -> bool:
        self.calls += 1
        return self.calls > self.n

    def value(self, phi, u, problem):
        v = self.inner.value(phi, u, problem)
        return np.nan if self._tick() and self.where == "value" else v

    def derivative(self, phi, u, problem):
        return self.inner.derivative(phi, u, problem)

    def value_and_derivative(self, phi, u, problem):
        v, dphi, du = self.inner.value_and_derivative(phi, u, problem)
        if self._tick():
            if self.where == "value":
                v = np.nan
            else:
                dphi = np.full_like(phi, np.nan)
        return v, dphi, du


def _faulty(n: int, where: str = "value"):
    from adjointdoc.adjoint import ReducedFunctional

    J, _, _ = lq_problem(12)
    return ReducedFunctional(J.problem, J.phi0, FaultAfter(J.objective, n, where))


# the wrapper hides the LQ effort term (eps = 1) from fbsm, so it is passed on
@pytest.mark.parametrize("solver", [projected_lbfgs, projected_gradient,
                                    functools.partial(fbsm, eps=1.0), lbfgsb])
@pytest.mark.parametrize("where", ["value", "backward"])
def test_nan_fault_names_iteration_and_keeps_last_good(tmp_path, solver, where):
    J = _faulty(6, where)
    ck = tmp_path / "ck.npz"
    with pytest.raises(NumericalError, match=r"iteration [1-9]\d*: .*last good iterate") as e:
        solver(J, np.zeros(J.shape), maxiter=50, rtol=1e-12,
               checkpointing=Checkpointing(ck, every=100))
    err = e.value
    good = err.last_good
    assert good is not None and err.iteration == good["iteration"] + 1
    assert np.all(np.isfinite(good["u"])) and np.isfinite(good["J"])
    assert len(good["history"]["objective"]) == good["iteration"] + 1
    saved = load_checkpoint(ck)
    assert saved.reason == "numerical_error" and saved.iteration == good["iteration"]
    np.testing.assert_array_equal(saved.control, good["u"])
    # the saved iterate is good: a clean functional reproduces its J
    clean, _, _ = lq_problem(12)
    assert clean.value(good["u"]) == pytest.approx(good["J"], rel=1e-12)


def test_forward_sweep_inf_is_a_fault():
    J, _, _ = lq_problem(12)
    forward = J.problem.forward
    calls = {"n": 0}

    def bad_forward(phi0, u=None, **kwargs):
        # an inf in the last interval's control makes the kernels write NaN and inf into
        # phi_K itself, where the check made during the sweep must see it
        calls["n"] += 1
        if calls["n"] > 3:
            u = u.copy()
            u[-1, 0, 0, 0] = np.inf
        return forward(phi0, u, **kwargs)

    object.__setattr__(J.problem, "forward", bad_forward)
    with pytest.raises(NumericalError, match=r"projected_gradient iteration \d+: the forward "
                                             r"sweep produced NaN or inf") as e:
        projected_gradient(J, np.zeros(J.shape), maxiter=20, rtol=1e-12)
    assert e.value.last_good["iteration"] >= 1


def test_fault_at_start_has_no_last_good():
    J = _faulty(0)
    with pytest.raises(NumericalError, match=r"iteration 0: the objective value is nan") as e:
        projected_gradient(J, np.zeros(J.shape))
    assert e.value.last_good is None


def _wrong_sign():
    from adjointdoc.adjoint import ReducedFunctional

    class WrongSign(ReducedFunctional):
        def value_and_derivative(self, u, **kw):
            Jv, d = super().value_and_derivative(u, **kw)
            return Jv, -d

    J, _, _ = lq_problem(12)
    return WrongSign(J.problem, J.phi0, J.objective)


@pytest.mark.parametrize("solver", [projected_lbfgs, projected_gradient, fbsm, lbfgsb])
def test_line_search_failure_is_reported_honestly(solver):
    J = _wrong_sign()
    res = solver(J, np.zeros(J.shape), maxiter=20, rtol=1e-12)
    assert res.status == "line_search_failed"
    assert not res.success
    assert res.history["objective"][-1] <= res.history["objective"][0]


@pytest.mark.parametrize("solver", [projected_lbfgs, projected_gradient])
def test_line_search_object_sets_the_halvings(solver):
    """A wrong-sign derivative never decreases J: the search stops after exactly its halvings."""
    J = _wrong_sign()
    res = solver(J, np.zeros(J.shape), maxiter=5, line_search=LineSearch(max_halvings=3))
    assert res.status == "line_search_failed" and "in 3 halvings" in res.message
    # one evaluation at the start, then one per halving of the first iteration
    assert J.n_forward == 1 + 3


@pytest.mark.parametrize(("kw", "match"), [
    ({"armijo": 0.0}, r"LineSearch armijo=0.0 must lie in \(0, 1\)"),
    ({"armijo": 1.5}, r"LineSearch armijo=1.5 must lie in \(0, 1\)"),
    ({"max_halvings": 0}, r"LineSearch max_halvings=0 must be an integer >= 1"),
])
def test_line_search_rejects_bad_constants(kw, match):
    with pytest.raises(ValidationError, match=match):
        LineSearch(**kw)


def test_checkpointing_must_be_the_strategy_object():
    J = lq_problem(8)[0]
    with pytest.raises(ValidationError, match=r"checkpointing must be a Checkpointing"):
        projected_gradient(J, np.zeros(J.shape), checkpointing="ck.npz")


# ------------------------------------------------------- checkpoint, resume
def test_checkpoint_roundtrip_without_pickle(tmp_path):
    rng = np.random.default_rng(7)
    rng.random(3)
    ck = Checkpoint(control=rng.standard_normal((2, 2, 3, 4)), iteration=4,
                    method="projected_gradient", J=-0.125,
                    history={"objective": [1.0, 0.1 + 0.2], "residual": [1.0, 1e-300],
                             "step": [0.0, np.pi]},
                    scenario=Scenario.quick().to_dict(), rng_state=None,
                    state={"alpha": 1 / 3})
    from adjointdoc.checkpoint import restore_rng, rng_state

    ck.rng_state = rng_state(rng)
    path = save_checkpoint(tmp_path / "c.npz", ck)
    back = load_checkpoint(path)
    np.testing.assert_array_equal(back.control, ck.control)
    assert back.history == ck.history and back.state == ck.state
    assert back.scenario == ck.scenario
    fresh = np.random.default_rng(0)
    restore_rng(fresh, back.rng_state)
    assert fresh.random() == rng.random()
    with np.load(path, allow_pickle=False) as z:  # loads with pickling disabled
        assert set(z.files) == {"control", "meta"}
    assert [p.name for p in tmp_path.iterdir()] == ["c.npz"]  # no temporary left


def _interrupt_and_resume(optimiser, tmp_path, interrupt_at, **kw):
    """Run uninterrupted; run again, Ctrl-C at ``interrupt_at``; resume from the checkpoint.

    Each run gets a fresh LQ functional. Returns ``(full, saved checkpoint, resumed)``.
    """
    J = lq_problem(12)[0]
    full = optimiser(J, np.zeros(J.shape), **kw)
    ck = tmp_path / "ck.npz"

    def stop(it, u, Jv, r):
        if it == interrupt_at:
            raise KeyboardInterrupt

    J2 = lq_problem(12)[0]
    with pytest.raises(KeyboardInterrupt):
        optimiser(J2, np.zeros(J2.shape), callback=stop,
                  checkpointing=Checkpointing(ck, every=2), **kw)
    saved = load_checkpoint(ck)
    # the callback of iteration k interrupts before k is accepted: k - 1 is the last good one
    assert saved.reason == "interrupted" and saved.iteration == interrupt_at - 1
    assert len(saved.history["objective"]) == interrupt_at
    resumed = optimiser(lq_problem(12)[0], None, checkpointing=Checkpointing(ck, resume=ck),
                        **kw)
    return full, saved, resumed


@pytest.mark.parametrize("interrupt_at", [3, 7])
def test_projected_gradient_resume_is_exact(tmp_path, interrupt_at):
    full, saved, res = _interrupt_and_resume(projected_gradient, tmp_path, interrupt_at,
                                             maxiter=15, rtol=1e-12)
    np.testing.assert_array_equal(res.u, full.u)
    assert _no_clock(res.history) == _no_clock(full.history) and res.status == full.status


def _no_clock(history: dict) -> dict:
    # wall times cannot repeat; everything else must, bit for bit
    return {k: v for k, v in history.items() if k != "seconds"}


def test_fbsm_resume_is_exact(tmp_path):
    full, saved, res = _interrupt_and_resume(fbsm, tmp_path, 2, maxiter=8, rtol=1e-12)
    assert saved.method == "fbsm"
    np.testing.assert_array_equal(res.u, full.u)
    assert _no_clock(res.history) == _no_clock(full.history) and res.status == full.status


def test_projected_lbfgs_resume_is_exact(tmp_path):
    full, saved, res = _interrupt_and_resume(projected_lbfgs, tmp_path, 6, maxiter=12,
                                             rtol=1e-12)
    assert saved.method == "projected_lbfgs" and saved.state["pairs"] == 5
    np.testing.assert_array_equal(res.u, full.u)
    assert _no_clock(res.history) == _no_clock(full.history) and res.status == full.status


def test_projected_lbfgs_resumes_a_checkpoint_without_rho(tmp_path):
    """A checkpoint that lacks the pairs' 1/<s, y> recomputes them from the pairs.

    That is the same to round-off, not bit for bit (another loop sums the
    products), so the iterates agree to a relative 1e-9, not exactly.
    """
    full, saved, _ = _interrupt_and_resume(projected_lbfgs, tmp_path, 6, maxiter=12,
                                           rtol=1e-12)
    assert len(saved.state["rho"]) == saved.state["pairs"] == 5
    state = {k: v for k, v in saved.state.items() if k not in ("rho", "yy")}
    old = tmp_path / "old.npz"
    save_checkpoint(old, Checkpoint(control=saved.control, iteration=saved.iteration,
                                    method=saved.method, J=saved.J, history=saved.history,
                                    scenario=saved.scenario, rng_state=saved.rng_state,
                                    state=state, arrays=saved.arrays))
    res = projected_lbfgs(lq_problem(12)[0], None, checkpointing=Checkpointing(old, resume=old),
                          maxiter=12, rtol=1e-12)
    assert res.status == full.status and len(res.history["objective"]) == 13
    np.testing.assert_allclose(res.u, full.u, rtol=1e-9, atol=1e-12 * np.abs(full.u).max())


def test_lbfgsb_resume_reaches_the_same_optimum(tmp_path):
    """Restarting loses the curvature pairs: J agrees within tolerance, not the iterates."""
    full, saved, res = _interrupt_and_resume(lbfgsb, tmp_path, 5, maxiter=60, rtol=1e-5)
    assert res.status == full.status and res.n_iter == full.n_iter == 60
    assert res.history["objective"][:5] == full.history["objective"][:5]
    print(f"L-BFGS-B LQ: J uninterrupted {full.J!r}, resumed {res.J!r}")
    assert res.J == pytest.approx(full.J, rel=1e-4)


def test_resume_rejects_another_scenario_and_method(tmp_path):
    J, _, _ = lq_problem(8)
    ck = tmp_path / "ck.npz"
    sc = Scenario.quick().to_dict()
    projected_gradient(J, np.zeros(J.shape), maxiter=2,
                       checkpointing=Checkpointing(ck, scenario=sc))
    with pytest.raises(ConfigError, match=r"another scenario \(keys that differ: \['gamma'\]\)"):
        projected_gradient(J, None,
                           checkpointing=Checkpointing(resume=ck, scenario={**sc, "gamma": 2}))
    with pytest.raises(ValidationError, match=r"written by 'projected_gradient', not 'lbfgsb'"):
        lbfgsb(J, None, checkpointing=Checkpointing(resume=ck))
    J4, _, _ = lq_problem(8, beta=2.0)
    with pytest.raises(ValidationError, match=r"the checkpoint belongs to another problem"):
        projected_gradient(J4, None, checkpointing=Checkpointing(resume=ck))


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _run_cli_interrupted(out: Path, method: str, sig: int, every: int = 2):
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    args = [sys.executable, "-m", "adjointdoc.cli", "run", *TINY, "--out", str(out),
            "--maxiter", "30", "--method", method, "--checkpoint-every", str(every),
            "--levels", "1"]
    # Ctrl-C as a user's terminal delivers it: a test runner started in the
    # background of a non-interactive shell ignores SIGINT, the child would inherit
    # that, and Python installs no KeyboardInterrupt handler for an ignored SIGINT
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=env, preexec_fn=_default_sigint)
    t0 = time.monotonic()
    while not (out / "checkpoint.npz").exists():
        assert p.poll() is None, p.communicate()
        assert time.monotonic() - t0 < 120
        time.sleep(0.002)
    p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    return p.returncode, err, args


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize(("method", "sig"), [("projected_gradient", signal.SIGINT),
                                             ("projected_lbfgs", signal.SIGTERM)])
def test_interrupt_and_resume_through_the_cli(tmp_path, method, sig):
    """SIGINT/SIGTERM after the first checkpoint, then --resume: the same optimum, bitwise.

    One grid (``--levels 1``); both optimisers keep their whole state (the BB step,
    the curvature pairs) in the checkpoint.
    """
    ref = tmp_path / "ref"
    res = cli("run", *TINY, "--out", ref, "--maxiter", "30", "--method", method,
              "--levels", "1")
    assert res.returncode == 0, res.stderr
    out = tmp_path / "cut"
    code, err, args = _run_cli_interrupted(out, method, sig)
    assert code == 130, err
    assert "Traceback" not in err and "--resume" in err
    assert not (out / "solution.nc").exists()
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
    ck = load_checkpoint(out / "checkpoint.npz")
    assert 2 <= ck.iteration < 30 and ck.scenario["nx"] == 24
    res = subprocess.run([*args[:1], *args[1:], "--resume"], capture_output=True, text=True,
                         env={**os.environ, "NUMBA_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr
    a, b = _summary(ref), _summary(out)
    print(f"{method}: J uninterrupted {a['J']!r}, resumed {b['J']!r} "
          f"(interrupted after iteration {ck.iteration})")
    assert a["J"] == b["J"] and a["iterations"] == b["iterations"]
    assert not (out / "checkpoint.npz").exists()  # removed once solution.nc is written
    ds = read_netcdf(out / "solution.nc")
    assert ds.attrs["adjointdoc_version"] and ds.attrs["seed"] == Scenario().seed
    assert json.loads(ds.attrs["scenario"])["nx"] == 24


def test_interrupted_write_leaves_no_partial_file(tmp_path, monkeypatch):
    ds = zero_control_solution(P, G.uniform())
    target = tmp_path / "sol.nc"
    import xarray as xr

    real = xr.Dataset.to_netcdf

    def interrupted(self, path, *a, **k):
        real(self, path, *a, **k)  # the temporary file is complete ...
        raise KeyboardInterrupt  # ... but Ctrl-C arrives before the rename

    monkeypatch.setattr(xr.Dataset, "to_netcdf", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_netcdf(ds, target)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    write_netcdf(ds, target)
    monkeypatch.setattr(xr.Dataset, "to_netcdf", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_netcdf(ds.assign(density=ds.density * 2), target)
    assert [p.name for p in tmp_path.iterdir()] == ["sol.nc"]
    monkeypatch.undo()
    assert read_netcdf(target).identical(read_netcdf(target))
    np.testing.assert_array_equal(read_netcdf(target).density.values, ds.density.values)


def test_interrupted_checkpoint_write_keeps_the_previous_one(tmp_path, monkeypatch):
    base = dict(iteration=1, method="projected_gradient", J=1.0, history={}, state={})
    path = save_checkpoint(tmp_path / "c.npz", Checkpoint(control=np.zeros(3), **base))

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, Checkpoint(control=np.ones(3), **base))
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == ["c.npz"]
    np.testing.assert_array_equal(load_checkpoint(path).control, np.zeros(3))


# --------------------------------------------------------- reproducibility
def test_adjoint_doc_is_bitwise_reproducible():
    from adjointdoc.doc import solve_adjoint_doc

    sc = Scenario.quick().with_overrides(TINY)
    a, Ja = solve_adjoint_doc(sc, maxiter=2)
    b, Jb = solve_adjoint_doc(sc, maxiter=2)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(Ja.state(a.u), Jb.state(b.u))
    assert _no_clock(a.history) == _no_clock(b.history)


def test_agents_are_bitwise_reproducible():
    times = np.array([0.0, 6 * 10 / 3600])
    a = simulate_agents(G.uniform(), times, G, 12, seed=5)
    b = simulate_agents(G.uniform(), times, G, 12, seed=5)
    assert a.identical(b)
    c = simulate_agents(G.uniform(), times, G, 12, seed=6)
    assert not np.array_equal(a.agent_x.values, c.agent_x.values)


def test_paper_series_dataset_carries_version_scenario_seed():
    from adjointdoc.detection import TargetModel
    from adjointdoc.methods.builtin import constant_series
    from adjointdoc.paper import _series_dataset

    sc = Scenario.quick().with_overrides(TINY)
    model = TargetModel.from_scenario(sc)
    from adjointdoc.doc import transport_problem

    p = transport_problem(sc)
    phi = constant_series(sc.grid.uniform(), p.K)
    ds = _series_dataset(p, phi, p.zero_control(), model, sc, "uniform", 0.3)
    assert ds.attrs["adjointdoc_version"]
    assert json.loads(ds.attrs["scenario"]) == sc.to_dict()
    assert ds.attrs["seed"] == sc.seed


# ------------------------------------------------------------------ safety
def test_no_eval_exec_or_pickle_on_user_input():
    """Scenario and data files are data: no eval/exec, no pickle, no yaml.load."""
    banned = re.compile(r"^\s*(import|from)\s+(pickle|cPickle|dill|cloudpickle|marshal|shelve)\b"
                        r"|\bpickle\.|\b(eval|exec)\s*\(|allow_pickle\s*=\s*True"
                        r"|\byaml\.(unsafe_)?load\b")
    hits = []
    for path in sorted((ROOT / "adjointdoc").rglob("*.py")):
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if banned.search(line.split("#", 1)[0]):
                hits.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert hits == [], hits
    # the one np.load in the package refuses pickled objects explicitly
    ck = (ROOT / "adjointdoc" / "checkpoint.py").read_text()
    assert "np.load(path, allow_pickle=False)" in ck
    src = (ROOT / "adjointdoc" / "scenario" / "files.py").read_text()
    assert "tomllib.loads" in src and "import toml\n" not in src


def test_scenario_toml_values_are_never_evaluated(tmp_path):
    marker = tmp_path / "pwned"
    text = f'scheme = "__import__(\'os\').system(\'touch {marker}\')"\n'
    with pytest.raises(ConfigError, match=r"unknown scheme .__import__.*allowed values are"):
        Scenario.from_toml(_toml(tmp_path, text))
    assert not marker.exists()


def test_run_writes_only_inside_out(tmp_path):
    """``run`` writes fixed file names inside --out, also when --out contains '..'."""
    base = tmp_path / "a" / "b"
    base.mkdir(parents=True)
    res = cli("run", *TINY, "--out", "../c", "--maxiter", "1", cwd=base)
    assert res.returncode == 0, res.stderr
    written = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file())
    assert written == ["a/c/solution.nc", "a/c/summary.json"]


def test_study_case_files_are_hash_named_inside_the_output():
    """Case files are ``OUT/cases/<hex key>.json``: no user string reaches the path."""
    from adjointdoc.studies import case_key

    sc = Scenario.quick().to_dict()
    key = case_key({**sc, "seed": 1}, "../../evil", 3)
    assert re.fullmatch(r"[0-9a-f]+", key), key


def test_study_name_cannot_escape_the_output_folder():
    from adjointdoc.studies import Study

    with pytest.raises(ConfigError, match="name"):
        Study.from_dict({"name": "../../escape", "sweep": {"n_agents": [10]},
                         "methods": ["uniform"]}, default_name="s")
