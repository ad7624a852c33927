"""Optimisers of the reduced functional J(u) on the admissible controls.

The admissible set is the speed disk ``|u(x, t)| <= u_max`` in every cell and
interval (:mod:`adjointdoc.controls`), the top speed the vehicles obey.

* :func:`projected_lbfgs` — the default: limited-memory BFGS in the L2 metric
  with the disk as a two-metric projection (the curvature pairs act on the free
  directions, an epsilon-active set keeps cells on the rim, and a projected
  Armijo search along the arc ``P(u + t d)``).
* :func:`projected_gradient` — spectral (Barzilai–Borwein) projected gradient on
  the disk with an Armijo line search.
* :func:`fbsm` — the forward–backward sweep: forward transport, backward costate,
  and the control update from the control condition dH/du = 0 (17): the
  pointwise minimiser over the disk of the Hamiltonian augmented by a proximal
  term, with an acceptance test on J and Anderson acceleration of the sweeps.
* :func:`lbfgsb` — scipy's L-BFGS-B on the box ``|u_x|, |u_y| <= u_max``, an
  explicit opt-in that is not admissible (it warns).

Each stops on a tolerance — the relative projected residual in the L2 inner
product, or the relative decrease of J over a window of iterations — records
J, the projected residual, the step and the wall time per iteration, and
returns an :class:`OptimizeResult` whose ``status`` says honestly how it
stopped. ``result.to_dataset()`` writes the history into the solution Dataset.
"""

from __future__ import annotations

import contextlib
import copy
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.controls import check_kind, project
from adjointdoc.errors import ConfigError, NumericalError, ShapeError, ValidationError, did_you_mean
from adjointdoc.objectives import ControlEffort, WeightedSum
from adjointdoc.verification import optimality_residual

__all__ = ["OptimizeResult", "METHODS", "ALIASES", "method_name", "projected_lbfgs",
           "projected_gradient", "fbsm", "lbfgsb", "minimize"]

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
        ``"numerical_error"``. Only ``"converged"`` means a stopping test passed.
    message : str
        Which test stopped the run, with its numbers.
    history : dict of lists
        ``objective``, ``residual``, ``step`` and ``seconds`` (wall time since
        the start) per iteration; iteration 0 is the start.
    reference_residual : float
        The residual the relative tolerance refers to (the start's, unless
        given, e.g. by a coarse-to-fine continuation).
    levels : list
        Per-level records of a coarse-to-fine solve (empty for a single grid).
    pairs : list of (s, y)
        The final curvature pairs of a quasi-Newton run (empty otherwise).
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
    reference_residual: float = float("nan")
    levels: list = field(default_factory=list)
    pairs: list = field(default_factory=list, repr=False)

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

    @property
    def relative_residual(self) -> float:
        """Final projected residual over :attr:`reference_residual`."""
        return self.residual / self.reference_residual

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


def _check_iterations(maxiter) -> int:
    if isinstance(maxiter, bool) or not isinstance(maxiter, int | np.integer) or maxiter < 0:
        raise ValidationError(
            f"maxiter={maxiter!r} must be an integer >= 0 (the largest number of iterations); "
            f"use e.g. maxiter=200"
        )
    return int(maxiter)


def _check_tolerances(rtol, atol, ftol, window) -> None:
    for name, v in (("rtol", rtol), ("atol", atol), ("ftol", ftol)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not (np.isfinite(v) and v >= 0):
            raise ValidationError(f"{name}={v!r} must be a finite number >= 0")
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 1:
        raise ValidationError(f"window={window!r} must be an integer >= 1 (iterations)")


class _Recorder:
    def __init__(self, J, u_max, kind, callback):
        self.J, self.u_max, self.kind, self.callback = J, u_max, kind, callback
        self.history = {"objective": [], "residual": [], "step": [], "seconds": []}
        self.t0 = time.perf_counter()
        self.offset = 0.0  # seconds already spent before a resume

    def __call__(self, u, Jv, d, step):
        r = _residual(self.J, u, d, self.u_max, self.kind)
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


class _Stop:
    """The stopping tests shared by the optimisers.

    Converged when the projected residual is at most ``atol + rtol * r_ref``,
    or when the best J improved by at most ``ftol * |J|`` over the last
    ``window`` iterations. ``r_ref`` is the residual at the start unless
    ``reference_residual`` is given.
    """

    def __init__(self, rec: _Recorder, rtol, atol, ftol, window, reference):
        _check_tolerances(rtol, atol, ftol, window)
        self.rec, self.rtol, self.atol, self.ftol, self.window = rec, rtol, atol, ftol, window
        self.reference = reference

    def start(self) -> None:
        if self.reference is None:
            self.reference = self.rec.history["residual"][0]
        self.tol = self.atol + self.rtol * self.reference

    def reason(self) -> str | None:
        h = self.rec.history
        r = h["residual"][-1]
        if r <= self.tol:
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
        self.arrays: dict = {}

    def good(self, it: int, u: np.ndarray, Jv: float, arrays: dict | None = None,
             **state) -> None:
        """Record an accepted iterate; checkpoint it every ``checkpoint_every`` iterations.

        ``state`` holds JSON-safe scalars, ``arrays`` optimiser state arrays (both
        go into the checkpoint, so that a resumed run continues exactly).
        """
        self.it, self.u, self.J, self.state = it, u, float(Jv), state
        self.arrays = {} if arrays is None else arrays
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


#: Armijo constant of every line search
_ARMIJO = 1e-4
#: halvings of the step before a line search gives up
_MAX_HALVINGS = 30


def _common(J, u_max, maxiter):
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


def _start(J, u0, u_max, kind, rec, stop):
    u = project(np.asarray(u0, dtype=float).copy(), u_max, kind)
    Jv, d = _evaluate(J, u)
    rec(u, Jv, d, 0.0)
    stop.start()
    return u, Jv, d


def _resumed(run, resume, J, stop):
    ck, u, Jv, d = _restart(run, resume, J)
    h = run.rec.history
    h.setdefault("seconds", [float("nan")] * len(h["objective"]))
    stop.reference = float(ck.state.get("reference", run.rec.history["residual"][0]))
    stop.start()
    run.rec.offset = float(run.rec.history["seconds"][-1]) if run.rec.history.get(
        "seconds") else 0.0
    return ck, u, Jv, d


def _finish(run, rec, stop, u, Jv, maxiter, method):
    why = stop.reason()
    status = CONVERGED if why else MAXITER
    return run.finish(rec.result(u, Jv, status, why or f"stopped after {maxiter} iterations",
                                 method, stop.reference))


def _dot(w: float, a: np.ndarray, b: np.ndarray) -> float:
    """L2(A x [0, T]) inner product of two controls."""
    from adjointdoc._kernels.linalg import dot

    return w * dot(a.reshape(-1), b.reshape(-1))


# ------------------------------------------------------------ projected L-BFGS


def _free(u: np.ndarray, g: np.ndarray, u_max: float, eps: float):
    """The map onto the free directions: radial parts removed on the active rim.

    A cell is active when ``|u| >= u_max - eps`` and ``-g`` points out of the
    disk there; its free direction is the tangent of the rim.
    """
    from adjointdoc._kernels.linalg import free_directions

    K = u.shape[0]
    cells = (K, 2, -1)

    def Z(v):
        out = np.empty_like(v)
        free_directions(v.reshape(cells), u.reshape(cells), g.reshape(cells), u_max, eps,
                        out.reshape(cells))
        return out

    return Z


def _two_loop(q: np.ndarray, S: list, Y: list, rho: list, w: float,
              gamma: float) -> np.ndarray:
    """L-BFGS two-loop recursion ``H q`` in the L2 metric (Nocedal & Wright, Alg. 7.4).

    ``rho[i] = 1 / <s_i, y_i>``; ``gamma`` is the initial scaling of H. Each update
    of q and the next inner product share one pass over memory.
    """
    from adjointdoc._kernels.linalg import axpy, axpy_dot, dot

    q = q.copy()
    f = q.reshape(-1)
    m = len(S)
    if m == 0:
        return gamma * q
    sf = [s.reshape(-1) for s in S]
    yf = [y.reshape(-1) for y in Y]
    alpha = [0.0] * m
    d = dot(sf[-1], f)
    for i in range(m - 1, -1, -1):
        alpha[i] = rho[i] * w * d
        if i > 0:
            d = axpy_dot(f, -alpha[i], yf[i], sf[i - 1])
        else:
            axpy(f, -alpha[i], yf[i])
    f *= gamma
    d = dot(yf[0], f)
    for i in range(m):
        beta = rho[i] * w * d
        if i < m - 1:
            d = axpy_dot(f, alpha[i] - beta, sf[i], yf[i + 1])
        else:
            axpy(f, alpha[i] - beta, sf[i])
    return q


def projected_lbfgs(J: ReducedFunctional, u0: np.ndarray, *, u_max: float | None = None,
                    maxiter: int = 200, rtol: float = 1e-6, atol: float = 0.0,
                    ftol: float = 0.0, window: int = 10,
                    reference_residual: float | None = None, m: int = 10, callback=None,
                    checkpoint=None, checkpoint_every: int = 5, resume=None,
                    scenario: dict | None = None,
                    rng: np.random.Generator | None = None,
                    pairs: list | None = None) -> OptimizeResult:
    """Projected L-BFGS on the speed disk ``|u| <= u_max`` (the default optimiser).

    Parameters
    ----------
    J : ReducedFunctional
    u0 : ndarray, shape (K, 2, ny, nx)
        Start (projected onto the disk; ignored when resuming).
    u_max : float, optional
        Speed bound; default ``J.problem.speed_bound``.
    maxiter : int
    rtol, atol : float
        Converged when the projected residual (L2 norm of ``P(u - g) - u``, g
        the L2 gradient) is at most ``atol + rtol * r_ref``.
    ftol, window : float, int
        Also converged when the best J improved by at most ``ftol |J|`` over
        the last ``window`` iterations (off for ``ftol = 0``).
    reference_residual : float, optional
        ``r_ref``; default the residual at the start. A coarse-to-fine
        continuation passes the coarsest level's start residual, so that every
        level meets the same mesh-independent tolerance.
    m : int
        Curvature pairs kept (in single precision: they shape the metric only,
        and the two-loop recursion over them is bound by memory traffic).
    callback : callable, optional
        ``callback(iteration, u, J, residual)`` after every accepted iterate.
    checkpoint, checkpoint_every, resume, scenario, rng
        As for :func:`projected_gradient`; the checkpoint also holds the
        curvature pairs, so a resumed run takes exactly the iterates of an
        uninterrupted one.
    pairs : list of (s, y), optional
        Curvature pairs to start the memory with (oldest first), e.g. those of
        a coarser grid interpolated to this one; pairs without ``<s, y> > 0``
        are dropped.

    Returns
    -------
    OptimizeResult
        ``result.pairs`` holds the final curvature pairs (oldest first).

    Notes
    -----
    Every iterate is on the disk. The direction is ``d = -Z H Z g`` where H is
    the L-BFGS inverse Hessian of the L2 metric (initial scaling
    ``<s, y> / <y, y>``) and Z removes the radial component in the cells of
    the epsilon-active set: ``|u| >= u_max - eps`` with ``-g`` pointing out of
    the disk, ``eps = u_max min(1e-3, r / r_ref)`` (Bertsekas' two-metric
    projection, with the disk's normal in place of a coordinate axis). The step
    ``u+ = P(u + t d)`` is accepted when
    ``J(u+) <= J(u) + 1e-4 <g, u+ - u>`` (t halved from 1 otherwise, at most
    30 times); a pair (s, y) enters the memory when ``<s, y>`` is positive. If
    d is not a descent direction the memory is dropped and d = -g (scaled so
    that the largest change is 0.1 u_max).
    """
    method = "projected_lbfgs"
    u_max, maxiter = _common(J, u_max, maxiter)
    if isinstance(m, bool) or not isinstance(m, int | np.integer) or m < 1:
        raise ValidationError(f"m={m!r} curvature pairs must be an integer >= 1 (e.g. m=10)")
    w = _weight(J)
    rec = _Recorder(J, u_max, "disk", callback)
    stop = _Stop(rec, rtol, atol, ftol, window, reference_residual)
    run = _Run(method, rec, checkpoint, checkpoint_every, scenario, rng)
    S: list[np.ndarray] = []
    Y: list[np.ndarray] = []
    rho: list[float] = []  # 1 / <s, y> of each pair
    yy = [1.0]  # <y, y> of the newest pair, for the initial scaling

    def keep(it, u, Jv):
        arrays = {f"s{i}": s for i, s in enumerate(S)} | {f"y{i}": y for i, y in enumerate(Y)}
        run.good(it, u, Jv, arrays=arrays, reference=stop.reference, pairs=len(S))

    with run.guard():
        if resume is not None:
            ck, u, Jv, d = _resumed(run, resume, J, stop)
            n_pairs = int(ck.state["pairs"])
            S = [np.ascontiguousarray(ck.arrays[f"s{i}"], np.float32) for i in range(n_pairs)]
            Y = [np.ascontiguousarray(ck.arrays[f"y{i}"], np.float32) for i in range(n_pairs)]
            rho = [1.0 / _dot(w, s, y) for s, y in zip(S, Y, strict=True)]
            if Y:
                yy[0] = _dot(w, Y[-1], Y[-1])
            start = ck.iteration + 1
        else:
            u, Jv, d = _start(J, u0, u_max, "disk", rec, stop)
            start = 1
            for s_, y_ in (pairs or [])[-m:]:
                s_ = np.ascontiguousarray(s_, np.float32)
                y_ = np.ascontiguousarray(y_, np.float32)
                if s_.shape != J.shape or y_.shape != J.shape:
                    raise ShapeError(f"pairs hold arrays of shape {s_.shape}, {y_.shape}; "
                                     f"they must be controls of this problem, {J.shape}")
                sy = _dot(w, s_, y_)
                if sy > 0:
                    S.append(s_)
                    Y.append(y_)
                    rho.append(1.0 / sy)
                    yy[0] = _dot(w, y_, y_)
        keep(start - 1, u, Jv)
        g = d / w
        for it in range(start, maxiter + 1):
            why = stop.reason()
            if why:
                out = run.finish(rec.result(u, Jv, CONVERGED, why, method, stop.reference))
                out.pairs = list(zip(S, Y, strict=True))
                return out
            r_rel = rec.history["residual"][-1] / max(stop.reference, 1e-300)
            Z = _free(u, g, u_max, u_max * min(1e-3, r_rel))
            gamma0 = 0.1 * u_max / max(float(np.max(np.abs(g))), 1e-300)
            gamma = 1.0 / (rho[-1] * yy[0]) if S else gamma0
            dirn = -Z(_two_loop(Z(g), S, Y, rho, w, gamma))
            if not _dot(w, g, dirn) < 0.0:
                # the curvature model points uphill on the free directions: start afresh
                S.clear()
                Y.clear()
                rho.clear()
                dirn = -gamma0 * Z(g)
            t = 1.0
            for _ in range(_MAX_HALVINGS):
                un = project(u + t * dirn, u_max)
                Jn, dn = _evaluate(J, un)
                if Jn <= Jv + _ARMIJO * _dot(w, g, un - u):
                    break
                t *= 0.5
            else:
                return run.finish(rec.result(
                    u, Jv, LINE_SEARCH,
                    f"iteration {it}: the projected line search could not decrease J in "
                    f"{_MAX_HALVINGS} halvings of the step (is the derivative consistent with "
                    f"J?)", method, stop.reference))
            s, y = un - u, (dn - d) / w
            ss = _dot(w, s, s)
            # the pairs are kept in single precision: they only shape the metric, and
            # the two-loop recursion over them is bound by memory traffic
            s32, y32 = s.astype(np.float32), y.astype(np.float32)
            sy, y2 = _dot(w, s32, y32), _dot(w, y32, y32)
            if sy > 1e-12 * np.sqrt(_dot(w, s32, s32) * y2):
                S.append(s32)
                Y.append(y32)
                rho.append(1.0 / sy)
                yy[0] = y2
                if len(S) > m:
                    S.pop(0)
                    Y.pop(0)
                    rho.pop(0)
            step = np.sqrt(ss)
            u, Jv, d, g = un, Jn, dn, dn / w
            rec(u, Jv, d, step)
            keep(it, u, Jv)
    out = _finish(run, rec, stop, u, Jv, maxiter, method)
    out.pairs = list(zip(S, Y, strict=True))
    return out


# ---------------------------------------------------------- projected gradient


def projected_gradient(J: ReducedFunctional, u0: np.ndarray, *, u_max: float | None = None,
                       kind: str = "disk", maxiter: int = 200, rtol: float = 1e-6,
                       atol: float = 0.0, ftol: float = 0.0, window: int = 10,
                       reference_residual: float | None = None, callback=None,
                       checkpoint=None, checkpoint_every: int = 5, resume=None,
                       scenario: dict | None = None,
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
    rtol, atol, ftol, window, reference_residual
        Stopping tests, as for :func:`projected_lbfgs`.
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
    u_max, maxiter = _common(J, u_max, maxiter)
    check_kind(kind)
    w = _weight(J)
    rec = _Recorder(J, u_max, kind, callback)
    stop = _Stop(rec, rtol, atol, ftol, window, reference_residual)
    run = _Run(method, rec, checkpoint, checkpoint_every, scenario, rng)
    start = 1
    with run.guard():
        if resume is not None:
            ck, u, Jv, d = _resumed(run, resume, J, stop)
            alpha = float(ck.state["alpha"])
            start = ck.iteration + 1
        else:
            u, Jv, d = _start(J, u0, u_max, kind, rec, stop)
            alpha = 1.0 / max(float(np.max(np.abs(d / w))), 1e-300) * 0.1 * u_max
        run.good(start - 1, u, Jv, alpha=alpha, reference=stop.reference)
        g = d / w
        for it in range(start, maxiter + 1):
            why = stop.reason()
            if why:
                return run.finish(rec.result(u, Jv, CONVERGED, why, method, stop.reference))
            for _ in range(40):
                un = project(u - alpha * g, u_max, kind)
                Jn, _d = _evaluate(J, un, derivative=False)
                if Jn <= Jv + _ARMIJO * float(np.sum(d * (un - u))):
                    break
                alpha *= 0.5
            else:
                return run.finish(rec.result(
                    u, Jv, LINE_SEARCH,
                    f"iteration {it}: the line search could not decrease J in 40 halvings "
                    f"of the step (is the derivative consistent with J?)", method,
                    stop.reference))
            Jn, dn = _evaluate(J, un)
            s = un - u
            y = (dn - d) / w
            sy = w * float(np.sum(s * y))
            step = float(np.sqrt(w * np.sum(s * s)))
            alpha = (w * float(np.sum(s * s)) / sy) if sy > 0 else 2 * alpha
            u, Jv, d, g = un, Jn, dn, dn / w
            rec(u, Jv, d, step)
            run.good(it, u, Jv, alpha=alpha, reference=stop.reference)
    return _finish(run, rec, stop, u, Jv, maxiter, method)


# --------------------------------------------------------------------- L-BFGS-B


def lbfgsb(J: ReducedFunctional, u0: np.ndarray, *, u_max: float | None = None,
           maxiter: int = 200, rtol: float = 1e-6, atol: float = 0.0, ftol: float = 0.0,
           window: int = 10, reference_residual: float | None = None, m: int = 10,
           callback=None, checkpoint=None, checkpoint_every: int = 5, resume=None,
           scenario: dict | None = None,
           rng: np.random.Generator | None = None) -> OptimizeResult:
    """L-BFGS-B (scipy) on the box ``|u_x|, |u_y| <= u_max`` — an explicit opt-in.

    The box contains the speed disk but is *not* admissible: a control at its
    corner moves mass at ``sqrt(2) u_max``, faster than the vehicles can go.
    Calling this optimiser warns; use :func:`projected_lbfgs` for the disk.

    Parameters
    ----------
    rtol, atol, ftol, window, reference_residual
        Stopping tests, as for :func:`projected_lbfgs` (with the box residual).
    checkpoint, checkpoint_every, resume, scenario, rng
        As for :func:`projected_gradient`. ``maxiter`` counts the iterations
        before the checkpoint too.

    Notes
    -----
    The bounds are passed to scipy as arrays (``scipy.optimize.Bounds``).
    Resuming restarts L-BFGS-B from the checkpoint's control with an empty
    curvature memory, so the resumed iterates differ from an uninterrupted run;
    both reach the same optimum within the stopping tolerance. If scipy stops
    before ``maxiter`` without a stopping test passing (its line search
    failed), the status is ``"line_search_failed"``, never ``"converged"``.
    """
    from scipy.optimize import Bounds
    from scipy.optimize import minimize as sp_minimize

    warnings.warn(
        "lbfgsb bounds each component, |u_x|, |u_y| <= u_max: the box lets the density move "
        "at sqrt(2) u_max, faster than the vehicles; its result is not admissible for the "
        "speed disk. Use projected_lbfgs (the default) for |u| <= u_max.",
        UserWarning, stacklevel=2,
    )
    method = "lbfgsb"
    u_max, maxiter = _common(J, u_max, maxiter)
    shape = J.shape
    rec = _Recorder(J, u_max, "box", callback)
    stop = _Stop(rec, rtol, atol, ftol, window, reference_residual)
    run = _Run(method, rec, checkpoint, checkpoint_every, scenario, rng)
    w = _weight(J)

    class _Done(Exception):
        pass

    with run.guard():
        if resume is not None:
            ck, u0, J0, d0 = _resumed(run, resume, J, stop)
            done = ck.iteration
        else:
            u0, J0, d0 = _start(J, u0, u_max, "box", rec, stop)
            done = 0
        run.good(done, u0.copy(), J0, reference=stop.reference)
        state = {"u": u0.copy(), "J": J0, "d": d0, "it": done, "why": None}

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
        bounds = Bounds(np.full(n, -u_max), np.full(n, u_max))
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


# -------------------------------------------------------------------- the sweep


def _effort_weight(objective) -> float:
    terms = objective.terms if isinstance(objective, WeightedSum) else [(1.0, objective)]
    eps = sum(w * t.eps for w, t in terms if isinstance(t, ControlEffort))
    return float(eps)


def fbsm(J: ReducedFunctional, u0: np.ndarray, *, eps: float | None = None,
         u_max: float | None = None, maxiter: int = 200, rtol: float = 1e-6,
         atol: float = 0.0, ftol: float = 0.0, window: int = 10,
         reference_residual: float | None = None, memory: int = 5, callback=None,
         checkpoint=None, checkpoint_every: int = 5, resume=None, scenario: dict | None = None,
         rng: np.random.Generator | None = None) -> OptimizeResult:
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
    checkpoint, checkpoint_every, resume, scenario, rng
        As for :func:`projected_gradient`; the checkpoint also holds the
        proximal step and the Anderson memory, so a resumed sweep takes exactly
        the iterates of an uninterrupted one.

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
    when it decreases J by at least ``1e-4 <g, u - v>``; otherwise the plain
    update ``u + omega (v - u)`` is taken, omega halved from 1 until the
    Armijo test on J passes, and the Anderson memory is cleared. The memory is
    also cleared when alpha changes by more than a factor 2 (the map changed).
    """
    method = "fbsm"
    eps = _effort_weight(J.objective) if eps is None else float(eps)
    if not eps > 0:
        raise ValidationError(
            "FBSM needs a control-effort term (eps/2) phi |u|^2 with eps > 0 in the "
            "objective, so that dH/du = 0 has a pointwise solution; add ControlEffort(eps) "
            "(the scenario key control_effort) or use projected_lbfgs"
        )
    u_max, maxiter = _common(J, u_max, maxiter)
    if isinstance(memory, bool) or not isinstance(memory, int | np.integer) or memory < 0:
        raise ValidationError(f"memory={memory!r} must be an integer >= 0 (sweeps kept)")
    w = _weight(J)
    rec = _Recorder(J, u_max, "disk", callback)
    stop = _Stop(rec, rtol, atol, ftol, window, reference_residual)
    run = _Run(method, rec, checkpoint, checkpoint_every, scenario, rng)
    U: list[np.ndarray] = []  # past controls and their sweep residuals
    F: list[np.ndarray] = []

    def curvature(u):
        return eps * J.state(u)[:-1, None]

    def sweep(u, g, alpha):
        return project(u - g / (1.0 / alpha + curvature(u)), u_max) - u

    def keep(it, u, Jv, alpha):
        arrays = {f"u{i}": a for i, a in enumerate(U)} | {f"f{i}": a for i, a in enumerate(F)}
        run.good(it, u, Jv, arrays=arrays, alpha=alpha, reference=stop.reference, kept=len(U))

    with run.guard():
        if resume is not None:
            ck, u, Jv, d = _resumed(run, resume, J, stop)
            alpha = float(ck.state["alpha"])
            U = [np.asarray(ck.arrays[f"u{i}"]) for i in range(int(ck.state["kept"]))]
            F = [np.asarray(ck.arrays[f"f{i}"]) for i in range(int(ck.state["kept"]))]
            start = ck.iteration + 1
        else:
            u, Jv, d = _start(J, u0, u_max, "disk", rec, stop)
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
                G += 1e-10 * np.trace(G) * np.eye(len(G))
                gam = np.linalg.solve(G, A @ f.ravel())
                cand = project(u + f - np.tensordot(gam, dU + dF, axes=1), u_max)
                Jn, dn = _evaluate(J, cand)
                if Jn <= Jv + _ARMIJO * _dot(w, g, f):
                    un, accepted = cand, True
            if not accepted:
                U.clear()
                F.clear()
                omega = 1.0
                for _ in range(_MAX_HALVINGS):
                    un = u + omega * f
                    Jn, dn = _evaluate(J, un)
                    if Jn <= Jv + _ARMIJO * omega * _dot(w, g, f):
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
            sy = _dot(w, s, y)
            if sy > 0:
                a_new = _dot(w, s, s) / sy
                if not alpha / 2 <= a_new <= 2 * alpha:
                    U.clear()
                    F.clear()
                alpha = a_new
            step = np.sqrt(_dot(w, s, s))
            u, Jv, d, g = un, Jn, dn, dn / w
            f = sweep(u, g, alpha)
            rec(u, Jv, d, step)
            keep(it, u, Jv, alpha)
    return _finish(run, rec, stop, u, Jv, maxiter, method)


# ------------------------------------------------------------------ dispatch

#: optimiser names -> functions
METHODS = {"projected_lbfgs": projected_lbfgs, "projected_gradient": projected_gradient,
           "fbsm": fbsm, "lbfgsb": lbfgsb}
#: other spellings, scipy's among them -> names
ALIASES = {"plbfgs": "projected_lbfgs", "projected-lbfgs": "projected_lbfgs",
           "L-BFGS-B": "lbfgsb", "l-bfgs-b": "lbfgsb", "LBFGSB": "lbfgsb",
           "SPG": "projected_gradient", "spg": "projected_gradient",
           "projected-gradient": "projected_gradient", "FBSM": "fbsm", "sweep": "fbsm"}


def method_name(method: str) -> str:
    """The optimiser name of ``method`` (one of :data:`METHODS` or :data:`ALIASES`)."""
    if method in METHODS:
        return method
    if method in ALIASES:
        return ALIASES[method]
    raise ValidationError(
        f"unknown optimiser {method!r}: allowed values are {sorted(METHODS)} (or the spellings "
        f"{sorted(ALIASES)}){did_you_mean(method, list(METHODS) + list(ALIASES))}"
    )


def minimize(J: ReducedFunctional, u0: np.ndarray, method: str = "projected_lbfgs", **kwargs):
    """Minimise J with the named optimiser (``"projected_lbfgs"`` by default).

    ``method`` also accepts scipy's spellings (``"L-BFGS-B"``) and the aliases
    in :data:`ALIASES`.
    """
    return METHODS[method_name(method)](J, u0, **kwargs)
