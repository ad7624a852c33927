"""Parameter studies: study files, one Dask task per case, one merged Dataset.

A study is a base :class:`~adjointdoc.scenario.Scenario`, a sweep (the full
product of lists of values of some scenario keys) and a list of methods. Every
(sweep point, method) pair is one *case*, solved by :func:`run_case` as one
``dask.distributed`` task. The results merge into an xarray Dataset with one
dimension per swept key plus ``case`` (the method of each case, as in the rows
of Table I), written atomically as NetCDF. The last dimension is not called
``method`` because ``ds.sel(method=...)`` is xarray's own option of ``sel``;
``ds.sel(case="uniform")`` selects the uniform cases.

Study file (TOML)::

    name = "pt_vs_n"                      # default: the file's stem
    scenario_file = "base.toml"           # optional, relative to the study file
    methods = ["doc_adjoint", "uniform", "random"]
    maxiter = 20                          # optimiser iterations of every method
    quick = true                          # start from Scenario.quick() resolution
    output = "study_output/pt_vs_n"       # relative to the working directory

    [scenario]                            # optional, applied over scenario_file
    horizon_hours = 6.0

    [sweep]                               # one dimension per key, full product
    n_agents = [10, 20, 50]

    [variants.turning]                    # optional: one more dimension, "variant",
    heading_turn_deg_per_hour = 15.0      # whose entries set several keys at once

    [calibrate]                           # optional: per sweep point, set key so that
    key = "speed_max_kmh"                 # the uniform baseline scores this P_t
    uniform = 0.2978

Resuming. Each finished case is written atomically to
``OUTPUT/cases/<key>.json``, where the key hashes everything the result depends
on (the full scenario, the method, ``maxiter``, ``quick``). A rerun loads those
files and submits only the missing cases, so an interrupted study continues
where it stopped, and a changed base scenario never reuses a stale case.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import math
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from adjointdoc._version import __version__
from adjointdoc.errors import AdjointdocError, ConfigError, ValidationError, did_you_mean
from adjointdoc.methods import METHODS, Budget, Case, get_method
from adjointdoc.scenario import Scenario, read_toml

__all__ = [
    "METHODS",
    "Study",
    "StudyError",
    "load_study",
    "case_key",
    "run_case",
    "run_study",
    "run_study_file",
    "check_study",
    "check_scheduler_address",
    "summary_table",
]


_STUDY_KEYS = ("name", "scenario_file", "scenario", "sweep", "variants", "calibrate", "methods",
               "maxiter", "output", "quick")

# Retries of a case whose task raised or whose worker died; the scheduler also
# reschedules the tasks of a lost worker on its own (distributed's allowed-failures).
#: studies with at least this many cases also get a Zarr copy of the merged result
ZARR_MIN_CASES = 1000
#: sweeps of at most this many points are checked point by point when loaded; larger
#: ones after the resource check, so that an oversized study is refused at once
VALIDATE_AT_LOAD = 100_000
_RETRIES = 2


class StudyError(AdjointdocError, RuntimeError):
    """Some cases of a study failed; the finished ones are kept on disk."""


# ==================================================================== study
@dataclass(frozen=True)
class Study:
    """A validated parameter study.

    Parameters
    ----------
    name : str
        Label, stored in the Dataset attributes and used for the NetCDF name.
    base : Scenario
        The scenario every case starts from.
    sweep : dict of str to tuple
        Scenario key -> values, in file order; one dimension per key, and the
        cases are the full product.
    variants : dict of str to dict
        Optional: name -> scenario overrides; one more dimension, ``variant``,
        after the swept keys (for changes that set several keys together).
    calibrate : dict, optional
        ``{"key": KEY, "uniform": P}``: every sweep point's scenario gets the value
        of the float key KEY (e.g. ``speed_max_kmh``) at which the uniform baseline
        scores P (:func:`adjointdoc.baselines.calibrate`), so that every point of
        the study is compared at the same baseline.
    methods : tuple of str
        Among the registered methods, :data:`adjointdoc.methods.METHODS`.
    maxiter : int
        Iterations of the optimising methods (``doc_adjoint``, ``doc_mixture``,
        ``static_optimum``); ignored by the baselines.
    output : str
        Output folder.
    quick : bool
        Whether ``base`` was built from :meth:`Scenario.quick`.
    limits : adjointdoc.resources.Limits, optional
        Memory and work bounds (default: the machine's); the number of cases is
        checked against them before the sweep's points are built.

    Raises
    ------
    ConfigError
        On an unknown method or scenario key, a wrong type, an empty or
        repeated sweep list, or a sweep point that makes an invalid scenario
        (sweeps of more than :data:`VALIDATE_AT_LOAD` points are checked point by
        point in :func:`run_study`, after the resource check).
    ResourceError
        If the study has more cases than its records or their scheduling can
        afford under ``limits``.
    """

    name: str
    base: Scenario
    sweep: dict = field(default_factory=dict)
    variants: dict = field(default_factory=dict)
    calibrate: dict | None = None
    methods: tuple = ("uniform", "random", "doc_adjoint")
    maxiter: int = 30
    output: str = "study_output/study"
    quick: bool = False
    limits: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"study key name={self.name!r} must be a non-empty string")
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", self.name) or ".." in self.name:
            # the name becomes OUT/<name>.nc: it must not leave the output folder
            raise ConfigError(
                f"study key name={self.name!r} must be a plain file name (letters, digits, "
                f"'_', '-', '.', no '/' or '..'); use e.g. name = \"pt_vs_n\""
            )
        if not isinstance(self.base, Scenario):
            raise ConfigError(f"study base must be a Scenario, got {type(self.base).__name__}")
        methods = _check_methods(self.methods)
        object.__setattr__(self, "methods", methods)
        if isinstance(self.maxiter, bool) or not isinstance(self.maxiter, int) \
                or self.maxiter < 1:
            raise ConfigError(
                f"study key maxiter={self.maxiter!r} must be an integer >= 1 (allowed: 1 <= "
                f"maxiter); use e.g. maxiter = 30"
            )
        if not isinstance(self.output, str) or not self.output:
            raise ConfigError(
                f"study key output={self.output!r} must be a folder name (a non-empty string)"
            )
        if not isinstance(self.quick, bool):
            raise ConfigError(f"study key quick={self.quick!r} must be true or false")
        sweep = _check_values(self.sweep, self.base)
        object.__setattr__(self, "sweep", sweep)
        object.__setattr__(self, "variants", _check_variants(self.variants, self.base))
        object.__setattr__(self, "calibrate", _check_calibrate(self.calibrate, self.base))
        _check_size(self)
        checked = math.prod(len(v) for v in sweep.values()) <= VALIDATE_AT_LOAD
        if checked:
            _check_points(sweep, self.base, self.variants)
        object.__setattr__(self, "_points_checked", checked)

    # --------------------------------------------------------------- cases
    @property
    def dims(self) -> tuple[str, ...]:
        """Swept keys in file order, then ``variant`` if any (the dimensions before ``case``)."""
        return tuple(self.sweep) + (("variant",) if self.variants else ())

    @property
    def shape(self) -> tuple[int, ...]:
        """Number of values per swept key (and variants), then the number of methods."""
        variants = (len(self.variants),) if self.variants else ()
        return tuple(len(v) for v in self.sweep.values()) + variants + (len(self.methods),)

    @property
    def n_cases(self) -> int:
        return math.prod(self.shape)

    def points(self) -> list[tuple[tuple[int, ...], dict[str, Any]]]:
        """Every sweep point as (index tuple, {key: value}), C order.

        With variants, the point also holds ``"variant": name``.
        """
        values = {**self.sweep, **({"variant": tuple(self.variants)} if self.variants else {})}
        keys = self.dims
        ranges = [range(len(values[k])) for k in keys]
        return [(idx, {k: values[k][i] for k, i in zip(keys, idx, strict=True)})
                for idx in itertools.product(*ranges)]

    def point_scenario(self, point: dict[str, Any]) -> dict[str, Any]:
        """The scenario (plain data) of a sweep point, variant overrides applied, uncalibrated."""
        sc = {**self.base.to_dict(), **{k: v for k, v in point.items() if k != "variant"}}
        if "variant" in point:
            sc.update(self.variants[point["variant"]])
        return sc

    def validate_points(self) -> None:
        """Check every sweep point (done at load time for sweeps up to VALIDATE_AT_LOAD)."""
        if not self._points_checked:
            _check_points(self.sweep, self.base, self.variants)
            object.__setattr__(self, "_points_checked", True)

    def sweep_text(self) -> str:
        """The sweep for messages: ``"n_agents (3 values) x gamma (2 values) x 2 methods"``."""
        parts = [f"{k} ({len(v)} values)" for k, v in self.sweep.items()]
        if self.variants:
            parts.append(f"variant ({len(self.variants)} values)")
        n = len(self.methods)
        return " x ".join([*parts, f"{n} method{'s' if n > 1 else ''}"])

    def cases(self) -> list[dict[str, Any]]:
        """Every case as plain data: ``index``, ``point``, ``scenario`` (dict), ``method``, ``key``.

        ``index`` runs over the swept dimensions and then ``case`` (the methods).
        """
        self.validate_points()
        out = []
        for idx, point in self.points():
            # the swept values are coerced and the points validated: a merge is the replace
            sc = self.point_scenario(point)
            if self.calibrate:
                from adjointdoc.baselines import calibrate

                key = self.calibrate["key"]
                cal, _ = calibrate(Scenario.from_dict(sc), self.calibrate["uniform"], key)
                sc[key] = round(getattr(cal, key), 6)
            for m_i, method in enumerate(self.methods):
                out.append({"index": (*idx, m_i), "point": point, "scenario": sc,
                            "method": method, "key": case_key(sc, method, self.maxiter,
                                                              self.quick)})
        return out

    def to_dict(self) -> dict[str, Any]:
        """Plain data (the base scenario in full), for the Dataset attributes."""
        return {"name": self.name, "scenario": self.base.to_dict(),
                "sweep": {k: list(v) for k, v in self.sweep.items()},
                "variants": {k: dict(v) for k, v in self.variants.items()},
                "calibrate": self.calibrate, "methods": list(self.methods),
                "maxiter": self.maxiter, "output": self.output, "quick": self.quick}

    # -------------------------------------------------------- constructors
    @classmethod
    def from_dict(cls, d: dict[str, Any], *, root: str | Path = ".",
                  default_name: str = "study",
                  overrides: list[str] | tuple[str, ...] = (), limits: Any = None) -> Study:
        """Validate a parsed study file.

        Parameters
        ----------
        d : dict
            The TOML tables (see the module docstring for the keys).
        root : path
            Folder that a relative ``scenario_file`` is resolved against.
        default_name : str
            Name when ``d`` has none (the file's stem).
        overrides : list of str
            ``key=value`` scenario overrides applied to the base scenario (the
            sweep still sets the swept keys).
        limits : adjointdoc.resources.Limits, optional
        """
        if not isinstance(d, dict):
            raise ConfigError(f"a study must be a TOML table, got {type(d).__name__}")
        for key in d:
            if key not in _STUDY_KEYS:
                extra = did_you_mean(key, _STUDY_KEYS, sentence=True)
                raise ConfigError(
                    f"unknown study key {key!r}.{extra} Allowed keys: {', '.join(_STUDY_KEYS)}"
                )
        quick = d.get("quick", False)
        if not isinstance(quick, bool):
            raise ConfigError(f"study key quick={quick!r} must be true or false")
        table: dict[str, Any] = {}
        sfile = d.get("scenario_file")
        if sfile is not None:
            if not isinstance(sfile, str):
                raise ConfigError(
                    f"study key scenario_file={sfile!r} must be a path string (relative to "
                    f"the study file)"
                )
            p = Path(sfile) if Path(sfile).is_absolute() else Path(root) / sfile
            if not p.exists():
                raise ConfigError(
                    f"study key scenario_file={sfile!r}: {str(p)!r} does not exist; give a "
                    f"path relative to the study file"
                )
            table.update(read_toml(p, "scenario file"))
        inline = d.get("scenario", {})
        if not isinstance(inline, dict):
            raise ConfigError(
                f"study key scenario={inline!r} must be a table ([scenario] with scenario keys)"
            )
        table.update(inline)
        base = _base_scenario(table, quick)
        if overrides:
            base = base.with_overrides(list(overrides))
        sweep = d.get("sweep", {})
        if not isinstance(sweep, dict):
            raise ConfigError(
                f"study key sweep={sweep!r} must be a table ([sweep] mapping scenario keys to "
                f"lists of values)"
            )
        return cls(name=d.get("name", default_name), base=base, sweep=sweep,
                   variants=d.get("variants", {}), calibrate=d.get("calibrate"),
                   methods=d.get("methods", cls.methods), maxiter=d.get("maxiter", cls.maxiter),
                   output=d.get("output", f"study_output/{d.get('name', default_name)}"),
                   quick=quick, limits=limits)

    @classmethod
    def from_toml(cls, path: str | Path,
                  overrides: list[str] | tuple[str, ...] = ()) -> Study:
        """Read and validate a study file (see :meth:`from_dict`)."""
        return load_study(path, overrides)


def load_study(path: str | Path, overrides: list[str] | tuple[str, ...] = (),
               limits: Any = None) -> Study:
    """Read a study TOML file.

    Raises
    ------
    ConfigError
        If the file is missing, is not TOML, or fails validation.
    """
    p = Path(path)
    try:
        missing = not p.exists()
    except OSError:  # e.g. a name too long: read_toml says so
        missing = False
    if missing:
        raise ConfigError(f"study file {str(p)!r} does not exist; give the path of a .toml file")
    d = read_toml(p, "study file")
    return Study.from_dict(d, root=p.parent, default_name=p.stem, overrides=overrides,
                           limits=limits)


def _base_scenario(table: dict[str, Any], quick: bool) -> Scenario:
    # from_dict first, so that unknown keys and wrong types get the ConfigError
    # wording even when quick defaults are layered underneath.
    sc = Scenario.from_dict(table)
    if not quick:
        return sc
    full, small = Scenario().to_dict(), Scenario.quick().to_dict()
    reduced = {k: v for k, v in small.items() if v != full[k]}
    return Scenario.from_dict({**reduced, **table})


def _check_methods(methods: Any) -> tuple[str, ...]:
    if isinstance(methods, str) or not isinstance(methods, list | tuple) or not methods:
        raise ConfigError(
            f"study key methods={methods!r} must be a non-empty list; allowed entries: "
            f"{list(METHODS)}"
        )
    for m in methods:
        if m not in METHODS:
            extra = did_you_mean(m, list(METHODS))
            raise ConfigError(f"study key methods: {m!r} is not one of {list(METHODS)}{extra}")
    if len(set(methods)) != len(methods):
        raise ConfigError(f"study key methods={list(methods)!r} lists a method twice")
    return tuple(methods)


def _check_values(sweep: Any, base: Scenario) -> dict[str, tuple]:
    """Each swept key and value on its own, coerced to the key's type."""
    if not isinstance(sweep, dict):
        raise ConfigError(f"study key sweep={sweep!r} must map scenario keys to lists")
    allowed = list(base.to_dict())
    out: dict[str, tuple] = {}
    for key, values in sweep.items():
        if key not in allowed:
            extra = did_you_mean(key, allowed, sentence=True)
            raise ConfigError(
                f"sweep key {key!r} is not a scenario key.{extra} Allowed keys: "
                f"{', '.join(allowed)}"
            )
        if isinstance(values, str) or not isinstance(values, list | tuple) or not values:
            raise ConfigError(
                f"sweep key {key}={values!r} must be a non-empty list of values, e.g. "
                f"{key} = [{getattr(base, key)!r}]"
            )
        want = type(getattr(base, key))
        clean = []
        for v in values:
            try:
                # The dataclass coerces and range-checks a single change cheaply.
                clean.append(getattr(Scenario.from_dict({key: v}), key))
            except ConfigError as e:
                raise ConfigError(f"sweep key {key}: {e}") from None
            except ValidationError:
                # Out of range only in combination with the base; checked below.
                if want is float and isinstance(v, int) and not isinstance(v, bool):
                    v = float(v)
                clean.append(v)
        if len(set(clean)) != len(clean):
            raise ConfigError(
                f"sweep key {key}={list(values)!r} repeats a value; each value is one "
                f"coordinate of the study Dataset, so list it once"
            )
        out[key] = tuple(clean)
    return out


def _check_variants(variants: Any, base: Scenario) -> dict[str, dict[str, Any]]:
    """Each variant is a name and a table of scenario overrides that make a valid scenario."""
    if not isinstance(variants, dict):
        raise ConfigError(
            f"study key variants={variants!r} must be a table of tables ([variants.NAME] "
            f"with scenario keys)"
        )
    out = {}
    for name, over in variants.items():
        if not isinstance(over, dict):
            raise ConfigError(
                f"variant {name!r} must be a table of scenario keys ([variants.{name}]), "
                f"got {over!r}"
            )
        try:
            sc = base.replace(**over) if over else base
        except (ConfigError, ValidationError) as e:
            raise ConfigError(f"variant {name!r}: {e}") from None
        out[str(name)] = {k: getattr(sc, k) for k in over}
    return out


def _check_calibrate(cal: Any, base: Scenario) -> dict[str, Any] | None:
    if cal is None:
        return None
    if not isinstance(cal, dict) or set(cal) != {"key", "uniform"}:
        raise ConfigError(
            f"study key calibrate={cal!r} must be a table with exactly 'key' and 'uniform', "
            f'e.g. [calibrate] key = "speed_max_kmh", uniform = 0.2978'
        )
    key, target = cal["key"], cal["uniform"]
    if key not in base.to_dict() or not isinstance(getattr(base, key), float):
        raise ConfigError(f"calibrate key {key!r} must be a float scenario key "
                          f"(e.g. speed_max_kmh)")
    if isinstance(target, bool) or not isinstance(target, int | float) or not 0 < target < 1:
        raise ConfigError(f"calibrate uniform={target!r} must be a P_t in (0, 1), e.g. 0.2978")
    return {"key": key, "uniform": float(target)}


def _check_points(sweep: dict[str, tuple], base: Scenario,
                  variants: dict | None = None) -> None:
    """Every sweep point (with every variant) makes a valid scenario."""
    keys = list(sweep)
    for combo in itertools.product(*sweep.values()):
        for name, over in (variants or {None: {}}).items():
            point = dict(zip(keys, combo, strict=True))
            try:
                base.replace(**point, **over)
            except ValidationError as e:
                where = f"sweep point {point}" + (f" with variant {name!r}" if name else "")
                raise ConfigError(f"{where} gives an invalid scenario: {e}") from None


def _check_size(study: Study) -> None:
    """The study's records and their scheduling fit the limits (before any point is built)."""
    from adjointdoc import resources
    from adjointdoc.errors import ResourceError

    limits = study.limits or resources.Limits.default()
    n = study.n_cases
    memory = n * resources.BYTES_PER_CASE
    work = n * resources.NS_TASK
    if memory > limits.memory_bytes or work > limits.work:
        what = (f"records of about {memory / resources.GB:.3g} GB, above the memory limit of "
                f"{limits.memory_bytes / resources.GB:.3g} GB ({limits.memory_source})"
                if memory > limits.memory_bytes else
                f"a scheduling overhead of about {work:.3g} operations alone, above the work "
                f"limit of {limits.work:.3g}")
        option = "--max-memory-gb" if memory > limits.memory_bytes else "--max-work"
        raise ResourceError(
            f"the study has {n} cases (sweep: {study.sweep_text()}), with {what}; shorten "
            f"the sweep or split it into several studies, or raise the limit with {option}"
        )


# ==================================================================== cases
def case_key(scenario: dict[str, Any], method: str, maxiter: int, quick: bool) -> str:
    """Content hash of one case: 20 hex digits of SHA-256 of its inputs.

    The key covers the full scenario, so two studies that share a case (and a
    case folder) share its result, and a changed scenario never matches.
    """
    blob = json.dumps({"scenario": scenario, "method": method, "maxiter": int(maxiter),
                       "quick": bool(quick), "version": 1}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def run_case(scenario: dict[str, Any], method: str, maxiter: int = 30) -> dict[str, Any]:
    """Solve one case; a pure function of plain data (the Dask task).

    Parameters
    ----------
    scenario : dict
        :meth:`Scenario.to_dict` of the case.
    method : str
        A registered method (:data:`adjointdoc.methods.METHODS`).
    maxiter : int
        Iterations of the optimising methods (:meth:`Budget.for_study`).

    Returns
    -------
    dict
        ``P_t`` (float), ``iterations`` (int), ``seconds`` (float, wall time of
        the case including the target model), ``status`` (str).

    Notes
    -----
    P_t is the method's :attr:`~adjointdoc.methods.MethodResult.P_t`: the
    analytic P_t of the density series it produced, with the scenario's
    detection form.
    """
    # lazy: the target model loads Numba; loading, checking and planning a study stay light
    from adjointdoc.detection import TargetModel

    t0 = time.perf_counter()
    solve = get_method(method)
    sc = Scenario.from_dict(scenario)
    res = solve(Case(sc, TargetModel.from_scenario(sc), Budget.for_study(maxiter)))
    return {"P_t": float(res.P_t), "iterations": int(res.iterations),
            "seconds": time.perf_counter() - t0, "status": str(res.status)}


# =================================================================== runner
def _machine_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _case_dir(out: Path) -> Path:
    d = out / "cases"
    d.mkdir(parents=True, exist_ok=True)
    return d


def _load_case(path: Path) -> dict[str, Any] | None:
    """A finished case file, or None if absent or unreadable (then it is rerun)."""
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    need = ("P_t", "iterations", "seconds", "status")
    return rec if isinstance(rec, dict) and all(k in rec for k in need) else None


def run_study(study: Study, scheduler: str | None = None, workers: int | None = None,
              out: str | Path | None = None, *, progress: bool = True,
              client: Any = None, limits: Any = None, plan: Any = None) -> Any:
    """Run every case of a study on Dask and merge the results.

    Parameters
    ----------
    study : Study
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``). Default: an
        embedded ``LocalCluster``.
    workers : int, optional
        Worker processes of the embedded cluster (one thread each); default
        the cores available, capped at the number of cases to run.
    out : path, optional
        Output folder; default ``study.output``.
    progress : bool
        Show a tqdm bar over the cases (on stderr).
    client : distributed.Client, optional
        Use this client instead (tests, notebooks); it is not closed.
    limits : adjointdoc.resources.Limits, optional
        Memory and work bounds; default ``study.limits`` or the machine's.
    plan : callable, optional
        ``plan(line)`` receives the plan (cases, estimated time and memory) before
        any case starts; the command line prints it.

    Returns
    -------
    xarray.Dataset
        Variables ``P_t`` (float), ``iterations`` (int, -1 if the case failed),
        ``seconds`` (float) and ``status`` (str), each on ``(*study.dims,
        "case")``; coordinates the swept values and, on ``case``, the methods. Written to
        ``OUT/<name>.nc``; ``attrs["n_computed"]`` counts the cases solved in
        this call (the others came from ``OUT/cases``).

    Raises
    ------
    ResourceError
        Before anything runs, if the study needs more memory or work than
        ``limits`` (see :func:`check_study`).
    StudyError
        After writing the Dataset (failed cases as NaN), if some case failed on
        every retry; rerunning retries those cases only.
    """
    from adjointdoc import resources
    from adjointdoc.atomic import atomic_write_text
    from adjointdoc.locking import check_owner, prepare_folder

    if scheduler is not None and workers is not None:
        raise ConfigError("give either scheduler (an existing cluster) or workers, not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ConfigError(f"workers={workers!r} must be an integer >= 1")
    if scheduler is not None:
        check_scheduler_address(scheduler)
    limits = limits or study.limits or resources.Limits.default()
    local = scheduler is None and client is None
    n_workers = (workers or _machine_workers()) if local else 1
    # every case, grouped by what it costs: fast however long the sweep
    check_study(study, _cost_groups(study), n_workers, limits, local=local)
    study.validate_points()
    out = prepare_folder(study.output if out is None else out,
                         "--out" if out is not None else "study key output")
    check_owner(out, "study", overwrite=False)
    cdir = _case_dir(out)
    cases = study.cases()
    results: dict[str, dict[str, Any]] = {}
    todo = []
    for c in cases:
        if c["key"] in results:
            continue
        rec = _load_case(cdir / f"{c['key']}.json")
        if rec is None:
            todo.append(c)
            results[c["key"]] = {}
        else:
            results[c["key"]] = rec
    todo_keys = {c["key"]: c for c in todo}
    if plan is not None:
        plan(_plan_line(study, todo_keys.values(), len(cases), n_workers, local, cdir))
    failures: dict[str, str] = {}
    if todo_keys:
        failures = _compute(list(todo_keys.values()), results, cdir, study, scheduler,
                            workers, client, progress, len(cases), atomic_write_text)
    ds = _merge(study, cases, results)
    ds.attrs["n_computed"] = len(todo_keys) - len(failures)
    ds.attrs["n_failed"] = len(failures)
    from adjointdoc.io import write_netcdf

    path = write_netcdf(ds, out / f"{study.name}.nc")
    ds.attrs["path"] = str(path)
    if len(cases) >= ZARR_MIN_CASES:
        zpath = _write_zarr(ds, out / f"{study.name}.zarr")
        if zpath is not None:
            ds.attrs["zarr_path"] = str(zpath)
    if failures:
        lines = "; ".join(f"{k}: {v}" for k, v in list(failures.items())[:3])
        raise StudyError(
            f"{len(failures)} of {len(todo_keys)} cases failed after {_RETRIES} retries "
            f"({lines}); the others are saved in {cdir}, rerun the study to retry the failed ones"
        )
    return ds


def check_scheduler_address(address: Any) -> str:
    """A Dask scheduler address ``[PROTOCOL://]HOST[:PORT]``, or a :class:`ConfigError`."""
    m = re.fullmatch(r"(?:(tcp|tls|ucx|inproc|ws|wss)://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+)"
                     r"(?::(\d{1,5}))?", address) if isinstance(address, str) else None
    if isinstance(address, str) and re.fullmatch(r"inproc://\S+", address):
        return address  # an in-process cluster (tests, notebooks)
    if m is None or (m.group(3) is not None and not 1 <= int(m.group(3)) <= 65535):
        raise ConfigError(
            f"--scheduler {address!r} is not a Dask scheduler address; give it as "
            f"tcp://HOST:PORT (e.g. tcp://10.0.0.5:8786, printed by 'dask scheduler')"
        )
    return address


def _cost_groups(study: Study):
    """``(scenario, method, count, point)`` over the sweep points that differ in cost.

    Swept keys outside :data:`adjointdoc.resources.COST_KEYS` do not change what a
    case costs, so the product runs over the costly keys only and each group
    stands for the cases that share them.
    """
    from adjointdoc.resources import COST_KEYS

    costly = [k for k in study.sweep if k in COST_KEYS]
    count = math.prod(len(v) for k, v in study.sweep.items() if k not in COST_KEYS)
    base = study.base.to_dict()
    for variant in study.variants.values() if study.variants else ({},):
        for combo in itertools.product(*(study.sweep[k] for k in costly)):
            point = dict(zip(costly, combo, strict=True))
            for method in study.methods:
                yield {**base, **point, **variant}, method, count, point


def check_study(study: Study, groups, workers: int, limits: Any, *, local: bool = True):
    """Refuse a study whose cases or bookkeeping exceed ``limits``; return its estimate.

    Raises
    ------
    ResourceError
        Naming the case (and its key) that is too large alone, or the sweep and the
        option (``--workers``, ``--max-memory-gb``, ``--max-work``) otherwise.
    """
    from adjointdoc import resources
    from adjointdoc.errors import ResourceError

    est = resources.estimate_study(groups, study.n_cases, study.maxiter, workers, local=local,
                                   sweep_text=study.sweep_text())
    for worst in (est.worst_memory, est.worst_work):
        if not worst:
            continue
        e, sc = worst
        point = sc["point"]
        sc = {k: v for k, v in sc.items() if k != "point"}
        try:  # a case too large on its own: name it and its key
            resources.check(e, limits, scenario=sc,
                            estimate_of=lambda d, o, m=point["method"]:
                            resources.estimate_case(d, m, (o or {}).get("maxiter",
                                                                        study.maxiter)),
                            options={"maxiter": (study.maxiter, 30)})
        except ResourceError as err:
            raise ResourceError(f"study case {point}: {err}") from None
    G = resources.GB
    mem, limit = est.estimate.memory_bytes, limits.memory_bytes
    if mem > limit:
        per = est.worst_memory[0].memory_bytes + resources.WORKER_BYTES
        fit = int(max(0.0, limit - study.n_cases * resources.BYTES_PER_CASE) // per)
        raise ResourceError(
            f"the study would need about {mem / G:.3g} GB of memory ({est.workers} workers at "
            f"once, each up to {per / G:.3g} GB, and the records of {study.n_cases} cases), "
            f"above the limit of {limit / G:.3g} GB ({limits.memory_source}); use --workers "
            f"{max(1, fit)}, shorten the sweep, or raise the limit with --max-memory-gb "
            f"{mem / G * 1.1:.3g}"
        )
    ops = est.estimate.operations
    if ops > limits.work:
        raise ResourceError(
            f"the study's {est.n_todo} cases (sweep: {study.sweep_text()}; maxiter="
            f"{study.maxiter}) would take about {ops:.3g} operations "
            f"({resources.describe_seconds(est.seconds)} on {est.workers} workers), above the "
            f"work limit of {limits.work:.3g}; shorten the sweep or lower maxiter, or raise "
            f"the limit with --max-work {ops * 1.1:.2g}"
        )
    return est


def _plan_line(study: Study, todo, n_cases: int, workers: int, local: bool,
               cdir: Path) -> str:
    from adjointdoc import resources

    todo = list(todo)
    groups = ((c["scenario"], c["method"], 1, c["point"]) for c in todo)
    est = resources.estimate_study(groups, n_cases, study.maxiter, workers, local=local)
    w = est.workers
    where = f"on {w} local worker{'s' if w > 1 else ''}" if local \
        else "on the cluster (time for one core)"
    secs = est.seconds if local else est.estimate.seconds
    peak = (f"; peak memory about {est.worst_memory[0].memory_bytes / resources.GB:.3g} GB "
            f"per case" if est.worst_memory else "")
    return (f"study {study.name}: {n_cases} cases ({study.sweep_text()}), "
            f"{n_cases - len(todo)} already in {cdir}, {len(todo)} to compute {where}: about "
            f"{est.estimate.operations:.3g} operations, {resources.describe_seconds(secs)}"
            f"{peak}")


def _write_zarr(ds, path: Path) -> Path | None:
    """Write a Zarr copy of a large study, atomically (a temporary store, then rename).

    Returns None, with a warning, when the optional ``zarr`` package is missing
    (``pip install adjointdoc[zarr]``): the NetCDF file is always written.
    """
    import shutil
    import tempfile
    import warnings

    try:
        import zarr  # noqa: F401
    except ImportError:
        warnings.warn(f"the study has >= {ZARR_MIN_CASES} cases but zarr is not installed; "
                      f"wrote NetCDF only (pip install adjointdoc[zarr] for a Zarr copy)",
                      stacklevel=3)
        return None
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        store = tmp / "store.zarr"
        ds.drop_attrs().assign_attrs(
            {k: v for k, v in ds.attrs.items() if k not in ("path", "zarr_path")}
        ).to_zarr(store, mode="w", zarr_format=2, consolidated=True)  # v2: portable strings
        old = None
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            if old.exists():
                shutil.rmtree(old)
            os.replace(path, old)
        os.replace(store, path)
        if old is not None:
            shutil.rmtree(old)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path


def _compute(todo, results, cdir, study, scheduler, workers, client, progress, n_total,
             write_text) -> dict[str, str]:
    """Submit the missing cases, write each case file as it finishes."""
    from distributed import Client, LocalCluster, as_completed
    from tqdm.auto import tqdm

    cluster = None
    own_client = client is None
    if client is None:
        if scheduler is not None:
            try:
                client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError) as e:
                raise ConfigError(
                    f"cannot connect to the Dask scheduler {scheduler!r} ({e}); start one with "
                    f"'dask scheduler' and 'dask worker ADDRESS', or drop --scheduler to run "
                    f"on this machine"
                ) from None
        else:
            n = min(workers or _machine_workers(), len(todo))
            # One thread per worker process, and single-threaded kernels inside it
            # (NUMBA_NUM_THREADS=1 in the workers' environment): the cases are the
            # parallelism, and processes sidestep the GIL.
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR,
                                   env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
            client = Client(cluster)
    failures: dict[str, str] = {}
    try:
        futures = {}
        for c in todo:
            f = client.submit(run_case, c["scenario"], c["method"], study.maxiter,
                              key=f"adjointdoc-case-{c['key']}", retries=_RETRIES, pure=False)
            futures[f] = c
        bar = tqdm(total=n_total, initial=n_total - len(todo), desc=study.name, unit="case",
                   disable=not progress)
        try:
            for fut in as_completed(futures):
                c = futures[fut]
                try:
                    rec = fut.result()
                except Exception as e:  # the task's own error, after the retries
                    failures[c["key"]] = f"{c['method']} at {c['point']}: {type(e).__name__}: {e}"
                    bar.update(1)
                    continue
                rec = {**rec, "method": c["method"], "point": c["point"],
                       "scenario": c["scenario"], "maxiter": study.maxiter,
                       "quick": study.quick, "adjointdoc_version": __version__}
                write_text(cdir / f"{c['key']}.json", json.dumps(rec, indent=1))
                results[c["key"]] = rec
                bar.update(1)
        finally:
            bar.close()
    finally:
        if own_client:
            client.close()
        if cluster is not None:
            cluster.close()
    return failures


#: UDUNITS units of scenario keys, by the unit their name ends with
_SUFFIX_UNITS = (("_kmh", "km h-1"), ("_km", "km"), ("_hours", "h"), ("_minutes", "min"),
                 ("_seconds", "s"))
_KEY_UNITS = {"Lx": "km", "Ly": "km",
              # eps weighs (eps/2) int phi |u|^2 dt against the dimensionless P_t
              "control_effort": "h km-2"}


def _key_units(key: str, values) -> dict[str, str]:
    """CF unit attributes of a swept scenario key's coordinate (none for strings)."""
    if np.asarray(values).dtype.kind not in "fiub":
        return {}
    if key in _KEY_UNITS:
        return {"units": _KEY_UNITS[key]}
    for suffix, units in _SUFFIX_UNITS:
        if key.endswith(suffix):
            return {"units": units}
    if key == "heading_drift_rad_per_sqrt_hour":
        return {"units": "1", "comment": "rad h-1/2, which UDUNITS cannot spell (half power)"}
    return {"units": "1"}  # counts (n_agents, gamma, nx, ...) and pure numbers


def _merge(study: Study, cases: list[dict[str, Any]], results: dict[str, dict[str, Any]]):
    import xarray as xr

    from adjointdoc.io import json_attr

    shape = study.shape
    P = np.full(shape, np.nan)
    it = np.full(shape, -1, dtype=np.int64)
    sec = np.full(shape, np.nan)
    status = np.full(shape, "failed", dtype=object)
    for c in cases:
        rec = results.get(c["key"]) or {}
        if rec:
            idx = c["index"]
            P[idx], it[idx], sec[idx] = rec["P_t"], rec["iterations"], rec["seconds"]
            status[idx] = rec["status"]
    dims = (*study.dims, "case")
    coords: dict[str, Any] = {k: (k, np.asarray(v), {"long_name": f"swept scenario key {k}",
                                                     **_key_units(k, v)})
                              for k, v in study.sweep.items()}
    if study.variants:
        coords["variant"] = ("variant", np.asarray(list(study.variants), dtype=object),
                             {"long_name": "variant of the scenario (study key variants)"})
    coords["case"] = ("case", np.asarray(study.methods, dtype=object),
                      {"long_name": "method of the case (study key methods)"})
    data = {
        "P_t": (dims, P, {"units": "1", "long_name": "track-detection probability"}),
        "iterations": (dims, it, {"units": "1",
                                  "long_name": "optimiser iterations (-1: failed)"}),
        "seconds": (dims, sec, {"units": "s", "long_name": "wall time of the case"}),
        "status": (dims, status.astype(str), {"long_name": "solver status"}),
    }
    if study.calibrate:
        key = study.calibrate["key"]
        cal = np.full(shape[:-1], np.nan)
        for c in cases:
            cal[c["index"][:-1]] = c["scenario"][key]
        data[f"calibrated_{key}"] = (tuple(study.dims), cal, {
            "long_name": f"{key} at which the uniform baseline scores "
                         f"{study.calibrate['uniform']}", **_key_units(key, cal.ravel())})
    attrs = {"title": f"adjointdoc parameter study {study.name}",
             "adjointdoc_version": __version__, "study": json_attr(study.to_dict()),
             "scenario": json_attr(study.base.to_dict()), "name": study.name,
             "n_cases": len(cases)}
    return xr.Dataset(data, coords=coords, attrs=attrs)


def summary_table(ds, max_rows: int = 20) -> str:
    """A short text table of a study result: one row per sweep point, P_t per case.

    Parameters
    ----------
    ds : xarray.Dataset
        A study Dataset (:func:`run_study`, or its NetCDF file read back).
    max_rows : int
        Rows shown; the rest is counted in a last line.

    Returns
    -------
    str
        A header line with the case counts, the column names (the swept keys,
        then the cases), and the rows; ``failed`` marks a case without a result.
    """
    dims = [d for d in ds.P_t.dims if d != "case"]
    cases = [str(c) for c in ds.case.values]
    P = ds.P_t.transpose(*dims, "case").values.reshape(-1, len(cases))
    points = list(itertools.product(*(ds[d].values.tolist() for d in dims))) or [()]
    rows = [[f"{v:g}" if isinstance(v, float) else str(v) for v in point]
            + ["failed" if not np.isfinite(p) else f"{p:.4f}" for p in P[i]]
            for i, point in enumerate(points)]
    head = [*dims, *cases]
    shown = rows[:max_rows]
    width = [max(len(r[j]) for r in [head, *shown]) for j in range(len(head))]
    n = int(ds.attrs.get("n_cases", P.size))
    computed, failed = ds.attrs.get("n_computed"), int(ds.attrs.get("n_failed", 0))
    counts = f"{n} cases" + (f": {computed} computed now, {n - computed - failed} from the "
                             f"case files, {failed} failed" if computed is not None else "")
    lines = [f"P_t of study {ds.attrs.get('name', '')} ({counts})",
             "  ".join(h.rjust(w) for h, w in zip(head, width, strict=True))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, width, strict=True)) for r in shown]
    if len(rows) > len(shown):
        lines.append(f"... {len(rows) - len(shown)} more rows in the NetCDF file")
    return "\n".join(lines)


def run_study_file(path: str | Path, scheduler: str | None = None, workers: int | None = None,
                   out: str | Path | None = None,
                   overrides: list[str] | tuple[str, ...] = (), *, limits: Any = None,
                   plan: Any = None) -> Path:
    """Load a study file, run it (:func:`run_study`) and return the NetCDF path.

    ``overrides`` are ``key=value`` strings applied to the base scenario, as on
    the command line (``adjointdoc study FILE n_agents=100``); ``limits`` and
    ``plan`` are passed to :func:`run_study`.
    """
    study = load_study(path, overrides or (), limits=limits)
    ds = run_study(study, scheduler=scheduler, workers=workers, out=out, limits=limits,
                   plan=plan)
    return Path(ds.attrs["path"])

