"""Slow, obviously-correct twins of the compiled detection sweeps (small grids only)."""

from __future__ import annotations

import numpy as np

from adjointdoc._kernels.reference import upwind_states
from adjointdoc.choices import LIMITERS, SCHEMES
from adjointdoc.detection.kernels import front_kernels
from adjointdoc.detection.sweep import UPWIND_WIDTH
from adjointdoc.transport import cell_to_face


def correlate(field: np.ndarray, K: np.ndarray, oy: int, ox: int) -> np.ndarray:
    """``sum_d field(x0 + d) K(d)`` for every start cell x0, zero outside the grid."""
    ny, nx = field.shape
    by, bx = K.shape
    py, px = by + abs(oy) + 1, bx + abs(ox) + 1
    pad = np.zeros((ny + 2 * py, nx + 2 * px))
    pad[py:py + ny, px:px + nx] = field
    out = np.zeros((ny, nx))
    for a in range(by):
        for b in range(bx):
            if K[a, b] != 0.0:
                out += K[a, b] * pad[py + oy + a:py + oy + a + ny, px + ox + b:px + ox + b + nx]
    return out


def upwind_flux(left, right, a, eps):
    """``a (L + R) / 2 + A(a) (L - R) / 2``, ``A(a) = a^2 / sqrt(a^2 + eps^2)``: upwind, rounded."""
    A = a * a / np.sqrt(a * a + eps * eps)
    return 0.5 * a * (left + right) + 0.5 * A * (left - right)


def open_face_factors(land: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """1 on the faces between two water cells, 0 on the coast's faces and on the walls."""
    water = ~land
    ny, nx = land.shape
    ox, oy = np.zeros((ny, nx + 1)), np.zeros((ny + 1, nx))
    ox[:, 1:-1] = water[:, :-1] & water[:, 1:]
    oy[1:-1, :] = water[:-1, :] & water[1:, :]
    return ox, oy


def front_fields(phi: np.ndarray, vel: np.ndarray, scheme: str, limiter: str, eps: float,
                 land: np.ndarray | None = None):
    """The distinct model's fields: mean density, upwind cell flux, flux times velocity.

    With ``land`` the face velocities are zeroed on every face that does not lie
    between two water cells.
    """
    pb = 0.5 * (phi[:-1] + phi[1:])
    ax, ay = cell_to_face(vel)
    if land is not None:
        ox, oy = open_face_factors(land)
        ax, ay = ax * ox, ay * oy
    codes = (SCHEMES[scheme], LIMITERS[limiter])
    lx, ly = upwind_states(pb, np.ones_like(ax), np.ones_like(ay), *codes)
    rx, ry = upwind_states(pb, -np.ones_like(ax), -np.ones_like(ay), *codes)
    Fx = np.zeros(ax.shape)
    Fy = np.zeros(ay.shape)
    Fx[..., 1:-1] = upwind_flux(lx, rx, ax[..., 1:-1], eps)
    Fy[..., 1:-1, :] = upwind_flux(ly, ry, ay[..., 1:-1, :], eps)
    fx, fy = 0.5 * (Fx[..., :-1] + Fx[..., 1:]), 0.5 * (Fy[..., :-1, :] + Fy[..., 1:, :])
    cx, cy = 0.5 * (ax[..., :-1] + ax[..., 1:]), 0.5 * (ay[..., :-1, :] + ay[..., 1:, :])
    return pb, fx, fy, fx * cx, 0.5 * (fx * cy + fy * cx), fy * cy


def distinct_coverage(phi, vel, model, grid, scheme="muscl", limiter="vanleer",
                      eps=UPWIND_WIDTH, land=None) -> np.ndarray:
    """Loop twin of ``coverage(..., coverage_model="distinct")``.

    ``c = dA [B * phi_s + E * phi_t + sum_m K_m * (pb - f.e / V) + R * q / (2 V^2)]``
    with ``*`` the correlation, the window mean ``q`` of the squared across-track
    speed times the flux, and the kernels of :func:`front_kernels`; with ``land``
    the coast's faces are closed (:func:`front_fields`).
    """
    pb, fx, fy, qxx, qxy, qyy = front_fields(phi, vel, scheme, limiter, eps, land)
    nh, nv, M = model.heading.size, model.speed.size, model.window_intervals
    out = np.zeros((model.n_windows, nh, nv, *grid.shape))
    for j in range(nh):
        c, s = np.cos(model.heading[j]), np.sin(model.heading[j])
        for v in range(nv):
            V = model.speed[v]
            K, (oy, ox) = front_kernels(model, grid, j, v)
            for w, s0 in enumerate(model.window_index):
                total = correlate(phi[s0], K[M], oy, ox) + correlate(phi[s0 + M], K[M + 1], oy, ox)
                q = np.mean([s * s * qxx[k] - 2 * s * c * qxy[k] + c * c * qyy[k]
                             for k in range(s0, s0 + M)], axis=0)
                total += correlate(q / (2 * V * V), K[M + 2], oy, ox)
                for m in range(M):
                    k = s0 + m
                    total += correlate(pb[k] - (c * fx[k] + s * fy[k]) / V, K[m], oy, ox)
                out[w, j, v] = total * grid.cell_area
    return out
