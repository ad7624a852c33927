"""Projected L-BFGS on the speed disk, the default optimiser."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import numpy as np

import adjointdoc.optimize.loop as loop
from adjointdoc._kernels.linalg import (
    axpy,
    axpy_dot,
    density_metric,
    dot,
    dot_cells,
    dot_step,
    free_directions,
    pair_into,
    push_active_radial,
    scale_cells,
    step_project_disk,
)
from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.choices import check_choice
from adjointdoc.controls import zero_on_land
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.optimize.result import CONVERGED, OptimizeResult
from adjointdoc.optimize.strategies import Checkpointing, LineSearch

__all__ = ["projected_lbfgs", "SCALINGS", "DENSITY_SHIFT"]

#: the start matrix H0 of the L-BFGS recursion: ``gamma D`` with the density scaling
#: D, or ``gamma I``
SCALINGS = ("density", "scalar")
#: the density scaling's shift, in units of the mean density: ``D = 1 / (phi + c mean phi)``
#: (in prototype runs 0.1, 0.3 and 1 took 61, 61 and 60 iterations on the paper's
#: finest grid, the scalar start 68, and all three ended at a lower J than it)
DENSITY_SHIFT = 0.3
#: width of the epsilon-active band below the rim, in units of u_max. A cell in it
#: whose descent points out of the disk moves along the rim in the quasi-Newton step
#: and takes the scaled gradient step outward (cut at the rim by the projection). A
#: fixed band, not one that shrinks with the residual: a cell left free just inside
#: the rim is carried past it by the quasi-Newton step, the projection cuts the step,
#: and the line search must halve it (the measurements are in
#: ``docs/devnotes/optimisation.md``).
ACTIVE_BAND = 1e-2


def _free(u: np.ndarray, g: np.ndarray, u_max: float, eps: float):
    """The map onto the free directions: radial parts removed on the active rim.

    A cell is active when ``|u| >= u_max - eps`` and ``-g`` points out of the
    disk there; its free direction is the tangent of the rim.
    """
    K = u.shape[0]
    cells = (K, 2, -1)

    def Z(v):
        out = np.empty_like(v)
        free_directions(v.reshape(cells), u.reshape(cells), g.reshape(cells), u_max, eps,
                        out.reshape(cells))
        return out

    return Z


def _two_loop(q: np.ndarray, S: list, Y: list, rho: list, w: float,
              start: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """L-BFGS two-loop recursion ``H q`` in the L2 metric (Nocedal & Wright, Alg. 7.4).

    ``rho[i] = 1 / <s_i, y_i>``; ``start(v)`` applies the start matrix H0 to v
    in place and returns it. Each update of q and the next inner product share
    one pass over memory. q (a fresh array of the caller's) may be overwritten;
    the result is returned.
    """
    f = q.reshape(-1)  # q is the caller's fresh Z g: updated in place
    m = len(S)
    if m == 0:
        return start(q)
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
    start(q)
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
                    checkpointing: Checkpointing | None = None,
                    line_search: LineSearch | None = None,
                    pairs: list | None = None, scaling: str = "density",
                    density_shift: float = DENSITY_SHIFT) -> OptimizeResult:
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
    checkpointing : Checkpointing, optional
        As for :func:`projected_gradient`; the checkpoint also holds the
        curvature pairs, so a resumed run takes exactly the iterates of an
        uninterrupted one.
    line_search : LineSearch, optional
        Armijo constant and halvings (default ``LineSearch()``: 1e-4, 30).
    pairs : list of (s, y), optional
        Curvature pairs to start the memory with (oldest first), e.g. those of
        a coarser grid interpolated to this one; pairs without ``<s, y> > 0``
        are dropped.
    scaling : {"density", "scalar"}
        The start matrix of the recursion: ``H0 = gamma D`` with
        ``D = 1 / (phi_bar + density_shift mean(phi))`` per interval and cell
        (``phi_bar`` the interval's mean density at the current iterate), or
        ``H0 = gamma I``.
    density_shift : float
        The shift of the density scaling, in units of the mean density (> 0).

    Returns
    -------
    OptimizeResult
        ``result.pairs`` holds the final curvature pairs (oldest first).

    Notes
    -----
    Every iterate is on the disk. The direction is ``d = -Z H Z g`` where H is
    the L-BFGS inverse Hessian of the L2 metric, started from ``H0 = gamma D``
    (``gamma = <s, y> / <y, D y>`` of the newest pair), and Z removes the
    radial component in the cells of
    the epsilon-active set: ``|u| >= u_max - eps`` with ``-g`` pointing out of
    the disk, ``eps = ACTIVE_BAND u_max``; there d gets instead the radial part
    of the scaled gradient step ``-gamma D g`` (Bertsekas' two-metric
    projection, with the disk's normal in place of a coordinate axis). The step
    ``u+ = P(u + t d)`` is accepted when
    ``J(u+) <= J(u) + c <g, u+ - u>`` (``c = line_search.armijo``; t halved from 1
    otherwise, at most ``line_search.max_halvings`` times); a pair (s, y) enters
    the memory when ``<s, y>`` is positive. If d is not a descent direction the
    memory is dropped and d = -D g (scaled so
    that the largest change is 0.1 u_max).

    With a land mask on the problem the controls of land cells stay zero: the
    start is projected with them zeroed, g and every pair are zero there (given
    pairs are zeroed on land), and so is the direction.

    Why the density scaling: the control acts through the flux ``phi u``, so
    the derivative in a cell scales with its density (the effort's Hessian is
    exactly ``eps phi``), and over a density that spans orders of magnitude the
    L2 curvature does too. ``D`` undoes that scale per cell; the shift keeps
    it bounded in empty cells. Being one factor per cell for both components,
    it commutes with Z and with the disk projection. On the paper's scenario
    it reaches the same J in far fewer iterations than the scalar start
    ``gamma I`` (``docs/optimisation.md``).
    """
    method = "projected_lbfgs"
    u_max, maxiter = loop.check_run_args(J, u_max, maxiter)
    if isinstance(m, bool) or not isinstance(m, int | np.integer) or m < 1:
        raise ValidationError(f"m={m!r} curvature pairs must be an integer >= 1 (e.g. m=10)")
    check_choice("scaling", scaling, SCALINGS)
    if (isinstance(density_shift, bool) or not isinstance(density_shift, int | float)
            or not (np.isfinite(density_shift) and density_shift > 0)):
        raise ValidationError(f"density_shift={density_shift!r} must be a finite number > 0 "
                              f"(in units of the mean density, e.g. {DENSITY_SHIFT})")
    density = scaling == "density"
    w = loop.l2_weight(J)
    rec, stop, run = loop.open_run(J, method, u_max, "disk", callback, rtol, atol, ftol, window,
                                   reference_residual, checkpointing)
    ls = LineSearch() if line_search is None else line_search
    land = loop.land_of(J)
    S: list[np.ndarray] = []
    Y: list[np.ndarray] = []
    rho: list[float] = []  # 1 / <s, y> of each pair
    yy = [1.0]  # <y, y> of the newest pair, for the initial scaling
    spare: list[tuple[np.ndarray, np.ndarray]] = []  # rows for the next pair

    K = J.shape[0]
    cells = (K, 2, -1)
    band = u_max * ACTIVE_BAND  # the epsilon of the active set, for Z and the radial step
    D = np.empty((K, J.shape[2] * J.shape[3])) if density else None
    ones = None if density else np.ones((K, J.shape[2] * J.shape[3]))  # D of the scalar start

    def h0(v, gamma):
        """``v = gamma D v`` (or ``gamma v``) in place: the start matrix."""
        if D is None:
            v *= gamma
        else:
            scale_cells(v.reshape(cells), gamma, D)
        return v

    def first_scale(g):
        """gamma of a start without curvature: the largest change of u is 0.1 u_max."""
        if D is None:
            big = float(np.max(np.abs(g)))
        else:
            big = float(np.max(np.abs(g).reshape(cells).max(axis=1) * D))
        return 0.1 * u_max / max(big, 1e-300)

    def keep(it, u, Jv):
        arrays = {f"s{i}": s for i, s in enumerate(S)} | {f"y{i}": y for i, y in enumerate(Y)}
        # rho and <y, y> as this run computed them (in pair_into's pass): recomputed
        # from the stored pairs by another loop, they can differ in the last bit, and
        # the resumed run would then leave the iterates of the uninterrupted one
        run.good(it, u, Jv, arrays=arrays, reference=stop.reference, pairs=len(S),
                 rho=list(rho), yy=yy[0])

    with run.guard():
        if run.resume_from is not None:
            ck, u, Jv, d = loop.resume_run(run, J, stop, keep_state=density)
            n_pairs = int(ck.state["pairs"])
            S = [np.ascontiguousarray(ck.arrays[f"s{i}"], np.float32) for i in range(n_pairs)]
            Y = [np.ascontiguousarray(ck.arrays[f"y{i}"], np.float32) for i in range(n_pairs)]
            if "rho" in ck.state:
                rho = [float(r) for r in ck.state["rho"]]
                yy[0] = float(ck.state["yy"])
            else:  # a checkpoint that predates them: the same to round-off
                rho = [1.0 / loop.l2_dot(w, s, y) for s, y in zip(S, Y, strict=True)]
                if Y:
                    yy[0] = loop.l2_dot(w, Y[-1], Y[-1])
            start = ck.iteration + 1
        else:
            u, Jv, d = loop.start_run(J, u0, u_max, "disk", rec, stop, keep_state=density)
            start = 1
            for s_, y_ in (pairs or [])[-m:]:
                s_ = np.ascontiguousarray(s_, np.float32)
                y_ = np.ascontiguousarray(y_, np.float32)
                if s_.shape != J.shape or y_.shape != J.shape:
                    raise ShapeError(f"pairs hold arrays of shape {s_.shape}, {y_.shape}; "
                                     f"they must be controls of this problem, {J.shape}")
                # pairs from elsewhere (a coarser grid) may move land controls: they act
                # on the water controls only (copies: the caller's arrays are left alone)
                s_, y_ = zero_on_land(s_, land), zero_on_land(y_, land)
                sy = loop.l2_dot(w, s_, y_)
                if sy > 0:
                    S.append(s_)
                    Y.append(y_)
                    rho.append(1.0 / sy)
                    yy[0] = loop.l2_dot(w, y_, y_)
        keep(start - 1, u, Jv)
        g = d / w
        for it in range(start, maxiter + 1):
            why = stop.reason()
            if why:
                out = run.finish(rec.result(u, Jv, CONVERGED, why, method, stop.reference))
                out.pairs = list(zip(S, Y, strict=True))
                return out
            Z = _free(u, g, u_max, band)
            if D is not None:
                # the density path of u, kept by its evaluation (u is the point evaluated last)
                phi = J.state(u)
                density_metric(phi.reshape(K + 1, -1), density_shift * float(np.mean(phi)), D)
                del phi
            if not S:
                gamma = first_scale(g)
            elif D is None:
                gamma = 1.0 / (rho[-1] * yy[0])
            else:
                y = Y[-1].reshape(cells)
                gamma = 1.0 / (rho[-1] * w * dot_cells(y, D, y))
            dirn = Z(_two_loop(Z(g), S, Y, rho, w, partial(h0, gamma=gamma)))
            np.negative(dirn, out=dirn)
            if not loop.l2_dot(w, g, dirn) < 0.0:
                # the curvature model points uphill on the free directions: start afresh
                S.clear()
                Y.clear()
                rho.clear()
                gamma = first_scale(g)
                dirn = h0(Z(g), -gamma)
            # the active cells' radial part: the scaled gradient step, out to the rim
            push_active_radial(dirn.reshape(cells), u.reshape(cells), g.reshape(cells), u_max,
                               band, gamma, ones if D is None else D)
            if land is not None:
                # zero there already, as g and every pair are; zeroed so that the
                # iterates' land controls stay zero by construction, not by arithmetic
                zero_on_land(dirn, land, copy=False)
            t = 1.0
            for _ in range(ls.max_halvings):
                un = np.empty(u.shape)
                step_project_disk(u.reshape(cells), t, dirn.reshape(cells), u_max,
                                  un.reshape(cells))
                Jn, dn = loop.evaluate(J, un, keep_state=density)
                if Jn <= Jv + ls.armijo * w * dot_step(g.reshape(-1), un.reshape(-1),
                                                       u.reshape(-1)):
                    break
                t *= 0.5
            else:
                return loop.line_search_failed(run, rec, stop, u, Jv, it, ls.max_halvings,
                                               method, "projected line search")
            # the pairs are kept in single precision: they only shape the metric, and
            # the two-loop recursion over them is bound by memory traffic. The rows of
            # the pair dropped last time are reused (no checkpoint refers to them).
            s32, y32 = spare.pop() if spare else (np.empty(J.shape, np.float32),
                                                  np.empty(J.shape, np.float32))
            ss, sy, s2, y2 = (w * x for x in pair_into(
                un.reshape(-1), u.reshape(-1), dn.reshape(-1), d.reshape(-1), 1.0 / w,
                s32.reshape(-1), y32.reshape(-1)))
            if sy > 1e-12 * np.sqrt(s2 * y2):
                S.append(s32)
                Y.append(y32)
                rho.append(1.0 / sy)
                yy[0] = y2
                if len(S) > m:
                    spare.append((S.pop(0), Y.pop(0)))
                    rho.pop(0)
            else:
                spare.append((s32, y32))
            step = np.sqrt(ss)
            u, Jv, d, g = un, Jn, dn, dn / w
            rec(u, Jv, d, step, gradient=g)
            keep(it, u, Jv)
    out = loop.finish_run(run, rec, stop, u, Jv, maxiter, method)
    out.pairs = list(zip(S, Y, strict=True))
    return out
