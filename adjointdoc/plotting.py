"""Figures from stored datasets (plotting never computes; it reads a Dataset).

* :func:`plot_density_panels` — Fig. 1 style: density at chosen times.
* :func:`plot_sensors_over_density` — Fig. 3 style: agent positions over the PDF.
* :func:`plot_agent_tracks` — the tracks of an agents file.
* :func:`plot_study` — P_t of a parameter study against its first swept key.
* :func:`plot_dataset` — a quick look at any adjointdoc NetCDF file: the
  density panels of a solution, the tracks of an agents file, or the lines of
  a study.

Each ``plot_*`` writes a PNG atomically; the ``*_figure`` function behind it
returns the matplotlib figure instead.

Every map draws the region's outline, labels its axes in the units of the
file's coordinates (km for the files adjointdoc writes) and has a colour bar with
the density's units. A file with a ``land`` mask (1 on land, on (y, x)) has its
land cells drawn in :data:`LAND_COLOUR` over the density, whose colour scale
stays the one of the density alone. A density is checked first
(:func:`adjointdoc.io.check_density_layout`), agent tracks too
(:func:`adjointdoc.io.agent_tracks`), so a file the figure cannot show is an
error naming the problem, not a broken or empty figure. The animation of a
solution with its agents is :mod:`adjointdoc.animation`.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from pathlib import Path

import numpy as np

from adjointdoc.atomic import atomic_path
from adjointdoc.errors import ValidationError
from adjointdoc.solution_check import (
    agent_tracks,
    check_agents_over,
    check_density_layout,
    is_agents_dataset,
    stored_land,
)

__all__ = ["plot_density_panels", "plot_sensors_over_density", "plot_agent_tracks",
           "plot_dataset", "density_panels_figure", "sensors_over_density_figure",
           "agent_tracks_figure", "solution_title", "save_figure", "atomic_output",
           "draw_region", "region_of", "plot_random_row", "plot_heading_map", "plot_study",
           "study_figure", "is_study_dataset", "density_label", "coordinate_units",
           "unit_text", "draw_land", "LAND_COLOUR"]

#: the colour scale of a density map ends at this percentile of the values shown:
#: optimal densities concentrate into narrow ridges whose few peak cells would
#: otherwise wash out the rest of the map (the colour bar marks the clipping)
CLIP_PERCENTILE = 99.5
DENSITY_LABEL = "density (km$^{-2}$)"
#: a study figure shows at most this many panels (values of its second dimension)
MAX_STUDY_PANELS = 6
#: the solid colour of land cells on every map
LAND_COLOUR = "tan"


def draw_land(ax, ds, land: np.ndarray | None = None):
    """Draw the land cells of ``ds`` (or of the mask ``land``) in :data:`LAND_COLOUR`.

    The cells are one mesh over the density (``zorder`` 2, below the region's
    outline and the agents), with the water cells masked out: the density's
    own mesh, norm and colour bar are untouched. Returns the mesh, or None
    without land.
    """
    # lazy: Matplotlib loads only when a figure is drawn
    from matplotlib.colors import ListedColormap

    mask = stored_land(ds) if land is None else np.asarray(land, dtype=bool)
    if mask is None or not mask.any():
        return None
    cells = np.ma.masked_array(np.ones(mask.shape), mask=~mask)
    return ax.pcolormesh(ds.x.values, ds.y.values, cells, shading="auto",
                         cmap=ListedColormap([LAND_COLOUR]), vmin=0.0, vmax=1.0, zorder=2,
                         label="land")


def _land_handle():
    """The legend entry of the land cells."""
    # lazy: Matplotlib loads only when a figure is drawn
    from matplotlib.patches import Patch

    return Patch(facecolor=LAND_COLOUR, edgecolor="none", label="land")


def unit_text(units: str) -> str:
    """A UDUNITS spelling for a label: ``"km h-1"`` -> ``"km h$^{-1}$"``, ``"1"`` stays."""
    return re.sub(r"([A-Za-z])(-?\d+)\b", r"\1$^{\2}$", str(units))


def coordinate_units(ds, name: str = "x") -> str:
    """The units of a map coordinate (``units`` attribute; km when the file names none)."""
    return str(ds[name].attrs.get("units", "km")) if name in ds.variables else "km"


def density_label(ds) -> str:
    """``"density (<units>)"`` from the density's ``units`` attribute (km-2 by default)."""
    units = ds["density"].attrs.get("units", "km-2") if "density" in ds.variables else "km-2"
    return f"density ({unit_text(units)})"


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend: adjointdoc draws files, never windows."""
    # lazy: Matplotlib loads only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    # lazy: Matplotlib loads only when a figure is drawn
    import matplotlib.pyplot as plt

    return plt


@contextlib.contextmanager
def atomic_output(path):
    """Yield a temporary path with ``path``'s suffix; it replaces ``path`` on success.

    Writers that pick the format from the file name (matplotlib, Pillow,
    ffmpeg) need the real suffix; :func:`adjointdoc.io.atomic_path` supplies
    the temporary file in the target's folder and the rename.
    """

    path = Path(path)
    with atomic_path(path) as tmp:
        named = f"{tmp}{path.suffix}"
        try:
            yield named
            os.replace(named, tmp)
        finally:
            if os.path.exists(named):
                os.unlink(named)


def save_figure(fig, path) -> Path:
    """Save atomically (temporary file, then rename) and close the figure."""
    try:
        with atomic_output(path) as tmp:
            fig.savefig(tmp, dpi=130, bbox_inches="tight")
    finally:
        pyplot().close(fig)
    return Path(path)


def _panels(n: int, height: float):
    """A row of ``n`` map panels; the compressed layout suits their fixed aspect."""
    fig, axes = pyplot().subplots(1, n, figsize=(4.3 * n, height), squeeze=False,
                                  layout="compressed")
    # more room above the panel titles: the default lets the suptitle touch them
    fig.get_layout_engine().set(h_pad=0.08)
    return fig, axes


def _nearest(ds, t):
    return int(np.argmin(np.abs(ds.time.values - t)))


def _edges(c: np.ndarray) -> tuple[float, float]:
    """Region bounds along one axis from its cell centres."""
    h = float(c[1] - c[0]) if len(c) > 1 else 1.0
    return float(c[0] - 0.5 * h), float(c[-1] + 0.5 * h)


def region_of(ds) -> tuple[float, float, float, float]:
    """``(x0, x1, y0, y1)``: from a grid's cell centres, or an agents file's ``grid`` (km)."""
    if is_agents_dataset(ds) and "density" not in ds.variables:
        t = agent_tracks(ds)
        return 0.0, t.Lx, 0.0, t.Ly
    return (*_edges(ds.x.values), *_edges(ds.y.values))


def draw_region(ax, region, *, margin: float = 0.02, units: str = "km") -> None:
    """The region's outline (the zero-flux walls), with a small margin around it; the
    x axis labelled in ``units``."""
    # lazy: Matplotlib loads only when a figure is drawn
    from matplotlib.patches import Rectangle

    x0, x1, y0, y1 = region
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor="0.15",
                           lw=1.2, zorder=5, label="region boundary"))
    mx, my = margin * (x1 - x0), margin * (y1 - y0)
    ax.set_xlim(x0 - mx, x1 + mx)
    ax.set_ylim(y0 - my, y1 + my)
    ax.set_aspect("equal")
    ax.set_xlabel(f"x ({unit_text(units)})")


def add_colorbar(fig, mappable, ax, label, extend="neither", ticks=None, cax=None):
    """A colour bar beside ``ax`` (an axes or a list), or in ``cax``; ticks in powers of ten."""
    # lazy: Matplotlib loads only when a figure is drawn
    from matplotlib.ticker import ScalarFormatter

    where = {"cax": cax} if cax is not None else {"ax": ax, "shrink": 0.8, "pad": 0.02}
    cb = fig.colorbar(mappable, extend=extend, label=label, ticks=ticks, **where)
    fmt = ScalarFormatter(useMathText=True)
    fmt.set_powerlimits((-2, 3))  # 0.0015 -> 1.5 with "x 10^-3" on top of the bar
    cb.ax.yaxis.set_major_formatter(fmt)
    return cb


def sqrt_ticks(vmax: float, n: int = 5) -> np.ndarray:
    """Round ticks evenly spaced on a square-root colour scale from 0 to ``vmax``."""
    raw = np.linspace(0.0, np.sqrt(vmax), n) ** 2
    digits = -int(np.floor(np.log10(vmax))) + 1
    return np.unique(np.round(raw, digits))


def sqrt_norm(values):
    """A square-root colour scale from 0 to the :data:`CLIP_PERCENTILE` of ``values``."""
    # lazy: Matplotlib loads only when a figure is drawn
    from matplotlib.colors import PowerNorm

    return PowerNorm(0.5, vmin=0.0, vmax=_clip(values))


def _clip(values) -> float:
    v = float(np.percentile(np.asarray(values), CLIP_PERCENTILE))
    return v if v > 0 else float(np.max(values)) or 1.0


def solution_title(ds) -> str:
    """What a solution file holds: its title, then P_t, status, grid and N."""
    a = ds.attrs
    head = str(a.get("title") or a.get("method") or "adjointdoc solution")
    bits = []
    if "P_t" in a:
        bits.append(f"P_t = {float(a['P_t']):.4f}")
    if "status" in a:
        n = ds.sizes.get("iteration", 0) - 1
        bits.append(f"{a['status']}" + (f" after {n} iterations" if n >= 0 else ""))
    bits.append(f"{ds.sizes['x']} x {ds.sizes['y']} grid")
    with contextlib.suppress(KeyError, TypeError, ValueError):
        bits.append(f"N = {json.loads(a['scenario'])['n_agents']} agents")
    return f"{head}\n{', '.join(bits)}"


def plot_density_panels(ds, times, path, title: str | None = None, *,
                        scale: str = "shared") -> Path:
    """Write :func:`density_panels_figure` to the PNG ``path``."""
    return save_figure(density_panels_figure(ds, times, title, scale=scale), path)


def density_panels_figure(ds, times, title: str | None = None, *, scale: str = "shared"):
    """Density of ``ds`` at the given times (hours), one panel each.

    Parameters
    ----------
    ds : xarray.Dataset
        With ``density`` on ``(time, y, x)``.
    times : sequence of float
        Hours; each panel shows the stored time nearest to one of them.
    title : str, optional
    scale : {"shared", "per_panel"}
        ``"shared"``: one linear colour scale from 0 to the largest value shown,
        for densities whose panels compare directly (Fig. 1: one blob
        sheared). ``"per_panel"``: a scale and colour bar per panel, from 0 to
        the panel's own :data:`CLIP_PERCENTILE`, so that a smooth start and a
        concentrated optimum both show their structure.

    Returns
    -------
    matplotlib.figure.Figure
    """
    if scale not in ("shared", "per_panel"):
        raise ValidationError(f"scale={scale!r} must be 'shared' or 'per_panel'")
    dens = _density(ds)
    land = stored_land(ds)
    fig, axes = _panels(len(times), 3.9)
    x, y = ds.x.values, ds.y.values
    region, units, label = region_of(ds), coordinate_units(ds), density_label(ds)
    ks = [_nearest(ds, t) for t in times]
    vmax = float(max(dens[k].max() for k in ks))
    for ax, k, letter in zip(axes[0], ks, "abcdefgh", strict=False):
        d = dens[k]
        top = vmax if scale == "shared" else _clip(d)
        im = ax.pcolormesh(x, y, d, shading="auto", cmap="viridis", vmin=0, vmax=top)
        draw_land(ax, ds, land)
        draw_region(ax, region, units=units)
        ax.set_title(f"({letter}) t = {ds.time.values[k]:.3g} {_time_units(ds)}")
        if scale == "per_panel":
            add_colorbar(fig, im, ax, label if ax is axes[0][-1] else None,
                      extend="max" if d.max() > top else "neither")
    axes[0][0].set_ylabel(f"y ({unit_text(coordinate_units(ds, 'y'))})")
    if scale == "shared":
        add_colorbar(fig, im, axes[0].tolist(), label)
    if land is not None and land.any():
        fig.legend(handles=[_land_handle()], loc="outside lower center", frameon=False)
    if title:
        fig.suptitle(title)
    return fig


def plot_sensors_over_density(ds, agents, times, path, title: str | None = None) -> Path:
    """Write :func:`sensors_over_density_figure` to the PNG ``path``."""
    return save_figure(sensors_over_density_figure(ds, agents, times, title), path)


def sensors_over_density_figure(ds, agents, times, title: str | None = None):
    """Agent positions (diamonds) over the density at the given times (hours).

    The agents must be on the solution's region and recorded at the times shown
    (:func:`adjointdoc.io.check_agents_over`).

    One colour scale serves every panel, so that the panels compare directly:
    a square-root scale from 0 to the :data:`CLIP_PERCENTILE` of all the
    values shown. The square root keeps the smooth initial density visible next
    to the concentrated optimum, and the clipping is marked on the colour bar.
    """
    # lazy: Matplotlib loads only when a figure is drawn
    from matplotlib.lines import Line2D

    dens = _density(ds)
    land = stored_land(ds)
    tracks = agent_tracks(agents)
    ks = [_nearest(ds, t) for t in times]
    check_agents_over(tracks, ds, times=ds.time.values[ks])
    fig, axes = _panels(len(times), 4.3)
    x, y = ds.x.values, ds.y.values
    region = region_of(ds)
    norm = sqrt_norm(np.stack([dens[k] for k in ks]))
    n = tracks.n_agents
    for ax, k, letter in zip(axes[0], ks, "abcdefgh", strict=False):
        im = ax.pcolormesh(x, y, dens[k], shading="auto", cmap="YlGn", norm=norm)
        draw_land(ax, ds, land)
        ka = int(np.argmin(np.abs(tracks.time - ds.time.values[k])))
        ax.plot(tracks.x[ka], tracks.y[ka], "D", ms=4, color="tab:blue",
                mec="navy", mew=0.5, zorder=6)
        draw_region(ax, region)
        ax.set_title(f"({letter}) t = {ds.time.values[k]:.3g} h")
    axes[0][0].set_ylabel("y (km)")
    add_colorbar(fig, im, axes[0].tolist(), f"{density_label(ds)}, square-root scale",
              extend="max", ticks=sqrt_ticks(norm.vmax))
    handles = [Line2D([], [], ls="none", marker="D", ms=5, color="tab:blue", mec="navy",
                      mew=0.5, label=f"sensor (AUV) positions, N = {n}"),
               Line2D([], [], color="0.15", lw=1.2, label="region boundary")]
    if land is not None and land.any():
        handles.append(_land_handle())
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), frameon=False)
    if title:
        fig.suptitle(title)
    return fig


def plot_agent_tracks(ds, path, title: str | None = None) -> Path:
    """Write :func:`agent_tracks_figure` to the PNG ``path``."""
    return save_figure(agent_tracks_figure(ds, title), path)


def agent_tracks_figure(ds, title: str | None = None):
    """Tracks of an agents file: one colour per agent, start and end marked."""
    # lazy: Matplotlib loads only when a figure is drawn
    from matplotlib.colors import Normalize

    tracks = agent_tracks(ds)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.2, 5.2), layout="compressed")
    x, y = tracks.x, tracks.y  # (agent_time, agent)
    n = tracks.n_agents
    # a continuous map: neighbouring indices get neighbouring colours, but no
    # colour repeats, as the 10 colours of the default cycle do beyond 10 agents
    cmap = plt.get_cmap("turbo")
    norm = Normalize(0, max(n - 1, 1))
    for i in range(n):
        ax.plot(x[:, i], y[:, i], lw=1.0, color=cmap(norm(i)), alpha=0.85)
    ax.plot(x[0], y[0], "o", ms=4, mfc="white", mec="black", mew=0.8, ls="none",
            label="start", zorder=6)
    ax.plot(x[-1], y[-1], "X", ms=5, color="black", ls="none", label="end", zorder=6)
    draw_region(ax, (0.0, tracks.Lx, 0.0, tracks.Ly))
    ax.set_ylabel("y (km)")
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, shrink=0.8, pad=0.02, label="agent index")
    fig.legend(loc="outside lower center", ncol=3, frameon=False)
    t = tracks.time
    case = ds.attrs.get("case")
    ax.set_title(title or f"Tracks of {n} agents, t = {t[0]:.3g} to {t[-1]:.3g} h"
                 + (f" ({case})" if case else ""))
    return fig


def is_study_dataset(ds) -> bool:
    """Whether ``ds`` is a study result (``P_t`` on the swept keys and ``case``)."""
    return "P_t" in ds.data_vars and "case" in ds["P_t"].dims


def plot_study(ds, path, title: str | None = None) -> Path:
    """Write :func:`study_figure` to the PNG ``path``."""
    return save_figure(study_figure(ds, title), path)


def study_figure(ds, title: str | None = None):
    """P_t of a study against its first swept key, one line per case (method).

    With a second dimension (another swept key, or ``variant``), one panel per value
    of it (at most :data:`MAX_STUDY_PANELS`); further dimensions are shown at their
    first value, which the title names. Text coordinates (variants) are spread evenly
    along the axis.

    Parameters
    ----------
    ds : xarray.Dataset
        A study result (:func:`adjointdoc.studies.run_study`, or its NetCDF file).
    title : str, optional
        Default: the study's name.
    """
    if not is_study_dataset(ds):
        raise ValidationError(f"a study figure needs P_t on (..., case); the dataset has "
                              f"variables {sorted(map(str, ds.data_vars))}")
    P = ds["P_t"]
    dims = [d for d in P.dims if d != "case"]
    cases = [str(c) for c in ds["case"].values]
    plt = pyplot()
    xdim = dims[0] if dims else None
    rest = dims[1:]
    panels = [{}] if not rest else [{rest[0]: v} for v in
                                    ds[rest[0]].values[:MAX_STUDY_PANELS]]
    fixed = {d: ds[d].values[0] for d in rest[1:]}
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.0), squeeze=False,
                             sharey=True, layout="constrained")
    for ax, sel in zip(axes[0], panels, strict=True):
        sub = P.sel({**sel, **fixed})
        if xdim is None:
            xs, ticks = np.arange(len(cases)), None
        else:
            xv = ds[xdim].values
            numeric = xv.dtype.kind in "fiu"
            xs = xv if numeric else np.arange(len(xv))
            ticks = None if numeric else [str(v) for v in xv]
        for m in cases:
            line = sub.sel(case=m).values
            if xdim is None:
                ax.plot([cases.index(m)], [float(line)], "o", label=m)
            else:
                ax.plot(xs, line, "o-", label=m)
        if ticks is not None:
            ax.set_xticks(xs, ticks)
        elif xdim is not None and xs.dtype.kind in "iu" and xs.size <= 12:
            ax.set_xticks(xs, [str(v) for v in xs])  # counts: ticks at the swept values
        if xdim is None:
            ax.set_xticks(xs, cases)
        units = ds[xdim].attrs.get("units") if xdim else None
        ax.set_xlabel(f"{xdim} ({unit_text(units)})" if units else (xdim or "case"))
        ax.set_title(", ".join(f"{k} = {v}" for k, v in sel.items()), fontsize=10)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("P$_t$ (1)")
    axes[0][-1].legend(fontsize=8, title="case")
    head = title or f"P$_t$ of study {ds.attrs.get('name', '')}".rstrip()
    notes = []
    if fixed:
        notes.append(", ".join(f"{k} = {v}" for k, v in fixed.items()))
    if rest and ds.sizes[rest[0]] > MAX_STUDY_PANELS:
        notes.append(f"first {MAX_STUDY_PANELS} of {ds.sizes[rest[0]]} values of {rest[0]}")
    fig.suptitle(head + (f" ({'; '.join(notes)})" if notes else ""))
    return fig


def plot_dataset(ds, path) -> Path:
    """Quick look: density panels for a solution file, tracks for an agents file, the
    lines of a study file.

    Raises
    ------
    ValidationError
        If ``ds`` is none of these, or holds a density or tracks the figure cannot
        show (see :func:`adjointdoc.io.check_density_layout` and
        :func:`adjointdoc.io.agent_tracks`).
    """
    if "density" in ds.variables:
        check_density_layout(ds)
        t = ds.time.values
        times = [t[0], t[len(t) // 2], t[-1]]
        return plot_density_panels(ds, times, path, title=solution_title(ds), scale="per_panel")
    if is_agents_dataset(ds):
        return plot_agent_tracks(ds, path)
    if is_study_dataset(ds):
        return plot_study(ds, path)
    raise ValidationError(
        f"the dataset holds neither a density (solution file), agent tracks nor a study's "
        f"P_t (variables found: {sorted(map(str, ds.data_vars))}); give a file written by "
        f"adjointdoc"
    )


def _density(ds) -> np.ndarray:
    """The checked density of ``ds`` as a (time, y, x) array."""
    check_density_layout(ds)
    return ds["density"].transpose("time", "y", "x").values


def _time_units(ds) -> str:
    return str(ds["time"].attrs.get("units", "h"))


def plot_random_row(rows, path, *, seeded: float | None = None, uniform: float | None = None,
                    paper: float = 0.2122) -> Path:
    """The random baseline's P_t over seeds, one strip per reading.

    Parameters
    ----------
    rows : list of adjointdoc.baselines.RandomRow
    path : path of the PNG
    seeded : float, optional
        P_t of Table I's seeded draw (marked).
    uniform : float, optional
        The uniform baseline (a reference line).
    paper : float
        The paper's random row, 0.2122 (a reference line).
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(10.5, 0.55 * len(rows) + 1.8), layout="constrained")
    for i, r in enumerate(rows):
        ax.scatter(r.P_t, np.full(r.P_t.size, i), s=14, color="tab:blue", alpha=0.7,
                   label="one seed" if i == 0 else None)
        ax.plot([r.mean], [i], marker="|", markersize=16, color="k",
                label="mean over seeds" if i == 0 else None)
    ax.axvline(paper, color="tab:red", ls="--", label=f"paper's random row {paper}")
    if uniform is not None:
        ax.axvline(uniform, color="tab:green", ls=":", label=f"uniform baseline {uniform:.4f}")
    if seeded is not None:
        ax.plot([seeded], [0], marker="*", markersize=12, color="tab:orange", ls="none",
                label=f"Table I's seeded draw {seeded:.4f}")
    ax.set_yticks(range(len(rows)), [r.reading for r in rows])
    ax.invert_yaxis()
    ax.set_xlabel("P$_t$ of the random mixture (1)")
    n = rows[0].P_t.size if rows else 0
    ax.set_title(f"The random baseline over {n} seeds, per reading of\n\"random initial "
                 f"values\"", fontsize=11)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return save_figure(fig, path)


def plot_heading_map(ds, path) -> Path:
    """DOC from each start and the static optimum, over uniform, against the heading
    concentration.

    Parameters
    ----------
    ds : xarray.Dataset
        A study Dataset with dims (heading_kappa, variant, case), the case
        ``uniform`` and any of ``doc_adjoint`` (DOC from the random deployment),
        ``doc_from_static`` (DOC from the static optimum) and ``static_optimum``,
        one panel each.
    """
    plt = pyplot()
    P = ds.P_t
    uni = P.sel(case="uniform")
    kappa = ds.heading_kappa.values
    titles = {"doc_adjoint": "DOC from the random deployment / uniform",
              "doc_from_static": "DOC from the static optimum / uniform",
              "static_optimum": "static optimum / uniform"}
    panels = [(c, t) for c, t in titles.items() if c in ds.case.values]
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4.2), sharey=True,
                             layout="constrained", squeeze=False)
    axes = axes[0]
    for ax, (case, title) in zip(axes, panels, strict=True):
        for v in ds.variant.values:
            ax.plot(kappa, (P.sel(case=case, variant=v) / uni.sel(variant=v)).values,
                    marker="o", label=str(v).replace("_", " "))
        ax.axhline(1.0, color="0.6", lw=0.8)
        ax.axhline(0.4348 / 0.2978, color="tab:red", ls="--", lw=0.8,
                   label="paper's DOC / uniform (1.46)")
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xticks(kappa, [f"{k:g}" for k in kappa])
        ax.set_xlabel("heading concentration kappa (1)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("P$_t$ ratio to the uniform baseline (1)")
    axes[-1].legend(fontsize=8, title="heading law over the 12 h")
    g = json.loads(ds.attrs["scenario"])
    fig.suptitle(f"When does dynamic DOC pay? (one heading mode, uniform baseline calibrated to "
                 f"0.2978; {g['nx']} x {g['ny']} grid)")
    return save_figure(fig, path)
