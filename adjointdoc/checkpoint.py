"""Atomic checkpoints of long optimisations, and resuming from them.

A checkpoint is one ``.npz`` file (NumPy's zip of ``.npy`` arrays, written
through a file object; never pickle) holding:

* ``control`` — the last completed iterate u, shape (K, 2, ny, nx);
* optional extra arrays of the optimiser's state (``state_<name>``);
* ``meta`` — a 0-d unicode array with one JSON document: the format version,
  the adjointdoc version, the method, the iteration, J, the history, the
  scenario (a plain dict, or null), the RNG state (a JSON-safe bit-generator
  state, or null) and scalar optimiser state (e.g. the Barzilai–Borwein step).

The file is written to a temporary name in the same folder, flushed to disk and
renamed over the target with :func:`os.replace`, so a reader sees either the
previous checkpoint or the new one, never a torn file, even when the process is
killed mid-write.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adjointdoc._version import __version__
from adjointdoc.atomic import atomic_path
from adjointdoc.errors import ValidationError
from adjointdoc.io import jsonable

__all__ = ["FORMAT", "Checkpoint", "save_checkpoint", "load_checkpoint", "rng_state",
           "restore_rng"]

#: format tag stored in every checkpoint; bump on an incompatible change
FORMAT = "adjointdoc-checkpoint-1"


@dataclass
class Checkpoint:
    """The content of a checkpoint file.

    Attributes
    ----------
    control : ndarray, shape (K, 2, ny, nx)
        Last completed (good) iterate.
    iteration : int
        Number of completed iterations (0 is the starting point).
    method : str
        Optimiser that wrote it (``"projected_gradient"``, ``"lbfgsb"``, ...).
    J : float
        Objective at ``control``.
    history : dict of lists
        ``objective``, ``residual``, ``step`` for iterations 0..iteration.
    scenario : dict or None
        The scenario the run belongs to (``Scenario.to_dict()``).
    rng_state : dict or None
        ``numpy.random.Generator.bit_generator.state`` at the checkpoint.
    state : dict
        Scalar optimiser state (JSON-safe), e.g. ``{"alpha": ...}``.
    arrays : dict of ndarray
        Array optimiser state.
    reason : str
        Why it was written: ``"periodic"``, ``"final"``, ``"interrupted"`` or
        ``"numerical_error"``.
    """

    control: np.ndarray
    iteration: int
    method: str
    J: float
    history: dict = field(default_factory=dict)
    scenario: dict | None = None
    rng_state: dict | None = None
    state: dict = field(default_factory=dict)
    arrays: dict = field(default_factory=dict)
    reason: str = "periodic"
    version: str = __version__


def save_checkpoint(path: str | os.PathLike, ckpt: Checkpoint) -> Path:
    """Write ``ckpt`` to ``path`` atomically (temporary file, fsync, ``os.replace``).

    Raises
    ------
    OutputError
        If the folder cannot be created or written.
    """
    path = Path(path)
    meta = {
        "format": FORMAT,
        "adjointdoc_version": ckpt.version,
        "method": ckpt.method,
        "iteration": int(ckpt.iteration),
        "J": float(ckpt.J),
        "history": ckpt.history,
        "scenario": ckpt.scenario,
        "rng_state": ckpt.rng_state,
        "state": ckpt.state,
        "reason": ckpt.reason,
    }
    arrays = {"control": np.ascontiguousarray(ckpt.control, dtype=np.float64),
              "meta": np.array(json.dumps(meta, sort_keys=True, default=jsonable))}
    for k, v in ckpt.arrays.items():
        arrays[f"state_{k}"] = np.asarray(v)
    # atomic: an interrupt mid-write leaves the previous checkpoint as it was
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)
        f.flush()
        os.fsync(f.fileno())  # a checkpoint must outlive a crash of the machine, too
    return path


def load_checkpoint(path: str | os.PathLike) -> Checkpoint:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Arrays are loaded with ``allow_pickle=False``, so a crafted file cannot run code.

    Raises
    ------
    ValidationError
        If the file is missing, is not a checkpoint, or has another format version.
    """
    path = Path(path)
    if not path.is_file():
        raise ValidationError(
            f"checkpoint {str(path)!r} does not exist; run without --resume first, or give "
            f"the path of a checkpoint.npz written by adjointdoc"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(str(data.pop("meta")[()]))
        control = data.pop("control")
    except Exception as e:  # zipfile, ValueError, KeyError, JSON errors on a foreign file
        raise ValidationError(
            f"{str(path)!r} is not a readable adjointdoc checkpoint ({type(e).__name__}: {e}); "
            f"delete it and start the run again without --resume"
        ) from e
    if meta.get("format") != FORMAT:
        raise ValidationError(
            f"checkpoint {str(path)!r} has format {meta.get('format')!r}, expected {FORMAT!r}; "
            f"it was written by an incompatible version, so start again without --resume"
        )
    arrays = {k[len("state_"):]: v for k, v in data.items() if k.startswith("state_")}
    return Checkpoint(control=control, iteration=int(meta["iteration"]), method=meta["method"],
                      J=float(meta["J"]), history=meta["history"], scenario=meta["scenario"],
                      rng_state=meta["rng_state"], state=meta["state"], arrays=arrays,
                      reason=meta["reason"], version=meta["adjointdoc_version"])


def rng_state(rng: np.random.Generator | None) -> dict | None:
    """JSON-safe state of a NumPy generator (None passes through)."""
    if rng is None:
        return None
    return json.loads(json.dumps(rng.bit_generator.state, default=jsonable))


def restore_rng(rng: np.random.Generator | None, state: dict | None) -> None:
    """Put ``rng`` back into ``state`` (from :func:`rng_state`); no-op if either is None."""
    if rng is None or state is None:
        return
    name = type(rng.bit_generator).__name__
    if state.get("bit_generator") != name:
        raise ValidationError(
            f"checkpoint RNG state is for {state.get('bit_generator')!r}, but the run uses "
            f"{name!r}; resume with the same generator type"
        )
    rng.bit_generator.state = state
