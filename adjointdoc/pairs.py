"""Forward/adjoint pairs of the kernels, registered for the dot test.

:data:`PAIRS` maps a name to a function of a random generator that returns
``(<J dx, y>, <dx, J^T y>)``, where ``J dx`` is the tangent-linear map (the
NumPy twin, itself checked against finite differences in the tests) and
``J^T y`` is the Numba adjoint. :func:`adjointdoc.verification.dot_test` runs
them all. The transport pairs also take the keywords ``ny``, ``nx``, ``scale``
(of the face velocities), ``cx``, ``cy`` and ``nsub``, which the property tests
draw at random. A new forward kernel without an entry in :data:`COVERS` fails
``tests/test_adjoint.py``.

The registry sits outside :mod:`adjointdoc._kernels` because it draws on the
package (the twins, the public face maps), and the kernels import nothing
from it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from adjointdoc._kernels import detection as kd
from adjointdoc._kernels import effort as ke
from adjointdoc._kernels import reference as R
from adjointdoc._kernels import transport as kt
from adjointdoc._kernels.faces import cell_to_face, cell_to_face_adjoint

__all__ = ["PAIRS", "COVERS", "register_pair", "face_states_pair", "effort_pair",
           "front_fields_pair", "correlate_front_pair"]

#: name -> function(rng) returning (<A x, y>, <x, A^T y>)
PAIRS: dict[str, Callable[[np.random.Generator], tuple[float, float]]] = {}


def register_pair(name: str):
    """Decorator: register a forward/adjoint pair for :func:`adjointdoc.verification.dot_test`."""

    def wrap(fn):
        PAIRS[name] = fn
        return fn

    return wrap


#: forward kernels of ``adjointdoc._kernels.transport`` and ``.effort`` and the pairs covering them
COVERS = {
    "donor_step": ["donor_step", "donor_step/cells"],
    "donor_step_parallel": ["donor_step_parallel", "donor_step_parallel/cells"],
    "muscl_step": ["muscl_step/minmod", "muscl_step/vanleer", "muscl_step/vanleer/frozen"],
    "muscl_step_parallel": ["muscl_step_parallel/minmod", "muscl_step_parallel/vanleer",
                            "muscl_step_parallel/vanleer/frozen"],
    "substep": ["substep/ssprk2/donor", "substep/ssprk2/muscl"],
    "advance": ["advance/euler/donor", "advance/ssprk2/muscl", "advance/ssprk2/muscl/stages"],
    "advance_threaded": ["advance_threaded/ssprk2/muscl", "advance_threaded/euler/donor",
                         "advance_threaded/ssprk2/donor/stages"],
    "cell_to_face": ["cell_to_face"],
    "faces_from_cells": ["faces_from_cells"],
    "face_states": ["face_states/donor", "face_states/muscl/minmod", "face_states/muscl/vanleer",
                    "face_states/muscl/vanleer/frozen"],
    "effort_path": ["effort_path/donor", "effort_path/muscl/vanleer"],
    "effort_path_parallel": ["effort_path_parallel/muscl/vanleer"],
}

CX, CY = 0.09, 0.07


def _inputs(rng, ny=13, nx=17, scale=1.0):
    phi = rng.random((ny, nx)) + 0.1
    ax = rng.standard_normal((ny, nx + 1)) * scale
    ay = rng.standard_normal((ny + 1, nx)) * scale
    ax[:, [0, -1]] = 0.0
    ay[[0, -1], :] = 0.0
    dphi = rng.standard_normal((ny, nx))
    dax = rng.standard_normal(ax.shape)
    day = rng.standard_normal(ay.shape)
    dax[:, [0, -1]] = 0.0
    day[[0, -1], :] = 0.0
    lam = rng.standard_normal((ny, nx))
    return phi, ax, ay, dphi, dax, day, lam


def _step_pair(scheme, limiter, frozen, parallel):
    def pair(rng, *, ny=13, nx=17, scale=1.0, cx=CX, cy=CY, nsub=1):
        # nsub: accepted for a uniform signature; one step has no substeps
        phi, ax, ay, dphi, dax, day, lam = _inputs(rng, ny, nx, scale)
        tl = R.euler_step_tlm(phi, ax, ay, dphi, dax, day, cx, cy, scheme, limiter, frozen)
        pb = np.empty_like(phi)
        axb = np.zeros_like(ax)
        ayb = np.zeros_like(ay)
        if scheme == kt.DONOR:
            f = kt.donor_step_adjoint_parallel if parallel else kt.donor_step_adjoint
            f(phi, ax, ay, lam, cx, cy, pb, axb, ayb, None, 1.0, False)
        else:
            f = kt.muscl_step_adjoint_parallel if parallel else kt.muscl_step_adjoint
            f(phi, ax, ay, lam, cx, cy, limiter, frozen, pb, axb, ayb, np.empty((0, 0)), 1.0,
              False)
        return float(np.sum(tl * lam)), float(np.sum(dphi * pb) + np.sum(dax * axb)
                                                + np.sum(day * ayb))

    return pair


def _cell_step_pair(parallel):
    """The donor step on the faces of cell velocities, against its fused transpose."""

    def pair(rng, *, ny=13, nx=17, scale=1.0, cx=CX, cy=CY, nsub=1):
        phi = rng.random((ny, nx)) + 0.1
        u, du = rng.standard_normal((2, 2, ny, nx)) * scale
        dphi, lam, src = rng.standard_normal((3, ny, nx))
        (ax, ay), (dax, day) = cell_to_face(u), cell_to_face(du)
        tl = R.euler_step_tlm(phi, ax, ay, dphi, dax, day, cx, cy, kt.DONOR, kt.MINMOD, False)
        lam_out, ub = np.empty_like(phi), np.empty_like(u)
        f = kt.donor_step_adjoint_cells_parallel if parallel else kt.donor_step_adjoint_cells
        f(phi, u, lam, cx, cy, lam_out, ub, src)
        # lam_out carries the source on top of the transpose
        return float(np.sum(tl * lam)), float(np.sum(dphi * (lam_out - src)) + np.sum(du * ub))

    return pair


for _par, _name in ((False, "donor_step"), (True, "donor_step_parallel")):
    register_pair(_name)(_step_pair(kt.DONOR, kt.MINMOD, False, _par))
    register_pair(f"{_name}/cells")(_cell_step_pair(_par))
for _par, _base in ((False, "muscl_step"), (True, "muscl_step_parallel")):
    register_pair(f"{_base}/minmod")(_step_pair(kt.MUSCL, kt.MINMOD, False, _par))
    register_pair(f"{_base}/vanleer")(_step_pair(kt.MUSCL, kt.VANLEER, False, _par))
    register_pair(f"{_base}/vanleer/frozen")(_step_pair(kt.MUSCL, kt.VANLEER, True, _par))


def _substep_pair(scheme):
    def pair(rng, *, ny=13, nx=17, scale=0.5, cx=CX, cy=CY, nsub=1):
        phi, ax, ay, dphi, dax, day, lam = _inputs(rng, ny, nx, scale)
        tl = R.substep_tlm(phi, ax, ay, dphi, dax, day, cx, cy, scheme, kt.VANLEER, kt.SSPRK2)
        pb = np.empty_like(phi)
        axb = np.zeros_like(ax)
        ayb = np.zeros_like(ay)
        kt.substep_adjoint(phi, ax, ay, lam, cx, cy, scheme, kt.VANLEER, kt.SSPRK2, False,
                           pb, axb, ayb, np.empty_like(phi), np.empty_like(phi))
        return float(np.sum(tl * lam)), float(np.sum(dphi * pb) + np.sum(dax * axb)
                                                + np.sum(day * ayb))

    return pair


register_pair("substep/ssprk2/donor")(_substep_pair(kt.DONOR))
register_pair("substep/ssprk2/muscl")(_substep_pair(kt.MUSCL))


def _advance_pair(scheme, stepper, threaded, stages=False):
    def pair(rng, *, ny=13, nx=17, scale=0.5, cx=CX, cy=CY, nsub=4):
        phi, ax, ay, dphi, dax, day, lam = _inputs(rng, ny, nx, scale)
        # tangent of nsub substeps by the chain rule on the NumPy twins
        p, dp = phi, dphi
        for _ in range(nsub):
            dp = R.substep_tlm(p, ax, ay, dp, dax, day, cx, cy, scheme, kt.VANLEER, stepper)
            p = R.substep(p, ax, ay, cx, cy, scheme, kt.VANLEER, stepper)
        store = np.empty((nsub,) + phi.shape)
        out = np.empty_like(phi)
        fwd = kt.advance_threaded if threaded else kt.advance
        bwd = kt.advance_adjoint_threaded if threaded else kt.advance_adjoint
        # with ``stages`` the forward keeps the SSP-RK2 stages and the adjoint uses them
        stg = np.empty(((nsub if stages else 0),) + phi.shape)
        fwd(phi, ax, ay, cx, cy, nsub, scheme, kt.VANLEER, stepper, out, store, stg)
        pb = np.empty_like(phi)
        axb = np.zeros_like(ax)
        ayb = np.zeros_like(ay)
        # the signature of the backward sweep's call, with a zero source (adds 0 exactly)
        bwd(store, ax, ay, lam, cx, cy, scheme, kt.VANLEER, stepper, False, pb, axb, ayb, stg,
            np.zeros_like(phi), False, True)
        return float(np.sum(dp * lam)), float(np.sum(dphi * pb) + np.sum(dax * axb)
                                               + np.sum(day * ayb))

    return pair


register_pair("advance/euler/donor")(_advance_pair(kt.DONOR, kt.EULER, False))
register_pair("advance/ssprk2/muscl")(_advance_pair(kt.MUSCL, kt.SSPRK2, False))
register_pair("advance_threaded/ssprk2/muscl")(_advance_pair(kt.MUSCL, kt.SSPRK2, True))
register_pair("advance_threaded/euler/donor")(_advance_pair(kt.DONOR, kt.EULER, True))
register_pair("advance/ssprk2/muscl/stages")(_advance_pair(kt.MUSCL, kt.SSPRK2, False,
                                                          stages=True))
register_pair("advance_threaded/ssprk2/donor/stages")(_advance_pair(kt.DONOR, kt.SSPRK2, True,
                                                                    stages=True))


@register_pair("cell_to_face")
def _cell_to_face_pair(rng):
    u = rng.standard_normal((2, 2, 9, 11))
    ax, ay = cell_to_face(u)
    bx, by = rng.standard_normal(ax.shape), rng.standard_normal(ay.shape)
    return float(np.sum(ax * bx) + np.sum(ay * by)), float(np.sum(u * cell_to_face_adjoint(bx, by)))


@register_pair("faces_from_cells")
def _faces_kernel_pair(rng):
    u = rng.standard_normal((2, 9, 11))
    ax, ay = np.empty((9, 12)), np.empty((10, 11))
    kt.faces_from_cells(u, np.empty((0, 0, 0)), ax, ay)
    bx, by = rng.standard_normal(ax.shape), rng.standard_normal(ay.shape)
    ub = np.empty_like(u)
    kt.faces_from_cells_adjoint(bx, by, ub, 0.5)
    return float(np.sum(ax * bx) + np.sum(ay * by)), float(np.sum(u * ub))


def face_states_pair(rng, scheme, limiter, frozen, ny=13, nx=17):
    """``(<S' dphi, b>, <dphi, S'^T b>)``: NumPy tangent of the face states, Numba transpose."""
    phi, ax, ay, dphi, *_ = _inputs(rng, ny, nx)
    bx, by = rng.standard_normal(ax.shape), rng.standard_normal(ay.shape)
    dsx, dsy = R.upwind_states_tlm(phi, ax, ay, dphi, scheme, limiter, frozen)
    pb = np.empty_like(phi)
    ke.face_states_adjoint(phi, ax, ay, bx, by, scheme, limiter, frozen, pb)
    return (float(np.sum(dsx * bx[:, 1:-1]) + np.sum(dsy * by[1:-1])), float(np.sum(dphi * pb)))


register_pair("face_states/donor")(lambda rng: face_states_pair(rng, kt.DONOR, kt.MINMOD, False))
register_pair("face_states/muscl/minmod")(
    lambda rng: face_states_pair(rng, kt.MUSCL, kt.MINMOD, False))
register_pair("face_states/muscl/vanleer")(
    lambda rng: face_states_pair(rng, kt.MUSCL, kt.VANLEER, False))
register_pair("face_states/muscl/vanleer/frozen")(
    lambda rng: face_states_pair(rng, kt.MUSCL, kt.VANLEER, True))


def effort_pair(rng, scheme, parallel, drift=True, K=3, ny=9, nx=11):
    """``(dJ[dphi, du], <dphi, dJ/dphi> + <du, dJ/du>)`` of the face-charged effort.

    The directional derivative is built from the NumPy tangents (face states and
    the cell-to-face average, with the upwind side fixed); the derivatives are
    the Numba ones of ``effort_path``.
    """
    phi = rng.random((K, ny, nx)) + 0.1
    u = rng.standard_normal((K, 2, ny, nx))
    w = rng.standard_normal((1, 2, ny, nx)) if drift else np.empty((0, 2, ny, nx))
    dphi, du = rng.standard_normal(phi.shape), rng.standard_normal(u.shape)
    c = 0.37
    au_x, au_y = cell_to_face(u)
    dau_x, dau_y = cell_to_face(du)
    av_x, av_y = cell_to_face(u + w[0] if drift else u)
    sx, sy = R.upwind_states(phi, av_x, av_y, scheme, kt.VANLEER)
    dsx, dsy = R.upwind_states_tlm(phi, av_x, av_y, dphi, scheme, kt.VANLEER)
    ix, iy = (Ellipsis, slice(1, -1)), (Ellipsis, slice(1, -1), slice(None))
    lhs = c * float(np.sum(dsx * au_x[ix] ** 2 + 2 * sx * au_x[ix] * dau_x[ix])
                    + np.sum(dsy * au_y[iy] ** 2 + 2 * sy * au_y[iy] * dau_y[iy]))
    gphi, gu, energy = np.empty_like(phi), np.empty_like(u), np.empty(K)
    run = ke.effort_path_parallel if parallel else ke.effort_path
    run(phi, u, w, scheme, kt.VANLEER, False, c, gphi, gu, energy)
    return lhs, float(np.sum(dphi * gphi) + np.sum(du * gu))


register_pair("effort_path/donor")(lambda rng: effort_pair(rng, kt.DONOR, False))
register_pair("effort_path/muscl/vanleer")(lambda rng: effort_pair(rng, kt.MUSCL, False))
register_pair("effort_path_parallel/muscl/vanleer")(lambda rng: effort_pair(rng, kt.MUSCL, True))


# ----------------------------------------------------- distinct-sensor coverage
def front_fields_pair(rng, scheme, limiter, K=3, ny=9, nx=11, eps=0.7):
    """``(<F' d, g>, <d, F'^T g>)`` of the distinct model's fields, d = (dphi, dvel).

    The tangent is built from the NumPy twins (the face states from either side
    and their tangent, the cell-to-face average, the rounded upwind weights); the
    transpose is the Numba ``front_fields_adjoint``.
    """
    phi = rng.random((K + 1, ny, nx)) + 0.1
    vel = rng.standard_normal((K, 2, ny, nx)) * 3.0
    dphi, dvel = rng.standard_normal(phi.shape), rng.standard_normal(vel.shape)
    g = rng.standard_normal((6, K, ny, nx))
    pb, dpb = 0.5 * (phi[:-1] + phi[1:]), 0.5 * (dphi[:-1] + dphi[1:])
    ax, ay = cell_to_face(vel)
    dax, day = cell_to_face(dvel)
    ix, iy = (Ellipsis, slice(1, -1)), (Ellipsis, slice(1, -1), slice(None))
    up, dn = (np.ones_like(ax), np.ones_like(ay)), (-np.ones_like(ax), -np.ones_like(ay))
    (lx, ly), (rx, ry) = (R.upwind_states(pb, *s, scheme, limiter) for s in (up, dn))
    (dlx, dly), (drx, dry) = (R.upwind_states_tlm(pb, *s, dpb, scheme, limiter) for s in (up, dn))

    def rounded(a, da, face, left, right, dleft, dright):
        """The rounded upwind flux on the interior faces and its tangent."""
        b, db = a[face], da[face]
        r = np.sqrt(b * b + eps * eps)
        A, dA = b * b / r, b * (b * b + 2 * eps * eps) / r**3
        F, dF = np.zeros(a.shape), np.zeros(a.shape)
        F[face] = 0.5 * b * (left + right) + 0.5 * A * (left - right)
        dF[face] = (0.5 * db * (left + right) + 0.5 * b * (dleft + dright)
                    + 0.5 * dA * db * (left - right) + 0.5 * A * (dleft - dright))
        return F, dF

    Fx, dFx = rounded(ax, dax, ix, lx, rx, dlx, drx)
    Fy, dFy = rounded(ay, day, iy, ly, ry, dly, dry)

    def avg_x(a):
        return 0.5 * (a[..., :-1] + a[..., 1:])

    def avg_y(a):
        return 0.5 * (a[..., :-1, :] + a[..., 1:, :])

    fx, fy, dfx, dfy = avg_x(Fx), avg_y(Fy), avg_x(dFx), avg_y(dFy)
    cx, cy, dcx, dcy = avg_x(ax), avg_y(ay), avg_x(dax), avg_y(day)
    tangent = [dpb, dfx, dfy, dfx * cx + fx * dcx,
               0.5 * (dfx * cy + fx * dcy + dfy * cx + fy * dcx), dfy * cy + fy * dcy]
    lhs = float(sum(np.sum(t * g[i]) for i, t in enumerate(tangent)))
    bphi, bvel = np.empty_like(phi), np.empty_like(vel)
    kd.front_fields_adjoint(phi, vel, g, scheme, limiter, eps, bphi, bvel)
    return lhs, float(np.sum(dphi * bphi) + np.sum(dvel * bvel))


register_pair("front_fields/donor")(lambda rng: front_fields_pair(rng, kt.DONOR, kt.MINMOD))
register_pair("front_fields/muscl/minmod")(
    lambda rng: front_fields_pair(rng, kt.MUSCL, kt.MINMOD))
register_pair("front_fields/muscl/vanleer")(
    lambda rng: front_fields_pair(rng, kt.MUSCL, kt.VANLEER))


def correlate_front_pair(rng, parallel, K=7, W=3, M=2, J=2, V=3, F=300):
    """``(Re <G, C x>, Re <C^H G, x>)`` of the distinct model's frequency loops.

    ``C`` is ``correlate_front`` (complex-linear in its field, window and cap
    spectra) and ``C^H`` is ``convolve_front``; F spans three frequency blocks.
    """
    def crandn(*shape):
        return rng.standard_normal(shape) + 1j * rng.standard_normal(shape)

    x, q, c = crandn(3, K, F), crandn(3, W, F), crandn(2, W, F)
    kern = crandn(J, V, M + 3, F)
    G = crandn(J, 2, V, W, F)
    starts = np.array([0, 2, 5])[:W]
    th = rng.uniform(0, np.pi, J)
    cs, sn, iv = np.cos(th), np.sin(th), 1.0 / rng.uniform(8.0, 30.0, V)
    correlate, convolve = ((kd.correlate_front_parallel, kd.convolve_front_parallel) if parallel
                           else (kd.correlate_front, kd.convolve_front))
    out = np.empty(G.shape, dtype=complex)
    parts = [a.copy() for z in (x, q, c) for a in (z.real, z.imag)]
    correlate(*parts, kern.real.copy(), kern.imag.copy(), cs, sn, iv, starts, out)
    gf, gq, gc = (np.zeros(a.shape, dtype=complex) for a in (x, q, c))
    convolve(G, kern.real.copy(), kern.imag.copy(), cs, sn, iv, starts, gf, gq, gc)
    rhs = np.vdot(gf, x) + np.vdot(gq, q) + np.vdot(gc, c)
    return float(np.vdot(G, out).real), float(rhs.real)


register_pair("correlate_front")(lambda rng: correlate_front_pair(rng, False))
register_pair("correlate_front_parallel")(lambda rng: correlate_front_pair(rng, True))
