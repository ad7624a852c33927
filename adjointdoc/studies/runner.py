"""Running a study: the plan and resource check, the Dask tasks, the case
files of a resumable run and the merged outputs.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import math
import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any

from adjointdoc import resources
from adjointdoc._version import __version__
from adjointdoc.atomic import atomic_write_text
from adjointdoc.errors import AdjointdocError, ConfigError, OutputError, ResourceError
from adjointdoc.io import json_attr, read_netcdf, write_netcdf
from adjointdoc.locking import check_owner, prepare_folder
from adjointdoc.resources import COST_KEYS
from adjointdoc.studies.cases import run_case
from adjointdoc.studies.output import merge_cases
from adjointdoc.studies.study import Study, load_study

__all__ = ["StudyError", "run_study", "run_study_file", "check_study", "check_scheduler_address"]


#: studies with at least this many cases also get a Zarr copy of the merged result
ZARR_MIN_CASES = 1000
# Retries of a case whose task raised or whose worker died; the scheduler also
# reschedules the tasks of a lost worker on its own (distributed's allowed-failures).
_RETRIES = 2


class StudyError(AdjointdocError, RuntimeError):
    """Some cases of a study failed; the finished ones are kept on disk."""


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
              client: Any = None, limits: Any = None, plan: Any = None,
              overwrite: bool = False) -> Any:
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
    overwrite : bool
        Replace ``OUT/<name>.nc`` even when it holds the result of another study of
        the same name (by default that is refused before any case runs; the result
        of this same study is always replaced, e.g. when a rerun resumes it).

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
    OutputError
        Before anything runs, if ``OUT/<name>.nc`` holds another study's result
        and ``overwrite`` is off.
    StudyError
        After writing the Dataset (failed cases as NaN), if some case failed on
        every retry; rerunning retries those cases only.
    """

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
    _check_merged(out / f"{study.name}.nc", study, overwrite)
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
    ds = merge_cases(study, cases, results)
    ds.attrs["n_computed"] = len(todo_keys) - len(failures)
    ds.attrs["n_failed"] = len(failures)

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


def _comparable(study_dict: dict) -> dict:
    """A study's plain data as its file attribute holds it, without the output folder."""
    return {k: v for k, v in json.loads(json_attr(study_dict)).items() if k != "output"}


def _check_merged(path: Path, study: Study, overwrite: bool) -> None:
    """``path`` (``OUT/<name>.nc``) is free, holds this study's result, or may be replaced."""
    if overwrite or not path.exists():
        return
    mine = _comparable(study.to_dict())
    try:
        theirs = json.loads(read_netcdf(path).attrs["study"])
    except (AdjointdocError, KeyError, TypeError, ValueError):
        theirs = None
    if isinstance(theirs, dict):
        theirs = _comparable(theirs)
        if theirs == mine:
            return
        differ = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        what = f"the result of another study named {study.name!r} (it differs in " \
               f"{', '.join(differ)})"
    else:
        what = "a file that is not a study result"
    raise OutputError(
        f"{str(path)!r} holds {what}; this study would replace it: give the study another "
        f"name (study key name) or another --out, or pass --overwrite to replace it"
    )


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


@contextlib.contextmanager
def local_client(workers: int):
    """A ``distributed.Client`` on an embedded ``LocalCluster`` of ``workers`` processes.

    One thread per worker process, and single-threaded kernels inside it
    (``NUMBA_NUM_THREADS=1`` in the workers' environment): the cases are the
    parallelism, and processes sidestep the GIL. The cluster's log is silenced below
    CRITICAL, in this process (scheduler, nannies, the client's comms) and in the
    workers (:class:`~adjointdoc.studies.quiet.QuietWorkerLogs`), so that no
    traceback of its shutdown reaches the terminal; the client is closed before the
    cluster, and both on any exit.
    """
    # lazy: Dask loads only when a study computes
    from distributed import Client, LocalCluster

    from adjointdoc.studies.quiet import QuietWorkerLogs

    quiet = ("tornado.application", "distributed")
    levels = {name: logging.getLogger(name).level for name in quiet}
    for name in quiet:
        logging.getLogger(name).setLevel(logging.CRITICAL)
    try:
        with contextlib.ExitStack() as stack:
            cluster = stack.enter_context(LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True,
                dashboard_address=None, silence_logs=logging.CRITICAL,
                env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}))
            client = stack.enter_context(Client(cluster))
            client.register_plugin(QuietWorkerLogs(), name=QuietWorkerLogs.name)
            yield client
    finally:
        for name, level in levels.items():
            logging.getLogger(name).setLevel(level)


def _compute(todo, results, cdir, study, scheduler, workers, client, progress, n_total,
             write_text) -> dict[str, str]:
    """Submit the missing cases, write each case file as it finishes."""
    with contextlib.ExitStack() as stack:
        if client is None:
            if scheduler is not None:
                # lazy: Dask loads only when a study computes
                from distributed import Client

                try:
                    client = Client(scheduler, timeout="20s")
                except (OSError, TimeoutError) as e:
                    raise ConfigError(
                        f"cannot connect to the Dask scheduler {scheduler!r} ({e}); start one "
                        f"with 'dask scheduler' and 'dask worker ADDRESS', or drop --scheduler "
                        f"to run locally"
                    ) from None
                stack.callback(client.close)
            else:
                n = min(workers or _machine_workers(), len(todo))
                client = stack.enter_context(local_client(n))
        return _submit(todo, results, cdir, study, client, progress, n_total, write_text)


def _submit(todo, results, cdir, study, client, progress, n_total, write_text
            ) -> dict[str, str]:
    """One task per case on ``client``; each result written to its case file as it comes."""
    # lazy: Dask loads only when a study computes
    from distributed import as_completed
    from tqdm.auto import tqdm

    failures: dict[str, str] = {}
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
    return failures


def run_study_file(path: str | Path, scheduler: str | None = None, workers: int | None = None,
                   out: str | Path | None = None,
                   overrides: list[str] | tuple[str, ...] = (), *, limits: Any = None,
                   plan: Any = None, overwrite: bool = False) -> Path:
    """Load a study file, run it (:func:`run_study`) and return the NetCDF path.

    ``overrides`` are ``key=value`` strings applied to the base scenario, as on
    the command line (``adjointdoc study FILE n_agents=100``); a key the sweep, a
    variant or the calibration sets is refused. ``limits``, ``plan`` and
    ``overwrite`` are passed to :func:`run_study`.
    """
    study = load_study(path, overrides or (), limits=limits)
    ds = run_study(study, scheduler=scheduler, workers=workers, out=out, limits=limits,
                   plan=plan, overwrite=overwrite)
    return Path(ds.attrs["path"])
