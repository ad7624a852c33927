"""Microscopic layer: N vehicles that follow an optimal density phi*(x, t).

The public entry point is :func:`simulate_agents`. Each agent is a point-mass
AUV (:mod:`adjointdoc.vehicle`) whose thrust is the saturated negative gradient
of a potential made of

* the attraction (22), ``U_att = -phi* L[x | X(t_{k-1})]`` with the likelihood
  ``L = 1 / (phi* + rho + eps)`` built from a kernel density estimate ``rho``
  of the agents at the previous KDE update;
* exponential repulsion from the other agents (cell-list neighbour search) and
  from convex obstacles (discs, polygons), each obstacle acting from its
  ``known_from`` time on.

The controller descends ``-log(-U_att)``, a pointwise positive rescaling of
``U_att`` with the same descent directions; see ``docs/agents.md`` for the
rationale and the steady state.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numba
import numpy as np

from adjointdoc._version import __version__
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.vehicle import VehicleParams

__all__ = [
    "ControllerParams",
    "Disc",
    "ConvexPolygon",
    "simulate_agents",
    "agent_kde",
    "l1_tracking_error",
    "obstacle_distance",
    "hilbert_order",
    "stratified_sample",
]

#: default sensor update step of the paper, 10 s, in hours
SENSOR_STEP_HOURS = 10.0 / 3600.0
#: the controllers: fly the optimal feedback law (+ correction), or the potential field alone
MODES = ("feedforward", "potential")


def _positive(owner: str, name: str, val: float, example: float) -> None:
    if isinstance(val, bool) or not np.isfinite(val) or val <= 0:
        raise ValidationError(
            f"{owner} {name}={val!r} must be positive and finite "
            f"(allowed: 0 < {name} < inf); e.g. {name}={example}"
        )


@dataclass(frozen=True)
class ControllerParams:
    """Potential-field controller parameters (frozen, validated on construction).

    Parameters
    ----------
    kde_bandwidth_km : float
        Standard deviation h of the Gaussian KDE kernel, km. Default 4 km, the
        paper's sensor range: occupation is judged at the scale a sensor covers.
    kde_update_hours : float
        Interval between KDE rebuilds, hours. Default 5 min (30 sensor steps),
        half the paper's control interval: an agent moves at most 0.45 km between
        rebuilds, well below h, and the settled tracking error of the test case
        is the same for 1, 5 and 10 min. Each rebuild costs O(grid), which at
        N = 10^3 would otherwise dominate the cost per agent-step.
    gain_length_km : float
        Thrust gain: a potential slope of ``1 / gain_length_km`` per km gives full
        thrust. Default 4 km (tuned: converges from a random deployment within
        ~5 h on a 40 km region while staying smooth at equilibrium).
    repulsion_strength : float
        Amplitude A of the agent-agent potential ``A exp(-d / l)`` (dimensionless,
        in units of the attraction ``log`` potential). Default 1.
    repulsion_length_km : float
        Length l of the agent-agent repulsion, km. Default 0.5 km.
    repulsion_cutoff : float
        Cutoff radius in units of ``repulsion_length_km``. Default 4 (the force
        there is e^-4 = 1.8 % of its value at contact).
    obstacle_strength, obstacle_length_km, obstacle_cutoff : float
        The same three for obstacles (distance to the obstacle boundary).
        Defaults 2, 0.5 km, 5.
    likelihood_floor : float
        ``eps`` of the likelihood in units of the uniform density ``1 / area``.
        Default 1e-3; it only matters where both phi* and rho vanish.
    kde_truncate : float
        Kernel truncation, in bandwidths. Default 3 (the target and the agents are
        blurred by the same truncated kernel, so truncation adds no bias).
    parallel : bool
        Run the agent pass on all Numba threads; otherwise on one. Only worth it
        from ~10^4 agents on idle cores. On a shared machine, set
        ``OMP_WAIT_POLICY=PASSIVE`` before numba loads: busy-waiting OpenMP threads
        made a 10^3-agent step ~50x slower here.
    mode : {"feedforward", "potential"} or None
        ``"feedforward"``: every agent flies the optimal feedback law u*(x, t)
        (the control the density was optimised with), and the potential field
        adds a correction that pulls the swarm back towards phi*; ``"potential"``:
        the paper's controller, thrust from the potential field alone. ``None``
        (default) picks feed-forward when a control is given, potential otherwise.
    correction_fraction : float
        Feed-forward mode: the largest potential-field correction, as a fraction
        of u_max (the sum is saturated at u_max). Default 0.5 (see docs/agents.md
        for the measurement behind it).
    """

    kde_bandwidth_km: float = 4.0
    kde_update_hours: float = 5.0 / 60.0
    gain_length_km: float = 4.0
    repulsion_strength: float = 1.0
    repulsion_length_km: float = 0.5
    repulsion_cutoff: float = 4.0
    obstacle_strength: float = 2.0
    obstacle_length_km: float = 0.5
    obstacle_cutoff: float = 5.0
    likelihood_floor: float = 1e-3
    kde_truncate: float = 3.0
    parallel: bool = False
    mode: str | None = None
    correction_fraction: float = 0.5

    def __post_init__(self) -> None:
        if self.mode not in (None, *MODES):
            raise ValidationError(
                f"ControllerParams mode={self.mode!r} is not a controller; allowed: "
                f"{list(MODES)} or None (feed-forward when a control is given)"
            )
        c = self.correction_fraction
        if isinstance(c, bool) or not isinstance(c, int | float) or not (np.isfinite(c)
                                                                         and 0 <= c <= 1):
            raise ValidationError(
                f"ControllerParams correction_fraction={c!r} must lie in [0, 1] (a fraction "
                f"of u_max); e.g. correction_fraction=0.5"
            )
        defaults = ControllerParams.__dataclass_fields__
        for name in (
            "kde_bandwidth_km",
            "kde_update_hours",
            "gain_length_km",
            "repulsion_length_km",
            "repulsion_cutoff",
            "obstacle_length_km",
            "obstacle_cutoff",
            "likelihood_floor",
            "kde_truncate",
        ):
            _positive("ControllerParams", name, getattr(self, name), defaults[name].default)
        for name in ("repulsion_strength", "obstacle_strength"):
            val = getattr(self, name)
            if not np.isfinite(val) or val < 0:
                raise ValidationError(
                    f"ControllerParams {name}={val!r} must be non-negative and finite "
                    f"(allowed: 0 <= {name} < inf)"
                )

    def to_dict(self) -> dict:
        """Plain-data description, for dataset attributes."""
        return asdict(self)

    def to_json(self) -> str:
        """JSON string of :meth:`to_dict` (netCDF rejects dict attributes)."""
        return json.dumps(self.to_dict(), sort_keys=True)


def _known_from(val: float | None) -> float:
    if val is None:
        return -math.inf
    if not np.isfinite(val):
        raise ValidationError(
            f"obstacle known_from={val!r} must be a finite time in hours, or None for "
            "'known from the start'"
        )
    return float(val)


@dataclass(frozen=True)
class Disc:
    """Circular obstacle.

    Parameters
    ----------
    centre : (2,) km
    radius : float
        km, positive.
    known_from : float or None
        Time (hours) from which the controller sees it; None means from the start.
        The obstacle is physical at all times: an agent never enters it.
    """

    centre: tuple[float, float]
    radius: float
    known_from: float | None = None

    def __post_init__(self) -> None:
        c = np.asarray(self.centre, dtype=float)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValidationError(f"Disc centre={self.centre!r} must be two finite numbers (km)")
        _positive("Disc", "radius", self.radius, 2.0)
        _known_from(self.known_from)
        object.__setattr__(self, "centre", (float(c[0]), float(c[1])))

    def to_dict(self) -> dict:
        return {"kind": "disc", **asdict(self)}


@dataclass(frozen=True)
class ConvexPolygon:
    """Convex polygonal obstacle.

    Parameters
    ----------
    vertices : (m, 2) km, m >= 3
        Strictly convex, either orientation (stored counter-clockwise).
    known_from : float or None
        As for :class:`Disc`.
    """

    vertices: tuple
    known_from: float | None = None
    _v: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3 or not np.all(np.isfinite(v)):
            raise ValidationError(
                f"ConvexPolygon vertices has shape {v.shape}; it must be (m, 2) with m >= 3 "
                "finite points (km)"
            )
        e = np.roll(v, -1, axis=0) - v
        cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
        if not (np.all(cross > 0) or np.all(cross < 0)):
            raise ValidationError(
                "ConvexPolygon vertices are not strictly convex (turns of mixed sign or "
                "collinear points); list the hull vertices in order, without repeats"
            )
        if cross[0] < 0:
            v = v[::-1].copy()
        _known_from(self.known_from)
        object.__setattr__(self, "vertices", tuple(map(tuple, v.tolist())))
        object.__setattr__(self, "_v", v)

    def to_dict(self) -> dict:
        return {
            "kind": "polygon",
            "vertices": [list(p) for p in self.vertices],
            "known_from": self.known_from,
        }


Obstacle = Disc | ConvexPolygon


def _pack_obstacles(obstacles: Sequence[Obstacle]):
    """Flatten obstacles into the table ``obs`` (n, 8) and vertex arrays of the kernels."""
    from adjointdoc._kernels import agents as kern

    m = len(obstacles)
    obs = np.zeros((m, 8))
    vstart = np.zeros(m + 1, np.int64)
    px: list[float] = []
    py: list[float] = []
    for o, ob in enumerate(obstacles):
        obs[o, kern.O_KNOWN] = _known_from(ob.known_from)
        if isinstance(ob, Disc):
            obs[o, kern.O_KIND] = kern.DISC
            obs[o, kern.O_CX], obs[o, kern.O_CY] = ob.centre
            obs[o, kern.O_RAD] = ob.radius
            obs[o, kern.O_BCX], obs[o, kern.O_BCY] = ob.centre
            obs[o, kern.O_BRAD] = ob.radius
        elif isinstance(ob, ConvexPolygon):
            obs[o, kern.O_KIND] = kern.POLYGON
            v = ob._v
            px.extend(v[:, 0])
            py.extend(v[:, 1])
            c = v.mean(axis=0)
            obs[o, kern.O_BCX], obs[o, kern.O_BCY] = c
            obs[o, kern.O_BRAD] = float(np.max(np.hypot(v[:, 0] - c[0], v[:, 1] - c[1])))
        else:
            raise ValidationError(
                f"obstacles[{o}] is a {type(ob).__name__}; allowed: Disc or ConvexPolygon"
            )
        vstart[o + 1] = len(px)
    return obs, vstart, np.asarray(px, dtype=float), np.asarray(py, dtype=float)


def obstacle_distance(
    x: np.ndarray, y: np.ndarray, obstacles: Sequence[Obstacle]
) -> np.ndarray:
    """Signed distance of points to each obstacle boundary (positive outside).

    Parameters
    ----------
    x, y : ndarray, shape (n,)
        km.
    obstacles : sequence of Disc or ConvexPolygon

    Returns
    -------
    ndarray, shape (len(obstacles), n)
        km; negative inside.
    """
    from adjointdoc._kernels.agents import obstacle_distances

    x = np.ascontiguousarray(x, dtype=float).ravel()
    y = np.ascontiguousarray(y, dtype=float).ravel()
    obs, vstart, pvx, pvy = _pack_obstacles(obstacles)
    out = np.empty((len(obstacles), x.size))
    obstacle_distances(x, y, obs, vstart, pvx, pvy, out)
    return out


def _gauss_taps(h: float, d: float, truncate: float) -> np.ndarray:
    m = max(1, int(math.ceil(truncate * h / d)))
    q = np.arange(-m, m + 1) * d
    t = np.exp(-0.5 * (q / h) ** 2)
    return t / t.sum()


def agent_kde(
    x: np.ndarray, y: np.ndarray, grid: Grid, bandwidth_km: float, truncate: float = 4.0
) -> np.ndarray:
    """Gaussian KDE of agent positions on the grid, as the controller computes it.

    Parameters
    ----------
    x, y : ndarray, shape (N,)
        km.
    grid : Grid
    bandwidth_km : float
    truncate : float

    Returns
    -------
    ndarray, shape (ny, nx)
        Density, km^-2; mass 1 minus what the kernel carries across the walls.

    Notes
    -----
    Cloud-in-cell deposit of weight ``1 / (N dA)`` per agent, then a separable
    truncated Gaussian with zero padding (taps normalised to sum one).
    """
    from adjointdoc._kernels.agents import blur, deposit_cic

    _positive("agent_kde", "bandwidth_km", bandwidth_km, 4.0)
    x = np.ascontiguousarray(x, dtype=float).ravel()
    y = np.ascontiguousarray(y, dtype=float).ravel()
    if x.size == 0 or x.shape != y.shape:
        raise ShapeError(f"x and y must be equal non-empty 1-D arrays; got {x.shape}, {y.shape}")
    rho = np.empty(grid.shape)
    deposit_cic(x, y, 1.0 / (x.size * grid.cell_area), grid.dx, grid.dy, rho)
    out = np.empty(grid.shape)
    blur(
        rho,
        _gauss_taps(bandwidth_km, grid.dx, truncate),
        _gauss_taps(bandwidth_km, grid.dy, truncate),
        np.empty(grid.shape),
        out,
    )
    return out


def l1_tracking_error(
    x: np.ndarray, y: np.ndarray, phi: np.ndarray, grid: Grid, coarsen: int
) -> float:
    """L1 distance between the agents' histogram and phi on a coarse grid.

    Parameters
    ----------
    x, y : ndarray, shape (N,)
        Agent positions, km.
    phi : ndarray, shape (ny, nx)
        Target density (any positive mass; normalised here).
    grid : Grid
    coarsen : int
        Block size in cells; must divide nx and ny.

    Returns
    -------
    float
        ``sum_b |n_b / N - int_b phi|`` over blocks b, in [0, 2].
    """
    phi = grid.normalize(grid.check_field("phi", phi))
    if coarsen < 1 or grid.nx % coarsen or grid.ny % coarsen:
        raise ValidationError(
            f"coarsen={coarsen} must be a positive divisor of nx={grid.nx} and ny={grid.ny}"
        )
    bx, by = grid.nx // coarsen, grid.ny // coarsen
    mass = (phi * grid.cell_area).reshape(by, coarsen, bx, coarsen).sum(axis=(1, 3))
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    ix = np.clip((x / (grid.Lx / bx)).astype(np.int64), 0, bx - 1)
    iy = np.clip((y / (grid.Ly / by)).astype(np.int64), 0, by - 1)
    hist = np.zeros((by, bx))
    np.add.at(hist, (iy, ix), 1.0 / x.size)
    return float(np.abs(hist - mass).sum())


# ----------------------------------------------------------------- simulation
def _density_frames(density_series, times, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    times = np.asarray(times, dtype=float)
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
        w = np.asarray(drift, dtype=float)
        if w.ndim == 3:
            w = grid.check_field("drift", w, lead=(2,))[None]
        elif w.ndim == 4 and w.shape[0] in (K, K + 1):
            w = grid.check_field("drift", w, lead=(w.shape[0], 2))[:K]
        else:
            raise ShapeError(
                f"drift has shape {w.shape}; allowed: (2, ny, nx) static, (K, 2, ny, nx) per "
                f"interval or (K + 1, 2, ny, nx) at the control times, with K = {K}, "
                f"(ny, nx) = {grid.shape}; or a callable w(x, y, t) -> (wx, wy)"
            )
    if not np.all(np.isfinite(w)):
        raise ValidationError("drift contains NaN or inf")
    return np.ascontiguousarray(w)


def _control_frames(control, times: np.ndarray, grid: Grid, vehicle: VehicleParams):
    """Validate the feed-forward law: (K, 2, ny, nx), finite, within the top speed."""
    if control is None:
        return None
    u = np.asarray(control, dtype=float)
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


def _inside_any(x, y, obstacles) -> np.ndarray:
    if not obstacles:
        return np.zeros(np.shape(x), bool)
    return np.any(obstacle_distance(x, y, obstacles) <= 0.0, axis=0)


def hilbert_order(nx: int, ny: int) -> np.ndarray:
    """Flat cell indices ``j * nx + i`` of an (ny, nx) grid in the order of a Hilbert curve.

    The curve of the enclosing 2^p x 2^p square visits every cell once, and cells
    close along it are close in space; cells outside the grid are dropped.
    """
    m = 1 << max(0, int(np.ceil(np.log2(max(nx, ny, 1)))))
    d = np.arange(m * m, dtype=np.int64)
    x = np.zeros_like(d)
    y = np.zeros_like(d)
    t = d.copy()
    s = 1
    while s < m:
        rx = 1 & (t // 2)
        ry = 1 & (t ^ rx)
        flip = (ry == 0) & (rx == 1)
        x = np.where(flip, s - 1 - x, x)
        y = np.where(flip, s - 1 - y, y)
        swap = ry == 0
        x, y = np.where(swap, y, x), np.where(swap, x, y)
        x += s * rx
        y += s * ry
        t //= 4
        s *= 2
    keep = (x < nx) & (y < ny)
    return (y * nx + x)[keep]


def stratified_sample(phi0: np.ndarray, n: int, grid: Grid, rng) -> np.ndarray:
    """N positions that represent ``phi0``: systematic sampling along a Hilbert curve.

    Returns
    -------
    ndarray, shape (n, 2)
        km. Agent k takes the cell where the mass accumulated along the curve
        crosses ``(k + U) / n`` (one shared U ~ U[0, 1)), and a uniform point
        inside it.

    Notes
    -----
    Every block of the curve holding mass m receives ``n m`` agents up to one,
    so the swarm represents phi0 without the clumps and holes of an iid draw
    (which are sampling noise of the deployment, not of the density). Each
    position is still distributed as phi0.
    """
    cells = hilbert_order(grid.nx, grid.ny)
    mass = np.maximum(phi0, 0.0).ravel()[cells]
    cum = np.cumsum(mass) / mass.sum()
    k = np.searchsorted(cum, (np.arange(n) + rng.random()) / n, side="right")
    cell = cells[np.minimum(k, cells.size - 1)]
    j, i = np.divmod(cell, grid.nx)
    return np.stack([(i + rng.random(n)) * grid.dx, (j + rng.random(n)) * grid.dy], axis=1)


def _initial_positions(initial, n, phi0, grid: Grid, rng, obstacles) -> np.ndarray:
    if isinstance(initial, str):
        if initial not in ("sample", "stratified", "random"):
            raise ValidationError(
                f"initial={initial!r} is not a deployment mode; allowed: 'sample' (iid from "
                "phi0), 'stratified' (a stratified sample of phi0), 'random' (uniform over "
                "the region) or an (n_agents, 2) array"
            )
        pos = np.empty((n, 2))
        todo = np.arange(n)
        p = (phi0 * grid.cell_area).ravel()
        p = p / p.sum()
        for _attempt in range(1000):
            m = todo.size
            if initial == "stratified" and _attempt == 0:
                xy = stratified_sample(phi0, m, grid, rng)
                px, py = xy[:, 0], xy[:, 1]
            elif initial in ("sample", "stratified"):
                # redraws of agents that fell into an obstacle are iid from phi0
                cell = rng.choice(p.size, size=m, p=p)
                j, i = np.divmod(cell, grid.nx)
                px = (i + rng.random(m)) * grid.dx
                py = (j + rng.random(m)) * grid.dy
            else:
                px = rng.random(m) * grid.Lx
                py = rng.random(m) * grid.Ly
            pos[todo, 0] = px
            pos[todo, 1] = py
            todo = todo[_inside_any(px, py, obstacles)]
            if _attempt == 0 and todo.size:
                import warnings

                warnings.warn(
                    f"{todo.size} of {n} initial agent positions drawn ({initial!r}) fell "
                    "inside an obstacle and were redrawn outside it (the deployment is the "
                    "initial density restricted to the free space)",
                    UserWarning, stacklevel=3,
                )
            if todo.size == 0:
                return pos
        raise ValidationError(
            "could not place agents outside the obstacles after 1000 rejection rounds; "
            "the obstacles cover (almost) all of the initial density"
        )
    pos = np.array(initial, dtype=float)
    if pos.shape != (n, 2) or not np.all(np.isfinite(pos)):
        raise ShapeError(f"initial positions have shape {pos.shape}, expected ({n}, 2) finite km")
    if np.any((pos[:, 0] < 0) | (pos[:, 0] > grid.Lx) | (pos[:, 1] < 0) | (pos[:, 1] > grid.Ly)):
        raise ValidationError(
            f"initial positions must lie in [0, {grid.Lx}] x [0, {grid.Ly}] km"
        )
    if np.any(_inside_any(pos[:, 0], pos[:, 1], obstacles)):
        raise ValidationError("an initial position lies inside an obstacle; move it outside")
    return pos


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
):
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

    Returns
    -------
    xarray.Dataset
        dims (time, agent); ``x``, ``y`` (km) and ``vx``, ``vy`` (velocity
        through water, km/h; ground velocity is ``v + w``). Attributes hold the
        controller, vehicle, grid and obstacles as JSON strings plus the run's
        diagnostics ``max_water_speed_kmh``, ``min_neighbour_distance_km`` and
        ``guard_projections``.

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
    import xarray as xr

    from adjointdoc._kernels import agents as kern
    from adjointdoc._kernels.agents import blur_stack

    controller = ControllerParams() if controller is None else controller
    vehicle = VehicleParams() if vehicle is None else vehicle
    if not isinstance(controller, ControllerParams):
        raise ValidationError(
            f"controller must be a ControllerParams, got {type(controller).__name__}"
        )
    if not isinstance(vehicle, VehicleParams):
        raise ValidationError(f"vehicle must be a VehicleParams, got {type(vehicle).__name__}")
    if isinstance(n_agents, bool) or not isinstance(n_agents, int | np.integer) or n_agents < 1:
        raise ValidationError(f"n_agents={n_agents!r} must be an integer >= 1, e.g. n_agents=50")
    if isinstance(record_every, bool) or not isinstance(record_every, int | np.integer) or (
        record_every < 1
    ):
        raise ValidationError(f"record_every={record_every!r} must be an integer >= 1")
    _positive("simulate_agents", "sensor_step_hours", sensor_step_hours, SENSOR_STEP_HOURS)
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
    obstacles = tuple(obstacles)
    obs, vstart, pvx, pvy = _pack_obstacles(obstacles)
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
    pos = _initial_positions(initial, int(n_agents), phi[0], grid, rng, obstacles)
    n = int(n_agents)
    st = np.zeros((4, n))
    st[:2] = pos.T

    c = controller
    h = c.kde_bandwidth_km
    taps_x = _gauss_taps(h, grid.dx, c.kde_truncate)
    taps_y = _gauss_taps(h, grid.dy, c.kde_truncate)
    phihat = np.empty_like(phi)
    blur_stack(phi, taps_x, taps_y, phihat)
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
            kde_every, eps, ncx, ncy, par, obs, vstart, pvx, pvy, record_every, rec, min_nn,
            smax, nguard,
        )  # fmt: skip
    finally:
        numba.set_num_threads(threads)

    t_rec = t0 + np.arange(n_rec) * record_every * dt
    dims = ("time", "agent")
    ds = xr.Dataset(
        {
            "x": (dims, rec[:, 0], {"units": "km", "long_name": "easting"}),
            "y": (dims, rec[:, 1], {"units": "km", "long_name": "northing"}),
            "vx": (dims, rec[:, 2], {"units": "km h-1", "long_name": "x velocity through water"}),
            "vy": (dims, rec[:, 3], {"units": "km h-1", "long_name": "y velocity through water"}),
        },
        coords={
            "time": ("time", t_rec, {"units": "h", "long_name": "time", "standard_name": "time"}),
            "agent": ("agent", np.arange(n), {"units": "1", "long_name": "agent index"}),
        },
        attrs={
            "adjointdoc_version": __version__,
            "controller": c.to_json(),
            "vehicle": vehicle.to_json(),
            "grid": json.dumps(grid.to_dict()),
            "obstacles": json.dumps([o.to_dict() for o in obstacles]),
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
    return ds
