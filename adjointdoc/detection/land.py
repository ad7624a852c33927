"""Targets on a map with land: the starts whose tracks stay at sea.

A land mask (bool, shape (ny, nx), True on land) changes the target law, not
the coverage: targets start on water only, and a target whose straight track
over its window would enter a land cell is not in the population. The law of
the window start, the heading and the speed keeps its weights; given them, the
start is uniform on the starts whose track stays at sea.

On the quadrature this is a 0/1 weight per start cell for every heading and
speed node, :func:`start_weights`; :class:`SeaStarts` holds them normalised for
the detection sweep, and :func:`draw_starts_at_sea` draws the continuous starts of
the same law for the Monte Carlo checks (:meth:`~adjointdoc.detection.TargetModel.sample`
with ``land``). With land, the distinct model's sensor flux crosses no coast
(the face velocities take the factors of
:func:`adjointdoc._kernels.faces.open_faces`).
"""

from __future__ import annotations

import weakref
from typing import TYPE_CHECKING

import numpy as np

from adjointdoc._kernels import detection as kd
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid

if TYPE_CHECKING:  # pragma: no cover
    from adjointdoc.detection.model import TargetModel

__all__ = ["tracks_at_sea", "start_weights", "SeaStarts", "draw_starts_at_sea",
           "ACCEPTANCE_MIN"]

#: the least fraction of candidate starts that the rejection sampler accepts before it
#: refuses: below it the mask leaves (almost) no room for the target law's tracks
ACCEPTANCE_MIN = 1e-3


def tracks_at_sea(x0: np.ndarray, theta: np.ndarray, speed: np.ndarray, hours: float,
                  grid: Grid, land: np.ndarray) -> np.ndarray:
    """Whether each straight track stays at sea over ``hours``.

    Parameters
    ----------
    x0 : ndarray, shape (n, 2)
        Starts, km.
    theta : ndarray, shape (n,)
        Headings, rad.
    speed : ndarray, shape (n,)
        Speeds, km/h.
    hours : float
        Duration of the track (the window tau), h.
    grid : Grid
    land : ndarray of bool, shape (ny, nx)
        True on land (checked by :meth:`Grid.check_land`).

    Returns
    -------
    ndarray of bool, shape (n,)

    Notes
    -----
    The track is the segment ``x0 + s V e_theta``, ``s in [0, hours]``. It is at
    sea when every cell it passes through, the start cell included, is water;
    points outside the rectangle count as sea, as tracks that leave the region
    do without land. The cells are walked exactly, in the order the segment
    crosses them: a track that only touches a land cell's corner stays at sea
    (a point on a grid line belongs to the cell above or to the right of it).
    """
    land = grid.check_land(land)
    x0 = np.asarray(x0, dtype=float)
    theta = np.asarray(theta, dtype=float).ravel()
    speed = np.asarray(speed, dtype=float).ravel()
    n = theta.size
    if x0.shape != (n, 2) or speed.shape != (n,):
        raise ShapeError(f"x0 {x0.shape}, theta {theta.shape} and speed {speed.shape} must be "
                         f"(n, 2), (n,) and (n,) with the same n")
    length = speed * float(hours)
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(theta))
            and np.all(np.isfinite(length))):
        raise ValidationError("tracks_at_sea needs finite starts, headings, speeds and hours")
    out = np.empty(n, dtype=np.bool_)
    kd.tracks_at_sea(np.ascontiguousarray(x0[:, 0]), np.ascontiguousarray(x0[:, 1]),
                     length * np.cos(theta), length * np.sin(theta), land, grid.dx, grid.dy, out)
    return out


def start_weights(model: TargetModel, grid: Grid, land: np.ndarray) -> np.ndarray:
    """The 0/1 weights ``m_{j,v}(x0)`` of the start cells of every heading and speed node.

    Parameters
    ----------
    model : TargetModel
    grid : Grid
    land : ndarray of bool, shape (ny, nx)

    Returns
    -------
    ndarray, shape (n_headings, n_speeds, ny, nx)
        1.0 where the track of heading ``theta_j`` and speed ``V_v`` from the cell
        centre x0 stays at sea over the window ``tau`` (:func:`tracks_at_sea`), 0.0
        elsewhere (every land cell among them).
    """
    land = grid.check_land(land)
    X, Y = grid.mesh()
    x0 = np.stack([X.ravel(), Y.ravel()], axis=1)
    nh, nv = model.heading.size, model.speed.size
    out = np.empty((nh, nv, *grid.shape))
    for j in range(nh):
        theta = np.full(x0.shape[0], model.heading[j])
        for v in range(nv):
            speed = np.full(x0.shape[0], model.speed[v])
            out[j, v] = tracks_at_sea(x0, theta, speed, model.window_hours, grid,
                                      land).reshape(grid.shape)
    return out


class SeaStarts:
    """The start weights of one (target model, grid, land mask), ready for the sweep.

    Built once (per objective, or per call of :func:`~adjointdoc.detection.probability`
    given a mask) and passed as ``land=`` to the sweep's functions.

    Parameters
    ----------
    model : TargetModel
    grid : Grid
    land : ndarray of bool, shape (ny, nx)

    Attributes
    ----------
    land : ndarray of bool, shape (ny, nx)
        The checked mask.
    weights : ndarray, shape (n_headings, n_speeds, ny, nx)
        ``m_{j,v}(x0)`` (:func:`start_weights`).
    counts : ndarray, shape (n_headings, n_speeds)
        ``sum_x0 m_{j,v}(x0)``, the admissible start cells of each node.
    cells : ndarray, shape (n_headings, n_speeds, ny, nx)
        ``m / sum_x0 m``: the start law of each node, uniform on its admissible
        cells (zero for a node of zero weight in every window without one).

    Raises
    ------
    ValidationError
        If a heading and speed node of positive weight has no start cell whose
        track stays at sea: the conditioned law does not exist.

    Notes
    -----
    ``P_t = sum_{s,j,v} w_s w_sj w_v sum_x0 m_{j,v}(x0) F(c) / sum_x0 m_{j,v}(x0)``:
    the heading and speed law keeps its weights, and the derivative takes the same
    weights (the coverage's transposed correlation is unchanged). Without land
    every m is one and this is the mean over the cells.
    """

    def __init__(self, model: TargetModel, grid: Grid, land: np.ndarray):
        self.land = grid.check_land(land)
        self.weights = start_weights(model, grid, self.land)
        self.counts = self.weights.sum(axis=(2, 3))
        law = model.heading_weights[:, :, None] * model.speed_weight[None, None, :]
        empty = (law > 0).any(axis=0) & (self.counts == 0)
        if empty.any():
            j, v = np.argwhere(empty)[0]
            raise ValidationError(
                f"no water cell starts a track of heading {np.rad2deg(model.heading[j]):.1f} "
                f"deg at {model.speed[v]:.3g} km/h that stays at sea for the window of "
                f"{model.window_hours} h ({int(empty.sum())} heading and speed nodes have "
                f"none): the target law conditioned on staying at sea does not exist; use a "
                f"shorter window (window_hours), slower targets (speed_max_kmh) or a mask "
                f"with more open water")
        self.cells = self.weights / np.maximum(self.counts, 1.0)[:, :, None, None]
        self._model = weakref.ref(model)
        self._grid = (grid.nx, grid.ny, grid.Lx, grid.Ly)

    def check(self, model: TargetModel, grid: Grid) -> SeaStarts:
        """``self`` if it was built for ``model`` and ``grid``, else a :class:`ValidationError`."""
        if self._model() is not model or self._grid != (grid.nx, grid.ny, grid.Lx, grid.Ly):
            raise ValidationError(
                "these SeaStarts were built for another target model or grid; build them "
                "with SeaStarts(model, grid, land) for the model and grid of the sweep, or "
                "pass the land mask itself")
        return self


def draw_starts_at_sea(theta: np.ndarray, speed: np.ndarray, hours: float,
                       rng: np.random.Generator, grid: Grid, land: np.ndarray) -> np.ndarray:
    """Starts uniform on the region, redrawn until each track stays at sea.

    Parameters
    ----------
    theta, speed : ndarray, shape (n,)
        The drawn headings (rad) and speeds (km/h), kept.
    hours : float
        The window tau, h.
    rng : numpy.random.Generator
    grid : Grid
    land : ndarray of bool, shape (ny, nx)

    Returns
    -------
    ndarray, shape (n, 2)
        ``x0``, km: given its heading and speed, uniform on the starts whose
        track stays at sea (:func:`tracks_at_sea`).

    Raises
    ------
    ValidationError
        If fewer than :data:`ACCEPTANCE_MIN` of the candidates keep their track at
        sea, or if none of ``16 / ACCEPTANCE_MIN`` candidates does for one of the
        headings and speeds.

    Notes
    -----
    Only the start is redrawn: the heading and speed keep their law, as the
    quadrature's weights do (:class:`SeaStarts`). Redrawing them with the start
    would favour the headings that run along the coast. Candidates are drawn
    in rounds, doubling for the targets still without a start.
    """
    land = grid.check_land(land)
    theta = np.asarray(theta, dtype=float).ravel()
    speed = np.asarray(speed, dtype=float).ravel()
    n = theta.size
    x0 = np.empty((n, 2))
    pending = np.arange(n)
    tried = accepted = 0
    per_target = 1
    limit = int(16 / ACCEPTANCE_MIN)
    while pending.size:
        k = np.repeat(pending, per_target)
        cand = np.stack([rng.uniform(0, grid.Lx, k.size), rng.uniform(0, grid.Ly, k.size)],
                        axis=1)
        ok = tracks_at_sea(cand, theta[k], speed[k], hours, grid, land)
        tried += ok.size
        accepted += int(ok.sum())
        if tried >= 10 * max(n, 1000) and accepted < ACCEPTANCE_MIN * tried:
            raise ValidationError(
                f"only {accepted} of {tried} candidate target starts keep their track at sea "
                f"(acceptance {accepted / tried:.1e} < {ACCEPTANCE_MIN:g}): the land mask "
                f"leaves almost no room for tracks of the target law; use a shorter window, "
                f"slower targets or a mask with more open water")
        ok = ok.reshape(pending.size, per_target)
        hit = ok.any(axis=1)
        first = ok.argmax(axis=1)
        cand = cand.reshape(pending.size, per_target, 2)
        x0[pending[hit]] = cand[hit, first[hit]]
        pending = pending[~hit]
        if pending.size and 2 * per_target > limit:
            q = pending[0]
            raise ValidationError(
                f"no start of {2 * per_target - 1} candidates keeps a track of heading "
                f"{np.rad2deg(theta[q]):.1f} deg at {speed[q]:.3g} km/h at sea for {hours} h "
                f"(acceptance below {ACCEPTANCE_MIN:g}); use a shorter window, slower "
                f"targets or a mask with more open water")
        per_target *= 2
    return x0
