"""The forward-backward sweep: the control from the control condition dH/du = 0 (17)."""

from __future__ import annotations

import contextlib

import numpy as np

import adjointdoc.optimize.loop as loop
from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.controls import project
from adjointdoc.errors import ValidationError, check_count
from adjointdoc.objectives import ControlEffort, WeightedSum
from adjointdoc.optimize.result import CONVERGED, LINE_SEARCH, OptimizeResult
from adjointdoc.optimize.strategies import Checkpointing, LineSearch

__all__ = ["fbsm"]


def _effort_weight(objective) -> float:
    terms = objective.terms if isinstance(objective, WeightedSum) else [(1.0, objective)]
    eps = sum(w * t.eps for w, t in terms if isinstance(t, ControlEffort))
    return float(eps)


def fbsm(J: ReducedFunctional, u0: np.ndarray, *, eps: float | None = None,
         u_max: float | None = None, maxiter: int = 200, rtol: float = 1e-6,
         atol: float = 0.0, ftol: float = 0.0, window: int = 10,
         reference_residual: float | None = None, memory: int = 5, callback=None,
         checkpointing: Checkpointing | None = None,
         line_search: LineSearch | None = None) -> OptimizeResult:
    """Forward–backward sweep: forward state, backward costate, control from dH/du = 0.

    Parameters
    ----------
    J : ReducedFunctional
        Its objective must contain a :class:`ControlEffort` term ``(eps/2) phi |u|^2``
        (or pass ``eps``), so that the Hamiltonian is strictly convex in ``u``.
    memory : int
        Sweeps kept by the Anderson acceleration (0 turns it off).
    rtol, atol, ftol, window, reference_residual
        Stopping tests, as for :func:`projected_lbfgs`.
    checkpointing : Checkpointing, optional
        As for :func:`projected_gradient`; the checkpoint also holds the
        proximal step and the Anderson memory, so a resumed sweep takes exactly
        the iterates of an uninterrupted one.
    line_search : LineSearch, optional
        Armijo constant and halvings of the relaxation (default ``LineSearch()``).

    Notes
    -----
    One sweep solves the state forward, the exact discrete costate backward
    (together they give the reduced gradient ``g = dH/du``, the L2 gradient),
    and updates the control by minimising, in every cell and interval, the
    Hamiltonian augmented by a proximal term (the sequential quadratic
    Hamiltonian update):

        v = argmin_{|v| <= u_max} <g, v - u> + (1 / (2 alpha) + eps phi / 2) |v - u|^2
          = P( u - g / (1 / alpha + eps phi) ),

    where ``eps phi`` is the exact curvature of the effort term and
    ``1 / alpha`` the proximal weight. As ``alpha -> inf`` this is the
    pointwise argmin of H, ``P(-grad(lambda) / eps)``, of the continuous
    condition (17); a finite ``alpha`` keeps the update within the region where
    the linearised costate is valid. ``alpha`` follows the Barzilai–Borwein
    estimate ``<s, s> / <s, y>`` of the Hamiltonian's curvature along the last
    change.

    The fixed point ``u = v(u)`` is exactly the first-order condition of the
    discrete problem on the disk, the optimum the quasi-Newton solver finds.
    The sequence of sweeps is accelerated by Anderson mixing (type II, the last
    ``memory`` residuals ``f = v - u``): the extrapolated control is accepted
    when it decreases J by at least ``c <g, u - v>`` (``c = line_search.armijo``);
    otherwise the plain
    update ``u + omega (v - u)`` is taken, omega halved from 1 until the
    Armijo test on J passes, and the Anderson memory is cleared. The memory is
    also cleared when alpha changes by more than a factor 2 (the map changed).

    With a land mask on the problem the controls of land cells stay zero: the
    update's projection is onto ``{0}`` there, and so is its residual ``f``.
    """
    method = "fbsm"
    eps = _effort_weight(J.objective) if eps is None else float(eps)
    if not eps > 0:
        raise ValidationError(
            "FBSM needs a control-effort term (eps/2) phi |u|^2 with eps > 0 in the "
            "objective, so that dH/du = 0 has a pointwise solution; add ControlEffort(eps) "
            "(the scenario key control_effort) or use projected_lbfgs"
        )
    u_max, maxiter = loop.check_run_args(J, u_max, maxiter)
    check_count("memory", memory, "sweeps kept")
    w = loop.l2_weight(J)
    rec, stop, run = loop.open_run(J, method, u_max, "disk", callback, rtol, atol, ftol, window,
                                   reference_residual, checkpointing)
    ls = LineSearch() if line_search is None else line_search
    land = loop.land_of(J)
    U: list[np.ndarray] = []  # past controls and their sweep residuals
    F: list[np.ndarray] = []

    def curvature(u):
        return eps * J.state(u)[:-1, None]

    def sweep(u, g, alpha):
        return project(u - g / (1.0 / alpha + curvature(u)), u_max, land=land) - u

    def keep(it, u, Jv, alpha):
        arrays = {f"u{i}": a for i, a in enumerate(U)} | {f"f{i}": a for i, a in enumerate(F)}
        run.good(it, u, Jv, arrays=arrays, alpha=alpha, reference=stop.reference, kept=len(U))

    with run.guard():
        if run.resume_from is not None:
            ck, u, Jv, d = loop.resume_run(run, J, stop)
            alpha = float(ck.state["alpha"])
            U = [np.asarray(ck.arrays[f"u{i}"]) for i in range(int(ck.state["kept"]))]
            F = [np.asarray(ck.arrays[f"f{i}"]) for i in range(int(ck.state["kept"]))]
            start = ck.iteration + 1
        else:
            u, Jv, d = loop.start_run(J, u0, u_max, "disk", rec, stop)
            # the first sweep moves the control by at most 0.1 u_max
            alpha = 0.1 * u_max / max(float(np.max(np.abs(d / w))), 1e-300)
            start = 1
        keep(start - 1, u, Jv, alpha)
        g = d / w
        f = sweep(u, g, alpha)
        for it in range(start, maxiter + 1):
            why = stop.reason()
            if why:
                return run.finish(rec.result(u, Jv, CONVERGED, why, method, stop.reference))
            accepted = False
            if U and memory > 0:
                dU = np.stack([b - a for a, b in zip(U, U[1:] + [u], strict=True)])
                dF = np.stack([b - a for a, b in zip(F, F[1:] + [f], strict=True)])
                A = dF.reshape(len(dF), -1)
                G = A @ A.T
                trace = float(np.trace(G))
                # residual differences whose squares vanish in double precision (a
                # gradient near zero) give a zero Gram matrix: no extrapolation then
                gam = None
                if trace > 0 and np.isfinite(trace):
                    G += 1e-10 * trace * np.eye(len(G))
                    with contextlib.suppress(np.linalg.LinAlgError):
                        gam = np.linalg.solve(G, A @ f.ravel())
                if gam is not None and np.all(np.isfinite(gam)):
                    cand = project(u + f - np.tensordot(gam, dU + dF, axes=1), u_max,
                                   land=land)
                    # keep the densities: the next sweep's curvature eps phi needs them
                    Jn, dn = loop.evaluate(J, cand, keep_state=True)
                    if Jn <= Jv + ls.armijo * loop.l2_dot(w, g, f):
                        un, accepted = cand, True
            if not accepted:
                U.clear()
                F.clear()
                omega = 1.0
                for _ in range(ls.max_halvings):
                    un = u + omega * f
                    Jn, dn = loop.evaluate(J, un, keep_state=True)
                    if Jn <= Jv + ls.armijo * omega * loop.l2_dot(w, g, f):
                        break
                    omega *= 0.5
                else:
                    return run.finish(rec.result(
                        u, Jv, LINE_SEARCH, f"iteration {it}: no relaxation of the sweep "
                        f"update decreased J", method, stop.reference))
            U.append(u)
            F.append(f)
            if len(U) > memory:
                U.pop(0)
                F.pop(0)
            s, y = un - u, (dn - d) / w
            sy, ss = loop.l2_dot(w, s, y), loop.l2_dot(w, s, s)
            if sy > 0:
                a_new = ss / sy
                if not alpha / 2 <= a_new <= 2 * alpha:
                    U.clear()
                    F.clear()
                alpha = a_new
            step = np.sqrt(ss)
            u, Jv, d, g = un, Jn, dn, dn / w
            f = sweep(u, g, alpha)
            rec(u, Jv, d, step, gradient=g)
            keep(it, u, Jv, alpha)
    return loop.finish_run(run, rec, stop, u, Jv, maxiter, method)
