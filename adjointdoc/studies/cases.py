"""One case of a study: its key (what its result depends on) and its solve,
:func:`run_case`, a pure function of plain data (the Dask task).
"""

from __future__ import annotations

import hashlib
import json
import time
from typing import Any

from adjointdoc.detection import TargetModel
from adjointdoc.methods import Budget, Case, get_method
from adjointdoc.scenario import Scenario

__all__ = ["case_key", "run_case"]


# ==================================================================== cases
def case_key(scenario: dict[str, Any], method: str, maxiter: int) -> str:
    """Content hash of one case: 20 hex digits of SHA-256 of its inputs.

    The key covers the full scenario (a quick study's reduced sizes included),
    so two studies that share a case (and a case folder) share its result, and a
    changed scenario never matches. ``version`` changes when the results of a
    case change meaning (version 2: the shared status words of every method).
    """
    # the default initial density is left out: a case from the random mixture keeps the
    # key (and the stored result) it had before the scenario had the key initial
    scenario = {k: v for k, v in scenario.items() if (k, v) != ("initial", "random")}
    blob = json.dumps({"scenario": scenario, "method": method, "maxiter": int(maxiter),
                       "version": 2}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def run_case(scenario: dict[str, Any], method: str, maxiter: int = 30) -> dict[str, Any]:
    """Solve one case; a pure function of plain data (the Dask task).

    Parameters
    ----------
    scenario : dict
        :meth:`Scenario.to_dict` of the case.
    method : str
        A registered method (:data:`adjointdoc.methods.METHODS`).
    maxiter : int
        Iterations of the optimising methods (:meth:`Budget.for_study`).

    Returns
    -------
    dict
        ``P_t`` (float), ``iterations`` (int), ``seconds`` (float, wall time of
        the case including the target model), ``status`` (str).

    Notes
    -----
    P_t is the method's :attr:`~adjointdoc.methods.MethodResult.P_t`: the
    analytic P_t of the density series it produced, with the scenario's
    detection form.
    """
    t0 = time.perf_counter()
    solve = get_method(method)
    sc = Scenario.from_dict(scenario)
    res = solve(Case(sc, TargetModel.from_scenario(sc), Budget.for_study(maxiter)))
    return {"P_t": float(res.P_t), "iterations": int(res.iterations),
            "seconds": time.perf_counter() - t0, "status": str(res.status)}
