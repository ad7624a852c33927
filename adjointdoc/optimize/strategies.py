"""Strategies the optimisers take as objects: checkpointing and the line search.

Both are frozen and validated when built, and passed as one keyword
(``checkpointing=Checkpointing("run.npz", every=5)``,
``line_search=LineSearch(max_halvings=40)``) instead of loose keywords on every
optimiser.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from adjointdoc.errors import ValidationError

__all__ = ["Checkpointing", "LineSearch"]


@dataclass(frozen=True)
class Checkpointing:
    """Where and how often a run writes its checkpoint, and what it resumes from.

    Parameters
    ----------
    path : path, optional
        Checkpoint file (see :mod:`adjointdoc.checkpoint`), written atomically
        every ``every`` iterations, on an interrupt, on a numerical fault and at
        the end. None writes no checkpoint.
    every : int
        Iterations between periodic checkpoints, >= 1.
    resume : path or Checkpoint, optional
        Continue from this checkpoint: its control, history and optimiser state.
        A resumed run of projected L-BFGS, the projected gradient and the sweep
        takes exactly the iterates of an uninterrupted one.
    scenario : dict, optional
        Stored in the checkpoint and checked against it on resume.
    rng : numpy.random.Generator, optional
        Its state is stored in the checkpoint and restored on resume.
    """

    path: str | Path | None = None
    every: int = 5
    resume: Any = None
    scenario: dict | None = None
    rng: np.random.Generator | None = None

    def __post_init__(self) -> None:
        if isinstance(self.every, bool) or not isinstance(self.every, int | np.integer) \
                or self.every < 1:
            raise ValidationError(
                f"checkpoint every={self.every!r} must be an integer >= 1 (iterations between "
                f"checkpoints); use e.g. Checkpointing(path, every=5)"
            )


@dataclass(frozen=True)
class LineSearch:
    """The backtracking (Armijo) line search of the optimisers.

    Parameters
    ----------
    armijo : float
        Sufficient-decrease constant c: a step ``u -> u+`` is accepted when
        ``J(u+) <= J(u) + c <dJ, u+ - u>``; in (0, 1).
    max_halvings : int
        Halvings of the step before the search gives up and the run stops with
        status ``"line_search_failed"``; >= 1.
    """

    armijo: float = 1e-4
    max_halvings: int = 30

    def __post_init__(self) -> None:
        a = self.armijo
        if isinstance(a, bool) or not isinstance(a, int | float) or not 0 < a < 1:
            raise ValidationError(
                f"LineSearch armijo={a!r} must lie in (0, 1) (the sufficient-decrease "
                f"constant); use e.g. armijo=1e-4"
            )
        m = self.max_halvings
        if isinstance(m, bool) or not isinstance(m, int | np.integer) or m < 1:
            raise ValidationError(
                f"LineSearch max_halvings={m!r} must be an integer >= 1; use e.g. "
                f"max_halvings=30"
            )
