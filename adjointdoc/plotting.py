"""Figures from stored datasets (plotting never computes; it reads a Dataset).

* :func:`plot_density_panels` — Fig. 1 style: density at chosen times.
* :func:`plot_sensors_over_density` — Fig. 3 style: agent positions over the PDF.
* :func:`plot_agent_tracks` — the tracks of an agents file.
* :func:`plot_dataset` — a quick look at any adjointdoc NetCDF file: the
  density panels of a solution, or the tracks of an agents file.

Each ``plot_*`` writes a PNG atomically; the ``*_figure`` function behind it
returns the matplotlib figure instead.

Every map draws the region's outline, labels its axes in km and has a colour
bar with units. The animation of a solution with its agents is
:mod:`adjointdoc.animation`.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

import numpy as np

from adjointdoc.atomic import atomic_path

__all__ = ["plot_density_panels", "plot_sensors_over_density", "plot_agent_tracks",
           "plot_dataset", "density_panels_figure", "sensors_over_density_figure",
           "agent_tracks_figure", "solution_title", "save_figure", "atomic_output",
           "draw_region", "region_of", "plot_random_row", "plot_heading_map"]

#: the colour scale of a density map ends at this percentile of the values shown:
#: optimal densities concentrate into narrow ridges whose few peak cells would
#: otherwise wash out the rest of the map (the colour bar marks the clipping)
CLIP_PERCENTILE = 99.5
DENSITY_LABEL = "density (km$^{-2}$)"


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
    """``(x0, x1, y0, y1)`` in km: from a grid's cell centres, or an agents file's ``grid``."""
    if "grid" in ds.attrs:
        g = json.loads(ds.attrs["grid"])
        return 0.0, float(g["Lx"]), 0.0, float(g["Ly"])
    return (*_edges(ds.x.values), *_edges(ds.y.values))


def draw_region(ax, region, *, margin: float = 0.02) -> None:
    """The region's outline (the zero-flux walls), with a small margin around it."""
    # lazy: Matplotlib loads only when a figure is drawn
    from matplotlib.patches import Rectangle

    x0, x1, y0, y1 = region
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor="0.15",
                           lw=1.2, zorder=5, label="region boundary"))
    mx, my = margin * (x1 - x0), margin * (y1 - y0)
    ax.set_xlim(x0 - mx, x1 + mx)
    ax.set_ylim(y0 - my, y1 + my)
    ax.set_aspect("equal")
    ax.set_xlabel("x (km)")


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
        raise ValueError(f"scale={scale!r} must be 'shared' or 'per_panel'")
    fig, axes = _panels(len(times), 3.9)
    x, y = ds.x.values, ds.y.values
    region = region_of(ds)
    ks = [_nearest(ds, t) for t in times]
    vmax = float(max(ds.density.values[k].max() for k in ks))
    for ax, k, letter in zip(axes[0], ks, "abcdefgh", strict=False):
        d = ds.density.values[k]
        top = vmax if scale == "shared" else _clip(d)
        im = ax.pcolormesh(x, y, d, shading="auto", cmap="viridis", vmin=0, vmax=top)
        draw_region(ax, region)
        ax.set_title(f"({letter}) t = {ds.time.values[k]:.3g} h")
        if scale == "per_panel":
            add_colorbar(fig, im, ax, DENSITY_LABEL if ax is axes[0][-1] else None,
                      extend="max" if d.max() > top else "neither")
    axes[0][0].set_ylabel("y (km)")
    if scale == "shared":
        add_colorbar(fig, im, axes[0].tolist(), DENSITY_LABEL)
    if title:
        fig.suptitle(title)
    return fig


def plot_sensors_over_density(ds, agents, times, path, title: str | None = None) -> Path:
    """Write :func:`sensors_over_density_figure` to the PNG ``path``."""
    return save_figure(sensors_over_density_figure(ds, agents, times, title), path)


def sensors_over_density_figure(ds, agents, times, title: str | None = None):
    """Agent positions (diamonds) over the density at the given times (hours).

    One colour scale serves every panel, so that the panels compare directly:
    a square-root scale from 0 to the :data:`CLIP_PERCENTILE` of all the
    values shown. The square root keeps the smooth initial density visible next
    to the concentrated optimum, and the clipping is marked on the colour bar.
    """
    # lazy: Matplotlib loads only when a figure is drawn
    from matplotlib.lines import Line2D

    fig, axes = _panels(len(times), 4.3)
    x, y = ds.x.values, ds.y.values
    region = region_of(ds)
    ks = [_nearest(ds, t) for t in times]
    norm = sqrt_norm(np.stack([ds.density.values[k] for k in ks]))
    n = agents.sizes["agent"]
    for ax, k, letter in zip(axes[0], ks, "abcdefgh", strict=False):
        im = ax.pcolormesh(x, y, ds.density.values[k], shading="auto", cmap="YlGn", norm=norm)
        ka = int(np.argmin(np.abs(agents.time.values - ds.time.values[k])))
        ax.plot(agents.x.values[ka], agents.y.values[ka], "D", ms=4, color="tab:blue",
                mec="navy", mew=0.5, zorder=6)
        draw_region(ax, region)
        ax.set_title(f"({letter}) t = {ds.time.values[k]:.3g} h")
    axes[0][0].set_ylabel("y (km)")
    add_colorbar(fig, im, axes[0].tolist(), f"{DENSITY_LABEL}, square-root scale",
              extend="max", ticks=sqrt_ticks(norm.vmax))
    handles = [Line2D([], [], ls="none", marker="D", ms=5, color="tab:blue", mec="navy",
                      mew=0.5, label=f"sensor (AUV) positions, N = {n}"),
               Line2D([], [], color="0.15", lw=1.2, label="region boundary")]
    fig.legend(handles=handles, loc="outside lower center", ncol=2, frameon=False)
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

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.2, 5.2), layout="compressed")
    x, y = ds.x.values, ds.y.values  # (time, agent)
    n = x.shape[1]
    # a continuous map: neighbouring indices get neighbouring colours, but no
    # colour repeats, as the 10 colours of the default cycle do beyond 10 agents
    cmap = plt.get_cmap("turbo")
    norm = Normalize(0, max(n - 1, 1))
    for i in range(n):
        ax.plot(x[:, i], y[:, i], lw=1.0, color=cmap(norm(i)), alpha=0.85)
    ax.plot(x[0], y[0], "o", ms=4, mfc="white", mec="black", mew=0.8, ls="none",
            label="start", zorder=6)
    ax.plot(x[-1], y[-1], "X", ms=5, color="black", ls="none", label="end", zorder=6)
    draw_region(ax, region_of(ds))
    ax.set_ylabel("y (km)")
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, shrink=0.8, pad=0.02, label="agent index")
    fig.legend(loc="outside lower center", ncol=3, frameon=False)
    t = ds.time.values
    case = ds.attrs.get("case")
    ax.set_title(title or f"Tracks of {n} agents, t = {t[0]:.3g} to {t[-1]:.3g} h"
                 + (f" ({case})" if case else ""))
    return fig


def plot_dataset(ds, path) -> Path:
    """Quick look: density panels for a solution file, tracks for an agents file."""
    if "density" in ds.variables:
        t = ds.time.values
        times = [t[0], t[len(t) // 2], t[-1]]
        return plot_density_panels(ds, times, path, title=solution_title(ds), scale="per_panel")
    return plot_agent_tracks(ds, path)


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
    """DOC / uniform and static optimum / uniform against the heading concentration.

    Parameters
    ----------
    ds : xarray.Dataset
        A study Dataset with dims (heading_kappa, variant, case) and the cases
        ``uniform``, ``static_optimum`` and ``doc_adjoint``.
    """
    plt = pyplot()
    P = ds.P_t
    uni = P.sel(case="uniform")
    kappa = ds.heading_kappa.values
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True, layout="constrained")
    for ax, case, title in ((axes[0], "doc_adjoint", "DOC (adjoint) / uniform"),
                            (axes[1], "static_optimum", "static optimum / uniform")):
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
    axes[1].legend(fontsize=8, title="heading law over the 12 h")
    g = json.loads(ds.attrs["scenario"])
    fig.suptitle(f"When does dynamic DOC pay? (one heading mode, uniform baseline calibrated to "
                 f"0.2978; {g['nx']} x {g['ny']} grid)")
    return save_figure(fig, path)
