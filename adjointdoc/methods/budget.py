"""How much work a run may spend: one frozen object instead of a ``quick`` flag.

:meth:`Budget.full` is the documented run, :meth:`Budget.quick` the smoke run
of ``adjointdoc paper --quick``, and :meth:`Budget.for_study` the one
iteration limit of a study file. Every number the quick flag used to change
is a field here.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from adjointdoc.errors import ValidationError
from adjointdoc.scenario import QUICK_RESOLUTION, Scenario

__all__ = ["Budget", "SWEEP_ITERATION_FACTOR"]

#: Iterations of the forward-backward sweep per L-BFGS iteration of the budget
#: (a sweep iteration is one J + dJ evaluation; the sweep converges linearly).
SWEEP_ITERATION_FACTOR = 5


@dataclass(frozen=True)
class Budget:
    """Iteration limits, sample sizes and resolution of one run.

    Parameters
    ----------
    iterations : int
        Iterations per continuation level of the adjoint DOC solves (they stop
        on their tolerance first); the forward-backward sweep gets
        :data:`SWEEP_ITERATION_FACTOR` times as many (:attr:`sweep_iterations`).
    nlp_iterations : int
        SLSQP iterations of the Gaussian-mixture NLP.
    flyable_iterations : int
        SLSQP iterations per level of the flyable mixture NLP.
    static_iterations : int
        L-BFGS iterations per level of the static optimum.
    mc_targets : int
        Monte Carlo target tracks per Table I row.
    flow_path_agents, flow_path_targets : int
        Independent agents and target tracks of each row's flow-path Monte
        Carlo (:func:`adjointdoc.montecarlo.flow_path_probability`).
    random_seeds : int
        Seeds of the random row.
    fig1_cells : int
        Cells along x of Fig. 1.
    effort_weights : tuple of float
        Effort weights of the control-effort sensitivity.
    effort_grid : (int, int) or None
        ``(nx, ny)`` of the sensitivity's reduced scenario (None: ``Scenario.quick()``'s).
    resolution : dict
        Scenario overrides of grid and quadrature (empty: the scenario's own).
    heading_map : dict
        Overrides of the heading-map study: ``sweep`` and ``maxiter`` replace the
        file's, ``variants`` lists the variants kept and ``scenario`` updates the
        file's scenario table (empty: the study file as it is).
    """

    iterations: int = 200
    nlp_iterations: int = 120
    flyable_iterations: int = 200
    static_iterations: int = 300
    mc_targets: int = 60_000
    flow_path_agents: int = 2_000
    flow_path_targets: int = 20_000
    random_seeds: int = 20
    fig1_cells: int = 192
    effort_weights: tuple = (0.0, 1e-5, 1e-4, 1e-3)
    effort_grid: tuple | None = None
    resolution: dict = field(default_factory=dict)
    heading_map: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type == "int" and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise ValidationError(f"Budget {f.name}={v!r} must be an integer >= 1")

    @property
    def sweep_iterations(self) -> int:
        """Iterations per level of the forward-backward sweep."""
        # a first-order method: one forward-backward pass per iteration (no line
        # search) and gains that decay slowly
        return SWEEP_ITERATION_FACTOR * self.iterations

    @classmethod
    def full(cls) -> Budget:
        """The documented run (``adjointdoc paper``)."""
        return cls()

    @classmethod
    def quick(cls) -> Budget:
        """The smoke run (``adjointdoc paper --quick``): reduced grid, sampling and studies."""
        return cls(nlp_iterations=60, mc_targets=12_000, flow_path_agents=1_500,
                   flow_path_targets=5_000, random_seeds=5, fig1_cells=96,
                   effort_weights=(0.0, 1e-4), effort_grid=(24, 22),
                   resolution=dict(QUICK_RESOLUTION),
                   # the heading map on two kappas, two heading laws and a small grid
                   heading_map={"sweep": {"heading_kappa": [0.0, 8.0]}, "maxiter": 30,
                                "variants": ["constant", "turn_180"],
                                "scenario": {"nx": 16, "ny": 15, "n_headings": 8}})

    @classmethod
    def for_study(cls, maxiter: int) -> Budget:
        """A study's budget: its one ``maxiter`` limits every optimising method."""
        return cls(iterations=maxiter, nlp_iterations=maxiter, flyable_iterations=maxiter,
                   static_iterations=maxiter)

    def scenario(self, **overrides: Any) -> Scenario:
        """The Section VI scenario at this budget's resolution."""
        return Scenario(**{**self.resolution, **overrides})
