"""The joint optimum of the deployment and the motion: maximise P_t over phi0 and u.

:func:`solve_adjoint_doc` optimises the control ``u`` for a given initial
density. Here the initial density ``phi0`` is a variable too: the sensors are
first placed at N points drawn from an optimised density, then move under the
optimised control (the second possibility the paper names at the end of its
Section VI). The static optimum (``u = 0``) and DOC from the static optimum are
feasible points of this problem, so its optimum scores at least as well as both.

The derivative in ``phi0`` is the discrete costate at ``t = 0``, from the same
backward sweep as the derivative in ``u``
(:meth:`~adjointdoc.adjoint.ReducedFunctional.value_and_derivatives`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from adjointdoc.checkpoint import Checkpoint, rng_state, save_checkpoint
from adjointdoc.controls import project, prolong, restrict, zero_on_land
from adjointdoc.detection import TargetModel
from adjointdoc.doc import (
    DOC_TOLERANCE,
    continuation_grids,
    doc_functional,
    resumed_level,
    solve_static_optimum,
)
from adjointdoc.errors import NumericalError, ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.interrupts import clear_stop, stop_requested
from adjointdoc.optimize import Checkpointing, LineSearch, OptimizeResult
from adjointdoc.optimize.lbfgs import DENSITY_SHIFT
from adjointdoc.scenario import Scenario

__all__ = ["JOINT_METHOD", "JointResult", "frank_wolfe_gap", "solve_joint_optimum"]

#: the method name in a joint solve's checkpoints and results
JOINT_METHOD = "joint"
#: a start whose first-order change over the feasible set is this many units in the
#: last place of J (or less) cannot be improved in double precision
STATIONARY_ULPS = 4.0


@dataclass
class JointResult(OptimizeResult):
    """The joint optimum of a deployment and a control: an
    :class:`~adjointdoc.optimize.OptimizeResult` (method ``"joint"``) and the deployment.

    Attributes
    ----------
    phi0 : ndarray, shape (ny, nx)
        The optimised initial density (unit mass, >= 0, zero off the mask).

    Notes
    -----
    ``u`` is the optimised control, in the speed disk, and ``J`` is ``-P_t +
    effort`` at ``(phi0, u)``. The history's ``residual`` (so :attr:`residual`)
    is the Frank-Wolfe gap (:func:`frank_wolfe_gap`), and
    :attr:`reference_residual` the gap at the start of the coarsest level. The
    history holds the finest level's iterations; ``levels`` has ``nx``, ``ny``,
    ``J``, ``iterations``, ``status``, ``seconds`` and ``residual`` per level.
    """

    phi0: np.ndarray | None = None


def frank_wolfe_gap(dphi0: np.ndarray, phi0: np.ndarray, du: np.ndarray, u: np.ndarray,
                    u_max: float, cell_area: float, mask: np.ndarray | None = None) -> float:
    """The largest first-order decrease of J over the feasible set, from ``(phi0, u)``.

    Parameters
    ----------
    dphi0 : ndarray, shape (ny, nx)
        Euclidean dJ/dphi0.
    phi0 : ndarray, shape (ny, nx)
    du : ndarray, shape (K, 2, ny, nx)
        Euclidean dJ/du.
    u : ndarray, shape (K, 2, ny, nx)
    u_max, cell_area : float
    mask : ndarray of bool, optional

    Returns
    -------
    float
        ``max over (psi, v) of <dJ, (phi0, u) - (psi, v)>``, >= 0; zero exactly at
        a stationary point.

    Notes
    -----
    Both sets are convex and the maximum separates: over the unit-mass densities
    it is attained at a point mass ``e_i / dA`` in the cell of least ``dphi0``,
    ``<dphi0, phi0> - min_i dphi0_i / dA``; over the speed disk, at ``v = -u_max
    du / |du|`` per cell, ``<du, u> + u_max sum |du|``. Both terms are integrals
    of the costate and the control's gradient, so the gap does not depend on
    the mesh.
    """
    keep = slice(None) if mask is None else np.asarray(mask, bool)
    gap_phi = float(np.sum(dphi0 * phi0) - np.min(dphi0[keep]) / cell_area)
    gap_u = float(np.sum(du * u) + u_max * np.sum(np.sqrt(np.sum(du * du, axis=1))))
    return max(gap_phi, 0.0) + max(gap_u, 0.0)


def _level_mask(mask: np.ndarray | None, fine: Grid, grid: Grid) -> np.ndarray | None:
    """The mask on a continuation level: cells at least half inside the fine mask."""
    if mask is None:
        return None
    frac = restrict(mask.astype(float), fine, grid)
    keep = frac >= 0.5
    if not keep.any():
        keep = frac >= frac.max()
    return keep


def _check_mask(mask, grid: Grid) -> np.ndarray | None:
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.shape != grid.shape or m.dtype != bool:
        raise ShapeError(f"mask has shape {m.shape} and dtype {m.dtype}; it must be a bool "
                         f"array of the grid's (ny, nx) = {grid.shape} (True: mass allowed)")
    if not m.any():
        raise ValidationError("mask allows no cell; set True where sensors may be deployed")
    return m


def _logits(phi: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """Logits whose softmax is ``phi`` (up to a floor of 1e-12 of its peak); 0 off the mask."""
    theta = np.log(np.maximum(phi, 1e-300 + 1e-12 * phi.max()))
    if mask is not None:
        theta[~mask] = 0.0
    return theta


class _Level:
    """One level's spectral projected gradient over the logits of phi0 and the control u."""

    def __init__(self, J, mask, u_max, rtol, ftol, window, reference, callback, ck, every,
                 scenario, line_search):
        self.J, self.mask, self.u_max = J, mask, u_max
        self.rtol, self.ftol, self.window = rtol, ftol, window
        self.reference, self.callback = reference, callback
        self.path, self.every, self.scenario = ck, every, scenario
        self.ls = line_search
        self.dA = J.problem.grid.cell_area
        self.w_u = J.problem.l2_weight
        self.history: dict[str, list] = {"objective": [], "residual": [], "step": []}

    def density(self, theta: np.ndarray) -> np.ndarray:
        e = np.exp(theta - theta.max() if self.mask is None else theta - theta[self.mask].max())
        if self.mask is not None:
            e[~self.mask] = 0.0
        return e / (e.sum() * self.dA)

    def evaluate(self, theta, u):
        phi = self.density(theta)
        self.J.set_initial(phi)
        Jv, du, dphi = self.J.value_and_derivatives(u, keep_state=True)
        # d phi_j / d theta_i = phi_i (delta_ij - phi_j dA): the softmax's chain rule
        dtheta = phi * (dphi - np.sum(dphi * phi) * self.dA)
        # the control moves mass through the flux phi u, so dJ/du scales with the density:
        # the step divides by it (the projected L-BFGS's start matrix, shifted by
        # DENSITY_SHIFT of the mean); a per-cell scalar commutes with the disk projection
        path = self.J.state(u)[:-1]
        scale = 1.0 / (path + DENSITY_SHIFT * path.mean(axis=(1, 2), keepdims=True))
        self.scale = (scale / scale.mean())[:, None]
        return Jv, du.copy(), dphi, dtheta, phi

    def save(self, reason, it, theta, u, Jv, alphas):
        if self.path is None:
            return
        save_checkpoint(self.path, Checkpoint(
            control=u, iteration=it, method=JOINT_METHOD, J=Jv,
            history={k: list(v[: it + 1]) for k, v in self.history.items()},
            scenario=self.scenario, rng_state=rng_state(None),
            state={"alpha_theta": alphas[0], "alpha_u": alphas[1],
                   "reference": self.reference},
            arrays={"theta": theta, "phi0": self.density(theta)}, reason=reason))

    def record(self, Jv, gap, step):
        self.history["objective"].append(float(Jv))
        self.history["residual"].append(float(gap))
        self.history["step"].append(float(step))

    def why_stop(self, gap: float) -> str:
        if gap <= self.rtol * self.reference:
            return (f"the Frank-Wolfe gap {gap:.3g} fell to rtol {self.rtol:g} of the "
                    f"start's {self.reference:.3g}")
        h = self.history["objective"]
        if len(h) > self.window and \
                min(h[:-self.window]) - min(h) <= self.ftol * abs(min(h)):
            return (f"J improved by at most ftol {self.ftol:g} (relative) over the last "
                    f"{self.window} iterations")
        return ""

    def run(self, theta, u, start_it, maxiter, alphas=None):
        if self.mask is not None:
            theta = np.where(self.mask, theta, 0.0)
        Jv, du, dphi, dth, phi = self.evaluate(theta, u)
        gap = frank_wolfe_gap(dphi, phi, du, u, self.u_max, self.dA, self.mask)
        g_u = du / self.w_u
        if alphas is None:
            # first steps: the density changes by at most a factor e^0.5 in a cell, the
            # control by at most a tenth of the speed bound
            alphas = (0.5 / max(float(np.max(np.abs(dth))), 1e-300),
                      0.1 * self.u_max / max(float(np.max(np.abs(g_u))), 1e-300))
        a_th, a_u = alphas
        if start_it == 0:
            if self.reference is None:
                self.reference = gap
            self.record(Jv, gap, 0.0)
            if gap <= STATIONARY_ULPS * np.spacing(abs(Jv)):
                return (theta, u, Jv, gap, 0, "converged",
                        "the start is already stationary: its Frank-Wolfe gap is at round-off "
                        "of J", alphas)
        last = (start_it, theta, u, Jv)
        try:
            for it in range(start_it + 1, maxiter + 1):
                why = self.why_stop(gap)
                if why:
                    return theta, u, Jv, gap, it - 1, "converged", why, (a_th, a_u)
                # each trial is evaluated with its derivatives: most first trials are
                # accepted, and the accepted one needs them
                t, scale = 1.0, self.scale
                for _ in range(self.ls.max_halvings):
                    th_n = theta - t * a_th * dth
                    u_n = project(u - t * a_u * scale * g_u, self.u_max)
                    Jn, du_n, dphi_n, dth_n, phi_n = self.evaluate(th_n, u_n)
                    decrease = float(np.sum(dth * (th_n - theta)) + np.sum(du * (u_n - u)))
                    if Jn <= Jv + self.ls.armijo * decrease:
                        break
                    t *= 0.5
                else:
                    return (theta, u, Jv, gap, it - 1, "line_search_failed",
                            f"iteration {it}: the line search could not decrease J in "
                            f"{self.ls.max_halvings} halvings of the step", (a_th, a_u))
                s_th, s_u = th_n - theta, u_n - u
                y_th, y_u = dth_n - dth, du_n / self.w_u - g_u
                ss, sy = float(np.sum(s_th * s_th)), float(np.sum(s_th * y_th))
                if ss > 0:
                    a_th = ss / sy if sy > 0 else 2.0 * a_th
                ss, sy = float(np.sum(s_u * s_u / self.scale)), float(np.sum(s_u * y_u))
                if ss > 0:  # the BB step in the metric of the scaling
                    a_u = ss / sy if sy > 0 else 2.0 * a_u
                step = float(np.sqrt(np.sum((phi_n - phi) ** 2) * self.dA
                                     + np.sum(s_u**2) * self.w_u))
                theta, u, Jv, du, dphi, dth, phi = th_n, u_n, Jn, du_n, dphi_n, dth_n, phi_n
                g_u = du / self.w_u
                gap = frank_wolfe_gap(dphi, phi, du, u, self.u_max, self.dA, self.mask)
                self.record(Jv, gap, step)
                last = (it, theta, u, Jv)
                if self.callback is not None:
                    self.callback(it, u, Jv, gap)
                if it % self.every == 0:
                    self.save("periodic", it, theta, u, Jv, (a_th, a_u))
                if stop_requested():
                    clear_stop()
                    raise KeyboardInterrupt
        except KeyboardInterrupt:
            self.save("interrupted", *last, (a_th, a_u))
            raise
        except NumericalError as e:
            self.save("numerical_error", *last, (a_th, a_u))
            raise NumericalError(f"{JOINT_METHOD} iteration {last[0] + 1}: {e}; the last "
                                 f"good iterate is iteration {last[0]}") from None
        why = self.why_stop(gap)
        if why:
            return theta, u, Jv, gap, maxiter, "converged", why, (a_th, a_u)
        return (theta, u, Jv, gap, maxiter, "max_iterations",
                f"stopped at maxiter {maxiter} before a stopping test passed", (a_th, a_u))


def solve_joint_optimum(scenario: Scenario, *, model: TargetModel | None = None,
                        phi0: np.ndarray | None = None, u0: np.ndarray | None = None,
                        mask: np.ndarray | None = None, maxiter: int = 300,
                        levels: int | None = None, ftol: float | None = None,
                        window: int | None = None, rtol: float | None = None,
                        workers: int | None = None, callback=None, on_level=None,
                        checkpointing: Checkpointing | None = None,
                        line_search: LineSearch | None = None):
    """Maximise P_t over the initial density and the control together, coarse to fine.

    Parameters
    ----------
    scenario : Scenario
    model : TargetModel, optional
        Default ``TargetModel.from_scenario(scenario)``.
    phi0 : ndarray, shape (ny, nx), optional
        Start density on the scenario grid (unit mass, >= 0); each level starts
        from its cell averages. Default: the static optimum
        (:func:`~adjointdoc.doc.solve_static_optimum`; within the mask, when given).
    u0 : ndarray, optional
        Start control on the *coarsest* grid (default zero).
    mask : ndarray of bool, shape (ny, nx), optional
        The deployment region: cells that may hold mass at ``t = 0``.
    maxiter : int
        Iterations per level.
    levels : int, optional
        Continuation grids, as for :func:`~adjointdoc.doc.solve_adjoint_doc`.
    ftol, window, rtol : optional
        Converged when the best J improved by at most ``ftol`` (relative) over
        the last ``window`` iterations, or the Frank-Wolfe gap fell to ``rtol``
        of the coarsest level's start (default :data:`~adjointdoc.doc.DOC_TOLERANCE`).
    workers : int, optional
        Threads of the P_t transforms.
    callback : callable, optional
        ``callback(iteration, u, J, gap)``; ``u.shape`` tells the level.
    on_level : callable, optional
        ``on_level(index, n_levels, functional)`` before each level.
    checkpointing : Checkpointing, optional
        Checkpoint file (method ``"joint"``: the control, ``phi0`` among its
        arrays, the step sizes) and the checkpoint to resume from; a resumed
        solve takes exactly the iterates of an uninterrupted one.
    line_search : LineSearch, optional

    Returns
    -------
    result : JointResult
    functional : ReducedFunctional
        Of the scenario grid, with ``phi0`` set to the optimum: ``functional.state(result.u)``
        is the density path.

    Notes
    -----
    The density is the softmax of free logits, ``phi0 = e^theta / (dA sum
    e^theta)`` (zero off the mask), so it keeps unit mass and stays positive: a
    density with exact zeros would put the MUSCL limiters at their kinks over
    whole regions. The iteration is a spectral projected gradient over
    ``(theta, u)``: ``dJ/dtheta = phi0 (dJ/dphi0 - <dJ/dphi0, phi0> dA)``; the
    control step is divided by the density path (shifted by
    :data:`~adjointdoc.optimize.lbfgs.DENSITY_SHIFT` of its mean), as the
    projected L-BFGS scales its start matrix, and projected onto the disk. Each
    block keeps its own Barzilai-Borwein step, and one Armijo backtracking on the
    joint step makes J decrease at every iteration: a solve started from a
    feasible point ends at least as well as that point.
    """
    model = TargetModel.from_scenario(scenario) if model is None else model
    tol = dict(DOC_TOLERANCE)
    for k, v in (("rtol", rtol), ("ftol", ftol), ("window", window)):
        if v is not None:
            tol[k] = v
    fine = scenario.grid
    mask = _check_mask(mask, fine)
    if phi0 is not None:
        phi0 = doc_functional(scenario, model=model).problem.check_density(phi0, "phi0")
        if mask is not None and np.any(phi0[~mask] > 0):
            raise ValidationError("phi0 has mass outside the mask; start from a density that "
                                  "is zero where the mask is False")
    ck = Checkpointing() if checkpointing is None else checkpointing
    ls = LineSearch() if line_search is None else line_search
    grids = continuation_grids(scenario, levels)
    first, resume = 0, None
    if ck.resume is not None:
        resume, first = resumed_level(ck.resume, grids)
        if resume.method != JOINT_METHOD or "theta" not in resume.arrays:
            raise ValidationError(
                f"the checkpoint was written by {resume.method!r}, not by a joint solve; "
                f"resume it with its own method, or start again"
            )
    t0 = time.perf_counter()
    if phi0 is None and resume is None:
        # the static optimum (zero control keeps it still): a feasible start, so the
        # joint optimum scores at least its P_t
        phi0 = solve_static_optimum(scenario, model=model, levels=levels,
                                    workers=workers).density
        if mask is not None:
            phi0 = np.where(mask, phi0, 0.0)
            phi0 /= fine.integrate(phi0)
    records: list[dict] = []
    reference = None if resume is None else resume.state.get("reference")
    phi = u = prev = None
    for i, (nx, ny) in enumerate(grids):
        if i < first:
            continue
        sc = scenario.replace(nx=nx, ny=ny)
        g = sc.grid
        m = _level_mask(mask, fine, g)
        J = doc_functional(sc, model=model, workers=workers)
        land = J.problem.land
        if land is not None:  # sensors are deployed at sea only
            m = ~land if m is None else (m & ~land)
            if not m.any():
                raise ValidationError(f"the mask allows no water cell on the {nx} x {ny} "
                                      "grid; allow cells at sea")
        if i == first and resume is not None:
            theta, u = resume.arrays["theta"], resume.control
        elif i == first:
            start = restrict(phi0, fine, g)
            theta = _logits(start, m)
            u = J.problem.zero_control() if u0 is None else zero_on_land(
                J.problem.check_control(u0, "u0"), land)
        else:
            theta = _logits(np.maximum(prolong(phi, prev, g), 0.0), m)
            u = project(prolong(u, prev, g, land=land), sc.u_max_kmh, land=land)
        if on_level is not None:
            on_level(i, len(grids), J)
        level = _Level(J, m, sc.u_max_kmh, tol["rtol"], tol["ftol"], tol["window"], reference,
                       callback, ck.path, ck.every, sc.to_dict(), ls)
        t = time.perf_counter()
        if i == first and resume is not None:
            level.history = {k: list(v) for k, v in resume.history.items()
                             if k in level.history}
            alphas = (float(resume.state["alpha_theta"]), float(resume.state["alpha_u"]))
            out = level.run(theta, u, resume.iteration, maxiter, alphas)
        else:
            out = level.run(theta, u, 0, maxiter)
        theta, u, Jv, gap, n, status, message = out[:7]
        phi = level.density(theta)
        reference = level.reference
        level.save("final", n, theta, u, Jv, out[7])
        records.append({"nx": nx, "ny": ny, "J": Jv, "iterations": n, "status": status,
                        "seconds": time.perf_counter() - t, "residual": gap})
        prev = g
    J.set_initial(phi)
    result = JointResult(u=u, J=float(Jv), status=status, message=message,
                         method=JOINT_METHOD, history=level.history,
                         reference_residual=float(reference), levels=records,
                         seconds=time.perf_counter() - t0, phi0=phi)
    return result, J

