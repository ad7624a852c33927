"""The continuous costate PDE, discretised on its own, for comparison.

The optimisers use the exact discrete adjoint (:mod:`adjointdoc.adjoint`). This
module solves the costate equation of the corrected optimality system
(``docs/theory.md``),

    -d(lam)/dt - v . grad(lam) = dL/dphi,        lam(T) = dPhi/dphi,

by first-order upwinding backward in time, and, as an option, the seed paper's
form (16), which drops the advective term and keeps ``lam div v``:
    -d(lam)/dt = dL/dphi + lam div(v).

With the costate, the continuous reduced gradient is
``dJ/du = dL/du + phi grad(lam)`` (G = I for f = u + w).

With a land mask on the problem the coast is a wall: the upwind differences
and the costate gradient do not reach across a face touching land, the seed
form's divergence is that of the face velocities with the closed faces zero,
and the gradient is zero on land (the controls there are not variables).
"""

from __future__ import annotations

import numpy as np

from adjointdoc._kernels import transport as kt
from adjointdoc.controls import costate_gradient
from adjointdoc.errors import ValidationError
from adjointdoc.transport import TransportProblem

__all__ = ["FORMS", "continuous_costate", "continuous_gradient"]

FORMS = ("corrected", "seed")


def _grad_upwind(lam, vx, vy, dx, dy, factors=None):
    """``v . grad(lam)`` upwinded for the backward-in-time advection.

    Notes
    -----
    In reversed time the costate is carried by ``-v``: where ``v_x > 0`` the
    information comes from the right, so the forward difference is used, and
    vice versa. At a wall the missing neighbour is replaced by the cell itself
    (zero normal gradient), consistent with zero normal velocity there. With
    ``factors`` (the open-face factors of a land mask) a closed face is a wall.
    """
    fwd_x = np.zeros_like(lam)
    bwd_x = np.zeros_like(lam)
    fwd_x[:, :-1] = (lam[:, 1:] - lam[:, :-1]) / dx
    bwd_x[:, 1:] = (lam[:, 1:] - lam[:, :-1]) / dx
    fwd_y = np.zeros_like(lam)
    bwd_y = np.zeros_like(lam)
    fwd_y[:-1] = (lam[1:] - lam[:-1]) / dy
    bwd_y[1:] = (lam[1:] - lam[:-1]) / dy
    if factors is not None:
        ox, oy = factors
        fwd_x[:, :-1] *= ox[:, 1:-1]
        bwd_x[:, 1:] *= ox[:, 1:-1]
        fwd_y[:-1] *= oy[1:-1]
        bwd_y[1:] *= oy[1:-1]
    gx = np.where(vx > 0, fwd_x, bwd_x)
    gy = np.where(vy > 0, fwd_y, bwd_y)
    return vx * gx + vy * gy


def _divergence(vx, vy, dx, dy):
    return np.gradient(vx, dx, axis=1) + np.gradient(vy, dy, axis=0)


def _face_divergence(ax, ay, dx, dy):
    """Divergence of face velocities (ny, nx+1) and (ny+1, nx) per cell."""
    return np.diff(ax, axis=1) / dx + np.diff(ay, axis=0) / dy


def continuous_costate(problem: TransportProblem, u: np.ndarray, dJ_dphi: np.ndarray, *,
                       form: str = "corrected", substeps: int | None = None) -> np.ndarray:
    """Solve the costate PDE backward over the horizon.

    Parameters
    ----------
    problem : TransportProblem
    u : ndarray, shape (K, 2, ny, nx)
    dJ_dphi : ndarray, shape (K + 1, ny, nx)
        The objective's discrete partial derivatives (as for the discrete
        adjoint). They are turned into the PDE data: the terminal value
        ``lam(T) = dJ/dphi_K / dA`` and the running source
        ``dL/dphi = dJ/dphi_k / (dA Dt)`` on interval k.
    form : {"corrected", "seed"}
    substeps : int, optional
        Backward substeps per interval (default: the forward count).

    Returns
    -------
    ndarray, shape (K + 1, ny, nx)
        ``lam`` at the interval boundaries.
    """
    if form not in FORMS:
        raise ValidationError(f"unknown costate form {form!r}: allowed values are {list(FORMS)}")
    g = problem.grid
    K = problem.n_intervals
    s = problem.substeps if substeps is None else int(substeps)
    dt = problem.interval / s
    v = problem.velocity(u)
    factors = problem.face_factors
    faces = problem.faces(u) if (factors is not None and form == "seed") else None
    lam = np.empty((K + 1,) + g.shape)
    lam[K] = dJ_dphi[K] / g.cell_area
    cur = lam[K].copy()
    for k in range(K - 1, -1, -1):
        vx, vy = v[k, 0], v[k, 1]
        src = dJ_dphi[k] / problem.l2_weight
        if form != "seed":
            div = None
        elif faces is None:
            div = _divergence(vx, vy, g.dx, g.dy)
        else:
            div = _face_divergence(faces[0][k], faces[1][k], g.dx, g.dy)
        for _ in range(s):
            if form == "corrected":
                cur = cur + dt * (_grad_upwind(cur, vx, vy, g.dx, g.dy, factors) + src)
            else:
                cur = cur + dt * (cur * div + src)
        lam[k] = cur
    return lam


def continuous_gradient(problem: TransportProblem, phi0: np.ndarray, u: np.ndarray, objective,
                        *, form: str = "corrected") -> np.ndarray:
    """L2 reduced gradient ``dL/du + phi grad(lam)`` from the continuous costate.

    Returns
    -------
    ndarray, shape (K, 2, ny, nx)
        Comparable with ``ReducedFunctional.gradient``.

    Notes
    -----
    On interval k the product ``phi grad(lam)`` is averaged over the substeps,
    with the forward substep densities (recomputed) and the costate
    interpolated linearly in time between ``lam_k`` and ``lam_{k+1}``. With land
    the gradient of the costate stops at the coast (``costate_gradient(...,
    land)``) and the result is zero on land.
    """
    g = problem.grid
    K, s = problem.n_intervals, problem.substeps
    phi = problem.forward(phi0, u)
    _, dphi, du = objective.value_and_derivative(phi, u, problem)
    lam = continuous_costate(problem, u, dphi, form=form)
    ax, ay = problem.faces(u)
    sch, lim, stp = problem.discretization.codes()
    store = np.empty((s,) + g.shape)
    no_stages = np.empty((0,) + g.shape)
    out = np.empty(g.shape)
    grad = np.zeros(problem.control_shape)
    for k in range(K):
        kt.advance(phi[k], ax[k], ay[k], problem.dt / g.dx, problem.dt / g.dy, s, sch, lim, stp,
                   out, store, no_stages)
        for m in range(s):
            w = (m + 0.5) / s
            lam_t = (1 - w) * lam[k] + w * lam[k + 1]
            grad[k] += store[m][None] * costate_gradient(lam_t, g, problem.land) / s
    if du is not None:
        grad += du / problem.l2_weight
    if problem.land is not None:
        grad[:, :, problem.land] = 0.0
    return grad
