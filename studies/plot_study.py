"""Plot a study Dataset: P_t against the first swept key, one line per case (method).

Usage, from the repository root, after ``adjointdoc study studies/NAME.toml``::

    python studies/plot_study.py study_output/pt_vs_n/pt_vs_n.nc

Writes ``NAME.png`` next to the NetCDF file. With two swept keys named ``nx``
and ``ny`` (grid_convergence.toml) the diagonal nx = ny is plotted against the
cell size; with any other second key, one panel per value of it.
"""

# %% imports
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import FixedLocator, NullLocator, ScalarFormatter  # noqa: E402

from adjointdoc.io import read_netcdf  # noqa: E402
from adjointdoc.plotting import save_figure  # noqa: E402


def integer_ticks(ax, values) -> None:
    """Ticks at the swept values themselves when they are integers (N, gamma, nx)."""
    values = np.asarray(values)
    if values.dtype.kind not in "iu":
        return
    ax.xaxis.set_major_locator(FixedLocator(values))
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.xaxis.set_minor_locator(NullLocator())


def figure(ds):
    """The figure of a study Dataset (P_t on ``(swept keys..., case)``)."""
    dims = [d for d in ds.P_t.dims if d != "case"]
    cases = [str(m) for m in ds.case.values]

    # %% grid convergence: the diagonal of the (nx, ny) product
    if dims[:2] == ["nx", "ny"]:
        n = np.intersect1d(ds.nx.values, ds.ny.values)
        fig, ax = plt.subplots(figsize=(5.5, 4))
        for m in cases:
            p = [float(ds.P_t.sel(nx=k, ny=k, case=m)) for k in n]
            ax.plot(n, p, "o-", label=m)
        ax.set(xscale="log", xlabel="nx = ny", ylabel="P_t", title=ds.attrs.get("name", ""))
        integer_ticks(ax, n)
        ax.legend()
    # %% one panel per value of the second key (if any)
    else:
        x = dims[0]
        rest = dims[1:]
        panels = [{}] if not rest else [{rest[0]: v} for v in ds[rest[0]].values]
        fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), squeeze=False)
        axes = axes[0]
        for ax, sel in zip(axes, panels, strict=True):
            sub = ds.P_t.sel(sel)
            for m in cases:
                line = sub.sel(case=m)
                if line.ndim > 1:  # further swept keys: their first value
                    line = line.isel({d: 0 for d in line.dims if d != x})
                ax.plot(ds[x].values, line.values, "o-", label=m)
            title = ", ".join(f"{k} = {v}" for k, v in sel.items()) or ds.attrs.get("name", "")
            ax.set(xlabel=x, ylabel="P_t", title=title)
            if x == "n_agents":
                ax.set_xscale("log")
            integer_ticks(ax, ds[x].values)
            ax.legend()
    fig.tight_layout()
    return fig


def plot(path: Path) -> Path:
    """Read ``path`` and write ``NAME.png`` next to it."""
    png = save_figure(figure(read_netcdf(path)), Path(path).with_suffix(".png"))
    print(f"wrote {png}")
    return png


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python studies/plot_study.py STUDY.nc")
    plot(Path(sys.argv[1]))
