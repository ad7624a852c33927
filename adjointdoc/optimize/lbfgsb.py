"""scipy's L-BFGS-B on the component box: an explicit, warned opt-in (not admissible)."""

from __future__ import annotations

import warnings

import numpy as np
from scipy.optimize import Bounds
from scipy.optimize import minimize as sp_minimize

import adjointdoc.optimize.loop as loop
from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.optimize.result import CONVERGED, LINE_SEARCH, MAXITER, OptimizeResult
from adjointdoc.optimize.strategies import Checkpointing

__all__ = ["lbfgsb"]


def lbfgsb(J: ReducedFunctional, u0: np.ndarray, *, u_max: float | None = None,
           maxiter: int = 200, rtol: float = 1e-6, atol: float = 0.0, ftol: float = 0.0,
           window: int = 10, reference_residual: float | None = None, m: int = 10,
           callback=None, checkpointing: Checkpointing | None = None) -> OptimizeResult:
    """L-BFGS-B (scipy) on the box ``|u_x|, |u_y| <= u_max`` — an explicit opt-in.

    The box contains the speed disk but is *not* admissible: a control at its
    corner moves mass at ``sqrt(2) u_max``, faster than the vehicles can go.
    Calling this optimiser warns; use :func:`projected_lbfgs` for the disk.

    Parameters
    ----------
    rtol, atol, ftol, window, reference_residual
        Stopping tests, as for :func:`projected_lbfgs` (with the box residual).
    checkpointing : Checkpointing, optional
        As for :func:`projected_gradient`. ``maxiter`` counts the iterations
        before the checkpoint too.

    Notes
    -----
    The bounds are passed to scipy as arrays (``scipy.optimize.Bounds``).
    Resuming restarts L-BFGS-B from the checkpoint's control with an empty
    curvature memory, so the resumed iterates differ from an uninterrupted run;
    both reach the same optimum within the stopping tolerance. With a land mask
    on the problem the bounds of land controls are ``[0, 0]``. If scipy stops
    before ``maxiter`` without a stopping test passing (its line search
    failed), the status is ``"line_search_failed"``, never ``"converged"``.
    """

    warnings.warn(
        "lbfgsb bounds each component, |u_x|, |u_y| <= u_max: the box lets the density move "
        "at sqrt(2) u_max, faster than the vehicles; its result is not admissible for the "
        "speed disk. Use projected_lbfgs (the default) for |u| <= u_max.",
        UserWarning, stacklevel=2,
    )
    method = "lbfgsb"
    u_max, maxiter = loop.check_run_args(J, u_max, maxiter)
    shape = J.shape
    rec, stop, run = loop.open_run(J, method, u_max, "box", callback, rtol, atol, ftol, window,
                                   reference_residual, checkpointing)
    w = loop.l2_weight(J)

    class _Done(Exception):
        pass

    with run.guard():
        if run.resume_from is not None:
            ck, u0, J0, d0 = loop.resume_run(run, J, stop)
            done = ck.iteration
        else:
            u0, J0, d0 = loop.start_run(J, u0, u_max, "box", rec, stop)
            done = 0
        run.good(done, u0.copy(), J0, reference=stop.reference)
        state = {"u": u0.copy(), "J": J0, "d": d0, "it": done, "why": None}

        def fun(x):
            u = x.reshape(shape)
            Jv, d = loop.evaluate(J, u)
            state["last"] = (u.copy(), Jv, d)
            return Jv, d.ravel()

        def cb(x):
            state["it"] += 1
            u, Jv, d = state["last"]
            if not np.array_equal(u.ravel(), x):
                u = x.reshape(shape).copy()
                Jv, d = loop.evaluate(J, u)
            step = float(np.sqrt(w * np.sum((u - state["u"]) ** 2)))
            state.update(u=u, J=Jv, d=d)
            rec(u, Jv, d, step)
            run.good(state["it"], u, Jv, reference=stop.reference)
            state["why"] = stop.reason()
            if state["why"]:
                raise _Done

        why = stop.reason()
        if why:
            return run.finish(rec.result(u0, J0, CONVERGED, why, method, stop.reference))
        remaining = maxiter - done
        if remaining <= 0:
            return run.finish(rec.result(u0, J0, MAXITER, f"stopped after {maxiter} iterations",
                                         method, stop.reference))
        n = int(np.prod(shape))
        lower, upper = np.full(shape, -u_max), np.full(shape, u_max)
        land = loop.land_of(J)
        if land is not None:  # land controls are fixed at zero
            lower[:, :, land] = 0.0
            upper[:, :, land] = 0.0
        bounds = Bounds(lower.reshape(n), upper.reshape(n))
        status, message = MAXITER, ""
        try:
            res = sp_minimize(fun, u0.ravel(), jac=True, method="L-BFGS-B", bounds=bounds,
                              callback=cb, options={"maxiter": remaining, "maxcor": m,
                                                    "ftol": 0.0, "gtol": 0.0, "maxls": 40})
            message = str(res.message)
            status = MAXITER if res.nit >= remaining else LINE_SEARCH
        except _Done:
            status, message = CONVERGED, state["why"]
    return run.finish(rec.result(state["u"], state["J"], status, message, method,
                                 stop.reference))
