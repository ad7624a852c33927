"""Figures from stored datasets (plotting never computes; it reads a Dataset).

* :func:`plot_density_panels` — Fig. 1 style: density at chosen times.
* :func:`plot_sensors_over_density` — Fig. 3 style: agent positions over the PDF.
* :func:`plot_dataset` — a quick look at any adjointdoc NetCDF file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_density_panels", "plot_sensors_over_density", "plot_dataset", "save_figure"]


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path) -> Path:
    """Save atomically (temporary file, then rename) and close the figure."""
    import os
    import tempfile

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=130, bbox_inches="tight")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
        _mpl().close(fig)
    return path


def _nearest(ds, t):
    return int(np.argmin(np.abs(ds.time.values - t)))


def plot_density_panels(ds, times, path, title: str | None = None) -> Path:
    """Density of ``ds`` at the given times (hours), one panel each."""
    plt = _mpl()
    fig, axes = plt.subplots(1, len(times), figsize=(4.2 * len(times), 3.8), squeeze=False)
    x, y = ds.x.values, ds.y.values
    vmax = float(ds.density.max())
    for ax, t, letter in zip(axes[0], times, "abcdefgh", strict=False):
        k = _nearest(ds, t)
        im = ax.pcolormesh(x, y, ds.density.values[k], shading="auto", cmap="viridis",
                           vmin=0, vmax=vmax)
        ax.set_aspect("equal")
        ax.set_title(f"({letter}) t = {ds.time.values[k]:.0f} h")
        ax.set_xlabel("x (km)")
    axes[0][0].set_ylabel("y (km)")
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.85, label="density (km$^{-2}$)")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def plot_sensors_over_density(ds, agents, times, path, title: str | None = None) -> Path:
    """Agent positions (diamonds) over the density at the given times (hours)."""
    plt = _mpl()
    fig, axes = plt.subplots(1, len(times), figsize=(4.2 * len(times), 3.8), squeeze=False)
    x, y = ds.x.values, ds.y.values
    for ax, t, letter in zip(axes[0], times, "abcdefgh", strict=False):
        k = _nearest(ds, t)
        d = ds.density.values[k]
        # optimal densities concentrate into narrow ridges; clip the colour scale
        # at a high percentile so the rest of the PDF stays visible
        ax.pcolormesh(x, y, d, shading="auto", cmap="YlGn", vmin=0,
                      vmax=float(np.percentile(d, 99.5)) or None)
        ka = int(np.argmin(np.abs(agents.time.values - t)))
        ax.plot(agents.x.values[ka], agents.y.values[ka], "D", ms=4, color="tab:blue",
                mec="navy", mew=0.5)
        ax.set_xlim(0, float(ds.x.values[-1] + 0.5 * (ds.x.values[1] - ds.x.values[0])))
        ax.set_ylim(0, float(ds.y.values[-1] + 0.5 * (ds.y.values[1] - ds.y.values[0])))
        ax.set_aspect("equal")
        ax.set_title(f"({letter}) t = {ds.time.values[k]:.0f} h")
        ax.set_xlabel("x (km)")
    axes[0][0].set_ylabel("y (km)")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def plot_dataset(ds, path) -> Path:
    """Quick look: density panels for a solution file, tracks for an agents file."""
    if "density" in ds.variables:
        t = ds.time.values
        times = [t[0], t[len(t) // 2], t[-1]]
        return plot_density_panels(ds, times, path, title=str(ds.attrs.get("method", "")))
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(5, 4.5))
    ax.plot(ds.x.values, ds.y.values, lw=0.5)
    ax.plot(ds.x.values[-1], ds.y.values[-1], "D", ms=3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (km)")
    ax.set_ylabel("y (km)")
    return save_figure(fig, path)
