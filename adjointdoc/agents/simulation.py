"""The simulation driver: N vehicles fly the optimal density phi*(x, t), recorded as a Dataset.

:func:`simulate_agents` validates the target density, the drift, the
feed-forward law and the obstacles, packs them for the compiled agent pass
(:func:`adjointdoc._kernels.agents.run_agents`) and wraps its record.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence

import numba
import numpy as np
import xarray as xr

from adjointdoc._kernels import agents as kern
from adjointdoc._version import __version__
from adjointdoc.agents.checks import check_positive, check_seed, float_array
from adjointdoc.agents.controller import ControllerParams, gauss_taps
from adjointdoc.agents.deployment import initial_positions
from adjointdoc.agents.obstacles import (
    Obstacle,
    check_obstacles,
    land_obstacles,
    land_rectangles,
    pack_obstacles,
)
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.solution_check import (
    AGENT_DIM,
    AGENT_TIME,
    AGENT_VX,
    AGENT_VY,
    AGENT_X,
    AGENT_Y,
)
from adjointdoc.vehicle import VehicleParams

__all__ = ["SENSOR_STEP_HOURS", "simulate_agents"]


#: default sensor update step of the paper, 10 s, in hours
SENSOR_STEP_HOURS = 10.0 / 3600.0


# ----------------------------------------------------------------- simulation
def _density_frames(density_series, times, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    times = float_array("times", times, "a 1-D array of control times in hours")
    if times.ndim != 1 or times.size < 2 or not np.all(np.isfinite(times)):
        raise ShapeError(
            f"times has shape {times.shape}; it must be a finite 1-D array of at least 2 "
            "control times in hours (t_0 ... t_K)"
        )
    if not np.all(np.diff(times) > 0):
        raise ValidationError("times must be strictly increasing (hours)")
    d = np.asarray(density_series)
    if d.ndim == 2:
        phi = grid.check_field("density_series", d)[None]
    else:
        phi = grid.check_field("density_series", d, lead=(times.size,))
    if not np.all(np.isfinite(phi)):
        raise ValidationError("density_series must be finite; it has NaN or inf values")
    low = float(phi.min())
    if low < -1e-12 * max(float(phi.max()), 0.0):
        raise ValidationError(
            f"density_series must be non-negative (min {low:.3g}); negative round-off below "
            f"1e-12 of the maximum is clipped, larger negatives are an error"
        )
    # a transported density carries round-off negatives (~1e-95) in its far tails
    phi = np.maximum(phi, 0.0)
    mass = grid.integrate(phi)
    if np.any(mass <= 0):
        k = int(np.argmin(mass))
        raise ValidationError(f"density_series frame {k} has zero mass; every frame needs mass > 0")
    return phi / mass[:, None, None], times


def _drift_frames(drift, times: np.ndarray, grid: Grid) -> np.ndarray | None:
    if drift is None:
        return None
    K = times.size - 1
    if callable(drift):
        X, Y = grid.mesh()
        frames = []
        for t in times[:K]:
            wx, wy = drift(X, Y, float(t))
            frames.append(
                np.stack([np.broadcast_to(wx, grid.shape), np.broadcast_to(wy, grid.shape)])
            )
        w = np.asarray(frames, dtype=float)
    else:
        w = drift
    # the same rule as the density's drift, plus a field at every control time
    w = grid.check_drift(w, K, control_times=True)
    if w.ndim == 3:
        w = w[None]
    return np.ascontiguousarray(w)


def _control_frames(control, times: np.ndarray, grid: Grid, vehicle: VehicleParams):
    """Validate the feed-forward law: (K, 2, ny, nx), finite, within the top speed."""
    if control is None:
        return None
    u = float_array("control", control, "a (K, 2, ny, nx) array of km/h")
    K = times.size - 1
    if u.shape != (K, 2) + grid.shape:
        raise ShapeError(
            f"control has shape {u.shape}; expected (K, 2, ny, nx) = {(K, 2) + grid.shape}, "
            f"one frame per control interval of times"
        )
    if not np.all(np.isfinite(u)):
        raise ValidationError("control contains NaN or inf; every value must be finite (km/h)")
    top = float(np.sqrt(u[:, 0] ** 2 + u[:, 1] ** 2).max()) if u.size else 0.0
    if top > vehicle.u_max_kmh * (1 + 1e-9):
        raise ValidationError(
            f"the control asks for {top:.6g} km/h, above the vehicle's top speed "
            f"{vehicle.u_max_kmh:.6g} km/h; one vehicle has one speed: build the vehicle with "
            f"VehicleParams(u_max_kmh=<the speed bound the control was optimised with>)"
        )
    return np.ascontiguousarray(u)


def simulate_agents(
    density_series: np.ndarray,
    times: np.ndarray,
    grid: Grid,
    n_agents: int,
    controller: ControllerParams | None = None,
    vehicle: VehicleParams | None = None,
    initial: str | np.ndarray = "sample",
    seed: int | None = 0,
    sensor_step_hours: float = SENSOR_STEP_HOURS,
    drift: np.ndarray | Callable | None = None,
    obstacles: Sequence[Obstacle] = (),
    record_every: int = 1,
    control: np.ndarray | None = None,
    land: np.ndarray | None = None,
) -> xr.Dataset:
    """Drive ``n_agents`` vehicles to follow ``density_series`` and record them.

    Parameters
    ----------
    density_series : ndarray, shape (K + 1, ny, nx) or (ny, nx)
        Target density phi*_k at the control times (each frame is normalised to
        unit mass), or one static frame.
    times : ndarray, shape (K + 1,)
        Control times, hours, strictly increasing. The run covers
        ``[times[0], times[-1]]``; for a static density only the ends matter.
    grid : Grid
    n_agents : int
    controller : ControllerParams, optional
    vehicle : VehicleParams, optional
    initial : {"sample", "stratified", "random"} or ndarray, shape (n_agents, 2)
        ``"sample"``: iid from phi*_0 (the paper's "another possibility");
        ``"stratified"``: a stratified sample of phi*_0 (:func:`stratified_sample`),
        without the clumps of an iid draw; ``"random"``: uniform over the region
        (the paper's run); or positions. Samples inside obstacles are redrawn.
    seed : int or None
        Seed of the initial deployment; the dynamics are deterministic.
    sensor_step_hours : float
        Integration and sensor step, hours (default 10 s). It must divide
        ``times[-1] - times[0]``.
    drift : ndarray or callable, optional
        Ocean current w, km/h: (2, ny, nx) static, (K, 2, ny, nx) or
        (K + 1, 2, ny, nx) (piecewise constant on the control intervals), or
        ``w(X, Y, t) -> (wx, wy)`` evaluated on the cell centres at each t_k.
    obstacles : sequence of Disc or ConvexPolygon
    record_every : int
        Record every this many steps (the initial state is always recorded).
    control : ndarray, shape (K, 2, ny, nx), optional
        The optimal feedback law u*(x, t) through the water, km/h, piecewise
        constant on the control intervals: the control the density was
        optimised with. It must respect the vehicle's top speed,
        ``|u*| <= vehicle.u_max_kmh`` (one vehicle, one speed). With it, the
        default controller flies u* and corrects with the potential field (see
        :class:`ControllerParams` ``mode``).
    land : ndarray of bool, shape (ny, nx), optional
        Land mask, True on land (:meth:`Grid.check_land`). Its cells become the
        rectangles of :func:`~adjointdoc.agents.obstacles.land_obstacles`, added
        to ``obstacles`` (known from the start, so the controller steers clear of
        the coast), and no agent ever ends a step in a land cell. None (default):
        open sea.

    Returns
    -------
    xarray.Dataset
        dims (agent_time, agent); ``agent_x``, ``agent_y`` (km) and ``agent_vx``,
        ``agent_vy`` (velocity through water, km/h; ground velocity is ``v + w``),
        named apart from a solution's ``x``, ``y`` and ``time`` so that
        ``xr.merge([solution, agents])`` holds both. Attributes hold the
        controller, vehicle, grid and obstacles as JSON strings plus the run's
        diagnostics ``max_water_speed_kmh``, ``min_neighbour_distance_km`` and
        ``guard_projections``; with ``land``, ``land_rectangles`` (JSON list of
        ``[x0, y0, x1, y1]`` km) and ``land_cells``. :func:`adjointdoc.io.agent_tracks` reads the
        positions back, checked.

    Notes
    -----
    Between control times the target is piecewise constant, phi*_k on
    [t_k, t_{k+1}), matching the piecewise-constant control of the macroscopic
    layer. Per sensor step dt, for every agent::

        W = log(phi^) - log(phi^ + rho^ + eps)          (log of -U_att, (22))
        U = -W + sum_j A exp(-d_ij / l) + sum_o A_o exp(-d_o / l_o)
        f = f_max sat(-l_g grad U),  sat(g) = g / max(1, |g|)
        v <- backward Euler of v' = f - (a1 + a2 |v|) v,   |v| <= u_max
        x <- x + dt (v + w(x, t))

    where phi^ and rho^ are phi*_k and the agents' cloud-in-cell histogram, both
    blurred by the same Gaussian of width h (so ``rho = phi*`` is the steady
    state, wall losses cancel), and grad W is interpolated bilinearly. That is
    the potential mode. In feed-forward mode the vehicle is commanded to the
    water velocity ``v* = sat(u*(x, t) + beta u_max sat(-l_g grad U))``
    (bilinear u*, inward part removed near known obstacles, ``beta =
    correction_fraction``) with the thrust that reaches it in one step, saturated
    at ``f_max``; at equilibrium (agents distributed as phi*) grad W vanishes and
    each agent flies the characteristics of the continuity equation.
    """
    controller = ControllerParams() if controller is None else controller
    vehicle = VehicleParams() if vehicle is None else vehicle
    if not isinstance(controller, ControllerParams):
        raise ValidationError(
            f"controller must be a ControllerParams, got {type(controller).__name__}"
        )
    if not isinstance(vehicle, VehicleParams):
        raise ValidationError(f"vehicle must be a VehicleParams, got {type(vehicle).__name__}")
    if not isinstance(grid, Grid):
        raise ValidationError(f"grid must be a Grid, got {type(grid).__name__}; e.g. "
                              f"Grid(nx=64, ny=64, Lx=90.0, Ly=82.51)")
    seed = check_seed(seed)
    if isinstance(n_agents, bool) or not isinstance(n_agents, int | np.integer) or n_agents < 1:
        raise ValidationError(f"n_agents={n_agents!r} must be an integer >= 1, e.g. n_agents=50")
    if isinstance(record_every, bool) or not isinstance(record_every, int | np.integer) or (
        record_every < 1
    ):
        raise ValidationError(f"record_every={record_every!r} must be an integer >= 1")
    check_positive("simulate_agents", "sensor_step_hours", sensor_step_hours, SENSOR_STEP_HOURS)
    phi, times = _density_frames(density_series, times, grid)
    static = phi.shape[0] == 1
    t0, t1 = float(times[0]), float(times[-1])
    dt = float(sensor_step_hours)
    n_steps = int(round((t1 - t0) / dt))
    if n_steps < 1 or abs(n_steps * dt - (t1 - t0)) > 1e-6 * max(1.0, t1 - t0):
        raise ValidationError(
            f"sensor_step_hours={dt!r} does not divide the horizon {t1 - t0!r} h "
            f"({(t1 - t0) / dt:.4f} steps); pick a step of horizon / integer"
        )
    if record_every > n_steps:
        raise ValidationError(
            f"record_every={record_every} exceeds the {n_steps} steps of the run"
        )
    obstacles = check_obstacles(obstacles)
    given = obstacles
    if land is None:
        land_mask = np.zeros((1, 1), np.uint8)
    else:
        land_mask = grid.check_land(land).astype(np.uint8)
        # the land's rectangles are physical like any obstacle; the mask is the
        # kernel's last guard where two rectangles touch
        obstacles = obstacles + land_obstacles(land_mask, grid)
    obs, vstart, pvx, pvy = pack_obstacles(obstacles)
    for o in range(len(obstacles)):
        # an obstacle with no part in the region is almost surely a unit or sign slip
        cx, cy, rad = obs[o, kern.O_BCX], obs[o, kern.O_BCY], obs[o, kern.O_BRAD]
        if cx + rad <= 0 or cx - rad >= grid.Lx or cy + rad <= 0 or cy - rad >= grid.Ly:
            raise ValidationError(
                f"obstacles[{o}] (centre ({cx:.4g}, {cy:.4g}) km, extent {rad:.4g} km) lies "
                f"outside the region [0, {grid.Lx:g}] x [0, {grid.Ly:g}] km; obstacle "
                "coordinates are km in the region's frame, so move it inside or drop it"
            )
    w = _drift_frames(drift, times, grid)
    u_ff = _control_frames(control, times, grid, vehicle)
    mode = controller.mode or ("feedforward" if u_ff is not None else "potential")
    if mode == "feedforward" and u_ff is None:
        raise ValidationError(
            "ControllerParams mode='feedforward' needs the optimal feedback law: pass "
            "control=u (K, 2, ny, nx), or use mode='potential' for the potential field alone"
        )

    # control interval of every step; the tiny shift puts a step that starts
    # exactly on t_k into interval k
    t_steps = t0 + np.arange(n_steps) * dt
    interval = np.searchsorted(times, t_steps + 1e-9 * dt, side="right") - 1
    interval = np.clip(interval, 0, times.size - 2).astype(np.int64)
    step_k = np.zeros(n_steps, np.int64) if static else interval
    if w is None:
        has_drift = False
        w_arr = np.zeros((1, 2, grid.ny, grid.nx))
        step_w = np.zeros(n_steps, np.int64)
    else:
        has_drift = True
        w_arr = w
        step_w = np.minimum(interval, w.shape[0] - 1)

    rng = np.random.default_rng(seed)
    pos = initial_positions(initial, int(n_agents), phi[0], grid, rng, obstacles)
    n = int(n_agents)
    st = np.zeros((4, n))
    st[:2] = pos.T

    c = controller
    h = c.kde_bandwidth_km
    taps_x = gauss_taps(h, grid.dx, c.kde_truncate)
    taps_y = gauss_taps(h, grid.dy, c.kde_truncate)
    phihat = np.empty_like(phi)
    kern.blur_stack(phi, taps_x, taps_y, phihat)
    kde_every = max(1, int(round(c.kde_update_hours / dt)))
    eps = c.likelihood_floor / grid.area
    rep_cut = c.repulsion_cutoff * c.repulsion_length_km
    # cells at least one cutoff wide (the 3x3 stencil is then exact) and holding
    # about 2 agents or more on average, so the cell array stays O(N)
    cs = max(rep_cut, math.sqrt(grid.area / (2.0 * n)))
    ncx = max(1, int(grid.Lx // cs))
    ncy = max(1, int(grid.Ly // cs))
    a1, a2, f_max = vehicle.rates()
    par = np.zeros(kern.N_PAR)
    par[kern.P_DT] = dt
    par[kern.P_DX], par[kern.P_DY] = grid.dx, grid.dy
    par[kern.P_LX], par[kern.P_LY] = grid.Lx, grid.Ly
    par[kern.P_GAIN] = c.gain_length_km
    par[kern.P_REP_AMP] = c.repulsion_strength
    par[kern.P_REP_LEN] = c.repulsion_length_km
    par[kern.P_REP_CUT] = rep_cut
    par[kern.P_CS] = cs
    par[kern.P_OBS_AMP] = c.obstacle_strength
    par[kern.P_OBS_LEN] = c.obstacle_length_km
    par[kern.P_OBS_CUT] = c.obstacle_cutoff * c.obstacle_length_km
    par[kern.P_A1], par[kern.P_A2], par[kern.P_FMAX] = a1, a2, f_max
    par[kern.P_UMAX] = vehicle.u_max_kmh
    par[kern.P_FF] = 1.0 if mode == "feedforward" else 0.0
    par[kern.P_BETA] = c.correction_fraction
    ctrl = u_ff if mode == "feedforward" else np.zeros((1, 2, 1, 1))
    step_u = interval if mode == "feedforward" else np.zeros(n_steps, np.int64)

    n_rec = n_steps // record_every + 1
    rec = np.empty((n_rec, 4, n))
    min_nn = np.array([np.inf])
    smax = np.zeros(n)
    nguard = np.zeros(n, np.int64)
    # One compiled pass serves both modes: the serial mode runs it on one thread.
    threads = numba.get_num_threads()
    numba.set_num_threads(threads if c.parallel else 1)
    try:
        kern.run_agents(
            st, step_k, step_w, step_u, phihat, w_arr, has_drift, ctrl, t0, taps_x, taps_y,
            kde_every, eps, ncx, ncy, par, obs, vstart, pvx, pvy, land_mask, land is not None,
            record_every, rec, min_nn, smax, nguard,
        )  # fmt: skip
    finally:
        numba.set_num_threads(threads)

    t_rec = t0 + np.arange(n_rec) * record_every * dt
    dims = (AGENT_TIME, AGENT_DIM)
    ds = xr.Dataset(
        {
            AGENT_X: (dims, rec[:, 0], {"units": "km", "long_name": "agent easting"}),
            AGENT_Y: (dims, rec[:, 1], {"units": "km", "long_name": "agent northing"}),
            AGENT_VX: (dims, rec[:, 2], {"units": "km h-1",
                                         "long_name": "agent x velocity through water"}),
            AGENT_VY: (dims, rec[:, 3], {"units": "km h-1",
                                         "long_name": "agent y velocity through water"}),
        },
        coords={
            AGENT_TIME: (AGENT_TIME, t_rec, {"units": "h", "long_name": "agent recording time",
                                             "standard_name": "time"}),
            AGENT_DIM: (AGENT_DIM, np.arange(n), {"units": "1", "long_name": "agent index"}),
        },
        attrs={
            "adjointdoc_version": __version__,
            "controller": c.to_json(),
            "vehicle": vehicle.to_json(),
            "grid": json.dumps(grid.to_dict()),
            "obstacles": json.dumps([o.to_dict() for o in given]),
            "initial": initial if isinstance(initial, str) else "given",
            "seed": -1 if seed is None else int(seed),
            "sensor_step_hours": dt,
            "record_every": int(record_every),
            "target_interpolation": "piecewise constant on [t_k, t_k+1)",
            "likelihood": "L = 1/(phi^ + rho^ + eps); control descends -log(phi^ L)",
            "controller_mode": mode,
            "drift": "none" if w is None else "gridded",
            "max_water_speed_kmh": float(smax.max()),
            "min_neighbour_distance_km": float(min_nn[0]),
            "guard_projections": int(nguard.sum()),
        },
    )
    if land is not None:
        blocks = land_rectangles(land_mask.astype(bool))
        ds.attrs["land_rectangles"] = json.dumps(
            [[int(i0) * grid.dx, int(j0) * grid.dy, int(i1) * grid.dx, int(j1) * grid.dy]
             for i0, i1, j0, j1 in blocks])
        ds.attrs["land_cells"] = int(land_mask.sum())
    return ds
