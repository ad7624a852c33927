"""The merged result of a study: one Dataset with a dimension per swept key
plus ``case``, its units, and the printed summary table.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import xarray as xr

from adjointdoc._version import __version__
from adjointdoc.io import json_attr
from adjointdoc.studies.study import Study

__all__ = ["summary_table", "merge_cases"]


#: UDUNITS units of scenario keys, by the unit their name ends with
_SUFFIX_UNITS = (("_kmh", "km h-1"), ("_km", "km"), ("_hours", "h"), ("_minutes", "min"),
                 ("_seconds", "s"))
_KEY_UNITS = {"Lx": "km", "Ly": "km",
              # eps weighs (eps/2) int phi |u|^2 dt against the dimensionless P_t
              "control_effort": "h km-2"}


def _key_units(key: str, values) -> dict[str, str]:
    """CF unit attributes of a swept scenario key's coordinate (none for strings)."""
    if np.asarray(values).dtype.kind not in "fiub":
        return {}
    if key in _KEY_UNITS:
        return {"units": _KEY_UNITS[key]}
    for suffix, units in _SUFFIX_UNITS:
        if key.endswith(suffix):
            return {"units": units}
    if key == "heading_drift_rad_per_sqrt_hour":
        return {"units": "1", "comment": "rad h-1/2, which UDUNITS cannot spell (half power)"}
    return {"units": "1"}  # counts (n_agents, gamma, nx, ...) and pure numbers


def merge_cases(study: Study, cases: list[dict[str, Any]],
                results: dict[str, dict[str, Any]]):
    """The study's Dataset (P_t, iterations, seconds, status on its dims and case) from
    the finished cases' records; a missing case is NaN / -1 / "failed"."""
    shape = study.shape
    P = np.full(shape, np.nan)
    it = np.full(shape, -1, dtype=np.int64)
    sec = np.full(shape, np.nan)
    status = np.full(shape, "failed", dtype=object)
    for c in cases:
        rec = results.get(c["key"]) or {}
        if rec:
            idx = c["index"]
            P[idx], it[idx], sec[idx] = rec["P_t"], rec["iterations"], rec["seconds"]
            status[idx] = rec["status"]
    dims = (*study.dims, "case")
    coords: dict[str, Any] = {k: (k, np.asarray(v), {"long_name": f"swept scenario key {k}",
                                                     **_key_units(k, v)})
                              for k, v in study.sweep.items()}
    if study.variants:
        coords["variant"] = ("variant", np.asarray(list(study.variants), dtype=object),
                             {"long_name": "variant of the scenario (study key variants)"})
    coords["case"] = ("case", np.asarray(study.methods, dtype=object),
                      {"long_name": "method of the case (study key methods)"})
    data = {
        "P_t": (dims, P, {"units": "1", "long_name": "track-detection probability"}),
        "iterations": (dims, it, {"units": "1",
                                  "long_name": "optimiser iterations (-1: failed)"}),
        "seconds": (dims, sec, {"units": "s", "long_name": "wall time of the case"}),
        "status": (dims, status.astype(str), {"long_name": "solver status"}),
    }
    if study.calibrate:
        key = study.calibrate["key"]
        cal = np.full(shape[:-1], np.nan)
        for c in cases:
            cal[c["index"][:-1]] = c["scenario"][key]
        data[f"calibrated_{key}"] = (tuple(study.dims), cal, {
            "long_name": f"{key} at which the uniform baseline scores "
                         f"{study.calibrate['uniform']}", **_key_units(key, cal.ravel())})
    attrs = {"title": f"adjointdoc parameter study {study.name}",
             "adjointdoc_version": __version__, "study": json_attr(study.to_dict()),
             "scenario": json_attr(study.base.to_dict()), "name": study.name,
             "n_cases": len(cases)}
    return xr.Dataset(data, coords=coords, attrs=attrs)


def summary_table(ds, max_rows: int = 20) -> str:
    """A short text table of a study result: one row per sweep point, P_t per case.

    Parameters
    ----------
    ds : xarray.Dataset
        A study Dataset (:func:`run_study`, or its NetCDF file read back).
    max_rows : int
        Rows shown; the rest is counted in a last line.

    Returns
    -------
    str
        A header line with the case counts, the column names (the swept keys,
        then the cases), and the rows; ``failed`` marks a case without a result.
    """
    dims = [d for d in ds.P_t.dims if d != "case"]
    cases = [str(c) for c in ds.case.values]
    P = ds.P_t.transpose(*dims, "case").values.reshape(-1, len(cases))
    points = list(itertools.product(*(ds[d].values.tolist() for d in dims))) or [()]
    rows = [[f"{v:g}" if isinstance(v, float) else str(v) for v in point]
            + ["failed" if not np.isfinite(p) else f"{p:.4f}" for p in P[i]]
            for i, point in enumerate(points)]
    head = [*dims, *cases]
    shown = rows[:max_rows]
    width = [max(len(r[j]) for r in [head, *shown]) for j in range(len(head))]
    n = int(ds.attrs.get("n_cases", P.size))
    computed, failed = ds.attrs.get("n_computed"), int(ds.attrs.get("n_failed", 0))
    counts = f"{n} cases" + (f": {computed} computed now, {n - computed - failed} from the "
                             f"case files, {failed} failed" if computed is not None else "")
    lines = [f"P_t of study {ds.attrs.get('name', '')} ({counts})",
             "  ".join(h.rjust(w) for h, w in zip(head, width, strict=True))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, width, strict=True)) for r in shown]
    if len(rows) > len(shown):
        lines.append(f"... {len(rows) - len(shown)} more rows in the NetCDF file")
    return "\n".join(lines)
