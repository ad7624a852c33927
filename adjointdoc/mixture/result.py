"""The result of the mixture NLP: :class:`MixtureResult` (the density path, its
knots, the recovered velocity and the constraint errors).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["MixtureResult"]


@dataclass
class MixtureResult:
    """Solution of the mixture NLP, from :func:`solve_mixture`.

    Attributes
    ----------
    density : ndarray, shape (K + 1, ny, nx)
        phi_k for k = 0..K; P_t uses k = 0..K-1 (piecewise constant on the intervals).
    means : ndarray, shape (K + 1, z, 2)
        Component means, km.
    weights : ndarray, shape (K + 1, z)
        Mixing proportions (sum one per level).
    P_t : float
        P_t of the solution: its density path with the recovered velocity
        (``velocity``), under the distinct-sensor coverage.
    P_t_piece_sum : float
        P_t of the solution under the paper's piece sum, the objective the NLP maximises.
    P_t_initial : float
        P_t of the initial (constant random) mixture.
    weight_sum_error : float
        ``max_k |sum_j w_{j,k} - 1|`` (constraint (21)).
    min_weight : float
        ``min w`` (must be >= 0).
    displacement_ratio : float
        ``max_{j,k} |mu_{j,k+1} - mu_{j,k}| / (u_max Dt)`` (must be <= 1).
    means_outside : float
        Largest distance of a mean outside the region, km (0 when all inside).
    residual_l1 : ndarray, shape (K,)
        ``dA sum |R_k|`` of (20) with the face velocities of the Poisson solve
        (the mass misplaced per interval; the density has unit mass).
    residual_l1_cell : ndarray, shape (K,)
        The same with the cell-centre velocity mapped to faces by
        :func:`adjointdoc.transport.cell_to_face`.
    residual_max : float
        ``max |R_k|`` over all cells and intervals, 1/km^2 (face velocities).
    velocity : ndarray, shape (K, 2, ny, nx)
        Recovered cell-centre velocity, km/h.
    max_speed : float
        ``max |v|`` over all cells and intervals, km/h.
    max_speed_bulk : float
        ``max |v|`` over the cells that carry 99 % of the mass of each interval.
    fast_mass_fraction : ndarray, shape (K,)
        Mass fraction of each interval in cells with ``|v| > u_max``.
    u_max : float
        Speed bound, km/h.
    knot_every : int
        Intervals between optimisation knots.
    success : bool
    status : int
    message : str
        SLSQP's outcome, reported as is.
    iterations, evaluations : int
    seconds : float
        Wall time of the whole solve.
    seconds_velocity : float
        Part of it spent recovering the velocity.
    history : list of float
        P_t after every SLSQP iteration.
    """

    density: np.ndarray
    means: np.ndarray
    weights: np.ndarray
    P_t: float
    P_t_piece_sum: float
    P_t_initial: float
    weight_sum_error: float
    min_weight: float
    displacement_ratio: float
    means_outside: float
    residual_l1: np.ndarray
    residual_l1_cell: np.ndarray
    residual_max: float
    velocity: np.ndarray
    max_speed: float
    max_speed_bulk: float
    fast_mass_fraction: np.ndarray
    u_max: float
    knot_every: int
    success: bool
    status: int
    message: str
    iterations: int
    evaluations: int
    seconds: float
    seconds_velocity: float
    history: list = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """Scalar numbers of the result, for ``summary.json`` and logs."""
        return {
            "P_t": self.P_t,
            "P_t_piece_sum": self.P_t_piece_sum,
            "P_t_initial": self.P_t_initial,
            "weight_sum_error": self.weight_sum_error,
            "min_weight": self.min_weight,
            "displacement_ratio": self.displacement_ratio,
            "means_outside_km": self.means_outside,
            "residual_l1_max": float(self.residual_l1.max()),
            "residual_l1_cell_max": float(self.residual_l1_cell.max()),
            "residual_max": self.residual_max,
            "max_speed_kmh": self.max_speed,
            "max_speed_bulk_kmh": self.max_speed_bulk,
            "fast_mass_fraction_max": float(self.fast_mass_fraction.max()),
            "fast_mass_fraction_mean": float(self.fast_mass_fraction.mean()),
            "u_max_kmh": self.u_max,
            "knot_every": self.knot_every,
            "success": self.success,
            "status": self.status,
            "message": self.message,
            "iterations": self.iterations,
            "evaluations": self.evaluations,
            "seconds": self.seconds,
            "seconds_velocity": self.seconds_velocity,
        }
