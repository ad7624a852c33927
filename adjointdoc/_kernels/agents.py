"""Numba kernels of the microscopic layer: KDE, cell lists, forces, vehicle step.

Contract (shared with the other kernel modules): plain arrays in, preallocated
arrays out, no validation. The public wrappers live in :mod:`adjointdoc.agents`.
Every function is module-level with ``cache=True`` and compiles on first call.

Conventions: grid fields are (ny, nx) cell-centred with spacing (dx, dy) over
[0, Lx] x [0, Ly]; positions in km, velocities in km/h, forces per unit mass
in km/h^2, times in hours.

This module is longer than the package's other modules on purpose: the agent
pass (:func:`agents_pass`) is one compiled function whose per-agent step is
written out in its body (calling helpers with many array arguments cost
~170 ns per agent-step), and the helpers it shares with the public wrappers
(KDE, cell lists, obstacle distances) sit beside it so the compiled pass and
its NumPy-facing twins read against one another. The Monte Carlo geometry is
:mod:`adjointdoc._kernels.montecarlo`.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# Obstacle kinds in the packed obstacle arrays.
DISC = 0
POLYGON = 1


# ---------------------------------------------------------------- grid helpers
@njit(cache=True)
def deposit_cic(x, y, weight, dx, dy, out):
    """Cloud-in-cell deposit of points with equal ``weight`` into ``out`` (ny, nx).

    Points outside the cell-centre hull fold onto the edge cells, so the total
    deposited mass is exactly ``weight * len(x)``.
    """
    ny, nx = out.shape
    out[:, :] = 0.0
    for p in range(x.shape[0]):
        fx = x[p] / dx - 0.5
        fy = y[p] / dy - 0.5
        i0 = int(np.floor(fx))
        j0 = int(np.floor(fy))
        tx = fx - i0
        ty = fy - j0
        ia = min(max(i0, 0), nx - 1)
        ib = min(max(i0 + 1, 0), nx - 1)
        ja = min(max(j0, 0), ny - 1)
        jb = min(max(j0 + 1, 0), ny - 1)
        out[ja, ia] += weight * (1.0 - tx) * (1.0 - ty)
        out[ja, ib] += weight * tx * (1.0 - ty)
        out[jb, ia] += weight * (1.0 - tx) * ty
        out[jb, ib] += weight * tx * ty


@njit(cache=True)
def blur(src, taps_x, taps_y, tmp, out):
    """Separable truncated-Gaussian convolution with zero padding.

    ``taps_x`` has odd length 2 m + 1 (centre at m). Zero padding loses the
    mass that the kernel carries across a wall; the controller blurs the target
    and the agents with the same operator, so the loss cancels in their ratio.
    """
    ny, nx = src.shape
    mx = taps_x.shape[0] // 2
    my = taps_y.shape[0] // 2
    # taps outside, cells inside: the inner loops are contiguous and vectorise
    # (a per-cell tap loop made the KDE rebuild dominate at N = 10^3)
    for j in range(ny):
        for i in range(nx):
            tmp[j, i] = 0.0
        for q in range(2 * mx + 1):
            off = q - mx
            w = taps_x[q]
            for i in range(max(0, -off), min(nx, nx - off)):
                tmp[j, i] += w * src[j, i + off]
    for j in range(ny):
        for i in range(nx):
            out[j, i] = 0.0
    for q in range(ny):
        for j in range(max(0, q - my), min(ny, q + my + 1)):
            w = taps_y[q - j + my]
            for i in range(nx):
                out[j, i] += w * tmp[q, i]


@njit(cache=True)
def log_posterior_gradient(phihat, rhohat, eps, dx, dy, w, gx, gy):
    """Gradient of ``W = log(phihat) - log(phihat + rhohat + eps)`` on the grid.

    ``W`` is ``log(-U_att)`` of (22) with ``L = 1 / (phihat + rhohat + eps)``.
    Central differences inside, one-sided at the walls; ``w`` is scratch (ny, nx).
    """
    ny, nx = phihat.shape
    for j in range(ny):
        for i in range(nx):
            p = phihat[j, i]
            # one log per cell; 1e-300 keeps it finite where the target underflows
            w[j, i] = np.log((p + 1e-300) / (p + rhohat[j, i] + eps))
    for j in range(ny):
        for i in range(nx):
            if i == 0:
                gx[j, i] = (w[j, 1] - w[j, 0]) / dx
            elif i == nx - 1:
                gx[j, i] = (w[j, i] - w[j, i - 1]) / dx
            else:
                gx[j, i] = (w[j, i + 1] - w[j, i - 1]) / (2.0 * dx)
            if j == 0:
                gy[j, i] = (w[1, i] - w[0, i]) / dy
            elif j == ny - 1:
                gy[j, i] = (w[j, i] - w[j - 1, i]) / dy
            else:
                gy[j, i] = (w[j + 1, i] - w[j - 1, i]) / (2.0 * dy)


@njit(cache=True, inline="always")
def bilinear(f, px, py, dx, dy):
    """Bilinear interpolation of cell-centred ``f`` (ny, nx) at (px, py), clamped."""
    ny, nx = f.shape
    fx = min(max(px / dx - 0.5, 0.0), nx - 1.0)
    fy = min(max(py / dy - 0.5, 0.0), ny - 1.0)
    i0 = min(int(fx), nx - 2)
    j0 = min(int(fy), ny - 2)
    tx = fx - i0
    ty = fy - j0
    return (
        (1.0 - ty) * ((1.0 - tx) * f[j0, i0] + tx * f[j0, i0 + 1])
        + ty * ((1.0 - tx) * f[j0 + 1, i0] + tx * f[j0 + 1, i0 + 1])
    )


# ------------------------------------------------------------------ cell lists
@njit(cache=True)
def build_cells(x, y, cs, ncx, ncy, count, start, order, xs, ys):
    """Counting sort of agents into square cells of side ``cs`` (>= cutoff).

    After the call agents ``order[start[c]:start[c+1]]`` lie in cell ``c``
    (row-major, ``c = cy * ncx + cx``), and ``xs``, ``ys`` hold their positions in
    that order so the neighbour scans read contiguous memory. O(N + cells).
    """
    n = x.shape[0]
    count[:] = 0
    for p in range(n):
        cx = min(max(int(x[p] / cs), 0), ncx - 1)
        cy = min(max(int(y[p] / cs), 0), ncy - 1)
        count[cy * ncx + cx] += 1
    start[0] = 0
    for c in range(ncx * ncy):
        start[c + 1] = start[c] + count[c]
        count[c] = start[c]
    for p in range(n):
        cx = min(max(int(x[p] / cs), 0), ncx - 1)
        cy = min(max(int(y[p] / cs), 0), ncy - 1)
        c = cy * ncx + cx
        k = count[c]
        order[k] = p
        xs[k] = x[p]
        ys[k] = y[p]
        count[c] = k + 1


@njit(cache=True, inline="always")
def repulsion_at(i, px, py, xs, ys, order, start, cs, ncx, ncy, amp, length, cut):
    """Exponential repulsion on agent ``i`` from agents within ``cut`` (cell list).

    Returns ``(fx, fy, dmin)``: ``-grad_i sum_j amp exp(-d_ij / length)`` and the
    distance to the nearest neighbour within the cutoff (inf if none).
    """
    cx = min(max(int(px / cs), 0), ncx - 1)
    cy = min(max(int(py / cs), 0), ncy - 1)
    cut2 = cut * cut
    inv_len = 1.0 / length
    amp_len = amp * inv_len
    fx = 0.0
    fy = 0.0
    d2min = np.inf
    qx0 = max(cx - 1, 0)
    qx1 = min(cx + 1, ncx - 1)
    for qy in range(max(cy - 1, 0), min(cy + 2, ncy)):
        # cells are row-major and sorted, so the three cells of a stencil row
        # are one contiguous run of the sorted arrays
        for p in range(start[qy * ncx + qx0], start[qy * ncx + qx1 + 1]):
            if order[p] == i:
                continue
            ddx = px - xs[p]
            ddy = py - ys[p]
            d2 = ddx * ddx + ddy * ddy
            if d2 < cut2:
                d2min = min(d2min, d2)
                if d2 > 0.0:
                    d = np.sqrt(d2)
                    mag = amp_len * np.exp(-d * inv_len) / d
                    fx += mag * ddx
                    fy += mag * ddy
    return fx, fy, np.sqrt(d2min)


@njit(cache=True)
def repulsion_cells(x, y, cs, ncx, ncy, amp, length, cut, fx, fy, dmin):
    """Repulsion on every agent through the cell list (test entry point)."""
    n = x.shape[0]
    count = np.empty(ncx * ncy, np.int64)
    start = np.empty(ncx * ncy + 1, np.int64)
    order = np.empty(n, np.int64)
    xs = np.empty(n)
    ys = np.empty(n)
    build_cells(x, y, cs, ncx, ncy, count, start, order, xs, ys)
    for i in range(n):
        fx[i], fy[i], dmin[i] = repulsion_at(
            i, x[i], y[i], xs, ys, order, start, cs, ncx, ncy, amp, length, cut
        )


@njit(cache=True)
def repulsion_brute(x, y, amp, length, cut, fx, fy, dmin):
    """O(N^2) twin of :func:`repulsion_cells`."""
    n = x.shape[0]
    cut2 = cut * cut
    for i in range(n):
        ax = 0.0
        ay = 0.0
        dm = np.inf
        for j in range(n):
            if j == i:
                continue
            ddx = x[i] - x[j]
            ddy = y[i] - y[j]
            d2 = ddx * ddx + ddy * ddy
            if d2 < cut2:
                d = np.sqrt(d2)
                dm = min(dm, d)
                if d > 0.0:
                    mag = amp / length * np.exp(-d / length) / d
                    ax += mag * ddx
                    ay += mag * ddy
        fx[i] = ax
        fy[i] = ay
        dmin[i] = dm


@njit(cache=True)
def neighbour_pairs_cells(x, y, cs, ncx, ncy, cut, max_pairs, pairs):
    """Pairs ``(i, j)``, i < j, closer than ``cut``, found through the cell list.

    Writes up to ``max_pairs`` rows of ``pairs`` (max_pairs, 2) and returns the
    total number of pairs (which may exceed ``max_pairs``).
    """
    n = x.shape[0]
    count = np.empty(ncx * ncy, np.int64)
    start = np.empty(ncx * ncy + 1, np.int64)
    order = np.empty(n, np.int64)
    xs = np.empty(n)
    ys = np.empty(n)
    build_cells(x, y, cs, ncx, ncy, count, start, order, xs, ys)
    cut2 = cut * cut
    m = 0
    for i in range(n):
        cx = min(max(int(x[i] / cs), 0), ncx - 1)
        cy = min(max(int(y[i] / cs), 0), ncy - 1)
        for qy in range(max(cy - 1, 0), min(cy + 2, ncy)):
            for qx in range(max(cx - 1, 0), min(cx + 2, ncx)):
                c = qy * ncx + qx
                for p in range(start[c], start[c + 1]):
                    j = order[p]
                    if j <= i:
                        continue
                    ddx = x[i] - xs[p]
                    ddy = y[i] - ys[p]
                    if ddx * ddx + ddy * ddy < cut2:
                        if m < max_pairs:
                            pairs[m, 0] = i
                            pairs[m, 1] = j
                        m += 1
    return m


@njit(cache=True)
def neighbour_pairs_brute(x, y, cut, max_pairs, pairs):
    """O(N^2) twin of :func:`neighbour_pairs_cells`."""
    n = x.shape[0]
    cut2 = cut * cut
    m = 0
    for i in range(n):
        for j in range(i + 1, n):
            ddx = x[i] - x[j]
            ddy = y[i] - y[j]
            if ddx * ddx + ddy * ddy < cut2:
                if m < max_pairs:
                    pairs[m, 0] = i
                    pairs[m, 1] = j
                m += 1
    return m


# ------------------------------------------------------------------- obstacles
# Columns of the packed obstacle table ``obs`` (n_obstacles, 8).
O_KIND = 0  # DISC or POLYGON
O_KNOWN = 1  # time from which the controller sees the obstacle, hours
O_CX = 2  # disc centre x, km
O_CY = 3  # disc centre y, km
O_RAD = 4  # disc radius, km
O_BCX = 5  # bounding-circle centre x, km (fast reject)
O_BCY = 6  # bounding-circle centre y, km
O_BRAD = 7  # bounding-circle radius, km


@njit(cache=True)
def obstacle_signed_distance(px, py, o, obs, vstart, vx, vy):
    """Signed distance from (px, py) to the boundary of obstacle ``o``.

    Returns ``(d, qx, qy, nx, ny)``: ``d > 0`` outside, ``d < 0`` inside, the
    nearest boundary point q and the outward unit normal n (the direction in
    which the distance grows). Polygons are convex with counter-clockwise
    vertices ``vx[vstart[o]:vstart[o+1]]``; the nearest boundary point lies on
    some edge, so the minimum over edges of the point-segment distance is exact
    both outside and inside.
    """
    if obs[o, O_KIND] == DISC:
        cx = obs[o, O_CX]
        cy = obs[o, O_CY]
        rad = obs[o, O_RAD]
        ddx = px - cx
        ddy = py - cy
        r = np.sqrt(ddx * ddx + ddy * ddy)
        if r > 0.0:
            nx = ddx / r
            ny = ddy / r
        else:
            nx = 1.0
            ny = 0.0
        return r - rad, cx + rad * nx, cy + rad * ny, nx, ny
    a = vstart[o]
    m = vstart[o + 1] - a
    inside = True
    best = np.inf
    qx = px
    qy = py
    enx = 1.0
    eny = 0.0
    for k in range(m):
        ax = vx[a + k]
        ay = vy[a + k]
        bx = vx[a + (k + 1) % m]
        by = vy[a + (k + 1) % m]
        ex = bx - ax
        ey = by - ay
        if ex * (py - ay) - ey * (px - ax) < 0.0:
            inside = False
        le2 = ex * ex + ey * ey
        t = ((px - ax) * ex + (py - ay) * ey) / le2
        t = min(max(t, 0.0), 1.0)
        cxk = ax + t * ex
        cyk = ay + t * ey
        d2 = (px - cxk) ** 2 + (py - cyk) ** 2
        if d2 < best:
            best = d2
            qx = cxk
            qy = cyk
            le = np.sqrt(le2)
            # outward normal of a counter-clockwise edge
            enx = ey / le
            eny = -ex / le
    d = np.sqrt(best)
    if inside:
        if d > 0.0:
            return -d, qx, qy, (qx - px) / d, (qy - py) / d
        return 0.0, qx, qy, enx, eny
    if d > 0.0:
        return d, qx, qy, (px - qx) / d, (py - qy) / d
    return 0.0, qx, qy, enx, eny


@njit(cache=True, inline="always")
def in_land(land, px, py, dx, dy):
    """Whether (px, py) lies in a land cell of ``land`` (ny, nx), nonzero on land.

    The cell of a point is ``(floor(py / dy), floor(px / dx))``, clamped to the
    grid: a point on the edge between two cells belongs to the upper one.
    """
    ny, nx = land.shape
    i = min(max(int(px / dx), 0), nx - 1)
    j = min(max(int(py / dy), 0), ny - 1)
    return land[j, i] != 0


@njit(cache=True)
def outside_all(px, py, obs, vstart, vx, vy):
    """Whether (px, py) lies strictly outside every obstacle."""
    for o in range(obs.shape[0]):
        bdx = px - obs[o, O_BCX]
        bdy = py - obs[o, O_BCY]
        if bdx * bdx + bdy * bdy > obs[o, O_BRAD] ** 2:
            continue
        if obstacle_signed_distance(px, py, o, obs, vstart, vx, vy)[0] <= 0.0:
            return False
    return True


# ------------------------------------------------------------- one agent step
# Entries of the scalar parameter vector ``par`` of the agent pass.
P_DT = 0  # sensor step, hours
P_DX = 1  # grid spacing x, km
P_DY = 2  # grid spacing y, km
P_LX = 3  # region width, km
P_LY = 4  # region height, km
P_GAIN = 5  # gain length l_g, km
P_REP_AMP = 6  # agent repulsion amplitude A
P_REP_LEN = 7  # agent repulsion length l, km
P_REP_CUT = 8  # agent repulsion cutoff, km
P_CS = 9  # cell side, km
P_OBS_AMP = 10  # obstacle repulsion amplitude A_o
P_OBS_LEN = 11  # obstacle repulsion length l_o, km
P_OBS_CUT = 12  # obstacle repulsion cutoff, km
P_A1 = 13  # linear drag per mass, 1/h
P_A2 = 14  # quadratic drag per mass, 1/km
P_FMAX = 15  # thrust bound per mass, km/h^2
P_UMAX = 16  # terminal speed, km/h
P_FF = 17  # 1: fly the feed-forward law u*(x, t) plus the correction, 0: potential only
P_BETA = 18  # largest potential-field correction, in units of u_max (feed-forward mode)
N_PAR = 19


# The whole per-agent step is written out inside the prange body: calling a
# per-agent function with ~20 array arguments paid their reference counting on
# every agent (~170 ns per agent-step measured), even with inline="always".
@njit(cache=True, parallel=True)
def agents_pass(
    t, st, start, ncx, ncy, gx, gy, wgrid, has_drift, uff, par, obs, vstart, pvx, pvy,
    land, has_land, new, nn, smax, nguard,
):  # fmt: skip
    """Advance every agent by one sensor step; reads ``st``, writes ``new`` (4, N).

    ``st`` is in cell order: the agents of cell ``c`` are the columns
    ``start[c]:start[c+1]``. Rows of the state are x, y, vx, vy. With
    ``c = sat(-l_g grad U)``,
    ``U = -W + sum_j A exp(-d_ij / l) + sum_o A_o exp(-d_io / l_o)``, the command is

    * potential mode (``par[P_FF] == 0``, the paper's controller): the thrust
      ``f = f_max c``;
    * feed-forward mode: the desired water velocity
      ``v* = sat_umax(u*(x) + beta u_max c)``, with ``u*`` the control frame ``uff``
      (2, ny, nx) interpolated bilinearly, its inward normal part removed near
      known obstacles (weight ``exp(-d / l_o)``), and the thrust that reaches
      ``v*`` in one backward-Euler step, ``f = (v* (1 + dt a1 + dt a2 |v*|) - v) / dt``,
      saturated at ``f_max``;

    followed by the backward-Euler vehicle step of
    :func:`adjointdoc.vehicle.step_velocity`, ``x += dt (v + w(x))``, the wall
    clamp and the hard obstacle guard. With ``has_land``, ``land`` (ny, nx) is
    the land mask (nonzero on land) and the last guard: a step that still ends
    in a land cell (the projection out of one obstacle can land in a touching
    one, as at a concave corner of a coast made of rectangles) slides along one
    axis from the start of the step, or stays there. Each agent writes only its
    own column, so the loop is race-free; with one thread it is the serial pass.
    """
    xs = st[0]
    ys = st[1]
    slots = np.arange(st.shape[1])
    # (d, n_x, n_y) of each agent's near obstacles, found for the force and read
    # again by the feed-forward's obstacle rule instead of recomputing the distance
    n_obs = obs.shape[0] if par[P_FF] > 0.0 else 0
    near = np.empty((st.shape[1] if n_obs > 0 else 0, n_obs, 3))
    for p in prange(st.shape[1]):
        dt = par[P_DT]
        dx = par[P_DX]
        dy = par[P_DY]
        Lx = par[P_LX]
        Ly = par[P_LY]
        obs_cut = par[P_OBS_CUT]
        u_max = par[P_UMAX]
        i = p
        px = st[0, i]
        py = st[1, i]
        # -grad U = grad W + repulsions
        gux = bilinear(gx, px, py, dx, dy)
        guy = bilinear(gy, px, py, dx, dy)
        rx, ry, dmin = repulsion_at(
            i, px, py, xs, ys, slots, start, par[P_CS], ncx, ncy,
            par[P_REP_AMP], par[P_REP_LEN], par[P_REP_CUT],
        )  # fmt: skip
        gux += rx
        guy += ry
        for o in range(obs.shape[0]):
            if n_obs > 0:
                near[i, o, 0] = np.inf  # unknown yet or far: no feed-forward correction
            if obs[o, O_KNOWN] > t:
                continue
            # bounding-circle reject keeps far obstacles cheap
            bdx = px - obs[o, O_BCX]
            bdy = py - obs[o, O_BCY]
            if np.sqrt(bdx * bdx + bdy * bdy) - obs[o, O_BRAD] > obs_cut:
                continue
            d, _, _, onx, ony = obstacle_signed_distance(px, py, o, obs, vstart, pvx, pvy)
            if n_obs > 0:
                near[i, o, 0] = d
                near[i, o, 1] = onx
                near[i, o, 2] = ony
            if d < obs_cut:
                mag = par[P_OBS_AMP] / par[P_OBS_LEN] * np.exp(-max(d, 0.0) / par[P_OBS_LEN])
                gux += mag * onx
                guy += mag * ony
        gain = par[P_GAIN]
        gux *= gain
        guy *= gain
        g = np.sqrt(gux * gux + guy * guy)
        if g > 1.0:
            gux /= g
            guy /= g
        f_max = par[P_FMAX]
        if par[P_FF] > 0.0:
            # the optimal feedback law, plus the pull back towards phi*
            vdx = bilinear(uff[0], px, py, dx, dy) + par[P_BETA] * u_max * gux
            vdy = bilinear(uff[1], px, py, dx, dy) + par[P_BETA] * u_max * guy
            for o in range(n_obs):
                d = near[i, o, 0]
                if d == np.inf:
                    continue
                onx = near[i, o, 1]
                ony = near[i, o, 2]
                vn = vdx * onx + vdy * ony
                if d < obs_cut and vn < 0.0:
                    # the density flows around the obstacle; the agent must not fly into it
                    keep = 1.0 - np.exp(-max(d, 0.0) / par[P_OBS_LEN])
                    vdx -= (1.0 - keep) * vn * onx
                    vdy -= (1.0 - keep) * vn * ony
            vd = np.sqrt(vdx * vdx + vdy * vdy)
            if vd > u_max:
                vdx *= u_max / vd
                vdy *= u_max / vd
                vd = u_max
            # thrust that lands the backward-Euler step on v*, within the thrust bound
            lift = 1.0 + dt * par[P_A1] + dt * par[P_A2] * vd
            fx = (vdx * lift - st[2, i]) / dt
            fy = (vdy * lift - st[3, i]) / dt
            fn = np.sqrt(fx * fx + fy * fy)
            if fn > f_max:
                fx *= f_max / fn
                fy *= f_max / fn
        else:
            fx = f_max * gux
            fy = f_max * guy
        # backward Euler on v' = f - (a1 + a2 |v|) v, solved in closed form
        bx = st[2, i] + dt * fx
        by = st[3, i] + dt * fy
        bn = np.sqrt(bx * bx + by * by)
        c = 1.0 + dt * par[P_A1]
        if bn > 0.0:
            s = 2.0 * bn / (c + np.sqrt(c * c + 4.0 * dt * par[P_A2] * bn))
            # the bound holds in exact arithmetic; the clip removes round-off
            s = min(s, u_max)
            ux = bx * (s / bn)
            uy = by * (s / bn)
            # scaling by s / bn can round |u| one ulp above u_max; shrink until not
            while np.sqrt(ux * ux + uy * uy) > u_max:
                ux *= 1.0 - 1e-15
                uy *= 1.0 - 1e-15
        else:
            ux = 0.0
            uy = 0.0
        wx = 0.0
        wy = 0.0
        if has_drift:
            wx = bilinear(wgrid[0], px, py, dx, dy)
            wy = bilinear(wgrid[1], px, py, dx, dy)
        qx = px + dt * (ux + wx)
        qy = py + dt * (uy + wy)
        # walls are inelastic: stop on them and drop the outward velocity component
        if qx < 0.0:
            qx = 0.0
            ux = max(ux, 0.0)
        elif qx > Lx:
            qx = Lx
            ux = min(ux, 0.0)
        if qy < 0.0:
            qy = 0.0
            uy = max(uy, 0.0)
        elif qy > Ly:
            qy = Ly
            uy = min(uy, 0.0)
        # Hard guard: obstacles are physical whether known or not, so an agent that
        # would end a step inside one is put back on its boundary (1 mm outside) and
        # loses its inward velocity. Two sweeps handle touching obstacles.
        for _sweep in range(2):
            for o in range(obs.shape[0]):
                bdx = qx - obs[o, O_BCX]
                bdy = qy - obs[o, O_BCY]
                if bdx * bdx + bdy * bdy > obs[o, O_BRAD] ** 2:
                    continue
                d, bqx, bqy, onx, ony = obstacle_signed_distance(qx, qy, o, obs, vstart, pvx, pvy)
                if d < 1e-6:
                    qx = bqx + 1e-6 * onx
                    qy = bqy + 1e-6 * ony
                    vn = ux * onx + uy * ony
                    if vn < 0.0:
                        ux -= vn * onx
                        uy -= vn * ony
                    nguard[i] += 1
        if has_land and in_land(land, qx, qy, dx, dy):
            # the start of the step is in water and outside every obstacle: slide
            # along x or y from it, else stay, dropping the blocked components
            if not in_land(land, qx, py, dx, dy) and outside_all(qx, py, obs, vstart, pvx, pvy):
                qy = py
                uy = 0.0
            elif not in_land(land, px, qy, dx, dy) and outside_all(px, qy, obs, vstart, pvx,
                                                                     pvy):
                qx = px
                ux = 0.0
            else:
                qx = px
                qy = py
                ux = 0.0
                uy = 0.0
            nguard[i] += 1
        new[0, i] = min(max(qx, 0.0), Lx)
        new[1, i] = min(max(qy, 0.0), Ly)
        new[2, i] = ux
        new[3, i] = uy
        nn[i] = dmin
        sp = np.sqrt(ux * ux + uy * uy)
        if sp > smax[i]:
            smax[i] = sp


# ----------------------------------------------------------------- the driver
@njit(cache=True)
def run_agents(
    st, step_k, step_w, step_u, phihat, drift, has_drift, control, t0, taps_x, taps_y,
    kde_every, eps, ncx, ncy, par, obs, vstart, pvx, pvy, land, has_land, record_every, rec,
    min_nn, smax, nguard,
):  # fmt: skip
    """Integrate all agents over ``len(step_k)`` sensor steps.

    Parameters
    ----------
    The arguments not listed are named as in :func:`agents_pass`.

    st : (4, N) float64
        Initial x, y, vx, vy; overwritten with the final state.
    step_k, step_w, step_u : (n_steps,) int64
        Target-density frame, drift frame and control frame in force during
        each step.
    control : (K, 2, ny, nx)
        The feed-forward law per control interval (read when ``par[P_FF]`` is 1).
    phihat : (K + 1, ny, nx)
        Targets already blurred with the KDE kernel.
    par : (N_PAR,)
        Scalars, indexed by the ``P_*`` constants.
    obs : (n_obstacles, 8)
        Obstacle table, columns ``O_*``.
    land : (ny, nx) uint8
        Land mask, nonzero on land, read when ``has_land`` (else any (1, 1) array).
    rec : (n_steps // record_every + 1, 4, N)
        Recorded states; row 0 is the initial state.
    min_nn : (1,)
        Running minimum, over agents and over the positions at the start of
        every step, of the nearest-neighbour distance within the cutoff.
    smax, nguard : (N,)
        Per-agent maximum speed through water and count of guard projections.

    Notes
    -----
    The KDE of the agents, and with it the gradient field of W, is rebuilt from
    the current positions every ``kde_every`` steps and whenever the target
    frame changes; between rebuilds the agents steer on the field of the
    previous positions, which is the X(t_{k-1}) of (22).
    """
    n = st.shape[1]
    ny = phihat.shape[1]
    nx = phihat.shape[2]
    dx = par[P_DX]
    dy = par[P_DY]
    cs = par[P_CS]
    rho = np.empty((ny, nx))
    rhohat = np.empty((ny, nx))
    tmp = np.empty((ny, nx))
    w = np.empty((ny, nx))
    gx = np.zeros((ny, nx))
    gy = np.zeros((ny, nx))
    count = np.empty(ncx * ncy, np.int64)
    start = np.empty(ncx * ncy + 1, np.int64)
    order = np.empty(n, np.int64)
    xs = np.empty(n)
    ys = np.empty(n)
    # The state is kept in cell order ("slots"), re-sorted every step, with
    # ident[slot] = agent. Agents move a few metres per step, so the re-sort is
    # an almost sequential gather, and the pass then reads and writes memory in
    # order: with agents in random order the pass was cache-miss bound (~5x slower).
    cur = st.copy()
    nxt = np.empty_like(st)
    ident = np.arange(n)
    ident2 = np.empty(n, np.int64)
    sm = np.zeros(n)
    sm2 = np.empty(n)
    ng = np.zeros(n, np.int64)
    ng2 = np.empty(n, np.int64)
    nn = np.empty(n)
    weight = 1.0 / (n * dx * dy)
    rec[0] = st
    k_prev = -1
    for s in range(step_k.shape[0]):
        t = t0 + s * par[P_DT]
        k = step_k[s]
        if s % kde_every == 0 or k != k_prev:
            deposit_cic(cur[0], cur[1], weight, dx, dy, rho)
            blur(rho, taps_x, taps_y, tmp, rhohat)
            log_posterior_gradient(phihat[k], rhohat, eps, dx, dy, w, gx, gy)
            k_prev = k
        build_cells(cur[0], cur[1], cs, ncx, ncy, count, start, order, xs, ys)
        for p in range(n):
            q = order[p]
            # build_cells already gathered the positions
            nxt[0, p] = xs[p]
            nxt[1, p] = ys[p]
            nxt[2, p] = cur[2, q]
            nxt[3, p] = cur[3, q]
            ident2[p] = ident[q]
            sm2[p] = sm[q]
            ng2[p] = ng[q]
        cur, nxt = nxt, cur
        ident, ident2 = ident2, ident
        sm, sm2 = sm2, sm
        ng, ng2 = ng2, ng
        wg = drift[step_w[s]]
        agents_pass(
            t, cur, start, ncx, ncy, gx, gy, wg, has_drift, control[step_u[s]], par, obs,
            vstart, pvx, pvy, land, has_land, nxt, nn, sm, ng,
        )  # fmt: skip
        cur, nxt = nxt, cur
        min_nn[0] = min(min_nn[0], nn.min())
        if (s + 1) % record_every == 0:
            r = (s + 1) // record_every
            for p in range(n):
                for c in range(4):
                    rec[r, c, ident[p]] = cur[c, p]
    for p in range(n):
        for c in range(4):
            st[c, ident[p]] = cur[c, p]
        smax[ident[p]] = sm[p]
        nguard[ident[p]] = ng[p]


@njit(cache=True)
def blur_stack(phi, taps_x, taps_y, out):
    """Blur every frame of ``phi`` (K, ny, nx) into ``out``."""
    tmp = np.empty(phi.shape[1:])
    for k in range(phi.shape[0]):
        blur(phi[k], taps_x, taps_y, tmp, out[k])


@njit(cache=True)
def obstacle_distances(x, y, obs, vstart, pvx, pvy, out):
    """Signed distances of points (n,) to every obstacle, into ``out`` (n_obstacles, n)."""
    for o in range(obs.shape[0]):
        for p in range(x.shape[0]):
            out[o, p] = obstacle_signed_distance(x[p], y[p], o, obs, vstart, pvx, pvy)[0]
