"""Optimisers of the reduced functional J(u).

* :func:`fbsm` — forward–backward sweep: the control update is the pointwise
  argmin of the corrected Hamiltonian (17), ``u = P(-grad(lambda) / eps)``, relaxed,
  with an Armijo safeguard on J.
* :func:`lbfgsb` — scipy's L-BFGS-B with the box ``|u_x|, |u_y| <= u_max``.
* :func:`projected_gradient` — spectral (Barzilai–Borwein) projected gradient on
  the disk ``|u| <= u_max`` with an Armijo line search.

Each records, per iteration, J, the projected optimality residual and the step,
and returns an :class:`OptimizeResult` whose ``status`` says honestly how it
stopped. ``result.to_dataset()`` writes the history into the solution Dataset.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from adjointdoc.adjoint import ReducedFunctional, backward_sweep
from adjointdoc.errors import NumericalError, ValidationError
from adjointdoc.objectives import ControlEffort, WeightedSum
from adjointdoc.verification import optimality_residual, project

__all__ = ["OptimizeResult", "fbsm", "lbfgsb", "projected_gradient", "minimize"]

CONVERGED = "converged"
MAXITER = "max_iterations"
LINE_SEARCH = "line_search_failed"
NUMERICAL = "numerical_error"


@dataclass
class OptimizeResult:
    """What an optimiser found, and how it stopped.

    Attributes
    ----------
    u : ndarray, shape (K, 2, ny, nx)
        Best control found (the last good iterate).
    J : float
    status : str
        ``"converged"``, ``"max_iterations"``, ``"line_search_failed"`` or
        ``"numerical_error"``. Only ``"converged"`` means the stopping test passed.
    message : str
    history : dict of lists
        ``objective``, ``residual``, ``step`` per iteration (iteration 0 is the start).
    """

    u: np.ndarray
    J: float
    status: str
    message: str
    method: str
    history: dict = field(default_factory=dict)
    n_forward: int = 0
    n_backward: int = 0
    seconds: float = 0.0

    @property
    def success(self) -> bool:
        return self.status == CONVERGED

    @property
    def n_iter(self) -> int:
        return max(0, len(self.history.get("objective", [])) - 1)

    @property
    def residual(self) -> float:
        r = self.history.get("residual", [])
        return float(r[-1]) if r else float("nan")

    def to_dataset(self, functional: ReducedFunctional, **attrs):
        """Solution Dataset with density, costate, control and the history."""
        from adjointdoc.io import solution_dataset

        phi = functional.state(self.u)
        lam = functional.costate(self.u)
        return solution_dataset(
            functional.problem, phi, self.u, costate=lam, history=self.history,
            method=self.method, status=self.status, objective_value=self.J,
            optimality_residual=self.residual, objective=functional.objective.describe(),
            **attrs,
        )


def _weight(J: ReducedFunctional) -> float:
    return J.problem.grid.cell_area * J.problem.interval


def _residual(J, u, d, u_max, kind):
    w = _weight(J)
    return optimality_residual(d / w, u, u_max, kind, weight=w)


class _Recorder:
    def __init__(self, J, u_max, kind, callback):
        self.J, self.u_max, self.kind, self.callback = J, u_max, kind, callback
        self.history = {"objective": [], "residual": [], "step": []}
        self.t0 = time.perf_counter()

    def __call__(self, u, Jv, d, step):
        r = _residual(self.J, u, d, self.u_max, self.kind)
        self.history["objective"].append(float(Jv))
        self.history["residual"].append(r)
        self.history["step"].append(float(step))
        if self.callback is not None:
            self.callback(len(self.history["objective"]) - 1, u, Jv, r)
        return r

    def result(self, u, Jv, status, message, method):
        return OptimizeResult(
            u=u, J=float(Jv), status=status, message=message, method=method,
            history=self.history, n_forward=self.J.n_forward, n_backward=self.J.n_backward,
            seconds=time.perf_counter() - self.t0,
        )


def projected_gradient(J: ReducedFunctional, u0: np.ndarray, *, u_max: float | None = None,
                       kind: str = "disk", maxiter: int = 200, rtol: float = 1e-6,
                       atol: float = 0.0, callback=None) -> OptimizeResult:
    """Spectral projected gradient on ``|u| <= u_max``.

    Parameters
    ----------
    J : ReducedFunctional
    u0 : ndarray, shape (K, 2, ny, nx)
    u_max : float, optional
        Speed bound; default ``J.problem.speed_bound``.
    kind : {"disk", "box"}
    rtol, atol : float
        Stop when the projected residual is below ``atol + rtol * residual_0``.

    Notes
    -----
    The step works in the L2 metric: ``u+ = P(u - alpha g)`` with the L2 gradient
    ``g``. ``alpha`` starts from the Barzilai–Borwein value
    ``<s, s> / <s, y>`` and is halved until the Armijo condition
    ``J(u+) <= J(u) + 1e-4 <dJ, u+ - u>`` holds.
    """
    u_max = J.problem.speed_bound if u_max is None else u_max
    w = _weight(J)
    rec = _Recorder(J, u_max, kind, callback)
    u = project(np.asarray(u0, dtype=float).copy(), u_max, kind)
    try:
        Jv, d = J.value_and_derivative(u)
    except NumericalError as e:
        raise NumericalError(f"iteration 0: {e}") from e
    r0 = rec(u, Jv, d, 0.0)
    tol = atol + rtol * r0
    g = d / w
    alpha = 1.0 / max(float(np.max(np.abs(g))), 1e-300) * 0.1 * u_max
    for it in range(1, maxiter + 1):
        if rec.history["residual"][-1] <= tol:
            return rec.result(u, Jv, CONVERGED, f"projected residual below {tol:.3g}",
                              "projected_gradient")
        for _ in range(40):
            un = project(u - alpha * g, u_max, kind)
            try:
                Jn = J.value(un)
            except NumericalError as e:
                raise NumericalError(f"iteration {it}: {e}") from e
            if np.isfinite(Jn) and Jn <= Jv + 1e-4 * float(np.sum(d * (un - u))):
                break
            alpha *= 0.5
        else:
            return rec.result(u, Jv, LINE_SEARCH,
                              f"iteration {it}: the line search could not decrease J",
                              "projected_gradient")
        try:
            Jn, dn = J.value_and_derivative(un)
        except NumericalError as e:
            raise NumericalError(f"iteration {it}: {e}") from e
        s = un - u
        y = (dn - d) / w
        sy = w * float(np.sum(s * y))
        step = float(np.sqrt(w * np.sum(s * s)))
        alpha = (w * float(np.sum(s * s)) / sy) if sy > 0 else 2 * alpha
        u, Jv, d, g = un, Jn, dn, dn / w
        rec(u, Jv, d, step)
    status = CONVERGED if rec.history["residual"][-1] <= tol else MAXITER
    return rec.result(u, Jv, status, f"stopped after {maxiter} iterations", "projected_gradient")


def lbfgsb(J: ReducedFunctional, u0: np.ndarray, *, u_max: float | None = None,
           maxiter: int = 200, rtol: float = 1e-6, atol: float = 0.0, m: int = 10,
           callback=None) -> OptimizeResult:
    """L-BFGS-B (scipy) on the box ``|u_x|, |u_y| <= u_max``.

    The box contains the speed disk; the CFL substeps are sized for the box, so
    every iterate is admissible for the transport solve. The result reports the
    box residual.
    """
    from scipy.optimize import minimize as sp_minimize

    u_max = J.problem.speed_bound if u_max is None else u_max
    shape = J.shape
    rec = _Recorder(J, u_max, "box", callback)
    w = _weight(J)
    u0 = np.clip(np.asarray(u0, dtype=float), -u_max, u_max)
    J0, d0 = J.value_and_derivative(u0)
    r0 = rec(u0, J0, d0, 0.0)
    tol = atol + rtol * r0
    state = {"u": u0.copy(), "J": J0, "d": d0, "it": 0, "best": (J0, u0.copy())}

    class _Stop(Exception):
        pass

    def fun(x):
        u = x.reshape(shape)
        try:
            Jv, d = J.value_and_derivative(u)
        except NumericalError as e:
            raise NumericalError(f"iteration {state['it'] + 1}: {e}") from e
        state["last"] = (u.copy(), Jv, d)
        if Jv < state["best"][0]:
            state["best"] = (Jv, u.copy())
        return Jv, d.ravel()

    def cb(x):
        state["it"] += 1
        u, Jv, d = state["last"]
        if not np.array_equal(u.ravel(), x):
            Jv, d = J.value_and_derivative(x.reshape(shape))
            u = x.reshape(shape).copy()
        step = float(np.sqrt(w * np.sum((u - state["u"]) ** 2)))
        state.update(u=u, J=Jv, d=d)
        r = rec(u, Jv, d, step)
        if r <= tol:
            raise _Stop

    bounds = [(-u_max, u_max)] * int(np.prod(shape))
    status, message = MAXITER, ""
    if r0 <= tol:
        return rec.result(u0, J0, CONVERGED, "initial point is stationary", "lbfgsb")
    try:
        res = sp_minimize(fun, u0.ravel(), jac=True, method="L-BFGS-B", bounds=bounds,
                          callback=cb, options={"maxiter": maxiter, "maxcor": m,
                                                "ftol": 0.0, "gtol": 0.0, "maxls": 40})
        message = str(res.message)
        if res.nit >= maxiter:
            status = MAXITER
        else:
            # scipy stopped for its own reason (e.g. the line search): be honest
            status = CONVERGED if rec.history["residual"][-1] <= tol else LINE_SEARCH
    except _Stop:
        status, message = CONVERGED, f"projected residual below {tol:.3g}"
    u, Jv = state["u"], state["J"]
    return rec.result(u, Jv, status, message, "lbfgsb")


def _effort_weight(objective) -> float:
    terms = objective.terms if isinstance(objective, WeightedSum) else [(1.0, objective)]
    eps = sum(w * t.eps for w, t in terms if isinstance(t, ControlEffort))
    return float(eps)


def costate_gradient(lam: np.ndarray, grid) -> np.ndarray:
    """Central-difference gradient of a costate field, (..., ny, nx) -> (..., 2, ny, nx).

    One-sided at the walls.
    """
    gy, gx = np.gradient(lam, grid.dy, grid.dx, axis=(-2, -1))
    return np.stack([gx, gy], axis=-3)


def fbsm(J: ReducedFunctional, u0: np.ndarray, *, eps: float | None = None,
         u_max: float | None = None, omega: float = 0.5, maxiter: int = 100,
         rtol: float = 1e-6, atol: float = 0.0, callback=None) -> OptimizeResult:
    """Forward–backward sweep with the pointwise Hamiltonian update.

    Parameters
    ----------
    J : ReducedFunctional
        Its objective must contain a :class:`ControlEffort` term ``(eps/2) phi |u|^2``
        (or pass ``eps``), so that ``H`` has a pointwise minimiser in ``u``.
    omega : float
        Initial relaxation in (0, 1]; it adapts (halved on a rise of J,
        grown by 1.5 after a success, capped at 1).

    Notes
    -----
    With ``H = (eps/2) phi |u|^2 + phi u . grad(lambda) + ...``, ``dH/du = 0``
    gives ``u* = -grad(lambda) / eps``, projected on ``|u| <= u_max``. The
    costate of interval k is taken at its end, ``lambda(t_{k+1})``, from the
    exact discrete sweep scaled by the cell area. The update
    ``u <- u + omega (u* - u)`` is accepted when J decreases (Armijo with
    ``c = 1e-4`` along ``u* - u``); otherwise omega is halved.
    """
    eps = _effort_weight(J.objective) if eps is None else float(eps)
    if not eps > 0:
        raise ValidationError(
            "FBSM needs a control-effort term (eps/2) phi |u|^2 with eps > 0 in the "
            "objective, so that dH/du = 0 has a pointwise solution; add ControlEffort(eps) "
            "or use projected_gradient"
        )
    u_max = J.problem.speed_bound if u_max is None else u_max
    g = J.problem.grid
    rec = _Recorder(J, u_max, "disk", callback)
    u = project(np.asarray(u0, dtype=float).copy(), u_max)
    Jv, d = J.value_and_derivative(u)
    r0 = rec(u, Jv, d, 0.0)
    tol = atol + rtol * r0
    w = _weight(J)
    for it in range(1, maxiter + 1):
        if rec.history["residual"][-1] <= tol:
            return rec.result(u, Jv, CONVERGED, f"projected residual below {tol:.3g}", "fbsm")
        phi = J.state(u)
        _, dphi, _ = J.objective.value_and_derivative(phi, u, J.problem)
        lam, _ = backward_sweep(J.problem, phi, u, dphi)
        ustar = project(-costate_gradient(lam[1:] / g.cell_area, g) / eps, u_max)
        direction = ustar - u
        slope = float(np.sum(d * direction))
        accepted = False
        for _ in range(30):
            un = u + omega * direction
            Jn = J.value(un)
            if np.isfinite(Jn) and Jn <= Jv + 1e-4 * omega * min(slope, 0.0):
                accepted = True
                break
            omega *= 0.5
        if not accepted:
            return rec.result(u, Jv, LINE_SEARCH,
                              f"iteration {it}: no relaxation of the sweep update decreased J",
                              "fbsm")
        step = float(np.sqrt(w * np.sum((un - u) ** 2)))
        u = un
        Jv, d = J.value_and_derivative(u)
        rec(u, Jv, d, step)
        omega = min(1.0, 1.5 * omega)
    status = CONVERGED if rec.history["residual"][-1] <= tol else MAXITER
    return rec.result(u, Jv, status, f"stopped after {maxiter} iterations", "fbsm")


def minimize(J: ReducedFunctional, u0: np.ndarray, method: str = "lbfgsb", **kwargs):
    """Dispatch to ``"lbfgsb"``, ``"projected_gradient"`` or ``"fbsm"``."""
    methods = {"lbfgsb": lbfgsb, "projected_gradient": projected_gradient, "fbsm": fbsm}
    if method not in methods:
        raise ValidationError(
            f"unknown optimiser {method!r}: allowed values are {sorted(methods)}"
        )
    return methods[method](J, u0, **kwargs)
