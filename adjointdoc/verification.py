"""Verification as public API: Taylor tests, dot-product tests, orders.

Users check their own objectives with these, and ``adjointdoc verify`` runs the
whole battery on built-in problems.

* :func:`taylor_test` — the remainder ``|J(u + h d) - J(u) - h <dJ, d>|`` of an
  exact derivative falls as ``h^2``; the rate is fitted above round-off.
* :func:`dot_test` — ``<A x, y> = <x, A^T y>`` for every registered
  forward/adjoint pair (:data:`adjointdoc.pairs.PAIRS`).
* :func:`fit_order` — least-squares convergence order.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from adjointdoc.errors import ValidationError
from adjointdoc.pairs import PAIRS

__all__ = [
    "TaylorResult",
    "taylor_test",
    "dot_test",
    "fit_order",
]


# --------------------------------------------------------------------- Taylor


@dataclass
class TaylorResult:
    """Outcome of a Taylor test.

    Attributes
    ----------
    h : ndarray, shape (n,)
        Step sizes, largest first.
    remainders : ndarray, shape (n,)
        ``|J(u + h d) - J(u) - h <dJ, d>|``.
    rate : float
        Least-squares slope of log remainder against log h over the last (at
        most four) points of the asymptotic regime (NaN when no regime of at
        least three points was found).
    used : ndarray of bool, shape (n,)
        The points of the asymptotic regime (for ``"first order"``: the steps
        that show it; for ``"linear"``: the steps at round-off).
    first_order : ndarray, shape (n,)
        ``|h <dJ, d>|``, the size of the first-order term.
    local_rates : ndarray, shape (n - 1,)
        ``log2(rem_i / rem_{i+1})`` between consecutive steps (NaN where either
        remainder is at round-off).
    diagnosis : str
        ``"smooth"`` (rate 2 at every step above round-off), ``"kink crossed"``
        (rate 2 for the small steps only: the larger steps crossed a point where
        J is not differentiable, such as an upwind or limiter switch), ``"linear"``
        (at the three smallest steps whose first-order term is 1e5 above
        round-off, every remainder is at round-off, below 1e2 ulps: J is affine along d there
        and the derivative matches it to round-off), ``"first order"`` (the remainder falls only
        like h at the smallest steps: the derivative is inconsistent with J, or u
        sits on a kink) or ``"inconclusive"`` (too few steps above round-off;
        raise h0).
    kink_h : float
        For ``"kink crossed"``: the smallest step that still crossed the kink.
    """

    h: np.ndarray
    remainders: np.ndarray
    rate: float
    used: np.ndarray
    first_order: np.ndarray = field(default_factory=lambda: np.empty(0))
    local_rates: np.ndarray = field(default_factory=lambda: np.empty(0))
    diagnosis: str = "inconclusive"
    kink_h: float = float("nan")

    def passed(self, lo: float = 1.75, hi: float = 2.25) -> bool:
        """True when the derivative is exact: rate 2 in the asymptotic regime, or J affine.

        The default band is the one the regime is detected with: any rate near 2
        tells an exact derivative from an inconsistent one, whose remainder falls
        with rate 1.
        """
        if self.diagnosis == "linear":
            return True
        if self.diagnosis not in ("smooth", "kink crossed"):
            return False
        return bool(np.isfinite(self.rate) and lo <= self.rate <= hi)

    def summary(self) -> str:
        """One line: the diagnosis, the fitted rate and the steps it rests on."""
        if self.diagnosis == "linear":
            return ("linear along the direction at the smallest steps: the remainders are at "
                    "round-off while h <dJ, d> is not (exact)")
        txt = f"{self.diagnosis}: rate {self.rate:.3f}"
        if self.used.any():
            txt += f" over h in [{self.h[self.used].min():.3g}, {self.h[self.used].max():.3g}]"
        if self.diagnosis == "kink crossed":
            txt += f"; steps h >= {self.kink_h:.3g} crossed a kink of J (not a fault)"
        return txt


def taylor_test(
    functional,
    u: np.ndarray,
    direction: np.ndarray | None = None,
    *,
    h0: float | None = None,
    n: int = 16,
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
        Perturbation direction, same shape as ``u`` and not zero; default:
        uniform random in [-1, 1] from ``seed``.
    h0 : float, optional
        Largest step; default ``1e-3 * max(|u|) / max(|d|)`` (``1e-3 / max|d|``
        at ``u = 0``): a perturbation of a thousandth of the point's size.
    n : int
        Number of steps, ``h0 / 2^i`` for ``i < n``; at least 3. The default 16
        reaches ``3e-8`` of the point's size, below the nearest kink of most
        discretised functionals.
    derivative : callable, optional
        ``dJ(u)`` when ``functional`` is a plain callable.

    Returns
    -------
    TaylorResult
        ``result.passed()`` and ``result.summary()`` say what was found.

    Raises
    ------
    ValidationError
        On a zero, non-finite or misshapen direction, ``n < 3`` or ``h0 <= 0``.

    Notes
    -----
    Local rates use only remainders above ``30 eps max(|J(u)|, |h <dJ, d>|)``;
    below ``1e2 eps max(...)`` a remainder counts as round-off in the linear
    case. The *asymptotic regime* is the run of at least three consecutive
    steps, reaching the smallest step above round-off, whose local rates
    ``log2(rem_i / rem_{i+1})`` lie within 0.25 of 2. If instead the remainder
    falls like h at the smallest steps, the derivative has an O(1) error and
    the result is ``"first order"`` (a wrong derivative gives rate 2 at large
    h, where the true second-order term dominates, and rate 1 at small h).

    A discretised J is often only piecewise smooth (upwind switches at
    ``a = 0``, slope-limiter branches): a large step that crosses such a kink
    adds an O(h) jump to the remainder, so the local rate is near 1 (or
    erratic) for large h and turns to 2 once h is below the distance to the
    kink. That is reported as ``"kink crossed"``, not as a failure; a wrong
    derivative keeps rate 1 down to the smallest steps. A relative error of
    the derivative above about 1e-3 is always caught; smaller ones may hide
    below the second-order term at every step tried.
    """

    if callable(functional) and derivative is not None:
        value, deriv = functional, derivative
    else:
        value, deriv = functional.value, functional.derivative
    u = np.asarray(u, dtype=float)
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 3:
        raise ValidationError(f"n={n!r} steps cannot fit a rate: use an integer n >= 3 (e.g. 16)")
    if direction is None:
        direction = np.random.default_rng(seed).uniform(-1.0, 1.0, u.shape)
    d = np.asarray(direction, dtype=float)
    if d.shape != u.shape:
        raise ValidationError(f"direction has shape {d.shape}; it must match u, {u.shape}")
    dmax = float(np.max(np.abs(d))) if d.size else 0.0
    if not np.isfinite(dmax):
        raise ValidationError("direction contains NaN or inf; give a finite direction")
    if dmax == 0.0:
        raise ValidationError(
            "direction is zero everywhere, so J(u + h d) = J(u) tests nothing; give a non-zero "
            "direction (or omit it for a random one)"
        )
    if h0 is None:
        umax = float(np.max(np.abs(u))) if u.size else 0.0
        h0 = 1e-3 * (umax if umax > 0 else 1.0) / dmax
    if not (np.isfinite(h0) and h0 > 0):
        raise ValidationError(f"h0={h0!r} must be a positive finite step")
    J0 = float(value(u))
    dJd = float(np.sum(np.asarray(deriv(u)) * d))
    h = h0 * 0.5 ** np.arange(n)
    rem = np.array([abs(float(value(u + hi * d)) - J0 - hi * dJd) for hi in h])
    first = np.abs(h * dJd)
    scale = np.finfo(float).eps * np.maximum(abs(J0), first)
    floor = _ROUNDOFF * scale
    # local rates only where round-off perturbs the remainder by well under 10 %
    above = rem > _RATE_FLOOR * scale
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.log2(rem[:-1] / rem[1:])
    q[~(above[:-1] & above[1:])] = np.nan
    used = np.zeros(n, bool)
    rate, diagnosis, kink_h = np.nan, "inconclusive", np.nan
    # the smallest steps whose first-order term is far above round-off
    decisive = np.flatnonzero(first > 1e3 * floor)[-3:]
    runs = [(i, j) for i, j in _runs(np.isfinite(q) & (np.abs(q - 2.0) <= 0.25)) if j - i >= 2]
    finite = np.flatnonzero(np.isfinite(q))
    if runs and runs[-1][1] >= finite[-1]:
        # the last rate-2 run reaches the smallest steps above round-off (one stray
        # pair at the very end, where round-off creeps in, is allowed)
        i, j = runs[-1]
        used[i : j + 1] = True
        # fit on the last (at most four) points of the run: the asymptotic end
        rate = _slope(h[max(i, j - 3) : j + 1], rem[max(i, j - 3) : j + 1])
        if np.any(np.isfinite(q[:i])):
            # a pair at larger steps left the rate-2 regime: those steps crossed a kink
            diagnosis, kink_h = "kink crossed", float(h[i - 1])
        else:
            diagnosis = "smooth"
    elif decisive.size == 3 and np.all(rem[decisive] <= floor[decisive]):
        # the linear prediction matches J to round-off while h <dJ, d> is 1e3 above
        # it: consistent, whatever the larger steps crossed
        diagnosis = "linear"
        used[decisive] = True
    elif finite.size >= 2 and np.all(np.abs(q[finite[-2:]] - 1.0) <= 0.5):
        # the remainder falls like h at the smallest steps above round-off (a
        # plateau, rate ~0, is round-off and is not taken for first order)
        last = np.arange(finite[-2], finite[-1] + 2)
        diagnosis, rate = "first order", _slope(h[last], rem[last])
        used[last] = True
    return TaylorResult(h=h, remainders=rem, rate=rate, used=used, first_order=first,
                        local_rates=q, diagnosis=diagnosis, kink_h=kink_h)


#: remainders below this many ulps of max(|J|, |h <dJ, d>|) are round-off
_ROUNDOFF = 100.0
#: local rates use only remainders above this many ulps
_RATE_FLOOR = 30.0


def _slope(h: np.ndarray, rem: np.ndarray) -> float:
    """Least-squares slope of log rem against log h."""
    return float(np.polyfit(np.log(h), np.log(rem), 1)[0])


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index ranges [i, j) of the runs of True in a 1-D boolean array."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


# ------------------------------------------------------------------ dot tests

def dot_test(names: list[str] | None = None, seed: int = 0) -> dict[str, float]:
    """Relative transpose error ``|<A x, y> - <x, A^T y>| / |<A x, y>|`` per pair.

    The pairs are those of :data:`adjointdoc.pairs.PAIRS` (the built-in kernel
    pairs and any registered with :func:`adjointdoc.pairs.register_pair`).
    The projected-gradient residual of an optimum is
    :func:`adjointdoc.controls.optimality_residual`.
    """
    rng = np.random.default_rng(seed)
    out = {}
    for name in names or sorted(PAIRS):
        lhs, rhs = PAIRS[name](rng)
        out[name] = abs(lhs - rhs) / max(abs(lhs), 1e-300)
    return out


# ---------------------------------------------------------------------- orders


def fit_order(h, err) -> float:
    """Convergence order: the least-squares slope of ``log err`` against ``log h``."""
    h = np.asarray(h, dtype=float)
    err = np.asarray(err, dtype=float)
    return float(np.polyfit(np.log(h), np.log(err), 1)[0])
