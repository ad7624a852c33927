"""Verification as public API: Taylor tests, dot-product tests, residuals, orders.

Users check their own objectives with these, and ``adjointdoc verify`` runs the
whole battery on built-in problems.

* :func:`taylor_test` — the remainder ``|J(u + h d) - J(u) - h <dJ, d>|`` of an
  exact derivative falls as ``h^2``; the rate is fitted above round-off.
* :func:`dot_test` — ``<A x, y> = <x, A^T y>`` for every registered
  forward/adjoint pair (:data:`PAIRS`).
* :func:`optimality_residual` — the norm of the projected gradient.
* :func:`fit_order` — least-squares convergence order.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "TaylorResult",
    "taylor_test",
    "PAIRS",
    "register_pair",
    "dot_test",
    "optimality_residual",
    "fit_order",
]


# --------------------------------------------------------------------- Taylor


@dataclass
class TaylorResult:
    """Outcome of a Taylor test.

    Attributes
    ----------
    h : ndarray, shape (n,)
        Step sizes.
    remainders : ndarray, shape (n,)
        ``|J(u + h d) - J(u) - h <dJ, d>|``.
    rate : float
        Least-squares slope of log remainder against log h over the points
        above round-off (NaN if fewer than three remain).
    used : ndarray of bool, shape (n,)
        Points used for the fit.
    """

    h: np.ndarray
    remainders: np.ndarray
    rate: float
    used: np.ndarray
    first_order: np.ndarray = field(default_factory=lambda: np.empty(0))

    def passed(self, lo: float = 1.9, hi: float = 2.1) -> bool:
        return bool(np.isfinite(self.rate) and lo <= self.rate <= hi)


def taylor_test(
    functional,
    u: np.ndarray,
    direction: np.ndarray | None = None,
    *,
    h0: float | None = None,
    n: int = 8,
    seed: int = 0,
    derivative: Callable | None = None,
) -> TaylorResult:
    """Second-order Taylor remainder test of a derivative.

    Parameters
    ----------
    functional : object with ``value(u)`` and ``derivative(u)``, or a callable
        The functional J. If callable, ``derivative`` must be given.
    u : ndarray
        Point of the test.
    direction : ndarray, optional
        Perturbation direction; default: uniform random in [-1, 1] from ``seed``.
    h0 : float, optional
        Largest step; default ``0.1 * max(1, max|u|) / max|d|``.
    n : int
        Number of halvings.
    derivative : callable, optional
        ``dJ(u)`` when ``functional`` is a plain callable.

    Returns
    -------
    TaylorResult

    Notes
    -----
    Points whose remainder is below ``1e3 * eps * max(|J(u)|, |h <dJ, d>|)``
    are round-off dominated and are left out of the fit.
    """
    if callable(functional) and derivative is not None:
        value, deriv = functional, derivative
    else:
        value, deriv = functional.value, functional.derivative
    u = np.asarray(u, dtype=float)
    if direction is None:
        direction = np.random.default_rng(seed).uniform(-1.0, 1.0, u.shape)
    d = np.asarray(direction, dtype=float)
    if h0 is None:
        h0 = 0.1 * max(1.0, float(np.max(np.abs(u)))) / float(np.max(np.abs(d)))
    J0 = float(value(u))
    dJd = float(np.sum(np.asarray(deriv(u)) * d))
    h = h0 * 0.5 ** np.arange(n)
    rem = np.array([abs(float(value(u + hi * d)) - J0 - hi * dJd) for hi in h])
    floor = 1e3 * np.finfo(float).eps * np.maximum(abs(J0), np.abs(h * dJd))
    used = rem > floor
    rate = np.nan
    if used.sum() >= 3:
        rate = float(np.polyfit(np.log(h[used]), np.log(rem[used]), 1)[0])
    return TaylorResult(h=h, remainders=rem, rate=rate, used=used, first_order=np.abs(h * dJd))


# ------------------------------------------------------------------ dot tests

#: name -> function(rng) returning (<A x, y>, <x, A^T y>)
PAIRS: dict[str, Callable[[np.random.Generator], tuple[float, float]]] = {}


def register_pair(name: str):
    """Decorator: register a forward/adjoint pair for :func:`dot_test`."""

    def wrap(fn):
        PAIRS[name] = fn
        return fn

    return wrap


def dot_test(names: list[str] | None = None, seed: int = 0) -> dict[str, float]:
    """Relative transpose error ``|<A x, y> - <x, A^T y>| / |<A x, y>|`` per pair."""
    _load_builtin_pairs()
    rng = np.random.default_rng(seed)
    out = {}
    for name in names or sorted(PAIRS):
        lhs, rhs = PAIRS[name](rng)
        out[name] = abs(lhs - rhs) / max(abs(lhs), 1e-300)
    return out


def _load_builtin_pairs() -> None:
    # importing the module registers its pairs
    import adjointdoc._kernels.pairs  # noqa: F401

    try:
        import adjointdoc.detection  # noqa: F401
    except ImportError:  # the detection objective is optional for the kernel pairs
        pass


# ------------------------------------------------------------------ residual


def project(u: np.ndarray, u_max: float, kind: str = "disk") -> np.ndarray:
    """Project a control (K, 2, ny, nx) onto ``|u| <= u_max`` (disk) or the box."""
    if kind == "box":
        return np.clip(u, -u_max, u_max)
    speed = np.sqrt(u[:, 0] ** 2 + u[:, 1] ** 2)
    scale = np.minimum(1.0, u_max / np.maximum(speed, 1e-300))
    return u * scale[:, None]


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
        r = gradient
    else:
        r = project(u - gradient, u_max, kind) - u
    return float(np.sqrt(weight * np.sum(r * r)))


# ---------------------------------------------------------------------- orders


def fit_order(h, err) -> float:
    """Convergence order: the least-squares slope of ``log err`` against ``log h``."""
    h = np.asarray(h, dtype=float)
    err = np.asarray(err, dtype=float)
    return float(np.polyfit(np.log(h), np.log(err), 1)[0])
