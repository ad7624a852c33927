"""The detection function F: the probability that at least gamma of N sensors detect a track.

F maps the coverage factor c (the probability that one sensor detects the
track) to the track-detection probability, in the paper's Poisson form (29)
or the exact binomial one, with its derivative.
"""

from __future__ import annotations

import numpy as np
from scipy import special

from adjointdoc.choices import DETECTION_FORMS, check_choice
from adjointdoc.errors import ConfigError

__all__ = ["detection_function", "check_form"]


# ================================================= detection function F
def detection_function(
    c: np.ndarray, n_agents: int, gamma: int, form: str = "poisson"
) -> tuple[np.ndarray, np.ndarray]:
    """Track-detection probability of a coverage factor and its derivative.

    Parameters
    ----------
    c : ndarray
        Coverage factor (probability that one sensor detects the track).
    n_agents, gamma : int
    form : {"poisson", "binomial"}

    Returns
    -------
    F, dF_dc : ndarray, shape of ``c``

    Notes
    -----
    Poisson (29): ``F = 1 - e^{-Nc} sum_{z<gamma} (Nc)^z / z! = P(gamma, Nc)``
    (regularised lower incomplete gamma), ``dF/dc = N e^{-Nc} (Nc)^{gamma-1} /
    (gamma-1)!``.

    Binomial: ``F = P(Bin(N, c) >= gamma) = I_c(gamma, N - gamma + 1)``,
    ``dF/dc = N binom.pmf(gamma - 1; N - 1, c)``. c is clipped to [0, 1]
    (a density that follows the target can push the summed coverage above one);
    the derivative is zero where clipping is active.
    """
    check_form(form)
    c = np.asarray(c, dtype=float)
    N, g = int(n_agents), int(gamma)
    if form == "poisson":
        lam = N * np.maximum(c, 0.0)
        F = special.gammainc(g, lam)
        dF = N * np.exp(special.xlogy(g - 1, lam) - lam - special.gammaln(g))
        return F, np.where(c >= 0, dF, 0.0)
    p = np.clip(c, 0.0, 1.0)  # binomial
    F = special.betainc(g, N - g + 1, p) if g <= N else np.zeros_like(p)
    logpmf = (
        special.gammaln(N)
        - special.gammaln(g)
        - special.gammaln(N - g + 1)
        + special.xlogy(g - 1, p)
        + special.xlog1py(N - g, -p)
    )
    dF = N * np.exp(logpmf)
    return F, np.where((c >= 0) & (c <= 1), dF, 0.0)


def check_form(form: str) -> str:
    """``form`` if it names a detection function, else a :class:`ConfigError`."""
    return check_choice("detection form", form, DETECTION_FORMS, ConfigError)
