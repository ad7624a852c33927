"""Numba kernels of the Monte Carlo of target tracks: segment geometry and detect counts.

Contract (shared with the other kernel modules): plain arrays in, preallocated
arrays out, no validation. The public wrappers live in :mod:`adjointdoc.montecarlo`.
Positions in km, times in hours.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


# ------------------------------------------------------- Monte Carlo detection
@njit(cache=True)
def point_segment_distance(px, py, ax, ay, bx, by):
    """Distance from (px, py) to the segment [a, b] (a == b allowed)."""
    ex = bx - ax
    ey = by - ay
    le2 = ex * ex + ey * ey
    t = 0.0
    if le2 > 0.0:
        t = min(max(((px - ax) * ex + (py - ay) * ey) / le2, 0.0), 1.0)
    dx = px - (ax + t * ex)
    dy = py - (ay + t * ey)
    return np.sqrt(dx * dx + dy * dy)


@njit(cache=True)
def _orient(ax, ay, bx, by, cx, cy):
    v = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    if v > 0.0:
        return 1
    if v < 0.0:
        return -1
    return 0


@njit(cache=True)
def _on_segment(ax, ay, bx, by, cx, cy):
    # c collinear with [a, b]: is it inside the bounding box?
    return min(ax, bx) <= cx <= max(ax, bx) and min(ay, by) <= cy <= max(ay, by)


@njit(cache=True)
def segment_segment_distance(p0x, p0y, p1x, p1y, q0x, q0y, q1x, q1y):
    """Exact minimum distance between the segments [p0, p1] and [q0, q1].

    Zero if they intersect (orientation test with the collinear cases); else the
    minimum is attained at an endpoint of one segment, so it is the least of the
    four endpoint-to-segment distances.
    """
    o1 = _orient(p0x, p0y, p1x, p1y, q0x, q0y)
    o2 = _orient(p0x, p0y, p1x, p1y, q1x, q1y)
    o3 = _orient(q0x, q0y, q1x, q1y, p0x, p0y)
    o4 = _orient(q0x, q0y, q1x, q1y, p1x, p1y)
    if o1 * o2 < 0 and o3 * o4 < 0:
        return 0.0
    if o1 == 0 and _on_segment(p0x, p0y, p1x, p1y, q0x, q0y):
        return 0.0
    if o2 == 0 and _on_segment(p0x, p0y, p1x, p1y, q1x, q1y):
        return 0.0
    if o3 == 0 and _on_segment(q0x, q0y, q1x, q1y, p0x, p0y):
        return 0.0
    if o4 == 0 and _on_segment(q0x, q0y, q1x, q1y, p1x, p1y):
        return 0.0
    d = point_segment_distance(p0x, p0y, q0x, q0y, q1x, q1y)
    d = min(d, point_segment_distance(p1x, p1y, q0x, q0y, q1x, q1y))
    d = min(d, point_segment_distance(q0x, q0y, p0x, p0y, p1x, p1y))
    d = min(d, point_segment_distance(q1x, q1y, p0x, p0y, p1x, p1y))
    return d


@njit(cache=True)
def closest_approach(a0x, a0y, a1x, a1y, b0x, b0y, b1x, b1y):
    """Closest approach of two points moving uniformly from a0 to a1 and b0 to b1.

    ``min_{s in [0, 1]} |a(s) - b(s)|``: the distance from the origin to the
    segment from ``a0 - b0`` to ``a1 - b1``.
    """
    return point_segment_distance(0.0, 0.0, a0x - b0x, a0y - b0y, a1x - b1x, a1y - b1y)


@njit(cache=True)
def detect_counts(ax, ay, times, t_start, x0x, x0y, vtx, vty, tau, r, seen, counts):
    """Number of distinct sensors that detect each target.

    ``ax, ay`` (T, N) are sensor positions at ``times`` (T,), linear in between;
    target k moves from ``(x0x, x0y)[k]`` at ``t_start[k]`` with velocity
    ``(vtx, vty)[k]`` for ``tau`` hours. A sensor detects when the closest
    approach of the simultaneous motion within a step (clipped to the window)
    is <= r. ``seen`` is scratch (N,) bool; ``counts`` (n,) is written.
    """
    T, N = ax.shape
    for k in range(t_start.shape[0]):
        ts = t_start[k]
        te = ts + tau
        m0 = max(np.searchsorted(times, ts, side="right") - 1, 0)
        m1 = min(np.searchsorted(times, te, side="left"), T - 1)
        seen[:] = False
        c = 0
        for m in range(m0, m1):
            ta = max(times[m], ts)
            tb = min(times[m + 1], te)
            if tb < ta:
                continue
            h = times[m + 1] - times[m]
            fa = (ta - times[m]) / h
            fb = (tb - times[m]) / h
            bax = x0x[k] + vtx[k] * (ta - ts)
            bay = x0y[k] + vty[k] * (ta - ts)
            bbx = x0x[k] + vtx[k] * (tb - ts)
            bby = x0y[k] + vty[k] * (tb - ts)
            for j in range(N):
                if seen[j]:
                    continue
                sx = ax[m, j]
                sy = ay[m, j]
                ex = ax[m + 1, j] - sx
                ey = ay[m + 1, j] - sy
                d = closest_approach(
                    sx + fa * ex, sy + fa * ey, sx + fb * ex, sy + fb * ey, bax, bay, bbx, bby
                )
                if d <= r:
                    seen[j] = True
                    c += 1
        counts[k] = c


# ------------------------------------------------------------ flow-path agents
@njit(cache=True, inline="always")
def face_velocity(ax, ay, px, py, dx, dy):
    """Bilinear interpolation of the face velocities at (px, py): the field the scheme moves.

    ``ax`` (ny, nx + 1) lives at ``x = i dx, y = (j + 1/2) dy`` and ``ay``
    (ny + 1, nx) at ``x = (i + 1/2) dx, y = j dy``; positions outside the
    interpolation lattice take its edge values (the walls' normal velocity is zero).
    """
    ny = ax.shape[0]
    nx = ax.shape[1] - 1
    fx = min(max(px / dx, 0.0), float(nx))
    fy = min(max(py / dy - 0.5, 0.0), ny - 1.0)
    i0 = min(int(fx), nx - 1)
    j0 = min(int(fy), max(ny - 2, 0))
    tx = fx - i0
    ty = fy - j0
    j1 = min(j0 + 1, ny - 1)
    vx = ((1.0 - ty) * ((1.0 - tx) * ax[j0, i0] + tx * ax[j0, i0 + 1])
          + ty * ((1.0 - tx) * ax[j1, i0] + tx * ax[j1, i0 + 1]))
    fx = min(max(px / dx - 0.5, 0.0), nx - 1.0)
    fy = min(max(py / dy, 0.0), float(ny))
    i0 = min(int(fx), max(nx - 2, 0))
    j0 = min(int(fy), ny - 1)
    tx = fx - i0
    ty = fy - j0
    i1 = min(i0 + 1, nx - 1)
    vy = ((1.0 - ty) * ((1.0 - tx) * ay[j0, i0] + tx * ay[j0, i1])
          + ty * ((1.0 - tx) * ay[j0 + 1, i0] + tx * ay[j0 + 1, i1]))
    return vx, vy


@njit(cache=True, parallel=True)
def fly_flow(x, y, ax, ay, interval, substeps, dx, dy, Lx, Ly, out_x, out_y):
    """Agents that follow the face velocity field exactly, by RK4, recorded at every substep.

    ``x, y`` (N,) are the starts; ``ax, ay`` (K, ...) the face velocities of each
    interval; ``out_x, out_y`` (K * substeps + 1, N) are written. Positions are
    kept inside [0, Lx] x [0, Ly] (the walls' normal velocity is zero, so only
    round-off can reach them).
    """
    K = ax.shape[0]
    h = interval / substeps
    for a in prange(x.shape[0]):
        px = x[a]
        py = y[a]
        out_x[0, a] = px
        out_y[0, a] = py
        for k in range(K):
            bx = ax[k]
            by = ay[k]
            for s in range(substeps):
                k1x, k1y = face_velocity(bx, by, px, py, dx, dy)
                k2x, k2y = face_velocity(bx, by, px + 0.5 * h * k1x, py + 0.5 * h * k1y, dx, dy)
                k3x, k3y = face_velocity(bx, by, px + 0.5 * h * k2x, py + 0.5 * h * k2y, dx, dy)
                k4x, k4y = face_velocity(bx, by, px + h * k3x, py + h * k3y, dx, dy)
                px = min(max(px + h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x), 0.0), Lx)
                py = min(max(py + h / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y), 0.0), Ly)
                out_x[k * substeps + s + 1, a] = px
                out_y[k * substeps + s + 1, a] = py


@njit(cache=True, parallel=True)
def distinct_counts(ax, ay, h, first, x0x, x0y, vtx, vty, steps, r, block, reach, counts):
    """Distinct sensors within r of each target, from positions recorded every ``h`` hours.

    ``ax, ay`` (T, N) are the positions; target k starts at record ``first[k]`` at
    ``(x0x, x0y)[k]``, moves with ``(vtx, vty)[k]`` and is seen for ``steps``
    records. A sensor detects it when the closest approach of their
    simultaneous motions within a step is ``<= r``. A block of ``block`` steps
    is skipped for a sensor farther than ``reach`` (r plus the distance both can
    cover in the block) from the target at the block's start.
    """
    T, N = ax.shape
    for q in prange(first.shape[0]):
        c = 0
        f0 = first[q]
        for j in range(N):
            hit = False
            for b0 in range(0, steps, block):
                bx = x0x[q] + vtx[q] * b0 * h
                by = x0y[q] + vty[q] * b0 * h
                ddx = ax[f0 + b0, j] - bx
                ddy = ay[f0 + b0, j] - by
                if ddx * ddx + ddy * ddy > reach[q] * reach[q]:
                    continue
                for m in range(b0, min(b0 + block, steps)):
                    t0 = m * h
                    t1 = t0 + h
                    d = closest_approach(ax[f0 + m, j], ay[f0 + m, j], ax[f0 + m + 1, j],
                                         ay[f0 + m + 1, j], x0x[q] + vtx[q] * t0,
                                         x0y[q] + vty[q] * t0, x0x[q] + vtx[q] * t1,
                                         x0y[q] + vty[q] * t1)
                    if d <= r:
                        hit = True
                        break
                if hit:
                    break
            if hit:
                c += 1
        counts[q] = c
