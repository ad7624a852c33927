"""Hostile input: the optimisers, the resource guard, scenario bounds and API shapes.

Every id in :data:`DOC_IDS` is a row of the bad-input table in ``docs/robustness.md``
(``test_robustness.test_table_matches_docs`` reads it). :data:`ROWS` raise in-process,
:data:`MAIN_ROWS` go through ``adjointdoc.cli.main`` (exit 2, one line), and the
tests after them cover the rows whose input is legitimate: a start that is already
stationary, which every optimiser, the coarse-to-fine solve, the command line (also
with ``--resume``) and a study case report as converged.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from adjointdoc import cli
from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.errors import (
    AdjointdocError,
    CFLError,
    ConfigError,
    ResourceError,
    ShapeError,
    ValidationError,
)
from adjointdoc.grid import Grid
from adjointdoc.objectives import ControlEffort, TerminalPotential, TerminalTrackingTerm
from adjointdoc.optimize import METHODS, minimize
from adjointdoc.scenario import Scenario
from adjointdoc.transport import TransportProblem

TINY = ["nx=24", "ny=24", "horizon_hours=2", "n_headings=4", "n_speeds=1",
        "kernel_supersample=2"]
#: one window of one hour-long interval, scored by the piece sum: P_t depends on phi_0
#: alone, so the control has no effect and the derivative is exactly zero
ONE_WINDOW = ["horizon_hours=1", "window_hours=1", "interval_minutes=60",
              "coverage_model=piece_sum"]
#: so many agents that P_t = 1 in double precision: its derivative vanishes
SATURATED = ["n_agents=100000000"]
#: a grid with nx != ny, so that a transposed control has the right size, another shape
G = Grid(8, 6, 10.0, 10.0)
P = TransportProblem(G, 0.1, 2, 1.0)


def _functional(objective=None) -> ReducedFunctional:
    return ReducedFunctional(P, G.gaussian((5.0, 5.0), 4.0),
                             objective or TerminalTrackingTerm(G.uniform()) + ControlEffort(1e-5))


def _transposed() -> np.ndarray:
    """A control of the right size in the shape (K, 2, nx, ny)."""
    return np.zeros((P.n_intervals, 2, G.nx, G.ny))


def _with(tiny_overrides: list[str]) -> Scenario:
    return Scenario().with_overrides([*TINY, *tiny_overrides])


#: (id, callable(tmp_path), exception class, message regex)
ROWS = [
    ("control-transposed-value", lambda t: _functional().value(_transposed()), ShapeError,
     r"u has shape \(2, 2, 8, 6\), expected \(K, 2, ny, nx\) = \(2, 2, 6, 8\); a control of "
     r"another shape is not reshaped"),
    ("control-transposed-gradient", lambda t: _functional().gradient(_transposed()),
     ShapeError, r"u has shape \(2, 2, 8, 6\), expected \(K, 2, ny, nx\) = \(2, 2, 6, 8\)"),
    ("control-flat-state", lambda t: _functional().state(np.zeros(P.n_intervals * 2 * 48)),
     ShapeError, r"u has shape \(192,\), expected \(K, 2, ny, nx\) = \(2, 2, 6, 8\)"),
    ("optimiser-start-transposed",
     lambda t: minimize(_functional(), _transposed(), method="projected_lbfgs"), ShapeError,
     r"u0 has shape \(2, 2, 8, 6\), expected \(K, 2, ny, nx\) = \(2, 2, 6, 8\)"),
    ("potential-wrong-shape",
     lambda t: _functional(TerminalPotential(np.ones((6, 6)))).value(P.zero_control()),
     ShapeError, r"TerminalPotential g has shape \(6, 6\), expected \(ny, nx\) = \(6, 8\)"),
    ("potential-nan", lambda t: TerminalPotential(np.full((6, 8), np.nan)), ValidationError,
     r"TerminalPotential g has 48 NaN or inf values; a potential must be finite everywhere"),
    ("drift-substeps-absurd", lambda t: TransportProblem(G, 0.1, 2, 1.0,
                                                         drift=np.full((2, 6, 8), 1e9)),
     CFLError, r"the drift \(largest component 1e\+09 km/h\) with the speed bound u_max = 1 "
               r"km/h needs 1\.56e\+08 CFL substeps per control interval .* above the limit of "
               r"1e\+06 .*a drift is in km/h .*allow max\|w\| \+ u_max <= 6\.43e\+06 km/h"),
    ("speed-bound-substeps-absurd", lambda t: TransportProblem(G, 0.1, 2, 1e9), CFLError,
     r"the speed bound u_max = 1e\+09 km/h needs 1\.56e\+08 CFL substeps per control interval "
     r".*use speed_bound <= 6\.43e\+06 km/h"),
    ("scenario-substeps-absurd", lambda t: Scenario(u_max_kmh=1e6), ValidationError,
     r"u_max_kmh=1e\+06 km/h on cells of 0\.703 x 0\.645 km .* needs 1\.1e\+06 transport "
     r"substeps per control interval, above the limit of 1e\+06 .*use u_max_kmh <= 9\.08e\+05"),
    ("region-in-metres", lambda t: Scenario(Lx=90000), ValidationError,
     r"Lx=90000 km is above the plausible range \(plausible: 0\.01 <= Lx <= 20000 km\).*did "
     r"you give metres\? 90000 metres is 90 km, so use Lx=90"),
    ("region-too-small", lambda t: Scenario(Ly=1e-6), ValidationError,
     r"Ly=1e-06 km is below the plausible range \(plausible: 0\.01 <= Ly <= 20000 km\): a "
     r"region less than 10 m across; check its unit \(km\)"),
    ("range-in-metres", lambda t: Scenario(sensor_range_km=4000), ValidationError,
     r"sensor_range_km=4000 km is above the plausible range .*did you give metres\? 4000 "
     r"metres is 4 km, so use sensor_range_km=4"),
    ("target-speed-in-metres-per-hour",
     lambda t: Scenario(speed_min_kmh=10000, speed_max_kmh=32100), ValidationError,
     r"speed_min_kmh=10000 km/h is above the plausible range .*did you give m/h\? 10000 m/h "
     r"is 10 km/h, so use speed_min_kmh=10"),
    ("sigma-wider-than-region", lambda t: Scenario(component_sigma_km=9000), ValidationError,
     r"component_sigma_km=9000 km is more than 10 times the region's size \(Lx=90, Ly=82\.51 "
     r"km\).*check their units \(metres\?\), or use component_sigma_km <= 900"),
    ("sensor-step-in-hours", lambda t: Scenario(sensor_step_seconds=10 / 3600), ValidationError,
     r"sensor_step_seconds=0\.00277778 s is below the plausible range .*did you give hours\? "
     r"0\.00277778 hours is 10 s, so use sensor_step_seconds=10"),
    ("key-of-a-megabyte", lambda t: Scenario.from_dict({"x" * 10**6: 1}), ConfigError,
     r"^unknown scenario key 'x{39}\.\.\.\(1000002 characters\)\. Allowed keys: n_agents"),
    ("value-of-a-megabyte", lambda t: Scenario().with_overrides(["nx=" + "7x" * 500_000]),
     ConfigError, r"^override nx='(7x){19}7\.\.\.\(1000002 characters\) cannot be parsed as "
                  r"int$"),
    ("override-of-a-megabyte", lambda t: Scenario().with_overrides(["y" * 10**6]),
     ConfigError, r"^override 'y{39}\.\.\.\(1000002 characters\) is not of the form key=value"),
    ("stride-beyond-one-window",
     lambda t: Scenario(horizon_hours=2, window_hours=2, window_stride_intervals=13),
     ValidationError, r"window_stride_intervals=13 is longer than the horizon \(12 intervals: "
                      r"horizon_hours=2\.0, which one window of window_hours=2\.0 fills\).*use "
                      r"window_stride_intervals <= 12"),
    ("levels-too-many", lambda t: _levels(_with([]), 4), ValidationError,
     r"levels=4 \(--levels 4\) halves the 24 x 24 grid 3 times, to 3 x 3, which cannot hold "
     r"this scenario \(n_components=20 exceeds the 9 cells.*use levels <= 3 \(coarsest 6 x 6\)"),
    ("vehicle-default-slower-than-scenario", lambda t: _vehicle_at(6.5), ValidationError,
     r"the control asks for 6\.5 km/h, above the vehicle's top speed 5\.4 km/h \(the default "
     r"VehicleParams: a REMUS-100 .*VehicleParams\.for_scenario\(scenario\)"),
]


def _levels(sc: Scenario, levels: int):
    from adjointdoc.doc import continuation_grids

    return continuation_grids(sc, levels)


def _vehicle_at(speed: float):
    from adjointdoc.vehicle import VehicleParams

    VehicleParams().check_speed(speed)


@pytest.mark.parametrize(("make", "exc", "match"), [pytest.param(*r[1:], id=r[0]) for r in ROWS])
def test_bad_input_numerics(tmp_path, make, exc, match):
    t0 = time.perf_counter()
    with pytest.raises(exc, match=match) as info:
        make(tmp_path)
    msg = str(info.value)
    assert isinstance(info.value, AdjointdocError)
    assert "\n" not in msg and len(msg) < 800, msg[:2000]
    assert time.perf_counter() - t0 < 5  # refused before any long loop


#: (id, callable(tmp_path) -> argv, substring of the one-line message)
MAIN_ROWS = [
    ("cli-run-levels-too-many", lambda t: ["run", *TINY, "--levels", "4", "--out", t / "out"],
     "levels=4 (--levels 4) halves the 24 x 24 grid 3 times, to 3 x 3, which cannot hold"),
    ("cli-run-region-in-metres", lambda t: ["run", "Lx=90000", "--out", t / "out"],
     "did you give metres? 90000 metres is 90 km, so use Lx=90"),
    ("cli-run-speed-bound-substeps",
     lambda t: ["run", "u_max_kmh=1000000", "--out", t / "out"],
     "u_max_kmh=1e+06 km/h on cells of 0.703 x 0.645 km"),
    ("cli-run-substeps-priced",
     lambda t: ["run", *TINY, "u_max_kmh=100000", "--max-work", "1e11", "--out", t / "out"],
     "substeps x 576 cells)), above the work limit of 1e+11 operations; u_max_kmh=100000.0 "
     "drives it"),
    ("cli-run-small-region-advice",
     lambda t: ["run", *TINY, "Lx=0.05", "--max-memory-gb", "0.05", "--out", t / "out"],
     "Lx=0.05 drives it (at 90.0 it would need 0.0097 GB): raise Lx (toward 90.0), or raise "
     "the limit with --max-memory-gb"),
]


@pytest.mark.parametrize(("make", "match"), [pytest.param(*r[1:], id=r[0]) for r in MAIN_ROWS])
def test_bad_input_main_numerics(tmp_path, capsys, make, match):
    argv = [str(a) for a in make(tmp_path)]
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("adjointdoc run: error:"), err
    assert match in lines[0], lines[0]
    # nothing written (the levels are checked when the solve starts, in the locked folder)
    out = tmp_path / "out"
    assert not out.exists() or not any(out.iterdir())


def test_small_region_advice_says_raise():
    """A key below its default that drives the cost is to be raised, not lowered."""
    from adjointdoc.resources import Limits, check, estimate_run

    sc = _with(["Lx=0.05"])
    with pytest.raises(ResourceError) as info:
        check(estimate_run(sc), Limits(0.05e9, 1e14), scenario=sc,
              estimate_of=lambda d, o: estimate_run(d))
    msg = str(info.value)
    assert "Lx=0.05 drives it" in msg and "raise Lx (toward 90.0)" in msg
    assert "lower Lx" not in msg


def test_work_estimate_counts_the_substeps():
    """The transport's work grows with the substep count: ten times the speed bound, ten
    times the substeps and the transport work."""
    from adjointdoc.resources import estimate_run

    def transport(sc):
        return next(i for i in estimate_run(sc, maxiter=10).work
                    if i.what.startswith("transport and adjoint"))

    slow, fast = transport(_with(["u_max_kmh=1000"])), transport(_with(["u_max_kmh=10000"]))
    assert "substeps" in slow.what
    assert fast.operations / slow.operations == pytest.approx(10.0, rel=0.01)


def test_substep_limit_is_the_problems_and_the_scenarios():
    """One limit: a problem just inside it builds, the scenario and the problem agree."""
    from adjointdoc.discretization import MAX_SUBSTEPS
    from adjointdoc.doc import transport_problem

    sc = Scenario(u_max_kmh=3.6e5)  # the guard's own territory: allowed, priced
    assert 3e5 < transport_problem(sc).substeps <= MAX_SUBSTEPS
    assert Scenario().n_intervals == 72 and transport_problem(Scenario()).substeps == 8
    # TransportProblem.forward with a drift just inside the limit still runs
    p = TransportProblem(G, 0.1, 1, 1.0, drift=np.full((2, 6, 8), 100.0))
    assert p.forward(G.uniform()).shape == (2, 6, 8)


def test_default_scenario_is_plausible():
    """The defaults and the quick scenario pass the plausibility bounds, without warnings."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Scenario()
        Scenario.quick()
        Scenario.two_lanes()


# ---------------------------------------------------- a start that is already optimal
def _zero_gradient() -> ReducedFunctional:
    return _functional(TerminalPotential(np.zeros(G.shape)) + ControlEffort(1e-5))


def _tiny_gradient() -> ReducedFunctional:
    # J of size 1e-200: the projected residual's squares vanish in double precision
    return _functional(1e-200 * TerminalTrackingTerm(G.uniform()) + 1e-200 * ControlEffort(1.0))


@pytest.mark.parametrize("method", sorted(METHODS))
@pytest.mark.parametrize("make", [_zero_gradient, _tiny_gradient], ids=["zero", "tiny"])
def test_every_optimiser_reports_a_stationary_start_as_converged(method, make):
    J = make()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # lbfgsb warns that it is an opt-in
        res = minimize(J, P.zero_control(), method=method, maxiter=5)
    assert res.status == "converged" and res.success and res.n_iter == 0
    assert res.message.startswith("the start is already stationary: its projected gradient "
                                  "is zero"), res.message
    assert res.relative_residual == 0.0 and res.residual == 0.0
    assert res.u.shape == J.shape and np.all(res.u == 0.0)


def test_start_stationary_to_double_precision_is_recognised():
    """A derivative far below J's round-off: no admissible step can change J."""
    from adjointdoc.objectives import Objective

    class Offset(Objective):
        """A constant: J's size without a derivative."""

        def value(self, phi, u, problem):
            return 1.0

        def derivative(self, phi, u, problem):
            return None, None

    # J = 1 + 1e-20 T: the derivative of size 1e-25 changes J by less than its round-off
    J = _functional(Offset() + 1e-20 * TerminalTrackingTerm(G.uniform()))
    res = minimize(J, P.zero_control(), method="projected_gradient", maxiter=5)
    assert res.status == "converged" and res.n_iter == 0
    assert "is zero in double precision (no admissible control changes J = " in res.message
    assert res.residual > 0 and res.relative_residual == 1.0


def test_fbsm_survives_a_vanishing_gradient():
    """Anderson's Gram matrix of residuals near 1e-150 is zero: the plain sweep goes on."""
    J = _functional(1e-150 * TerminalTrackingTerm(G.uniform()) + 1e-150 * ControlEffort(1.0))
    res = minimize(J, P.zero_control(), method="fbsm", eps=1e-5, maxiter=8)
    assert res.status in ("converged", "max_iterations") and np.isfinite(res.J)


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("extra", [ONE_WINDOW, SATURATED], ids=["one-window", "saturated"])
def test_run_with_a_stationary_start_converges(tmp_path, capsys, extra):
    out = tmp_path / "out"
    levels = ["--levels", "1"] if extra is ONE_WINDOW else []  # SATURATED: two levels
    code = cli.main(["run", *TINY, *extra, *levels, "--maxiter", "3", "--out", str(out)])
    err = capsys.readouterr()
    assert code == 0, err.err
    s = _summary(out)
    assert s["status"] == "converged" and s["iterations"] == 0
    assert s["message"].startswith("the start is already stationary"), s["message"]
    assert s["relative_residual"] == 0.0
    assert all(lv["status"] == "converged" for lv in s["levels"])
    assert not (out / "checkpoint.npz").exists()


def test_resume_of_a_stationary_start_converges(tmp_path, capsys):
    """A checkpoint of a stationary start (as a crashed run left it) resumes to converged."""
    from adjointdoc.doc import solve_adjoint_doc
    from adjointdoc.optimize import Checkpointing

    out = tmp_path / "out"
    out.mkdir()
    sc = _with(ONE_WINDOW)
    res, _ = solve_adjoint_doc(sc, levels=1, maxiter=3,
                               checkpointing=Checkpointing(out / "checkpoint.npz"))
    assert res.status == "converged" and (out / "checkpoint.npz").is_file()
    code = cli.main(["run", *TINY, *ONE_WINDOW, "--levels", "1", "--maxiter", "3", "--resume",
                     "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err
    s = _summary(out)
    assert s["status"] == "converged" and s["relative_residual"] == 0.0
    assert "already stationary" in s["message"]


def test_study_case_with_a_stationary_start_converges():
    """The method a study case runs: no ZeroDivisionError in its extras."""
    from adjointdoc.detection import TargetModel
    from adjointdoc.methods import Budget, Case, get_method

    sc = _with(ONE_WINDOW)
    found = get_method("doc_adjoint")(Case(sc, TargetModel.from_scenario(sc),
                                           Budget(iterations=3), options={"levels": 1}))
    assert found.status == "converged" and found.iterations == 0
    assert found.extras["relative_residual"] == 0.0
    assert "already stationary" in found.message


def test_one_agent_with_windows_of_one_interval_is_valid():
    """N M = 1: the Poisson bound's logarithm is zero, which used to divide by zero."""
    sc = Scenario(n_agents=1, gamma=1, window_hours=1 / 6)
    assert sc.window_intervals == 1 and sc.n_agents * sc.window_intervals == 1


@pytest.mark.parametrize("name", ["value", "gradient", "state", "costate", "derivative"])
def test_every_functional_entry_refuses_a_transposed_control(name):
    J = _functional()
    with pytest.raises(ShapeError, match=r"expected \(K, 2, ny, nx\) = \(2, 2, 6, 8\)"):
        getattr(J, name)(_transposed())


@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_optimiser_refuses_a_transposed_start(method):
    kw = {"eps": 1e-5} if method == "fbsm" else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        with pytest.raises(ShapeError, match=r"u0 has shape \(2, 2, 8, 6\), expected"):
            minimize(_functional(), _transposed(), method=method, **kw)


#: the ids of this file's rows of the bad-input table
DOC_IDS: list[str] = [r[0] for r in ROWS] + [r[0] for r in MAIN_ROWS] + [
    "stationary-start-optimisers",
    "stationary-start-run",
    "stationary-start-resume",
    "stationary-start-study-case",
    "fbsm-vanishing-gradient",
    "one-agent-one-interval-windows",
]
