"""The built-in methods: the rows of Table I and the study methods, registered in row order.

Each is one decorated function of a :class:`~adjointdoc.methods.registry.Case`.
P_t is the analytic :func:`adjointdoc.detection.probability` of the density
series the method produced, with the scenario's detection form.

The solvers are imported inside the methods: they load Numba, and the
registry is read by the resource check of every command before any work
starts (``adjointdoc.resources`` promises microseconds and no numerics).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from adjointdoc.controls import admissibility
from adjointdoc.detection import probability
from adjointdoc.doc import solve_adjoint_doc, solve_static_optimum, transport_problem
from adjointdoc.errors import ConfigError
from adjointdoc.initial import joint_details, joint_initial, resolve_initial
from adjointdoc.joint import solve_joint_optimum
from adjointdoc.methods.registry import METHODS, Case, MethodResult, register
from adjointdoc.mixture import solve_flyable_mixture, solve_mixture
from adjointdoc.scenario import initial_allowed, random_mixture_density, uniform_mixture_density

__all__ = ["random", "uniform", "doc_mixture", "doc_mixture_flyable", "doc_adjoint", "doc_fbsm",
           "static_optimum", "doc_time_averaged", "doc_from_static", "joint_optimum",
           "time_averaged_model", "constant_series", "JOINT_OPTIONS"]


#: scipy.optimize SLSQP's exit mode for "Iteration limit reached"
_SLSQP_ITERATION_LIMIT = 9


def constant_series(phi: np.ndarray, K: int) -> np.ndarray:
    """A static density as a path: ``phi`` at every one of the K + 1 interval boundaries."""
    return np.repeat(phi[None], K + 1, axis=0)


def _static(case: Case, phi: np.ndarray, **fields) -> MethodResult:
    """The result of a static density: the constant path, no control."""
    problem = transport_problem(case.scenario)
    return MethodResult(density=constant_series(phi, problem.n_intervals),
                        control=problem.zero_control(), speed_bound="static", **fields)


def _baseline(case: Case, phi: np.ndarray, name: str) -> MethodResult:
    P = probability(phi, case.model, case.scenario.grid, land=case.scenario.land_mask())
    case.log(f"  {name}: P_t = {P:.4f}")
    return _static(case, phi, P_t=float(P), iterations=0, status="evaluated",
                   message="a constant density, evaluated")


@register("random", label="Random distribution", stage="random baseline")
def random(case: Case) -> MethodResult:
    """The random constant mixture of Section VI (seeded means and weights)."""
    return _baseline(case, random_mixture_density(case.scenario, case.scenario.grid), "random")


@register("uniform", label="Uniform distribution", stage="uniform baseline", start="free")
def uniform(case: Case) -> MethodResult:
    """Equal mixture components on a 5 x 4 grid of the region."""
    return _baseline(case, uniform_mixture_density(case.scenario, case.scenario.grid),
                     "uniform")


@register("doc_mixture", label="DOC (Gaussian-mixture NLP, Sec. IV)", cost="mixture",
          stage="DOC, Gaussian-mixture NLP", flyable=False)
def doc_mixture(case: Case) -> MethodResult:
    """The paper's Section IV mixture NLP (19)-(21); its recovered velocity is not flyable."""
    sc, log = case.scenario, case.log
    mres = solve_mixture(sc, grid=sc.grid, model=case.model, maxiter=case.budget.nlp_iterations,
                         callback=lambda it, p: log(f"  SLSQP iteration {it}: P_t = {p:.4f}")
                         if it % 10 == 0 else None, **case.options)
    log(f"  final: SLSQP {mres.message} after {mres.iterations} iterations")
    # scipy's SLSQP exit mode 9 is its iteration limit; other modes are failures
    status = ("converged" if mres.success else
              "max_iterations" if mres.status == _SLSQP_ITERATION_LIMIT else "failed")
    return MethodResult(
        density=mres.density, control=mres.velocity, P_t=float(mres.P_t),
        iterations=int(mres.iterations),
        status=status, message=f"SLSQP: {mres.message}",
        speed_bound=(f"means <= {sc.u_max_kmh:g} km/h x Dt; recovered velocity up to "
                     f"{mres.max_speed:.0f} km/h"),
        extras={
            "status": mres.message, "success": bool(mres.success),
            "iterations": int(mres.iterations),
            "weight_sum_error": float(mres.weight_sum_error),
            "min_weight": float(mres.min_weight),
            "displacement_ratio": float(mres.displacement_ratio),
            "transport_residual_l1_max": float(np.max(mres.residual_l1)),
            "recovered_max_speed_kmh": float(mres.max_speed),
            "recovered_max_speed_bulk_kmh": float(mres.max_speed_bulk),
            "fast_mass_fraction_max": float(np.max(mres.fast_mass_fraction)),
        })


@register("doc_mixture_flyable", label="DOC (Gaussian-mixture NLP, flyable)", cost="flyable",
          stage="DOC, flyable Gaussian-mixture NLP")
def doc_mixture_flyable(case: Case) -> MethodResult:
    """Fixed-mass mixture components, flown on the speed disk (beyond the paper)."""
    sc, log = case.scenario, case.log
    fres = solve_flyable_mixture(
        sc, model=case.model, maxiter=case.budget.flyable_iterations,
        callback=lambda stage, it, v: log(f"  {stage} {it}: {v:.4g}")
        if it % (20 if stage == "nlp" else 12) == 0 else None, **case.options)
    log(f"  final: P_t = {fres.P_t:.4f} flown ({fres.P_t_path:.4f} planned), {fres.status}: "
        f"{fres.message}")
    summary = fres.summary()
    # the row's P_t is the flown density's; a dataset takes it from the row
    extras = {k: v for k, v in summary.items() if k != "P_t"}
    extras["levels"] = fres.levels
    return MethodResult(density=fres.density, control=fres.velocity, P_t=float(fres.P_t),
                        iterations=int(summary["nlp_iterations"]), status=fres.status,
                        message=fres.message, speed_bound=f"|u| <= {sc.u_max_kmh:g} km/h (disk)",
                        extras=extras)


#: the options of :func:`adjointdoc.joint.solve_joint_optimum` a caller may pass through
#: ``case.options`` when the scenario's initial is "joint" (the others are the DOC's)
JOINT_OPTIONS = ("phi0", "u0", "mask", "levels", "ftol", "window", "rtol", "workers",
                 "callback", "on_level", "checkpointing", "line_search")


def _adjoint(case: Case, optimiser: str, maxiter: int) -> MethodResult:
    """DOC by the adjoint method with ``optimiser``, coarse to fine on the speed disk.

    The density starts from the scenario's ``initial``: for ``"random"`` the solve's
    own default (``phi0=None``), for a named density or a file that density
    (:func:`adjointdoc.initial.resolve_initial`), unless ``case.options`` gives
    ``phi0``; for ``"joint"`` the deployment is optimised with the control
    (:func:`_joint`).
    """

    sc, log, model = case.scenario, case.log, case.model
    if sc.initial == "joint":
        # the joint solve's own iteration limit: that of doc_adjoint, whichever row asks
        return _joint(case, case.budget.iterations)

    def cb(it, u, J, r):
        if it % 10 == 0:
            log(f"  {u.shape[-1]} x {u.shape[-2]}, iteration {it}: J = {J:.5f}, "
                f"projected residual {r:.3g}")

    options = {"callback": cb, "maxiter": maxiter, **case.options}
    # a solve from the random mixture reports what it always reported
    initial = {}
    if sc.initial != "random" and "phi0" not in options:
        start = resolve_initial(sc, model=model, maxiter=case.budget.static_iterations,
                                levels=options.get("levels"), workers=options.get("workers"))
        log(f"  initial density: {start.source}")
        options["phi0"] = start.density
        initial = {"initial": start.summary()}
    res, J = solve_adjoint_doc(sc, method=optimiser, model=model, **options)
    phi = J.state(res.u)
    for lv in res.levels:
        log(f"  level {lv.nx} x {lv.ny}: J = {lv.J:.5f} after {lv.iterations} "
            f"iterations, {lv.status} ({lv.seconds:.1f} s)")
    log(f"  final: {res.status}, {res.message}")
    extras = {
        "status": res.status, "message": res.message, "iterations": res.n_iter,
        "projected_residual": res.residual, "relative_residual": res.relative_residual,
        "objective_history": res.history["objective"],
        "control_effort_weight": sc.control_effort,
        "levels": [vars(lv) for lv in res.levels],
        **initial,
        **admissibility(res.u, sc.u_max_kmh, phi, sc.grid),
    }
    return MethodResult(density=phi, control=res.u,
                        P_t=float(probability(phi, model, sc.grid, velocity=res.u,
                                              land=sc.land_mask())),
                        iterations=res.n_iter, status=res.status, message=res.message,
                        speed_bound=f"|u| <= {sc.u_max_kmh:g} km/h (disk)", extras=extras,
                        solution=res, functional=J)


def _joint(case: Case, maxiter: int) -> MethodResult:
    """The joint optimum of the deployment and the control (the scenario's initial "joint").

    ``case.options`` may set those of :data:`JOINT_OPTIONS`; the result's density is
    the path from the optimised deployment, its ``solution`` the
    :class:`~adjointdoc.joint.JointResult`.
    """

    sc, log, model = case.scenario, case.log, case.model
    other = sorted(k for k in case.options if k not in JOINT_OPTIONS)
    if other:
        raise ConfigError(
            f"initial='joint' optimises the deployment with the control in its own solve, "
            f"which takes none of the options {other} (allowed: {list(JOINT_OPTIONS)}); drop "
            f"them, or choose another initial ({initial_allowed()})"
        )

    def cb(it, u, J, r):
        if it % 10 == 0:
            log(f"  {u.shape[-1]} x {u.shape[-2]}, iteration {it}: J = {J:.5f}, "
                f"Frank-Wolfe gap {r:.3g}")

    options = {"callback": cb, "maxiter": maxiter, **case.options}
    res, J = solve_joint_optimum(sc, model=model, **options)
    phi = J.state(res.u)
    for lv in res.levels:
        log(f"  level {lv['nx']} x {lv['ny']}: J = {lv['J']:.5f} after {lv['iterations']} "
            f"iterations, {lv['status']} ({lv['seconds']:.1f} s)")
    log(f"  final: {res.status}, {res.message}")
    details = joint_details(res)
    extras = {
        "status": res.status, "message": res.message, "iterations": res.n_iter,
        "projected_residual": res.residual, "relative_residual": res.relative_residual,
        "objective_history": res.history["objective"],
        "control_effort_weight": sc.control_effort,
        "levels": details["levels"],
        "initial": joint_initial(res),
        **admissibility(res.u, sc.u_max_kmh, phi, sc.grid),
    }
    return MethodResult(density=phi, control=res.u,
                        P_t=float(probability(phi, model, sc.grid, velocity=res.u,
                                              land=sc.land_mask())),
                        iterations=res.n_iter, status=res.status, message=res.message,
                        speed_bound=f"|u| <= {sc.u_max_kmh:g} km/h (disk)", extras=extras,
                        solution=res, functional=J)


@register("doc_adjoint", label="DOC (adjoint method, projected L-BFGS)", cost="adjoint",
          stage="DOC, adjoint method (projected_lbfgs)")
def doc_adjoint(case: Case) -> MethodResult:
    """DOC by the adjoint method: projected L-BFGS on the speed disk, coarse to fine.

    ``case.options`` may set the optimiser (``method``), ``levels``,
    ``callback``, ``on_level`` and ``checkpointing`` of
    :func:`adjointdoc.doc.solve_adjoint_doc`. The density starts from the
    scenario's ``initial``; for ``"joint"`` the deployment is optimised with the
    control (:func:`adjointdoc.joint.solve_joint_optimum`, whose own optimiser
    replaces ``method``).
    """
    options = dict(case.options)
    optimiser = options.pop("method", "projected_lbfgs")
    return _adjoint(Case(case.scenario, case.model, case.budget, case.log, options), optimiser,
                    case.budget.iterations)


@register("doc_fbsm", label="DOC (adjoint method, forward-backward sweep)", cost="adjoint",
          stage="DOC, adjoint method (fbsm)", optimiser="fbsm",
          budget_field="sweep_iterations")
def doc_fbsm(case: Case) -> MethodResult:
    """DOC by the forward-backward sweep of the control condition (17).

    It gets :attr:`Budget.sweep_iterations` per level (a first-order method). The
    density starts from the scenario's ``initial``; for ``"joint"`` the joint solve
    replaces the sweep, as for :func:`doc_adjoint`.
    """
    return _adjoint(case, "fbsm", METHODS["doc_fbsm"].iterations(case.budget))


@register("static_optimum", label="Static optimum (beyond the paper)", cost="static",
          stage="static optimum", start="free")
def static_optimum(case: Case) -> MethodResult:
    """The best stationary density, placed at t = 0 (no dynamics)."""
    st = solve_static_optimum(case.scenario, model=case.model,
                              maxiter=case.budget.static_iterations, **case.options)
    case.log(f"  final: P_t = {st.P_t:.4f}, {st.status} ({st.message}); levels "
             + ", ".join(f"{lv['nx']} x {lv['ny']}: {lv['P_t']:.4f} in {lv['iterations']} it"
                         for lv in st.levels))
    return _static(case, st.density, P_t=float(st.P_t), iterations=len(st.history),
                   status=st.status, message=st.message,
                   extras={"status": st.status, "message": st.message,
                           "iterations": len(st.history), "levels": st.levels,
                           "evaluations": st.evaluations})


def time_averaged_model(model):
    """The target model whose heading law is its time average, in every window.

    A plan on it ignores how the heading law changes over the horizon; scored on
    the true model, it shows what knowing the change is worth.
    """
    mean = np.broadcast_to(model.heading_pdf.mean(axis=0), model.heading_pdf.shape)
    return dataclasses.replace(model, heading_pdf=np.ascontiguousarray(mean))


@register("doc_time_averaged", label="DOC planned on the time-averaged heading law",
          cost="adjoint", stage="DOC, time-averaged heading law")
def doc_time_averaged(case: Case) -> MethodResult:
    """Adjoint DOC from the same start as ``doc_adjoint``, planned on the time-averaged law.

    The plan is optimised for :func:`time_averaged_model` and scored on the true
    target model; ``extras["P_t_planned"]`` is what it promised on the averaged law.
    """
    options = dict(case.options)
    optimiser = options.pop("method", "projected_lbfgs")
    planned = _adjoint(Case(case.scenario, time_averaged_model(case.model), case.budget,
                            case.log, options), optimiser, case.budget.iterations)
    P = float(probability(planned.density, case.model, case.scenario.grid,
                          velocity=planned.control, land=case.scenario.land_mask()))
    case.log(f"  scored on the true heading law: P_t = {P:.4f} (planned on the average: "
             f"{planned.P_t:.4f})")
    planned.extras["P_t_planned"] = planned.P_t
    planned.P_t = P
    return planned


@register("doc_from_static", label="DOC from the static optimum (adjoint, projected L-BFGS)",
          cost="adjoint", stage="DOC from the static optimum", start="free")
def doc_from_static(case: Case) -> MethodResult:
    """Adjoint DOC whose sensors are deployed from the static optimum.

    ``case.options`` may give ``phi0`` (the static optimum, when the caller has it);
    otherwise it is solved first (the scenario's ``initial = "static_optimum"``).
    """
    options = dict(case.options)
    optimiser = options.pop("method", "projected_lbfgs")
    sc = case.scenario.replace(initial="static_optimum")
    return _adjoint(Case(sc, case.model, case.budget, case.log, options), optimiser,
                    case.budget.iterations)


@register("joint_optimum", label="Joint optimum of deployment and control", cost="adjoint",
          stage="joint optimum", start="free", optimiser="joint")
def joint_optimum(case: Case) -> MethodResult:
    """The joint optimum of the deployment and the control, started from DOC's optimum
    from the static optimum, on the scenario grid.

    That start is a feasible point, so the joint optimum scores at least as well as
    DOC from the static optimum, which scores at least the static optimum.
    ``case.options`` may give the start (``phi0``, ``u0``, and ``levels``, 1 for
    that start); otherwise it is solved first (:func:`doc_from_static`).
    """
    options = dict(case.options)
    if "phi0" not in options:
        keep = {k: v for k, v in options.items() if k in ("workers",)}
        start = doc_from_static(Case(case.scenario, case.model, case.budget, case.log, keep))
        options.update(phi0=start.density[0], u0=start.control, levels=1)
    sc = case.scenario.replace(initial="joint")
    return _joint(Case(sc, case.model, case.budget, case.log, options), case.budget.iterations)
