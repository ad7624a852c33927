"""Reproduction of the paper's Fig. 1, Fig. 3 and Table I (``adjointdoc paper``).

Stages, each timed and logged:

1. Fig. 1 — a PDF moved in a circle about the centre at constant speed (a spiral).
2. Baselines — the random and uniform constant mixtures of Section VI.
3. DOC by the adjoint method from the random mixture, on the speed disk and
   coarse to fine: by projected L-BFGS (the main method) and by the
   forward–backward sweep of the control condition (17).
4. DOC by the Section IV Gaussian-mixture NLP (19)–(21), and its flyable
   variant: fixed component masses, flown on the speed disk (beyond the paper).
5. The static optimum — the best stationary density, placed at t = 0.
6. Agents — N AUVs (the scenario's top speed) fly each row's control as
   feed-forward with the potential-field correction (22); the paper's mixture
   row's recovered velocity is not flyable, so its agents use the potential
   field alone. A Monte Carlo over their real trajectories measures P_t.
   Beside it, the flow-path Monte Carlo: 2,000 independent agents drawn from
   the row's initial density fly its velocity field exactly, the truth of
   what the density plan delivers.
7. The heading map (``studies/heading_map.toml``), the control-effort
   sensitivity, and the New Jersey variant: the uniform and adjoint DOC rows on
   the coast off New Jersey (:func:`new_jersey_stage`), with land for the
   density, the targets and the agents.
8. Table I (CSV and Markdown), Fig. 3, the NetCDF datasets and ``summary.json``.
   Every row is scored under the distinct-sensor coverage (the default) and the
   paper's piece sum.

Compute writes datasets; the figures are drawn from them.
"""

from __future__ import annotations

import contextlib
import csv
import io
import itertools
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from adjointdoc._version import __version__
from adjointdoc.agents import fly_plan
from adjointdoc.animation import write_animation
from adjointdoc.baselines import PAPER_RANDOM, random_row
from adjointdoc.detection import TargetModel, probability
from adjointdoc.doc import DOC_TOLERANCE, solve_adjoint_doc, transport_problem
from adjointdoc.errors import OutputError
from adjointdoc.grid import Grid
from adjointdoc.io import atomic_write_text, json_attr, solution_dataset, write_netcdf
from adjointdoc.methods import METHODS, Budget, Case, MethodResult, table_methods
from adjointdoc.montecarlo import flow_path_probability
from adjointdoc.plotting import (
    plot_density_panels,
    plot_heading_map,
    plot_random_row,
    plot_sensors_over_density,
)
from adjointdoc.scenario import Scenario, read_toml
from adjointdoc.solution_check import agent_tracks
from adjointdoc.studies import Study, run_study
from adjointdoc.transport import Discretization, TransportProblem
from adjointdoc.vehicle import VehicleParams

__all__ = ["PAPER_TABLE", "NEW_JERSEY_ROWS", "fig1_dataset", "new_jersey_stage", "run_paper"]

#: Table I of the paper; its DOC row was computed with the mixture NLP
PAPER_TABLE = {"random": 0.2122, "uniform": 0.2978, "doc_mixture": 0.4348}


# ---------------------------------------------------------------------- Fig. 1


def fig1_dataset(n: int = 192, speed: float = 6.5, hours: float = 6.0):
    """Fig. 1: a PDF moved in a circle about the centre at constant speed.

    Parameters
    ----------
    n : int
        Cells along x (y is scaled to keep square cells).
    speed : float
        Constant tangential speed about the centre, km/h.
    hours : float
        Horizon; the paper shows t = 0, 4 and 6 h.

    Notes
    -----
    The velocity is ``v = speed * e_theta`` about the centre c of the paper's
    90 km x 82.51 km region. Its angular velocity ``speed / |x - c|`` is larger
    near the centre, so an off-centre blob shears into a spiral.
    """
    g = Grid(n, max(2, round(n * 82.51 / 90.0)), 90.0, 82.51)
    K = round(hours * 6)  # the paper's 10 min intervals
    p = TransportProblem(g, hours / K, K, speed,
                         discretization=Discretization("muscl", "vanleer", "ssprk2"))
    X, Y = g.mesh()
    cx, cy = g.centre
    r = np.hypot(X - cx, Y - cy)
    r = np.where(r > 0, r, 1.0)
    u = np.zeros(p.control_shape)
    u[:, 0] = -speed * (Y - cy) / r
    u[:, 1] = speed * (X - cx) / r
    phi0 = g.gaussian((cx + 18.0, cy), np.diag([60.0, 120.0]))
    return solution_dataset(p, p.forward(phi0, u), u,
                            method="prescribed rotation (paper Fig. 1)",
                            tangential_speed_kmh=speed)


# ------------------------------------------------------------------ pipeline


class _Log:
    def __init__(self, echo):
        self.echo = echo
        self.t0 = time.perf_counter()
        self.stages: dict[str, float] = {}

    def __call__(self, msg: str) -> None:
        if self.echo:
            print(f"[{time.perf_counter() - self.t0:7.1f} s] {msg}", flush=True)

    @contextlib.contextmanager
    def stage(self, name):
        """Time a stage into ``self.stages`` and log its start and end."""
        t = time.perf_counter()
        self(f"{name} ...")
        yield
        self.stages[name] = time.perf_counter() - t
        self(f"{name} done in {self.stages[name]:.1f} s")


def _series_dataset(problem, phi, u, model, scenario, method, P_t, **attrs):
    ds = solution_dataset(problem, phi, u, method=method, P_t=P_t,
                          scenario=scenario.to_dict(), seed=scenario.seed, **attrs)
    ds = ds.assign(model.to_dataset_vars())
    ds.attrs.update({k: v for k, v in model.to_attrs().items()})
    return ds


def run_paper(out, *, quick: bool = False, overwrite: bool = True, echo: bool = True,
              budget: Budget | None = None) -> dict:
    """Run every stage and write the outputs into ``out``.

    Parameters
    ----------
    out : path
        Output folder (created if missing).
    quick : bool
        The smoke run: :meth:`Budget.quick` (reduced grid, quadrature and Monte
        Carlo, a few minutes) instead of :meth:`Budget.full`.
    overwrite : bool
        Replace existing outputs; otherwise an existing ``table1.csv`` is an error.
    budget : Budget, optional
        Every iteration limit and sample size of the run; overrides ``quick``.
        The DOC solves stop on :data:`adjointdoc.doc.DOC_TOLERANCE`, not on its
        count (:attr:`Budget.iterations`, 200 per continuation level; the
        forward-backward sweep gets :attr:`Budget.sweep_iterations`).

    Returns
    -------
    dict
        The summary also written to ``summary.json``.
    """
    budget = budget or (Budget.quick() if quick else Budget.full())
    out = Path(out)
    if (out / "table1.csv").exists() and not overwrite:
        raise OutputError(f"{str(out)!r} already holds a table1.csv; pass --overwrite")
    out.mkdir(parents=True, exist_ok=True)
    log = _Log(echo)
    scenario = budget.scenario()
    summary: dict = {"adjointdoc_version": __version__, "quick": budget == Budget.quick(),
                     "budget": asdict(budget),
                     "scenario": scenario.to_dict(), "tolerance": DOC_TOLERANCE, "rows": {}}

    with log.stage("Fig. 1 (transport demo)"):
        ds1 = fig1_dataset(n=budget.fig1_cells)
        write_netcdf(ds1, out / "fig1.nc")
        plot_density_panels(ds1, [0, 4, 6], out / "fig1.png",
                            title="PDF moved in a circle at constant speed (Fig. 1)")
        summary["fig1"] = {"mass_error": float(ds1.attrs["mass_error"]),
                           "min_density": float(ds1.density.min())}

    problem = transport_problem(scenario)
    model = TargetModel.from_scenario(scenario)
    vehicle = VehicleParams.for_scenario(scenario)
    methods = table_methods()
    found: dict[str, MethodResult] = {}
    rows, agents_all = [], {}
    scoring = 0.0
    # each row is solved and then scored (its agents, their Monte Carlo, the flow
    # paths and the piece sum); consecutive methods of one stage are timed together
    for stage, group in itertools.groupby(enumerate(methods), key=lambda im: im[1].stage):
        with log.stage(stage):
            for i, method in group:
                t = time.perf_counter()
                res = method(Case(scenario, model, budget, log,
                                  _start_options(method.name, found)))
                found[method.name] = res
                solved = time.perf_counter()
                row, agents_all[method.name] = _score_row(method, i, res, scenario, model,
                                                          budget, problem, vehicle, log)
                scoring += time.perf_counter() - solved
                row["seconds"] = time.perf_counter() - t
                rows.append(row)
    log.stages["agents and Monte Carlo"] = scoring

    with log.stage("random row over seeds and readings"):
        summary["random_row"] = _random_row_stage(out, scenario, model,
                                                  found["random"].density[0],
                                                  found["uniform"].density[0], budget, log)

    with log.stage("control-effort sensitivity (reduced scenario)"):
        summary["effort_sensitivity"] = effort_sensitivity(budget, log)

    with log.stage("heading map (study)"):
        summary["heading_map"] = _heading_map_stage(out, budget, log)

    with log.stage("New Jersey coast (uniform and DOC)"):
        summary["new_jersey"] = new_jersey_stage(out, budget, log)

    with log.stage("outputs"):
        by_case = {r["case"]: r for r in rows}
        for method in methods:
            case, res = method.name, found[method.name]
            ds = _series_dataset(problem, res.density, res.control, model, scenario,
                                 method.label, by_case[case]["P_t"], case=case, **{
                                     k: v for k, v in res.extras.items()
                                     if not isinstance(v, list | dict)})
            write_netcdf(ds, out / f"solution_{case}.nc")
            ag = agents_all[case]
            ag.attrs.update({"adjointdoc_version": __version__, "case": case,
                             "scenario": json_attr(scenario.to_dict()), "seed": scenario.seed})
            write_netcdf(ag, out / f"agents_{case}.nc")
        doc_res = found["doc_adjoint"]
        doc = _series_dataset(problem, doc_res.density, doc_res.control, model, scenario,
                              METHODS["doc_adjoint"].label, by_case["doc_adjoint"]["P_t"])
        plot_sensors_over_density(doc, agents_all["doc_adjoint"], [0, 6, 12], out / "fig3.png",
                                  title="Sensors over the optimal PDF (DOC, adjoint)")
        write_animation(doc, agents_all["doc_adjoint"], out / "swarm_doc.gif")
        _write_table(out, rows)
        summary["rows"] = by_case
        summary["details"] = {m.name: found[m.name].extras for m in methods
                              if found[m.name].extras}
        summary["ratios"] = _ratios(rows)
        summary["stage_seconds"] = log.stages
        summary["total_seconds"] = time.perf_counter() - log.t0
        atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=float))
    log(f"wrote {out}/table1.csv, table1.md, table1_new_jersey.md, fig1.png, fig3.png, "
        f"fig_new_jersey.png, summary.json and NetCDF files")
    return summary


def _score_row(method, i, res, scenario, model, budget, problem, vehicle, log):
    """One row's agents (iid and stratified), their Monte Carlo, the flow paths and the
    piece sum: its Table I record and the iid agents' dataset."""
    P = res.P_t  # every method's P_t is that of its density path
    # every row flies its control as feed-forward, except a method whose velocity is not
    # flyable (the mixture NLP's): its agents use the paper's potential field. The sensors
    # are deployed as the paper deploys them, iid from the row's initial density; a
    # stratified deployment of the same density is the second column
    mode = "feedforward" if method.flyable else "potential"
    grid = problem.grid
    agents, mc = fly_plan(res.density, problem.times, grid, model,
                          control=res.control if method.flyable else None, mode=mode,
                          drift=problem.drift, land=problem.land,
                          seed=scenario.seed + i, mc_targets=budget.mc_targets,
                          stratified=True, vehicle=vehicle,
                          sensor_step_hours=scenario.sensor_step_seconds / 3600.0,
                          record_every=6)
    flow = flow_path_probability(res.density[0], problem.velocity(res.control), model,
                                 grid, n_agents=budget.flow_path_agents,
                                 n_targets=budget.flow_path_targets,
                                 seed=scenario.seed + 200 + i, land=problem.land)
    pieces = probability(res.density, model, grid, coverage_model="piece_sum",
                         land=problem.land)
    log(f"P_t = {P:.4f} (piece sum {pieces:.4f}), flow paths {flow['P_t']:.4f} +- "
        f"{flow['stderr']:.4f}, agents' Monte Carlo {mc['P_t_monte_carlo']:.4f} +- "
        f"{mc['P_t_monte_carlo_stderr']:.4f} iid, {mc['P_t_monte_carlo_stratified']:.4f} +- "
        f"{mc['P_t_monte_carlo_stratified_stderr']:.4f} stratified "
        f"({agents.attrs['controller_mode']})")
    row = {
        "case": method.name, "label": method.label, "start": method.start, "P_t": P,
        "P_t_piece_sum": float(pieces),
        "P_t_flow_path": flow["P_t"], "P_t_flow_path_stderr": flow["stderr"],
        "flow_path_over_density": flow["P_t"] / P,
        "P_t_monte_carlo": mc["P_t_monte_carlo"],
        "P_t_monte_carlo_stderr": mc["P_t_monte_carlo_stderr"],
        "agents_over_density": mc["P_t_monte_carlo"] / P,
        "P_t_monte_carlo_stratified": mc["P_t_monte_carlo_stratified"],
        "P_t_monte_carlo_stratified_stderr": mc["P_t_monte_carlo_stratified_stderr"],
        "agents_controller": agents.attrs["controller_mode"],
        "speed_bound": res.speed_bound,
        "status": res.table_status,
        "paper_P_t": PAPER_TABLE.get(method.name, float("nan")),
    }
    return row, agents


#: the rows of the New Jersey variant of Table I
NEW_JERSEY_ROWS = ("uniform", "doc_adjoint")


def new_jersey_stage(out: Path, budget: Budget, log=print) -> dict:
    """Table I's uniform and adjoint DOC rows on the coast off New Jersey.

    The scenario is :meth:`Scenario.new_jersey` at the budget's resolution: the
    paper's box with the coast's land mask. Each row is flown by the agents (land
    as obstacles) and checked by the flow paths, with targets drawn from the law of
    tracks at sea. Writes ``solution_new_jersey_*.nc``, ``agents_new_jersey_*.nc``,
    ``table1_new_jersey.md`` and ``fig_new_jersey.png`` (the coast, the DOC density
    and its agents).

    Returns
    -------
    dict
        Per row: ``P_t`` (density), the flow paths' and the agents' P_t with their
        standard errors, ``agent_positions_on_land`` (the recorded agent positions
        in a land cell: zero, since no agent crosses the coast), ``status`` and
        ``seconds``; and ``land_fraction``.
    """
    keep = {k: v for k, v in budget.scenario().to_dict().items()
            if k not in ("Lx", "Ly", "region", "land")}
    sc = Scenario.new_jersey(**keep)
    model = TargetModel.from_scenario(sc)
    problem = transport_problem(sc)
    grid, land = problem.grid, problem.land
    vehicle = VehicleParams.for_scenario(sc)
    rows: dict = {}
    found = {}
    for i, name in enumerate(NEW_JERSEY_ROWS):
        t = time.perf_counter()
        method = METHODS[name]
        res = method(Case(sc, model, budget, log, {}))
        agents, mc = fly_plan(res.density, problem.times, grid, model, control=res.control,
                              drift=problem.drift, land=land, seed=sc.seed + i,
                              mc_targets=budget.mc_targets, vehicle=vehicle,
                              sensor_step_hours=sc.sensor_step_seconds / 3600.0,
                              record_every=6)
        flow = flow_path_probability(res.density[0], problem.velocity(res.control), model,
                                     grid, n_agents=budget.flow_path_agents,
                                     n_targets=budget.flow_path_targets,
                                     seed=sc.seed + 200 + i, land=land)
        tracks = agent_tracks(agents, inside=False)
        ix = np.clip((tracks.x / grid.dx).astype(int), 0, grid.nx - 1)
        iy = np.clip((tracks.y / grid.dy).astype(int), 0, grid.ny - 1)
        rows[name] = {
            "label": method.label, "P_t": res.P_t, "P_t_flow_path": flow["P_t"],
            "P_t_flow_path_stderr": flow["stderr"],
            "P_t_monte_carlo": mc["P_t_monte_carlo"],
            "P_t_monte_carlo_stderr": mc["P_t_monte_carlo_stderr"],
            "agent_positions_on_land": int(np.count_nonzero(land[iy, ix])),
            "status": res.table_status, "seconds": time.perf_counter() - t}
        log(f"  new jersey {name}: P_t = {res.P_t:.4f}, flow paths {flow['P_t']:.4f} +- "
            f"{flow['stderr']:.4f}, agents {mc['P_t_monte_carlo']:.4f} +- "
            f"{mc['P_t_monte_carlo_stderr']:.4f}; agent positions on land: "
            f"{rows[name]['agent_positions_on_land']}")
        ds = _series_dataset(problem, res.density, res.control, model, sc, method.label,
                             res.P_t, case=f"new_jersey_{name}")
        write_netcdf(ds, out / f"solution_new_jersey_{name}.nc")
        agents.attrs.update({"adjointdoc_version": __version__, "case": f"new_jersey_{name}",
                             "scenario": json_attr(sc.to_dict()), "seed": sc.seed})
        write_netcdf(agents, out / f"agents_new_jersey_{name}.nc")
        found[name] = (ds, agents)
    ds, agents = found["doc_adjoint"]
    plot_sensors_over_density(ds, agents, [0, 6, 12], out / "fig_new_jersey.png",
                              title="Sensors over the optimal PDF off New Jersey (DOC)")
    lines = ["| Case | P_t (density) | P_t (flow paths) | P_t (agents, iid) | "
             "Agent positions on land | Status | Time (s) |", "|---|---|---|---|---|---|---|"]
    for r in rows.values():
        lines.append(f"| {r['label']} | {r['P_t']:.4f} | {r['P_t_flow_path']:.4f} ± "
                     f"{r['P_t_flow_path_stderr']:.4f} | {r['P_t_monte_carlo']:.4f} ± "
                     f"{r['P_t_monte_carlo_stderr']:.4f} | {r['agent_positions_on_land']} | "
                     f"{r['status']} | {r['seconds']:.1f} |")
    atomic_write_text(out / "table1_new_jersey.md", "\n".join(lines) + "\n")
    return {"region": sc.to_dict()["region"], "land_fraction": float(land.mean()),
            "rows": rows}


def _start_options(name: str, found: dict) -> dict:
    """The start a row takes from the rows before it: DOC from the static optimum's
    density, and the joint optimum from DOC's optimum from it (on the scenario grid)."""
    if name == "doc_from_static":
        return {"phi0": found["static_optimum"].density[0]}
    if name == "joint_optimum":
        start = found["doc_from_static"]
        return {"phi0": start.density[0], "u0": start.control, "levels": 1}
    return {}


def _random_row_stage(out: Path, scenario, model, random_phi, uniform_phi, budget: Budget,
                      log) -> dict:
    """P_t of the random baseline over the budget's seeds, every reading; random_row.csv, .png."""
    rows = random_row(scenario, range(budget.random_seeds), model=model)
    seeded = probability(random_phi, model, scenario.grid)
    uniform = probability(uniform_phi, model, scenario.grid)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["reading", "mean", "std", "min", "max", "fraction_below_paper",
                *[f"seed_{int(k)}" for k in rows[0].seeds]])
    for r in rows:
        w.writerow([r.reading, *(f"{v:.6g}" for v in (r.mean, r.std, r.low, r.high,
                                                       r.below_paper, *r.P_t))])
        log(f"  {r.reading}: mean {r.mean:.4f}, range {r.low:.4f}-{r.high:.4f}, "
            f"{100 * r.below_paper:.0f} % of the seeds at or below {PAPER_RANDOM}")
    atomic_write_text(out / "random_row.csv", buf.getvalue())
    plot_random_row(rows, out / "random_row.png", seeded=seeded, uniform=uniform)
    return {"seeded_draw": seeded, "seeds": [int(k) for k in rows[0].seeds],
            "readings": {r.reading: {"mean": r.mean, "std": r.std, "min": r.low, "max": r.high,
                                     "fraction_below_paper": r.below_paper}
                         for r in rows}}


#: the study file of the heading map, in a source checkout
HEADING_MAP_STUDY = Path(__file__).resolve().parents[1] / "studies" / "heading_map.toml"


def _heading_map_stage(out: Path, budget: Budget, log) -> dict:
    """Run ``studies/heading_map.toml`` (reduced by the budget); heading_map.nc and .png."""
    if not HEADING_MAP_STUDY.is_file():
        log(f"  skipped: {HEADING_MAP_STUDY} is not here (run from a source checkout)")
        return {"skipped": True}
    d = read_toml(HEADING_MAP_STUDY, "study file")
    hm = budget.heading_map
    if hm:
        d = {**d, **{k: hm[k] for k in ("sweep", "maxiter") if k in hm},
             "variants": {k: d["variants"][k] for k in hm.get("variants", d["variants"])},
             "scenario": {**d["scenario"], **hm.get("scenario", {})}}
    study = Study.from_dict(d, root=HEADING_MAP_STUDY.parent, default_name="heading_map")
    # paper replaces its own outputs: a quick and a full run share the study's name
    ds = run_study(study, out=out / "heading_map", workers=2, progress=False,
                   plan=lambda line: log(f"  {line}"), overwrite=True)
    plot_heading_map(ds, out / "heading_map.png")
    P = ds.P_t
    ratios = {}
    for v in ds.variant.values:
        for k in ds.heading_kappa.values:
            pt = P.sel(variant=v, heading_kappa=k)
            ratios[f"{v}, kappa {k:g}"] = {
                f"{c}/uniform": float(pt.sel(case=c) / pt.sel(case="uniform"))
                for c in ("doc_adjoint", "doc_from_static", "static_optimum")
                if c in ds.case.values}
            log(f"  {v}, kappa {k:g}: " + ", ".join(
                f"{c} {r:.3f}" for c, r in ratios[f"{v}, kappa {k:g}"].items()))
    return {"ratios": ratios, "file": str(out / "heading_map" / "heading_map.nc")}


def effort_sensitivity(budget: Budget, log=print) -> dict:
    """P_t of the adjoint DOC against the effort weight eps, on the reduced scenario.

    Run on ``Scenario.quick()`` (the reduced grid, or the budget's
    ``effort_grid``) so that it stays cheap: it shows that the small effort
    term does not decide P_t.
    """
    nx_ny = budget.effort_grid
    sc = Scenario.quick(nx=nx_ny[0], ny=nx_ny[1]) if nx_ny else Scenario.quick()
    model = TargetModel.from_scenario(sc)
    out: dict = {"scenario": f"Scenario.quick(nx={sc.nx}, ny={sc.ny})", "projected_lbfgs": {}}
    for eps in budget.effort_weights:
        res, J = solve_adjoint_doc(sc, eps=eps, model=model)
        out["projected_lbfgs"][f"{eps:g}"] = {
            "P_t": probability(J.state(res.u), model, sc.grid, velocity=res.u),
            "status": res.status}
        log(f"  eps = {eps:g}: P_t = {out['projected_lbfgs'][f'{eps:g}']['P_t']:.4f} "
            f"({res.status})")
    return out


def _ratios(rows) -> dict:
    p = {r["case"]: r["P_t"] for r in rows}
    out = {f"{c}/{base}": p[c] / p[base] for c in ("doc_adjoint", "doc_fbsm", "doc_mixture",
                                                     "doc_mixture_flyable", "static_optimum")
           for base in ("uniform", "random")}
    out["doc_fbsm/doc_adjoint"] = p["doc_fbsm"] / p["doc_adjoint"]
    out["doc_from_static/static_optimum"] = p["doc_from_static"] / p["static_optimum"]
    out["joint_optimum/doc_from_static"] = p["joint_optimum"] / p["doc_from_static"]
    out["joint_optimum/uniform"] = p["joint_optimum"] / p["uniform"]
    out["doc_time_averaged/doc_adjoint"] = p["doc_time_averaged"] / p["doc_adjoint"]
    out["paper doc/uniform"] = PAPER_TABLE["doc_mixture"] / PAPER_TABLE["uniform"]
    out["paper doc/random"] = PAPER_TABLE["doc_mixture"] / PAPER_TABLE["random"]
    return out


#: the columns of table1.csv
TABLE_COLUMNS = ["case", "start", "P_t", "P_t_piece_sum", "P_t_flow_path",
                 "P_t_flow_path_stderr", "flow_path_over_density", "P_t_monte_carlo",
                 "P_t_monte_carlo_stderr", "agents_over_density",
                 "P_t_monte_carlo_stratified", "P_t_monte_carlo_stratified_stderr",
                 "agents_controller", "speed_bound", "status", "paper_P_t", "seconds"]
#: the Start column of table1.md
START_LABELS = {"random": "the paper's random deployment", "free": "a free deployment"}


def _write_table(out: Path, rows) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=TABLE_COLUMNS, extrasaction="ignore",
                       lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k])
                    for k in TABLE_COLUMNS})
    atomic_write_text(out / "table1.csv", buf.getvalue())
    lines = ["| Start | Case | P_t (density, distinct) | P_t (density, piece sum) | "
             "P_t (flow paths) | P_t (agents, iid) | P_t (agents, stratified) | Speed bound | "
             "Status | Paper | Time (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = "" if np.isnan(r["paper_P_t"]) else f"{r['paper_P_t']:.4f}"
        lines.append(f"| {START_LABELS[r['start']]} | {r['label']} | {r['P_t']:.4f} | "
                     f"{r['P_t_piece_sum']:.4f} | "
                     f"{r['P_t_flow_path']:.4f} ± {r['P_t_flow_path_stderr']:.4f} | "
                     f"{r['P_t_monte_carlo']:.4f} ± "
                     f"{r['P_t_monte_carlo_stderr']:.4f} ({r['agents_controller']}) | "
                     f"{r['P_t_monte_carlo_stratified']:.4f} ± "
                     f"{r['P_t_monte_carlo_stratified_stderr']:.4f} | "
                     f"{r['speed_bound']} | {r['status']} | {paper} | {r['seconds']:.1f} |")
    atomic_write_text(out / "table1.md", "\n".join(lines) + "\n")
