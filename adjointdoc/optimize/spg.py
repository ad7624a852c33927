"""Spectral (Barzilai-Borwein) projected gradient on the speed disk or the box."""

from __future__ import annotations

import numpy as np

import adjointdoc.optimize.loop as loop
from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.controls import check_kind, project
from adjointdoc.optimize.result import CONVERGED, OptimizeResult
from adjointdoc.optimize.strategies import Checkpointing, LineSearch

__all__ = ["projected_gradient"]


def projected_gradient(J: ReducedFunctional, u0: np.ndarray, *, u_max: float | None = None,
                       kind: str = "disk", maxiter: int = 200, rtol: float = 1e-6,
                       atol: float = 0.0, ftol: float = 0.0, window: int = 10,
                       reference_residual: float | None = None, callback=None,
                       checkpointing: Checkpointing | None = None,
                    line_search: LineSearch | None = None) -> OptimizeResult:
    """Spectral projected gradient on ``|u| <= u_max``.

    Parameters
    ----------
    J : ReducedFunctional
    u0 : ndarray, shape (K, 2, ny, nx)
        Start (ignored when resuming).
    u_max : float, optional
        Speed bound; default ``J.problem.speed_bound``.
    kind : {"disk", "box"}
    rtol, atol, ftol, window, reference_residual
        Stopping tests, as for :func:`projected_lbfgs`.
    checkpointing : Checkpointing, optional
        The checkpoint file, its period and the checkpoint to resume from
        (:class:`~adjointdoc.optimize.strategies.Checkpointing`); the checkpoint
        holds the control, the history and the BB step, so a resumed run takes
        exactly the iterates of an uninterrupted one. Default: none.
    line_search : LineSearch, optional
        Armijo constant and halvings (default ``LineSearch(max_halvings=40)``).

    Raises
    ------
    NumericalError
        If a sweep or J is NaN/inf; the message names the iteration and
        ``err.last_good`` holds ``{"u", "iteration", "J", "history"}``.

    Notes
    -----
    The step works in the L2 metric: ``u+ = P(u - alpha g)`` with the L2 gradient
    ``g``. ``alpha`` starts from the Barzilai–Borwein value
    ``<s, s> / <s, y>`` and is halved until the Armijo condition
    ``J(u+) <= J(u) + c <dJ, u+ - u>`` holds (``c = line_search.armijo``).
    After ``line_search.max_halvings`` halvings the run
    stops with status ``"line_search_failed"``.

    With a land mask on the problem the controls of land cells stay zero (the
    projection is onto ``{0}`` there).
    """
    method = "projected_gradient"
    u_max, maxiter = loop.check_run_args(J, u_max, maxiter)
    check_kind(kind)
    w = loop.l2_weight(J)
    rec, stop, run = loop.open_run(J, method, u_max, kind, callback, rtol, atol, ftol, window,
                                   reference_residual, checkpointing)
    ls = LineSearch(max_halvings=40) if line_search is None else line_search
    land = loop.land_of(J)
    start = 1
    with run.guard():
        if run.resume_from is not None:
            ck, u, Jv, d = loop.resume_run(run, J, stop)
            alpha = float(ck.state["alpha"])
            start = ck.iteration + 1
        else:
            u, Jv, d = loop.start_run(J, u0, u_max, kind, rec, stop)
            alpha = 1.0 / max(float(np.max(np.abs(d / w))), 1e-300) * 0.1 * u_max
        run.good(start - 1, u, Jv, alpha=alpha, reference=stop.reference)
        g = d / w
        for it in range(start, maxiter + 1):
            why = stop.reason()
            if why:
                return run.finish(rec.result(u, Jv, CONVERGED, why, method, stop.reference))
            for _ in range(ls.max_halvings):
                un = project(u - alpha * g, u_max, kind, land=land)
                Jn, _d = loop.evaluate(J, un, derivative=False)
                if Jn <= Jv + ls.armijo * float(np.sum(d * (un - u))):
                    break
                alpha *= 0.5
            else:
                return loop.line_search_failed(run, rec, stop, u, Jv, it, ls.max_halvings,
                                               method)
            Jn, dn = loop.evaluate(J, un)
            s = un - u
            y = (dn - d) / w
            sy, ss = w * float(np.sum(s * y)), w * float(np.sum(s * s))
            step = float(np.sqrt(ss))
            alpha = ss / sy if sy > 0 else 2 * alpha
            u, Jv, d, g = un, Jn, dn, dn / w
            rec(u, Jv, d, step, gradient=g)
            run.good(it, u, Jv, alpha=alpha, reference=stop.reference)
    return loop.finish_run(run, rec, stop, u, Jv, maxiter, method)
