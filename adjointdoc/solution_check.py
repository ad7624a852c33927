"""Checks of loaded files: solutions before their density is evaluated or drawn, and
agents files before their tracks are drawn or scored.

:func:`validate_solution` checks a stored solution as strictly as the API
checks an initial density, target model included, and returns the sizes the
resource estimate of ``adjointdoc evaluate`` needs; :func:`check_density_layout`
is the part every reader of a density needs (``plot``, ``animate``).
:func:`agent_tracks` reads and checks the tracks of an agents file and
:func:`check_agents_over` that they belong to the solution they are drawn over.
:mod:`adjointdoc.io` re-exports them.

An agents file (:func:`adjointdoc.agents.simulate_agents`) holds ``agent_x``,
``agent_y`` (km) and ``agent_vx``, ``agent_vy`` (km h-1) on ``(agent_time,
agent)``: names of their own, so that ``xr.merge([solution, agents])`` keeps the
solution's ``x``, ``y`` and ``time`` apart from the agents'. Agents files with
``x``, ``y`` on ``(time, agent)`` are read too.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from adjointdoc.errors import (
    AdjointdocError,
    ConfigError,
    ShapeError,
    ValidationError,
)
from adjointdoc.scenario import Scenario

__all__ = ["validate_solution", "check_density_layout", "AgentTracks", "agent_tracks",
           "check_agents_over", "is_agents_dataset", "AGENT_X", "AGENT_Y", "AGENT_VX",
           "AGENT_VY", "AGENT_TIME", "AGENT_DIM", "MODEL_RTOL", "MODEL_LAYOUT",
           "stored_model", "stored_land"]

#: the variables and dimensions of an agents file
AGENT_X, AGENT_Y, AGENT_VX, AGENT_VY = "agent_x", "agent_y", "agent_vx", "agent_vy"
AGENT_TIME, AGENT_DIM = "agent_time", "agent"
#: the other layout an agents file may have: (x, y, time), read as well
_LEGACY_AGENTS = ("x", "y", "time")

#: a stored target model and the one its scenario gives are computed by the same code
#: from the same seed, so they agree to round-off: beyond this relative difference
#: (of the variable's largest value) the file was edited or mixed from two runs
MODEL_RTOL = 1e-9


#: attributes of a solution file and the type each must have
_INT_ATTRS = ("n_agents", "gamma", "n_intervals", "kernel_supersample")


_FLOAT_ATTRS = ("sensor_range_km", "window_hours", "speed_min_kmh", "speed_max_kmh",
                "interval_hours")


_MODEL_ATTRS = ("n_agents", "sensor_range_km", "gamma", "window_hours", "speed_min_kmh",
                "speed_max_kmh")


_MODEL_VARS = ("heading_pdf", "speed_weight", "heading", "speed", "window_start")


def _plain(v):
    """A NumPy scalar as the Python value it holds, for messages."""
    return v.item() if isinstance(v, np.generic) else v


def _attr_types(attrs: dict, where: str) -> None:
    for name in _INT_ATTRS:
        v = attrs.get(name)
        if v is not None and (isinstance(v, bool | np.bool_)
                              or not isinstance(v, int | np.integer) or v < 0):
            raise ConfigError(
                f"{where}: attribute {name}={_plain(v)!r} has type {type(v).__name__}; expected "
                f"a non-negative integer (the file was not written by adjointdoc, or was edited)"
            )
    for name in _FLOAT_ATTRS:
        v = attrs.get(name)
        if v is not None and (isinstance(v, bool | np.bool_)
                              or not isinstance(v, int | float | np.integer | np.floating)
                              or not np.isfinite(v)):
            raise ConfigError(
                f"{where}: attribute {name}={_plain(v)!r} has type {type(v).__name__}; expected "
                f"a finite number (the file was not written by adjointdoc, or was edited)"
            )
    for name, allowed in (("detection_form", "'poisson' or 'binomial'"),
                          ("coverage_model", "'distinct' or 'piece_sum'")):
        v = attrs.get(name)
        if v is not None and not isinstance(v, str):
            raise ConfigError(f"{where}: attribute {name}={_plain(v)!r} must be a string "
                              f"({allowed})")


def _json_attr(attrs: dict, name: str, where: str):
    text = attrs.get(name)
    if text is None:
        return None
    try:
        value = json.loads(text) if isinstance(text, str) else None
    except ValueError:
        value = None
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: attribute {name} is not a JSON object (found "
                          f"{str(text)[:60]!r}); the file was not written by adjointdoc")
    return value


def _file_grid(ds, where: str) -> tuple[tuple[int, int, float, float], Scenario | None]:
    """((nx, ny, Lx, Ly), scenario) from the scenario, the problem or the coordinates,
    each checked; the scenario is None when the file has none."""
    nx, ny = ds.sizes["x"], ds.sizes["y"]
    sc = None
    scenario = _json_attr(ds.attrs, "scenario", where)
    problem = _json_attr(ds.attrs, "problem", where)
    if scenario is not None:
        try:
            sc = Scenario.from_dict(scenario)
        except AdjointdocError as e:
            raise ConfigError(f"{where}: its scenario attribute is not valid: {e}") from None
        grid, origin = (sc.nx, sc.ny, sc.Lx, sc.Ly), "its scenario"
        for name in _MODEL_ATTRS + ("kernel_supersample", "detection_form", "coverage_model",
                                    "interval_hours", "n_intervals"):
            if name in ds.attrs and ds.attrs[name] != getattr(sc, name):
                raise ConfigError(
                    f"{where}: attribute {name}={_plain(ds.attrs[name])!r} disagrees with its "
                    f"scenario ({name}={getattr(sc, name)!r}); the file was edited or mixed "
                    f"from two runs"
                )
    elif problem is not None and isinstance(problem.get("grid"), dict):
        g = problem["grid"]
        grid, origin = (g.get("nx"), g.get("ny"), g.get("Lx"), g.get("Ly")), "its problem"
    else:
        dx = float(ds["x"].values[1] - ds["x"].values[0])
        dy = float(ds["y"].values[1] - ds["y"].values[0])
        Lx = float(ds.attrs.get("Lx", nx * dx))
        Ly = float(ds.attrs.get("Ly", ny * dy))
        grid, origin = (nx, ny, Lx, Ly), "the cell-centred grid of its coordinates"
    gnx, gny, Lx, Ly = grid
    if not all(isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v)
               and v > 0 for v in grid):
        raise ConfigError(f"{where}: the grid of {origin} is not valid: {grid}")
    for name, n, L in (("x", gnx, Lx), ("y", gny, Ly)):
        c = ds[name].values.astype(float)
        want = (np.arange(n) + 0.5) * (L / n)
        if c.size != n or not np.allclose(c, want, rtol=0.0, atol=1e-9 * L):
            raise ConfigError(
                f"{where}: coordinate {name} ({c.size} cells, {c[0]:.6g} .. {c[-1]:.6g} km) "
                f"disagrees with {origin} ({n} cells of {L / n:.6g} km, centres "
                f"{want[0]:.6g} .. {want[-1]:.6g} km); the file was edited or mixed from two "
                f"runs"
            )
    return (int(gnx), int(gny), float(Lx), float(Ly)), sc


def check_density_layout(ds, source: str = "the dataset") -> None:
    """The density of a loaded file is one a reader can use: on (time, y, x), real and
    finite, with increasing numeric coordinates.

    Parameters
    ----------
    ds : xarray.Dataset
    source : str
        The file name, for the messages.

    Raises
    ------
    ShapeError
        A missing density, other dimensions than (time, y, x), a dtype that is not
        real, or coordinates ``x``, ``y``, ``time`` that are missing, not numeric
        1-d, not finite or not increasing.
    ValidationError
        NaN or inf values in the density.
    """
    where = str(source)
    if "density" not in ds.variables:
        raise ShapeError(f"{where}: dataset has no 'density' variable on (time, y, x)")
    dens = ds["density"]
    if set(dens.dims) != {"time", "y", "x"} or dens.ndim != 3:
        extra = [d for d in dens.dims if d not in ("time", "y", "x")]
        hint = (f"select one value of {extra} first, e.g. ds.isel({extra[0]}=0)" if extra else
                "a missing time dimension means this is not a solution file")
        raise ShapeError(f"{where}: density has dimensions {tuple(dens.dims)}; a solution "
                         f"density lies on (time, y, x) ({hint})")
    if dens.dtype.kind not in "fiu":
        raise ShapeError(f"{where}: density has dtype {dens.dtype}; expected real numbers")
    for name, least, what in (("x", 2, "cell centres"), ("y", 2, "cell centres"),
                              ("time", 1, "times")):
        if name not in ds.coords or ds[name].ndim != 1 or ds[name].dtype.kind not in "fiu":
            raise ShapeError(f"{where}: density needs a numeric 1-d coordinate {name!r} "
                             f"({what}); give a file written by adjointdoc")
        c = ds[name].values
        if c.size < least or not np.all(np.isfinite(c)) or np.any(np.diff(c) <= 0):
            raise ShapeError(f"{where}: coordinate {name} must hold at least {least} finite, "
                             f"increasing {what} (found {c.size} values)")
    phi = dens.transpose("time", "y", "x").values
    bad = int(np.sum(~np.isfinite(phi)))
    if bad:
        k = int(np.argwhere(~np.isfinite(phi))[0][0])
        raise ValidationError(f"{where}: density has {bad} NaN or inf values (first at time "
                              f"level {k}); a density must be finite everywhere")


def _stored(ds, name: str, dims: tuple[str, ...], where: str) -> np.ndarray:
    var = ds[name]
    if set(var.dims) != set(dims) or var.ndim != len(dims):
        raise ShapeError(f"{where}: variable {name} has dimensions {tuple(var.dims)}; the "
                         f"target model stores it on {dims}")
    return var.transpose(*dims).values.astype(float)


#: the target-model variables and their dimensions
MODEL_LAYOUT = (("window_start", ("window_start",)), ("heading", ("heading",)),
                ("heading_pdf", ("window_start", "heading")), ("speed", ("speed",)),
                ("speed_weight", ("speed",)))


def stored_model(ds, source: str = "the dataset") -> dict[str, np.ndarray]:
    """The target-model variables of a solution, each on its dimensions (float arrays)."""
    return {name: _stored(ds, name, dims, str(source)) for name, dims in MODEL_LAYOUT}


def _check_own_model(ds, where: str) -> None:
    """A stored model without a scenario: one its own attributes allow."""
    stored = stored_model(ds, where)
    a = ds.attrs
    vmin, vmax = float(a["speed_min_kmh"]), float(a["speed_max_kmh"])
    v = stored["speed"]
    slack = MODEL_RTOL * max(abs(vmax), 1.0)
    if v.size and (v.min() < vmin - slack or v.max() > vmax + slack):
        raise ConfigError(
            f"{where}: variable speed holds nodes {v.min():.6g} .. {v.max():.6g} km h-1 "
            f"outside the speed range speed_min_kmh={vmin:g} .. speed_max_kmh={vmax:g} of "
            f"its attributes; the nodes discretise that range, so the file was edited"
        )
    for name in ("heading_pdf", "speed_weight"):
        if stored[name].size and stored[name].min() < 0:
            raise ConfigError(f"{where}: variable {name} has negative values (min "
                              f"{stored[name].min():.3g}); a law's weights are >= 0")


def validate_solution(ds, source: str = "the dataset", *, rtol: float = 1e-8) -> dict:
    """Check a loaded solution as strictly as the API checks ``phi0``; return its sizes.

    Parameters
    ----------
    ds : xarray.Dataset
        A solution: ``density`` on (time, y, x), coordinates ``x``, ``y``, ``time``
        and the target model (variables and attributes of
        :meth:`adjointdoc.detection.TargetModel.to_dataset_vars` / ``to_attrs``).
    source : str
        The file name, for the messages.
    rtol : float
        Allowed ``|mass - 1|`` of every density level.

    Returns
    -------
    dict
        Scenario-named sizes of the evaluation (``nx``, ``ny``, ``Lx``, ``Ly``,
        ``interval_minutes``, ``horizon_hours``, ``window_hours``, ``n_windows``,
        ``n_headings``, ``n_speeds``, ``kernel_supersample``, ``gamma``,
        ``sensor_range_km``, ``speed_max_kmh``) for
        :func:`adjointdoc.resources.estimate_evaluation`.

    Raises
    ------
    ConfigError
        A missing target-model entry, an attribute of the wrong type, or
        coordinates or attributes that disagree with the file's scenario.
    ShapeError
        A density that is not on (time, y, x), or not numeric.
    ValidationError
        A density with NaN, inf or negative values, or a level whose mass is not 1.
    """
    where = str(source)
    if "density" not in ds.variables:
        raise ConfigError(f"{where}: dataset has no 'density' variable on (time, y, x)")
    check_density_layout(ds, where)
    dens = ds["density"]
    missing = [v for v in _MODEL_VARS if v not in ds.variables]
    missing += [a for a in _MODEL_ATTRS if a not in ds.attrs]
    if missing:
        raise ConfigError(
            f"{where}: dataset lacks the target model entries {missing}; write it with "
            f"TargetModel.to_dataset_vars() and to_attrs()"
        )
    _attr_types(ds.attrs, where)
    for name in _MODEL_VARS:
        a = ds[name].values
        if a.dtype.kind not in "fiu" or not np.all(np.isfinite(a)):
            raise ConfigError(f"{where}: variable {name} must hold finite numbers")
    (nx, ny, Lx, Ly), sc = _file_grid(ds, where)
    if sc is None:  # with a scenario: adjointdoc.detection.check_target_model
        _check_own_model(ds, where)
    phi = dens.transpose("time", "y", "x").values
    if phi.size and phi.min() < 0:
        k = int(np.argmin(phi.min(axis=(1, 2))))
        raise ValidationError(f"{where}: density has negative values (min {phi.min():.3g} at "
                              f"time level {k}); a density must be >= 0")
    mass = phi.sum(axis=(1, 2)) * (Lx / nx) * (Ly / ny)
    off = np.abs(mass - 1.0)
    if off.size and off.max() > rtol:
        k = int(np.argmax(off))
        raise ValidationError(
            f"{where}: density level {k} integrates to {mass[k]:.12g}, not 1 (allowed |mass - "
            f"1| <= {rtol:g}); a solution's density has unit mass at every time"
        )
    t = ds["time"].values if "time" in ds.coords else None
    if t is None or t.dtype.kind not in "fiu" or not np.all(np.isfinite(t)) \
            or np.any(np.diff(t) <= 0):
        raise ShapeError(f"{where}: the time coordinate must hold increasing finite hours")
    dt = ds.attrs.get("interval_hours")
    if dt is None:
        dt = float(t[1] - t[0]) if t.size > 1 else None
    elif not np.allclose(np.diff(t), dt, rtol=1e-9, atol=0.0):
        raise ConfigError(f"{where}: the time coordinate is not spaced by the attribute "
                          f"interval_hours={dt!r}")
    if dt is None:
        raise ConfigError(f"{where}: dataset has neither an interval_hours attribute nor a "
                          f"time axis")
    K = ds.attrs.get("n_intervals", round(float(t[-1] - t[0]) / dt))
    a = ds.attrs
    return {"nx": nx, "ny": ny, "Lx": Lx, "Ly": Ly, "interval_minutes": 60.0 * float(dt),
            "horizon_hours": float(K) * float(dt), "window_hours": float(a["window_hours"]),
            "n_windows": int(ds.sizes.get("window_start", 1)),
            "n_headings": int(ds["heading"].size), "n_speeds": int(ds["speed"].size),
            "kernel_supersample": int(a.get("kernel_supersample", 6)), "gamma": int(a["gamma"]),
            "sensor_range_km": float(a["sensor_range_km"]),
            "speed_max_kmh": float(a["speed_max_kmh"])}


# ----------------------------------------------------------------- agents files
@dataclass(frozen=True, eq=False)
class AgentTracks:
    """The checked tracks of an agents file.

    Attributes
    ----------
    time : ndarray, shape (n_records,)
        Recording times, h, increasing.
    x, y : ndarray, shape (n_records, n_agents)
        Positions, km, finite and inside the region.
    Lx, Ly : float
        The region ``[0, Lx] x [0, Ly]`` km of the file's ``grid`` attribute.
    """

    time: np.ndarray
    x: np.ndarray
    y: np.ndarray
    Lx: float
    Ly: float

    @property
    def n_agents(self) -> int:
        return int(self.x.shape[1])


def _agent_names(ds) -> tuple[str, str, str] | None:
    """The (x, y, time) names of an agents dataset, in either layout; None if it is none."""
    for names in ((AGENT_X, AGENT_Y, AGENT_TIME), _LEGACY_AGENTS):
        x, y, t = names
        if x in ds.data_vars and y in ds.data_vars and AGENT_DIM in ds[x].dims:
            return names
    return None


def is_agents_dataset(ds) -> bool:
    """Whether ``ds`` holds agent tracks (``agent_x``, ``agent_y`` on ``(agent_time,
    agent)``, or ``x``, ``y`` on ``(time, agent)``)."""
    return _agent_names(ds) is not None


def agent_tracks(ds, source: str = "the agents dataset", *, inside: bool = True,
                 tolerance: float = 1e-6) -> AgentTracks:
    """Read the tracks of an agents dataset and check them.

    Parameters
    ----------
    ds : xarray.Dataset
        Written by :func:`adjointdoc.agents.simulate_agents` (either layout).
    source : str
        The file name, for the messages.
    inside : bool
        Check that every position lies in the region (a map of them would show
        nothing otherwise); the Monte Carlo counts detections wherever the tracks go.
    tolerance : float
        How far outside the region a position may lie, as a fraction of the region's
        larger side (the simulation clamps positions to the walls exactly).

    Returns
    -------
    AgentTracks

    Raises
    ------
    ShapeError
        No agent tracks, tracks on other dimensions, no agent or no recorded time,
        or a time axis that is not finite and increasing.
    ConfigError
        A missing or unreadable ``grid`` attribute (the region).
    ValidationError
        NaN or inf positions, or (``inside``) positions outside the region.
    """
    where = str(source)
    names = _agent_names(ds)
    if names is None:
        raise ShapeError(
            f"{where}: holds no agent tracks ({AGENT_X}, {AGENT_Y} on ({AGENT_TIME}, "
            f"{AGENT_DIM})); variables found: {sorted(map(str, ds.data_vars))}; give an "
            f"agents file written by adjointdoc (simulate_agents)"
        )
    xn, yn, tn = names
    for name in (xn, yn):
        if ds[name].dims != (tn, AGENT_DIM) or ds[name].dtype.kind not in "fiu":
            raise ShapeError(f"{where}: {name} has dimensions {tuple(ds[name].dims)} and dtype "
                             f"{ds[name].dtype}; agent positions are real numbers on ({tn}, "
                             f"{AGENT_DIM})")
    n_rec, n = ds.sizes[tn], ds.sizes[AGENT_DIM]
    if n == 0 or n_rec == 0:
        raise ShapeError(
            f"{where}: holds {n} agents and {n_rec} recorded times; an agents file needs at "
            f"least one agent at one time (simulate_agents(..., n_agents >= 1))"
        )
    t = ds[tn].values if tn in ds.coords else None
    if t is None or t.ndim != 1 or t.dtype.kind not in "fiu" or not np.all(np.isfinite(t)) \
            or np.any(np.diff(t) <= 0):
        raise ShapeError(f"{where}: the coordinate {tn} must hold increasing finite hours")
    try:
        grid = json.loads(ds.attrs["grid"])
        Lx, Ly = float(grid["Lx"]), float(grid["Ly"])
    except (KeyError, TypeError, ValueError):
        raise ConfigError(
            f"{where}: the attribute grid (a JSON object with the region's Lx and Ly, km) is "
            f"missing or unreadable; give an agents file written by adjointdoc"
        ) from None
    if not (np.isfinite(Lx) and np.isfinite(Ly) and Lx > 0 and Ly > 0):
        raise ConfigError(f"{where}: the attribute grid has the region {Lx!r} x {Ly!r} km; "
                          f"its sides must be positive and finite")
    x = ds[xn].values.astype(float)
    y = ds[yn].values.astype(float)
    bad = ~(np.isfinite(x) & np.isfinite(y))
    if bad.any():
        k, i = (int(v) for v in np.argwhere(bad)[0])
        n_bad = int(bad.sum())
        raise ValidationError(
            f"{where}: {n_bad} agent position{'s are' if n_bad > 1 else ' is'} NaN or inf "
            f"(first: agent {i} at t = {t[k]:.4g} h); positions must be finite km"
        )
    slack = tolerance * max(Lx, Ly)
    out = (x < -slack) | (x > Lx + slack) | (y < -slack) | (y > Ly + slack)
    if inside and out.any():
        k, i = (int(v) for v in np.argwhere(out)[0])
        n_out = int(out.any(axis=0).sum())
        raise ValidationError(
            f"{where}: {n_out} of {n} agents leave the region [0, {Lx:g}] x [0, {Ly:g}] km of "
            f"its grid attribute (agent {i} at t = {t[k]:.4g} h is at ({x[k, i]:.4g}, "
            f"{y[k, i]:.4g}) km; allowed: {slack:.2g} km outside); the positions belong to "
            f"another region or are not in km: give the agents file of this region"
        )
    return AgentTracks(time=t.astype(float), x=x, y=y, Lx=Lx, Ly=Ly)


def check_agents_over(tracks: AgentTracks, ds, source: str = "the agents dataset",
                      solution: str = "the solution", *, times=None, rtol: float = 1e-6
                      ) -> None:
    """The agents of ``tracks`` belong to the solution ``ds`` they are drawn over.

    Parameters
    ----------
    tracks : AgentTracks
        From :func:`agent_tracks`.
    ds : xarray.Dataset
        A solution whose density passed :func:`check_density_layout`.
    source, solution : str
        The two file names, for the messages.
    times : sequence of float, optional
        The times (h) at which the agents are shown; default the whole horizon of
        ``ds``, from its first time to its last.
    rtol : float
        Allowed difference of the region's sides, relative to the larger side.

    Raises
    ------
    ValidationError
        If the agents' region is not the solution's, or their recording times do
        not cover the times shown: the whole horizon (its first time, and its last
        up to one recording interval), or each of ``times`` up to one recording
        interval.
    """
    x, y, t = ds["x"].values, ds["y"].values, ds["time"].values
    hx, hy = float(x[1] - x[0]), float(y[1] - y[0])
    x0, x1, y0, y1 = x[0] - hx / 2, x[-1] + hx / 2, y[0] - hy / 2, y[-1] + hy / 2
    tol = rtol * max(tracks.Lx, tracks.Ly, x1 - x0, y1 - y0)
    if max(abs(x0), abs(y0), abs(x1 - tracks.Lx), abs(y1 - tracks.Ly)) > tol:
        # the cell edges carry round-off: show them to the tolerance
        x0, x1, y0, y1 = (round(v / tol) * tol + 0.0 for v in (x0, x1, y0, y1))
        raise ValidationError(
            f"{source}: the agents were simulated on the region [0, {tracks.Lx:g}] x "
            f"[0, {tracks.Ly:g}] km, but {solution} covers [{x0:g}, {x1:g}] x [{y0:g}, "
            f"{y1:g}] km; give the agents file of this solution"
        )
    ta = tracks.time
    step = float(np.max(np.diff(ta))) if ta.size > 1 else 0.0
    eps = rtol * max(1.0, float(t[-1] - t[0]))
    if times is None:
        ok = abs(ta[0] - t[0]) <= eps and t[-1] - step - eps <= ta[-1] <= t[-1] + eps
        shown = f"t = {t[0]:.4g} to {t[-1]:.4g} h"
    else:
        shown = np.asarray(times, dtype=float)
        ok = bool(np.all((shown >= ta[0] - step - eps) & (shown <= ta[-1] + step + eps)))
        shown = f"t = {', '.join(f'{v:.4g}' for v in shown)} h"
    if not ok:
        raise ValidationError(
            f"{source}: the agents cover t = {ta[0]:.4g} to {ta[-1]:.4g} h but the density of "
            f"{solution} is shown at {shown}; give the agents file of this solution "
            f"(simulated over its horizon)"
        )


def stored_land(ds, source: str = "the dataset") -> np.ndarray | None:
    """The land mask of a dataset (variable ``land`` on (y, x), 1 on land), or None.

    Parameters
    ----------
    ds : xarray.Dataset
    source : str
        The file name, for the messages.

    Returns
    -------
    ndarray of bool, shape (ny, nx), or None
        True on land; None when ``ds`` has no ``land`` (open sea).

    Raises
    ------
    ShapeError
        A ``land`` on other dimensions than (y, x).
    ValidationError
        Values other than 0 (water) and 1 (land).
    """
    if "land" not in ds.variables:
        return None
    var = ds["land"]
    where = str(source)
    if set(var.dims) != {"y", "x"} or var.ndim != 2:
        raise ShapeError(f"{where}: variable land has dimensions {tuple(var.dims)}; a land "
                         f"mask lies on (y, x), 1 on land and 0 on water")
    values = var.transpose("y", "x").values
    if values.dtype.kind not in "biuf" or not np.all((values == 0) | (values == 1)):
        shown = np.unique(values[~((values == 0) | (values == 1))])[:3] \
            if values.dtype.kind in "biuf" else values.dtype
        raise ValidationError(f"{where}: variable land holds {shown!r}; a land mask holds 0 "
                              f"(water) and 1 (land) only (flag_values [0, 1]); rewrite it "
                              f"as 0/1")
    return values != 0
