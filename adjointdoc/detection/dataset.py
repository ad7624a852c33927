"""P_t of the density stored in a solution file (``adjointdoc evaluate``)."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy as np

from adjointdoc.choices import COVERAGE_MODELS, DETECTION_FORMS
from adjointdoc.detection.model import TargetModel
from adjointdoc.detection.sweep import check_coverage_model, probability
from adjointdoc.discretization import Discretization
from adjointdoc.errors import ConfigError, ResourceError, ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.scenario import Scenario
from adjointdoc.solution_check import (
    MODEL_LAYOUT,
    MODEL_RTOL,
    stored_land,
    stored_model,
    validate_solution,
)

if TYPE_CHECKING:  # pragma: no cover
    import xarray as xr

__all__ = ["evaluate_dataset", "check_target_model", "MODEL_RECOMPUTE_MAX_VALUES"]

#: the recomputed target model tabulates n_windows x heading_modes x n_headings values;
#: beyond this many the check refuses rather than allocate them
MODEL_RECOMPUTE_MAX_VALUES = 10**8
#: the units of the target-model variables, for the messages
_UNITS = {"window_start": "h", "heading": "rad", "heading_pdf": "rad-1", "speed": "km h-1",
          "speed_weight": ""}


def _windows_of(sc: Scenario) -> int:
    """Window starts of the scenario's target model (as TargetModel.from_scenario makes them)."""
    return len(range(0, sc.n_intervals - sc.window_intervals + 1, sc.window_stride))


def check_target_model(ds: xr.Dataset, source: str = "the dataset") -> None:
    """Check that a solution's stored target law is the one its scenario gives.

    The model is recomputed from the file's ``scenario`` attribute by the code and
    seed that wrote it, so every variable (``window_start``, ``heading``,
    ``heading_pdf``, ``speed``, ``speed_weight``) must agree to round-off,
    :data:`~adjointdoc.solution_check.MODEL_RTOL` of its largest value. A file
    without a scenario attribute is left to
    :func:`~adjointdoc.solution_check.validate_solution`.

    Parameters
    ----------
    ds : xarray.Dataset
        A solution that :func:`~adjointdoc.solution_check.validate_solution` accepted.
    source : str
        The file name, for the messages.

    Raises
    ------
    ConfigError
        A variable of another size or value than the scenario's model: the file was
        edited or mixed from two runs.
    ResourceError
        If recomputing the model would tabulate more than
        :data:`MODEL_RECOMPUTE_MAX_VALUES` values.
    """
    where = str(source)
    if "scenario" not in ds.attrs:
        return
    sc = Scenario.from_dict(json.loads(ds.attrs["scenario"]))
    stored = stored_model(ds, where)
    sizes = {"heading": ("n_headings", sc.n_headings), "speed": ("n_speeds", sc.n_speeds),
             "window_start": ("window starts", _windows_of(sc))}
    for name, (what, want) in sizes.items():
        if stored[name].size != want:
            raise ConfigError(
                f"{where}: variable {name} has {stored[name].size} values but its "
                f"scenario gives {what}={want}; the file was edited or mixed from two runs"
            )
    values = _windows_of(sc) * sc.heading_modes * sc.n_headings
    if values > MODEL_RECOMPUTE_MAX_VALUES:
        raise ResourceError(
            f"{where}: checking the target model recomputes it from its scenario, "
            f"{values:.3g} values (windows x heading_modes={sc.heading_modes} x "
            f"n_headings), more than the {MODEL_RECOMPUTE_MAX_VALUES:.0e} this check "
            f"allocates; heading_modes drives it"
        )
    ref = TargetModel.from_scenario(sc)
    dims_of = dict(MODEL_LAYOUT)
    for name, units in _UNITS.items():
        want = np.asarray(getattr(ref, name), dtype=float)
        diff = np.abs(stored[name] - want)
        scale = float(np.max(np.abs(want))) if want.size else 0.0
        worst = float(diff.max()) if diff.size else 0.0
        if worst > MODEL_RTOL * scale:
            at = np.unravel_index(int(np.argmax(diff)), diff.shape)
            index = ", ".join(f"{d} {i}" for d, i in zip(dims_of[name], at, strict=True))
            rel = f", {worst / scale:.2g} times its largest value" if scale else ""
            raise ConfigError(
                f"{where}: variable {name} differs from the target model of its scenario "
                f"by up to {worst:.3g}{' ' + units if units else ''} at {index} (stored "
                f"{stored[name][at]:.6g}, the scenario gives {want[at]:.6g}){rel}, where "
                f"round-off allows {MODEL_RTOL:g} of it; the file was edited or mixed "
                f"from two runs, so P_t would score another target law than its "
                f"scenario's: restore the variable, or solve the scenario again with "
                f"adjointdoc run"
            )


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
                     sizes: dict | None = None, coverage_model: str | None = None,
                     source: str = "the dataset") -> dict[str, Any]:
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
    source : str
        The file name, for the messages.

    Returns
    -------
    dict
        ``P_t``, ``form``, ``coverage_model``, ``P_t_<model>_<form>`` for every
        coverage model the file can be scored under and both forms, and the
        sizes used.
    """
    sizes = validate_solution(ds, source) if sizes is None else sizes
    check_target_model(ds, source)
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
    land = stored_land(ds, source)
    chosen = check_coverage_model(coverage_model or model.coverage_model)
    out: dict[str, Any] = {"n_intervals": K, "nx": grid.nx, "ny": grid.ny}
    for cm in COVERAGE_MODELS:
        if cm == "distinct" and (vel is None or dens.shape[0] != K + 1):
            continue
        for f in DETECTION_FORMS:
            out[f"P_t_{cm}_{f}"] = probability(dens, model, grid, form=f, workers=workers,
                                               velocity=vel, coverage_model=cm,
                                               discretization=disc, land=land)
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
