"""Classical optimal control of the N agents, for comparison with DOC.

The same track-coverage problem as :mod:`adjointdoc.doc`, posed on the
agents' positions instead of their density and solved by direct multiple
shooting with CasADi + IPOPT (the optional extra ``pip install
adjointdoc[classical]``). The point of the comparison is the paper's
motivation: the classical problem grows with N, the density problem does not.
:func:`race` runs both on the same start and scores both on the same fresh
tracks against wall time (see Race below).

Problem
-------
Agents i = 1..N follow x_i' = u_i with ``u_x^2 + u_y^2 <= u_max^2`` (a smooth
constraint, the same speed bound as DOC's disk), start at fixed positions drawn
from DOC's initial density (the random mixture), and stay in the region A. The
horizon T is split into ``K_c = K / coarsen`` control intervals (``coarsen = 6``
turns the scenario's 72 ten-minute intervals into 12 one-hour intervals: the
variable count and the IPOPT time drop six-fold, and one hour of straight
motion at 6.5 km/h is still finer than the 9 km mixture width DOC works with).

Multiple shooting: the node states X_k (N x 2) and the controls U_k are all
variables, tied by the shooting map ``X_{k+1} = X_k + Dt_c U_k``. For
single-integrator dynamics with piecewise-constant control this map is the
exact flow, so no numerical integrator is needed (RK4 would return the same).

Objective: for a fixed sample of M target tracks (``TargetModel.sample``),
with S sampled times t_{j,s} in each track's window, the smooth detection
indicator of agent i and track j is the soft OR of sigmoids

    q_ij = 1 - prod_s (1 - sigma((r - d_ij(t_{j,s})) / w))
         = 1 - exp(-sum_s softplus((r - d_ij(t_{j,s})) / w)),

(d the agent-target distance, w the sigmoid width), the expected detecting
count is ``c_j = sum_i q_ij`` and

    P_t ~= (1/M) sum_j F(c_j),   F(c) = 1 - e^{-c} sum_{z<gamma} c^z / z!

(Poisson, eq. 29; the binomial form uses ``P(Bin(N, c/N) >= gamma)``). IPOPT
maximises it with a limited-memory Hessian (the exact Hessian couples all N
agents through every track and is dense).

Evaluation
----------
The smooth objective is a surrogate fitted to its own track sample. The
classical P_t reported by :func:`solve_classical` is the hard one: the
fraction of ``n_eval_tracks`` *fresh* tracks that at least gamma agents come
within r of (:func:`adjointdoc.montecarlo.detect_tracks`, exact closest
approach along the piecewise-linear trajectories). DOC's P_t is the analytic
:func:`adjointdoc.detection.probability` of its density, which is the same
probability with the sensors drawn from the density (the detection tests check
it against a Monte Carlo of sampled sensors to 1-2 %).

Race
----
:func:`race` compares like with like. For every N both solvers start from the
same positions; classical records its iterates, DOC its controls (through the
public callback of :func:`adjointdoc.doc.solve_adjoint_doc`), each with its wall
and CPU time. Afterwards, outside the clock, every checkpoint is scored on one
set of fresh tracks with the hard count: the classical trajectories directly,
DOC through N agents that follow its density from the same start
(:func:`adjointdoc.agents.simulate_agents`). The result is P_t against time
for both; :func:`summarize` reads off the time to 95 % of each solver's own best
and to 95 % of the lower of the two bests (a quality both reach).

Modules: :mod:`~adjointdoc.classical.solve` (the problem and its solve) and
:mod:`~adjointdoc.classical.race`.
"""

from adjointdoc.classical.race import (
    crossover,
    race,
    schedule,
    summarize,
    time_to_fraction,
    time_to_level,
)
from adjointdoc.classical.solve import ClassicalResult, initial_positions, solve_classical

__all__ = [
    "ClassicalResult",
    "solve_classical",
    "race",
    "summarize",
    "schedule",
    "time_to_level",
    "time_to_fraction",
    "crossover",
    "initial_positions",
]
