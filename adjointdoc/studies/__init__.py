"""Parameter studies: study files, one Dask task per case, one merged Dataset.

A study is a base :class:`~adjointdoc.scenario.Scenario`, a sweep (the full
product of lists of values of some scenario keys) and a list of methods. Every
(sweep point, method) pair is one *case*, solved by :func:`run_case` as one
``dask.distributed`` task. The results merge into an xarray Dataset with one
dimension per swept key plus ``case`` (the method of each case, as in the rows
of Table I), written atomically as NetCDF. The last dimension is not called
``method`` because ``ds.sel(method=...)`` is xarray's own option of ``sel``;
``ds.sel(case="uniform")`` selects the uniform cases.

Modules: :mod:`~adjointdoc.studies.study` (the study as data and its checks),
:mod:`~adjointdoc.studies.cases` (one case),
:mod:`~adjointdoc.studies.runner` and :mod:`~adjointdoc.studies.output` (the merged Dataset).

Study file (TOML)::

    name = "pt_vs_n"                      # default: the file's stem
    scenario_file = "base.toml"           # optional, relative to the study file
    methods = ["doc_adjoint", "uniform", "random"]
    maxiter = 20                          # optimiser iterations of every method
    quick = true                          # start from Scenario.quick() resolution
    output = "study_output/pt_vs_n"       # relative to the working directory

    [scenario]                            # optional, applied over scenario_file
    horizon_hours = 6.0

    [sweep]                               # one dimension per key, full product
    n_agents = [10, 20, 50]

    [variants.turning]                    # optional: one more dimension, "variant",
    heading_turn_deg_per_hour = 15.0      # whose entries set several keys at once

    [calibrate]                           # optional: per sweep point, set key so that
    key = "speed_max_kmh"                 # the uniform baseline scores this P_t
    uniform = 0.2978

Resuming. Each finished case is written atomically to
``OUTPUT/cases/<key>.json``, where the key hashes everything the result depends
on (the full scenario, the method, ``maxiter``, ``quick``). A rerun loads those
files and submits only the missing cases, so an interrupted study continues
where it stopped, and a changed base scenario never reuses a stale case.
"""

from adjointdoc.methods import METHODS
from adjointdoc.studies.cases import case_key, run_case
from adjointdoc.studies.output import summary_table
from adjointdoc.studies.runner import (
    ZARR_MIN_CASES,
    StudyError,
    check_scheduler_address,
    check_study,
    run_study,
    run_study_file,
)
from adjointdoc.studies.study import Study, load_study

__all__ = [
    "METHODS",
    "Study",
    "StudyError",
    "load_study",
    "case_key",
    "run_case",
    "run_study",
    "run_study_file",
    "check_study",
    "check_scheduler_address",
    "summary_table",
    "ZARR_MIN_CASES",
]
