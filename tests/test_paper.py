"""The paper pipeline: a --quick end-to-end run, Table I, optimality of the DOC optimum."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from adjointdoc.doc import solve_adjoint_doc
from adjointdoc.io import read_netcdf
from adjointdoc.methods import Budget, table_methods
from adjointdoc.paper import TABLE_COLUMNS, run_paper
from adjointdoc.scenario import Scenario

#: the rows of Table I
CASES = [m.name for m in table_methods()]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    summary = run_paper(out, quick=True, echo=False)
    return out, summary


def test_quick_run_writes_every_output(quick_run):
    out, summary = quick_run
    for name in ("table1.csv", "table1.md", "fig1.png", "fig3.png", "summary.json", "fig1.nc"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for case in CASES:
        ds = read_netcdf(out / f"solution_{case}.nc", require=("density", "heading_pdf"))
        assert ds.density.dims == ("time", "y", "x")
        assert abs(float(ds.attrs["mass_error"])) < 1e-12
        assert {"adjointdoc_version", "scenario", "seed"} <= set(ds.attrs)
        ag = read_netcdf(out / f"agents_{case}.nc",
                         require=("agent_x", "agent_y", "agent_vx", "agent_vy"))
        assert ag.agent_x.dims == ("agent_time", "agent") and ag.sizes["agent"] == 50
    s = json.loads((out / "summary.json").read_text())
    assert set(s["rows"]) == set(CASES)
    # the summary records the budget the run had
    assert s["quick"] and s["budget"]["mc_targets"] == Budget.quick().mc_targets
    assert set(s["stage_seconds"]) >= {"random baseline", "uniform baseline",
                                       "DOC, adjoint method (projected_lbfgs)",
                                       "DOC, adjoint method (fbsm)", "static optimum",
                                       "DOC from the static optimum", "joint optimum",
                                       "New Jersey coast (uniform and DOC)"}


@pytest.mark.parametrize("script", ["fig1.py", "fig3.py", "table1.py"])
def test_paper_figure_scripts_redraw_from_the_outputs(quick_run, script):
    import subprocess
    import sys
    from pathlib import Path

    out, _ = quick_run
    path = Path(__file__).resolve().parents[1] / "paper_figures" / script
    res = subprocess.run([sys.executable, str(path), str(out)], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    if script == "table1.py":
        assert len(res.stdout.strip().splitlines()) == len(CASES) + 1


def test_table1_columns_and_order(quick_run):
    out, _ = quick_run
    with open(out / "table1.csv") as f:
        rows = {r["case"]: r for r in csv.DictReader(f)}
    assert list(next(iter(rows.values()))) == TABLE_COLUMNS
    assert set(rows) == set(CASES)
    # grouped by start: the paper's random deployment, then a free one
    assert [r["start"] for r in rows.values()] == ["random"] * 6 + ["free"] * 4
    # every adjoint row is a converged solve on the speed disk
    for case in ("doc_adjoint", "doc_fbsm", "doc_time_averaged", "doc_from_static",
                 "joint_optimum"):
        assert rows[case]["status"] == "converged", rows[case]
        assert rows[case]["speed_bound"].endswith("(disk)")
    # the paper's SLSQP row speaks the same status words: the iteration limit is
    # "max_iterations" only when SLSQP really ran the whole budget
    _, summary = quick_run
    mix = summary["details"]["doc_mixture"]
    assert rows["doc_mixture"]["status"] in ("converged", "max_iterations", "failed")
    assert (rows["doc_mixture"]["status"] == "max_iterations") == (
        not mix["success"] and mix["iterations"] >= Budget.quick().nlp_iterations), mix
    p = {c: float(r["P_t"]) for c, r in rows.items()}
    assert p["doc_adjoint"] > p["uniform"] > p["random"]
    assert p["doc_mixture"] > p["uniform"]
    assert float(rows["uniform"]["paper_P_t"]) == 0.2978


def test_each_free_deployment_row_is_at_least_the_one_it_starts_from(quick_run):
    """Zero control keeps the static optimum still, and DOC's optimum from it is a
    feasible point of the joint problem: converged descents from them do not lose."""
    _, summary = quick_run
    p = {c: r["P_t"] for c, r in summary["rows"].items()}
    d = summary["details"]
    # -J = P_t - effort of each descent; P_t itself is at least that
    assert p["doc_from_static"] >= p["static_optimum"], p
    assert -d["joint_optimum"]["objective_history"][-1] >= \
        -d["doc_from_static"]["objective_history"][-1] - 1e-12, d["joint_optimum"]["message"]
    assert d["joint_optimum"]["initial"]["kind"] == "joint"


def test_new_jersey_variant(quick_run):
    """The coast variant: DOC converged on the disk, no agent on land, the coast drawn.

    The density's promise is checked by the flow paths (targets from the law of
    tracks at sea): within 5 % plus three standard errors (the quick run's 48 x 44
    transport is diffusive), and DOC beats uniform on both.
    """
    out, summary = quick_run
    nj = summary["new_jersey"]
    assert 0.15 < nj["land_fraction"] < 0.4
    rows = nj["rows"]
    assert set(rows) == {"uniform", "doc_adjoint"}
    assert rows["doc_adjoint"]["status"] == "converged"
    for name, r in rows.items():
        assert r["agent_positions_on_land"] == 0, name
        tol = 0.05 * r["P_t"] + 3 * r["P_t_flow_path_stderr"]
        assert abs(r["P_t_flow_path"] - r["P_t"]) <= tol, (name, r)
    assert rows["doc_adjoint"]["P_t"] > rows["uniform"]["P_t"]
    assert rows["doc_adjoint"]["P_t_flow_path"] > rows["uniform"]["P_t_flow_path"]
    ds = read_netcdf(out / "solution_new_jersey_doc_adjoint.nc", require=("density", "land"))
    land = ds["land"].values.astype(bool)
    assert land.mean() == pytest.approx(nj["land_fraction"])
    assert float(np.abs(ds["density"].values[:, land]).max()) == 0.0
    speed = np.hypot(ds["control_x"].values, ds["control_y"].values)
    assert speed.max() <= summary["scenario"]["u_max_kmh"] * (1 + 1e-12)
    assert float(speed[:, land].max()) == 0.0
    ag = read_netcdf(out / "agents_new_jersey_doc_adjoint.nc", require=("agent_x",))
    assert ag.sizes["agent"] == 50
    assert (out / "fig_new_jersey.png").stat().st_size > 0
    assert (out / "table1_new_jersey.md").is_file()


def test_agents_achieve_what_the_density_promised(quick_run):
    """The agents flying the DOC feedback law achieve the density's P_t.

    Monte Carlo on the real trajectories (12,000 targets in the quick run, standard
    error ~0.004): at least 0.98 of the density's P_t less two standard errors.
    """
    _, summary = quick_run
    for case in ("doc_adjoint", "doc_fbsm"):
        r = summary["rows"][case]
        assert r["agents_controller"] == "feedforward"
        assert r["P_t_monte_carlo"] >= 0.98 * r["P_t"] - 2 * r["P_t_monte_carlo_stderr"], r
    # the paper's mixture path is not flyable: its recovered velocity exceeds the top
    # speed, and potential-field agents (its controller) fall short of its density
    d = summary["details"]["doc_mixture"]
    assert d["recovered_max_speed_kmh"] > summary["scenario"]["u_max_kmh"]
    r = summary["rows"]["doc_mixture"]
    assert r["agents_controller"] == "potential" and r["P_t_monte_carlo"] < r["P_t"], r


def test_doc_controls_stay_in_the_disk_and_fbsm_matches_lbfgs(quick_run):
    _, summary = quick_run
    for case in ("doc_adjoint", "doc_fbsm"):
        d = summary["details"][case]
        assert d["max_speed_over_bound"] <= 1 + 1e-9, d
        assert d["fast_mass_fraction_max"] == 0.0
    p = {c: r["P_t"] for c, r in summary["rows"].items()}
    # the sweep converges to an optimum of its own: the distinct-sensor objective has local
    # optima, and the sweep's lies within 1 % below the quasi-Newton one's
    assert p["doc_fbsm"] >= 0.99 * p["doc_adjoint"], p


def test_mixture_row_satisfies_its_constraints(quick_run):
    _, summary = quick_run
    d = summary["details"]["doc_mixture"]
    assert d["weight_sum_error"] <= 1e-10 and d["min_weight"] >= -1e-12
    assert d["displacement_ratio"] <= 1 + 1e-8
    assert d["transport_residual_l1_max"] <= 1e-6


def test_doc_optimum_satisfies_projected_condition():
    """The adjoint-DOC optimum of a small scenario: projected residual <= 5 % of its start.

    The reduced J is only piecewise smooth (upwinding, limiters), so the projected
    gradient does not fall to round-off; here the residual test alone (no J-change
    test) must pass at 5 % of the start residual, on the speed disk. The paper's
    piece sum: the distinct-sensor objective's residual stalls near 5 % on this
    problem (``docs/optimisation.md``), and its solves stop on the J-change test.
    """
    sc = Scenario.quick(nx=24, ny=22, horizon_hours=4.0, window_hours=1.0, n_headings=8,
                        n_speeds=2, coverage_model="piece_sum")
    res, J = solve_adjoint_doc(sc, maxiter=300, levels=1, rtol=5e-2, ftol=0.0, eps=0.0)
    assert res.status == "converged" and "projected residual" in res.message
    assert res.residual <= 5e-2 * res.history["residual"][0]
    assert res.history["objective"][-1] < res.history["objective"][0]
    # the control respects the AUV speed disk everywhere
    assert np.hypot(res.u[:, 0], res.u[:, 1]).max() <= sc.u_max_kmh * (1 + 1e-12)


def test_doc_solve_takes_about_one_evaluation_per_iteration():
    """Coarse to fine on ``Scenario.quick()``: the finest grid's unit steps are accepted.

    From this start (1e-9 noise on the coarsest grid, seed 3) the earlier active band
    of the projected L-BFGS, ``u_max min(1e-3, r / r_ref)``, let the quasi-Newton step
    carry cells just inside the rim past it; the projection cut the step and most
    iterations then halved it: 279 evaluations for 98 finest iterations. With the
    1 % band and the radial gradient step of the active cells, five starts took
    1.01-1.06 evaluations per iteration. The solve must also converge on the disk.
    """
    from adjointdoc.doc import continuation_grids

    sc = Scenario.quick()
    nx, ny = continuation_grids(sc)[0]
    u0 = 1e-9 * np.random.default_rng(3).standard_normal((sc.n_intervals, 2, ny, nx))
    res, J = solve_adjoint_doc(sc, u0=u0)
    assert res.status == "converged"
    finest = res.levels[-1]
    assert J.n_forward <= 1.25 * (finest.iterations + 1), (J.n_forward, finest.iterations)
    assert np.hypot(res.u[:, 0], res.u[:, 1]).max() <= sc.u_max_kmh * (1 + 1e-12)
