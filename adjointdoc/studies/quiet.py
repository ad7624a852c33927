"""The worker plugin that keeps an embedded Dask cluster's workers quiet.

A module of its own: it imports ``distributed`` when loaded, which the rest of
the studies package does only when a study computes.
"""

from __future__ import annotations

import logging

from distributed.diagnostics.plugin import WorkerPlugin

__all__ = ["QuietWorkerLogs"]


class QuietWorkerLogs(WorkerPlugin):
    """A Dask worker plugin: the worker's own log says nothing below CRITICAL.

    An embedded cluster's workers log comm failures with tracebacks, e.g. a
    heartbeat that meets the scheduler closing at the end of the study. Every
    failure the study cares about reaches it through the task's future (the
    case's exception, a lost worker), so the workers' log adds only noise.
    """

    name = "adjointdoc-quiet-logs"

    def setup(self, worker) -> None:
        for name in ("distributed", "tornado.application"):
            logging.getLogger(name).setLevel(logging.CRITICAL)
