"""Distributed optimal control of the paper's sensor network by the adjoint method.

:func:`solve_adjoint_doc` maximises the track-detection probability P_t over
the 12 h horizon: the density starts from the random initial mixture and moves
under the shared control ``u`` with ``|u| <= u_max`` (the AUV's top speed),
subject to the continuity equation. The reduced gradient comes from the exact
discrete adjoint, the optimiser is one of :mod:`adjointdoc.optimize`, and the
solve runs coarse to fine: each grid's optimum, interpolated, starts the next.

:func:`solve_static_optimum` finds the best *stationary* density for the same
target model, optimised without dynamics: the reference that tells how much the
time-varying control adds.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import minimize as sp_minimize

from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.checkpoint import Checkpoint, load_checkpoint
from adjointdoc.controls import project, prolong, restrict, zero_on_land
from adjointdoc.detection import TargetModel, TrackDetectionObjective, probability_and_derivative
from adjointdoc.errors import AdjointdocError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.objectives import ControlEffort
from adjointdoc.optimize import Checkpointing, OptimizeResult, method_name, minimize
from adjointdoc.scenario import (
    Scenario,
    on_water,
    random_mixture_density,
    uniform_mixture_density,
)
from adjointdoc.transport import TransportProblem

__all__ = ["DOC_TOLERANCE", "SWEEP_WINDOW", "transport_problem",
           "doc_functional", "continuation_grids", "resumed_level", "solve_adjoint_doc",
           "StaticResult", "solve_static_optimum"]

#: The documented tolerance of a converged DOC solve (see ``docs/optimisation.md``):
#: the best J improved by at most ``ftol`` (relative) over the last ``window``
#: iterations, or the projected residual fell to ``rtol`` of the coarsest grid's start.
DOC_TOLERANCE = {"ftol": 1e-4, "window": 10, "rtol": 1e-3}
#: The forward-backward sweep is a first-order method: its gain per iteration is small
#: and decays slowly, so its J-change test looks over a longer window (measured: with 10
#: iterations it stopped at 0.53 % below the quasi-Newton optimum, with 25 at 0.35 %).
SWEEP_WINDOW = 25
#: the coarsest continuation grid has at least this many cells on its shorter side
MIN_CELLS = 10


def transport_problem(scenario: Scenario, grid: Grid | None = None) -> TransportProblem:
    """The continuity-equation problem of a scenario (grid, Dt, K, u_max, scheme).

    With the scenario's land mask and current on ``grid`` (none unless the scenario
    names them).
    """
    grid = scenario.grid if grid is None else grid
    return TransportProblem(grid, scenario.interval_hours, scenario.n_intervals,
                            scenario.u_max_kmh, drift=scenario.currents_field(grid),
                            discretization=scenario.discretization,
                            land=scenario.land_mask(grid))


def doc_functional(scenario: Scenario, *, model: TargetModel | None = None,
                   phi0: np.ndarray | None = None, eps: float | None = None,
                   workers: int | None = None, precision: str = "double",
                   spectra_bytes: int | None = None) -> ReducedFunctional:
    """Reduced functional ``J(u) = -P_t(phi(u)) + eps * effort(u)``.

    Parameters
    ----------
    eps : float, optional
        Weight of the control effort ``(eps/2) int phi |u|^2``; default
        ``scenario.control_effort``.
    workers : int, optional
        Threads of the P_t transforms and loops; default as many as Numba runs
        (see :func:`adjointdoc.detection.probability`).
    precision : {"double", "single"}
        Of the P_t transforms (see :class:`TrackDetectionObjective`).
    spectra_bytes : int, optional
        Memory for the P_t kernel spectra kept between evaluations (see
        :class:`TrackDetectionObjective`).
    """
    problem = transport_problem(scenario)
    model = TargetModel.from_scenario(scenario) if model is None else model
    phi0 = random_mixture_density(scenario, problem.grid) if phi0 is None else phi0
    eps = scenario.control_effort if eps is None else eps
    objective = TrackDetectionObjective(model, workers=workers, precision=precision,
                                        spectra_bytes=spectra_bytes, land=problem.land)
    if eps > 0:
        objective = objective + ControlEffort(eps)
    return ReducedFunctional(problem, phi0, objective)


def _times(n: int) -> str:
    return "once" if n == 1 else f"{n} times"


def continuation_grids(scenario: Scenario, levels: int | None = None,
                       min_cells: int = MIN_CELLS) -> list[tuple[int, int]]:
    """The (nx, ny) of the coarse-to-fine levels, coarsest first, ending at the scenario grid.

    Each level halves the next one's cells per side (rounding up). By default
    the levels go down until the shorter side would fall below ``min_cells`` or
    the coarser grid could not hold the scenario (more mixture components than
    cells). An explicit ``levels`` must be reachable: every level at least 2
    cells per side and a valid grid of the scenario.

    Raises
    ------
    ValidationError
        If ``levels`` is not an integer >= 1, or is more levels than the grid
        can be halved into; the message names the coarsest grid, why it fails and
        the largest ``levels`` that works.
    """
    if levels is not None and (isinstance(levels, bool) or not isinstance(levels, int)
                               or levels < 1):
        raise ValidationError(f"levels={levels!r} must be an integer >= 1 (1: no continuation)")
    grids = [(scenario.nx, scenario.ny)]
    while levels is None or len(grids) < levels:
        nx, ny = grids[0]
        cx, cy = -(-nx // 2), -(-ny // 2)
        why = ""
        if min(cx, cy) < (min_cells if levels is None else 2):
            why = "a grid needs at least 2 cells per side"
        else:
            try:
                scenario.replace(nx=cx, ny=cy)
            except ValidationError as e:
                why = str(e)
        if why and levels is None:
            break
        if why:
            coarsest = " x ".join(map(str, grids[0]))
            raise ValidationError(
                f"levels={levels} (--levels {levels}) halves the {scenario.nx} x {scenario.ny} "
                f"grid {_times(levels - 1)}, "
                + (f"to {cx} x {cy}" if len(grids) == levels - 1 else
                   f"but halving it {_times(len(grids))} already gives {cx} x {cy}")
                + f", which cannot hold this scenario ({why}); use levels <= {len(grids)} "
                f"(coarsest {coarsest}), levels=1 for the scenario grid only, or a finer grid"
            )
        grids.insert(0, (cx, cy))
    return grids


def resumed_level(resume, grids: list[tuple[int, int]]) -> tuple[Checkpoint, int]:
    """The checkpoint to resume a coarse-to-fine solve from, and the index of its level.

    Parameters
    ----------
    resume : path or Checkpoint
    grids : list of (nx, ny)
        The solve's levels (:func:`continuation_grids`).

    Returns
    -------
    checkpoint : Checkpoint
        With its stored scenario completed by the defaults of keys added since it
        was written, so that it compares equal to the scenario it was written for.
    level : int
        The index in ``grids`` of the checkpoint's grid.

    Raises
    ------
    ValidationError
        If the checkpoint's grid is none of ``grids``.
    """
    ck = resume if isinstance(resume, Checkpoint) else load_checkpoint(resume)
    if isinstance(ck.scenario, dict):
        with contextlib.suppress(AdjointdocError):
            ck = replace(ck, scenario=Scenario.from_dict(ck.scenario).to_dict())
    shape = tuple(ck.control.shape[-2:])
    match = [i for i, (nx, ny) in enumerate(grids) if (ny, nx) == shape]
    if not match:
        raise ValidationError(
            f"the checkpoint's control is on a {shape[1]} x {shape[0]} grid, which is none "
            f"of this solve's levels {grids}; resume with the scenario it was written for"
        )
    return ck, match[0]


@dataclass
class LevelRecord:
    """One level of a coarse-to-fine solve."""

    nx: int
    ny: int
    J: float
    iterations: int
    status: str
    message: str
    seconds: float
    residual: float


def solve_adjoint_doc(scenario: Scenario, *, method: str = "projected_lbfgs",
                      maxiter: int = 200, levels: int | None = None,
                      rtol: float | None = None, ftol: float | None = None,
                      window: int | None = None, eps: float | None = None,
                      model: TargetModel | None = None, u0: np.ndarray | None = None,
                      phi0: np.ndarray | None = None,
                      workers: int | None = None, callback=None, on_level=None,
                      checkpointing: Checkpointing | None = None,
                      precision: str = "double",
                      **options) -> tuple[OptimizeResult, ReducedFunctional]:
    """Maximise P_t by the adjoint method, coarse to fine.

    Parameters
    ----------
    scenario : Scenario
    method : str
        Optimiser (:data:`adjointdoc.optimize.METHODS`); default the projected
        L-BFGS on the speed disk.
    maxiter : int
        Iteration limit per level.
    levels : int, optional
        Number of grids (1: the scenario grid only); default down to
        :data:`MIN_CELLS` cells (see :func:`continuation_grids`).
    rtol, ftol, window : optional
        Stopping tests of the finest level (default :data:`DOC_TOLERANCE`, with
        the window :data:`SWEEP_WINDOW` for ``method="fbsm"``);
        ``rtol`` refers to the projected residual at the start of the coarsest
        level (mesh-independent). Every level stops on the same tests.
    eps : float, optional
        Effort weight; default ``scenario.control_effort``.
    u0 : ndarray, optional
        Start on the *coarsest* grid (default zero).
    phi0 : ndarray, shape (ny, nx), optional
        Initial density on the scenario grid (unit mass, >= 0); default the
        scenario's random mixture. A coarser level starts from its cell averages
        (:func:`adjointdoc.controls.restrict`, which conserves mass), so every level
        solves for the same deployment.
    callback : callable, optional
        ``callback(iteration, u, J, residual)``; ``u.shape`` tells the level.
    on_level : callable, optional
        ``on_level(index, n_levels, functional)`` before each level is solved
        (e.g. to reset a progress display).
    checkpointing : Checkpointing, optional
        A checkpoint file for the level in progress (its ``scenario`` is set per
        level); on resume the levels before the checkpoint's grid are skipped.
    precision : {"double", "single"}
        Of the P_t transforms during the solve; the returned functional is the
        one of the solve (evaluate the final P_t with
        :func:`adjointdoc.detection.probability` for double precision).
    **options
        Passed to the optimiser (e.g. ``m`` for the L-BFGS memory).

    Returns
    -------
    result : OptimizeResult
        Of the finest level; ``result.J`` is ``-P_t + effort``.
        ``result.levels`` lists a :class:`LevelRecord` per level.
    functional : ReducedFunctional
        Of the scenario grid, for the density path and the dataset.
    """
    method = method_name(method)
    tol = dict(DOC_TOLERANCE, **({"window": SWEEP_WINDOW} if method == "fbsm" else {}))
    for k, v in (("rtol", rtol), ("ftol", ftol), ("window", window)):
        if v is not None:
            tol[k] = v
    model = TargetModel.from_scenario(scenario) if model is None else model
    grids = continuation_grids(scenario, levels)
    if phi0 is not None:
        phi0 = transport_problem(scenario).check_density(phi0, "phi0")
    first = 0
    ck = None
    checkpointing = Checkpointing() if checkpointing is None else checkpointing
    resume = checkpointing.resume
    if resume is not None:
        ck, first = resumed_level(resume, grids)
    records: list[LevelRecord] = []
    reference = None if ck is None else ck.state.get("reference")
    if reference is not None and not reference > 0:
        reference = None
    u, prev, res, J = u0, None, None, None
    for i, (nx, ny) in enumerate(grids):
        if i < first:
            continue
        sc = scenario.replace(nx=nx, ny=ny)
        start_density = None if phi0 is None else on_water(
            restrict(phi0, scenario.grid, sc.grid), sc.grid, sc.land_mask())
        J = doc_functional(sc, model=model, phi0=start_density, eps=eps, workers=workers,
                           precision=precision)
        g = J.problem.grid
        extra = dict(options)
        if i == first:
            start = J.problem.zero_control() if u is None else zero_on_land(
                np.asarray(u, dtype=float), J.problem.land)
        else:
            land = J.problem.land
            start = project(prolong(res.u, prev, g, land=land), sc.u_max_kmh, land=land)
            if method == "projected_lbfgs" and res.pairs:
                # the coarse grid's curvature, interpolated: the L2 metric is
                # mesh-independent, so (P s, P y) is a pair of the fine problem to first order
                extra["pairs"] = [(prolong(a, prev, g), prolong(b, prev, g)) for a, b in res.pairs]
        if on_level is not None:
            on_level(i, len(grids), J)
        t = time.perf_counter()
        res = minimize(J, start, method=method, maxiter=maxiter, rtol=tol["rtol"],
                       ftol=tol["ftol"], window=tol["window"], reference_residual=reference,
                       callback=callback,
                       checkpointing=replace(checkpointing, resume=ck if i == first else None,
                                             scenario=sc.to_dict()), **extra)
        # a coarse level whose start was stationary refers to a zero residual, which no
        # finer level could meet relative to: each such level refers to its own start
        reference = res.reference_residual if res.reference_residual > 0 else None
        records.append(LevelRecord(nx=nx, ny=ny, J=res.J, iterations=res.n_iter,
                                   status=res.status, message=res.message,
                                   seconds=time.perf_counter() - t, residual=res.residual))
        prev = g
    res.levels = records
    return res, J


@dataclass
class StaticResult:
    """Best stationary density for a target model.

    Attributes
    ----------
    density : ndarray, shape (ny, nx)
    P_t : float
    history : list of float
        P_t per L-BFGS iteration (of the finest level).
    status, message : str
        ``"converged"`` only when a stopping test passed.
    seconds : float
    levels : list of dict
        ``nx``, ``ny``, ``P_t``, ``iterations``, ``status``, ``seconds`` per level.
    evaluations : int
        Evaluations of P_t and its derivative, all levels.
    """

    density: np.ndarray
    P_t: float
    history: list
    status: str
    message: str
    seconds: float
    levels: list = field(default_factory=list)
    evaluations: int = 0


def _static_level(grid: Grid, model: TargetModel, start: np.ndarray, maxiter: int, ftol: float,
                  window: int, workers: int | None, land: np.ndarray | None = None
                  ) -> tuple[np.ndarray, float, list, str, str, int]:
    """Maximise P_t over softmax densities on one grid (see :func:`solve_static_optimum`).

    With ``land`` the softmax runs over the water cells only: the density is zero on
    land, and so is its derivative in the land logits.
    """

    theta0 = np.log(np.maximum(start, 1e-300 + 1e-12 * start.max())).ravel()
    dA = grid.cell_area
    hist: list[float] = []
    last: dict = {}
    water = None if land is None else ~land.ravel()

    def phi_of(theta):
        if water is None:
            e = np.exp(theta - theta.max())
        else:
            e = np.where(water, np.exp(theta - theta[water].max()), 0.0)
        return (e / (e.sum() * dA)).reshape(grid.shape)

    def fun(theta):
        phi = phi_of(theta)
        P, g, _ = probability_and_derivative(phi, model, grid, workers=workers, land=land)
        gt = phi * (g - np.sum(g * phi) * dA)
        last["theta"], last["P"] = theta.copy(), P
        last["n"] = last.get("n", 0) + 1
        return -P, -gt.ravel()

    class _Flat(Exception):
        pass

    def cb(theta):
        # the accepted point is the last one evaluated: no re-evaluation
        P = last["P"] if np.array_equal(theta, last["theta"]) else -fun(theta)[0]
        hist.append(P)
        if len(hist) > window and max(hist) - max(hist[:-window]) <= ftol * abs(hist[-1]):
            raise _Flat

    try:
        res = sp_minimize(fun, theta0, jac=True, method="L-BFGS-B", callback=cb,
                          options={"maxiter": maxiter, "ftol": 0.0, "gtol": 1e-12})
        theta, msg = res.x, str(res.message)
        status = "converged" if res.success else ("max_iterations" if res.nit >= maxiter
                                                  else "line_search_failed")
    except _Flat:
        theta = last["theta"]
        msg = (f"P_t improved by at most ftol {ftol:g} (relative) over the last {window} "
               f"iterations")
        status = "converged"
    phi = phi_of(theta)
    P = probability_and_derivative(phi, model, grid, workers=workers, land=land)[0]
    return phi, P, hist, status, msg, last.get("n", 0)


def solve_static_optimum(scenario: Scenario, *, model: TargetModel | None = None,
                         start: np.ndarray | None = None, maxiter: int = 300,
                         levels: int | None = None, ftol: float | None = None,
                         window: int | None = None, workers: int | None = None) -> StaticResult:
    """Maximise P_t over stationary densities (no dynamics), coarse to fine.

    Parameters
    ----------
    maxiter : int
        L-BFGS iterations per level.
    levels : int, optional
        Continuation grids, as for :func:`solve_adjoint_doc`.
    ftol, window : optional
        Converged when P_t improved by at most ``ftol`` (relative) over the last
        ``window`` iterations (default :data:`DOC_TOLERANCE`).

    Notes
    -----
    The density is the softmax ``phi = e^theta / (dA sum e^theta)`` of free
    logits, so it stays positive with unit mass, and
    ``dP/dtheta = phi (g - <g, phi> dA)`` with ``g = dP/dphi``. L-BFGS works on
    theta. The start (default: the uniform mixture) only sets the basin. Each
    coarse level's density, interpolated and renormalised, starts the next.
    """
    model = TargetModel.from_scenario(scenario) if model is None else model
    ftol = DOC_TOLERANCE["ftol"] if ftol is None else ftol
    window = DOC_TOLERANCE["window"] if window is None else window
    grids = continuation_grids(scenario, levels)
    t0 = time.perf_counter()
    phi, prev, records, evals = None, None, [], 0
    for i, (nx, ny) in enumerate(grids):
        level = scenario.replace(nx=nx, ny=ny)
        grid, land = level.grid, level.land_mask()
        if i == 0:
            s = uniform_mixture_density(scenario, grid) if start is None else start
            if start is not None and start.shape != grid.shape:
                raise ValidationError(
                    f"start has shape {start.shape}; it must be on the coarsest grid "
                    f"(ny, nx) = {grid.shape} (or pass levels=1)"
                )
        else:
            s = on_water(grid.normalize(np.maximum(prolong(phi, prev, grid), 0.0)), grid,
                         land)
        t = time.perf_counter()
        phi, P, hist, status, msg, n = _static_level(grid, model, s, maxiter, ftol, window,
                                                     workers, land)
        evals += n
        records.append({"nx": nx, "ny": ny, "P_t": P, "iterations": len(hist),
                        "status": status, "seconds": time.perf_counter() - t})
        prev = grid
    return StaticResult(density=phi, P_t=P, history=hist, status=status, message=msg,
                        seconds=time.perf_counter() - t0, levels=records, evaluations=evals)
