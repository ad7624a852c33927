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

import contextlib
import copy
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adjointdoc.adjoint import ReducedFunctional, backward_sweep
from adjointdoc.errors import ConfigError, NumericalError, ShapeError, ValidationError
from adjointdoc.objectives import ControlEffort, WeightedSum
from adjointdoc.verification import optimality_residual, project

__all__ = ["OptimizeResult", "fbsm", "lbfgsb", "projected_gradient", "minimize"]

CONVERGED = "converged"
MAXITER = "max_iterations"
LINE_SEARCH = "line_search_failed"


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


class _Run:
    """Fault, interrupt and checkpoint bookkeeping shared by the optimisers.

    It remembers the last good (accepted) iterate, writes it to ``checkpoint``
    every ``checkpoint_every`` iterations, on an interrupt, on a numerical
    fault and at the end, and turns a :class:`NumericalError` raised inside an
    iteration into one that names the iteration and carries ``last_good``.
    """

    def __init__(self, method: str, rec: _Recorder, checkpoint, checkpoint_every: int,
                 scenario: dict | None, rng):
        if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int) or (
            checkpoint_every < 1
        ):
            raise ValidationError(
                f"checkpoint_every={checkpoint_every!r} must be an integer >= 1 (iterations "
                f"between checkpoints); use e.g. checkpoint_every=5"
            )
        self.method, self.rec = method, rec
        self.path = None if checkpoint is None else Path(checkpoint)
        self.every = checkpoint_every
        self.scenario, self.rng = scenario, rng
        self.u: np.ndarray | None = None
        self.J = float("nan")
        self.it = 0
        self.state: dict = {}

    def good(self, it: int, u: np.ndarray, Jv: float, **state) -> None:
        """Record an accepted iterate; checkpoint it every ``checkpoint_every`` iterations."""
        self.it, self.u, self.J, self.state = it, u, float(Jv), state
        if it > 0 and it % self.every == 0:
            self.save("periodic")

    def history(self) -> dict:
        """History up to the last good iterate (an interrupted callback may have added one)."""
        return {k: list(v[: self.it + 1]) for k, v in self.rec.history.items()}

    def save(self, reason: str) -> None:
        if self.path is None or self.u is None:
            return
        from adjointdoc.checkpoint import Checkpoint, rng_state, save_checkpoint

        save_checkpoint(self.path, Checkpoint(
            control=self.u, iteration=self.it, method=self.method, J=self.J,
            history=self.history(), scenario=self.scenario,
            rng_state=rng_state(self.rng), state=dict(self.state), reason=reason,
        ))

    def fault(self, err: NumericalError) -> NumericalError:
        """The error to raise for a fault in the iteration after the last good one."""
        it = self.it + 1 if self.rec.history["objective"] else 0
        where = ""
        if self.u is not None:
            self.save("numerical_error")
            where = (f"; the last good iterate (iteration {self.it}, J = {self.J:.10g}) is "
                     f"on err.last_good")
            if self.path is not None:
                where += f" and in the checkpoint {str(self.path)!r}"
        new = NumericalError(f"{self.method} iteration {it}: {err}{where}")
        new.iteration = it
        new.last_good = None if self.u is None else {
            "u": self.u.copy(), "iteration": self.it, "J": self.J,
            "history": self.history(),
        }
        return new

    def interrupted(self) -> None:
        self.save("interrupted")

    @contextlib.contextmanager
    def guard(self):
        """Around an optimiser's loop: name the iteration of a fault, checkpoint on Ctrl-C."""
        try:
            yield
        except NumericalError as e:
            raise self.fault(e) from e
        except KeyboardInterrupt:
            self.interrupted()
            raise

    def finish(self, result: OptimizeResult) -> OptimizeResult:
        self.save("final")
        return result

    def resume(self, resume, J: ReducedFunctional):
        """Load and check a checkpoint (path or :class:`Checkpoint`) for this run."""
        from adjointdoc.checkpoint import Checkpoint, load_checkpoint, restore_rng

        ck = resume if isinstance(resume, Checkpoint) else load_checkpoint(resume)
        if ck.method != self.method:
            raise ValidationError(
                f"the checkpoint was written by {ck.method!r}, not {self.method!r}; resume "
                f"with method={ck.method!r} or start again without resume"
            )
        if tuple(ck.control.shape) != tuple(J.shape):
            raise ShapeError(
                f"the checkpoint control has shape {tuple(ck.control.shape)}, but this problem "
                f"needs (K, 2, ny, nx) = {J.shape}; the checkpoint belongs to another grid or "
                f"horizon, so start again without resume"
            )
        if self.scenario is not None and ck.scenario is not None and ck.scenario != self.scenario:
            diff = sorted(k for k in set(ck.scenario) | set(self.scenario)
                          if ck.scenario.get(k) != self.scenario.get(k))
            raise ConfigError(
                f"the checkpoint belongs to another scenario (keys that differ: {diff}); "
                f"resume with the scenario it was written for, or start again without resume"
            )
        restore_rng(self.rng, ck.rng_state)
        self.rec.history = copy.deepcopy(ck.history)
        return ck


def _restart(run: _Run, resume, J: ReducedFunctional):
    """Load a checkpoint, re-evaluate J there and check it: ``(ck, u, J, dJ/du)``."""
    ck = run.resume(resume, J)
    u = np.array(ck.control, dtype=float)
    Jv, d = _evaluate(J, u)
    _check_resumed(ck, Jv)
    return ck, u, Jv, d


def _evaluate(J: ReducedFunctional, u: np.ndarray, derivative: bool = True):
    """``J(u)`` (and dJ/du); a NaN or inf objective value is a fault, like a NaN sweep."""
    if derivative:
        Jv, d = J.value_and_derivative(u)
    else:
        Jv, d = J.value(u), None
    if not np.isfinite(Jv):
        raise NumericalError(
            f"the objective value is {Jv} at this control (forward sweep finite); the "
            f"objective is not finite here"
        )
    return float(Jv), d


def _check_resumed(ck, Jv: float) -> None:
    # the checkpoint's J must be reproduced at its control, or it belongs to another problem
    if not abs(Jv - ck.J) <= 1e-9 * max(1.0, abs(ck.J)):
        raise ValidationError(
            f"the checkpoint's J = {ck.J:.12g} at its control, but this problem gives "
            f"J = {Jv:.12g} there; the checkpoint belongs to another problem (initial "
            f"density, objective or scenario), so start again without resume"
        )


def projected_gradient(J: ReducedFunctional, u0: np.ndarray, *, u_max: float | None = None,
                       kind: str = "disk", maxiter: int = 200, rtol: float = 1e-6,
                       atol: float = 0.0, callback=None, checkpoint=None,
                       checkpoint_every: int = 5, resume=None, scenario: dict | None = None,
                       rng: np.random.Generator | None = None) -> OptimizeResult:
    """Spectral projected gradient on ``|u| <= u_max``.

    Parameters
    ----------
    J : ReducedFunctional
    u0 : ndarray, shape (K, 2, ny, nx)
        Start (ignored when resuming).
    u_max : float, optional
        Speed bound; default ``J.problem.speed_bound``.
    kind : {"disk", "box"}
    rtol, atol : float
        Stop when the projected residual is below ``atol + rtol * residual_0``.
    checkpoint : path, optional
        Checkpoint file (see :mod:`adjointdoc.checkpoint`), written atomically
        every ``checkpoint_every`` iterations, on an interrupt, on a numerical
        fault and at the end.
    resume : path or Checkpoint, optional
        Continue from a checkpoint: its control, history and BB step. The
        resumed run takes exactly the iterates of an uninterrupted one.
    scenario : dict, optional
        Stored in the checkpoint, and checked against it on resume.
    rng : numpy.random.Generator, optional
        Its state is stored in the checkpoint and restored on resume.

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
    ``J(u+) <= J(u) + 1e-4 <dJ, u+ - u>`` holds. After 40 halvings the run
    stops with status ``"line_search_failed"``.
    """
    method = "projected_gradient"
    u_max = J.problem.speed_bound if u_max is None else u_max
    w = _weight(J)
    rec = _Recorder(J, u_max, kind, callback)
    run = _Run(method, rec, checkpoint, checkpoint_every, scenario, rng)
    start = 1
    with run.guard():
        if resume is not None:
            ck, u, Jv, d = _restart(run, resume, J)
            alpha = float(ck.state["alpha"])
            tol = atol + rtol * rec.history["residual"][0]
            start = ck.iteration + 1
            run.good(ck.iteration, u, Jv, alpha=alpha)
        else:
            u = project(np.asarray(u0, dtype=float).copy(), u_max, kind)
            Jv, d = _evaluate(J, u)
            r0 = rec(u, Jv, d, 0.0)
            tol = atol + rtol * r0
            g0 = d / w
            alpha = 1.0 / max(float(np.max(np.abs(g0))), 1e-300) * 0.1 * u_max
            run.good(0, u, Jv, alpha=alpha)
        g = d / w
        for it in range(start, maxiter + 1):
            if rec.history["residual"][-1] <= tol:
                return run.finish(rec.result(u, Jv, CONVERGED,
                                             f"projected residual below {tol:.3g}", method))
            for _ in range(40):
                un = project(u - alpha * g, u_max, kind)
                Jn, _d = _evaluate(J, un, derivative=False)
                if Jn <= Jv + 1e-4 * float(np.sum(d * (un - u))):
                    break
                alpha *= 0.5
            else:
                return run.finish(rec.result(
                    u, Jv, LINE_SEARCH,
                    f"iteration {it}: the line search could not decrease J in 40 halvings "
                    f"of the step (is the derivative consistent with J?)", method))
            Jn, dn = _evaluate(J, un)
            s = un - u
            y = (dn - d) / w
            sy = w * float(np.sum(s * y))
            step = float(np.sqrt(w * np.sum(s * s)))
            alpha = (w * float(np.sum(s * s)) / sy) if sy > 0 else 2 * alpha
            u, Jv, d, g = un, Jn, dn, dn / w
            rec(u, Jv, d, step)
            run.good(it, u, Jv, alpha=alpha)
    status = CONVERGED if rec.history["residual"][-1] <= tol else MAXITER
    return run.finish(rec.result(u, Jv, status, f"stopped after {maxiter} iterations", method))


def lbfgsb(J: ReducedFunctional, u0: np.ndarray, *, u_max: float | None = None,
           maxiter: int = 200, rtol: float = 1e-6, atol: float = 0.0, m: int = 10,
           callback=None, checkpoint=None, checkpoint_every: int = 5, resume=None,
           scenario: dict | None = None,
           rng: np.random.Generator | None = None) -> OptimizeResult:
    """L-BFGS-B (scipy) on the box ``|u_x|, |u_y| <= u_max``.

    The box contains the speed disk; the CFL substeps are sized for the box, so
    every iterate is admissible for the transport solve. The result reports the
    box residual.

    Parameters
    ----------
    checkpoint, checkpoint_every, resume, scenario, rng
        As for :func:`projected_gradient`. ``maxiter`` counts the iterations
        before the checkpoint too.

    Notes
    -----
    Resuming restarts L-BFGS-B from the checkpoint's control with an empty
    curvature memory, so the resumed iterates differ from an uninterrupted run;
    both reach the same optimum within the stopping tolerance. If scipy stops
    before ``maxiter`` without the residual test passing (its line search
    failed), the status is ``"line_search_failed"``, never ``"converged"``.
    """
    from scipy.optimize import minimize as sp_minimize

    method = "lbfgsb"
    u_max = J.problem.speed_bound if u_max is None else u_max
    shape = J.shape
    rec = _Recorder(J, u_max, "box", callback)
    run = _Run(method, rec, checkpoint, checkpoint_every, scenario, rng)
    w = _weight(J)

    class _Stop(Exception):
        pass

    with run.guard():
        if resume is not None:
            ck, u0, J0, d0 = _restart(run, resume, J)
            done = ck.iteration
            tol = atol + rtol * rec.history["residual"][0]
            r_now = rec.history["residual"][-1]
        else:
            u0 = np.clip(np.asarray(u0, dtype=float), -u_max, u_max)
            J0, d0 = _evaluate(J, u0)
            r_now = rec(u0, J0, d0, 0.0)
            tol = atol + rtol * r_now
            done = 0
        run.good(done, u0.copy(), J0)
        state = {"u": u0.copy(), "J": J0, "d": d0, "it": done}

        def fun(x):
            u = x.reshape(shape)
            Jv, d = _evaluate(J, u)
            state["last"] = (u.copy(), Jv, d)
            return Jv, d.ravel()

        def cb(x):
            state["it"] += 1
            u, Jv, d = state["last"]
            if not np.array_equal(u.ravel(), x):
                u = x.reshape(shape).copy()
                Jv, d = _evaluate(J, u)
            step = float(np.sqrt(w * np.sum((u - state["u"]) ** 2)))
            state.update(u=u, J=Jv, d=d)
            r = rec(u, Jv, d, step)
            run.good(state["it"], u, Jv)
            if r <= tol:
                raise _Stop

        if r_now <= tol:
            msg = "initial point is stationary" if done == 0 else "checkpoint is stationary"
            return run.finish(rec.result(u0, J0, CONVERGED, msg, method))
        remaining = maxiter - done
        if remaining <= 0:
            return run.finish(rec.result(u0, J0, MAXITER,
                                         f"stopped after {maxiter} iterations", method))
        bounds = [(-u_max, u_max)] * int(np.prod(shape))
        status, message = MAXITER, ""
        try:
            res = sp_minimize(fun, u0.ravel(), jac=True, method="L-BFGS-B", bounds=bounds,
                              callback=cb, options={"maxiter": remaining, "maxcor": m,
                                                    "ftol": 0.0, "gtol": 0.0, "maxls": 40})
            message = str(res.message)
            if res.nit >= remaining:
                status = MAXITER
            else:
                # scipy stopped for its own reason (e.g. the line search): be honest
                status = CONVERGED if rec.history["residual"][-1] <= tol else LINE_SEARCH
        except _Stop:
            status, message = CONVERGED, f"projected residual below {tol:.3g}"
    return run.finish(rec.result(state["u"], state["J"], status, message, method))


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
         rtol: float = 1e-6, atol: float = 0.0, callback=None, checkpoint=None,
         checkpoint_every: int = 5, resume=None, scenario: dict | None = None,
         rng: np.random.Generator | None = None) -> OptimizeResult:
    """Forward–backward sweep with the pointwise Hamiltonian update.

    Parameters
    ----------
    J : ReducedFunctional
        Its objective must contain a :class:`ControlEffort` term ``(eps/2) phi |u|^2``
        (or pass ``eps``), so that ``H`` has a pointwise minimiser in ``u``.
    omega : float
        Initial relaxation in (0, 1]; it adapts (halved on a rise of J,
        grown by 1.5 after a success, capped at 1).
    checkpoint, checkpoint_every, resume, scenario, rng
        As for :func:`projected_gradient`; the checkpoint also holds omega, so a
        resumed sweep takes exactly the iterates of an uninterrupted one.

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
    run = _Run("fbsm", rec, checkpoint, checkpoint_every, scenario, rng)
    start = 1
    with run.guard():
        if resume is not None:
            ck, u, Jv, d = _restart(run, resume, J)
            omega = float(ck.state["omega"])
            start = ck.iteration + 1
        else:
            u = project(np.asarray(u0, dtype=float).copy(), u_max)
            Jv, d = _evaluate(J, u)
            rec(u, Jv, d, 0.0)
        tol = atol + rtol * rec.history["residual"][0]
        run.good(start - 1, u, Jv, omega=omega)
        w = _weight(J)
        for it in range(start, maxiter + 1):
            if rec.history["residual"][-1] <= tol:
                return run.finish(rec.result(u, Jv, CONVERGED,
                                             f"projected residual below {tol:.3g}", "fbsm"))
            phi = J.state(u)
            _, dphi, _ = J.objective.value_and_derivative(phi, u, J.problem)
            lam, _ = backward_sweep(J.problem, phi, u, dphi)
            if not np.all(np.isfinite(lam)):
                raise NumericalError("the costate sweep produced NaN or inf")
            ustar = project(-costate_gradient(lam[1:] / g.cell_area, g) / eps, u_max)
            direction = ustar - u
            slope = float(np.sum(d * direction))
            accepted = False
            for _ in range(30):
                un = u + omega * direction
                Jn, _d = _evaluate(J, un, derivative=False)
                if Jn <= Jv + 1e-4 * omega * min(slope, 0.0):
                    accepted = True
                    break
                omega *= 0.5
            if not accepted:
                return run.finish(rec.result(u, Jv, LINE_SEARCH,
                                             f"iteration {it}: no relaxation of the sweep "
                                             f"update decreased J", "fbsm"))
            step = float(np.sqrt(w * np.sum((un - u) ** 2)))
            u = un
            Jv, d = _evaluate(J, u)
            rec(u, Jv, d, step)
            omega = min(1.0, 1.5 * omega)
            run.good(it, u, Jv, omega=omega)
    status = CONVERGED if rec.history["residual"][-1] <= tol else MAXITER
    return run.finish(rec.result(u, Jv, status, f"stopped after {maxiter} iterations", "fbsm"))


def minimize(J: ReducedFunctional, u0: np.ndarray, method: str = "lbfgsb", **kwargs):
    """Dispatch to ``"lbfgsb"``, ``"projected_gradient"`` or ``"fbsm"``."""
    methods = {"lbfgsb": lbfgsb, "projected_gradient": projected_gradient, "fbsm": fbsm}
    if method not in methods:
        raise ValidationError(
            f"unknown optimiser {method!r}: allowed values are {sorted(methods)}"
        )
    return methods[method](J, u0, **kwargs)
