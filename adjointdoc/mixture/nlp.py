"""The paper's Section IV NLP (19)-(21) over the knots of a Gaussian-mixture path.

The means and weights at knots every ``knot_every`` intervals maximise P_t
subject to (21) and the speed bound on the means, by SLSQP with the exact
derivative; see :func:`solve_mixture` and ``docs/mixture.md``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import minimize

from adjointdoc.detection import TargetModel, probability, probability_and_derivative
from adjointdoc.errors import ConfigError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.mixture.recovery import recover_velocity, transport_residual
from adjointdoc.mixture.result import MixtureResult
from adjointdoc.mixture.series import initial_mixture, knot_matrix, mixture_series, mixture_vjp
from adjointdoc.transport import cell_to_face

if TYPE_CHECKING:  # pragma: no cover
    from adjointdoc.detection import TargetModel
    from adjointdoc.scenario import Scenario

__all__ = ["solve_mixture"]


# ================================================================= solver
def project_path(knots_mu: np.ndarray, knots_w: np.ndarray, step: np.ndarray, grid: Grid):
    """Make the knots feasible to round-off.

    SLSQP meets its constraints only to its tolerance. Shrinking each knot step
    to the bound and then clipping to the box keeps the bound (the box
    projection is non-expansive and the previous knot is inside), and
    renormalising the weights leaves the density unchanged (it depends on the
    direction of w only).
    """
    mu = knots_mu.copy()
    lo, hi = np.zeros(2), np.array([grid.Lx, grid.Ly])
    for n in range(1, mu.shape[0]):
        d = mu[n] - mu[n - 1]
        r = np.linalg.norm(d, axis=1)
        scale = np.where(r > step[n - 1], step[n - 1] / np.maximum(r, 1e-300), 1.0)
        mu[n] = np.clip(mu[n - 1] + d * scale[:, None], lo, hi)
    w = np.clip(knots_w, 0.0, None)
    w /= w.sum(axis=1, keepdims=True)
    return mu, w


class KnotProblem:
    """P_t as a function of the scaled knot variables, with its exact derivative.

    ``x = [mu_{1..N} / sigma, w_{1..N} z]`` (knot 0 is the fixed initial
    mixture). Means over sigma and weights times z are both O(1), which keeps
    SLSQP's identity-started BFGS model balanced between the two blocks. With
    ``free_weights=False`` the weights stay at ``w0`` on every knot and x holds
    the means alone.
    """

    def __init__(self, grid, model, B, sigma, mu0, w0, workers=None, free_weights=True):
        self.grid, self.model, self.B, self.sigma = grid, model, B, float(sigma)
        self.mu0, self.w0, self.workers = mu0, w0, workers
        self.free_weights = bool(free_weights)
        self.z = mu0.shape[0]
        self.N = B.shape[1] - 1
        self.K = B.shape[0] - 1
        self.s_mu, self.s_w = self.sigma, 1.0 / self.z
        self.n_mu = self.N * self.z * 2
        self.n_evaluations = 0
        self._key: bytes | None = None

    def x0(self) -> np.ndarray:
        """The constant initial mixture at every knot."""
        N = self.N
        x = [np.tile(self.mu0, (N, 1, 1)).ravel() / self.s_mu]
        if self.free_weights:
            x.append(np.tile(self.w0, (N, 1)).ravel() / self.s_w)
        return np.concatenate(x)

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Knot means (N + 1, z, 2) and weights (N + 1, z), knot 0 included."""
        N, z = self.N, self.z
        mu = np.concatenate([self.mu0[None], x[: self.n_mu].reshape(N, z, 2) * self.s_mu])
        if not self.free_weights:
            return mu, np.tile(self.w0, (N + 1, 1))
        w = np.concatenate([self.w0[None], x[self.n_mu :].reshape(N, z) * self.s_w])
        return mu, w

    def levels(self, mu: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Means (K + 1, z, 2) and weights (K + 1, z) on every level."""
        return np.einsum("kn,nzc->kzc", self.B, mu), self.B @ w

    def value_and_derivative(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """``P_t(x)`` and ``dP_t/dx`` (cached on the last x: SLSQP asks twice)."""
        key = np.asarray(x, dtype=float).tobytes()
        if self._key != key:
            mus, ws = self.levels(*self.unpack(np.asarray(x, dtype=float)))
            phi = mixture_series(self.grid, mus, ws, self.sigma)
            K = self.K
            # the NLP's variables are densities without a velocity: it maximises the
            # paper's piece sum, and its result is scored with the recovered velocity
            P, dP, _ = probability_and_derivative(phi[:K], self.model, self.grid,
                                                  workers=self.workers,
                                                  coverage_model="piece_sum")
            phi_bar = np.zeros_like(phi)
            phi_bar[:K] = dP
            mb, wb = mixture_vjp(self.grid, mus, ws, self.sigma, phi_bar)
            grad = [(np.einsum("kn,kzc->nzc", self.B, mb)[1:] * self.s_mu).ravel()]
            if self.free_weights:
                grad.append(((self.B.T @ wb)[1:] * self.s_w).ravel())
            self._val = (float(P), np.concatenate(grad))
            self._key = key
            self.n_evaluations += 1
        return self._val

    def value(self, x: np.ndarray) -> float:
        return self.value_and_derivative(x)[0]

    def derivative(self, x: np.ndarray) -> np.ndarray:
        return self.value_and_derivative(x)[1]


@dataclass
class _KnotSolve:
    """What :func:`knot_slsqp` found: the last iterate and how SLSQP stopped."""

    x: np.ndarray
    P_start: float
    success: bool
    status: int
    message: str
    iterations: int
    history: list


class _Flat(Exception):
    """Raised by the SLSQP callback when P_t stopped improving (a tolerance, not a fault)."""


def knot_slsqp(prob: KnotProblem, step: np.ndarray, x0: np.ndarray, maxiter: int,
                ftol: float, callback: Any = None,
                flat: tuple[float, int] | None = None) -> _KnotSolve:
    """Maximise P_t over the knots by SLSQP under the NLP's constraints.

    Parameters
    ----------
    step : ndarray, shape (N,)
        Displacement bound of every knot segment, km.
    ftol : float
        SLSQP's own tolerance on the objective ``-P_t / P_t(x0)``.
    flat : (rel, window), optional
        Also stop, as converged, when the best P_t improved by at most
        ``rel |P_t|`` over the last ``window`` iterations.

    Notes
    -----
    The equality (21), when the weights are free, is one linear row per knot;
    the displacement rows are ``1 - |mu_n - mu_{n-1}|^2 / step_n^2 >= 0`` with
    their analytic Jacobian (two non-zero pairs per row); the region is a
    bound on the means, ``[0, 1/z]`` ... ``[0, z]`` on the scaled weights.
    """
    grid, N, z, n_mu = prob.grid, prob.N, prob.z, prob.n_mu
    s_mu, s_w = prob.s_mu, prob.s_w
    P_start = prob.value(x0)
    scale = 1.0 / P_start

    def fun(x):
        P, g = prob.value_and_derivative(x)
        return -P * scale, -g * scale

    rows = np.arange(N * z)

    def ineq_fun(x):
        d = np.diff(prob.unpack(x)[0], axis=0)  # (N, z, 2)
        return (1.0 - np.sum(d * d, axis=2) / step[:, None] ** 2).ravel()

    def ineq_jac(x):
        d = np.diff(prob.unpack(x)[0], axis=0)
        g = (-2.0 * d / step[:, None, None] ** 2 * s_mu).reshape(N * z, 2)
        J = np.zeros((N * z, x0.size))
        cols = 2 * rows  # variable index of mu_{n, j, x} in the means block
        J[rows, cols] = g[:, 0]
        J[rows, cols + 1] = g[:, 1]
        # mu_{n-1} enters with the opposite sign for n >= 2 (mu_0 is fixed).
        r2 = rows[z:]
        J[r2, cols[z:] - 2 * z] = -g[z:, 0]
        J[r2, cols[z:] - 2 * z + 1] = -g[z:, 1]
        return J

    constraints = [{"type": "ineq", "fun": ineq_fun, "jac": ineq_jac}]
    bounds = [(0.0, grid.Lx / s_mu), (0.0, grid.Ly / s_mu)] * (N * z)
    if prob.free_weights:
        # Equality (21) per knot: linear, constant Jacobian.
        A_eq = np.zeros((N, x0.size))
        for n in range(N):
            A_eq[n, n_mu + n * z : n_mu + (n + 1) * z] = s_w
        constraints.insert(0, {"type": "eq", "fun": lambda x: A_eq @ x - 1.0,
                               "jac": lambda x: A_eq})
        bounds += [(0.0, 1.0 / s_w)] * (N * z)
    history: list[float] = []
    last = {"x": x0}

    def cb(xk):
        history.append(prob.value(xk))
        last["x"] = np.array(xk)
        if callback is not None:
            callback(len(history), history[-1])
        if flat is not None and len(history) > flat[1]:
            gain = max(history) - max(history[: -flat[1]])
            if gain <= flat[0] * abs(history[-1]):
                raise _Flat(f"P_t improved by {gain / abs(history[-1]):.2e} (relative) over the "
                            f"last {flat[1]} iterations, <= ftol {flat[0]:g}")

    try:
        res = minimize(fun, x0, jac=True, method="SLSQP", bounds=bounds, constraints=constraints,
                       options={"maxiter": int(maxiter), "ftol": ftol}, callback=cb)
    except _Flat as stop:
        return _KnotSolve(last["x"], P_start, True, 0, str(stop), len(history), history)
    return _KnotSolve(res.x, P_start, bool(res.success), int(res.status), str(res.message),
                      int(res.nit), history)


def check_solve_args(model, K: int, maxiter, ftol) -> None:
    """Check the iteration count and tolerance shared by the mixture NLPs."""
    if model.n_intervals != K:
        raise ValidationError(
            f"model has n_intervals={model.n_intervals} but the scenario has K={K}; build "
            f"the TargetModel from the same scenario"
        )
    if isinstance(maxiter, bool) or not isinstance(maxiter, int | np.integer) or maxiter < 1:
        raise ValidationError(f"maxiter={maxiter!r} must be an integer >= 1; use e.g. 150")
    if not (np.isfinite(ftol) and ftol > 0):
        raise ValidationError(f"ftol={ftol!r} must be positive and finite; use e.g. 1e-9")


def means_checks(means: np.ndarray, grid: Grid, u_max: float, dt: float) -> tuple[float, float]:
    """``max |mu_{k+1} - mu_k| / (u_max Dt)`` and the largest distance of a mean outside A."""
    disp = np.linalg.norm(np.diff(means, axis=0), axis=2)
    outside = np.maximum(np.maximum(-means, means - np.array([grid.Lx, grid.Ly])), 0.0).max()
    return float(disp.max() / (u_max * dt)), float(outside)


def require_open_sea(scenario: Scenario, what: str) -> None:
    """Refuse a scenario with land or currents for a method that models neither.

    The mixture's components are Gaussians over the whole rectangle and its recovered
    velocity carries no drift, so neither the coast nor a current enters the plan.

    Raises
    ------
    ConfigError
        Naming the keys and the methods that do handle them.
    """
    keys = [k for k, none in (("land", scenario.land_mask() is None),
                              ("currents", scenario.currents_field() is None)) if not none]
    if keys:
        raise ConfigError(
            f"{what} has no model of land or currents, and this scenario sets "
            f"{' and '.join(keys)}; use the adjoint DOC methods (doc_adjoint, doc_fbsm, "
            f"static_optimum, joint_optimum), or land=none currents=none")


def solve_mixture(
    scenario: Scenario,
    grid: Grid | None = None,
    model: TargetModel | None = None,
    maxiter: int = 120,
    seed: int | None = None,
    knot_every: int | None = None,
    ftol: float = 1e-9,
    floor_rel: float = 1e-8,
    workers: int | None = None,
    callback: Any = None,
) -> MixtureResult:
    """Solve the Section IV mixture NLP (19)-(21) from the random initial mixture.

    Parameters
    ----------
    scenario : Scenario
    grid : Grid, optional
        Defaults to ``scenario.grid``.
    model : TargetModel, optional
        Defaults to ``TargetModel.from_scenario(scenario)``.
    maxiter : int
        SLSQP iterations (``Budget.quick()`` of a smoke run takes 60).
    seed : int, optional
        Seed of the initial random mixture; default ``scenario.seed`` (the
        "random" baseline).
    knot_every : int, optional
        Intervals between knots; default 12 (2 h at Dt = 10 min), capped at K.
        SLSQP's dense QP costs O(n^3) in the n = 3 z K / knot_every variables:
        about 2 s per iteration at knot_every = 6 (720 variables) against
        0.25 s at 12 (360 variables), next to 0.85 s for P_t and its derivative
        on the 128 x 128 grid.
    ftol : float
        SLSQP tolerance on the objective ``-P_t / P_t_initial``.
    floor_rel : float
        Density floor of the velocity recovery, see :func:`recover_velocity`.
    workers : int, optional
        Threads of the P_t sweeps (see :func:`adjointdoc.detection.probability`).
    callback : callable, optional
        ``callback(iteration, P_t)`` after every SLSQP iteration (progress logs).

    Returns
    -------
    MixtureResult

    Notes
    -----
    Variables: the means and weights at the knots ``n = 1..N`` (knot 0 is the
    fixed initial mixture), interpolated linearly to every level by
    :func:`knot_matrix`. The NLP is the paper's, on the paper's piece sum (its
    variables are densities without a velocity, which the distinct-sensor
    coverage needs):

        max P_t(phi_0, ..., phi_{K-1})
        s.t. sum_j w_{j,n} = 1,  w_{j,n} >= 0,                         (21)
             |mu_{j,n} - mu_{j,n-1}|^2 <= ((tau_n - tau_{n-1}) u_max Dt)^2,
             0 <= mu_{j,n} <= (Lx, Ly),

    whose displacement rows imply the bound on every interval. The gradient is
    ``B^T mixture_vjp(dP/dphi)``; the displacement Jacobian has two non-zeros
    per variable pair. After SLSQP the knots are projected onto the feasible set
    (:func:`project_path`) so that (21) holds to round-off, and P_t is
    recomputed at the projected point: ``P_t_piece_sum`` as the NLP scores it,
    ``P_t`` with the recovered velocity under the model's coverage.
    """
    require_open_sea(scenario, "the Gaussian-mixture NLP")

    t_start = time.perf_counter()
    grid = grid or scenario.grid
    model = model or TargetModel.from_scenario(scenario)
    K = scenario.n_intervals
    check_solve_args(model, K, maxiter, ftol)
    if knot_every is None:
        knot_every = min(12, K)
    B, levels = knot_matrix(K, knot_every)
    sigma = scenario.component_sigma_km
    dt = scenario.interval_hours
    u_max = scenario.u_max_kmh
    step = np.diff(levels) * u_max * dt  # (N,) bound per knot segment, km
    mu0, w0 = initial_mixture(scenario, grid, seed)

    prob = KnotProblem(grid, model, B, sigma, mu0, w0, workers)
    res = knot_slsqp(prob, step, prob.x0(), maxiter, ftol, callback)
    P_init = res.P_start

    mu_k, w_k = prob.unpack(res.x)
    mu_k, w_k = project_path(mu_k, w_k, step, grid)
    means, weights = prob.levels(mu_k, w_k)
    weights = np.clip(weights, 0.0, None)
    weights /= weights.sum(axis=1, keepdims=True)
    density = mixture_series(grid, means, weights, sigma)
    P_pieces = probability(density[:K], model, grid, workers=workers,
                           coverage_model="piece_sum")

    t_vel = time.perf_counter()
    rec = recover_velocity(density, grid, dt, floor_rel=floor_rel)
    P_final = probability(density, model, grid, workers=workers, velocity=rec.velocity)

    R = transport_residual(density, rec.face_x, rec.face_y, grid, dt)
    fx_c, fy_c = cell_to_face(rec.velocity)
    R_cell = transport_residual(density, fx_c, fy_c, grid, dt)
    speed = rec.speed()
    mass = density[:K] * grid.cell_area
    fast = np.sum(mass * (speed > u_max), axis=(1, 2))
    bulk = []
    for k in range(K):
        # Cells sorted by density; those making up 99 % of the mass are the bulk.
        order = np.argsort(mass[k].ravel())[::-1]
        n99 = int(np.searchsorted(np.cumsum(mass[k].ravel()[order]), 0.99)) + 1
        bulk.append(speed[k].ravel()[order[:n99]].max())
    seconds_velocity = time.perf_counter() - t_vel

    displacement_ratio, outside = means_checks(means, grid, u_max, dt)
    return MixtureResult(
        density=density,
        means=means,
        weights=weights,
        P_t=float(P_final),
        P_t_piece_sum=float(P_pieces),
        P_t_initial=float(P_init),
        weight_sum_error=float(np.abs(weights.sum(axis=1) - 1.0).max()),
        min_weight=float(weights.min()),
        displacement_ratio=displacement_ratio,
        means_outside=outside,
        residual_l1=np.abs(R).sum(axis=(1, 2)) * grid.cell_area,
        residual_l1_cell=np.abs(R_cell).sum(axis=(1, 2)) * grid.cell_area,
        residual_max=float(np.abs(R).max()),
        velocity=rec.velocity,
        max_speed=float(speed.max()),
        max_speed_bulk=float(max(bulk)),
        fast_mass_fraction=fast,
        u_max=u_max,
        knot_every=int(knot_every),
        success=res.success,
        status=res.status,
        message=res.message,
        iterations=res.iterations,
        evaluations=prob.n_evaluations,
        seconds=time.perf_counter() - t_start,
        seconds_velocity=seconds_velocity,
        history=res.history,
    )
