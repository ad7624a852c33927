"""DOC against classical optimal control: a race to 95 % of each method's best P_t.

Run from the repository root (needs ``pip install adjointdoc[classical]``)::

    nice python studies/doc_vs_classical.py             # 12.5 min measured on 2 shared cores
    python studies/doc_vs_classical.py --plot-only
    python studies/doc_vs_classical.py --ns 10 20 --coarsen 1 --tag coarsen1

For every N both methods start from the same positions and are scored on the
same fresh tracks (a seed no optimisation uses): classical on its trajectories,
DOC on N agents that follow its density. Compute writes
``study_output/doc_vs_classical/race[_TAG].nc``; the plot section reads it back
and writes ``race[_TAG].png`` next to it. See docs/studies.md for the settings
and the measured numbers.
"""

# %% settings
import argparse
import os
from pathlib import Path

# one thread for both methods: a fair clock (IPOPT's linear algebra would take a second one)
for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

OUT = Path("study_output/doc_vs_classical")
NS = (5, 10, 20, 50, 100, 200)
DOC_MAXITER = 100  # the solver's own tolerance may stop it earlier
CLASSICAL = {"n_tracks": 200, "coarsen": 6, "maxiter": 3000}
CLASSICAL_SECONDS = 240.0  # wall-time limit of one IPOPT solve (stated in the docs)
N_EVAL_TRACKS = 40000


def compute(ns=NS, coarsen=6, tag="") -> Path:
    # %% compute: one classical and one DOC solve per N, serial, P_t on fresh tracks
    from adjointdoc.classical import race
    from adjointdoc.io import write_netcdf

    ds = race(ns, doc_maxiter=DOC_MAXITER, classical={**CLASSICAL, "coarsen": coarsen},
              classical_seconds=CLASSICAL_SECONDS, n_eval_tracks=N_EVAL_TRACKS)
    ds.attrs["load_average"] = str(os.getloadavg())
    path = write_netcdf(ds, OUT / f"race{'_' + tag if tag else ''}.nc")
    print(f"crossover N = {ds.attrs['crossover_n_agents']:.1f}; wrote {path}")
    return path


def plot(path: Path) -> Path:
    # %% plot: time to the line against N, and P_t against time for every N
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from adjointdoc.classical import summarize
    from adjointdoc.io import read_netcdf

    ds = read_netcdf(path)
    frac = ds.attrs["fraction"]
    ds = summarize(ds, frac)  # the summary of the current code, also for older files
    n = ds.n_agents.values
    style = {"classical": ("o-", "C0", "classical (CasADi + IPOPT)"),
             "doc": ("s-", "C1", "DOC (adjoint)")}
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 4.2))
    for m, (fmt, col, lab) in style.items():
        a.loglog(n, ds.seconds_to_fraction.sel(solver=m), fmt, color=col, label=lab)
        a.loglog(n, ds.seconds_to_gain.sel(solver=m), fmt[0] + "--", color=col, mfc="none",
                 label=f"{lab.split(' (')[0]}: {frac:.0%} of its gain over the start")
        c.plot(n, ds.best_P_t.sel(solver=m), fmt, color=col, label=lab)
        c.plot(n, ds.P_t.sel(solver=m).isel(checkpoint=0), fmt[0] + ":", color=col, mfc="none",
               label=f"{lab.split(' (')[0]} start")
    x = ds.attrs["crossover_n_agents"]
    if x == x:
        a.axvline(x, color="grey", ls=":", label=f"crossover N = {x:.0f}")
    a.set(xlabel="number of agents N", ylabel="wall time, s",
          title=f"Time to {frac:.0%} of the method's best P_t")
    a.legend(fontsize=8)
    shades = plt.cm.viridis(np.linspace(0, 0.9, n.size))
    for i, N in enumerate(n):
        for m, ls in (("classical", "-"), ("doc", "--")):
            r = ds.sel(n_agents=N, solver=m)
            b.plot(r.seconds, r.P_t, ls, color=shades[i], label=f"N = {N}" if m == "doc" else None)
    b.set(xscale="log", xlabel="wall time, s", ylabel="P_t (fresh tracks)",
          title="P_t against time (solid classical, dashed DOC)")
    b.legend(fontsize=8)
    c.set(xscale="log", xlabel="number of agents N", ylabel="best P_t (fresh tracks)",
          title="Best P_t within the budget")
    c.legend()
    fig.tight_layout()
    png = path.with_suffix(".png")
    fig.savefig(png, dpi=110)
    print(f"wrote {png}")
    return png


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plot-only", action="store_true", help="replot the stored dataset")
    ap.add_argument("--ns", type=int, nargs="*", default=list(NS), help="agent counts")
    ap.add_argument("--coarsen", type=int, default=CLASSICAL["coarsen"],
                    help="scenario intervals per classical control interval")
    ap.add_argument("--tag", default="", help="suffix of the output files")
    args = ap.parse_args()
    path = OUT / f"race{'_' + args.tag if args.tag else ''}.nc"
    if not args.plot_only:
        path = compute(tuple(args.ns), args.coarsen, args.tag)
    plot(path)
