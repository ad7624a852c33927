"""Numba kernels of the finite-volume transport step and its exact transpose.

Contract (PyClaw/stumpy style): plain float64 C-contiguous arrays in, results
written into preallocated outputs, no validation. The public wrappers in
:mod:`adjointdoc.transport` and :mod:`adjointdoc.adjoint` validate, allocate
and call.

Layout
------
``phi``  (ny, nx)      cell averages
``ax``   (ny, nx + 1)  x-face normal velocities; columns 0 and nx are walls
``ay``   (ny + 1, nx)  y-face normal velocities; rows 0 and ny are walls
``cx, cy``             dt / dx and dt / dy

Wall faces never carry flux, whatever ``ax``/``ay`` hold there.

Every forward kernel is followed by its adjoint ("Transpose of ..."). The adjoint
overwrites ``phi_bar`` and *accumulates* into ``ax_bar``/``ay_bar``, because the
face velocities are shared by all substeps of one control interval.

Performance rules (their measurements are in docs/devnotes/performance.md): each
face flux is computed once into a row buffer, one loop per direction, which lets
LLVM vectorise (one loop doing all the work of a cell does not vectorise); rows
are split into chunks for ``prange`` so that each thread allocates its
buffers once. Kernels are module-level functions (one per flag set) so the
on-disk cache works: the cache ignores a change of flags, and kernels made by a
factory share one cache entry and evict each other.

One signature per kernel: Numba compiles a kernel once per call signature, and an
omitted default, ``None``, an array and a literal constant are four types. So the
public kernels take no defaults, and an absent array is an empty one (``store``,
``stages``, ``source``, the MUSCL transpose's ``extra``). The large row function of
the MUSCL transpose is a compiled function shared by the serial and threaded
kernels (called with ``np.int64(0)``, not the literal 0, which would be a type of
its own), not inlined into each: Numba inlines by copying the callee's IR, which
took most of the compile time. The forward row functions stay inlined (as compiled
functions they ran 2-3 % slower, and they compile in seconds).

The module is longer than the package's other modules on purpose: every forward
kernel has its transpose right below it, and the serial and threaded variants
(one function per flag set, for the cache) sit together, so that a change of a
forward step is made next to its adjoint.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from adjointdoc._kernels.codes import DONOR, EULER, MINMOD, MUSCL, SSPRK2, VANLEER

__all__ = ["DONOR", "MUSCL", "EULER", "SSPRK2", "MINMOD", "VANLEER"]

# ----------------------------------------------------------------------------
# limiters
# ----------------------------------------------------------------------------


# The limiters test "same sign" by comparisons, not by the product a*b, and
# form ratios by division: in the far tails of a density the differences are
# ~1e-300 or denormal, where a*b or (a+b)^2 underflow to 0 (0/0 = NaN) and
# 1/(a+b) overflows to inf.


@njit(cache=True, inline="always")
def _same_sign(a, b):
    # bitwise, not and/or: short-circuit operators become branches and stop LLVM
    # from vectorising the loops
    return ((a > 0.0) & (b > 0.0)) | ((a < 0.0) & (b < 0.0))


@njit(cache=True, inline="always")
def _minmod(a, b):
    # 0.5 (sign a + sign b) min(|a|, |b|), branch-free so loops vectorise
    return 0.5 * (np.sign(a) + np.sign(b)) * min(abs(a), abs(b))


@njit(cache=True, inline="always")
def _vanleer(a, b):
    # (a|b| + |a|b) / (|a| + |b|) = 2ab/(a+b) for one sign, else 0; branch-free, and
    # an underflow in the numerator only gives 0 (the denominator is not a product)
    d = abs(a) + abs(b)
    return (a * abs(b) + abs(a) * b) / (d if d > 0.0 else 1.0)


@njit(cache=True, inline="always")
def _minmod_partials(a, b):
    # derivative where smooth: the selected argument has derivative 1 (selects,
    # not branches, so the loops around it vectorise)
    pos = _same_sign(a, b)
    small = abs(a) < abs(b)
    return (1.0 if (pos & small) else 0.0), (1.0 if (pos & (not small)) else 0.0)


@njit(cache=True, inline="always")
def _vanleer_partials(a, b):
    # s = 2ab/(a+b): ds/da = 2 (b/(a+b))^2, ds/db = 2 (a/(a+b))^2
    # divide, never multiply by 1/(a+b): 1/denormal overflows to inf
    pos = _same_sign(a, b)
    rb = b / ((a + b) if pos else 1.0)
    ra = 1.0 - rb  # = a / (a + b): one division per cell
    return (2.0 * rb * rb if pos else 0.0), (2.0 * ra * ra if pos else 0.0)


@njit(cache=True, inline="always")
def _vanleer_frozen(a, b):
    # s = a |b|/(|a|+|b|) + b |a|/(|a|+|b|): weights frozen at the reference state
    pos = _same_sign(a, b)
    wa = abs(b) / ((abs(a) + abs(b)) if pos else 1.0)
    return (wa if pos else 0.0), ((1.0 - wa) if pos else 0.0)


# ----------------------------------------------------------------------------
# donor cell
# ----------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _write_row(phi, cx, cy, fx, fy0, fy1, j, out, base, blend):
    # row j of phi - div(F) from its face fluxes; with ``blend`` the SSP-RK2
    # average (base + E(phi)) / 2 is fused into the write of its second stage
    nx = phi.shape[1]
    if blend:
        for i in range(nx):
            out[j, i] = 0.5 * (base[j, i] + phi[j, i] - cx * (fx[i + 1] - fx[i])
                               - cy * (fy1[i] - fy0[i]))
    else:
        for i in range(nx):
            out[j, i] = phi[j, i] - cx * (fx[i + 1] - fx[i]) - cy * (fy1[i] - fy0[i])



@njit(cache=True, inline="always")
def _donor_rows(phi, ax, ay, cx, cy, j0, j1, out, base, blend):
    ny, nx = phi.shape
    fx = np.empty(nx + 1)
    fy0 = np.empty(nx)
    fy1 = np.empty(nx)
    fx[0] = 0.0
    fx[nx] = 0.0
    for j in range(j0, j1):
        for i in range(1, nx):
            a = ax[j, i]
            fx[i] = max(a, 0.0) * phi[j, i - 1] + min(a, 0.0) * phi[j, i]
        if j == 0:
            fy0[:] = 0.0
        else:
            for i in range(nx):
                a = ay[j, i]
                fy0[i] = max(a, 0.0) * phi[j - 1, i] + min(a, 0.0) * phi[j, i]
        if j == ny - 1:
            fy1[:] = 0.0
        else:
            for i in range(nx):
                a = ay[j + 1, i]
                fy1[i] = max(a, 0.0) * phi[j, i] + min(a, 0.0) * phi[j + 1, i]
        _write_row(phi, cx, cy, fx, fy0, fy1, j, out, base, blend)


@njit(cache=True)
def donor_step(phi, ax, ay, cx, cy, out):
    """One forward-Euler donor-cell step, serial.

    Notes
    -----
    ``out = phi - cx (F_{i+1/2} - F_{i-1/2}) - cy (G_{j+1/2} - G_{j-1/2})`` with
    the upwind flux ``F = max(a, 0) phi_L + min(a, 0) phi_R`` and zero wall flux.
    """
    _donor_rows(phi, ax, ay, cx, cy, 0, phi.shape[0], out, phi, False)


@njit(cache=True, parallel=True)
def donor_step_parallel(phi, ax, ay, cx, cy, out, base):
    """Thread-parallel twin of :func:`donor_step` (rows split into chunks).

    With ``base`` (ny, nx) it writes the SSP-RK2 average ``(base + E(phi)) / 2``;
    ``base=None`` writes ``E(phi)``.
    """
    ny = phi.shape[0]
    nchunk = min(ny, 32)
    blend = base is not None
    b = phi if base is None else base
    for c in prange(nchunk):
        _donor_rows(phi, ax, ay, cx, cy, c * ny // nchunk, (c + 1) * ny // nchunk, out,
                    b, blend)


@njit(cache=True, inline="always")
def _donor_adjoint_rows(phi, ax, ay, lam, cx, cy, j0, j1, phi_bar, ax_bar, ay_bar, extra, scale,
                        fresh):
    # with ``fresh`` the face cotangents are written, not added to (0 + x is x exactly)
    ny, nx = phi.shape
    gx = np.empty(nx + 1)  # flux cotangent on the x faces of row j
    gy0 = np.empty(nx)
    gx[0] = 0.0
    gx[nx] = 0.0
    for j in range(j0, j1):
        for i in range(1, nx):
            g = cx * (lam[j, i] - lam[j, i - 1])
            gx[i] = g
            a = ax[j, i]
            left, right = phi[j, i - 1], phi[j, i]  # both loaded: a select, not a branch
            ax_bar[j, i] = (0.0 if fresh else ax_bar[j, i]) + g * (left if a >= 0.0 else right)
        if j == 0:
            gy0[:] = 0.0
        else:
            for i in range(nx):
                g = cy * (lam[j, i] - lam[j - 1, i])
                gy0[i] = g
                a = ay[j, i]
                below, here = phi[j - 1, i], phi[j, i]
                ay_bar[j, i] = (0.0 if fresh else ay_bar[j, i]) + g * (
                    below if a >= 0.0 else here)
        # the flux cotangents of the faces above, cy (lam_{j+1} - lam_j), are formed
        # where they are used, and the SSP-RK2 source is added in the same write
        _donor_adjoint_write(lam, ax, ay, gx, gy0, cy, j, phi_bar[j], extra, scale)


@njit(cache=True, inline="always")
def _donor_adjoint_write(lam, ax, ay, gx, gy0, cy, j, out, extra, scale):
    # row j of phi_bar (the wall rows add 0.0 for their missing face, as before)
    ny, nx = lam.shape
    lo = j > 0
    if j < ny - 1:
        for i in range(nx):
            v = (lam[j, i]
                 + min(ax[j, i], 0.0) * gx[i]
                 + max(ax[j, i + 1], 0.0) * gx[i + 1]
                 + (min(ay[j, i], 0.0) * gy0[i] if lo else 0.0)
                 + max(ay[j + 1, i], 0.0) * (cy * (lam[j + 1, i] - lam[j, i])))
            out[i] = v if extra is None else scale * (v + extra[j, i])
    else:
        for i in range(nx):
            v = (lam[j, i]
                 + min(ax[j, i], 0.0) * gx[i]
                 + max(ax[j, i + 1], 0.0) * gx[i + 1]
                 + (min(ay[j, i], 0.0) * gy0[i] if lo else 0.0)
                 + 0.0)
            out[i] = v if extra is None else scale * (v + extra[j, i])


@njit(cache=True)
def donor_step_adjoint(phi, ax, ay, lam, cx, cy, phi_bar, ax_bar, ay_bar, extra, scale,
                       fresh):
    """Transpose of :func:`donor_step`, with the face-velocity derivative.

    Notes
    -----
    With the flux cotangent ``g_{i+1/2} = cx (lam_{i+1} - lam_i)``:
    ``phi_bar_i = lam_i + max(a_{i+1/2}, 0) g_{i+1/2} + min(a_{i-1/2}, 0) g_{i-1/2}``
    (plus y) and ``a_bar_{i+1/2} += g_{i+1/2} phi_upwind``. ``phi_bar`` is
    overwritten; ``ax_bar``/``ay_bar`` are accumulated (with ``fresh``, their
    interior faces overwritten: no zeroing pass). With ``extra`` (ny, nx) the
    result is ``scale (phi_bar + extra)`` instead, in the same pass; ``extra=None``
    (and ``scale=1.0``) writes ``phi_bar`` itself.
    """
    _donor_adjoint_rows(phi, ax, ay, lam, cx, cy, 0, phi.shape[0], phi_bar, ax_bar, ay_bar,
                        extra, scale, fresh)


@njit(cache=True, parallel=True)
def donor_step_adjoint_parallel(phi, ax, ay, lam, cx, cy, phi_bar, ax_bar, ay_bar, extra,
                                scale, fresh):
    """Thread-parallel twin of :func:`donor_step_adjoint`.

    Row j owns the x faces of row j and the y face between rows j-1 and j, so
    the accumulation into the velocity cotangents is race-free.
    """
    ny = phi.shape[0]
    nchunk = min(ny, 32)
    for c in prange(nchunk):
        _donor_adjoint_rows(
            phi, ax, ay, lam, cx, cy, c * ny // nchunk, (c + 1) * ny // nchunk,
            phi_bar, ax_bar, ay_bar, extra, scale, fresh,
        )


@njit(cache=True, inline="always")
def _donor_adjoint_cell_rows(phi, u, lam, cx, cy, j0, j1, lam_out, u_bar, source, acc):
    # One donor substep pulled back straight onto the cell velocities: the face
    # velocities a = (u_L + u_R) / 2 are formed per row, and the face cotangents
    # a_bar are mapped to u_bar = (a_bar_left + a_bar_right) / 2 in the same pass,
    # so neither the faces nor their cotangents go through memory. Each row
    # recomputes the cotangent of the y face below it, which its neighbour owns.
    # The row is split into short loops over few arrays each, so that every one
    # vectorises (one loop over all fifteen rows would exceed LLVM's alias checks).
    ny, nx = phi.shape
    lo_x = np.zeros(nx + 1)  # min(a, 0) g on the x faces of the row (walls 0)
    hi_x = np.zeros(nx + 1)  # max(a, 0) g
    bx = np.zeros(nx + 1)  # a_bar = g phi_upwind
    lo_y = np.empty(nx)  # the y face below the row: min(a, 0) g and a_bar
    by0 = np.empty(nx)
    hi_y = np.empty(nx)  # the y face above: max(a, 0) g and a_bar
    by1 = np.empty(nx)
    for j in range(j0, j1):
        for i in range(1, nx):
            a = 0.5 * (u[0, j, i - 1] + u[0, j, i])
            g = cx * (lam[j, i] - lam[j, i - 1])
            left, right = phi[j, i - 1], phi[j, i]  # both loaded: a select, not a branch
            lo_x[i] = min(a, 0.0) * g
            hi_x[i] = max(a, 0.0) * g
            bx[i] = g * (left if a >= 0.0 else right)
        if j == 0:
            lo_y[:] = 0.0
            by0[:] = 0.0
        else:
            for i in range(nx):
                a = 0.5 * (u[1, j - 1, i] + u[1, j, i])
                g = cy * (lam[j, i] - lam[j - 1, i])
                below, here = phi[j - 1, i], phi[j, i]
                lo_y[i] = min(a, 0.0) * g
                by0[i] = g * (below if a >= 0.0 else here)
        if j == ny - 1:
            hi_y[:] = 0.0
            by1[:] = 0.0
        else:
            for i in range(nx):
                a = 0.5 * (u[1, j, i] + u[1, j + 1, i])
                g = cy * (lam[j + 1, i] - lam[j, i])
                here, above = phi[j, i], phi[j + 1, i]
                hi_y[i] = max(a, 0.0) * g
                by1[i] = g * (here if a >= 0.0 else above)
        for i in range(nx):
            lam_out[j, i] = (lam[j, i] + lo_x[i] + hi_x[i + 1] + lo_y[i] + hi_y[i]) \
                + source[j, i]
        for i in range(nx):
            vx = 0.5 * (bx[i] + bx[i + 1])
            vy = 0.5 * (by0[i] + by1[i])
            u_bar[0, j, i] = vx
            u_bar[1, j, i] = vy
            acc[i] += vx + vy


@njit(cache=True)
def donor_step_adjoint_cells(phi, u, lam, cx, cy, lam_out, u_bar, source):
    """Transpose of a donor step on the faces of the cell velocities ``u``.

    The fused form of ``faces_from_cells`` + :func:`donor_step` pulled back: one
    forward-Euler donor substep with face velocities ``(u_L + u_R) / 2`` (walls
    zero, no drift). ``lam_out = (dE/dphi)^T lam + source`` and
    ``u_bar = (dE/du)^T lam`` (2, ny, nx) are overwritten.

    Returns the sum of ``u_bar``, finite when every entry is (the NaN/inf check
    of :func:`faces_from_cells_adjoint`, at no extra pass).

    Notes
    -----
    The same values as :func:`donor_step_adjoint` (fresh) followed by
    :func:`faces_from_cells_adjoint`, in one pass over memory instead of three.
    """
    nx = phi.shape[1]
    acc = np.zeros(nx)
    _donor_adjoint_cell_rows(phi, u, lam, cx, cy, 0, phi.shape[0], lam_out, u_bar, source, acc)
    return acc.sum()


@njit(cache=True, parallel=True)
def donor_step_adjoint_cells_parallel(phi, u, lam, cx, cy, lam_out, u_bar, source):
    """Thread-parallel twin of :func:`donor_step_adjoint_cells` (rows in chunks)."""
    ny, nx = phi.shape
    nchunk = min(ny, 32)
    part = np.zeros((nchunk, nx))
    for c in prange(nchunk):
        _donor_adjoint_cell_rows(phi, u, lam, cx, cy, c * ny // nchunk,
                                 (c + 1) * ny // nchunk, lam_out, u_bar, source, part[c])
    return part.sum()


# ----------------------------------------------------------------------------
# MUSCL
# ----------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _slope_row_x(phi, j, limiter, s):
    nx = phi.shape[1]
    s[0] = 0.0
    s[nx - 1] = 0.0
    if limiter == MINMOD:
        for i in range(1, nx - 1):
            s[i] = _minmod(phi[j, i] - phi[j, i - 1], phi[j, i + 1] - phi[j, i])
    else:
        for i in range(1, nx - 1):
            s[i] = _vanleer(phi[j, i] - phi[j, i - 1], phi[j, i + 1] - phi[j, i])


@njit(cache=True, inline="always")
def _slope_row_y(phi, j, limiter, s):
    ny, nx = phi.shape
    if j == 0 or j == ny - 1:
        s[:] = 0.0
    elif limiter == MINMOD:
        for i in range(nx):
            s[i] = _minmod(phi[j, i] - phi[j - 1, i], phi[j + 1, i] - phi[j, i])
    else:
        for i in range(nx):
            s[i] = _vanleer(phi[j, i] - phi[j - 1, i], phi[j + 1, i] - phi[j, i])


@njit(cache=True, inline="always")
def _muscl_rows(phi, ax, ay, cx, cy, limiter, j0, j1, out, base, blend):
    ny, nx = phi.shape
    sx = np.empty(nx)
    sy = np.empty((3, nx))  # y slopes of rows j-1, j, j+1 in a ring indexed by row % 3
    fx = np.empty(nx + 1)
    fy0 = np.empty(nx)
    fy1 = np.empty(nx)
    fx[0] = 0.0
    fx[nx] = 0.0
    if j0 > 0:
        _slope_row_y(phi, j0 - 1, limiter, sy[(j0 - 1) % 3])
    _slope_row_y(phi, j0, limiter, sy[j0 % 3])
    for j in range(j0, j1):
        _slope_row_x(phi, j, limiter, sx)
        for i in range(1, nx):
            a = ax[j, i]
            fx[i] = (
                max(a, 0.0) * (phi[j, i - 1] + 0.5 * sx[i - 1])
                + min(a, 0.0) * (phi[j, i] - 0.5 * sx[i])
            )
        s0 = sy[j % 3]
        if j < ny - 1:
            sp = sy[(j + 1) % 3]
            _slope_row_y(phi, j + 1, limiter, sp)
            for i in range(nx):
                a = ay[j + 1, i]
                fy1[i] = (
                    max(a, 0.0) * (phi[j, i] + 0.5 * s0[i])
                    + min(a, 0.0) * (phi[j + 1, i] - 0.5 * sp[i])
                )
        else:
            fy1[:] = 0.0
        if j == 0:
            fy0[:] = 0.0
        else:
            sm = sy[(j - 1) % 3]
            for i in range(nx):
                a = ay[j, i]
                fy0[i] = (
                    max(a, 0.0) * (phi[j - 1, i] + 0.5 * sm[i])
                    + min(a, 0.0) * (phi[j, i] - 0.5 * s0[i])
                )
        _write_row(phi, cx, cy, fx, fy0, fy1, j, out, base, blend)


@njit(cache=True)
def muscl_step(phi, ax, ay, cx, cy, limiter, out):
    """One forward-Euler MUSCL step (piecewise-linear, limited), serial.

    Notes
    -----
    Slopes ``s_i = lim(phi_i - phi_{i-1}, phi_{i+1} - phi_i)`` in the interior,
    zero in the wall cells. Face states ``phi_L = phi_{i} + s_i/2`` and
    ``phi_R = phi_{i+1} - s_{i+1}/2``; upwind flux as in :func:`donor_step`.
    ``limiter`` is 0 (minmod) or 1 (van Leer).
    """
    _muscl_rows(phi, ax, ay, cx, cy, limiter, 0, phi.shape[0], out, phi, False)


@njit(cache=True, parallel=True)
def muscl_step_parallel(phi, ax, ay, cx, cy, limiter, out, base):
    """Thread-parallel twin of :func:`muscl_step`; ``base`` as in :func:`donor_step_parallel`."""
    ny = phi.shape[0]
    nchunk = min(ny, 32)
    blend = base is not None
    b = phi if base is None else base
    for c in prange(nchunk):
        _muscl_rows(phi, ax, ay, cx, cy, limiter, c * ny // nchunk, (c + 1) * ny // nchunk, out,
                    b, blend)


@njit(cache=True, inline="always")
def _limiter_partials_row(prev, cur, nxt, sb, dm, dp, limiter, frozen):
    # dm = sb ds/dd^-, dp = sb ds/dd^+ at d^- = cur - prev, d^+ = nxt - cur. The loops
    # of the limiter partials take the partials as a function argument and are
    # dispatched here, outside the loop: each limiter compiles a loop of its own,
    # which vectorises (a switch on the limiter inside the loop was 10 % slower)
    if limiter == MINMOD:
        _limiter_partials_loop(prev, cur, nxt, sb, dm, dp, _minmod_partials)
    elif frozen:
        _limiter_partials_loop(prev, cur, nxt, sb, dm, dp, _vanleer_frozen)
    else:
        _limiter_partials_loop(prev, cur, nxt, sb, dm, dp, _vanleer_partials)


@njit(cache=True, inline="always")
def _limiter_partials_loop(prev, cur, nxt, sb, dm, dp, partials):
    for i in range(cur.shape[0]):
        p, q = partials(cur[i] - prev[i], nxt[i] - cur[i])
        dm[i] = sb[i] * p
        dp[i] = sb[i] * q


@njit(cache=True, inline="always")
def _slope_pullback_x(phi, j, limiter, frozen, lb, rb, acc, sb, dm, dp):
    # acc = the cotangent of the cells of row j from lb/rb, the cotangents of their
    # left/right face states in x, through the face states and the x slopes
    # s_i = lim(phi_i - phi_{i-1}, phi_{i+1} - phi_i), which touch cells i-1, i, i+1.
    # dm/dp are (nx + 2) with one zero pad on each side (wall cells have zero slope
    # and keep zero entries), so the gather loop has no ends.
    nx = phi.shape[1]
    for i in range(nx):
        acc[i] = lb[i] + rb[i]
        sb[i] = 0.5 * (lb[i] - rb[i])
    if nx > 2:
        row = phi[j]
        _limiter_partials_row(row[: nx - 2], row[1 : nx - 1], row[2:], sb[1 : nx - 1],
                              dm[2:nx], dp[2:nx], limiter, frozen)
    for i in range(nx):
        acc[i] += dm[i + 1] - dp[i + 1] + dp[i] - dm[i + 2]


@njit(cache=True, inline="always")
def _cell_cotangents_y(phi, r, limiter, frozen, lb, rb, lr, dm, dp, sb):
    # row r's share of its own cotangent through its y face states (lr = lb + rb) and
    # its slope-cotangent products dm/dp (zero in the wall rows), which rows r-1 and
    # r+1 also need: the caller gathers dm_r - dp_r + dp_{r-1} - dm_{r+1}
    ny, nx = phi.shape
    for i in range(nx):
        lr[i] = lb[i] + rb[i]
        sb[i] = 0.5 * (lb[i] - rb[i])
    if 0 < r < ny - 1:
        _limiter_partials_row(phi[r - 1], phi[r], phi[r + 1], sb, dm, dp, limiter, frozen)
    else:
        dm[:] = 0.0
        dp[:] = 0.0


@njit(cache=True, inline="always")
def _pullback_buffers(nx):
    # row buffers of the pull-back through the face states: lb, rb, acc, sb (nx);
    # dmx, dpx (nx + 2, zero padded); the three-row ring lr, dmy, dpy; a zero row
    return (np.empty(nx), np.empty(nx), np.empty(nx), np.empty(nx), np.zeros(nx + 2),
            np.zeros(nx + 2), np.zeros((3, nx)), np.zeros((3, nx)), np.zeros((3, nx)),
            np.zeros(nx))


@njit(cache=True, inline="always")
def _gather_row_y(j, ny, base, acc, lr, dmy, dpy, zero, out):
    # row j: out = base + acc + lr_j + dm_j - dp_j + dp_{j-1} - dm_{j+1} from the ring
    nx = acc.shape[0]
    k = j % 3
    lrj = lr[k]
    dmj = dmy[k]
    dpj = dpy[k]
    dp_below = dpy[(j - 1) % 3] if j > 0 else zero
    dm_above = dmy[(j + 1) % 3] if j < ny - 1 else zero
    for i in range(nx):
        out[i] = base[i] + acc[i] + lrj[i] + (dmj[i] - dpj[i] + dp_below[i] - dm_above[i])


@njit(cache=True, inline="always")
def _muscl_adjoint_x_row(phi, ax, lam, cx, limiter, frozen, j, ax_bar, acc, sx, g, dm, dp,
                         fresh):
    # x part of row j: ax_bar[j] += ..., acc = lb + rb (the cotangents of each cell's
    # left/right face states), and the slope-cotangent products dm/dp, which the
    # gather adds as dm_{i+1} - dp_{i+1} + dp_i - dm_{i+2}: _slope_pullback_x with its
    # loops fused into this row's and the gather's (the same numbers, 20 % faster).
    # The face loop and the cell loop stay apart: one loop over both did not vectorise
    nx = phi.shape[1]
    _slope_row_x(phi, j, limiter, sx)
    for i in range(1, nx):
        gi = cx * (lam[j, i] - lam[j, i - 1])
        g[i] = gi
        left = phi[j, i - 1] + 0.5 * sx[i - 1]
        right = phi[j, i] - 0.5 * sx[i]
        ax_bar[j, i] = (0.0 if fresh else ax_bar[j, i]) + gi * (
            left if ax[j, i] >= 0.0 else right)
    # the end cells have zero slope: lb + rb alone (their dm/dp pads stay zero)
    for i in (0, nx - 1):
        acc[i] = max(ax[j, i + 1], 0.0) * g[i + 1] + min(ax[j, i], 0.0) * g[i]
    if nx > 2:
        _states_partials_row_x(phi[j], ax[j], g, acc, dm, dp, limiter, frozen)


@njit(cache=True, inline="always")
def _states_partials_row_x(p, a, g, acc, dm, dp, limiter, frozen):
    # cells 1 .. nx-2 of a row: acc = lb + rb (cell i is the left state of face i+1
    # and the right state of face i) and the slope-cotangent products dm/dp, at
    # offset one (zero pads at both ends), in one loop (dispatched as in
    # _limiter_partials_row)
    if limiter == MINMOD:
        _states_partials_x_loop(p, a, g, acc, dm, dp, _minmod_partials)
    elif frozen:
        _states_partials_x_loop(p, a, g, acc, dm, dp, _vanleer_frozen)
    else:
        _states_partials_x_loop(p, a, g, acc, dm, dp, _vanleer_partials)


@njit(cache=True, inline="always")
def _states_partials_x_loop(p, a, g, acc, dm, dp, partials):
    for i in range(1, p.shape[0] - 1):
        lb = max(a[i + 1], 0.0) * g[i + 1]
        rb = min(a[i], 0.0) * g[i]
        acc[i] = lb + rb
        sb = 0.5 * (lb - rb)
        q0, q1 = partials(p[i] - p[i - 1], p[i + 1] - p[i])
        dm[i + 1] = sb * q0
        dp[i + 1] = sb * q1


@njit(cache=True, inline="always")
def _muscl_adjoint_y_row(phi, ay, lam, cy, limiter, frozen, r, face, ay_bar, sy, lr, dmy, dpy,
                         rb, fresh):
    # row r into ring slot r % 3: its y slope (sy), lr = lb + rb and the dm/dp of
    # _cell_cotangents_y (its loops fused into the face loops here). With ``face``
    # the velocity cotangent of y face r (between rows r-1 and r, whose slope is in
    # the ring) is accumulated; halo rows of a chunk leave it to the chunk that owns
    # the face.
    ny, nx = phi.shape
    k = r % 3
    s0 = sy[k]
    _slope_row_y(phi, r, limiter, s0)
    if r > 0 and face:
        sl = sy[(r - 1) % 3]
        for i in range(nx):
            gi = cy * (lam[r, i] - lam[r - 1, i])
            lower = phi[r - 1, i] + 0.5 * sl[i]
            upper = phi[r, i] - 0.5 * s0[i]
            ay_bar[r, i] = (0.0 if fresh else ay_bar[r, i]) + gi * (
                lower if ay[r, i] >= 0.0 else upper)
            rb[i] = min(ay[r, i], 0.0) * gi
    elif r > 0:
        for i in range(nx):
            rb[i] = min(ay[r, i], 0.0) * (cy * (lam[r, i] - lam[r - 1, i]))
    else:
        rb[:] = 0.0
    lrk = lr[k]
    if 0 < r < ny - 1:
        _states_partials_row_y(phi, ay, lam, cy, r, rb, lrk, dmy[k], dpy[k], limiter, frozen)
        return
    if r < ny - 1:
        for i in range(nx):
            lrk[i] = max(ay[r + 1, i], 0.0) * (cy * (lam[r + 1, i] - lam[r, i])) + rb[i]
    else:
        for i in range(nx):
            lrk[i] = 0.0 + rb[i]  # lb = 0 on the wall, added as before: the same numbers
    dmy[k, :] = 0.0  # wall rows have zero slope
    dpy[k, :] = 0.0


@njit(cache=True, inline="always")
def _states_partials_row_y(phi, ay, lam, cy, r, rb, lr, dm, dp, limiter, frozen):
    # interior row r: lr = lb + rb and the slope-cotangent products dm/dp in one loop
    # (sb = (lb - rb) / 2 is the slope's cotangent; dispatched as in _limiter_partials_row)
    if limiter == MINMOD:
        _states_partials_y_loop(phi, ay, lam, cy, r, rb, lr, dm, dp, _minmod_partials)
    elif frozen:
        _states_partials_y_loop(phi, ay, lam, cy, r, rb, lr, dm, dp, _vanleer_frozen)
    else:
        _states_partials_y_loop(phi, ay, lam, cy, r, rb, lr, dm, dp, _vanleer_partials)


@njit(cache=True, inline="always")
def _states_partials_y_loop(phi, ay, lam, cy, r, rb, lr, dm, dp, partials):
    p0, p1, p2, l0, l1, a1 = phi[r - 1], phi[r], phi[r + 1], lam[r], lam[r + 1], ay[r + 1]
    for i in range(phi.shape[1]):
        lb = max(a1[i], 0.0) * (cy * (l1[i] - l0[i]))
        lr[i] = lb + rb[i]
        sb = 0.5 * (lb - rb[i])
        q0, q1 = partials(p1[i] - p0[i], p2[i] - p1[i])
        dm[i] = sb * q0
        dp[i] = sb * q1


@njit(cache=True, inline="always")
def _gather_row(j, ny, lam, acc, dmx, dpx, lr, dmy, dpy, zero, out, extra, scale):
    # row j of phi_bar = lam + the x part (acc and its slope terms) + the y part from
    # the ring (_gather_row_y), and with ``extra`` scale (phi_bar + extra), one pass;
    # an empty ``extra`` is none (a runtime test per row: one compiled row function)
    nx = acc.shape[0]
    k = j % 3
    base = lam[j]
    lrj = lr[k]
    dmj = dmy[k]
    dpj = dpy[k]
    dp_below = dpy[(j - 1) % 3] if j > 0 else zero
    dm_above = dmy[(j + 1) % 3] if j < ny - 1 else zero
    if extra.shape[0] == 0:
        for i in range(nx):
            a = acc[i] + (dmx[i + 1] - dpx[i + 1] + dpx[i] - dmx[i + 2])
            out[i] = base[i] + a + lrj[i] + (dmj[i] - dpj[i] + dp_below[i] - dm_above[i])
    else:
        ex = extra[j]
        for i in range(nx):
            a = acc[i] + (dmx[i + 1] - dpx[i + 1] + dpx[i] - dmx[i + 2])
            out[i] = scale * (base[i] + a + lrj[i] + (dmj[i] - dpj[i] + dp_below[i]
                                                       - dm_above[i]) + ex[i])


@njit(cache=True, error_model="numpy")
def _muscl_adjoint_rows(phi, ax, ay, lam, cx, cy, limiter, frozen, j0, j1, phi_bar, ax_bar,
                        ay_bar, extra, scale, fresh):
    # rows j0..j1-1 in one pass: the y terms of row j need rows j-1 and j+1, which a
    # three-row ring holds; each row of phi_bar is written once
    ny, nx = phi.shape
    sx = np.empty(nx)
    g = np.empty(nx + 1)
    g[0] = 0.0
    g[nx] = 0.0
    sy = np.empty((3, nx))
    _, rb, acc, _, dmx, dpx, lr, dmy, dpy, zero = _pullback_buffers(nx)
    if j0 > 0:
        _muscl_adjoint_y_row(phi, ay, lam, cy, limiter, frozen, j0 - 1, False, ay_bar, sy, lr,
                             dmy, dpy, rb, fresh)
    _muscl_adjoint_y_row(phi, ay, lam, cy, limiter, frozen, j0, True, ay_bar, sy, lr, dmy, dpy,
                         rb, fresh)
    for j in range(j0, j1):
        if j + 1 < ny:
            _muscl_adjoint_y_row(phi, ay, lam, cy, limiter, frozen, j + 1, j + 1 < j1, ay_bar,
                                 sy, lr, dmy, dpy, rb, fresh)
        _muscl_adjoint_x_row(phi, ax, lam, cx, limiter, frozen, j, ax_bar, acc, sx, g, dmx, dpx,
                             fresh)
        _gather_row(j, ny, lam, acc, dmx, dpx, lr, dmy, dpy, zero, phi_bar[j], extra, scale)


# error_model="numpy": the python model guards every division with a zero test,
# and that branch keeps LLVM from vectorising the limiter partials (3x slower)
@njit(cache=True, error_model="numpy")
def muscl_step_adjoint(phi, ax, ay, lam, cx, cy, limiter, frozen, phi_bar, ax_bar, ay_bar,
                       extra, scale, fresh):
    """Transpose of the linearisation of :func:`muscl_step`, serial.

    Notes
    -----
    The flux cotangent ``g = c (lam_R - lam_L)`` is pulled back through the face
    states onto the cells and the slopes; each slope cotangent is pulled back
    through the limiter ``s = lim(d^-, d^+)``. With ``frozen`` the limiter's
    derivative is replaced by its frozen weights (for van Leer
    ``s = w^- d^- + w^+ d^+``, ``w^- = |d^+|/(|d^-|+|d^+|)``); minmod's smooth
    derivative already equals its frozen selection. ``phi_bar`` is overwritten,
    velocity cotangents accumulated; ``extra``/``scale``/``fresh`` as in
    :func:`donor_step_adjoint`, except that no ``extra`` is a (0, 0) array, not
    ``None``: one signature of this large kernel.
    """
    _muscl_adjoint_rows(phi, ax, ay, lam, cx, cy, limiter, frozen, np.int64(0), phi.shape[0],
                        phi_bar, ax_bar, ay_bar, extra, scale, fresh)


@njit(cache=True, parallel=True, error_model="numpy")
def muscl_step_adjoint_parallel(phi, ax, ay, lam, cx, cy, limiter, frozen, phi_bar, ax_bar,
                                ay_bar, extra, scale, fresh):
    """Thread-parallel twin of :func:`muscl_step_adjoint`.

    Each chunk of rows recomputes the y terms of the row on either side of it
    (a halo, never written), so few chunks: two per thread.
    """
    ny = phi.shape[0]
    nchunk = max(1, min(ny // 16, 8))
    for c in prange(nchunk):
        _muscl_adjoint_rows(phi, ax, ay, lam, cx, cy, limiter, frozen, c * ny // nchunk,
                            (c + 1) * ny // nchunk, phi_bar, ax_bar, ay_bar, extra, scale,
                            fresh)


# ----------------------------------------------------------------------------
# time steppers over one control interval
# ----------------------------------------------------------------------------


@njit(cache=True)
def _euler(phi, ax, ay, cx, cy, scheme, limiter, out):
    if scheme == DONOR:
        donor_step(phi, ax, ay, cx, cy, out)
    else:
        muscl_step(phi, ax, ay, cx, cy, limiter, out)


@njit(cache=True)
def _euler_adjoint(phi, ax, ay, lam, cx, cy, scheme, limiter, frozen,
                   phi_bar, ax_bar, ay_bar, extra, scale, fresh):
    if scheme == DONOR:
        donor_step_adjoint(phi, ax, ay, lam, cx, cy, phi_bar, ax_bar, ay_bar, extra, scale,
                           fresh)
    else:
        ex = np.empty((0, 0)) if extra is None else extra
        muscl_step_adjoint(phi, ax, ay, lam, cx, cy, limiter, frozen,
                           phi_bar, ax_bar, ay_bar, ex, scale, fresh)


@njit(cache=True)
def substep(phi, ax, ay, cx, cy, scheme, limiter, stepper, out, stage):
    """One substep: forward Euler, or SSP-RK2 ``out = phi/2 + E(E(phi))/2``.

    ``stage`` is (ny, nx) and receives the RK2 intermediate ``E(phi)``.
    """
    if stepper == EULER:
        _euler(phi, ax, ay, cx, cy, scheme, limiter, out)
    else:
        _euler(phi, ax, ay, cx, cy, scheme, limiter, stage)
        ny = phi.shape[0]
        if scheme == DONOR:
            _donor_rows(stage, ax, ay, cx, cy, 0, ny, out, phi, True)
        else:
            _muscl_rows(stage, ax, ay, cx, cy, limiter, 0, ny, out, phi, True)


@njit(cache=True, inline="always")
def _rk2_adjoint_doubled(phi, ax, ay, lam, cx, cy, scheme, limiter, frozen, phi_bar, ax_bar,
                         ay_bar, stage, stage_bar, fresh):
    # SSP-RK2 transpose with both factors 1/2 of the face cotangents taken out: with
    # S = E'(p1)^T lam (= 2 p1_bar), phi_bar = (S + E'(phi)^T-part(S) + lam) / 2, and
    # ax_bar/ay_bar receive *twice* the true cotangent. Scaling by 2 is exact in
    # binary floating point, so the numbers equal those of the halved form.
    _euler_adjoint(stage, ax, ay, lam, cx, cy, scheme, limiter, frozen,
                   stage_bar, ax_bar, ay_bar, None, 1.0, fresh)
    # not fresh, as a plain bool: an omitted argument or a literal False has a type of
    # its own, and each call signature compiles the large step adjoint once more (about
    # a minute); ``False & fresh`` is typed bool, the type of the other calls
    _euler_adjoint(phi, ax, ay, stage_bar, cx, cy, scheme, limiter, frozen,
                   phi_bar, ax_bar, ay_bar, lam, 0.5, False & fresh)


@njit(cache=True, inline="always")
def _scale(a, f):
    ny, nx = a.shape
    for j in range(ny):
        for i in range(nx):
            a[j, i] *= f


@njit(cache=True)
def substep_adjoint(phi, ax, ay, lam, cx, cy, scheme, limiter, stepper, frozen,
                    phi_bar, ax_bar, ay_bar, stage, stage_bar, have_stage=False):
    """Transpose of :func:`substep` linearised at ``phi``.

    Notes
    -----
    For SSP-RK2, with ``p1 = E(phi)`` (recomputed into ``stage`` unless
    ``have_stage``, when ``stage`` already holds it):
    ``p1_bar = E'(p1)^T (lam/2)`` and ``phi_bar = lam/2 + E'(phi)^T p1_bar``;
    both stages add their velocity cotangents.
    """
    not_fresh = False & have_stage  # a plain bool, see _rk2_adjoint_doubled
    if stepper == EULER:
        _euler_adjoint(phi, ax, ay, lam, cx, cy, scheme, limiter, frozen,
                       phi_bar, ax_bar, ay_bar, None, 1.0, not_fresh)
    else:
        if not have_stage:
            _euler(phi, ax, ay, cx, cy, scheme, limiter, stage)
        _scale(ax_bar, 2.0)
        _scale(ay_bar, 2.0)
        _rk2_adjoint_doubled(phi, ax, ay, lam, cx, cy, scheme, limiter, frozen, phi_bar,
                             ax_bar, ay_bar, stage, stage_bar, not_fresh)
        _scale(ax_bar, 0.5)
        _scale(ay_bar, 0.5)


@njit(cache=True, inline="always")
def _advance(phi0, ax, ay, cx, cy, nsub, scheme, limiter, stepper, out, store, stages):
    ny, nx = phi0.shape
    keep = store.shape[0] > 0
    keep_stages = stages.shape[0] > 0 and stepper == SSPRK2
    stage = np.empty((ny, nx)) if (stepper == SSPRK2 and not keep_stages) else np.empty((1, 1))
    tmp = np.empty((ny, nx)) if (nsub > 1 and not keep) else out
    if keep:
        store[0] = phi0
    src = store[0] if keep else phi0
    for s in range(nsub):
        if keep:  # the substeps write straight into the store: no copies
            dst = store[s + 1] if s + 1 < nsub else out
        else:  # ping-pong so that the last substep writes straight into ``out``
            dst = out if (nsub - 1 - s) % 2 == 0 else tmp
        substep(src, ax, ay, cx, cy, scheme, limiter, stepper, dst,
                stages[s] if keep_stages else stage)
        src = dst


@njit(cache=True)
def advance(phi0, ax, ay, cx, cy, nsub, scheme, limiter, stepper, out, store, stages):
    """Advance ``nsub`` substeps with fixed face velocities (serial).

    Parameters
    ----------
    phi0 : (ny, nx)
    out : (ny, nx)
        Density after ``nsub`` substeps; must not alias ``phi0``.
    store : (nsub, ny, nx) or (0, ny, nx)
        If non-empty, receives the density at the start of every substep
        (what the backward sweep needs).
    stages : (nsub, ny, nx) or (0, ny, nx)
        If non-empty and with SSP-RK2, receives every intermediate ``E(phi)``,
        so that the backward sweep need not recompute it.
    """
    _advance(phi0, ax, ay, cx, cy, nsub, scheme, limiter, stepper, out, store, stages)


@njit(cache=True, inline="always")
def _advance_adjoint(store, ax, ay, lam_end, cx, cy, scheme, limiter, stepper, frozen,
                     lam_start, ax_bar, ay_bar, stages, source, fresh, halve):
    nsub = store.shape[0]
    ny, nx = lam_end.shape
    rk2 = stepper == SSPRK2
    have = stages.shape[0] > 0
    has_source = source.shape[0] > 0
    stage = np.empty((ny, nx)) if (rk2 and not have) else np.empty((1, 1))
    stage_bar = np.empty((ny, nx)) if rk2 else np.empty((1, 1))
    tmp = np.empty((ny, nx)) if nsub > 1 else lam_start
    if rk2 and not fresh:  # every substep halves its face cotangents: take the factor out
        _scale(ax_bar, 2.0)
        _scale(ay_bar, 2.0)
    src = lam_end
    for s in range(nsub - 1, -1, -1):
        # ping-pong so that the last pull-back (s = 0) writes into ``lam_start``
        dst = lam_start if s % 2 == 0 else tmp
        first = fresh and s == nsub - 1  # the first pull-back writes the face cotangents
        if rk2:
            st = stages[s] if have else stage
            if not have:
                _euler(store[s], ax, ay, cx, cy, scheme, limiter, st)
            _rk2_adjoint_doubled(store[s], ax, ay, src, cx, cy, scheme, limiter, frozen, dst,
                                 ax_bar, ay_bar, st, stage_bar, first)
        elif s == 0 and has_source:  # add the source in the last write
            _euler_adjoint(store[s], ax, ay, src, cx, cy, scheme, limiter, frozen,
                           dst, ax_bar, ay_bar, source, 1.0, first)
        else:
            _euler_adjoint(store[s], ax, ay, src, cx, cy, scheme, limiter, frozen,
                           dst, ax_bar, ay_bar, None, 1.0, first)
        src = dst
    if rk2:
        if halve:
            _scale(ax_bar, 0.5)
            _scale(ay_bar, 0.5)
        if has_source:
            for j in range(ny):
                for i in range(nx):
                    lam_start[j, i] += source[j, i]


@njit(cache=True)
def advance_adjoint(store, ax, ay, lam_end, cx, cy, scheme, limiter, stepper, frozen,
                    lam_start, ax_bar, ay_bar, stages, source, fresh, halve):
    """Transpose of :func:`advance`: pull ``lam_end`` back through all substeps.

    ``store`` holds the substep start states written by :func:`advance`, and
    ``stages`` its SSP-RK2 intermediates, or (0, ny, nx) to recompute them.
    ``lam_start`` is overwritten (it must not alias ``lam_end``), plus
    ``source`` (ny, nx), the adjoint source of the interval's start (a (0, 0)
    array for none); ``ax_bar``/``ay_bar`` are accumulated, or with ``fresh``
    their interior faces overwritten (the wall entries are left as they are).
    ``halve=False`` (SSP-RK2 only) leaves the face cotangents at twice their
    value, skipping two passes: for a caller that scales them anyway, as the
    backward sweep does in the transposed face map; Euler ignores it.
    """
    _advance_adjoint(store, ax, ay, lam_end, cx, cy, scheme, limiter, stepper, frozen,
                     lam_start, ax_bar, ay_bar, stages, source, fresh, halve)


# Threaded drivers. They loop in Python on purpose: a cached serial @njit
# function that calls a parallel=True one segfaults when loaded from the cache
# in a later process (seen with numba 0.68), and for the grids where threads pay
# (> 200^2 cells, >= 40 us per step) the Python call overhead is below 3 %.


def _euler_threaded(phi, ax, ay, cx, cy, scheme, limiter, out, base):
    if scheme == DONOR:
        donor_step_parallel(phi, ax, ay, cx, cy, out, base)
    else:
        muscl_step_parallel(phi, ax, ay, cx, cy, limiter, out, base)


def advance_threaded(phi0, ax, ay, cx, cy, nsub, scheme, limiter, stepper, out, store,
                     stages):
    """Thread-parallel twin of :func:`advance`."""
    keep = store.shape[0] > 0
    keep_stages = stages.shape[0] > 0 and stepper == SSPRK2
    stage = None if (stepper == EULER or keep_stages) else np.empty_like(phi0)
    tmp = np.empty_like(phi0) if (nsub > 1 and not keep) else out
    if keep:
        store[0] = phi0
    src = store[0] if keep else phi0
    for s in range(nsub):
        if keep:
            dst = store[s + 1] if s + 1 < nsub else out
        else:
            dst = out if (nsub - 1 - s) % 2 == 0 else tmp
        if stepper == EULER:
            _euler_threaded(src, ax, ay, cx, cy, scheme, limiter, dst, None)
        else:
            st = stages[s] if keep_stages else stage
            _euler_threaded(src, ax, ay, cx, cy, scheme, limiter, st, None)
            _euler_threaded(st, ax, ay, cx, cy, scheme, limiter, dst, src)  # fused average
        src = dst


def _euler_adjoint_threaded(phi, ax, ay, lam, cx, cy, scheme, limiter, frozen,
                            phi_bar, ax_bar, ay_bar, extra, scale, fresh):
    if scheme == DONOR:
        donor_step_adjoint_parallel(phi, ax, ay, lam, cx, cy, phi_bar, ax_bar, ay_bar, extra,
                                    scale, fresh)
    else:
        muscl_step_adjoint_parallel(phi, ax, ay, lam, cx, cy, limiter, frozen, phi_bar, ax_bar,
                                    ay_bar, np.empty((0, 0)) if extra is None else extra,
                                    scale, fresh)


def advance_adjoint_threaded(store, ax, ay, lam_end, cx, cy, scheme, limiter, stepper, frozen,
                             lam_start, ax_bar, ay_bar, stages, source, fresh, halve):
    """Thread-parallel twin of :func:`advance_adjoint`."""
    nsub = store.shape[0]
    rk2 = stepper == SSPRK2
    have = stages.shape[0] > 0
    source = source if source.shape[0] > 0 else None
    stage = np.empty_like(lam_end) if (rk2 and not have) else None
    stage_bar = np.empty_like(lam_end) if rk2 else None
    tmp = np.empty_like(lam_end) if nsub > 1 else lam_start
    if rk2 and not fresh:
        ax_bar *= 2.0
        ay_bar *= 2.0
    src = lam_end
    for s in range(nsub - 1, -1, -1):
        dst = lam_start if s % 2 == 0 else tmp
        first = fresh and s == nsub - 1
        if rk2:
            st = stages[s] if have else stage
            if not have:
                _euler_threaded(store[s], ax, ay, cx, cy, scheme, limiter, st, None)
            _euler_adjoint_threaded(st, ax, ay, src, cx, cy, scheme, limiter, frozen,
                                    stage_bar, ax_bar, ay_bar, None, 1.0, first)
            _euler_adjoint_threaded(store[s], ax, ay, stage_bar, cx, cy, scheme, limiter,
                                    frozen, dst, ax_bar, ay_bar, src, 0.5, False)
        else:
            _euler_adjoint_threaded(store[s], ax, ay, src, cx, cy, scheme, limiter, frozen,
                                    dst, ax_bar, ay_bar, source if s == 0 else None, 1.0,
                                    first)
        src = dst
    if rk2:
        if halve:
            ax_bar *= 0.5
            ay_bar *= 0.5
        if source is not None:
            lam_start += source


@njit(cache=True)
def faces_from_cells(u, w, ax, ay):
    """Face-normal velocities of the cell field ``u + w`` (twin: ``transport.cell_to_face``).

    ``u`` and ``w`` are (2, ny, nx); pass ``w`` of shape (0, 0, 0) for no drift.
    ``ax`` (ny, nx + 1) and ``ay`` (ny + 1, nx) are overwritten, walls zero.
    """
    ny, nx = u.shape[1], u.shape[2]
    for j in range(ny):
        ax[j, 0] = 0.0
        ax[j, nx] = 0.0
        for i in range(1, nx):
            ax[j, i] = 0.5 * (u[0, j, i - 1] + u[0, j, i])
    for i in range(nx):
        ay[0, i] = 0.0
        ay[ny, i] = 0.0
    for j in range(1, ny):
        for i in range(nx):
            ay[j, i] = 0.5 * (u[1, j - 1, i] + u[1, j, i])
    if w.shape[0] > 0:
        for j in range(ny):
            for i in range(1, nx):
                ax[j, i] += 0.5 * (w[0, j, i - 1] + w[0, j, i])
        for j in range(1, ny):
            for i in range(nx):
                ay[j, i] += 0.5 * (w[1, j - 1, i] + w[1, j, i])


@njit(cache=True)
def faces_from_cells_adjoint(ax_bar, ay_bar, u_bar, weight):
    """Transpose of :func:`faces_from_cells` in ``u``: ``u_bar`` (2, ny, nx) is overwritten.

    Returns the sum of ``u_bar``, which is finite when every entry is: a NaN/inf
    check at no extra pass (one partial sum per column, so the loops vectorise).
    ``weight`` is that of the face average, 0.5; a caller whose cotangents are
    twice the true ones (``advance_adjoint(..., halve=False)``) passes 1/4, which
    gives the same numbers (scaling by a power of two is exact).
    """
    ny, nx = u_bar.shape[1], u_bar.shape[2]
    acc = np.zeros(nx)
    for j in range(ny):
        u_bar[0, j, 0] = weight * ax_bar[j, 1]
        for i in range(1, nx - 1):
            v = weight * (ax_bar[j, i] + ax_bar[j, i + 1])
            u_bar[0, j, i] = v
            acc[i] += v
        u_bar[0, j, nx - 1] = weight * ax_bar[j, nx - 1]
        acc[0] += u_bar[0, j, 0]
        if nx > 1:
            acc[nx - 1] += u_bar[0, j, nx - 1]
    for i in range(nx):
        u_bar[1, 0, i] = weight * ay_bar[1, i]
        u_bar[1, ny - 1, i] = weight * ay_bar[ny - 1, i]
        acc[i] += u_bar[1, 0, i] + (u_bar[1, ny - 1, i] if ny > 1 else 0.0)
    for j in range(1, ny - 1):
        for i in range(nx):
            v = weight * (ay_bar[j, i] + ay_bar[j + 1, i])
            u_bar[1, j, i] = v
            acc[i] += v
    return acc.sum()
