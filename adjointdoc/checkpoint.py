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
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adjointdoc._version import __version__
from adjointdoc.atomic import atomic_path
from adjointdoc.errors import ValidationError
from adjointdoc.io import jsonable
from adjointdoc.paths import check_regular_file

__all__ = ["FORMAT", "Checkpoint", "save_checkpoint", "load_checkpoint", "check_resumable",
           "rng_state", "restore_rng"]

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


#: why a checkpoint was written
REASONS = ("periodic", "final", "interrupted", "numerical_error")
#: optimisers whose iterates lie in the speed disk |u| <= u_max (the others: in the box)
DISK_METHODS = ("projected_lbfgs", "fbsm")
#: scalar state each optimiser needs to resume, and the state naming its arrays
NEEDED_STATE = {"projected_gradient": ("alpha",), "fbsm": ("alpha", "kept"),
                "projected_lbfgs": ("pairs",), "lbfgsb": ()}
#: arrays named by a count in the state: count key -> the prefixes of its arrays
COUNTED_ARRAYS = {"pairs": ("s", "y"), "kept": ("u", "f")}
#: relative round-off allowed on |u| <= u_max (the projection rescales to u_max exactly)
SPEED_ROUNDOFF = 1e-9
#: the most members an adjointdoc checkpoint has (control, meta, optimiser memory)
MAX_MEMBERS = 10_000
#: deflate compresses by at most about 1032 : 1
DEFLATE_RATIO = 1100


class _Damaged(ValidationError):
    pass


def _damaged(path, what: str) -> ValidationError:
    return ValidationError(
        f"checkpoint {str(path)!r} is damaged: {what}; delete it or run with --overwrite "
        f"(start again without resume)"
    )


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _finite(v) -> bool:
    """A number (not a bool) that is finite as a double; an integer beyond it is not."""
    try:
        return _is_number(v) and math.isfinite(float(v))
    except OverflowError:
        return False


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 60 else f"{text[:50]}...({len(text)} characters)"


def _check_members(path: Path) -> None:
    """Refuse a zip whose arrays claim more bytes than the file holds (before allocating)."""
    import zipfile

    size = path.stat().st_size
    with zipfile.ZipFile(path) as zf:
        infos = zf.infolist()
        if len(infos) > MAX_MEMBERS:
            raise _Damaged(f"it has {len(infos)} members, more than the {MAX_MEMBERS} a "
                           f"checkpoint has")
        stored = 0
        for info in infos:
            if info.compress_type == zipfile.ZIP_STORED:
                ok = info.file_size == info.compress_size
                stored += info.compress_size
            else:
                ok = info.file_size <= DEFLATE_RATIO * max(info.compress_size, 1)
            if not ok or stored > size:
                raise _Damaged(f"member {info.filename!r} claims {info.file_size} bytes, more "
                               f"than the file holds")
            if not info.filename.endswith(".npy"):
                continue
            with zf.open(info) as f:
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                else:
                    shape, _, dtype = np.lib.format.read_array_header_2_0(f)
            nbytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
            if nbytes > info.file_size:
                raise _Damaged(f"array {info.filename[:-4]!r} claims shape {shape} "
                               f"({nbytes} bytes) in a member of {info.file_size} bytes")


def _check_numbers(key: str, values, *, nan_ok: bool = False, low: float | None = None) -> None:
    if not isinstance(values, list):
        raise _Damaged(f"history {key!r} is {_short(values)}, not a list of numbers")
    for i, v in enumerate(values):
        if not (_finite(v) or (nan_ok and isinstance(v, float) and math.isnan(v))) \
                or (low is not None and v < low):
            allowed = "a finite number" + ("" if low is None else f" >= {low:g}")
            raise _Damaged(f"history {key!r}[{i}] = {_short(v)} must be {allowed}")


def _check_array(name: str, a, shape: tuple | None = None) -> None:
    if not isinstance(a, np.ndarray) or a.dtype.kind not in "fiu" or a.ndim == 0 or a.size == 0:
        what = getattr(a, "dtype", type(a).__name__)
        raise _Damaged(f"{name} has dtype {what} and shape {getattr(a, 'shape', '?')}; it must "
                       f"be a non-empty real array")
    if shape is not None and tuple(a.shape) != tuple(shape):
        raise _Damaged(f"{name} has shape {tuple(a.shape)}, but the control has {tuple(shape)}")
    bad = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
    if bad:
        raise _Damaged(f"{name} has {bad} NaN or inf values; every value must be finite")


def _check_state(state, arrays: dict, control: np.ndarray) -> None:
    if not isinstance(state, dict) or not all(isinstance(k, str) for k in state):
        raise _Damaged(f"state is {_short(state)}, not a table of the optimiser's numbers")
    for k, v in state.items():
        values = v if isinstance(v, list) else [v]
        if not all(_finite(x) for x in values):
            raise _Damaged(f"state {k!r} = {_short(v)} must be a finite number or a list of them")
    for k in ("alpha", "yy"):
        if k in state and not (_is_number(state[k]) and state[k] > 0):
            raise _Damaged(f"state {k!r} = {_short(state[k])} must be a number > 0")
    if "reference" in state and not (_is_number(state["reference"]) and state["reference"] >= 0):
        raise _Damaged(f"state 'reference' = {_short(state['reference'])} must be a number >= 0")
    for k, prefixes in COUNTED_ARRAYS.items():
        if k not in state:
            continue
        n = state[k]
        if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= MAX_MEMBERS:
            raise _Damaged(f"state {k!r} = {_short(n)} must be a whole number of stored arrays "
                           f"(0 <= {k} <= {MAX_MEMBERS})")
        for prefix in prefixes:
            for i in range(n):
                name = f"{prefix}{i}"
                if name not in arrays:
                    raise _Damaged(f"state {k!r} = {n}, but the array state_{name} is missing")
                _check_array(f"state_{name}", arrays[name], control.shape)
    if "rho" in state:
        rho = state["rho"]
        n = state.get("pairs")
        if not isinstance(rho, list) or (n is not None and len(rho) != n) \
                or not all(_is_number(r) and r > 0 for r in rho):
            raise _Damaged(f"state 'rho' = {_short(rho)} must be a list of {n} numbers > 0 "
                           f"(one per curvature pair)")


def _speed_bound(scenario) -> float | None:
    u_max = scenario.get("u_max_kmh") if isinstance(scenario, dict) else None
    if _finite(u_max) and u_max > 0:
        return float(u_max)
    return None


def _check_speed(control: np.ndarray, method: str, u_max: float | None) -> None:
    """The control lies in the set its optimiser keeps it in: the speed disk, or the box."""
    if u_max is None or control.ndim != 4 or control.shape[1] != 2:
        return
    limit = u_max * (1 + SPEED_ROUNDOFF)
    if method in DISK_METHODS:
        top, where = float(np.sqrt(np.max(np.sum(control**2, axis=1)))), "speed |u|"
    else:
        top, where = float(np.max(np.abs(control))), "component"
    if top > limit:
        raise _Damaged(f"the control has a {where} of {top:.6g} km/h, above the speed bound "
                       f"u_max = {u_max:g} km/h of its scenario ({method} keeps every iterate "
                       f"within it)")


def _checked(path: Path, meta, control, arrays: dict) -> Checkpoint:
    """A :class:`Checkpoint` of fields that each have the type and range the writer gives."""
    if not isinstance(meta, dict):
        raise _Damaged(f"its metadata is {type(meta).__name__}, not a JSON object")
    if meta.get("format") != FORMAT:
        raise ValidationError(
            f"checkpoint {str(path)!r} has format {meta.get('format')!r}, expected {FORMAT!r}; "
            f"it was written by an incompatible version, so start again without --resume"
        )
    missing = [k for k in ("method", "iteration", "J", "history", "state") if k not in meta]
    if missing:
        raise _Damaged(f"its metadata lacks {missing}")
    method, it, J = meta["method"], meta["iteration"], meta["J"]
    if not isinstance(method, str) or not method or len(method) > 100:
        raise _Damaged(f"method = {_short(method)} is not an optimiser name")
    if not isinstance(it, int) or isinstance(it, bool) or it < 0:
        raise _Damaged(f"iteration = {_short(it)} must be a whole number >= 0")
    if not _finite(J):
        raise _Damaged(f"J = {_short(J)} must be a finite number")
    history = meta["history"]
    if not isinstance(history, dict) or not all(isinstance(k, str) for k in history):
        raise _Damaged(f"history is {_short(history)}, not a table of lists")
    for k, v in history.items():
        _check_numbers(k, v, nan_ok=k == "seconds",
                       low=0.0 if k in ("residual", "step", "seconds") else None)
    lengths = {k: len(v) for k, v in history.items()}
    if len(set(lengths.values())) > 1:
        raise _Damaged(f"its history lists have different lengths {lengths}; each holds one "
                       f"entry per iteration")
    if lengths and max(lengths.values()) > it + 1:
        raise _Damaged(f"its history has {max(lengths.values())} entries, more than the "
                       f"{it + 1} of iterations 0..{it}")
    for k in ("scenario", "rng_state"):
        v = meta.get(k)
        if v is not None and not isinstance(v, dict):
            raise _Damaged(f"{k} = {_short(v)} must be a table or null")
    reason = meta.get("reason", "periodic")
    if reason not in REASONS:
        raise _Damaged(f"reason = {_short(reason)} is none of {list(REASONS)}")
    version = meta.get("adjointdoc_version", "")
    if not isinstance(version, str):
        raise _Damaged(f"adjointdoc_version = {_short(version)} is not a version string")
    if not isinstance(control, np.ndarray) or control.dtype.kind != "f":
        raise _Damaged(f"the control has dtype {getattr(control, 'dtype', '?')}; it must be a "
                       f"float array")
    _check_array("the control", control)
    for name, a in arrays.items():
        _check_array(f"state_{name}", a)
    _check_state(meta["state"], arrays, control)
    _check_speed(control, method, _speed_bound(meta.get("scenario")))
    return Checkpoint(control=control, iteration=it, method=method, J=float(J),
                      history=history, scenario=meta.get("scenario"),
                      rng_state=meta.get("rng_state"), state=meta["state"], arrays=arrays,
                      reason=reason, version=version)


def load_checkpoint(path: str | os.PathLike) -> Checkpoint:
    """Read a checkpoint written by :func:`save_checkpoint`, and check every field of it.

    Arrays are loaded with ``allow_pickle=False``, so a crafted file cannot run code;
    the array headers are compared with the sizes the file holds before anything is
    allocated. Each field must have the type and range the writer gives it: a
    non-negative whole iteration, a finite J, history lists of finite numbers of one
    length (at most iteration + 1), the optimiser state as finite numbers (its
    curvature pairs or Anderson memory present, of the control's shape), a finite
    float control and, when the checkpoint's scenario gives the speed bound, a
    control within it (the speed disk for ``projected_lbfgs`` and ``fbsm``, the box
    otherwise) up to a relative round-off of :data:`SPEED_ROUNDOFF`. What only a
    resume needs (history of exactly iteration + 1 entries, the iteration within
    maxiter, the state the method needs) is checked by :func:`check_resumable`.

    Raises
    ------
    ValidationError
        If the file is missing or not a regular file, is not a checkpoint, has
        another format version, or is damaged ("checkpoint ... is damaged: ...;
        delete it or run with --overwrite").
    """
    path = Path(path)
    check_regular_file(path, "checkpoint",
                       hint="run without --resume first, or give the path of a checkpoint.npz "
                            "written by adjointdoc")
    try:
        _check_members(path)
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(str(data.pop("meta")[()]))
        control = data.pop("control")
    except _Damaged as e:
        raise _damaged(path, str(e)) from None
    except Exception as e:  # zipfile, ValueError, KeyError, JSON errors on a foreign file
        raise ValidationError(
            f"{str(path)!r} is not a readable adjointdoc checkpoint ({type(e).__name__}: {e}); "
            f"delete it and start the run again without --resume"
        ) from e
    arrays = {k[len("state_"):]: v for k, v in data.items() if k.startswith("state_")}
    try:
        return _checked(path, meta, control, arrays)
    except _Damaged as e:
        raise _damaged(path, str(e)) from None


def check_resumable(ck: Checkpoint, *, maxiter: int | None = None, method: str | None = None,
                    path: str | os.PathLike = "checkpoint") -> Checkpoint:
    """Check that ``ck`` holds what a resumed run reads from it; return it.

    On top of the checks of :func:`load_checkpoint`: the history has the lists
    ``objective``, ``residual`` and ``step`` with exactly ``iteration + 1``
    entries (iterations 0..iteration), J is the last objective of the history,
    ``0 <= iteration <= maxiter``, the control is of shape (K, 2, ny, nx), and the
    state holds what the method needs (:data:`NEEDED_STATE`).

    Parameters
    ----------
    ck : Checkpoint
        As read by :func:`load_checkpoint`.
    maxiter : int, optional
        The iteration budget of the resumed run (per grid level).
    method : str, optional
        The optimiser that will resume it; must be the one that wrote it.
    path : path
        Names the checkpoint in the messages.

    Raises
    ------
    ValidationError
        "checkpoint ... is damaged: ...; delete it or run with --overwrite", or, for
        another method or an iteration beyond ``maxiter``, what to change instead.
    """
    it, h = ck.iteration, ck.history
    if method is not None and ck.method != method:
        raise ValidationError(
            f"checkpoint {str(path)!r} was written by {ck.method!r}, not {method!r}; resume "
            f"with --method {ck.method}, or start again with --overwrite"
        )
    if ck.control.ndim != 4 or ck.control.shape[1] != 2:
        raise _damaged(path, f"the control has shape {tuple(ck.control.shape)}, not "
                             f"(K, 2, ny, nx)")
    for k in ("objective", "residual", "step"):
        if k not in h:
            raise _damaged(path, f"its history lacks {k!r}")
        if len(h[k]) != it + 1:
            raise _damaged(path, f"history {k!r} has {len(h[k])} entries, but iteration {it} "
                                 f"needs {it + 1} (iterations 0..{it})")
    last = h["objective"][-1]
    if not abs(last - ck.J) <= 1e-8 * max(1.0, abs(ck.J)):
        raise _damaged(path, f"J = {ck.J!r}, but the history's last objective is {last!r}")
    needed = [k for k in NEEDED_STATE.get(ck.method, ()) if k not in ck.state]
    if needed:
        raise _damaged(path, f"the state of {ck.method} lacks {needed}")
    # last: an iteration that contradicts the history is damage, not a budget to raise
    if maxiter is not None and it > maxiter:
        raise ValidationError(
            f"checkpoint {str(path)!r} is at iteration {it}, beyond --maxiter {maxiter}; "
            f"resume with --maxiter {it} or more, or start again with --overwrite"
        )
    return ck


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
