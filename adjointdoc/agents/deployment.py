"""Where the agents start: samples of the initial density, kept out of the obstacles."""

from __future__ import annotations

import warnings

import numpy as np

from adjointdoc.agents.checks import float_array
from adjointdoc.agents.obstacles import inside_any
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid

__all__ = ["hilbert_order", "stratified_sample", "initial_positions"]


def hilbert_order(nx: int, ny: int) -> np.ndarray:
    """Flat cell indices ``j * nx + i`` of an (ny, nx) grid in the order of a Hilbert curve.

    The curve of the enclosing 2^p x 2^p square visits every cell once, and cells
    close along it are close in space; cells outside the grid are dropped.
    """
    m = 1 << max(0, int(np.ceil(np.log2(max(nx, ny, 1)))))
    d = np.arange(m * m, dtype=np.int64)
    x = np.zeros_like(d)
    y = np.zeros_like(d)
    t = d.copy()
    s = 1
    while s < m:
        rx = 1 & (t // 2)
        ry = 1 & (t ^ rx)
        flip = (ry == 0) & (rx == 1)
        x = np.where(flip, s - 1 - x, x)
        y = np.where(flip, s - 1 - y, y)
        swap = ry == 0
        x, y = np.where(swap, y, x), np.where(swap, x, y)
        x += s * rx
        y += s * ry
        t //= 4
        s *= 2
    keep = (x < nx) & (y < ny)
    return (y * nx + x)[keep]


def stratified_sample(phi0: np.ndarray, n: int, grid: Grid, rng) -> np.ndarray:
    """N positions that represent ``phi0``: systematic sampling along a Hilbert curve.

    Returns
    -------
    ndarray, shape (n, 2)
        km. Agent k takes the cell where the mass accumulated along the curve
        crosses ``(k + U) / n`` (one shared U ~ U[0, 1)), and a uniform point
        inside it.

    Notes
    -----
    Every block of the curve holding mass m receives ``n m`` agents up to one,
    so the swarm represents phi0 without the clumps and holes of an iid draw
    (which are sampling noise of the deployment, not of the density). Each
    position is still distributed as phi0.
    """
    cells = hilbert_order(grid.nx, grid.ny)
    mass = np.maximum(phi0, 0.0).ravel()[cells]
    cum = np.cumsum(mass) / mass.sum()
    k = np.searchsorted(cum, (np.arange(n) + rng.random()) / n, side="right")
    cell = cells[np.minimum(k, cells.size - 1)]
    j, i = np.divmod(cell, grid.nx)
    return np.stack([(i + rng.random(n)) * grid.dx, (j + rng.random(n)) * grid.dy], axis=1)


def initial_positions(initial, n, phi0, grid: Grid, rng, obstacles) -> np.ndarray:
    if isinstance(initial, str):
        if initial not in ("sample", "stratified", "random"):
            raise ValidationError(
                f"initial={initial!r} is not a deployment mode; allowed: 'sample' (iid from "
                "phi0), 'stratified' (a stratified sample of phi0), 'random' (uniform over "
                "the region) or an (n_agents, 2) array"
            )
        pos = np.empty((n, 2))
        todo = np.arange(n)
        p = (phi0 * grid.cell_area).ravel()
        p = p / p.sum()
        for _attempt in range(1000):
            m = todo.size
            if initial == "stratified" and _attempt == 0:
                xy = stratified_sample(phi0, m, grid, rng)
                px, py = xy[:, 0], xy[:, 1]
            elif initial in ("sample", "stratified"):
                # redraws of agents that fell into an obstacle are iid from phi0
                cell = rng.choice(p.size, size=m, p=p)
                j, i = np.divmod(cell, grid.nx)
                px = (i + rng.random(m)) * grid.dx
                py = (j + rng.random(m)) * grid.dy
            else:
                px = rng.random(m) * grid.Lx
                py = rng.random(m) * grid.Ly
            pos[todo, 0] = px
            pos[todo, 1] = py
            todo = todo[inside_any(px, py, obstacles)]
            if _attempt == 0 and todo.size:
                warnings.warn(
                    f"{todo.size} of {n} initial agent positions drawn ({initial!r}) fell "
                    "inside an obstacle and were redrawn outside it (the deployment is the "
                    "initial density restricted to the free space)",
                    UserWarning, stacklevel=3,
                )
            if todo.size == 0:
                return pos
        raise ValidationError(
            "could not place agents outside the obstacles after 1000 rejection rounds; "
            "the obstacles cover (almost) all of the initial density"
        )
    pos = np.array(float_array("initial", initial, f"a deployment mode or a ({n}, 2) "
                                                   f"array of km"))
    if pos.shape != (n, 2) or not np.all(np.isfinite(pos)):
        raise ShapeError(f"initial positions have shape {pos.shape}, expected ({n}, 2) finite km")
    if np.any((pos[:, 0] < 0) | (pos[:, 0] > grid.Lx) | (pos[:, 1] < 0) | (pos[:, 1] > grid.Ly)):
        raise ValidationError(
            f"initial positions must lie in [0, {grid.Lx}] x [0, {grid.Ly}] km"
        )
    if np.any(inside_any(pos[:, 0], pos[:, 1], obstacles)):
        raise ValidationError("an initial position lies inside an obstacle; move it outside")
    return pos
