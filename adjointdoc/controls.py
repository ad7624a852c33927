"""The admissible controls: the speed disk, projections onto it, and maps between grids.

The control of every agent is a velocity through the water ``u(x, t)``, shared
by the density and by the vehicles, and the vehicle obeys ``|u| <= u_max`` (its
top speed). The admissible set is therefore the *disk* in every cell and
interval. A per-component box ``|u_x|, |u_y| <= u_max`` contains the disk and
lets mass move at ``sqrt(2) u_max``; it is kept only as an explicit opt-in.

Conventions: a control has shape (K, 2, ny, nx), component 0 is x, 1 is y, km/h,
cell-centred and constant on each control interval.

Land: the controls of land cells (a mask True on land, as
``TransportProblem.land``) are not variables; they are fixed at zero.
:func:`zero_on_land` sets them so, and :func:`project`, :func:`prolong` and
:func:`restrict` do it when given the mask of the grid they return on.
"""

from __future__ import annotations

import numpy as np

from adjointdoc._kernels.faces import open_faces
from adjointdoc._kernels.grids import prolong_bilinear
from adjointdoc._kernels.linalg import disk_residual_squared, project_disk
from adjointdoc.errors import ValidationError
from adjointdoc.grid import Grid

__all__ = ["KINDS", "speed", "project", "check_kind", "admissibility", "optimality_residual",
           "costate_gradient",
           "prolong", "restrict", "zero_on_land"]

#: admissible sets: the speed disk (physical) and the component box (opt-in)
KINDS = ("disk", "box")


def check_kind(kind: str) -> str:
    """Validate the name of an admissible set."""
    if kind not in KINDS:
        raise ValidationError(
            f"unknown admissible set {kind!r}: allowed values are {list(KINDS)} ('disk' is "
            f"|u| <= u_max, what the vehicle obeys)"
        )
    return kind


def speed(u: np.ndarray) -> np.ndarray:
    """``|u|`` per interval and cell, shape (K, ny, nx) for a control (K, 2, ny, nx)."""
    return np.sqrt(u[:, 0] ** 2 + u[:, 1] ** 2)


def zero_on_land(u: np.ndarray, land: np.ndarray | None, *, copy: bool = True) -> np.ndarray:
    """A control (or any (..., ny, nx) field) with the values of land cells set to zero.

    Parameters
    ----------
    u : ndarray, shape (..., ny, nx)
        A control (K, 2, ny, nx), a curvature pair, a gradient.
    land : ndarray of bool, shape (ny, nx), or None
        True on land; None returns ``u`` unchanged (not copied).
    copy : bool
        If true (default) a copy is returned (of the same float dtype, float64 for
        other dtypes); if false, ``u`` (a writeable float array) is zeroed in place
        and returned.

    Returns
    -------
    ndarray, shape of ``u``
    """
    if land is None:
        return u
    land = np.asarray(land, dtype=bool)
    u = np.asarray(u)
    if land.shape != u.shape[-2:]:
        raise ValidationError(
            f"zero_on_land: the land mask has shape {land.shape}, but the field's last two "
            f"axes are {u.shape[-2:]}; pass the mask of the grid the field lives on"
        )
    out = np.array(u, dtype=u.dtype if u.dtype.kind == "f" else np.float64) if copy else u
    out[..., land] = 0.0
    return out


def project(u: np.ndarray, u_max: float, kind: str = "disk",
            land: np.ndarray | None = None) -> np.ndarray:
    """Euclidean projection of a control (K, 2, ny, nx) onto the disk (or the box).

    Parameters
    ----------
    u : ndarray, shape (K, 2, ny, nx)
    u_max : float
    kind : {"disk", "box"}
    land : ndarray of bool, shape (ny, nx), optional
        True on land: the admissible set is then ``{0}`` in the land cells, and
        their controls come out zero.

    Notes
    -----
    The disk projection scales each cell's vector by ``min(1, u_max / |u|)``;
    it is exact, separable per cell and commutes with any positive scalar
    weighting of the cells, so ``u = P(u - a g)`` for one ``a > 0`` per cell is
    the first-order optimality condition whatever the ``a``. With land the set
    is still a product of convex sets per cell (the disk on water, the origin on
    land), so the same holds.
    """
    if kind == "box":
        out = np.clip(u, -u_max, u_max)
    else:
        check_kind(kind)

        u = np.ascontiguousarray(u, dtype=np.float64)
        out = np.empty_like(u)
        cells = (u.shape[0], 2, -1)
        project_disk(u.reshape(cells), float(u_max), out.reshape(cells))
    if land is not None:
        zero_on_land(out, land, copy=False)
    return out


def admissibility(u: np.ndarray, u_max: float, density: np.ndarray | None = None,
                  grid: Grid | None = None) -> dict[str, float]:
    """How a control sits in the speed disk.

    Parameters
    ----------
    u : ndarray, shape (K, 2, ny, nx)
    u_max : float
    density : ndarray, shape (K + 1, ny, nx) or (K, ny, nx), optional
        The density the control moves; with ``grid``, the mass fractions moving
        faster than the bound are reported too (density of interval k is
        ``density[k]``).
    grid : Grid, optional

    Returns
    -------
    dict
        ``max_speed_kmh``, ``max_speed_over_bound`` (``max |u| / u_max``) and,
        with a density, ``fast_mass_fraction_mean`` and ``fast_mass_fraction_max``
        (the mass moving faster than ``u_max (1 + 1e-9)``, averaged over the
        intervals and in the worst interval).
    """
    s = speed(u)
    out = {"max_speed_kmh": float(s.max()) if s.size else 0.0}
    out["max_speed_over_bound"] = out["max_speed_kmh"] / u_max
    if density is not None and grid is not None:
        K = u.shape[0]
        mass = np.asarray(density)[:K] * grid.cell_area
        fast = np.sum(mass * (s > u_max * (1 + 1e-9)), axis=(1, 2)) / np.sum(mass, axis=(1, 2))
        out["fast_mass_fraction_mean"] = float(fast.mean())
        out["fast_mass_fraction_max"] = float(fast.max())
    return out


def costate_gradient(lam: np.ndarray, grid: Grid,
                     land: np.ndarray | None = None) -> np.ndarray:
    """Central-difference gradient of a costate field, (..., ny, nx) -> (..., 2, ny, nx).

    One-sided at the walls. This is the ``grad(lambda)`` of the continuous
    control condition ``dH/du = dL/du + phi grad(lambda)``.

    With ``land`` (True on land) a face touching land counts as a wall: a water
    cell uses the differences across its open faces only (their mean where both
    sides are open, the one-sided difference at the coast), and the gradient is
    zero on land and in a water cell closed on both sides.
    """
    if land is None:
        gy, gx = np.gradient(lam, grid.dy, grid.dx, axis=(-2, -1))
        return np.stack([gx, gy], axis=-3)

    ox, oy = open_faces(land)
    dx = np.diff(lam, axis=-1) / grid.dx * ox[:, 1:-1]  # interior x faces
    dy = np.diff(lam, axis=-2) / grid.dy * oy[1:-1, :]
    fx = np.zeros(lam.shape[:-1] + (lam.shape[-1] + 1,))
    fy = np.zeros(lam.shape[:-2] + (lam.shape[-2] + 1, lam.shape[-1]))
    fx[..., 1:-1] = dx
    fy[..., 1:-1, :] = dy
    nx_open = ox[:, :-1] + ox[:, 1:]  # open x faces of each cell: 0, 1 or 2
    ny_open = oy[:-1, :] + oy[1:, :]
    gx = (fx[..., :-1] + fx[..., 1:]) / np.maximum(nx_open, 1.0)
    gy = (fy[..., :-1, :] + fy[..., 1:, :]) / np.maximum(ny_open, 1.0)
    return np.stack([gx, gy], axis=-3)


def _axis_weights(n_from: int, n_to: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation of cell-centred values from n_from to n_to cells on one axis.

    Cell centres sit at ``(i + 1/2) L / n``; outside the outermost centres the
    value is held constant (no extrapolation).
    """
    pos = (np.arange(n_to) + 0.5) * n_from / n_to - 0.5
    pos = np.clip(pos, 0.0, n_from - 1.0)
    i0 = np.minimum(np.floor(pos).astype(np.int64), max(n_from - 2, 0))
    t = pos - i0
    i1 = np.minimum(i0 + 1, n_from - 1)
    return i0, i1, t


def prolong(field: np.ndarray, coarse: Grid, fine: Grid,
            land: np.ndarray | None = None) -> np.ndarray:
    """Bilinear interpolation of a cell-centred field (..., ny_c, nx_c) to ``fine``.

    Parameters
    ----------
    field : ndarray, shape (..., coarse.ny, coarse.nx)
    coarse, fine : Grid
        Grids of the same region.
    land : ndarray of bool, shape (fine.ny, fine.nx), optional
        The fine grid's land mask: the result is zero on its land cells (a
        control's land cells are not variables).

    Returns
    -------
    ndarray, shape (..., fine.ny, fine.nx)

    Notes
    -----
    Used by coarse-to-fine continuation: a control solved on a coarse grid is
    interpolated to the next grid as its starting point. Bilinear interpolation
    of a control inside the disk stays inside the disk (the disk is convex), up
    to round-off that :func:`project` removes.
    """
    if abs(coarse.Lx - fine.Lx) > 1e-9 * fine.Lx or abs(coarse.Ly - fine.Ly) > 1e-9 * fine.Ly:
        raise ValidationError(
            f"prolong: the grids cover different regions ({coarse.Lx} x {coarse.Ly} km and "
            f"{fine.Lx} x {fine.Ly} km); both must cover the same region"
        )
    field = np.asarray(field)
    if field.dtype not in (np.float32, np.float64):
        field = field.astype(float)
    if field.shape[-2:] != coarse.shape:
        raise ValidationError(
            f"prolong: field has shape {field.shape}; its last two axes must be the coarse "
            f"grid's (ny, nx) = {coarse.shape}"
        )

    jy0, jy1, ty = _axis_weights(coarse.ny, fine.ny)
    ix0, ix1, tx = _axis_weights(coarse.nx, fine.nx)
    lead = field.shape[:-2]
    out = np.empty((*lead, *fine.shape))
    prolong_bilinear(np.ascontiguousarray(field).reshape(-1, *coarse.shape), jy0, jy1, ty,
                     ix0, ix1, tx, out.reshape(-1, *fine.shape))
    if land is not None:
        zero_on_land(out, land, copy=False)
    return out


def _overlaps(n_from: int, n_to: int) -> np.ndarray:
    """(n_to, n_from) fractions of each target cell that each source cell covers (rows sum to 1)."""
    edges_from = np.linspace(0.0, 1.0, n_from + 1)
    edges_to = np.linspace(0.0, 1.0, n_to + 1)
    lo = np.maximum(edges_to[:-1, None], edges_from[None, :-1])
    hi = np.minimum(edges_to[1:, None], edges_from[None, 1:])
    return np.maximum(hi - lo, 0.0) * n_to


def restrict(field: np.ndarray, fine: Grid, coarse: Grid,
             land: np.ndarray | None = None) -> np.ndarray:
    """Cell averages of a fine cell-centred field on a coarse grid of the same region.

    Parameters
    ----------
    field : ndarray, shape (..., fine.ny, fine.nx)
    fine, coarse : Grid
        Grids of the same region; any cell counts.
    land : ndarray of bool, shape (coarse.ny, coarse.nx), optional
        The coarse grid's land mask: the result is zero on its land cells (for a
        control; a density restricted so loses the mass of those cells, and is
        to be renormalised).

    Returns
    -------
    ndarray, shape (..., coarse.ny, coarse.nx)
        The area-weighted mean of the fine cells over each coarse cell: for an
        integer ratio the mean of each block of cells. It conserves mass
        (``coarse.integrate`` of the result equals ``fine.integrate`` of the
        field) and keeps a density non-negative.
    """
    if abs(coarse.Lx - fine.Lx) > 1e-9 * fine.Lx or abs(coarse.Ly - fine.Ly) > 1e-9 * fine.Ly:
        raise ValidationError(
            f"restrict: the grids cover different regions ({fine.Lx} x {fine.Ly} km and "
            f"{coarse.Lx} x {coarse.Ly} km); both must cover the same region"
        )
    f = np.asarray(field, dtype=float)
    if f.shape[-2:] != fine.shape:
        raise ValidationError(f"restrict: field has shape {f.shape}; its last two axes must be "
                              f"the fine grid's (ny, nx) = {fine.shape}")
    if f.shape[-2:] == coarse.shape:  # the same grid: exactly the field
        out = f.copy()
    else:
        wy, wx = _overlaps(fine.ny, coarse.ny), _overlaps(fine.nx, coarse.nx)
        out = np.einsum("ji,...ik,lk->...jl", wy, f, wx)
    if land is not None:
        zero_on_land(out, land, copy=False)
    return out


def optimality_residual(gradient: np.ndarray, u: np.ndarray, u_max: float | None,
                        kind: str = "disk", weight: float = 1.0) -> float:
    """Norm of the projected gradient ``|P(u - g) - u|``.

    Parameters
    ----------
    gradient : ndarray, shape (K, 2, ny, nx)
        The L2 gradient of J (the derivative divided by ``cell_area * Dt``).
    u : ndarray, shape (K, 2, ny, nx)
    u_max : float or None
        Speed bound; ``None`` means unconstrained (the residual is ``|g|``).
    kind : {"disk", "box"}
    weight : float
        ``cell_area * Dt``, so that the result is the L2(A x [0, T]) norm.

    Returns
    -------
    float
        Zero exactly at a first-order stationary point of the constrained problem.
    """
    if u_max is None:
        return float(np.sqrt(weight * np.sum(gradient * gradient)))
    if kind == "disk":
        u = np.ascontiguousarray(u, dtype=np.float64)
        g = np.ascontiguousarray(gradient, dtype=np.float64)
        cells = (u.shape[0], 2, -1)
        return float(np.sqrt(weight * disk_residual_squared(u.reshape(cells), g.reshape(cells),
                                                             float(u_max))))
    r = project(u - gradient, u_max, kind) - u
    return float(np.sqrt(weight * np.sum(r * r)))
