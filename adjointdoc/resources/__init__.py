"""Peak memory and work of a run, a study or an evaluation, estimated before anything is allocated.

One estimator serves every entry point that computes: :func:`estimate_run` (the
DOC optimisation of ``adjointdoc run``), :func:`estimate_case` (one case of a
study, by method), :func:`estimate_study` (every case of a study, plus its
bookkeeping) and :func:`estimate_evaluation` (the P_t of a stored solution).
Each returns an :class:`Estimate`: a list of memory items (bytes, summed as if
alive together, so the total is an upper estimate of the peak) and of work items.
A work item counts what the code loops over (cell updates, FFT butterflies,
kernel samples, Dask tasks, ...) and carries the measured cost of one of them in
ns; work is reported in *operations* of one nanosecond of one core, so that cell
updates and FFTs add up and the total is also the estimated time.

:func:`check` compares an estimate with :class:`Limits` (by default a fraction
of the machine's memory and :data:`DEFAULT_MAX_WORK` operations) and raises
:class:`~adjointdoc.errors.ResourceError` naming the key that drives the cost,
the estimate, the limit and the option that raises it (``--max-memory-gb``,
``--max-work``). The estimate is arithmetic on the scenario's numbers: it
allocates no array and compiles no kernel (the method registry it reads for each
method's cost model loads NumPy, not Numba), so the check runs in microseconds
before any field exists.

The key that drives the cost is found by asking, for every scenario key that
differs from its default, what the estimate would be with that key back at its
default: the key whose default removes the most is named.

Modules: :mod:`~adjointdoc.resources.limits`, :mod:`~adjointdoc.resources.costs`
(the cost model), :mod:`~adjointdoc.resources.estimate` and
:mod:`~adjointdoc.resources.check`.
"""

from adjointdoc.resources.check import check, describe_seconds
from adjointdoc.resources.costs import BYTES_PER_CASE, OPTIMISER_CONTROL_VECTORS, WORKER_BYTES
from adjointdoc.resources.estimate import (
    COST_KEYS,
    NS_TASK,
    StudyEstimate,
    estimate_case,
    estimate_evaluation,
    estimate_run,
    estimate_study,
)
from adjointdoc.resources.limits import (
    DEFAULT_MAX_WORK,
    GB,
    MEMORY_FRACTION,
    Estimate,
    Item,
    Limits,
)

__all__ = [
    "DEFAULT_MAX_WORK",
    "MEMORY_FRACTION",
    "OPTIMISER_CONTROL_VECTORS",
    "Item",
    "Estimate",
    "Limits",
    "estimate_run",
    "estimate_case",
    "estimate_evaluation",
    "estimate_study",
    "StudyEstimate",
    "COST_KEYS",
    "check",
    "describe_seconds",
    "GB",
    "BYTES_PER_CASE",
    "WORKER_BYTES",
    "NS_TASK",
]
