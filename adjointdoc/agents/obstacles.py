"""Convex obstacles (discs and polygons), packed for the kernels, and distances to them.

Each obstacle is physical at all times (an agent never enters it) and is seen
by the controller from its ``known_from`` time on. :func:`land_obstacles` turns a
land mask into a few axis-aligned rectangles, the obstacles of the land.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from adjointdoc._kernels import agents as kern
from adjointdoc.agents.checks import check_positive, float_array
from adjointdoc.errors import ValidationError
from adjointdoc.grid import Grid

__all__ = ["Disc", "ConvexPolygon", "Obstacle", "obstacle_distance", "check_obstacles",
           "pack_obstacles", "inside_any", "land_obstacles", "land_rectangles"]


def _known_from(val: float | None) -> float:
    if val is None:
        return -math.inf
    if isinstance(val, bool | np.bool_) or not isinstance(val, numbers.Real) \
            or not np.isfinite(val):
        raise ValidationError(
            f"obstacle known_from={val!r} must be a finite time in hours, or None for "
            "'known from the start'"
        )
    return float(val)


@dataclass(frozen=True)
class Disc:
    """Circular obstacle.

    Parameters
    ----------
    centre : (2,) km
    radius : float
        km, positive.
    known_from : float or None
        Time (hours) from which the controller sees it; None means from the start.
        The obstacle is physical at all times: an agent never enters it.
    """

    centre: tuple[float, float]
    radius: float
    known_from: float | None = None

    def __post_init__(self) -> None:
        c = float_array("Disc centre", self.centre, "two numbers (km)")
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValidationError(f"Disc centre={self.centre!r} must be two finite numbers (km)")
        check_positive("Disc", "radius", self.radius, 2.0)
        _known_from(self.known_from)
        object.__setattr__(self, "centre", (float(c[0]), float(c[1])))

    def to_dict(self) -> dict:
        return {"kind": "disc", **asdict(self)}


@dataclass(frozen=True)
class ConvexPolygon:
    """Convex polygonal obstacle.

    Parameters
    ----------
    vertices : (m, 2) km, m >= 3
        Strictly convex, either orientation (stored counter-clockwise).
    known_from : float or None
        As for :class:`Disc`.
    """

    vertices: tuple
    known_from: float | None = None
    _v: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        v = float_array("ConvexPolygon vertices", self.vertices, "an (m, 2) array of km")
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3 or not np.all(np.isfinite(v)):
            raise ValidationError(
                f"ConvexPolygon vertices has shape {v.shape}; it must be (m, 2) with m >= 3 "
                "finite points (km)"
            )
        e = np.roll(v, -1, axis=0) - v
        cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
        if not (np.all(cross > 0) or np.all(cross < 0)):
            raise ValidationError(
                "ConvexPolygon vertices are not strictly convex (turns of mixed sign or "
                "collinear points); list the hull vertices in order, without repeats"
            )
        if cross[0] < 0:
            v = v[::-1].copy()
        _known_from(self.known_from)
        object.__setattr__(self, "vertices", tuple(map(tuple, v.tolist())))
        object.__setattr__(self, "_v", v)

    def to_dict(self) -> dict:
        return {
            "kind": "polygon",
            "vertices": [list(p) for p in self.vertices],
            "known_from": self.known_from,
        }


Obstacle = Disc | ConvexPolygon


def check_obstacles(obstacles) -> tuple[Obstacle, ...]:
    """``obstacles`` as a tuple of :class:`Disc` and :class:`ConvexPolygon`, or a clear error.

    ``None`` means no obstacle. A single obstacle, a string or anything else that is
    not a sequence of obstacles is refused, naming the entry and the fix.
    """
    if obstacles is None:
        return ()
    if isinstance(obstacles, Disc | ConvexPolygon):
        raise ValidationError(
            f"obstacles={obstacles!r} is one obstacle; pass a sequence of them, e.g. "
            f"obstacles=[{type(obstacles).__name__}(...)]"
        )
    if isinstance(obstacles, str | bytes | dict) or not isinstance(obstacles, Iterable):
        raise ValidationError(
            f"obstacles must be a sequence of Disc or ConvexPolygon, not "
            f"{type(obstacles).__name__}; e.g. obstacles=[Disc((5.0, 5.0), 2.0)]"
        )
    obstacles = tuple(obstacles)
    for o, ob in enumerate(obstacles):
        if not isinstance(ob, Disc | ConvexPolygon):
            shown = repr(ob) if len(repr(ob)) <= 40 else f"{repr(ob)[:30]}..."
            raise ValidationError(
                f"obstacles[{o}] = {shown} ({type(ob).__name__}) is not an obstacle; allowed: "
                f"Disc(centre, radius) or ConvexPolygon(vertices), e.g. Disc((5.0, 5.0), 2.0) "
                f"for a disc of radius 2 km at (5, 5) km"
            )
    return obstacles


def pack_obstacles(obstacles: Sequence[Obstacle]):
    """Flatten obstacles into the table ``obs`` (n, 8) and vertex arrays of the kernels."""
    obstacles = check_obstacles(obstacles)
    m = len(obstacles)
    obs = np.zeros((m, 8))
    vstart = np.zeros(m + 1, np.int64)
    px: list[float] = []
    py: list[float] = []
    for o, ob in enumerate(obstacles):
        obs[o, kern.O_KNOWN] = _known_from(ob.known_from)
        if isinstance(ob, Disc):
            obs[o, kern.O_KIND] = kern.DISC
            obs[o, kern.O_CX], obs[o, kern.O_CY] = ob.centre
            obs[o, kern.O_RAD] = ob.radius
            obs[o, kern.O_BCX], obs[o, kern.O_BCY] = ob.centre
            obs[o, kern.O_BRAD] = ob.radius
        elif isinstance(ob, ConvexPolygon):
            obs[o, kern.O_KIND] = kern.POLYGON
            v = ob._v
            px.extend(v[:, 0])
            py.extend(v[:, 1])
            c = v.mean(axis=0)
            obs[o, kern.O_BCX], obs[o, kern.O_BCY] = c
            obs[o, kern.O_BRAD] = float(np.max(np.hypot(v[:, 0] - c[0], v[:, 1] - c[1])))
        else:
            raise ValidationError(
                f"obstacles[{o}] is a {type(ob).__name__}; allowed: Disc or ConvexPolygon"
            )
        vstart[o + 1] = len(px)
    return obs, vstart, np.asarray(px, dtype=float), np.asarray(py, dtype=float)


def obstacle_distance(
    x: np.ndarray, y: np.ndarray, obstacles: Sequence[Obstacle]
) -> np.ndarray:
    """Signed distance of points to each obstacle boundary (positive outside).

    Parameters
    ----------
    x, y : ndarray, shape (n,)
        km.
    obstacles : sequence of Disc or ConvexPolygon

    Returns
    -------
    ndarray, shape (len(obstacles), n)
        km; negative inside.
    """
    x = np.ascontiguousarray(x, dtype=float).ravel()
    y = np.ascontiguousarray(y, dtype=float).ravel()
    obs, vstart, pvx, pvy = pack_obstacles(obstacles)
    out = np.empty((len(obstacles), x.size))
    kern.obstacle_distances(x, y, obs, vstart, pvx, pvy, out)
    return out


def inside_any(x, y, obstacles) -> np.ndarray:
    """Whether each point (x, y) lies in (or on) any of the obstacles; same shape as x."""
    if not obstacles:
        return np.zeros(np.shape(x), bool)
    return np.any(obstacle_distance(x, y, obstacles) <= 0.0, axis=0)


def land_rectangles(land: np.ndarray) -> np.ndarray:
    """The land cells of a mask as disjoint blocks of cells, few of them.

    Parameters
    ----------
    land : ndarray of bool, shape (ny, nx)
        True on land.

    Returns
    -------
    ndarray of int64, shape (m, 4)
        Rows ``(i0, i1, j0, j1)``: the cells ``land[j0:j1, i0:i1]``, all land.
        Every land cell lies in exactly one block.

    Notes
    -----
    Each row is cut into its maximal runs of land; a run is then merged with the
    block above it when the row before holds the identical run (same first and
    last column). So ``m`` is at most the number of runs over all rows, and a
    coast that is straight over several rows is one block.
    """
    land = np.asarray(land, dtype=bool)
    ny, nx = land.shape
    blocks: list[list[int]] = []
    open_runs: dict[tuple[int, int], int] = {}  # run of the row above -> its block
    for j in range(ny):
        row = np.concatenate(([False], land[j], [False]))
        edges = np.flatnonzero(row[1:] != row[:-1])
        runs = list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))
        now: dict[tuple[int, int], int] = {}
        for run in runs:
            b = open_runs.get(run)
            if b is None:
                b = len(blocks)
                blocks.append([run[0], run[1], j, j + 1])
            else:
                blocks[b][3] = j + 1
            now[run] = b
        open_runs = now
    return np.asarray(blocks, dtype=np.int64).reshape(-1, 4)


def land_obstacles(land, grid: Grid) -> tuple[ConvexPolygon, ...]:
    """The land of a mask as axis-aligned rectangular obstacles.

    Parameters
    ----------
    land : array_like of bool, shape (ny, nx)
        True on land cells (:meth:`Grid.check_land` rules; 0/1 numbers too).
    grid : Grid
        The grid of the mask.

    Returns
    -------
    tuple of ConvexPolygon
        One rectangle per block of :func:`land_rectangles`, in km, known from
        the start; together they cover exactly the land cells. Like every
        obstacle each is physical: an agent never enters it.

    Notes
    -----
    The agents' kernels loop over every obstacle for every agent and step, so
    the land is handed to them as few rectangles, not one square per cell.
    """
    if not isinstance(grid, Grid):
        raise ValidationError(f"grid must be a Grid, got {type(grid).__name__}; e.g. "
                              f"Grid(nx=64, ny=64, Lx=90.0, Ly=82.51)")
    mask = grid.check_land(land)
    out = []
    for i0, i1, j0, j1 in land_rectangles(mask):
        x0, x1, y0, y1 = i0 * grid.dx, i1 * grid.dx, j0 * grid.dy, j1 * grid.dy
        out.append(ConvexPolygon(((x0, y0), (x1, y0), (x1, y1), (x0, y1))))
    return tuple(out)
