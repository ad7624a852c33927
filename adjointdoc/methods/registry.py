"""The registry of study and Table I methods: one decorated function per method.

A method turns a :class:`Case` (the scenario, its target model, a
:class:`~adjointdoc.methods.budget.Budget` and a log) into one
:class:`MethodResult`. ``@register("name", label=...)`` adds it to
:data:`METHODS`, in the order of registration, which is the order of the rows
of Table I; :func:`adjointdoc.studies.run_case` and the ``adjointdoc paper``
pipeline look methods up here, and the resource estimate reads each method's
cost model by name, so a new method is one decorated function.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from adjointdoc.errors import ConfigError, did_you_mean
from adjointdoc.methods.budget import Budget

__all__ = ["Case", "MethodResult", "Method", "METHODS", "COSTS", "STARTS", "register",
           "get_method", "table_methods"]

#: the cost models of :mod:`adjointdoc.resources` a method can declare
COSTS = ("evaluation", "adjoint", "static", "mixture", "flyable")
#: where a Table I row's sensors start, in the order of the table's groups:
#: ``"random"`` the paper's random deployment, ``"free"`` a deployment the method chooses
STARTS = ("random", "free")


def _quiet(message: str) -> None:
    """The default log: say nothing."""


@dataclass(frozen=True)
class Case:
    """What a method is asked to solve.

    Attributes
    ----------
    scenario : Scenario
    model : TargetModel
        The target model of ``scenario`` (built once and shared by the methods).
    budget : Budget
        Iteration limits of the method's solver.
    log : callable
        ``log(message)`` for progress lines; default silent.
    options : dict
        Extra keywords a caller passes to the method's solver (e.g. the
        command line's ``callback``, ``levels`` and ``checkpointing`` for
        ``doc_adjoint``).
    """

    scenario: Any
    model: Any
    budget: Budget = field(default_factory=Budget)
    log: Callable[[str], None] = _quiet
    options: dict = field(default_factory=dict)


@dataclass
class MethodResult:
    """What a method found.

    Attributes
    ----------
    density : ndarray, shape (K + 1, ny, nx)
        The density path at the interval boundaries (a static density repeated).
    control : ndarray, shape (K, 2, ny, nx)
        The velocity the density moves with (zero for a static density).
    P_t : float
        Track-detection probability of the method's density, as the method
        scores it (the analytic P_t of its density series).
    iterations : int
        Optimiser iterations (0 for an evaluation).
    status : str
        ``"converged"``, ``"max_iterations"``, ... or ``"evaluated"``.
    message : str
        How the solver stopped.
    speed_bound : str
        The bound the control obeys, for the Table I column.
    extras : dict
        Method-specific numbers and lists, for ``summary.json``.
    solution : object, optional
        The solver's own result (an :class:`~adjointdoc.optimize.OptimizeResult`, ...).
    functional : ReducedFunctional, optional
        The functional of an adjoint solve, for its solution dataset.
    """

    density: np.ndarray
    control: np.ndarray
    P_t: float
    iterations: int
    status: str
    message: str = ""
    speed_bound: str = ""
    extras: dict = field(default_factory=dict)
    solution: Any = None
    functional: Any = None

    @property
    def table_status(self) -> str:
        """The Table I status column: ``status``, ``"n/a"`` for an evaluation."""
        return "n/a" if self.status == "evaluated" else self.status


@dataclass(frozen=True)
class Method:
    """A registered method (see :func:`register`)."""

    name: str
    solve: Callable[[Case], MethodResult]
    label: str
    cost: str
    stage: str
    flyable: bool
    table: bool
    optimiser: str
    budget_field: str = "iterations"
    start: str = "random"

    def __call__(self, case: Case) -> MethodResult:
        return self.solve(case)

    def iterations(self, budget: Budget) -> int:
        """Its iteration limit per level under ``budget`` (what the cost model prices too)."""
        return int(getattr(budget, self.budget_field))


#: name -> Method, in registration order (the rows of Table I)
METHODS: dict[str, Method] = {}


def register(name: str, *, label: str, cost: str = "evaluation", stage: str | None = None,
             flyable: bool = True, table: bool = True,
             optimiser: str = "projected_lbfgs", budget_field: str = "iterations",
             start: str = "random") -> Callable:
    """Decorator: register ``fn(case) -> MethodResult`` as the method ``name``.

    Parameters
    ----------
    name : str
        The method's name in study files, case keys and Table I.
    label : str
        The Table I row label.
    cost : str
        Its cost model in :mod:`adjointdoc.resources`, one of :data:`COSTS`.
    stage : str, optional
        The ``adjointdoc paper`` stage it runs in (consecutive methods of one
        stage are timed together); default ``label``.
    flyable : bool
        Whether the agents of Table I fly its control as feed-forward (False:
        the paper's potential field alone).
    table : bool
        Whether it is a row of Table I.
    optimiser : str
        The optimiser of the ``adjoint`` cost model.
    budget_field : str
        The :class:`~adjointdoc.methods.budget.Budget` attribute that is its
        iteration limit per level (:meth:`Method.iterations`), read by the method
        and by its cost model alike.
    start : str
        Where its sensors start (one of :data:`STARTS`): the group of its Table I row.
    """
    if cost not in COSTS:
        raise ConfigError(f"method {name!r}: cost={cost!r} is not one of {list(COSTS)}")
    if start not in STARTS:
        raise ConfigError(f"method {name!r}: start={start!r} is not one of {list(STARTS)}")

    def wrap(fn: Callable[[Case], MethodResult]) -> Callable[[Case], MethodResult]:
        METHODS[name] = Method(name=name, solve=fn, label=label, cost=cost,
                               stage=stage or label, flyable=flyable, table=table,
                               optimiser=optimiser, budget_field=budget_field, start=start)
        return fn

    return wrap


def get_method(name: str, what: str = "method") -> Method:
    """The registered method ``name``; a :class:`ConfigError` naming the allowed ones."""
    if name not in METHODS:
        raise ConfigError(f"{what} {name!r} is not one of {list(METHODS)}"
                          f"{did_you_mean(name, list(METHODS))}")
    return METHODS[name]


def table_methods() -> list[Method]:
    """The methods of Table I, in row order: grouped by start (:data:`STARTS`), then in
    the order of registration."""
    rows = [m for m in METHODS.values() if m.table]
    return sorted(rows, key=lambda m: STARTS.index(m.start))
