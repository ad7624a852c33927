"""Plot a study Dataset: P_t against the first swept key, one line per method.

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

from adjointdoc.io import read_netcdf  # noqa: E402


def plot(path: Path) -> Path:
    # %% read
    ds = read_netcdf(path)
    dims = [d for d in ds.P_t.dims if d != "method"]
    methods = [str(m) for m in ds.method.values]

    # %% grid convergence: the diagonal of the (nx, ny) product
    if dims[:2] == ["nx", "ny"]:
        n = np.intersect1d(ds.nx.values, ds.ny.values)
        fig, ax = plt.subplots(figsize=(5.5, 4))
        for m in methods:
            p = [float(ds.P_t.sel({"nx": k, "ny": k, "method": m})) for k in n]
            ax.plot(n, p, "o-", label=m)
        ax.set(xscale="log", xlabel="nx = ny", ylabel="P_t", title=ds.attrs.get("name", ""))
        ax.legend()
        axes = [ax]
    # %% one panel per value of the second key (if any)
    else:
        x = dims[0]
        rest = dims[1:]
        panels = [{}] if not rest else [{rest[0]: v} for v in ds[rest[0]].values]
        fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), squeeze=False)
        axes = axes[0]
        for ax, sel in zip(axes, panels, strict=True):
            sub = ds.P_t.sel(sel)
            for m in methods:
                line = sub.sel({"method": m})
                if line.ndim > 1:  # further swept keys: their first value
                    line = line.isel({d: 0 for d in line.dims if d != x})
                ax.plot(ds[x].values, line.values, "o-", label=m)
            title = ", ".join(f"{k} = {v}" for k, v in sel.items()) or ds.attrs.get("name", "")
            ax.set(xlabel=x, ylabel="P_t", title=title)
            if x == "n_agents":
                ax.set_xscale("log")
            ax.legend()
    # %% save
    fig.tight_layout()
    png = Path(path).with_suffix(".png")
    fig.savefig(png, dpi=120)
    print(f"wrote {png}")
    return png


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python studies/plot_study.py STUDY.nc")
    plot(Path(sys.argv[1]))
