"""A stop asked for from outside an optimiser's loop, honoured at a safe point.

The command line's signal handler calls :func:`request_stop`; every optimiser
checks :func:`stop_requested` after each accepted iterate (in
``adjointdoc.optimize.loop.Run.good``), checkpoints it and raises
``KeyboardInterrupt`` there. An exception raised by the signal handler itself
could land anywhere: inside a library's constructor (Numba loading a kernel from
its cache) or inside a finaliser, where Python drops it and the run goes on.
No imports: the command line loads this before anything heavy.
"""

from __future__ import annotations

__all__ = ["request_stop", "stop_requested", "clear_stop"]

_STOP = {"requested": False}


def request_stop() -> bool:
    """Ask the running optimiser to stop at its next accepted iterate.

    Returns False if a stop was asked for already (the caller may then stop at once).
    """
    if _STOP["requested"]:
        return False
    _STOP["requested"] = True
    return True


def stop_requested() -> bool:
    """Whether a stop was asked for and not yet honoured."""
    return _STOP["requested"]


def clear_stop() -> None:
    """Forget a stop request (when it is honoured, and at the start of a run)."""
    _STOP["requested"] = False
