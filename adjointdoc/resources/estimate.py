"""The estimators: :func:`estimate_run`, :func:`estimate_case`,
:func:`estimate_evaluation` and :func:`estimate_study`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from adjointdoc.methods import Budget, get_method
from adjointdoc.resources.costs import (
    BYTES_PER_CASE,
    WORKER_BYTES,
    Sizes,
    cost_items,
    detection_items,
    initial_items,
    mixture_items,
    model_items,
)
from adjointdoc.resources.limits import Estimate, Item, format_gb

__all__ = ["estimate_run", "estimate_case", "estimate_evaluation", "estimate_study",
           "StudyEstimate", "COST_KEYS", "scenario_dict"]


# ============================================================== estimators
def scenario_dict(scenario: Any) -> dict[str, Any]:
    """A Scenario or a mapping of scenario keys, as a dict."""
    return scenario.to_dict() if hasattr(scenario, "to_dict") else dict(scenario)


def estimate_run(scenario: Any, method: str = "projected_lbfgs", maxiter: int = 200) -> Estimate:
    """Peak memory and work of ``adjointdoc run`` (DOC by the adjoint method).

    Parameters
    ----------
    scenario : Scenario or dict
        A validated scenario (or its :meth:`~adjointdoc.scenario.Scenario.to_dict`).
    method : {"projected_lbfgs", "fbsm", "projected_gradient", "lbfgsb"}
    maxiter : int
        Iteration limit per continuation level (an upper bound: the solve stops
        on its tolerance).

    Returns
    -------
    Estimate
        With the extra work of the scenario's ``initial``: a static solve for
        ``"static_optimum"``, the joint solve in place of the DOC for ``"joint"``.
    """
    return estimate_case(scenario, "doc_adjoint", maxiter, optimiser=method)


def estimate_case(scenario: Any, method: str, maxiter: int = 30, *,
                  optimiser: str | None = None) -> Estimate:
    """Peak memory and work of one study case by a registered method.

    The method's ``cost`` (:func:`adjointdoc.methods.register`) picks the cost
    model; ``optimiser`` overrides the optimiser of the ``adjoint`` model
    (default the method's own). ``maxiter`` is the study's limit: the iterations
    priced are the method's own under it (:meth:`Method.iterations` of
    :meth:`Budget.for_study`), e.g. five times as many for the sweep.
    """
    m = get_method(method)
    d = scenario_dict(scenario)
    z = Sizes(d)
    mem, work = model_items(z)
    m2, w2 = mixture_items(z)
    mem, work = mem + m2, work + w2
    budget = Budget.for_study(maxiter)
    iterations = m.iterations(budget)
    optimiser = optimiser or m.optimiser
    initial = d.get("initial", "random")
    if m.cost == "adjoint" and initial == "joint":
        # the joint solve replaces the DOC's optimiser, at doc_adjoint's iteration limit
        optimiser, iterations = "joint", budget.iterations
    m2, w2 = cost_items(z, m.cost, float(iterations), optimiser)
    mem, work = mem + m2, work + w2
    if m.cost == "adjoint":  # the methods that start from the scenario's initial density
        # the joint solve starts from a static optimum at that solve's own default limit,
        # the default budget's
        m2, w2 = initial_items(z, initial, float(iterations), float(budget.static_iterations),
                                float(Budget().static_iterations))
        mem, work = mem + m2, work + w2
    return Estimate(tuple(mem), tuple(work),
                    "the run" if method == "doc_adjoint" else f"the {method} case")


def estimate_evaluation(sizes: dict[str, Any]) -> Estimate:
    """Peak memory and work of evaluating P_t (both forms) of a stored solution.

    ``sizes`` holds scenario-named values read from the file (``nx``, ``ny``,
    ``Lx``, ``Ly``, ``interval_minutes``, ``horizon_hours``, ``window_hours``,
    ``n_windows``, ``n_headings``, ``n_speeds``, ``kernel_supersample``,
    ``gamma``, ``sensor_range_km``, ``speed_max_kmh``, ``u_max_kmh``).
    """
    z = Sizes(sizes)
    mem, work = model_items(z)
    m2, w2 = detection_items(z, 2.0, False)
    return Estimate(tuple(mem + m2), tuple(work + w2), "the evaluation")


#: the scenario keys the cost model reads; two cases that agree on them cost the same
COST_KEYS = ("nx", "ny", "Lx", "Ly", "interval_minutes", "horizon_hours", "u_max_kmh",
             "scheme", "stepper", "window_hours", "window_stride_intervals", "n_headings",
             "n_speeds", "kernel_supersample", "heading_modes", "n_components", "gamma",
             "sensor_range_km", "speed_max_kmh", "control_effort", "initial")
#: client and scheduler time per Dask task, ns (the scheduler's per-task overhead)
NS_TASK = 1.0e6


@dataclass(frozen=True)
class StudyEstimate:
    """An :class:`Estimate` of a whole study and its plan.

    Attributes
    ----------
    estimate : Estimate
        Memory of the client plus the concurrent workers, work of every case.
    n_cases, n_todo, workers : int
        Cases in the study, cases to compute, worker processes used at once.
    worst_memory, worst_work : tuple of (Estimate, dict)
        The case that needs the most memory and the one that needs the most work,
        each with its scenario (dict) and, under ``"point"``, its sweep point and method.
    """

    estimate: Estimate
    n_cases: int
    n_todo: int
    workers: int
    worst_memory: tuple = ()
    worst_work: tuple = ()

    @property
    def seconds(self) -> float:
        """Estimated wall time with ``workers`` processes, s."""
        return self.estimate.seconds / self.workers


def estimate_study(groups, n_cases: int, maxiter: int, workers: int, *, local: bool = True,
                   sweep_text: str = "") -> StudyEstimate:
    """Memory and work of the cases to compute and of the study's bookkeeping.

    Parameters
    ----------
    groups : iterable of (dict, str, int, dict)
        ``(scenario, method, count, point)``: ``count`` cases of that scenario and
        method are to be computed (cases that differ only in keys outside
        :data:`COST_KEYS` cost the same and may share one group).
    n_cases : int
        All cases of the study (the client keeps a record of each).
    maxiter : int
    workers : int
        Processes that run cases at once.
    local : bool
        Whether the workers run on the local host (their memory then counts here).
    sweep_text : str
        The sweep, for the messages (``"n_agents (1000 values) x gamma (1000 values)"``).
    """
    ops, n_todo = 0.0, 0
    worst_m: tuple = ()
    worst_w: tuple = ()
    seen: dict[tuple, Estimate] = {}
    for scenario, method, count, point in groups:
        key = (method, *(scenario.get(k) for k in COST_KEYS))
        e = seen.get(key)
        if e is None:
            e = seen[key] = estimate_case(scenario, method, maxiter)
        ops += count * e.operations
        n_todo += count
        if not worst_m or e.memory_bytes > worst_m[0].memory_bytes:
            worst_m = (e, {**scenario, "point": {**point, "method": method}})
        if not worst_w or e.operations > worst_w[0].operations:
            worst_w = (e, {**scenario, "point": {**point, "method": method}})
    at_once = max(1, min(workers, n_todo))
    sweep = f": {sweep_text}" if sweep_text else ""
    mem = [Item(f"study records ({n_cases} cases{sweep})", BYTES_PER_CASE * n_cases,
                ("sweep",))]
    if worst_m and local:
        mem.append(Item(f"{at_once} worker processes at once, each with {worst_m[0].label} "
                        f"({format_gb(worst_m[0].memory_bytes)})",
                        at_once * (worst_m[0].memory_bytes + WORKER_BYTES), ("--workers",)))
    work = [Item(f"{n_todo} cases to compute{sweep}", ops, ("sweep", "maxiter"), 1.0),
            Item(f"Dask scheduling of {n_todo} tasks", n_todo, ("sweep",), NS_TASK)]
    est = Estimate(tuple(mem), tuple(work), "the study")
    return StudyEstimate(est, n_cases, n_todo, at_once, worst_m, worst_w)
