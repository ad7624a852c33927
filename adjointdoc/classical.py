"""Classical optimal control of the N agents, for comparison with DOC.

The same track-coverage problem as :mod:`adjointdoc.doc`, posed on the
agents' positions instead of their density and solved by direct multiple
shooting with CasADi + IPOPT (the optional extra ``pip install
adjointdoc[classical]``). The point of the comparison is the paper's
motivation: the classical problem grows with N, the density problem does not.
:func:`race` runs both on the same start and scores both on the same fresh
tracks against wall time (see Race below).

Problem
-------
Agents i = 1..N follow x_i' = u_i with ``u_x^2 + u_y^2 <= u_max^2`` (a smooth
constraint, the same speed bound as DOC's disk), start at fixed positions drawn
from DOC's initial density (the random mixture), and stay in the region A. The
horizon T is split into ``K_c = K / coarsen`` control intervals (``coarsen = 6``
turns the scenario's 72 ten-minute intervals into 12 one-hour intervals: the
variable count and the IPOPT time drop six-fold, and one hour of straight
motion at 6.5 km/h is still finer than the 9 km mixture width DOC works with).

Multiple shooting: the node states X_k (N x 2) and the controls U_k are all
variables, tied by the shooting map ``X_{k+1} = X_k + Dt_c U_k``. For
single-integrator dynamics with piecewise-constant control this map is the
exact flow, so no numerical integrator is needed (RK4 would return the same).

Objective: for a fixed sample of M target tracks (``TargetModel.sample``),
with S sampled times t_{j,s} in each track's window, the smooth detection
indicator of agent i and track j is the soft OR of sigmoids

    q_ij = 1 - prod_s (1 - sigma((r - d_ij(t_{j,s})) / w))
         = 1 - exp(-sum_s softplus((r - d_ij(t_{j,s})) / w)),

(d the agent-target distance, w the sigmoid width), the expected detecting
count is ``c_j = sum_i q_ij`` and

    P_t ~= (1/M) sum_j F(c_j),   F(c) = 1 - e^{-c} sum_{z<gamma} c^z / z!

(Poisson, eq. 29; the binomial form uses ``P(Bin(N, c/N) >= gamma)``). IPOPT
maximises it with a limited-memory Hessian (the exact Hessian couples all N
agents through every track and is dense).

Evaluation
----------
The smooth objective is a surrogate fitted to its own track sample. The
classical P_t reported by :func:`solve_classical` is the hard one: the
fraction of ``n_eval_tracks`` *fresh* tracks that at least gamma agents come
within r of (:func:`adjointdoc.montecarlo.detect_tracks`, exact closest
approach along the piecewise-linear trajectories). DOC's P_t is the analytic
:func:`adjointdoc.detection.probability` of its density, which is the same
probability with the sensors drawn from the density (the detection tests check
it against a Monte Carlo of sampled sensors to 1-2 %).

Race
----
:func:`race` compares like with like. For every N both solvers start from the
same positions; classical records its iterates, DOC its controls (through the
public callback of :func:`adjointdoc.doc.solve_adjoint_doc`), each with its wall
and CPU time. Afterwards, outside the clock, every checkpoint is scored on one
set of fresh tracks with the hard count: the classical trajectories directly,
DOC through N agents that follow its density from the same start
(:func:`adjointdoc.agents.simulate_agents`). The result is P_t against time
for both; :func:`summarize` reads off the time to 95 % of each solver's own best
and to 95 % of the lower of the two bests (a quality both reach).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from adjointdoc.choices import DETECTION_FORMS
from adjointdoc.errors import ConfigError, ValidationError
from adjointdoc.scenario import Scenario

__all__ = ["ClassicalResult", "solve_classical", "race", "summarize", "schedule",
           "time_to_level", "time_to_fraction", "crossover", "initial_positions"]


def _casadi():
    try:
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


class _Clock:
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
    from adjointdoc.scenario import random_mixture_density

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
    from adjointdoc.detection import TargetModel
    from adjointdoc.montecarlo import detect_tracks

    ca = _casadi()
    clock = _Clock()  # building the graph counts
    N, r, gamma = scenario.n_agents, scenario.sensor_range_km, scenario.gamma
    K = scenario.n_intervals
    form = scenario.detection_form if form is None else form
    if form not in DETECTION_FORMS:
        raise ConfigError(f"form={form!r} is not one of {list(DETECTION_FORMS)}")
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


def crossover(Ns: np.ndarray, t_classical: np.ndarray, t_doc: np.ndarray) -> float:
    """N where the classical time first exceeds DOC's, interpolated in log-log.

    Returns the first grid N if classical is already slower there, and NaN if
    it is never slower on the grid.
    """
    Ns, tc, td = (np.asarray(a, dtype=float) for a in (Ns, t_classical, t_doc))
    slower = tc > td
    if not slower.any():
        return float("nan")
    i = int(np.argmax(slower))
    if i == 0:
        return float(Ns[0])
    # log(tc / td) changes sign between i - 1 and i
    a, b = np.log(tc[i - 1] / td[i - 1]), np.log(tc[i] / td[i])
    s = a / (a - b)
    return float(np.exp(np.log(Ns[i - 1]) + s * (np.log(Ns[i]) - np.log(Ns[i - 1]))))


def schedule(n_max: int, ratio: float = 1.5) -> list[int]:
    """Iterations 0, 1, 2, ... spaced geometrically by ``ratio`` up to ``n_max`` (included)."""
    its, x = {0, int(n_max)}, 1.0
    while x <= n_max:
        its.add(int(round(x)))
        x *= ratio
    return sorted(its)


def time_to_level(seconds: np.ndarray, P: np.ndarray, level: float) -> float:
    """First time at which ``P`` reaches ``level``; NaN if it never does.

    ``seconds`` and ``P`` are the checkpoints of one run (NaN entries are padding).
    """
    t, p = np.asarray(seconds, dtype=float), np.asarray(P, dtype=float)
    ok = np.isfinite(t) & np.isfinite(p) & (p >= level)
    return float(t[ok][0]) if ok.any() else float("nan")


def time_to_fraction(seconds: np.ndarray, P: np.ndarray, fraction: float = 0.95) -> float:
    """First time at which ``P`` reaches ``fraction`` of its own maximum (NaN if none)."""
    p = np.asarray(P, dtype=float)
    if not np.isfinite(p).any():
        return float("nan")
    return time_to_level(seconds, p, fraction * np.nanmax(p))


def race(
    Ns: Sequence[int] = (5, 10, 20, 50, 100, 200),
    scenario: Scenario | None = None,
    *,
    doc_maxiter: int = 100,
    classical: dict[str, Any] | None = None,
    classical_seconds: float | None = 240.0,
    n_eval_tracks: int = 40000,
    eval_seed: int = 777_001,
    fraction: float = 0.95,
    agent_record_every: int = 30,
    echo: bool = True,
) -> Any:
    """DOC against classical control: P_t on fresh tracks against wall time, per N.

    Parameters
    ----------
    Ns : sequence of int
        Agent counts (each >= the scenario's gamma).
    scenario : Scenario, optional
        Default ``Scenario.quick()`` (48 x 44 grid, the paper's horizon, r,
        gamma and target law).
    doc_maxiter : int
        Iteration limit of :func:`adjointdoc.doc.solve_adjoint_doc` (its own
        convergence test may stop it earlier).
    classical : dict, optional
        Keyword arguments of :func:`solve_classical`; the defaults here are
        ``maxiter=3000, coarsen=6``.
    classical_seconds : float or None
        Wall-time limit of each classical solve (None: none).
    n_eval_tracks : int
        Fresh tracks of the evaluation, the same for both methods and for every
        checkpoint of one N (common random numbers).
    eval_seed : int
        Seed of the fresh tracks; no optimisation uses it.
    fraction : float
        The race's finish line: the time to reach ``fraction`` of a method's own
        best P_t.
    agent_record_every : int
        Sensor steps between recorded positions of DOC's agents (30 = 5 min);
        the detector treats the motion between records as straight.
    echo : bool
        Print one line per N and method.

    Returns
    -------
    xarray.Dataset
        On (n_agents, solver, checkpoint), solvers ``classical`` and ``doc``
        (checkpoints padded with NaN): ``iteration``, ``seconds``,
        ``cpu_seconds`` (since the call, recording excluded), ``P_t`` (Monte
        Carlo on the fresh tracks), ``P_t_stderr``, ``objective`` (each method's
        own objective: the smooth in-sample P_t of classical, ``-J`` of DOC),
        ``P_t_analytic`` (DOC's analytic P_t; NaN for classical). On
        (n_agents, solver): ``best_P_t``, ``final_P_t``, ``seconds_to_fraction``,
        ``cpu_seconds_to_fraction``, ``seconds_total``, ``iterations``,
        ``status``. On n_agents: ``agent_seconds`` (simulating DOC's agents on
        its final density, not part of DOC's time). Attribute
        ``crossover_n_agents``: where classical needs longer than DOC to reach
        the line, from :func:`crossover`.

    Notes
    -----
    Both methods start from the same N positions, drawn from DOC's initial
    density (:func:`initial_positions`), and both are scored the same way: the
    fraction of fresh tracks seen by at least gamma agents within r
    (:func:`adjointdoc.montecarlo.detect_tracks`), on the classical trajectories
    and on N agents that follow DOC's density with the paper's controller
    (:func:`adjointdoc.agents.simulate_agents`). Checkpoints are geometric in
    the iteration count (ratio 1.25 for classical, 1.4 for DOC, whose checkpoint
    costs an agent simulation), so a time to the line is at most that factor of
    iterations late. Each solve runs serially; set ``NUMBA_NUM_THREADS=1``
    before importing adjointdoc for one thread on both sides.
    """
    from adjointdoc._version import __version__
    from adjointdoc.agents import simulate_agents
    from adjointdoc.controls import project, prolong
    from adjointdoc.detection import TargetModel, probability
    from adjointdoc.doc import solve_adjoint_doc
    from adjointdoc.grid import Grid
    from adjointdoc.io import json_attr
    from adjointdoc.montecarlo import detect_tracks
    from adjointdoc.vehicle import VehicleParams

    base = Scenario.quick() if scenario is None else scenario
    opts = {"maxiter": 3000, "coarsen": 6, **(classical or {})}
    Ns = [int(n) for n in Ns]
    bad = [n for n in Ns if n < base.gamma]
    if bad:
        raise ConfigError(f"Ns={bad} are below gamma={base.gamma}; every N must be >= gamma")
    if not 0 < fraction <= 1:
        raise ConfigError(f"fraction={fraction!r} must lie in (0, 1]")
    _warm_up(base)
    K, tau = base.n_intervals, base.window_hours
    times = np.arange(K + 1) * base.interval_hours
    runs: dict[tuple[int, str], dict[str, Any]] = {}
    agent_seconds = []
    for n in Ns:
        sc = base.replace(n_agents=n)
        r, gamma, grid = sc.sensor_range_km, sc.gamma, sc.grid
        x0 = initial_positions(sc, n, sc.seed + 7)
        model = TargetModel.from_scenario(sc)
        tracks = model.sample(n_eval_tracks, np.random.default_rng(eval_seed), (sc.Lx, sc.Ly))

        # classical: IPOPT from the agents standing still at x0
        cr = solve_classical(sc, start=x0, record=schedule(opts["maxiter"], 1.25),
                             max_seconds=classical_seconds, **opts)
        rows = []
        for h in cr.history:
            p, se, _ = detect_tracks(h["positions"][..., 0], h["positions"][..., 1], cr.times,
                                     tracks, tau, r, gamma)
            rows.append((h["iteration"], h["seconds"], h["cpu_seconds"], p, se, h["objective"],
                         np.nan))
        runs[n, "classical"] = {"rows": rows, "status": cr.status}

        # DOC: the public solver, timed here; iterates copied with the clock paused
        wanted = set(schedule(doc_maxiter, 1.4))
        kept: list[tuple] = []
        clock = _Clock()

        def keep(it, u, J, resid, kept=kept, wanted=wanted, clock=clock):
            if it in wanted:
                with clock.paused() as (t, c):
                    kept.append((it, t, c, -float(J), u.copy()))

        res, Jf = solve_adjoint_doc(sc, maxiter=doc_maxiter, callback=keep)
        t_end, c_end = clock.now()
        if not kept or kept[-1][0] != res.n_iter:
            kept.append((res.n_iter, t_end, c_end, -float(res.J), res.u.copy()))
        rows = []
        for it, t, c, obj, u in kept:
            if u.shape[-2:] != grid.shape:
                # an iterate of a coarse continuation grid: its control on the race grid
                coarse = Grid(u.shape[-1], u.shape[-2], grid.Lx, grid.Ly)
                u = project(prolong(u, coarse, grid), sc.u_max_kmh)
            phi = Jf.state(u)
            ta = time.perf_counter()
            # the agents fly DOC's feedback law at the scenario's one top speed
            ag = simulate_agents(phi, times, grid, n, initial=x0, seed=0,
                                 record_every=agent_record_every,
                                 vehicle=VehicleParams.for_scenario(sc), control=u)
            ta = time.perf_counter() - ta
            p, se, _ = detect_tracks(ag.x.values, ag.y.values, ag.time.values, tracks, tau, r,
                                     gamma)
            rows.append((it, t, c, p, se, obj, probability(phi[:K], model, grid)))
        agent_seconds.append(ta)
        runs[n, "doc"] = {"rows": rows, "status": str(res.status)}
        if echo:
            for m in ("classical", "doc"):
                rw = np.asarray(runs[n, m]["rows"], dtype=float)
                t95 = time_to_fraction(rw[:, 1], rw[:, 3], fraction)
                print(f"N={n:4d} {m:9s} {rw[-1, 1]:7.1f} s, {int(rw[-1, 0]):5d} it "
                      f"({runs[n, m]['status']}): best P_t {np.max(rw[:, 3]):.4f}, "
                      f"{fraction:.0%} of it after {t95:.1f} s", flush=True)
    return _race_dataset(Ns, runs, agent_seconds, fraction, {
        "adjointdoc_version": __version__, "scenario": json_attr(base.to_dict()),
        "classical_options": json_attr(opts), "classical_seconds": json_attr(classical_seconds),
        "doc_maxiter": doc_maxiter, "n_eval_tracks": n_eval_tracks, "eval_seed": eval_seed,
        "agent_record_every": agent_record_every,
    })


def _warm_up(sc: Scenario) -> None:
    """Compile and load both methods once, so that no timed run pays for it."""
    from adjointdoc.agents import simulate_agents
    from adjointdoc.doc import solve_adjoint_doc

    small = sc.replace(n_agents=max(sc.gamma, 3))
    solve_classical(small, n_tracks=5, coarsen=sc.n_intervals, maxiter=2, n_eval_tracks=10)
    res, J = solve_adjoint_doc(small, maxiter=1)
    times = np.arange(sc.n_intervals + 1) * sc.interval_hours
    simulate_agents(J.state(res.u), times, sc.grid, small.n_agents, seed=0)


_RACE_VARS = ("iteration", "seconds", "cpu_seconds", "P_t", "P_t_stderr", "objective",
              "P_t_analytic")


def _race_dataset(Ns, runs, agent_seconds, fraction, attrs):
    import xarray as xr

    solvers = ("classical", "doc")
    C = max(len(v["rows"]) for v in runs.values())
    cube = np.full((len(_RACE_VARS), len(Ns), 2, C), np.nan)
    for i, n in enumerate(Ns):
        for j, m in enumerate(solvers):
            rw = np.asarray(runs[n, m]["rows"], dtype=float)
            cube[:, i, j, : len(rw)] = rw.T
    dims = ("n_agents", "solver", "checkpoint")
    data = {k: (dims, cube[a]) for a, k in enumerate(_RACE_VARS)}
    data["status"] = (dims[:2], np.array([[runs[n, m]["status"] for m in solvers] for n in Ns]))
    data["agent_seconds"] = ("n_agents", np.asarray(agent_seconds), {"units": "s"})
    ds = xr.Dataset(data, coords={"n_agents": ("n_agents", np.asarray(Ns),
                                               {"long_name": "number of agents N"}),
                                  "solver": ("solver", list(solvers))})
    for k in ("seconds", "cpu_seconds"):
        ds[k].attrs["units"] = "s"
    ds.attrs.update(attrs)
    return summarize(ds, fraction)


def summarize(ds: Any, fraction: float = 0.95) -> Any:
    """Add the race's summary to a dataset of checkpoints (from :func:`race`).

    Adds, on (n_agents, solver): ``best_P_t``, ``final_P_t``, ``seconds_total``,
    ``iterations``, ``seconds_to_fraction`` and ``cpu_seconds_to_fraction``
    (to ``fraction`` of the solver's own best), and ``seconds_to_common``: the
    time to ``fraction`` of the *lower* of the two best values, a quality both
    solvers reach, so the times compare like with like; and
    ``seconds_to_gain``: the time to cover ``fraction`` of the way from the
    solver's start (checkpoint 0) to its best, which measures convergence even
    where the start already scores near the best. Attributes ``fraction`` and
    ``crossover_n_agents`` (own best), ``crossover_n_agents_common`` and
    ``crossover_n_agents_gain``; ``cpu_seconds_to_*`` and the ``..._cpu``
    crossovers are the same in process CPU time, the steadier clock when the
    machine's load changes during the race.
    """
    seconds, cpu, P, it = (ds[k].values for k in ("seconds", "cpu_seconds", "P_t", "iteration"))
    nN = seconds.shape[0]
    best = np.nanmax(P, axis=2)
    common = fraction * best.min(axis=1)

    def per_run(f):
        return np.array([[f(i, j) for j in range(2)] for i in range(nN)])

    last = per_run(lambda i, j: np.flatnonzero(np.isfinite(P[i, j]))[-1])
    pick = np.take_along_axis
    t95 = per_run(lambda i, j: time_to_fraction(seconds[i, j], P[i, j], fraction))
    tcom = per_run(lambda i, j: time_to_level(seconds[i, j], P[i, j], common[i]))
    # the line of the gain: fraction of the way from the solver's start to its best
    gain = P[..., 0] + fraction * (best - P[..., 0])
    tgain = per_run(lambda i, j: time_to_level(seconds[i, j], P[i, j], gain[i, j]))
    ccom = per_run(lambda i, j: time_to_level(cpu[i, j], P[i, j], common[i]))
    cgain = per_run(lambda i, j: time_to_level(cpu[i, j], P[i, j], gain[i, j]))
    dims = ("n_agents", "solver")
    out = ds.assign({
        "best_P_t": (dims, best),
        "final_P_t": (dims, pick(P, last[..., None], axis=2)[..., 0]),
        "seconds_total": (dims, pick(seconds, last[..., None], axis=2)[..., 0], {"units": "s"}),
        "iterations": (dims, pick(it, last[..., None], axis=2)[..., 0]),
        "seconds_to_fraction": (dims, t95, {"units": "s"}),
        "cpu_seconds_to_fraction": (dims, per_run(
            lambda i, j: time_to_fraction(cpu[i, j], P[i, j], fraction)), {"units": "s"}),
        "seconds_to_common": (dims, tcom, {"units": "s"}),
        "seconds_to_gain": (dims, tgain, {"units": "s"}),
        "cpu_seconds_to_common": (dims, ccom, {"units": "s"}),
        "cpu_seconds_to_gain": (dims, cgain, {"units": "s"}),
    })
    Ns = ds.n_agents.values
    out.attrs["fraction"] = fraction
    out.attrs["crossover_n_agents"] = crossover(Ns, t95[:, 0], t95[:, 1])
    out.attrs["crossover_n_agents_common"] = crossover(Ns, tcom[:, 0], tcom[:, 1])
    out.attrs["crossover_n_agents_gain"] = crossover(Ns, tgain[:, 0], tgain[:, 1])
    c95 = out["cpu_seconds_to_fraction"].values
    for name, t in (("", c95), ("_common", ccom), ("_gain", cgain)):
        out.attrs[f"crossover_n_agents{name}_cpu"] = crossover(Ns, t[:, 0], t[:, 1])
    return out
