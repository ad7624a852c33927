"""Agents flown over a stored plan, and their Monte Carlo P_t (``adjointdoc fly``).

:func:`fly_plan` flies one plan given as arrays, as the agents stage of
``adjointdoc paper`` flies each row of Table I: N vehicles follow the plan's
density with its feedback law (or the potential field alone) in the drift, land
as obstacles, and targets drawn from the target model score their recorded
trajectories (:func:`adjointdoc.montecarlo.monte_carlo_probability`).
:func:`fly_solution` does the same for a solution dataset (a file written by
``adjointdoc run`` or ``paper``): it reads the plan, its drift (velocity minus
control), its land mask and its scenario, and sets the agents' P_t next to the
density's.
"""

from __future__ import annotations

import dataclasses
import json
import numbers

import numpy as np
import xarray as xr

from adjointdoc.agents.controller import MODES, ControllerParams
from adjointdoc.agents.obstacles import Obstacle
from adjointdoc.agents.simulation import SENSOR_STEP_HOURS, simulate_agents
from adjointdoc.detection import TargetModel, check_target_model, probability
from adjointdoc.discretization import Discretization
from adjointdoc.errors import ConfigError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.io import json_attr, validate_solution
from adjointdoc.montecarlo import monte_carlo_probability
from adjointdoc.scenario import Scenario
from adjointdoc.solution_check import stored_land
from adjointdoc.vehicle import VehicleParams

__all__ = ["fly_plan", "fly_solution", "RECORD_EVERY", "MC_TARGETS", "MC_SEED_OFFSET",
           "MAX_AGENTS", "MAX_TARGETS"]

#: sensor steps between recorded positions (the paper's: one minute at 10 s steps)
RECORD_EVERY = 6
#: targets of the agents' Monte Carlo by default (standard error <= 0.0035)
MC_TARGETS = 20_000
#: the targets' seed is the deployment's plus this, as in the paper's agents stage
MC_SEED_OFFSET = 100
#: the largest swarm and target sample :func:`fly_solution` accepts
MAX_AGENTS = 100_000
MAX_TARGETS = 10_000_000


def _count(name: str, value, low: int, high: int, what: str, fix: str) -> int:
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral) \
            or not low <= value <= high:
        raise ValidationError(
            f"{name}={value!r} must be an integer with {low} <= {name} <= {high:,} ({what}); "
            f"{fix}"
        )
    return int(value)


def fly_plan(
    density: np.ndarray,
    times: np.ndarray,
    grid: Grid,
    model,
    *,
    control: np.ndarray | None = None,
    drift: np.ndarray | None = None,
    land: np.ndarray | None = None,
    obstacles: tuple[Obstacle, ...] = (),
    n_agents: int | None = None,
    mode: str = "feedforward",
    seed: int = 0,
    mc_targets: int = MC_TARGETS,
    mc_seed: int | None = None,
    stratified: bool = False,
    vehicle: VehicleParams | None = None,
    controller: ControllerParams | None = None,
    sensor_step_hours: float = SENSOR_STEP_HOURS,
    record_every: int = RECORD_EVERY,
) -> tuple[xr.Dataset, dict]:
    """Fly agents over one plan and score their trajectories by Monte Carlo.

    Parameters
    ----------
    density : ndarray, shape (K + 1, ny, nx)
        The plan's density at the interval boundaries.
    times : ndarray, shape (K + 1,)
        Its times, h.
    grid : Grid
    model : adjointdoc.detection.TargetModel
        The target law and the detection parameters; with ``n_agents`` other
        than ``model.n_agents`` the targets are scored for that many sensors.
    control : ndarray, shape (K, 2, ny, nx), optional
        The plan's feedback law u through the water, km/h; needed by
        ``mode="feedforward"``, not read by ``"potential"``.
    drift : ndarray, optional
        Ocean current w, km/h, as :func:`simulate_agents` takes it.
    land : ndarray of bool, shape (ny, nx), optional
        Land mask, True on land: obstacles no agent enters, and the targets are
        drawn from the law of tracks that stay at sea.
    obstacles : tuple of Disc or ConvexPolygon
        Further obstacles.
    n_agents : int, optional
        Default ``model.n_agents``.
    mode : {"feedforward", "potential"}
        Fly the feedback law with the potential-field correction, or the
        paper's potential field alone (see :class:`ControllerParams`).
    seed : int
        Seed of the deployment.
    mc_targets : int
        Targets of the Monte Carlo.
    mc_seed : int, optional
        Seed of the targets; default ``seed + MC_SEED_OFFSET``.
    stratified : bool
        Also fly a stratified deployment of the same density (same seeds) and
        score it.
    vehicle : VehicleParams, optional
        Default ``VehicleParams()``; its top speed must cover the control.
    controller : ControllerParams, optional
        The controller's parameters; its ``mode`` is replaced by ``mode``.
    sensor_step_hours : float
        Integration and sensor step, h.
    record_every : int
        Sensor steps between recorded positions (default :data:`RECORD_EVERY`).

    Returns
    -------
    agents : xarray.Dataset
        The iid deployment's trajectories, as :func:`simulate_agents` returns them.
    summary : dict
        ``P_t_monte_carlo`` and ``P_t_monte_carlo_stderr`` of ``agents``; with
        ``stratified``, ``P_t_monte_carlo_stratified`` and its ``_stderr``;
        ``controller_mode``, ``n_agents``, ``n_targets``, ``seed`` and ``mc_seed``.

    Notes
    -----
    The agents' stage of ``adjointdoc paper`` for row ``i`` is this call with
    ``n_agents`` left out, ``seed = scenario.seed + i``, ``mc_seed`` left out
    (``scenario.seed + 100 + i``), ``mc_targets = budget.mc_targets``,
    ``stratified=True``, ``vehicle = VehicleParams.for_scenario(scenario)``,
    ``sensor_step_hours = scenario.sensor_step_seconds / 3600``,
    ``record_every=6``, and ``mode`` and ``control`` from the row. Each agent
    deployment is drawn from the seed alone, and the targets from ``mc_seed``
    alone, so the iid and the stratified swarms meet the same targets.
    """
    if mode not in MODES:
        raise ValidationError(f"mode={mode!r} is not a controller; allowed: {list(MODES)} "
                              f"(--mode {'|'.join(MODES)})")
    if mode == "feedforward" and control is None:
        raise ValidationError(
            "mode='feedforward' flies the plan's feedback law, but no control was given; "
            "pass control=u (K, 2, ny, nx), or fly the potential field alone with "
            "mode='potential' (--mode potential)"
        )
    n = model.n_agents if n_agents is None else _count(
        "n_agents", n_agents, 1, MAX_AGENTS, "agents to fly", "e.g. n_agents=50 (--agents 50)")
    if n != model.n_agents:
        if n < model.gamma:
            raise ValidationError(
                f"n_agents={n} is below gamma={model.gamma} of the target model: a track "
                f"needs gamma distinct sensors, so {n} agents never detect one; fly at "
                f"least {model.gamma} agents (--agents {model.gamma})"
            )
        model = dataclasses.replace(model, n_agents=n)
    mc_targets = _count("mc_targets", mc_targets, 1, MAX_TARGETS, "targets of the Monte Carlo",
                        "e.g. mc_targets=20000 (--targets 20000)")
    mc_seed = seed + MC_SEED_OFFSET if mc_seed is None else mc_seed
    controller = (ControllerParams(mode=mode) if controller is None
                  else dataclasses.replace(controller, mode=mode))

    flown = {}
    for deploy in ("sample", "stratified") if stratified else ("sample",):
        flown[deploy] = simulate_agents(
            density, times, grid, n, vehicle=vehicle, controller=controller,
            control=control if mode == "feedforward" else None, initial=deploy, seed=seed,
            sensor_step_hours=sensor_step_hours, record_every=record_every, drift=drift,
            obstacles=obstacles, land=land)
    agents = flown["sample"]
    summary: dict = {"controller_mode": agents.attrs["controller_mode"], "n_agents": n,
                     "n_targets": mc_targets, "seed": seed, "mc_seed": mc_seed}
    # with land the targets are drawn from the law of tracks at sea, as the density's P_t
    sea = {} if land is None else {"land": land}
    for deploy, ds in flown.items():
        mc = monte_carlo_probability(ds, model, mc_targets, seed=mc_seed, **sea)
        key = "P_t_monte_carlo" + ("" if deploy == "sample" else "_stratified")
        summary[key] = float(mc["p_hat"])
        summary[f"{key}_stderr"] = float(mc["stderr"])
    return agents, summary


def _field(ds, prefix: str, where: str) -> np.ndarray | None:
    """``prefix_x``, ``prefix_y`` on (interval, y, x) as one (K, 2, ny, nx) array, or None."""
    names = (f"{prefix}_x", f"{prefix}_y")
    if not all(v in ds.variables for v in names):
        return None
    for v in names:
        if set(ds[v].dims) != {"interval", "y", "x"} or ds[v].dtype.kind not in "fiu":
            raise ConfigError(f"{where}: variable {v} has dimensions {tuple(ds[v].dims)} and "
                              f"dtype {ds[v].dtype}; a solution stores it as real numbers on "
                              f"(interval, y, x)")
    return np.stack([ds[v].transpose("interval", "y", "x").values.astype(float)
                     for v in names], axis=1)


def fly_solution(
    ds: xr.Dataset,
    *,
    n_agents: int | None = None,
    mode: str = "feedforward",
    seed: int | None = None,
    mc_targets: int = MC_TARGETS,
    stratified: bool = False,
    vehicle: VehicleParams | None = None,
    source: str = "the dataset",
) -> tuple[xr.Dataset, dict]:
    """Fly agents over the plan of a solution dataset and score them (:func:`fly_plan`).

    Parameters
    ----------
    ds : xarray.Dataset
        A solution as ``adjointdoc run`` and ``paper`` write it: ``density`` on
        (time, y, x), ``control_x``, ``control_y`` and ``velocity_x``,
        ``velocity_y`` on (interval, y, x), the target model and the scenario.
        An optional ``land`` on (y, x), 1 on land, becomes obstacles.
    n_agents : int, optional
        Default: the file's N (``n_agents``).
    mode : {"feedforward", "potential"}
        ``"feedforward"`` flies the stored control (its speed must stay within
        the scenario's ``u_max_kmh``); ``"potential"`` the potential field alone.
    seed : int, optional
        Seed of the deployment; default the scenario's ``seed`` (0 without a
        scenario). The targets take ``seed + MC_SEED_OFFSET``.
    mc_targets : int
        Targets of the Monte Carlo (default :data:`MC_TARGETS`).
    stratified : bool
        Also fly and score a stratified deployment.
    vehicle : VehicleParams, optional
        Default ``VehicleParams.for_scenario`` of the file's scenario (without
        one, the top speed of its problem's speed bound).
    source : str
        The file name, for the messages.

    Returns
    -------
    agents : xarray.Dataset
        The trajectories, with the attributes ``scenario``, ``solution`` (the
        source), ``P_t_density``, ``P_t_monte_carlo``, ``P_t_monte_carlo_stderr``,
        ``mc_targets`` and ``mc_seed``; ``adjointdoc animate`` draws them over
        the solution.
    summary : dict
        :func:`fly_plan`'s summary, plus ``P_t_density`` (the density's P_t for
        the same N) and ``land_cells``.

    Raises
    ------
    ConfigError, ShapeError, ValidationError
        A dataset :func:`adjointdoc.io.validate_solution` refuses, a target model
        other than its scenario's, a bad ``land``, a ``mode`` that needs a control
        the file lacks or that the vehicle cannot fly, or a bad count.

    Notes
    -----
    The drift is ``velocity - control`` (``velocity = control + drift``); a
    file whose two agree exactly has none. The density's P_t is the file's
    ``P_t`` attribute when ``n_agents`` is the file's N; for another N it is
    computed from the stored density, velocity, target model and land.
    """

    where = str(source)
    if mode not in MODES:
        raise ValidationError(f"mode={mode!r} is not a controller; allowed: {list(MODES)} "
                              f"(--mode {'|'.join(MODES)})")
    sizes = validate_solution(ds, where)
    check_target_model(ds, where)
    model = TargetModel.from_dataset(ds)
    grid = Grid(sizes["nx"], sizes["ny"], sizes["Lx"], sizes["Ly"])
    density = ds["density"].transpose("time", "y", "x").values.astype(float)
    times = ds["time"].values.astype(float)
    K = model.n_intervals
    if density.shape[0] != K + 1:
        raise ConfigError(
            f"{where}: density has {density.shape[0]} time levels; agents fly a plan given "
            f"at the K + 1 = {K + 1} interval boundaries (a file written by adjointdoc run)"
        )
    sc = None
    if "scenario" in ds.attrs:
        sc = Scenario.from_dict(json.loads(ds.attrs["scenario"]))
    if vehicle is None:
        if sc is not None:
            vehicle = VehicleParams.for_scenario(sc)
        else:
            bound = json.loads(ds.attrs.get("problem", "{}")).get("speed_bound_kmh")
            vehicle = VehicleParams() if bound is None else VehicleParams(u_max_kmh=float(bound))
    if seed is None:
        seed = sc.seed if sc is not None else 0
    step = sc.sensor_step_seconds / 3600.0 if sc is not None else SENSOR_STEP_HOURS
    control = _field(ds, "control", where)
    velocity = _field(ds, "velocity", where)
    for name, field in (("control", control), ("velocity", velocity)):
        if field is not None and field.shape != (K, 2, *grid.shape):
            shape = field.shape[:1] + field.shape[2:]
            raise ConfigError(f"{where}: {name}_x, {name}_y have shape {shape}; a solution "
                              f"stores them on (interval, y, x) = {(K, *grid.shape)}")
        if field is not None and not np.all(np.isfinite(field)):
            raise ValidationError(f"{where}: {name}_x or {name}_y holds NaN or inf; a "
                                  f"solution's velocities are finite km h-1")
    if mode == "feedforward":
        if control is None:
            raise ConfigError(
                f"{where}: holds no control (control_x, control_y on (interval, y, x)) for "
                f"mode='feedforward' to fly; fly the potential field alone with "
                f"mode='potential' (--mode potential)"
            )
        top = float(np.sqrt((control ** 2).sum(axis=1)).max())
        if top > vehicle.u_max_kmh * (1 + 1e-9):
            raise ValidationError(
                f"{where}: its control asks for {top:.6g} km/h, above the vehicle's top speed "
                f"u_max_kmh={vehicle.u_max_kmh:.6g} km/h (allowed: |u| <= u_max_kmh), so the "
                f"plan is not flyable as feed-forward; fly the potential field alone with "
                f"mode='potential' (--mode potential)"
            )
    drift = None
    if control is not None and velocity is not None:
        w = velocity - control
        drift = w if np.any(w != 0.0) else None
    land = stored_land(ds, where)
    if land is not None:
        land = grid.check_land(land, f"{where}: variable land")
    agents, summary = fly_plan(
        density, times, grid, model, control=control, drift=drift, land=land,
        n_agents=n_agents, mode=mode, seed=seed, mc_targets=mc_targets, stratified=stratified,
        vehicle=vehicle, sensor_step_hours=step)
    n = summary["n_agents"]
    if n == model.n_agents and "P_t" in ds.attrs:
        p_density = float(ds.attrs["P_t"])
    else:
        disc = None if sc is None else Discretization(sc.scheme, sc.limiter, sc.stepper)
        sea = {} if land is None else {"land": land}
        p_density = float(probability(density, dataclasses.replace(model, n_agents=n), grid,
                                      velocity=velocity, discretization=disc, **sea))
    summary = {"P_t_density": p_density, **summary,
               "land_cells": 0 if land is None else int(land.sum())}
    agents.attrs.update({
        "title": f"Agents flown over {where} ({n} agents, {summary['controller_mode']})",
        "solution": where,
        "P_t_density": p_density,
        "P_t_monte_carlo": summary["P_t_monte_carlo"],
        "P_t_monte_carlo_stderr": summary["P_t_monte_carlo_stderr"],
        "mc_targets": summary["n_targets"],
        "mc_seed": summary["mc_seed"],
    })
    if sc is not None:
        agents.attrs["scenario"] = json_attr(sc.to_dict())
    return agents, summary
