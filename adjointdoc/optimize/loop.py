"""The bookkeeping every optimiser shares: history, stopping tests, faults and checkpoints.

:class:`Recorder` keeps J, the projected residual, the step and the wall time
per iteration; :class:`Stop` holds the stopping tests; :class:`Run` keeps
the last good iterate, writes checkpoints and names the iteration of a fault.
The helpers below start, resume and finish a run the same way in every
optimiser.
"""

from __future__ import annotations

import contextlib
import copy
import time
from pathlib import Path

import numpy as np

from adjointdoc._kernels.linalg import dot
from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.checkpoint import (
    Checkpoint,
    load_checkpoint,
    restore_rng,
    rng_state,
    save_checkpoint,
)
from adjointdoc.controls import optimality_residual, project, zero_on_land
from adjointdoc.errors import ConfigError, NumericalError, ShapeError, ValidationError, check_count
from adjointdoc.interrupts import clear_stop, stop_requested
from adjointdoc.optimize.result import CONVERGED, LINE_SEARCH, MAXITER, OptimizeResult
from adjointdoc.optimize.strategies import Checkpointing


def l2_weight(J: ReducedFunctional) -> float:
    """The weight w of the L2(A x [0, T]) inner product: cell area times interval length."""
    return J.problem.l2_weight


def land_of(J: ReducedFunctional) -> np.ndarray | None:
    """The problem's land mask (True on land) or None: the cells whose controls are fixed at 0.

    Every optimiser starts with them zero and keeps them zero (the projection
    sets them, and the derivative of a :class:`ReducedFunctional` is zero there),
    so they add exactly nothing to the projected residual and the first-order gap.
    """
    return getattr(J.problem, "land", None)


def projected_residual(J, u, d, u_max, kind, gradient=None):
    """The projected residual; ``gradient`` is ``d / w`` if the caller has it already."""
    w = l2_weight(J)
    return optimality_residual(d / w if gradient is None else gradient, u, u_max, kind,
                               weight=w)


def _check_iterations(maxiter) -> int:
    return check_count("maxiter", maxiter, "the largest number of iterations",
                       fix="; use e.g. maxiter=200")


def _check_tolerances(rtol, atol, ftol, window) -> None:
    for name, v in (("rtol", rtol), ("atol", atol), ("ftol", ftol)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not (np.isfinite(v) and v >= 0):
            raise ValidationError(f"{name}={v!r} must be a finite number >= 0")
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 1:
        raise ValidationError(f"window={window!r} must be an integer >= 1 (iterations)")


class Recorder:
    """The per-iteration history: J, projected residual, step and wall time."""
    def __init__(self, J, u_max, kind, callback):
        self.J, self.u_max, self.kind, self.callback = J, u_max, kind, callback
        self.history = {"objective": [], "residual": [], "step": [], "seconds": []}
        self.t0 = time.perf_counter()
        self.offset = 0.0  # seconds already spent before a resume

    def __call__(self, u, Jv, d, step, gradient=None):
        r = projected_residual(self.J, u, d, self.u_max, self.kind, gradient)
        self.history["objective"].append(float(Jv))
        self.history["residual"].append(r)
        self.history["step"].append(float(step))
        self.history["seconds"].append(self.offset + time.perf_counter() - self.t0)
        if self.callback is not None:
            self.callback(len(self.history["objective"]) - 1, u, Jv, r)
        return r

    def result(self, u, Jv, status, message, method, reference):
        return OptimizeResult(
            u=u, J=float(Jv), status=status, message=message, method=method,
            history=self.history, n_forward=self.J.n_forward, n_backward=self.J.n_backward,
            seconds=time.perf_counter() - self.t0, reference_residual=float(reference),
        )


#: a start is stationary in double precision when no admissible control changes J,
#: to first order, by more than this many units in the last place of J: no step can
#: then decrease J by an amount the arithmetic represents
STATIONARY_ULPS = 4.0


def _first_order_gap(d: np.ndarray, u: np.ndarray, u_max: float, kind: str) -> float:
    """``max_v <dJ/du, u - v>`` over the admissible set: J's best first-order decrease.

    Zero exactly at a first-order stationary point (the Frank-Wolfe gap). On the
    disk the maximiser is ``v = -u_max d / |d|`` per cell, on the box
    ``v = -u_max sign(d)``. Land cells, where the admissible set is ``{0}``, add
    nothing: both ``u`` and ``d`` are zero there.
    """
    inner = float(np.dot(d.reshape(-1), u.reshape(-1)))
    if kind == "box":
        return u_max * float(np.sum(np.abs(d))) + inner
    # one interval at a time: no control-sized temporary
    return u_max * sum(float(np.sum(np.hypot(d[k, 0], d[k, 1]))) for k in range(d.shape[0])) \
        + inner


def _stationary_start(Jv: float, d: np.ndarray, u: np.ndarray, u_max: float,
                      kind: str, r: float) -> str | None:
    """Why the start is already stationary in double precision, or None."""
    gap = _first_order_gap(d, u, u_max, kind)
    ulp = float(np.spacing(abs(Jv)))
    if r == 0 and gap <= 0:
        return ("the start is already stationary: its projected gradient is zero (projected "
                "residual 0), so no admissible step decreases J and the start is the optimum")
    if not gap <= STATIONARY_ULPS * ulp:
        return None
    return (f"the start is already stationary: its projected gradient is zero in double "
            f"precision (no admissible control changes J = {Jv:.10g} by more than {gap:.3g} "
            f"to first order, within {STATIONARY_ULPS:g} units in the last place of J; "
            f"projected residual {r:.3g}), so the start is the optimum")


class Stop:
    """The stopping tests shared by the optimisers.

    Converged when the projected residual is at most ``atol + rtol * r_ref``,
    or when the best J improved by at most ``ftol * |J|`` over the last
    ``window`` iterations. ``r_ref`` is the residual at the start unless
    ``reference_residual`` is given. A start that is already stationary (a
    zero projected gradient, or one whose best admissible first-order change
    of J is below J's round-off) converges at once with a message saying so.
    """

    def __init__(self, rec: Recorder, rtol, atol, ftol, window, reference):
        _check_tolerances(rtol, atol, ftol, window)
        self.rec = rec
        self.rtol, self.atol, self.ftol, self.window = rtol, atol, ftol, window
        self.reference = reference
        self.stationary: str | None = None

    def start(self, stationary: str | None = None) -> None:
        """Fix the tolerance; ``stationary`` says why the start is already optimal."""
        if self.reference is None:
            self.reference = self.rec.history["residual"][0]
        self.tol = self.atol + self.rtol * self.reference
        self.stationary = stationary

    def reason(self) -> str | None:
        h = self.rec.history
        r = h["residual"][-1]
        if self.stationary is not None and len(h["residual"]) == 1:
            return self.stationary
        if r <= self.tol:
            if r == 0:
                where = ("the start is already" if len(h["residual"]) == 1
                         else f"iteration {len(h['residual']) - 1} is")
                return (f"{where} stationary: its projected gradient is zero (projected "
                        f"residual 0), so no admissible step decreases J")
            return (f"projected residual {r:.3g} <= {self.tol:.3g} (rtol {self.rtol:g} of "
                    f"{self.reference:.3g})")
        J = h["objective"]
        if self.ftol > 0 and len(J) > self.window:
            best_before = min(J[: len(J) - self.window])
            gain = best_before - min(J)
            if gain <= self.ftol * max(abs(J[-1]), 1e-300):
                return (f"J improved by {gain / max(abs(J[-1]), 1e-300):.2e} (relative) over the "
                        f"last {self.window} iterations, <= ftol {self.ftol:g}")
        return None


class Run:
    """Fault, interrupt and checkpoint bookkeeping shared by the optimisers.

    It remembers the last good (accepted) iterate, writes it to the
    checkpoint file of its :class:`Checkpointing` every ``every`` iterations,
    on an interrupt, on a numerical
    fault and at the end, and turns a :class:`NumericalError` raised inside an
    iteration into one that names the iteration and carries ``last_good``.
    """

    def __init__(self, method: str, rec: Recorder, checkpointing: Checkpointing | None):
        ck = Checkpointing() if checkpointing is None else checkpointing
        if not isinstance(ck, Checkpointing):
            raise ValidationError(
                f"checkpointing must be a Checkpointing(path, every, resume), got "
                f"{type(ck).__name__}"
            )
        self.method, self.rec = method, rec
        self.path = None if ck.path is None else Path(ck.path)
        self.every = int(ck.every)
        self.scenario, self.rng = ck.scenario, ck.rng
        self.resume_from = ck.resume
        self.u: np.ndarray | None = None
        self.J = float("nan")
        self.it = 0
        self.state: dict = {}
        self.arrays: dict = {}

    def good(self, it: int, u: np.ndarray, Jv: float, arrays: dict | None = None,
             **state) -> None:
        """Record an accepted iterate; checkpoint it every ``every`` iterations.

        ``state`` holds JSON-safe scalars, ``arrays`` optimiser state arrays (both
        go into the checkpoint, so that a resumed run continues exactly).
        """
        self.it, self.u, self.J, self.state = it, u, float(Jv), state
        self.arrays = {} if arrays is None else arrays
        if it > 0 and it % self.every == 0:
            self.save("periodic")
        if stop_requested():
            clear_stop()
            raise KeyboardInterrupt  # the guard writes the "interrupted" checkpoint

    def history(self) -> dict:
        """History up to the last good iterate (an interrupted callback may have added one)."""
        return {k: list(v[: self.it + 1]) for k, v in self.rec.history.items()}

    def save(self, reason: str) -> None:
        if self.path is None or self.u is None:
            return
        save_checkpoint(self.path, Checkpoint(
            control=self.u, iteration=self.it, method=self.method, J=self.J,
            history=self.history(), scenario=self.scenario,
            rng_state=rng_state(self.rng), state=dict(self.state), arrays=dict(self.arrays),
            reason=reason,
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


def restart(run: Run, J: ReducedFunctional, keep_state: bool = False):
    """Load a checkpoint, re-evaluate J there and check it: ``(ck, u, J, dJ/du)``."""
    ck = run.resume(run.resume_from, J)
    u = zero_on_land(np.array(ck.control, dtype=float), land_of(J), copy=False)
    Jv, d = evaluate(J, u, keep_state=keep_state)
    _check_resumed(ck, Jv)
    return ck, u, Jv, d


def evaluate(J: ReducedFunctional, u: np.ndarray, derivative: bool = True,
              keep_state: bool = False):
    """``J(u)`` (and dJ/du); a NaN or inf objective value is a fault, like a NaN sweep.

    ``keep_state``: keep the density path for ``J.state(u)`` (see
    :meth:`ReducedFunctional.value_and_derivative`).
    """
    if derivative:
        Jv, d = J.value_and_derivative(u, keep_state=keep_state)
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


def check_run_args(J, u_max, maxiter):
    """Check ``maxiter`` and ``u_max`` (default: the speed bound): ``(u_max, maxiter)``."""
    maxiter = _check_iterations(maxiter)
    u_max = J.problem.speed_bound if u_max is None else float(u_max)
    if not (np.isfinite(u_max) and u_max > 0):
        raise ValidationError(f"u_max={u_max!r} km/h must be positive and finite")
    if u_max > J.problem.speed_bound * (1 + 1e-12):
        raise ValidationError(
            f"u_max={u_max:g} km/h exceeds the speed bound {J.problem.speed_bound:g} km/h the "
            f"transport substeps were sized for; lower u_max or build the problem with a "
            f"larger speed_bound"
        )
    return u_max, maxiter


def start_run(J, u0, u_max, kind, rec, stop, keep_state=False):
    """Project ``u0`` on the disk, evaluate J, dJ/du and record iteration 0: ``(u, J, dJ/du)``."""
    # refused, not reshaped: a start of the right size and another shape would put its
    # values on other cells, and the result would come back in the problem's shape
    u = project(J.check_control(u0, "u0").copy(), u_max, kind, land=land_of(J))
    Jv, d = evaluate(J, u, keep_state=keep_state)
    r = rec(u, Jv, d, 0.0)
    stop.start(_stationary_start(Jv, d, u, u_max, kind, r))
    return u, Jv, d


def resume_run(run, J, stop, keep_state=False):
    """Resume ``run`` from its checkpoint, stopping tests as they were: ``(ck, u, J, dJ/du)``."""
    ck, u, Jv, d = restart(run, J, keep_state)
    h = run.rec.history
    h.setdefault("seconds", [float("nan")] * len(h["objective"]))
    stop.reference = float(ck.state.get("reference", run.rec.history["residual"][0]))
    # a checkpoint of the start is tested as the start was, so that the resumed run
    # stops where the uninterrupted one did
    stop.start(_stationary_start(Jv, d, u, run.rec.u_max, run.rec.kind, h["residual"][0])
               if ck.iteration == 0 else None)
    run.rec.offset = float(run.rec.history["seconds"][-1]) if run.rec.history.get(
        "seconds") else 0.0
    return ck, u, Jv, d


def open_run(J, method, u_max, kind, callback, rtol, atol, ftol, window, reference_residual,
             checkpointing):
    """The history, the stopping tests and the run of one optimiser call: ``(rec, stop, run)``."""
    rec = Recorder(J, u_max, kind, callback)
    stop = Stop(rec, rtol, atol, ftol, window, reference_residual)
    return rec, stop, Run(method, rec, checkpointing)


def line_search_failed(run, rec, stop, u, Jv, it, halvings, method, search="line search"):
    """The result of a run whose ``search`` found no decrease of J at iteration ``it``."""
    return run.finish(rec.result(
        u, Jv, LINE_SEARCH,
        f"iteration {it}: the {search} could not decrease J in {halvings} halvings of the "
        f"step (is the derivative consistent with J?)", method, stop.reference))


def finish_run(run, rec, stop, u, Jv, maxiter, method):
    """The :class:`OptimizeResult` of a run that stopped, converged or at ``maxiter``."""
    why = stop.reason()
    status = CONVERGED if why else MAXITER
    return run.finish(rec.result(u, Jv, status, why or f"stopped after {maxiter} iterations",
                                 method, stop.reference))


def l2_dot(w: float, a: np.ndarray, b: np.ndarray) -> float:
    """L2(A x [0, T]) inner product of two controls."""
    return w * dot(a.reshape(-1), b.reshape(-1))
