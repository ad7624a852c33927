"""Fig. 1: a PDF moved in a circle about the centre at constant speed.

Usage: python paper_figures/fig1.py [OUT_DIR]
"""

import sys
from pathlib import Path

from adjointdoc.io import read_netcdf, write_netcdf
from adjointdoc.paper import fig1_dataset
from adjointdoc.plotting import plot_density_panels

# %% compute (or reuse) the dataset
out = Path(sys.argv[1] if len(sys.argv) > 1 else "paper_output")
path = out / "fig1.nc"
if not path.exists():
    write_netcdf(fig1_dataset(), path)
ds = read_netcdf(path)

# %% plot
png = plot_density_panels(ds, [0, 4, 6], out / "fig1.png",
                          title="PDF moved in a circle at constant speed (Fig. 1)")
print(f"wrote {png}; mass error {ds.attrs['mass_error']:.2e}")
