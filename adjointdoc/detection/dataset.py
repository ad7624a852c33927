"""P_t of the density stored in a solution file (``adjointdoc evaluate``)."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy as np

from adjointdoc.choices import COVERAGE_MODELS, DETECTION_FORMS
from adjointdoc.detection.model import TargetModel
from adjointdoc.detection.sweep import check_coverage_model, probability
from adjointdoc.discretization import Discretization
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.solution_check import validate_solution

if TYPE_CHECKING:  # pragma: no cover
    import xarray as xr

__all__ = ["evaluate_dataset"]


def _stored_motion(ds: xr.Dataset, K: int) -> tuple[np.ndarray | None, Discretization | None]:
    """The file's transport velocity (K, 2, ny, nx) and the scheme of its scenario, if stored."""
    if "velocity_x" not in ds.variables or "velocity_y" not in ds.variables:
        return None, None
    vel = np.stack([ds[v].transpose("interval", "y", "x").values
                    for v in ("velocity_x", "velocity_y")], axis=1)
    if vel.shape[0] != K:
        raise ShapeError(f"velocity_x has {vel.shape[0]} intervals; the target model needs "
                         f"K={K}")
    try:
        sc = json.loads(ds.attrs["scenario"])
        disc = Discretization(sc["scheme"], sc["limiter"], sc["stepper"])
    except (KeyError, TypeError, ValueError):  # no (readable) scenario: the default scheme
        disc = None
    return vel, disc


def evaluate_dataset(ds: xr.Dataset, form: str | None = None, workers: int | None = None, *,
                     sizes: dict | None = None, coverage_model: str | None = None
                     ) -> dict[str, Any]:
    """P_t of the ``density`` series stored in a solution Dataset.

    Parameters
    ----------
    ds : xarray.Dataset
        Holds ``density`` on (time, y, x) with K + 1 boundary values or K
        interval values, coordinates ``x``, ``y`` in km, and the target model
        written by :meth:`TargetModel.to_dataset_vars` / :meth:`TargetModel.to_attrs`.
        The distinct-sensor coverage also needs the boundary values and the
        transport velocity ``velocity_x``, ``velocity_y`` on (interval, y, x),
        as :func:`adjointdoc.io.solution_dataset` writes them.
    form : {"poisson", "binomial"}, optional
        Defaults to the stored ``detection_form``.
    workers : int, optional
        Threads of each sweep (see :func:`probability`).
    sizes : dict, optional
        What :func:`adjointdoc.solution_check.validate_solution` returned for
        ``ds``, when the caller has checked it already (the file is not checked
        twice); by default it is checked here.
    coverage_model : {"distinct", "piece_sum"}, optional
        The model of ``P_t``; defaults to the stored ``coverage_model``.

    Returns
    -------
    dict
        ``P_t``, ``form``, ``coverage_model``, ``P_t_<model>_<form>`` for every
        coverage model the file can be scored under and both forms, and the
        sizes used.
    """
    sizes = validate_solution(ds) if sizes is None else sizes
    model = TargetModel.from_dataset(ds)
    grid = Grid(sizes["nx"], sizes["ny"], sizes["Lx"], sizes["Ly"])
    dens = ds["density"].transpose("time", "y", "x").values
    K = model.n_intervals
    if dens.shape[0] not in (K, K + 1):
        raise ShapeError(
            f"density has {dens.shape[0]} time levels; the target model needs K={K} "
            f"interval values or K+1={K + 1} boundary values"
        )
    vel, disc = _stored_motion(ds, K)
    chosen = check_coverage_model(coverage_model or model.coverage_model)
    out: dict[str, Any] = {"n_intervals": K, "nx": grid.nx, "ny": grid.ny}
    for cm in COVERAGE_MODELS:
        if cm == "distinct" and (vel is None or dens.shape[0] != K + 1):
            continue
        for f in DETECTION_FORMS:
            out[f"P_t_{cm}_{f}"] = probability(dens, model, grid, form=f, workers=workers,
                                               velocity=vel, coverage_model=cm,
                                               discretization=disc)
    out["form"] = form or model.detection_form
    out["coverage_model"] = chosen
    key = f"P_t_{chosen}_{out['form']}"
    if key not in out:
        raise ValidationError(
            "the distinct-sensor coverage needs the density at all K + 1 interval boundaries "
            "and the transport velocity velocity_x, velocity_y, which this file lacks; "
            "evaluate it with coverage_model='piece_sum' (--coverage piece_sum)")
    out["P_t"] = out[key]
    return out
