"""The classical problem: N agents by direct multiple shooting with CasADi + IPOPT
(:func:`solve_classical`), scored on fresh tracks.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from adjointdoc.choices import DETECTION_FORMS, check_choice
from adjointdoc.detection import TargetModel
from adjointdoc.errors import ConfigError, ValidationError
from adjointdoc.montecarlo import detect_tracks
from adjointdoc.scenario import Scenario, random_mixture_density

__all__ = ["ClassicalResult", "solve_classical", "initial_positions"]


def _casadi():
    try:
        # lazy: the optional CasADi extra
        import casadi
    except ImportError:
        raise ConfigError(
            "the classical optimal-control comparison needs CasADi, which is not installed; "
            "install the optional extra with: pip install adjointdoc[classical]"
        ) from None
    return casadi


@dataclass
class ClassicalResult:
    """Solution of the classical N-agent problem, from :func:`solve_classical`.

    Attributes
    ----------
    times : ndarray, shape (K_c + 1,)
        Node times, h.
    positions : ndarray, shape (K_c + 1, N, 2)
        Agent positions at the nodes, km.
    controls : ndarray, shape (K_c, N, 2)
        Agent velocities per interval, km/h.
    P_t : float
        Hard Monte Carlo P_t of the trajectories on fresh tracks.
    P_t_stderr : float
        Its standard error.
    P_t_surrogate : float
        The smooth objective at the solution (on the optimisation tracks).
    P_t_surrogate_initial : float
        The smooth objective of the agents standing still at their start.
    P_t_initial : float
        Hard Monte Carlo P_t of the agents standing still (same fresh tracks).
    max_speed : float
        ``max |u|``, km/h (the bound holds to IPOPT's tolerance).
    status : str
        IPOPT's return status.
    iterations : int
    seconds : float
        Wall time of building and solving the NLP (not the evaluation).
    seconds_build : float
        Part spent building the CasADi graph.
    n_variables, n_constraints : int
    info : dict
        Sizes: ``n_agents``, ``n_tracks``, ``samples_per_track``, ``coarsen``.
    history : list of dict
        The iterates asked for by ``record`` and the last one: ``iteration``,
        ``seconds`` and ``cpu_seconds`` since the call (building included,
        recording excluded), ``objective`` (the smooth P_t) and ``positions``
        (K_c + 1, N, 2).
    """

    times: np.ndarray
    positions: np.ndarray
    controls: np.ndarray
    P_t: float
    P_t_stderr: float
    P_t_surrogate: float
    P_t_surrogate_initial: float
    P_t_initial: float
    max_speed: float
    status: str
    iterations: int
    seconds: float
    seconds_build: float
    n_variables: int
    n_constraints: int
    info: dict = field(default_factory=dict)
    history: list = field(default_factory=list)


class Clock:
    """Wall and CPU seconds since creation, minus the time spent while paused.

    A race records iterates from inside the solvers' callbacks; pausing the
    clock there keeps the copying out of both methods' times.
    """

    def __init__(self) -> None:
        self.t0, self.c0 = time.perf_counter(), time.process_time()
        self.pause_wall = self.pause_cpu = 0.0

    def now(self) -> tuple[float, float]:
        return (time.perf_counter() - self.t0 - self.pause_wall,
                time.process_time() - self.c0 - self.pause_cpu)

    @contextmanager
    def paused(self):
        """Yield ``(wall, cpu)`` of now; the time inside the block does not count."""
        t, c = self.now()
        w0, c0 = time.perf_counter(), time.process_time()
        try:
            yield t, c
        finally:
            self.pause_wall += time.perf_counter() - w0
            self.pause_cpu += time.process_time() - c0


def initial_positions(scenario: Scenario, n: int | None = None,
                      seed: int | None = None) -> np.ndarray:
    """N start positions drawn from DOC's initial density (the random mixture).

    Returns
    -------
    ndarray, shape (N, 2)
        Cell chosen with probability ``phi dA``, then uniform inside the cell, km.
    """

    grid = scenario.grid
    n = scenario.n_agents if n is None else int(n)
    rng = np.random.default_rng(scenario.seed + 7 if seed is None else seed)
    p = (random_mixture_density(scenario, grid) * grid.cell_area).ravel()
    cell = rng.choice(p.size, size=n, p=p / p.sum())
    iy, ix = np.divmod(cell, grid.nx)
    return np.stack([(ix + rng.random(n)) * grid.dx, (iy + rng.random(n)) * grid.dy], axis=1)


def _interpolation(times: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear-interpolation weights of node values at times ``t``.

    Returns an ndarray of shape (len(t), len(times)).
    """
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.size - 2)
    a = (t - times[k]) / (times[k + 1] - times[k])
    A = np.zeros((t.size, times.size))
    A[np.arange(t.size), k] = 1.0 - a
    A[np.arange(t.size), k + 1] = a
    return A


def _detect_F(ca, c, N: int, gamma: int, form: str):
    """The detection function F of the expected count c (CasADi expression)."""
    if form == "poisson":
        s = 0
        for z in range(gamma):
            s = s + c**z / math.factorial(z)
        return 1 - ca.exp(-c) * s
    p = c / N
    s = 0
    for z in range(gamma):
        s = s + math.comb(N, z) * p**z * (1 - p) ** (N - z)
    return 1 - s


def solve_classical(
    scenario: Scenario,
    *,
    n_tracks: int = 200,
    coarsen: int = 6,
    sample_step_hours: float | None = None,
    sigmoid_width_km: float | None = None,
    form: str | None = None,
    maxiter: int = 300,
    tol: float = 1e-6,
    n_eval_tracks: int = 20000,
    seed: int | None = None,
    start: np.ndarray | None = None,
    print_level: int = 0,
    record: Sequence[int] = (),
    max_seconds: float | None = None,
) -> ClassicalResult:
    """Solve the track-coverage problem for N individual agents with IPOPT.

    Parameters
    ----------
    scenario : Scenario
        N, r, gamma, region, horizon, Dt, tau, u_max and the target law.
    n_tracks : int
        Target tracks M of the objective's fixed sample.
    coarsen : int
        Scenario intervals per classical control interval; must divide K.
    sample_step_hours : float, optional
        Spacing of the sampled times in each window; default ``r / (Vmax +
        u_max)`` (the relative motion between two samples is at most r).
    sigmoid_width_km : float, optional
        Width w of the detection sigmoid; default ``r / 8``.
    form : {"poisson", "binomial"}, optional
        Default the scenario's ``detection_form``.
    maxiter : int
        IPOPT iterations.
    tol : float
        IPOPT tolerance.
    n_eval_tracks : int
        Fresh tracks of the hard Monte Carlo evaluation.
    seed : int, optional
        Seed of the tracks and the start positions; default ``scenario.seed``.
    start : ndarray, shape (N, 2), optional
        Start positions; default :func:`initial_positions`.
    print_level : int
        IPOPT verbosity (0 silent, 5 the usual log).
    record : sequence of int
        IPOPT iterations whose iterate goes into ``history`` (the last iterate
        always does), for P_t against time.
    max_seconds : float, optional
        Wall-time limit of IPOPT (its ``max_wall_time``); the last iterate is kept.

    Returns
    -------
    ClassicalResult

    Raises
    ------
    ConfigError
        If CasADi is missing (``pip install adjointdoc[classical]``) or an
        option is out of range.
    """
    ca = _casadi()
    clock = Clock()  # building the graph counts
    N, r, gamma = scenario.n_agents, scenario.sensor_range_km, scenario.gamma
    K = scenario.n_intervals
    form = scenario.detection_form if form is None else form
    check_choice("detection form", form, DETECTION_FORMS, ConfigError)
    if isinstance(coarsen, bool) or not isinstance(coarsen, int) or coarsen < 1 or K % coarsen:
        divisors = [d for d in range(1, K + 1) if K % d == 0]
        raise ConfigError(
            f"coarsen={coarsen!r} must be a positive divisor of the K={K} scenario intervals "
            f"(allowed: {divisors})"
        )
    for name, v, lo in (("n_tracks", n_tracks, 1), ("maxiter", maxiter, 1),
                        ("n_eval_tracks", n_eval_tracks, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ConfigError(f"{name}={v!r} must be an integer >= {lo}")
    if max_seconds is not None and not max_seconds > 0:
        raise ConfigError(f"max_seconds={max_seconds!r} must be positive (or None for no limit)")
    seed = scenario.seed if seed is None else int(seed)
    Kc = K // coarsen
    dtc = scenario.interval_hours * coarsen
    times = np.arange(Kc + 1) * dtc
    u_max = scenario.u_max_kmh
    Lx, Ly = scenario.Lx, scenario.Ly
    w = r / 8.0 if sigmoid_width_km is None else float(sigmoid_width_km)
    step = r / (scenario.speed_max_kmh + u_max) if sample_step_hours is None \
        else float(sample_step_hours)
    if not (w > 0 and step > 0):
        raise ConfigError(
            f"sigmoid_width_km={w!r} and sample_step_hours={step!r} must be positive"
        )
    x0 = initial_positions(scenario, N, seed + 7) if start is None else np.asarray(start, float)
    if x0.shape != (N, 2):
        raise ValidationError(f"start has shape {x0.shape}; expected (N, 2) = ({N}, 2)")

    model = TargetModel.from_scenario(scenario)
    rng = np.random.default_rng(seed + 11)
    tr = model.sample(n_tracks, rng, (Lx, Ly))
    tau = scenario.window_hours
    S = max(2, int(np.ceil(tau / step)) + 1)
    frac = np.linspace(0.0, 1.0, S)
    # rows ordered track-major: row = j * S + s
    ts = (tr["t_start"][:, None] + tau * frac[None, :]).ravel()
    vel = tr["speed"][:, None] * np.stack([np.cos(tr["theta"]), np.sin(tr["theta"])], axis=1)
    rel = (tau * frac)[None, :, None] * vel[:, None, :]
    target = (tr["x0"][:, None, :] + rel).reshape(-1, 2)
    A = _interpolation(times, ts)
    MS = ts.size
    G = ca.DM.triplet(list(np.repeat(np.arange(n_tracks), S)), list(range(MS)),
                      ca.DM.ones(MS), n_tracks, MS)

    opti = ca.Opti()
    Xx, Xy = opti.variable(Kc + 1, N), opti.variable(Kc + 1, N)
    Ux, Uy = opti.variable(Kc, N), opti.variable(Kc, N)
    D = np.diff(np.eye(Kc + 1), axis=0)  # (Kc, Kc + 1): X_{k+1} - X_k
    opti.subject_to(ca.vec(ca.mtimes(ca.DM(D), Xx) - dtc * Ux) == 0)
    opti.subject_to(ca.vec(ca.mtimes(ca.DM(D), Xy) - dtc * Uy) == 0)
    opti.subject_to(ca.vec(Ux**2 + Uy**2) <= u_max**2)
    opti.subject_to(opti.bounded(0, ca.vec(Xx[1:, :]), Lx))
    opti.subject_to(opti.bounded(0, ca.vec(Xy[1:, :]), Ly))
    opti.subject_to(ca.vec(Xx[0, :]) == ca.DM(x0[:, 0]))
    opti.subject_to(ca.vec(Xy[0, :]) == ca.DM(x0[:, 1]))

    def surrogate(px, py):
        dx = px - ca.repmat(ca.DM(target[:, 0]), 1, N)
        dy = py - ca.repmat(ca.DM(target[:, 1]), 1, N)
        # the 1e-6 km^2 keeps sqrt differentiable when an agent sits on a target
        d = ca.sqrt(dx**2 + dy**2 + 1e-6)
        z = (r - d) / w
        # softplus(z) = log(1 + e^z); z <= r / w, so the exponential cannot overflow
        hit = ca.mtimes(G, ca.log1p(ca.exp(z)))  # (M, N)
        q = 1 - ca.exp(-hit)
        c = ca.sum2(q)
        return ca.sum1(_detect_F(ca, c, N, gamma, form)) / n_tracks

    Ad = ca.DM(A)
    P_sur = surrogate(ca.mtimes(Ad, Xx), ca.mtimes(Ad, Xy))
    opti.minimize(-P_sur)
    still_x = np.repeat(x0[None, :, 0], Kc + 1, axis=0)
    still_y = np.repeat(x0[None, :, 1], Kc + 1, axis=0)
    opti.set_initial(Xx, still_x)
    opti.set_initial(Xy, still_y)
    opti.set_initial(Ux, 0)
    opti.set_initial(Uy, 0)
    ipopt = {"max_iter": maxiter, "tol": tol, "print_level": print_level, "sb": "yes",
             "hessian_approximation": "limited-memory", "mu_strategy": "adaptive"}
    if max_seconds is not None:
        ipopt["max_wall_time"] = float(max_seconds)
    opti.solver("ipopt", {"print_time": False}, ipopt)
    history: list[dict] = []
    wanted = {int(i) for i in record}

    def snapshot(it, get):
        with clock.paused() as (t, c):
            history.append({
                "iteration": int(it), "seconds": t, "cpu_seconds": c,
                "objective": float(get(P_sur)),
                "positions": np.stack([np.asarray(get(Xx)).reshape(Kc + 1, N),
                                       np.asarray(get(Xy)).reshape(Kc + 1, N)], axis=-1),
            })

    if wanted:
        opti.callback(lambda i: snapshot(i, opti.debug.value) if int(i) in wanted else None)
    seconds_build = clock.now()[0]
    try:
        sol = opti.solve()
        stats = sol.stats()
        get = sol.value
    except RuntimeError:
        # IPOPT stopped without success (e.g. the iteration or time limit): keep its last iterate
        stats = opti.stats()
        get = opti.debug.value
    iterations = int(stats.get("iter_count", -1))
    if not history or history[-1]["iteration"] != iterations:
        snapshot(iterations, get)
    seconds = history[-1]["seconds"]
    px, py = np.asarray(get(Xx)).reshape(Kc + 1, N), np.asarray(get(Xy)).reshape(Kc + 1, N)
    ux, uy = np.asarray(get(Ux)).reshape(Kc, N), np.asarray(get(Uy)).reshape(Kc, N)
    P_s = float(get(P_sur))
    f0 = ca.Function("f0", [Xx, Xy], [P_sur])
    P_s0 = float(f0(still_x, still_y))

    eval_tr = model.sample(n_eval_tracks, np.random.default_rng(seed + 13), (Lx, Ly))
    p, se, _ = detect_tracks(px, py, times, eval_tr, tau, r, gamma)
    p0, _, _ = detect_tracks(still_x, still_y, times, eval_tr, tau, r, gamma)
    return ClassicalResult(
        times=times, positions=np.stack([px, py], axis=-1), controls=np.stack([ux, uy], -1),
        P_t=p, P_t_stderr=se, P_t_surrogate=P_s, P_t_surrogate_initial=P_s0, P_t_initial=p0,
        max_speed=float(np.sqrt(ux**2 + uy**2).max()), status=str(stats.get("return_status")),
        iterations=iterations, seconds=seconds,
        seconds_build=seconds_build, n_variables=int(opti.nx), n_constraints=int(opti.ng),
        info={"n_agents": N, "n_tracks": n_tracks, "samples_per_track": S, "coarsen": coarsen,
              "sigmoid_width_km": w, "form": form},
        history=history,
    )
