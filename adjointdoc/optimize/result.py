"""What an optimiser returns: :class:`OptimizeResult`, and the status names."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["OptimizeResult", "CONVERGED", "MAXITER", "LINE_SEARCH"]


CONVERGED = "converged"


MAXITER = "max_iterations"


LINE_SEARCH = "line_search_failed"


@dataclass
class OptimizeResult:
    """What an optimiser found, and how it stopped.

    Attributes
    ----------
    u : ndarray, shape (K, 2, ny, nx)
        Best control found (the last good iterate).
    J : float
    status : str
        ``"converged"``, ``"max_iterations"``, ``"line_search_failed"`` or
        ``"numerical_error"``. Only ``"converged"`` means a stopping test passed.
    message : str
        Which test stopped the run, with its numbers.
    history : dict of lists
        ``objective``, ``residual``, ``step`` and ``seconds`` (wall time since
        the start) per iteration; iteration 0 is the start.
    reference_residual : float
        The residual the relative tolerance refers to (the start's, unless
        given, e.g. by a coarse-to-fine continuation).
    levels : list
        Per-level records of a coarse-to-fine solve (empty for a single grid).
    pairs : list of (s, y)
        The final curvature pairs of a quasi-Newton run (empty otherwise).
    """

    u: np.ndarray
    J: float
    status: str
    message: str
    method: str
    history: dict = field(default_factory=dict)
    n_forward: int = 0
    n_backward: int = 0
    seconds: float = 0.0
    reference_residual: float = float("nan")
    levels: list = field(default_factory=list)
    pairs: list = field(default_factory=list, repr=False)

    @property
    def success(self) -> bool:
        return self.status == CONVERGED

    @property
    def n_iter(self) -> int:
        return max(0, len(self.history.get("objective", [])) - 1)

    @property
    def residual(self) -> float:
        r = self.history.get("residual", [])
        return float(r[-1]) if r else float("nan")

    @property
    def relative_residual(self) -> float:
        """Final projected residual over :attr:`reference_residual`.

        A reference of zero is a start that was already stationary: the ratio is
        then 0 if the final residual is zero too (the run stopped there), inf if
        it is not (a reference of zero given by the caller), and NaN without a
        reference.
        """
        r, ref = self.residual, self.reference_residual
        if ref > 0:
            return r / ref
        if ref == 0:
            return 0.0 if r == 0 else math.inf
        return math.nan
