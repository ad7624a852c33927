"""Fig. 3: sensor positions over the optimal PDF at t = 0, 6 and 12 h.

Usage: python paper_figures/fig3.py [OUT_DIR] [CASE]   (CASE default doc_adjoint)
Reads the files written by ``adjointdoc paper``.
"""

import sys
from pathlib import Path

from adjointdoc.io import read_netcdf
from adjointdoc.plotting import plot_sensors_over_density

# %% load
out = Path(sys.argv[1] if len(sys.argv) > 1 else "paper_output")
case = sys.argv[2] if len(sys.argv) > 2 else "doc_adjoint"
ds = read_netcdf(out / f"solution_{case}.nc", require=("density",))
agents = read_netcdf(out / f"agents_{case}.nc", require=("agent_x", "agent_y"))

# %% plot
png = plot_sensors_over_density(ds, agents, [0, 6, 12], out / f"fig3_{case}.png",
                                title=f"Sensors over the optimal PDF ({case})")
print(f"wrote {png}")
