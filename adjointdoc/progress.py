"""Progress of an optimiser run on the command line.

:class:`RunProgress` is an optimiser callback ``callback(it, u, J, r)`` (the
signature of :mod:`adjointdoc.optimize`) that shows iteration k of maxiter,
P_t, the projected residual, the wall time and an ETA: a tqdm bar when stderr
is a terminal, one plain line per iteration on stdout otherwise (logs, batch
jobs, pipes). The time before the first callback, the set-up (detection
kernels and their spectra, the first forward and backward sweep), gets a line
of its own.

:func:`probability_tracker` supplies P_t at the iterates without extra work:
the optimiser has just evaluated J at the control it reports, so the track-
detection term remembers its value there.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from collections.abc import Callable

import numpy as np

from adjointdoc.detection import TrackDetectionObjective
from adjointdoc.objectives import Objective, WeightedSum

__all__ = ["RunProgress", "probability_tracker", "format_seconds", "terminal_width"]


def format_seconds(s: float) -> str:
    """``"42 s"``, ``"3 min 05 s"``, ``"2 h 07 min"``."""
    s = max(0.0, float(s))
    if s < 60:
        return f"{s:.0f} s" if s >= 10 else f"{s:.1f} s"
    m, sec = divmod(int(round(s)), 60)
    if m < 60:
        return f"{m} min {sec:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"


#: the width of a progress bar on a terminal that reports none
FALLBACK_COLUMNS = 80
#: the height assumed with it (tqdm draws no bar below the last row)
FALLBACK_ROWS = 24
#: a narrower terminal than this cannot show a bar with its numbers
MIN_COLUMNS = 20


def terminal_width(stream=None) -> int | None:
    """None if ``stream``'s terminal reports a usable width (the bar follows it), else a width.

    A terminal that reports 0 columns or rows (a serial console, a pseudo-terminal
    never sized) would get no bar, only blank lines: then ``COLUMNS`` or
    the size :func:`shutil.get_terminal_size` finds is used if it is at least
    :data:`MIN_COLUMNS`, and :data:`FALLBACK_COLUMNS` otherwise (``COLUMNS=0``
    included).
    """
    try:
        cols, rows = os.get_terminal_size(stream.fileno())
    except (AttributeError, ValueError, OSError):  # not a terminal, or no descriptor
        cols = rows = 0
    if cols >= MIN_COLUMNS and rows >= 2:  # tqdm hides a bar below the screen's last row
        return None
    try:
        size = shutil.get_terminal_size((0, 0)).columns
    except (ValueError, OSError):
        size = 0
    return size if size >= MIN_COLUMNS else FALLBACK_COLUMNS


class _Remember(Objective):
    """Delegates to ``term``; keeps its value at the last control it was evaluated at."""

    def __init__(self, term: Objective):
        self.term = term
        self.name = term.name
        self.last: tuple[np.ndarray, float] | None = None

    def _keep(self, u, value):
        self.last = (np.array(u, copy=True), float(value))

    def value(self, phi, u, problem):
        v = self.term.value(phi, u, problem)
        self._keep(u, v)
        return v

    def derivative(self, phi, u, problem):
        return self.term.derivative(phi, u, problem)

    def value_and_derivative(self, phi, u, problem):
        out = self.term.value_and_derivative(phi, u, problem)
        self._keep(u, out[0])
        return out

    def describe(self):
        return self.term.describe()


def probability_tracker(J) -> Callable[[np.ndarray], float] | None:
    """``u -> P_t`` for the iterates of an optimiser of the DOC functional ``J``.

    The track-detection term of ``J.objective`` is wrapped (in place; values,
    derivatives and ``describe()`` are unchanged) so that it remembers
    ``-P_t`` at the last control evaluated. P_t at that control then costs
    nothing; at any other control it is computed from a forward solve.
    Returns None when ``J`` has no track-detection term.
    """
    obj = J.objective
    if isinstance(obj, TrackDetectionObjective):
        rec = J.objective = _Remember(obj)
    elif isinstance(obj, WeightedSum):
        hits = [i for i, (_, t) in enumerate(obj.terms) if isinstance(t, TrackDetectionObjective)]
        if len(hits) != 1:
            return None
        w, t = obj.terms[hits[0]]
        rec = _Remember(t)
        obj.terms[hits[0]] = (w, rec)
    else:
        return None

    def p_t(u: np.ndarray) -> float:
        if rec.last is not None and np.array_equal(rec.last[0], u):
            return -rec.last[1]
        return -rec.term.value(J.state(u), u, J.problem)

    return p_t


class RunProgress:
    """Optimiser callback that reports progress (see the module docstring).

    Parameters
    ----------
    maxiter : int
        Iteration budget; the ETA assumes the run uses all of it (it may
        converge sooner, so the ETA is an upper bound).
    probability : callable, optional
        ``u -> P_t`` (:func:`probability_tracker`); without it the line shows J.
    tty : bool, optional
        Force the tqdm bar (True) or plain lines (False); default: a bar when
        stderr is a terminal.
    out : file, optional
        Where the plain lines go (default ``sys.stdout``); the bar draws on
        ``sys.stderr``, or on ``out`` when given with ``tty=True``.
    label : str
        Name of the optimiser, shown on the bar.
    """

    def __init__(self, maxiter: int, *, probability: Callable | None = None,
                 tty: bool | None = None, out=None, label: str = "optimiser"):
        self.maxiter = int(maxiter)
        self.probability = probability
        self.tty = sys.stderr.isatty() if tty is None else bool(tty)
        self.out = out
        self.label = label
        self.t0 = time.perf_counter()
        self.t_level = self.t0  # start of the current grid of a continuation
        self.first: tuple[int, float] | None = None
        self.bar = None
        self.lines: list[str] = []

    def _print(self, line: str) -> None:
        self.lines.append(line)
        if self.bar is not None:
            self.bar.write(line, file=self.bar.fp)
        else:
            print(line, file=self.out or sys.stdout, flush=True)

    def eta(self, it: int, now: float) -> float | None:
        """Seconds left if the run takes all ``maxiter`` iterations (None before a rate)."""
        if self.first is None or it <= self.first[0]:
            return None
        per = (now - self.first[1]) / (it - self.first[0])
        return per * max(0, self.maxiter - it)

    def __call__(self, it: int, u: np.ndarray, J: float, r: float) -> None:
        now = time.perf_counter()
        if self.first is None:
            self.first = (it, now)
            self._print(f"set-up (detection kernels and spectra, first forward and backward "
                        f"sweep): {format_seconds(now - self.t_level)}")
            if self.tty:
                # lazy: tqdm loads only when a progress bar is shown
                from tqdm.auto import tqdm

                width = terminal_width(self.out or sys.stderr)
                # a terminal that reports no width (COLUMNS=0, a serial console)
                # would get a bar of zero columns, i.e. nothing: draw a fixed width
                self.bar = tqdm(total=self.maxiter, initial=it, desc=self.label, unit="it",
                                file=self.out or sys.stderr,
                                **({"dynamic_ncols": True} if width is None
                                   else {"ncols": width, "nrows": FALLBACK_ROWS}))
        value = (f"P_t = {self.probability(u):.4f}" if self.probability is not None
                 else f"J = {J:.6g}")
        if self.bar is not None:
            self.bar.set_postfix_str(f"{value.replace(' = ', '=')}, residual={r:.2e}",
                                     refresh=False)
            self.bar.update(max(0, it - self.bar.n))
            return
        eta = self.eta(it, now)
        left = "" if not eta else f", ETA <= {format_seconds(eta)}"
        self._print(f"iteration {it}/{self.maxiter}: {value}, projected residual {r:.3g}, "
                    f"{format_seconds(now - self.t0)}{left}")

    def new_level(self, title: str) -> None:
        """Start a new grid of a coarse-to-fine solve: a heading line, a fresh counter."""
        self.close()
        self.first = None
        self.t_level = time.perf_counter()
        self._print(title)

    @property
    def seconds(self) -> float:
        """Wall time since the progress was created (before the set-up)."""
        return time.perf_counter() - self.t0

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
