"""P_t of the density stored in a solution file (``adjointdoc evaluate``)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from adjointdoc.choices import DETECTION_FORMS
from adjointdoc.detection.model import TargetModel
from adjointdoc.detection.sweep import probability
from adjointdoc.errors import ShapeError
from adjointdoc.grid import Grid
from adjointdoc.solution_check import validate_solution

if TYPE_CHECKING:  # pragma: no cover
    import xarray as xr

__all__ = ["evaluate_dataset"]


def evaluate_dataset(ds: xr.Dataset, form: str | None = None, workers: int | None = None, *,
                     sizes: dict | None = None) -> dict[str, Any]:
    """P_t of the ``density`` series stored in a solution Dataset.

    Parameters
    ----------
    ds : xarray.Dataset
        Holds ``density`` on (time, y, x) with K + 1 boundary values or K
        interval values, coordinates ``x``, ``y`` in km, and the target model
        written by :meth:`TargetModel.to_dataset_vars` / :meth:`TargetModel.to_attrs`.
    form : {"poisson", "binomial"}, optional
        Defaults to the stored ``detection_form``.
    workers : int, optional
        Threads of each sweep (see :func:`probability`).
    sizes : dict, optional
        What :func:`adjointdoc.solution_check.validate_solution` returned for
        ``ds``, when the caller has checked it already (the file is not checked
        twice); by default it is checked here.

    Returns
    -------
    dict
        ``P_t``, ``form``, ``P_t_poisson``, ``P_t_binomial`` and the sizes used.
    """
    sizes = validate_solution(ds) if sizes is None else sizes
    model = TargetModel.from_dataset(ds)
    grid = Grid(sizes["nx"], sizes["ny"], sizes["Lx"], sizes["Ly"])
    dens = ds["density"].transpose("time", "y", "x").values
    K = model.n_intervals
    if dens.shape[0] == K + 1:
        dens = dens[:K]
    elif dens.shape[0] != K:
        raise ShapeError(
            f"density has {dens.shape[0]} time levels; the target model needs K={K} "
            f"interval values or K+1={K + 1} boundary values"
        )
    out: dict[str, Any] = {"n_intervals": K, "nx": grid.nx, "ny": grid.ny}
    for f in DETECTION_FORMS:
        out[f"P_t_{f}"] = probability(dens, model, grid, form=f, workers=workers)
    out["form"] = form or model.detection_form
    out["P_t"] = out[f"P_t_{out['form']}"]
    return out
