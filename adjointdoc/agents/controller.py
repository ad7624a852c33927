"""The controller of every agent: its parameters, the agents' KDE and the tracking error.

The controller descends ``-log(-U_att)``, a pointwise positive rescaling of the
attraction (22) with the same descent directions (see ``docs/agents.md``);
:func:`agent_kde` is the kernel density estimate of the agents it compares
with the target density.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass

import numpy as np

from adjointdoc._kernels.agents import blur, deposit_cic
from adjointdoc.agents.checks import check_positive
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid

__all__ = ["MODES", "ControllerParams", "agent_kde", "l1_tracking_error", "gauss_taps"]


#: the controllers: fly the optimal feedback law (+ correction), or the potential field alone
MODES = ("feedforward", "potential")


@dataclass(frozen=True)
class ControllerParams:
    """Potential-field controller parameters (frozen, validated on construction).

    Parameters
    ----------
    kde_bandwidth_km : float
        Standard deviation h of the Gaussian KDE kernel, km. Default 4 km, the
        paper's sensor range: occupation is judged at the scale a sensor covers.
    kde_update_hours : float
        Interval between KDE rebuilds, hours. Default 5 min (30 sensor steps),
        half the paper's control interval: an agent moves at most 0.45 km between
        rebuilds, well below h, and the settled tracking error of the test case
        is the same for 1, 5 and 10 min. Each rebuild costs O(grid), which at
        N = 10^3 would otherwise dominate the cost per agent-step.
    gain_length_km : float
        Thrust gain: a potential slope of ``1 / gain_length_km`` per km gives full
        thrust. Default 4 km (tuned: converges from a random deployment within
        ~5 h on a 40 km region while staying smooth at equilibrium).
    repulsion_strength : float
        Amplitude A of the agent-agent potential ``A exp(-d / l)`` (dimensionless,
        in units of the attraction ``log`` potential). Default 1.
    repulsion_length_km : float
        Length l of the agent-agent repulsion, km. Default 0.5 km.
    repulsion_cutoff : float
        Cutoff radius in units of ``repulsion_length_km``. Default 4 (the force
        there is e^-4 = 1.8 % of its value at contact).
    obstacle_strength, obstacle_length_km, obstacle_cutoff : float
        The same three for obstacles (distance to the obstacle boundary).
        Defaults 2, 0.5 km, 5.
    likelihood_floor : float
        ``eps`` of the likelihood in units of the uniform density ``1 / area``.
        Default 1e-3; it only matters where both phi* and rho vanish.
    kde_truncate : float
        Kernel truncation, in bandwidths. Default 3 (the target and the agents are
        blurred by the same truncated kernel, so truncation adds no bias).
    parallel : bool
        Run the agent pass on all Numba threads; otherwise on one. It pays only for
        many agents (about 10^4) on idle cores. Where other jobs share the cores, set
        ``OMP_WAIT_POLICY=PASSIVE`` before numba loads: busy-waiting OpenMP threads
        then slow every step.
    mode : {"feedforward", "potential"} or None
        ``"feedforward"``: every agent flies the optimal feedback law u*(x, t)
        (the control the density was optimised with), and the potential field
        adds a correction that pulls the swarm back towards phi*; ``"potential"``:
        the paper's controller, thrust from the potential field alone. ``None``
        (default) picks feed-forward when a control is given, potential otherwise.
    correction_fraction : float
        Feed-forward mode: the largest potential-field correction, as a fraction
        of u_max (the sum is saturated at u_max). Default 0.5 (see docs/agents.md
        for the measurement behind it).
    """

    kde_bandwidth_km: float = 4.0
    kde_update_hours: float = 5.0 / 60.0
    gain_length_km: float = 4.0
    repulsion_strength: float = 1.0
    repulsion_length_km: float = 0.5
    repulsion_cutoff: float = 4.0
    obstacle_strength: float = 2.0
    obstacle_length_km: float = 0.5
    obstacle_cutoff: float = 5.0
    likelihood_floor: float = 1e-3
    kde_truncate: float = 3.0
    parallel: bool = False
    mode: str | None = None
    correction_fraction: float = 0.5

    def __post_init__(self) -> None:
        if self.mode not in (None, *MODES):
            raise ValidationError(
                f"ControllerParams mode={self.mode!r} is not a controller; allowed: "
                f"{list(MODES)} or None (feed-forward when a control is given)"
            )
        if not isinstance(self.parallel, bool | np.bool_):
            raise ValidationError(f"ControllerParams parallel={self.parallel!r} must be True or "
                                  f"False")
        c = self.correction_fraction
        if isinstance(c, bool) or not isinstance(c, int | float) or not (np.isfinite(c)
                                                                         and 0 <= c <= 1):
            raise ValidationError(
                f"ControllerParams correction_fraction={c!r} must lie in [0, 1] (a fraction "
                f"of u_max); e.g. correction_fraction=0.5"
            )
        defaults = ControllerParams.__dataclass_fields__
        for name in (
            "kde_bandwidth_km",
            "kde_update_hours",
            "gain_length_km",
            "repulsion_length_km",
            "repulsion_cutoff",
            "obstacle_length_km",
            "obstacle_cutoff",
            "likelihood_floor",
            "kde_truncate",
        ):
            check_positive("ControllerParams", name, getattr(self, name), defaults[name].default)
        for name in ("repulsion_strength", "obstacle_strength"):
            val = getattr(self, name)
            if not np.isfinite(val) or val < 0:
                raise ValidationError(
                    f"ControllerParams {name}={val!r} must be non-negative and finite "
                    f"(allowed: 0 <= {name} < inf)"
                )

    def to_dict(self) -> dict:
        """Plain-data description, for dataset attributes."""
        return asdict(self)

    def to_json(self) -> str:
        """JSON string of :meth:`to_dict` (netCDF rejects dict attributes)."""
        return json.dumps(self.to_dict(), sort_keys=True)


def gauss_taps(h: float, d: float, truncate: float) -> np.ndarray:
    """Normalised Gaussian taps of bandwidth ``h`` on spacing ``d``, cut at ``truncate h``."""
    m = max(1, int(math.ceil(truncate * h / d)))
    q = np.arange(-m, m + 1) * d
    t = np.exp(-0.5 * (q / h) ** 2)
    return t / t.sum()


def agent_kde(
    x: np.ndarray, y: np.ndarray, grid: Grid, bandwidth_km: float, truncate: float = 4.0
) -> np.ndarray:
    """Gaussian KDE of agent positions on the grid, as the controller computes it.

    Parameters
    ----------
    x, y : ndarray, shape (N,)
        km.
    grid : Grid
    bandwidth_km : float
    truncate : float

    Returns
    -------
    ndarray, shape (ny, nx)
        Density, km^-2; mass 1 minus what the kernel carries across the walls.

    Notes
    -----
    Cloud-in-cell deposit of weight ``1 / (N dA)`` per agent, then a separable
    truncated Gaussian with zero padding (taps normalised to sum one).
    """
    check_positive("agent_kde", "bandwidth_km", bandwidth_km, 4.0)
    x = np.ascontiguousarray(x, dtype=float).ravel()
    y = np.ascontiguousarray(y, dtype=float).ravel()
    if x.size == 0 or x.shape != y.shape:
        raise ShapeError(f"x and y must be equal non-empty 1-D arrays; got {x.shape}, {y.shape}")
    rho = np.empty(grid.shape)
    deposit_cic(x, y, 1.0 / (x.size * grid.cell_area), grid.dx, grid.dy, rho)
    out = np.empty(grid.shape)
    blur(
        rho,
        gauss_taps(bandwidth_km, grid.dx, truncate),
        gauss_taps(bandwidth_km, grid.dy, truncate),
        np.empty(grid.shape),
        out,
    )
    return out


def l1_tracking_error(
    x: np.ndarray, y: np.ndarray, phi: np.ndarray, grid: Grid, coarsen: int
) -> float:
    """L1 distance between the agents' histogram and phi on a coarse grid.

    Parameters
    ----------
    x, y : ndarray, shape (N,)
        Agent positions, km.
    phi : ndarray, shape (ny, nx)
        Target density (any positive mass; normalised here).
    grid : Grid
    coarsen : int
        Block size in cells; must divide nx and ny.

    Returns
    -------
    float
        ``sum_b |n_b / N - int_b phi|`` over blocks b, in [0, 2].
    """
    phi = grid.normalize(grid.check_field("phi", phi))
    if coarsen < 1 or grid.nx % coarsen or grid.ny % coarsen:
        raise ValidationError(
            f"coarsen={coarsen} must be a positive divisor of nx={grid.nx} and ny={grid.ny}"
        )
    bx, by = grid.nx // coarsen, grid.ny // coarsen
    mass = (phi * grid.cell_area).reshape(by, coarsen, bx, coarsen).sum(axis=(1, 3))
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    ix = np.clip((x / (grid.Lx / bx)).astype(np.int64), 0, bx - 1)
    iy = np.clip((y / (grid.Ly / by)).astype(np.int64), 0, by - 1)
    hist = np.zeros((by, bx))
    np.add.at(hist, (iy, ix), 1.0 / x.size)
    return float(np.abs(hist - mass).sum())
