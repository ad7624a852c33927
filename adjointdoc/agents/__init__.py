"""Microscopic layer: N vehicles that follow an optimal density phi*(x, t).

The public entry point is :func:`simulate_agents`. Each agent is a point-mass
AUV (:mod:`adjointdoc.vehicle`) whose thrust is the saturated negative gradient
of a potential made of

* the attraction (22), ``U_att = -phi* L[x | X(t_{k-1})]`` with the likelihood
  ``L = 1 / (phi* + rho + eps)`` built from a kernel density estimate ``rho``
  of the agents at the previous KDE update;
* exponential repulsion from the other agents (cell-list neighbour search) and
  from convex obstacles (discs, polygons), each obstacle acting from its
  ``known_from`` time on.

The controller descends ``-log(-U_att)``, a pointwise positive rescaling of
``U_att`` with the same descent directions; see ``docs/agents.md`` for the
rationale and the steady state.

Modules: :mod:`~adjointdoc.agents.obstacles`, :mod:`~adjointdoc.agents.controller`
(its parameters and the KDE), :mod:`~adjointdoc.agents.deployment` (the start),
:mod:`~adjointdoc.agents.simulation` (the driver) and :mod:`~adjointdoc.agents.flight`
(a plan or a solution file flown and scored by the agents' Monte Carlo).
"""

from adjointdoc.agents.controller import MODES, ControllerParams, agent_kde, l1_tracking_error
from adjointdoc.agents.deployment import hilbert_order, stratified_sample
from adjointdoc.agents.flight import fly_plan, fly_solution
from adjointdoc.agents.obstacles import ConvexPolygon, Disc, land_obstacles, obstacle_distance
from adjointdoc.agents.simulation import SENSOR_STEP_HOURS, simulate_agents

__all__ = [
    "ControllerParams",
    "Disc",
    "ConvexPolygon",
    "simulate_agents",
    "fly_plan",
    "fly_solution",
    "land_obstacles",
    "agent_kde",
    "l1_tracking_error",
    "obstacle_distance",
    "hilbert_order",
    "stratified_sample",
    "MODES",
    "SENSOR_STEP_HOURS",
]
