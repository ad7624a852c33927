"""Targets on a map with land: the starts whose tracks stay at sea.

A land mask (bool, shape (ny, nx), True on land) changes the target law, not
the coverage: targets start on water only, and a target whose straight track
over its window would enter a land cell is not in the population. The law of
the window start, the heading and the speed keeps its weights; given them, the
start is uniform on the starts whose track stays at sea.

On the quadrature this is a 0/1 weight per start cell for every heading and
speed node, :func:`start_weights`; :class:`SeaStarts` holds them normalised for
the detection sweep; :func:`~adjointdoc.detection.model.draw_starts_at_sea` draws
the continuous starts of the same law for the Monte Carlo checks
(:meth:`~adjointdoc.detection.TargetModel.sample` with ``land``). With land,
the distinct model's sensor flux crosses no coast (the face velocities take the
factors of :func:`adjointdoc._kernels.faces.open_faces`).
"""

from __future__ import annotations

import weakref

import numpy as np

from adjointdoc.detection.model import TargetModel, tracks_at_sea
from adjointdoc.errors import ValidationError
from adjointdoc.grid import Grid

__all__ = ["start_weights", "SeaStarts"]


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


