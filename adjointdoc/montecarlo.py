"""Monte Carlo track detection on real agent trajectories.

Targets cross the recorded sensor trajectories; a sensor detects a target when
it comes within the sensor range r during the target's observation window, and
a track is detected when at least gamma distinct sensors detect it (paper
Section V). The empirical fraction is the Monte Carlo P_t that
:func:`monte_carlo_probability` sets next to the macroscopic
:func:`adjointdoc.detection.probability` of the density the agents followed.

Which distance the detector uses
--------------------------------
Within one sensor step both the sensor and the target move, each along a
segment, at the same time. The sensor sees the target when their *simultaneous*
positions come within r, i.e. when

    min_{s in [0, 1]} |(a0 + s (a1 - a0)) - (b0 + s (b1 - b0))| <= r,

the distance from the origin to the segment from ``a0 - b0`` to ``a1 - b1``
(:func:`closest_approach`). The exact segment-segment distance
(:func:`segment_segment_distance`) minimises over the two parameters
independently; it is a lower bound of the closest approach and would count a
detection when the sensor passes a point of the target's path before or after
the target is there. Within a 10 s step the two differ by at most the distance
either moves in the step (about 15 m for the sensor), but the simultaneous form
is the correct one, so the detector uses it; the segment-segment distance is
public for geometry and tests.
"""

from __future__ import annotations

import json

import numpy as np
from scipy import stats

from adjointdoc._kernels import montecarlo as km
from adjointdoc._kernels.faces import open_faces
from adjointdoc._kernels.montecarlo import detect_counts
from adjointdoc.detection import probability
from adjointdoc.detection.function import check_form
from adjointdoc.errors import ShapeError, ValidationError, check_count
from adjointdoc.grid import Grid
from adjointdoc.solution_check import agent_tracks
from adjointdoc.transport import cell_to_face

__all__ = [
    "segment_segment_distance",
    "closest_approach",
    "detect_tracks",
    "monte_carlo_probability",
    "flow_path_probability",
    "FLOW_PATH_AGENTS",
    "FLOW_PATH_TARGETS",
]


def _pt(name: str, p) -> tuple[float, float]:
    a = np.asarray(p, dtype=float)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise ShapeError(f"{name} must be a finite point of shape (2,), got shape {a.shape}")
    return float(a[0]), float(a[1])


def segment_segment_distance(p0, p1, q0, q1) -> float:
    """Exact minimum distance between the segments [p0, p1] and [q0, q1].

    Parameters
    ----------
    p0, p1, q0, q1 : array_like, shape (2,)
        Endpoints, km.

    Returns
    -------
    float
        ``min_{s, t in [0, 1]} |p(s) - q(t)|``, km; zero when they intersect.

    Notes
    -----
    Two planar segments either intersect (distance 0, decided by orientation
    signs, with the collinear cases) or attain their minimum distance at an
    endpoint of one of them, so the result is the least of the four
    endpoint-to-segment distances.
    """
    return float(km.segment_segment_distance(*_pt("p0", p0), *_pt("p1", p1), *_pt("q0", q0),
                                             *_pt("q1", q1)))


def closest_approach(a0, a1, b0, b1) -> float:
    """Closest approach of two points moving uniformly over the same time step.

    Parameters
    ----------
    a0, a1 : array_like, shape (2,)
        First point at the start and end of the step, km.
    b0, b1 : array_like, shape (2,)
        Second point at the start and end of the step, km.

    Returns
    -------
    float
        ``min_{s in [0, 1]} |a(s) - b(s)|``, km.

    Notes
    -----
    ``a(s) - b(s) = (a0 - b0) + s ((a1 - b1) - (a0 - b0))`` runs along a
    segment, so the minimum is the distance from the origin to that segment.
    It is never below :func:`segment_segment_distance` of the two paths.
    """
    return float(km.closest_approach(*_pt("a0", a0), *_pt("a1", a1), *_pt("b0", b0),
                                     *_pt("b1", b1)))


def detect_tracks(
    agent_x: np.ndarray,
    agent_y: np.ndarray,
    times: np.ndarray,
    targets: dict,
    window_hours: float,
    sensor_range_km: float,
    gamma: int,
) -> tuple[float, float, np.ndarray]:
    """Cooperative track detection of sampled targets by recorded sensors.

    Parameters
    ----------
    agent_x, agent_y : ndarray, shape (T, N)
        Sensor positions at ``times``, km; linear in time between records.
    times : ndarray, shape (T,)
        Strictly increasing, hours.
    targets : dict
        ``t_start`` (n,) h, ``x0`` (n, 2) km, ``theta`` (n,) rad, ``speed``
        (n,) km/h, as :meth:`adjointdoc.detection.TargetModel.sample` returns.
    window_hours : float
        Observation window tau of every target, hours.
    sensor_range_km : float
        Detection range r, km.
    gamma : int
        Distinct detecting sensors needed for a track detection.

    Returns
    -------
    p_hat : float
        Fraction of targets detected.
    stderr : float
        ``sqrt(p_hat (1 - p_hat) / n)``; valid when the targets are independent
        given the trajectories (the variance over target draws).
    counts : ndarray, shape (n,)
        Number of distinct sensors that detected each target.

    Notes
    -----
    Target k moves as ``x0 + V (cos theta, sin theta) (t - t_s)`` for
    ``t in [t_s, t_s + tau]``. For every step ``[t_m, t_m+1]`` of ``times``
    overlapping the window (clipped to it), sensor j detects when
    :func:`closest_approach` of the two simultaneous motions is ``<= r``. Parts
    of a window outside ``[times[0], times[-1]]`` see no sensors.
    """
    ax = np.ascontiguousarray(agent_x, dtype=float)
    ay = np.ascontiguousarray(agent_y, dtype=float)
    t = np.ascontiguousarray(times, dtype=float)
    if ax.ndim != 2 or ax.shape != ay.shape or ax.shape[0] != t.shape[0] or t.ndim != 1:
        raise ShapeError(
            f"agent_x {ax.shape}, agent_y {ay.shape} and times {t.shape} must be (T, N), "
            "(T, N) and (T,) with the same T"
        )
    if t.size < 2 or not np.all(np.diff(t) > 0):
        raise ValidationError("times must hold at least 2 strictly increasing values (hours)")
    for name, val in (("window_hours", window_hours), ("sensor_range_km", sensor_range_km)):
        if not np.isfinite(val) or val <= 0:
            raise ValidationError(f"{name}={val!r} must be positive and finite")
    if isinstance(gamma, bool) or not isinstance(gamma, int | np.integer) or gamma < 1:
        raise ValidationError(f"gamma={gamma!r} must be an integer >= 1 (the paper uses 3)")
    missing = {"t_start", "x0", "theta", "speed"} - set(targets)
    if missing:
        raise ValidationError(
            f"targets lacks {sorted(missing)}; it needs t_start, x0, theta and speed "
            "(see TargetModel.sample)"
        )
    ts = np.ascontiguousarray(targets["t_start"], dtype=float).ravel()
    x0 = np.asarray(targets["x0"], dtype=float)
    th = np.asarray(targets["theta"], dtype=float).ravel()
    v = np.asarray(targets["speed"], dtype=float).ravel()
    n = ts.size
    if n == 0 or x0.shape != (n, 2) or th.shape != (n,) or v.shape != (n,):
        raise ShapeError(
            f"targets have t_start {ts.shape}, x0 {x0.shape}, theta {th.shape}, speed "
            f"{v.shape}; expected (n,), (n, 2), (n,), (n,) with n >= 1"
        )
    counts = np.empty(n, np.int64)
    detect_counts(
        ax, ay, t, ts,
        np.ascontiguousarray(x0[:, 0]), np.ascontiguousarray(x0[:, 1]),
        v * np.cos(th), v * np.sin(th),
        float(window_hours), float(sensor_range_km), np.empty(ax.shape[1], np.bool_), counts,
    )  # fmt: skip
    p = float(np.mean(counts >= gamma))
    return p, float(np.sqrt(p * (1.0 - p) / n)), counts


def monte_carlo_probability(
    agents_ds, model, n_targets: int, seed: int | None = 0, density: np.ndarray | None = None,
    velocity: np.ndarray | None = None, land: np.ndarray | None = None,
) -> dict:
    """Empirical P_t of recorded agents, for targets drawn from ``model``.

    Parameters
    ----------
    agents_ds : xarray.Dataset
        Output of :func:`adjointdoc.agents.simulate_agents` (``agent_x``,
        ``agent_y`` on (agent_time, agent), or ``x``, ``y`` on (time, agent);
        the ``grid`` attribute gives the region the targets start in), read and
        checked by :func:`adjointdoc.io.agent_tracks` (positions finite; they may
        leave the region).
    model : adjointdoc.detection.TargetModel
        Target law, range, gamma and window; ``model.n_agents`` must equal the
        number of agents, so that the macroscopic P_t is comparable.
    n_targets : int
    seed : int or None
    density : ndarray, shape (K + 1, ny, nx) or (ny, nx), optional
        The density the agents followed, on the dataset's grid. When given, the
        macroscopic :func:`adjointdoc.detection.probability` of it is returned
        as ``p_analytic`` next to the Monte Carlo value.
    velocity : ndarray, shape (K, 2, ny, nx), optional
        The velocity of that density (needed for a moving density under the
        distinct-sensor coverage).
    land : ndarray of bool, shape (ny, nx), optional
        True on land cells of the dataset's grid. The targets are drawn from the
        law conditioned on tracks that stay at sea
        (:meth:`~adjointdoc.detection.TargetModel.sample` with ``land``), and
        ``p_analytic`` is the density's P_t with the same land.

    Returns
    -------
    dict
        ``p_hat``, ``stderr``, ``n_targets``, ``counts`` (n_targets,) and, with
        ``density``, ``p_analytic``.

    Notes
    -----
    Window start times of the model are measured from ``time[0]`` of the
    dataset, the start of the density series the agents followed.
    """

    tracks = agent_tracks(agents_ds, inside=False)
    n_agents = tracks.n_agents
    if model.n_agents != n_agents:
        raise ValidationError(
            f"model.n_agents={model.n_agents} differs from the {n_agents} agents of the "
            "dataset; build the TargetModel with n_agents equal to the simulated number"
        )
    if isinstance(n_targets, bool) or not isinstance(n_targets, int | np.integer) or n_targets < 1:
        raise ValidationError(f"n_targets={n_targets!r} must be an integer >= 1")
    g = json.loads(agents_ds.attrs["grid"])
    grid = Grid(g["nx"], g["ny"], g["Lx"], g["Ly"])
    land = None if land is None else grid.check_land(land)
    rng = np.random.default_rng(seed)
    targets = model.sample(int(n_targets), rng, region=grid, land=land)
    t = tracks.time
    targets = {**targets, "t_start": targets["t_start"] + t[0]}
    p, se, counts = detect_tracks(
        tracks.x, tracks.y, t, targets,
        model.window_hours, model.sensor_range_km, int(model.gamma),
    )  # fmt: skip
    out = {"p_hat": p, "stderr": se, "n_targets": int(n_targets), "counts": counts}
    if density is not None:
        sea = {} if land is None else {"land": land}
        out["p_analytic"] = float(probability(np.asarray(density, dtype=float), model, grid,
                                              velocity=velocity, **sea))
    return out


# ------------------------------------------------------------- flow paths
#: the flow-path Monte Carlo's default sample sizes: independent agents and target tracks
FLOW_PATH_AGENTS = 2000
FLOW_PATH_TARGETS = 20000
#: agent batches whose spread gives the standard error (targets and agents both vary)
_BATCHES = 10


def _unbiased_detection(k: np.ndarray, n: int, N: int, gamma: int, form: str) -> np.ndarray:
    """Unbiased estimates of F(N c) from k detecting agents of n independent ones.

    With c the probability that one agent detects the target, k ~ Bin(n, c).
    A random N-subset of the n agents is N independent sensors, so the
    hypergeometric tail ``P(Hyp(n, k, N) >= gamma)`` has expectation
    ``P(Bin(N, c) >= gamma)`` exactly (the binomial form); a subset of
    Poisson(N) size has a Poisson(N c) count of detectors, so mixing those tails
    over the Poisson(N) sizes gives the Poisson form ``P(Pois(N c) >= gamma)``.
    Plugging ``c = k / n`` into F instead would be biased by F's curvature.
    """
    ks = np.arange(n + 1)
    if form == "binomial":
        table = stats.hypergeom.sf(gamma - 1, n, ks, N)
    else:
        sizes = np.arange(n + 1)
        w = stats.poisson.pmf(sizes, N)
        keep = w > 1e-17 * w.max()
        sizes, w = sizes[keep], w[keep]
        table = stats.hypergeom.sf(gamma - 1, n, ks[:, None], sizes[None, :]) @ w
    return table[k]


def flow_path_probability(
    phi0: np.ndarray,
    velocity: np.ndarray,
    model,
    grid: Grid,
    *,
    n_agents: int = FLOW_PATH_AGENTS,
    n_targets: int = FLOW_PATH_TARGETS,
    seed: int | None = 0,
    form: str | None = None,
    substeps: int = 10,
    land: np.ndarray | None = None,
) -> dict:
    """P_t that independent agents flying a plan's velocity field really deliver.

    The truth a density plan is checked against: ``n_agents`` agents drawn
    independently from ``phi0`` follow ``velocity`` exactly (no vehicle, no
    correction), and targets drawn from ``model`` count the distinct agents that
    come within ``r`` of them during their window. Those counts are mapped to the
    model's N sensors by the detection form, without the bias of plugging the
    counted fraction into F (:func:`_unbiased_detection`).

    Parameters
    ----------
    phi0 : ndarray, shape (ny, nx)
        Initial density.
    velocity : ndarray, shape (K, 2, ny, nx)
        The sensors' velocity ``u + w`` on each interval, km/h, at the cell
        centres; the agents fly its face average (the velocity the transport
        moves the density with), interpolated bilinearly between the faces.
    model : TargetModel
    grid : Grid
    n_agents, n_targets : int
        Sample sizes (defaults :data:`FLOW_PATH_AGENTS`, :data:`FLOW_PATH_TARGETS`).
    seed : int or None
    form : {"poisson", "binomial"}, optional
        Defaults to ``model.detection_form``.
    substeps : int
        RK4 steps per control interval; the positions are recorded at each.
    land : ndarray of bool, shape (ny, nx), optional
        True on land cells. phi0 must be zero there; the agents fly the face
        velocities times the open-face factors of the coast
        (:func:`adjointdoc._kernels.faces.open_faces`), the transport's field on
        that map, and the targets are drawn from the law conditioned on tracks
        that stay at sea (:meth:`~adjointdoc.detection.TargetModel.sample`).

    Returns
    -------
    dict
        ``P_t``, ``stderr`` (from the spread of 10 batches of agents, so both the
        agents and the targets count), ``coverage`` (mean fraction of agents
        detecting a target), ``n_agents``, ``n_targets``, ``form`` and
        ``counts`` (n_targets,), the distinct agents that detected each target.

    Notes
    -----
    Each detection is the closest approach of the simultaneous motions within a
    step (:func:`closest_approach`), so a sensor counts once per target however
    often it comes within range: the distinct-sensor count of (29).

    With land the normal velocity on a coast face is zero at the face's centre;
    the bilinear field between face centres need not vanish along the whole
    face, so an agent can clip the corner of a land cell.
    """

    form = check_form(form or model.detection_form)
    n_agents = check_count("n_agents", n_agents, "independent agents of the flow-path "
                           "Monte Carlo", ValidationError)
    for name, value, meaning in (("n_targets", n_targets, "target tracks"),
                                 ("substeps", substeps, "RK4 steps per control interval")):
        if check_count(name, value, meaning, ValidationError) < 1:
            raise ValidationError(f"{name}={value!r} must be at least 1 ({meaning})")
    N, gamma = model.n_agents, model.gamma
    batch = n_agents // _BATCHES
    need = N if form == "binomial" else int(np.ceil(N + 10 * np.sqrt(N) + 10))
    if batch < need:
        raise ValidationError(
            f"n_agents={n_agents} is too few for N={N} sensors: each of the {_BATCHES} "
            f"batches of the standard error needs at least {need} agents (the {form} form "
            f"maps the counts to N sensors); use n_agents >= {_BATCHES * need}")
    phi0 = grid.check_field("phi0", np.asarray(phi0, dtype=float))
    K = model.n_intervals
    vel = np.asarray(velocity, dtype=float)
    if vel.shape != (K, 2, *grid.shape) or not np.all(np.isfinite(vel)):
        raise ShapeError(f"velocity must be a finite array of shape (K, 2, ny, nx) = "
                         f"{(K, 2, *grid.shape)} km/h; got shape {vel.shape}")
    if land is not None:
        land = grid.check_land(land)
        ashore = float(np.maximum(phi0, 0.0)[land].sum() * grid.cell_area)
        if ashore > 0:
            raise ValidationError(
                f"phi0 has mass {ashore:.3g} on land cells; the agents start at sea: set phi0 "
                f"to zero where land is True (and renormalise), or pass the mask the "
                f"density was made with")
    p = np.maximum(phi0, 0.0).ravel()
    if not p.sum() > 0:
        raise ValidationError("phi0 has no mass to draw agents from")
    rng = np.random.default_rng(seed)
    cell = rng.choice(p.size, size=batch * _BATCHES, p=p / p.sum())
    j, i = np.divmod(cell, grid.nx)
    x = (i + rng.random(cell.size)) * grid.dx
    y = (j + rng.random(cell.size)) * grid.dy
    ax, ay = cell_to_face(vel)
    if land is not None:  # no sensor crosses the coast: the transport's closed faces
        ox, oy = open_faces(land)
        ax, ay = ax * ox, ay * oy
    h = model.interval_hours / substeps
    X = np.empty((K * substeps + 1, x.size))
    Y = np.empty_like(X)
    km.fly_flow(x, y, np.ascontiguousarray(ax), np.ascontiguousarray(ay),
                model.interval_hours, substeps, grid.dx, grid.dy, grid.Lx, grid.Ly, X, Y)
    targets = model.sample(n_targets, rng, region=grid, land=land)
    first = np.round(targets["t_start"] / h).astype(np.int64)
    V = targets["speed"]
    top = float(np.sqrt((vel**2).sum(axis=1)).max()) if vel.size else 0.0
    block = substeps
    reach = model.sensor_range_km + (V + top) * block * h * (1 + 1e-9) + 1e-9
    steps = model.window_intervals * substeps
    counts = np.zeros((_BATCHES, n_targets), dtype=np.int64)
    for b in range(_BATCHES):
        sl = slice(b * batch, (b + 1) * batch)
        km.distinct_counts(np.ascontiguousarray(X[:, sl]), np.ascontiguousarray(Y[:, sl]), h,
                           first, targets["x0"][:, 0].copy(), targets["x0"][:, 1].copy(),
                           V * np.cos(targets["theta"]), V * np.sin(targets["theta"]), steps,
                           float(model.sensor_range_km), block, reach, counts[b])
    per_batch = np.array([_unbiased_detection(c, batch, N, gamma, form).mean()
                          for c in counts])
    total = counts.sum(axis=0)
    P = float(_unbiased_detection(total, batch * _BATCHES, N, gamma, form).mean())
    return {"P_t": P, "stderr": float(per_batch.std(ddof=1) / np.sqrt(_BATCHES)),
            "coverage": float(total.mean() / (batch * _BATCHES)),
            "n_agents": int(batch * _BATCHES), "n_targets": int(n_targets), "form": form,
            "counts": total}
