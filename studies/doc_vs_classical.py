"""DOC against classical optimal control: solve time and P_t against N.

Run from the repository root (needs ``pip install adjointdoc[classical]``)::

    python studies/doc_vs_classical.py            # default, a few minutes
    python studies/doc_vs_classical.py --plot-only

Compute writes ``study_output/doc_vs_classical/scaling.nc``; the plot section
reads it back and writes ``scaling.png`` next to it. See docs/studies.md for
the settings and the measured times.
"""

# %% settings
import argparse
import os
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")  # one thread for both methods: a fair clock

OUT = Path("study_output/doc_vs_classical")
NS = (5, 10, 20, 50, 100, 200)
DOC_MAXITER = 30
CLASSICAL = {"n_tracks": 200, "coarsen": 6, "maxiter": 300, "n_eval_tracks": 20000}


def compute(ns=NS) -> Path:
    # %% compute: one classical and one DOC solve per N, serial
    from adjointdoc.classical import scaling_study
    from adjointdoc.io import write_netcdf

    ds = scaling_study(ns, doc_maxiter=DOC_MAXITER, classical=CLASSICAL)
    path = write_netcdf(ds, OUT / "scaling.nc")
    print(f"crossover N = {ds.attrs['crossover_n_agents']:.1f}; wrote {path}")
    return path


def plot(path: Path) -> Path:
    # %% plot: time and P_t against N
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from adjointdoc.io import read_netcdf

    ds = read_netcdf(path)
    n = ds.n_agents.values
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.loglog(n, ds.seconds_classical, "o-", label="classical (CasADi + IPOPT)")
    a.loglog(n, ds.seconds_doc, "s-", label="DOC (adjoint, L-BFGS-B)")
    x = ds.attrs["crossover_n_agents"]
    if x == x:
        a.axvline(x, color="grey", ls=":", label=f"crossover N = {x:.0f}")
    a.set(xlabel="number of agents N", ylabel="solve time, s", title="Solve time")
    a.legend()
    b.errorbar(n, ds.P_t_classical, yerr=2 * ds.P_t_classical_stderr, fmt="o-",
               label="classical, hard Monte Carlo (fresh tracks)")
    b.plot(n, ds.P_t_doc, "s-", label="DOC, analytic")
    b.plot(n, ds.P_t_doc_initial, "k--", lw=1, label="random start density")
    b.set(xscale="log", xlabel="number of agents N", ylabel="P_t", title="Track detection")
    b.legend()
    fig.tight_layout()
    png = path.with_suffix(".png")
    fig.savefig(png, dpi=120)
    print(f"wrote {png}")
    return png


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plot-only", action="store_true", help="replot the stored dataset")
    ap.add_argument("--ns", type=int, nargs="*", default=list(NS), help="agent counts")
    args = ap.parse_args()
    path = OUT / "scaling.nc" if args.plot_only else compute(tuple(args.ns))
    plot(path)
