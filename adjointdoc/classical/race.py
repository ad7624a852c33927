"""The race of classical control against DOC: P_t on one set of fresh tracks
against wall and CPU time (:func:`race`), and the times read off it (:func:`summarize`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import xarray as xr

from adjointdoc._version import __version__
from adjointdoc.agents import simulate_agents
from adjointdoc.classical.solve import Clock, initial_positions, solve_classical
from adjointdoc.controls import project, prolong
from adjointdoc.detection import TargetModel, probability
from adjointdoc.doc import solve_adjoint_doc
from adjointdoc.errors import ConfigError
from adjointdoc.grid import Grid
from adjointdoc.io import json_attr
from adjointdoc.montecarlo import detect_tracks
from adjointdoc.scenario import Scenario
from adjointdoc.vehicle import VehicleParams

__all__ = ["race", "summarize", "schedule", "time_to_level", "time_to_fraction", "crossover"]


def crossover(Ns: np.ndarray, t_classical: np.ndarray, t_doc: np.ndarray) -> float:
    """N above which classical needs longer than DOC at every N of the grid (log-log).

    The comparison may flip more than once (at small N both finish in a
    fraction of a second), so the crossover is the last change of sign,
    interpolated in log-log between the last N where classical is not slower
    and the next one. Returns the first grid N if classical is slower
    everywhere, and NaN if it is not slower at the largest N.
    """
    Ns, tc, td = (np.asarray(a, dtype=float) for a in (Ns, t_classical, t_doc))
    slower = tc > td
    if not slower[-1]:
        return float("nan")
    if slower.all():
        return float(Ns[0])
    i = int(np.flatnonzero(~slower)[-1]) + 1  # first N of the final run of "slower"
    # log(tc / td) changes sign between i - 1 and i
    a, b = np.log(tc[i - 1] / td[i - 1]), np.log(tc[i] / td[i])
    s = a / (a - b)
    return float(np.exp(np.log(Ns[i - 1]) + s * (np.log(Ns[i]) - np.log(Ns[i - 1]))))


def schedule(n_max: int, ratio: float = 1.5) -> list[int]:
    """Iterations 0, 1, 2, ... spaced geometrically by ``ratio`` up to ``n_max`` (included)."""
    its, x = {0, int(n_max)}, 1.0
    while x <= n_max:
        its.add(int(round(x)))
        x *= ratio
    return sorted(its)


def time_to_level(seconds: np.ndarray, P: np.ndarray, level: float) -> float:
    """First time at which ``P`` reaches ``level``; NaN if it never does.

    ``seconds`` and ``P`` are the checkpoints of one run (NaN entries are padding).
    """
    t, p = np.asarray(seconds, dtype=float), np.asarray(P, dtype=float)
    ok = np.isfinite(t) & np.isfinite(p) & (p >= level)
    return float(t[ok][0]) if ok.any() else float("nan")


def time_to_fraction(seconds: np.ndarray, P: np.ndarray, fraction: float = 0.95) -> float:
    """First time at which ``P`` reaches ``fraction`` of its own maximum (NaN if none)."""
    p = np.asarray(P, dtype=float)
    if not np.isfinite(p).any():
        return float("nan")
    return time_to_level(seconds, p, fraction * np.nanmax(p))


def race(
    Ns: Sequence[int] = (5, 10, 20, 50, 100, 200),
    scenario: Scenario | None = None,
    *,
    doc_maxiter: int = 100,
    classical: dict[str, Any] | None = None,
    classical_seconds: float | None = 240.0,
    n_eval_tracks: int = 40000,
    eval_seed: int = 777_001,
    fraction: float = 0.95,
    agent_record_every: int = 30,
    echo: bool = True,
) -> Any:
    """DOC against classical control: P_t on fresh tracks against wall time, per N.

    Parameters
    ----------
    Ns : sequence of int
        Agent counts (each >= the scenario's gamma).
    scenario : Scenario, optional
        Default ``Scenario.quick()`` (48 x 44 grid, the paper's horizon, r,
        gamma and target law).
    doc_maxiter : int
        Iteration limit of :func:`adjointdoc.doc.solve_adjoint_doc` (its own
        convergence test may stop it earlier).
    classical : dict, optional
        Keyword arguments of :func:`solve_classical`; the defaults here are
        ``maxiter=3000, coarsen=6``.
    classical_seconds : float or None
        Wall-time limit of each classical solve (None: none).
    n_eval_tracks : int
        Fresh tracks of the evaluation, the same for both methods and for every
        checkpoint of one N (common random numbers).
    eval_seed : int
        Seed of the fresh tracks; no optimisation uses it.
    fraction : float
        The race's finish line: the time to reach ``fraction`` of a method's own
        best P_t.
    agent_record_every : int
        Sensor steps between recorded positions of DOC's agents (30 = 5 min);
        the detector treats the motion between records as straight.
    echo : bool
        Print one line per N and method.

    Returns
    -------
    xarray.Dataset
        On (n_agents, solver, checkpoint), solvers ``classical`` and ``doc``
        (checkpoints padded with NaN): ``iteration``, ``seconds``,
        ``cpu_seconds`` (since the call, recording excluded), ``P_t`` (Monte
        Carlo on the fresh tracks), ``P_t_stderr``, ``objective`` (each method's
        own objective: the smooth in-sample P_t of classical, ``-J`` of DOC),
        ``P_t_analytic`` (DOC's analytic P_t; NaN for classical). On
        (n_agents, solver): ``best_P_t``, ``final_P_t``, ``seconds_to_fraction``,
        ``cpu_seconds_to_fraction``, ``seconds_total``, ``iterations``,
        ``status``. On n_agents: ``agent_seconds`` (simulating DOC's agents on
        its final density, not part of DOC's time). Attribute
        ``crossover_n_agents``: where classical needs longer than DOC to reach
        the line, from :func:`crossover`.

    Notes
    -----
    Both methods start from the same N positions, drawn from DOC's initial
    density (:func:`initial_positions`), and both are scored the same way: the
    fraction of fresh tracks seen by at least gamma agents within r
    (:func:`adjointdoc.montecarlo.detect_tracks`), on the classical trajectories
    and on N agents that follow DOC's density with the paper's controller
    (:func:`adjointdoc.agents.simulate_agents`). Checkpoints are geometric in
    the iteration count (ratio 1.25 for classical, 1.4 for DOC, whose checkpoint
    costs an agent simulation), so a time to the line is at most that factor of
    iterations late. Each solve runs serially; set ``NUMBA_NUM_THREADS=1``
    before importing adjointdoc for one thread on both sides.
    """

    base = Scenario.quick() if scenario is None else scenario
    opts = {"maxiter": 3000, "coarsen": 6, **(classical or {})}
    Ns = [int(n) for n in Ns]
    bad = [n for n in Ns if n < base.gamma]
    if bad:
        raise ConfigError(f"Ns={bad} are below gamma={base.gamma}; every N must be >= gamma")
    if not 0 < fraction <= 1:
        raise ConfigError(f"fraction={fraction!r} must lie in (0, 1]")
    _warm_up(base)
    K, tau = base.n_intervals, base.window_hours
    times = np.arange(K + 1) * base.interval_hours
    runs: dict[tuple[int, str], dict[str, Any]] = {}
    agent_seconds = []
    for n in Ns:
        sc = base.replace(n_agents=n)
        r, gamma, grid = sc.sensor_range_km, sc.gamma, sc.grid
        x0 = initial_positions(sc, n, sc.seed + 7)
        model = TargetModel.from_scenario(sc)
        tracks = model.sample(n_eval_tracks, np.random.default_rng(eval_seed), (sc.Lx, sc.Ly))

        # classical: IPOPT from the agents standing still at x0
        cr = solve_classical(sc, start=x0, record=schedule(opts["maxiter"], 1.25),
                             max_seconds=classical_seconds, **opts)
        rows = []
        for h in cr.history:
            p, se, _ = detect_tracks(h["positions"][..., 0], h["positions"][..., 1], cr.times,
                                     tracks, tau, r, gamma)
            rows.append((h["iteration"], h["seconds"], h["cpu_seconds"], p, se, h["objective"],
                         np.nan))
        runs[n, "classical"] = {"rows": rows, "status": cr.status}

        # DOC: the public solver, timed here; iterates copied with the clock paused
        wanted = set(schedule(doc_maxiter, 1.4))
        kept: list[tuple] = []
        clock = Clock()

        def keep(it, u, J, resid, kept=kept, wanted=wanted, clock=clock):
            if it in wanted:
                with clock.paused() as (t, c):
                    kept.append((it, t, c, -float(J), u.copy()))

        res, Jf = solve_adjoint_doc(sc, maxiter=doc_maxiter, callback=keep)
        t_end, c_end = clock.now()
        if not kept or kept[-1][0] != res.n_iter:
            kept.append((res.n_iter, t_end, c_end, -float(res.J), res.u.copy()))
        rows = []
        for it, t, c, obj, u in kept:
            if u.shape[-2:] != grid.shape:
                # an iterate of a coarse continuation grid: its control on the race grid
                coarse = Grid(u.shape[-1], u.shape[-2], grid.Lx, grid.Ly)
                u = project(prolong(u, coarse, grid), sc.u_max_kmh)
            phi = Jf.state(u)
            ta = time.perf_counter()
            # the agents fly DOC's feedback law at the scenario's one top speed
            ag = simulate_agents(phi, times, grid, n, initial=x0, seed=0,
                                 record_every=agent_record_every,
                                 vehicle=VehicleParams.for_scenario(sc), control=u)
            ta = time.perf_counter() - ta
            p, se, _ = detect_tracks(ag.agent_x.values, ag.agent_y.values,
                                     ag.agent_time.values, tracks, tau, r, gamma)
            rows.append((it, t, c, p, se, obj, probability(phi, model, grid, velocity=u)))
        agent_seconds.append(ta)
        runs[n, "doc"] = {"rows": rows, "status": str(res.status)}
        if echo:
            for m in ("classical", "doc"):
                rw = np.asarray(runs[n, m]["rows"], dtype=float)
                t95 = time_to_fraction(rw[:, 1], rw[:, 3], fraction)
                print(f"N={n:4d} {m:9s} {rw[-1, 1]:7.1f} s, {int(rw[-1, 0]):5d} it "
                      f"({runs[n, m]['status']}): best P_t {np.max(rw[:, 3]):.4f}, "
                      f"{fraction:.0%} of it after {t95:.1f} s", flush=True)
    return _race_dataset(Ns, runs, agent_seconds, fraction, {
        "adjointdoc_version": __version__, "scenario": json_attr(base.to_dict()),
        "classical_options": json_attr(opts), "classical_seconds": json_attr(classical_seconds),
        "doc_maxiter": doc_maxiter, "n_eval_tracks": n_eval_tracks, "eval_seed": eval_seed,
        "agent_record_every": agent_record_every,
    })


def _warm_up(sc: Scenario) -> None:
    """Compile and load both methods once, so that no timed run pays for it."""

    small = sc.replace(n_agents=max(sc.gamma, 3))
    solve_classical(small, n_tracks=5, coarsen=sc.n_intervals, maxiter=2, n_eval_tracks=10)
    res, J = solve_adjoint_doc(small, maxiter=1)
    times = np.arange(sc.n_intervals + 1) * sc.interval_hours
    simulate_agents(J.state(res.u), times, sc.grid, small.n_agents, seed=0)


_RACE_VARS = ("iteration", "seconds", "cpu_seconds", "P_t", "P_t_stderr", "objective",
              "P_t_analytic")


def _race_dataset(Ns, runs, agent_seconds, fraction, attrs):
    solvers = ("classical", "doc")
    C = max(len(v["rows"]) for v in runs.values())
    cube = np.full((len(_RACE_VARS), len(Ns), 2, C), np.nan)
    for i, n in enumerate(Ns):
        for j, m in enumerate(solvers):
            rw = np.asarray(runs[n, m]["rows"], dtype=float)
            cube[:, i, j, : len(rw)] = rw.T
    dims = ("n_agents", "solver", "checkpoint")
    data = {k: (dims, cube[a]) for a, k in enumerate(_RACE_VARS)}
    data["status"] = (dims[:2], np.array([[runs[n, m]["status"] for m in solvers] for n in Ns]))
    data["agent_seconds"] = ("n_agents", np.asarray(agent_seconds), {"units": "s"})
    ds = xr.Dataset(data, coords={"n_agents": ("n_agents", np.asarray(Ns),
                                               {"long_name": "number of agents N"}),
                                  "solver": ("solver", list(solvers))})
    for k in ("seconds", "cpu_seconds"):
        ds[k].attrs["units"] = "s"
    ds.attrs.update(attrs)
    return summarize(ds, fraction)


def summarize(ds: Any, fraction: float = 0.95) -> Any:
    """Add the race's summary to a dataset of checkpoints (from :func:`race`).

    Adds, on (n_agents, solver): ``best_P_t``, ``final_P_t``, ``seconds_total``,
    ``iterations``, ``seconds_to_fraction`` and ``cpu_seconds_to_fraction``
    (to ``fraction`` of the solver's own best), and ``seconds_to_common``: the
    time to ``fraction`` of the *lower* of the two best values, a quality both
    solvers reach, so the times compare like with like; and
    ``seconds_to_gain``: the time to cover ``fraction`` of the way from the
    solver's start (checkpoint 0) to its best, which measures convergence even
    where the start already scores near the best. Attributes ``fraction`` and
    ``crossover_n_agents`` (own best), ``crossover_n_agents_common`` and
    ``crossover_n_agents_gain``; ``cpu_seconds_to_*`` and the ``..._cpu``
    crossovers are the same in process CPU time, the steadier clock when the
    machine's load changes during the race.
    """
    seconds, cpu, P, it = (ds[k].values for k in ("seconds", "cpu_seconds", "P_t", "iteration"))
    nN = seconds.shape[0]
    best = np.nanmax(P, axis=2)
    common = fraction * best.min(axis=1)

    def per_run(f):
        return np.array([[f(i, j) for j in range(2)] for i in range(nN)])

    last = per_run(lambda i, j: np.flatnonzero(np.isfinite(P[i, j]))[-1])
    pick = np.take_along_axis
    t95 = per_run(lambda i, j: time_to_fraction(seconds[i, j], P[i, j], fraction))
    tcom = per_run(lambda i, j: time_to_level(seconds[i, j], P[i, j], common[i]))
    # the line of the gain: fraction of the way from the solver's start to its best
    gain = P[..., 0] + fraction * (best - P[..., 0])
    tgain = per_run(lambda i, j: time_to_level(seconds[i, j], P[i, j], gain[i, j]))
    ccom = per_run(lambda i, j: time_to_level(cpu[i, j], P[i, j], common[i]))
    cgain = per_run(lambda i, j: time_to_level(cpu[i, j], P[i, j], gain[i, j]))
    dims = ("n_agents", "solver")
    out = ds.assign({
        "best_P_t": (dims, best),
        "final_P_t": (dims, pick(P, last[..., None], axis=2)[..., 0]),
        "seconds_total": (dims, pick(seconds, last[..., None], axis=2)[..., 0], {"units": "s"}),
        "iterations": (dims, pick(it, last[..., None], axis=2)[..., 0]),
        "seconds_to_fraction": (dims, t95, {"units": "s"}),
        "cpu_seconds_to_fraction": (dims, per_run(
            lambda i, j: time_to_fraction(cpu[i, j], P[i, j], fraction)), {"units": "s"}),
        "seconds_to_common": (dims, tcom, {"units": "s"}),
        "seconds_to_gain": (dims, tgain, {"units": "s"}),
        "cpu_seconds_to_common": (dims, ccom, {"units": "s"}),
        "cpu_seconds_to_gain": (dims, cgain, {"units": "s"}),
    })
    Ns = ds.n_agents.values
    out.attrs["fraction"] = fraction
    out.attrs["crossover_n_agents"] = crossover(Ns, t95[:, 0], t95[:, 1])
    out.attrs["crossover_n_agents_common"] = crossover(Ns, tcom[:, 0], tcom[:, 1])
    out.attrs["crossover_n_agents_gain"] = crossover(Ns, tgain[:, 0], tgain[:, 1])
    c95 = out["cpu_seconds_to_fraction"].values
    for name, t in (("", c95), ("_common", ccom), ("_gain", cgain)):
        out.attrs[f"crossover_n_agents{name}_cpu"] = crossover(Ns, t[:, 0], t[:, 1])
    return out
