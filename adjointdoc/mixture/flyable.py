"""A Gaussian-mixture path that vehicles of top speed u_max can fly.

The paper's NLP (19)-(21) bounds the speed of the means only; its weights may
jump between components tens of km apart within an interval, which no vehicle
can follow. :func:`solve_flyable_mixture` keeps the mixture model but makes
every component a sub-swarm of fixed mass: the weights stay those of the
initial mixture, and the means move at most ``u_max Dt`` per interval. Such a
path is transported by the barycentric velocity, which lies in the speed disk
(:func:`adjointdoc.mixture.barycentric_velocity`). The path is then flown by
:func:`adjointdoc.mixture.realise_path`: the least-energy control on the disk,
interval by interval, from the density really flown so far. P_t is that of the
flown density. See ``docs/mixture.md``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from adjointdoc.controls import admissibility, speed
from adjointdoc.detection import TargetModel, probability
from adjointdoc.doc import DOC_TOLERANCE, continuation_grids, transport_problem
from adjointdoc.errors import ValidationError
from adjointdoc.mixture.nlp import (
    KnotProblem,
    check_solve_args,
    knot_slsqp,
    means_checks,
    project_path,
    require_open_sea,
)
from adjointdoc.mixture.recovery import realise_path
from adjointdoc.mixture.series import (
    barycentric_velocity,
    initial_mixture,
    knot_matrix,
    mixture_series,
)

if TYPE_CHECKING:  # pragma: no cover
    from adjointdoc.detection import TargetModel
    from adjointdoc.scenario import Scenario

__all__ = ["FlyableResult", "solve_flyable_mixture"]


@dataclass
class FlyableResult:
    """The flyable mixture path and its flight, from :func:`solve_flyable_mixture`.

    Attributes
    ----------
    density : ndarray, shape (K + 1, ny, nx)
        The *flown* density: the transport of ``path[0]`` by ``velocity``.
    path : ndarray, shape (K + 1, ny, nx)
        The mixture path the NLP planned.
    velocity : ndarray, shape (K, 2, ny, nx)
        The control, ``|u| <= u_max`` in every cell, km/h: the agents' feed-forward law.
    means : ndarray, shape (K + 1, z, 2)
        Component means per level, km.
    weights : ndarray, shape (K + 1, z)
        Mixing proportions: those of the initial mixture at every level.
    P_t : float
        P_t of the flown density (the number the table reports).
    P_t_path, P_t_initial : float
        P_t of the planned path and of the initial (constant random) mixture.
    gap_l1 : ndarray, shape (K + 1,)
        Mass fraction misplaced by the flown density against the path, per level.
    rms_speed : ndarray, shape (K,)
        Mass-weighted RMS speed of the flight per interval, km/h.
    max_speed_over_bound : float
        ``max |u| / u_max`` over all cells and intervals (at most 1).
    fast_mass_fraction_max, fast_mass_fraction_mean : float
        Mass of the flown density moving faster than u_max (worst interval, mean).
    displacement_ratio : float
        ``max |mu_{j,k+1} - mu_{j,k}| / (u_max Dt)`` (at most 1).
    plan_speed_over_bound : float
        ``max |v| / u_max`` of the path's barycentric velocity
        (:func:`adjointdoc.mixture.barycentric_velocity`), at most the
        displacement ratio: the certificate that the plan can be flown.
    means_outside : float
        Largest distance of a mean outside the region, km.
    weight_change : float
        ``max |w_{j,k} - w_{j,0}|`` (0: the weights are not variables).
    u_max : float
    knot_every : int
    status : str
        ``"converged"`` only when the NLP's finest level and every interval of
        the flight passed their stopping tests; otherwise ``"max_iterations"``.
    message : str
    nlp_status, nlp_message : str
        The NLP's outcome on the finest grid.
    levels : list of dict
        ``nx``, ``ny``, ``P_t``, ``iterations``, ``status``, ``message``,
        ``seconds`` per continuation level of the NLP.
    transport_status : list of str
        The flight's optimiser status per interval.
    transport_iterations : ndarray of int, shape (K,)
    seconds, seconds_nlp, seconds_transport : float
    history : list of float
        P_t of the path after every SLSQP iteration of the finest level.
    """

    density: np.ndarray
    path: np.ndarray
    velocity: np.ndarray
    means: np.ndarray
    weights: np.ndarray
    P_t: float
    P_t_path: float
    P_t_initial: float
    gap_l1: np.ndarray
    rms_speed: np.ndarray
    max_speed_over_bound: float
    fast_mass_fraction_max: float
    fast_mass_fraction_mean: float
    displacement_ratio: float
    plan_speed_over_bound: float
    means_outside: float
    weight_change: float
    u_max: float
    knot_every: int
    status: str
    message: str
    nlp_status: str
    nlp_message: str
    levels: list
    transport_status: list
    transport_iterations: np.ndarray
    seconds: float
    seconds_nlp: float
    seconds_transport: float
    history: list = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """Scalar numbers of the result, for ``summary.json`` and logs."""
        return {
            "P_t": self.P_t,
            "P_t_path": self.P_t_path,
            "P_t_initial": self.P_t_initial,
            "gap_l1_max": float(self.gap_l1.max()),
            "gap_l1_mean": float(self.gap_l1[1:].mean()),
            "rms_speed_max_kmh": float(self.rms_speed.max()),
            "max_speed_over_bound": self.max_speed_over_bound,
            "fast_mass_fraction_max": self.fast_mass_fraction_max,
            "fast_mass_fraction_mean": self.fast_mass_fraction_mean,
            "displacement_ratio": self.displacement_ratio,
            "plan_speed_over_bound": self.plan_speed_over_bound,
            "means_outside_km": self.means_outside,
            "weight_change": self.weight_change,
            "u_max_kmh": self.u_max,
            "knot_every": self.knot_every,
            "status": self.status,
            "message": self.message,
            "nlp_status": self.nlp_status,
            "nlp_message": self.nlp_message,
            "nlp_iterations": sum(lv["iterations"] for lv in self.levels),
            "transport_iterations": int(self.transport_iterations.sum()),
            "transport_converged": self.transport_status.count("converged"),
            "seconds": self.seconds,
            "seconds_nlp": self.seconds_nlp,
            "seconds_transport": self.seconds_transport,
        }


def solve_flyable_mixture(
    scenario: Scenario,
    *,
    model: TargetModel | None = None,
    maxiter: int = 200,
    levels: int | None = None,
    knot_every: int | None = None,
    ftol: float | None = None,
    window: int | None = None,
    seed: int | None = None,
    path_tol: float = 1e-2,
    transport_maxiter: int = 500,
    workers: int | None = None,
    callback: Any = None,
) -> FlyableResult:
    """Plan a mixture path the vehicles can fly, fly it on the speed disk, and score the flight.

    Parameters
    ----------
    scenario : Scenario
    model : TargetModel, optional
        Defaults to ``TargetModel.from_scenario(scenario)``.
    maxiter : int
        SLSQP iterations per continuation level.
    levels : int, optional
        Grids of the NLP's coarse-to-fine continuation, as for
        :func:`adjointdoc.doc.solve_adjoint_doc` (1: the scenario grid only).
    knot_every : int, optional
        Intervals between knots; default 12 (2 h at Dt = 10 min), capped at K.
    ftol, window : optional
        The NLP has converged when P_t improved by at most ``ftol`` (relative)
        over the last ``window`` SLSQP iterations (default
        :data:`adjointdoc.doc.DOC_TOLERANCE`) or when SLSQP reports success.
    seed : int, optional
        Seed of the initial random mixture; default ``scenario.seed``.
    path_tol : float
        Relative L2 error scale of the flight, see :func:`realise_path`.
    transport_maxiter : int
        Iteration limit of each interval's flight.
    workers : int, optional
        Threads of the P_t sweeps (see :func:`adjointdoc.detection.probability`).
    callback : callable, optional
        ``callback(stage, index, value)``: ``("nlp", iteration, P_t)`` after every
        SLSQP iteration and ``("flight", k, iterations)`` after interval k is flown.

    Returns
    -------
    FlyableResult

    Notes
    -----
    The NLP is the paper's with the weights held at the initial mixture's, on
    the paper's piece sum (its variables are densities, without a velocity)::

        max P_t(phi_0, ..., phi_{K-1}),  phi_k = sum_j w_{j,0} f(mu_{j,k}),
        s.t. |mu_{j,n} - mu_{j,n-1}| <= (tau_n - tau_{n-1}) u_max Dt,
             0 <= mu_{j,n} <= (Lx, Ly),

    on the knots of :func:`knot_matrix`. Every component keeps its mass and
    moves at most at u_max, so the barycentric velocity of the path lies in the
    disk. The variables are independent of the grid, so the NLP is solved
    coarse to fine on :func:`adjointdoc.doc.continuation_grids`, each level
    starting from the previous one's knots. The path is then flown by
    :func:`realise_path` on the scenario's transport problem. ``P_t_path``
    scores the path with its barycentric velocity and ``P_t`` the flight with
    its control, both under the model's coverage (the distinct-sensor one by
    default).
    """
    require_open_sea(scenario, "the flyable Gaussian-mixture NLP")

    t_start = time.perf_counter()
    grid = scenario.grid
    model = model or TargetModel.from_scenario(scenario)
    K = scenario.n_intervals
    ftol = DOC_TOLERANCE["ftol"] if ftol is None else ftol
    window = DOC_TOLERANCE["window"] if window is None else window
    check_solve_args(model, K, maxiter, ftol)
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 1:
        raise ValidationError(f"window={window!r} must be an integer >= 1 (SLSQP iterations); "
                              f"use e.g. window=10")
    knot_every = min(12, K) if knot_every is None else knot_every
    B, knots = knot_matrix(K, knot_every)
    sigma, dt, u_max = scenario.component_sigma_km, scenario.interval_hours, scenario.u_max_kmh
    step = np.diff(knots) * u_max * dt  # (N,) bound per knot segment, km
    mu0, w0 = initial_mixture(scenario, grid, seed)

    def nlp_callback(it, P):
        if callback is not None:
            callback("nlp", it, P)

    records: list[dict] = []
    x = None
    for nx, ny in continuation_grids(scenario, levels):
        g = scenario.replace(nx=nx, ny=ny).grid
        prob = KnotProblem(g, model, B, sigma, mu0, w0, workers, free_weights=False)
        t = time.perf_counter()
        # SLSQP's own ftol is far below the P_t test: the window test is the one that stops
        res = knot_slsqp(prob, step, prob.x0() if x is None else x, maxiter, 1e-12,
                          nlp_callback, flat=(ftol, window))
        x = res.x
        records.append({"nx": nx, "ny": ny, "P_t": res.history[-1] if res.history else
                        res.P_start, "iterations": res.iterations,
                        "status": "converged" if res.success else "max_iterations",
                        "message": res.message, "seconds": time.perf_counter() - t})
    seconds_nlp = time.perf_counter() - t_start
    P_init = probability(mixture_series(grid, mu0[None], w0[None], sigma)[0], model, grid,
                         workers=workers)

    mu_k, w_k = project_path(*prob.unpack(x), step, grid)
    means, weights = prob.levels(mu_k, w_k)
    path = mixture_series(grid, means, weights, sigma)
    # the path's own transport: each component carried with its mean
    carried = barycentric_velocity(grid, means, weights, sigma, dt)
    P_path = probability(path, model, grid, workers=workers, velocity=carried,
                         discretization=scenario.discretization)

    t = time.perf_counter()
    problem = transport_problem(scenario)
    # the certificate of the model: the path's own transport lies in the disk
    plan_speed = float(np.max(speed(carried)))

    def flight_callback(k, n, r):
        if callback is not None:
            callback("flight", k, r.n_iter)

    flight = realise_path(path, problem, path_tol=path_tol,
                          maxiter=transport_maxiter, callback=flight_callback)
    seconds_transport = time.perf_counter() - t
    P_flown = probability(flight.density, model, grid, workers=workers,
                          velocity=flight.velocity, discretization=problem.discretization)
    adm = admissibility(flight.velocity, u_max, flight.density, grid)
    displacement_ratio, outside = means_checks(means, grid, u_max, dt)

    nlp = records[-1]
    converged = nlp["status"] == "converged" and flight.converged
    message = (f"NLP on {nlp['nx']} x {nlp['ny']}: {nlp['message']}; flight: {flight.message}")
    return FlyableResult(
        density=flight.density, path=path, velocity=flight.velocity, means=means,
        weights=weights, P_t=float(P_flown), P_t_path=float(P_path), P_t_initial=float(P_init),
        gap_l1=flight.gap_l1, rms_speed=flight.rms_speed,
        max_speed_over_bound=adm["max_speed_over_bound"],
        fast_mass_fraction_max=adm["fast_mass_fraction_max"],
        fast_mass_fraction_mean=adm["fast_mass_fraction_mean"],
        displacement_ratio=displacement_ratio, plan_speed_over_bound=plan_speed / u_max,
        means_outside=outside,
        weight_change=float(np.abs(weights - w0).max()), u_max=u_max,
        knot_every=int(knot_every), status="converged" if converged else "max_iterations",
        message=message, nlp_status=nlp["status"], nlp_message=nlp["message"], levels=records,
        transport_status=flight.status, transport_iterations=flight.iterations,
        seconds=time.perf_counter() - t_start, seconds_nlp=seconds_nlp,
        seconds_transport=seconds_transport, history=res.history,
    )
