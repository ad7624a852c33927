"""``J = -P_t`` of the density path, as an objective term of the reduced functional."""

from __future__ import annotations

import numpy as np

from adjointdoc.detection.function import check_form
from adjointdoc.detection.kernels import check_spectra_bytes
from adjointdoc.detection.land import SeaStarts
from adjointdoc.detection.model import TargetModel
from adjointdoc.detection.sweep import (
    check_coverage_model,
    check_precision,
    check_workers,
    probability,
    probability_and_derivative,
)
from adjointdoc.errors import ValidationError
from adjointdoc.objectives import Objective

__all__ = ["TrackDetectionObjective"]


# ========================================================= objective
class TrackDetectionObjective(Objective):
    """``J = -P_t`` of the density path, for the adjoint solvers.

    Parameters
    ----------
    model : TargetModel
    form : {"poisson", "binomial"}, optional
        Defaults to ``model.detection_form``.
    workers : int, optional
        Threads of each sweep, see :func:`probability` (default: as many as Numba runs).
    precision : {"double", "single"}
        See :func:`probability`.
    spectra_bytes : int, optional
        Memory for the kernel spectra kept between evaluations, see
        :func:`probability` (the numbers do not depend on it).
    coverage_model : {"distinct", "piece_sum"}, optional
        Defaults to ``model.coverage_model``.
    land : ndarray of bool, shape (ny, nx), optional
        True on land cells of the problem's grid (checked by
        :meth:`~adjointdoc.grid.Grid.check_land` at the first evaluation). The
        targets start on water and their tracks stay at sea; the start weights
        (:class:`~adjointdoc.detection.land.SeaStarts`) are built once per grid,
        not per evaluation. See :func:`~adjointdoc.detection.probability`.

    Notes
    -----
    The distinct model scores the path with the sensors' velocity ``v = u + w``
    (the problem's drift ``w``) and the flux that the problem's scheme carries,
    so J depends on u directly as well as through phi: the term's ``dJ/du`` is
    ``-dP/dv``. The paper's piece sum takes the density of
    interval k at its left endpoint ``phi[k]``, k < K, so there ``dJ/dphi[:K] =
    -dP/dphi_k``, ``dJ/dphi[K] = 0`` and the term does not depend on u.
    """

    name = "track_detection"

    def __init__(self, model: TargetModel, form: str | None = None, workers: int | None = None,
                 precision: str = "double", spectra_bytes: int | None = None,
                 coverage_model: str | None = None, land: np.ndarray | None = None):
        form = form or model.detection_form
        check_form(form)
        check_precision(precision)
        self.model, self.form = model, form
        self.coverage_model = check_coverage_model(coverage_model or model.coverage_model)
        self.workers = None if workers is None else check_workers(workers)
        self.precision = precision
        self.spectra_bytes = check_spectra_bytes(spectra_bytes)
        self.land = None if land is None else np.array(land)
        self._sea: dict[tuple, SeaStarts] = {}  # the start weights per grid

    def _starts(self, grid) -> SeaStarts | None:
        """The start weights of this term's land on ``grid`` (None without land), built once."""
        if self.land is None:
            return None
        key = (grid.nx, grid.ny, grid.Lx, grid.Ly)
        if key not in self._sea:
            self._sea[key] = SeaStarts(self.model, grid, self.land)
        return self._sea[key]

    def _check(self, phi, problem):
        K = self.model.n_intervals
        if problem.n_intervals != K or abs(problem.interval - self.model.interval_hours) > 1e-12:
            raise ValidationError(
                f"problem has {problem.n_intervals} intervals of {problem.interval} h but the "
                f"target model expects {K} of {self.model.interval_hours} h; build the "
                f"TargetModel from the same scenario"
            )
        return problem.grid.check_field("phi", phi, lead=(K + 1,))

    def _motion(self, u, problem) -> dict:
        """The keywords of :func:`probability` for this term's coverage model.

        The distinct model takes the sensors' velocity ``u + w`` and the problem's
        scheme (whose face states carry the flux); the piece sum takes neither.
        """
        sea = {} if self.land is None else {"land": self._starts(problem.grid)}
        if self.coverage_model == "piece_sum":
            return {"coverage_model": "piece_sum", **sea}
        w = problem.drift
        return {"velocity": u if w is None else u + (w if w.ndim == 4 else w[None]),
                "coverage_model": "distinct", "discretization": problem.discretization, **sea}

    def value(self, phi, u, problem):
        phi = self._check(phi, problem)
        return -probability(phi, self.model, problem.grid, self.form, self.workers,
                            self.precision, self.spectra_bytes, **self._motion(u, problem))

    def derivative(self, phi, u, problem):
        return self.value_and_derivative(phi, u, problem)[1:]

    def value_and_derivative(self, phi, u, problem):
        phi = self._check(phi, problem)
        P, dphi, dv = probability_and_derivative(
            phi, self.model, problem.grid, self.form, self.workers, self.precision,
            self.spectra_bytes, **self._motion(u, problem))
        np.negative(dphi, out=dphi)
        if dv is not None:
            np.negative(dv, out=dv)
        return -P, dphi, dv

    def describe(self):
        out = {"name": self.name, "form": self.form, "precision": self.precision,
               **self.model.to_attrs(), "coverage_model": self.coverage_model}
        if self.land is not None:
            out["land_cells"] = int(np.count_nonzero(self.land))
        return out
