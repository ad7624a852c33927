"""Numba kernels of the Monte Carlo of target tracks: segment geometry and detect counts.

Contract (shared with the other kernel modules): plain arrays in, preallocated
arrays out, no validation. The public wrappers live in :mod:`adjointdoc.montecarlo`.
Positions in km, times in hours.
"""

from __future__ import annotations

import numpy as np
from numba import njit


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
