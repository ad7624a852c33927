"""The subcommands: ``paper``, ``verify``, ``run``, ``evaluate``, ``fly``, ``plot``,
``animate`` and ``study``, each a function of the parsed arguments.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from adjointdoc.atomic import atomic_write_text
from adjointdoc.cli.checks import (
    at_least,
    at_most,
    checked_path,
    output_lock,
    path_exists,
    plot_target,
    refuse_existing,
    resource_limits,
)
from adjointdoc.cli.codes import EXIT_FAIL, EXIT_OK
from adjointdoc.errors import ConfigError, OutputError, ValidationError
from adjointdoc.locking import check_owner, prepare_folder

# ----------------------------------------------------------------- commands


def cmd_paper(args) -> int:
    """``adjointdoc paper``: Table I, the heading map and the figures."""
    # lazy: Numba loads on first use, not when this module is imported
    from adjointdoc.paper import run_paper

    out = prepare_folder(args.out)
    with output_lock(out, "paper"):
        # paper replaces its own earlier outputs, never another command's
        check_owner(out, "paper", args.overwrite)
        s = run_paper(out, quick=args.quick, overwrite=True)
    print(f"Table I ({out / 'table1.md'}):")
    print((out / "table1.md").read_text())
    print(f"total {s['total_seconds']:.1f} s")
    return EXIT_OK


def cmd_verify(args) -> int:
    """``adjointdoc verify``: the verification battery."""
    # lazy: `import adjointdoc.cli` stays free of NumPy (a command loads what it needs)
    from adjointdoc.battery import run_battery

    rows = run_battery(quick=args.quick)
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        w = max(len(r["check"]) for r in rows)
        print(f"{'check':<{w}}  {'value':>12}  {'threshold':>12}  pass")
        for r in rows:
            print(f"{r['check']:<{w}}  {r['value']:>12.4g}  {r['threshold']:>12.4g}  "
                  f"{'yes' if r['passed'] else 'NO'}")
        print(f"{sum(r['passed'] for r in rows)}/{len(rows)} checks passed")
    return EXIT_OK if all(r["passed"] for r in rows) else EXIT_FAIL


#: the named choices of the scenario's text keys (their one definition is adjointdoc.choices)
_CHOICE_KEYS = {"scheme": "SCHEMES", "limiter": "LIMITERS", "stepper": "STEPPERS",
                "detection_form": "DETECTION_FORMS", "coverage_model": "COVERAGE_MODELS"}


def scenario_keys() -> list[dict]:
    """Every scenario key: ``key``, ``type``, ``default``, ``quick`` and ``allowed``.

    ``quick`` is the value of :meth:`Scenario.quick` (the reduced resolution a study
    with ``quick = true`` starts from); ``allowed`` is the key's own range or its
    choices. Bounds that tie keys together (``gamma <= n_agents``, ...) are checked
    when a scenario is built.
    """
    # lazy: `import adjointdoc.cli` stays free of NumPy (a command loads what it needs)
    from adjointdoc import choices
    from adjointdoc.scenario import BOUNDS, INT64_MAX, Scenario, initial_allowed
    from adjointdoc.scenario.model import SEA_KEYS, sea_allowed

    rows = []
    quick = Scenario.quick().to_dict()
    for key, default in Scenario().to_dict().items():
        if key in BOUNDS:
            lo, lo_in, hi, unit = BOUNDS[key]
            top = ("< inf" if hi == float("inf") else
                   "<= 2**63 - 1" if hi == INT64_MAX else f"<= {hi:g}{unit}")
            allowed = f"{lo:g} {'<=' if lo_in else '<'} {key} {top}"
        elif key in _CHOICE_KEYS:
            allowed = "one of " + ", ".join(getattr(choices, _CHOICE_KEYS[key]))
        elif key == "initial":
            allowed = initial_allowed()
        elif key in SEA_KEYS:
            allowed = sea_allowed(key)
        else:
            allowed = "text"
        rows.append({"key": key, "type": type(default).__name__, "default": default,
                     "quick": quick[key], "allowed": allowed})
    return rows


def cmd_list_keys() -> int:
    """Print :func:`scenario_keys` as a table (``adjointdoc run --list-keys``)."""
    rows = scenario_keys()
    head = {"key": "key", "type": "type", "default": "default", "quick": "quick",
            "allowed": "allowed range"}
    text = [{k: (v if k in ("key", "type", "allowed") else repr(v)) for k, v in r.items()}
            for r in rows]
    width = {k: max(len(str(r[k])) for r in [head, *text]) for k in head}
    for r in [head, *text]:
        print("  ".join(str(r[k]).ljust(width[k]) for k in head).rstrip())
    print("Set a key with key=value (run, study) or in a scenario TOML file; keys are also "
          "bounded together (e.g. gamma <= n_agents, window_hours <= horizon_hours, "
          "n_headings even).")
    return EXIT_OK


def _load_scenario(path: str, overrides: list[str]):
    # lazy: `import adjointdoc.cli` stays free of NumPy (a command loads what it needs)
    from adjointdoc.scenario import Scenario

    if path and "=" in path and not path_exists(path):
        # argparse binds the first positional to the scenario file, so
        # ``run n_agents=40`` means an override, not a file called "n_agents=40"
        overrides = [path, *overrides]
        path = ""
    if path and not path_exists(checked_path("scenario file", path)):
        raise ConfigError(
            f"scenario file {path!r} does not exist; give the path of a TOML file, or omit it "
            f"to use the paper's Section VI scenario"
        )
    sc = Scenario.from_toml(path) if path else Scenario()
    return sc.with_overrides(overrides) if overrides else sc


def _check_run(args, sc) -> None:
    """Every argument of ``run``, and the run's memory and work, before anything is written."""
    # lazy: `import adjointdoc.cli` stays free of NumPy (a command loads what it needs)
    from adjointdoc import resources
    from adjointdoc.initial import check_initial

    at_least("--maxiter", args.maxiter, 1, "optimiser iterations")
    at_least("--checkpoint-every", args.checkpoint_every, 1, "iterations between checkpoints")
    if sc.initial == "joint" and args.method != JOINT_OPTIMISER:
        raise ValidationError(
            f"--method {args.method} does not apply to initial=joint, which optimises the "
            f"deployment and the control together by a solve of its own; drop "
            f"--method (or give --method {JOINT_OPTIMISER}), or choose another initial "
            f"(e.g. initial=static_optimum)"
        )
    if args.method == "fbsm" and sc.control_effort == 0:
        raise ValidationError(
            "--method fbsm needs a positive effort weight, but the scenario has "
            "control_effort=0; set e.g. control_effort=1e-5 (FBSM solves dH/du = 0, which "
            "has no pointwise solution without the effort term) or use --method projected_lbfgs"
        )
    est = resources.estimate_run(sc, args.method, args.maxiter)

    def again(d, opts):
        return resources.estimate_run(d, args.method, (opts or {}).get("maxiter", args.maxiter))

    resources.check(est, resource_limits(args), scenario=sc, estimate_of=again,
                    options={"maxiter": (args.maxiter, 200)})
    # after the resource check: a file on the scenario grid is as large as the grid
    check_initial(sc)


#: the --method a run of initial=joint accepts: the default, which it does not use
JOINT_OPTIMISER = "projected_lbfgs"
#: the method name in the checkpoint of a run of initial=joint (``adjointdoc.joint``'s, which
#: is not imported here: it loads Numba)
JOINT_METHOD = "joint"


def resume_method(args, checkpoint_method: str) -> str:
    """The method a checkpoint of ``run --resume`` must have been written by.

    ``"joint"`` when the scenario's initial is ``"joint"``, else ``--method``. A
    checkpoint of the other kind of solve is refused here, with the fix.

    Raises
    ------
    ConfigError
        If the scenario cannot be loaded.
    ValidationError
        If the checkpoint is of a joint solve and the scenario's initial is not
        ``"joint"``, or the other way round.
    """
    sc = _load_scenario(args.scenario, args.overrides)
    joint = sc.initial == "joint"
    if (checkpoint_method == JOINT_METHOD) != joint:
        what = ("a joint solve of deployment and control (initial=joint)"
                if checkpoint_method == JOINT_METHOD else
                f"a DOC solve by {checkpoint_method!r}")
        fix = ("resume with initial=joint" if checkpoint_method == JOINT_METHOD else
               f"resume with the scenario's initial of that run (not joint) and --method "
               f"{checkpoint_method}")
        raise ValidationError(
            f"checkpoint {str(Path(args.out) / CHECKPOINT)!r} was written by {what}, but the "
            f"scenario has initial={sc.initial!r}; {fix}, or start again with --overwrite"
        )
    return JOINT_METHOD if joint else args.method


CHECKPOINT = "checkpoint.npz"


def _run_title(args, sc) -> str:
    """What ``run`` solved, for the CF title of solution.nc (and the plot made from it)."""
    given = [args.scenario, *args.overrides] if args.scenario else list(args.overrides)
    files = [a for a in given if Path(a).is_file()]
    overrides = [a for a in given if a not in files]
    what = f"scenario {Path(files[0]).name}" if files else "the Section VI scenario"
    if overrides:
        what += f" ({', '.join(overrides)})"
    if sc.initial == "joint":
        return f"Joint optimum of deployment and control of {what}: maximise P_t over both"
    return f"Adjoint DOC of {what}: maximise P_t by {args.method}"


def cmd_run(args) -> int:
    """``adjointdoc run``: solve one scenario and write its solution."""
    sc = _load_scenario(args.scenario, args.overrides)
    _check_run(args, sc)
    ckpt = Path(args.out) / CHECKPOINT
    if args.resume and not ckpt.is_file():
        raise ValidationError(
            f"--resume: {str(ckpt)!r} does not exist; there is no interrupted run in "
            f"{args.out!r} to continue, so run without --resume"
        )
    out = prepare_folder(args.out)
    with output_lock(out, "run"):
        # checked under the lock: another run may have finished meanwhile
        check_owner(out, "run", args.overwrite)
        refuse_existing(out, args.out, "solution.nc", args.overwrite)
        if ckpt.is_file() and not (args.resume or args.overwrite):
            raise OutputError(
                f"{args.out!r} holds {CHECKPOINT} from an interrupted run; pass --resume to "
                f"continue it or --overwrite to start again"
            )
        return _solve(args, sc, out, ckpt)


def _solve(args, sc, out: Path, ckpt: Path) -> int:
    # lazy: Numba loads on first use, not when this module is imported
    from adjointdoc.detection import TargetModel, probability
    from adjointdoc.doc import solve_adjoint_doc
    from adjointdoc.initial import joint_initial, resolve_initial
    from adjointdoc.io import jsonable, optimum_dataset, solution_dataset, write_netcdf
    from adjointdoc.joint import solve_joint_optimum
    from adjointdoc.optimize import Checkpointing
    from adjointdoc.progress import RunProgress, format_seconds, probability_tracker

    model = TargetModel.from_scenario(sc)
    joint = sc.initial == "joint"
    progress = RunProgress(args.maxiter, label=JOINT_METHOD if joint else args.method)

    def level(i, n, J):
        # each grid of the continuation gets its own set-up line, counter and P_t
        progress.new_level(f"grid {i + 1}/{n}: {J.problem.grid.nx} x {J.problem.grid.ny}")
        progress.probability = probability_tracker(J)

    checkpointing = Checkpointing(ckpt, every=args.checkpoint_every,
                                  resume=ckpt if args.resume else None)
    # --maxiter bounds every solve of the run: the DOC's and an initial static optimum's
    common = {"model": model, "maxiter": args.maxiter, "levels": args.levels,
              "callback": progress, "on_level": level, "checkpointing": checkpointing}
    initial = None  # a run from the random mixture writes the files it always wrote
    try:
        if joint:
            res, J = solve_joint_optimum(sc, **common)
            initial = joint_initial(res)
        else:
            phi0 = None
            if sc.initial != "random":
                start = resolve_initial(sc, model=model, maxiter=args.maxiter,
                                        levels=args.levels)
                phi0, initial = start.density, start.summary()
            res, J = solve_adjoint_doc(sc, method=args.method, phi0=phi0, **common)
    finally:
        progress.close()
    phi = J.state(res.u)
    P = float(probability(phi, model, sc.grid, velocity=res.u, land=sc.land_mask()))
    attrs = {"scenario": sc.to_dict(), "seed": sc.seed, "P_t": P,
             "title": _run_title(args, sc), "initial_density": initial}
    if joint:
        ds = solution_dataset(
            J.problem, phi, res.u, costate=J.costate(res.u), history=res.history,
            method=JOINT_METHOD, status=res.status, objective_value=res.J,
            optimality_residual=res.residual, objective=J.objective.describe(), **attrs)
    else:
        ds = optimum_dataset(res, J, **attrs)
    ds = ds.assign(model.to_dataset_vars())
    ds.attrs.update(model.to_attrs())
    write_netcdf(ds, out / "solution.nc")
    summary = {"P_t": P, "J": res.J, "status": res.status, "message": res.message,
               "iterations": res.n_iter, "projected_residual": res.residual,
               "relative_residual": res.relative_residual, "seconds": res.seconds,
               "levels": [lv if isinstance(lv, dict) else vars(lv) for lv in res.levels],
               **({} if initial is None else {"initial_density": initial}),
               "scenario": sc.to_dict()}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=jsonable))
    # solution.nc now holds everything the checkpoint did
    ckpt.unlink(missing_ok=True)
    print(f"P_t = {P:.4f} ({res.status} after {res.n_iter} iterations, "
          f"{format_seconds(progress.seconds)}); wrote {out}")
    return EXIT_OK


def cmd_evaluate(args) -> int:
    """``adjointdoc evaluate``: score a stored density."""
    # lazy: Numba loads on first use, not when this module is imported
    from adjointdoc import resources
    from adjointdoc.detection import evaluate_dataset
    from adjointdoc.io import read_netcdf
    from adjointdoc.solution_check import validate_solution

    ds = read_netcdf(args.file, require=("density", "heading_pdf"))
    sizes = validate_solution(ds, args.file)
    resources.check(resources.estimate_evaluation(sizes), resource_limits(args))
    result = evaluate_dataset(ds, form=args.form, sizes=sizes, coverage_model=args.coverage,
                              source=args.file)
    if args.json:
        print(json.dumps(result, indent=1, default=float))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return EXIT_OK


def fly_target(output: str, source: str, overwrite: bool) -> Path:
    """The agents file ``fly`` writes: a new ``.nc`` path (or ``--overwrite``), not its input."""
    out = Path(output)
    if out.suffix.lower() != ".nc":
        raise ValidationError(f"-o {output!r} must name a NetCDF file ending in .nc (the "
                              f"agents file); use e.g. -o {str(out.with_suffix('.nc'))!r}")
    if out.is_dir():
        raise OutputError(f"-o {output!r} is a folder; give a file name such as "
                          f"{str(out / 'agents.nc')!r}")
    if path_exists(source) and out.exists() and out.resolve() == Path(source).resolve():
        raise ValidationError(f"-o {output!r} is the solution file fly reads; give another "
                              f"name, e.g. -o {str(out.with_name(out.stem + '_agents.nc'))!r}")
    if out.exists() and not overwrite:
        raise OutputError(f"-o {output!r} exists; pass --overwrite to replace it or choose "
                          f"another -o")
    parent = out.parent
    while not parent.exists():  # write_netcdf creates the missing folders
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write -o {output!r}: {str(parent)!r} is not a writable "
                          f"folder; choose another path")
    return out


def cmd_fly(args) -> int:
    """``adjointdoc fly``: agents fly a stored plan."""
    # lazy: Numba loads on first use, not when this module is imported
    from adjointdoc.agents.flight import MAX_AGENTS, MAX_TARGETS, fly_solution
    from adjointdoc.io import read_netcdf, write_netcdf

    out = fly_target(args.output, args.file, args.overwrite)  # before the work
    if args.n_agents is not None:
        at_least("--agents", args.n_agents, 1, "agents to fly")
        at_most("--agents", args.n_agents, MAX_AGENTS, "agents to fly")
    at_least("--targets", args.targets, 1, "targets of the Monte Carlo")
    at_most("--targets", args.targets, MAX_TARGETS, "targets of the Monte Carlo")
    if args.seed is not None:
        at_least("--seed", args.seed, 0, "seeds are non-negative integers")
    ds = read_netcdf(args.file, require=("density", "heading_pdf"))
    agents, s = fly_solution(ds, n_agents=args.n_agents, mode=args.mode, seed=args.seed,
                             mc_targets=args.targets, source=args.file)
    write_netcdf(agents, out, overwrite=args.overwrite)
    print(f"P_t = {s['P_t_density']:.4f} (density), {s['P_t_monte_carlo']:.4f} +- "
          f"{s['P_t_monte_carlo_stderr']:.4f} ({s['n_agents']} agents' Monte Carlo, "
          f"{s['n_targets']} targets, {s['controller_mode']}); wrote {out}")
    return EXIT_OK


def cmd_plot(args) -> int:
    """``adjointdoc plot``: the figure of a stored solution."""
    # lazy: `import adjointdoc.cli` stays free of NumPy (a command loads what it needs)
    from adjointdoc.io import agent_tracks, check_density_layout, is_agents_dataset, read_netcdf
    from adjointdoc.plotting import is_study_dataset, plot_dataset

    plot_target(args.output, args.file)  # before reading: a bad path fails at once
    ds = read_netcdf(args.file)
    # the checks with the file's name; plot_dataset repeats them without it
    if "density" in ds.variables:
        check_density_layout(ds, args.file)
    elif is_agents_dataset(ds):
        agent_tracks(ds, args.file)
    elif not is_study_dataset(ds):
        raise ValidationError(
            f"{args.file!r} holds neither a density (solution file), agent tracks nor a "
            f"study's P_t (variables found: {sorted(map(str, ds.data_vars))}); give a file "
            f"written by adjointdoc"
        )
    out = plot_target(args.output, args.file)
    plot_dataset(ds, out)
    print(f"wrote {out}")
    return EXIT_OK


def cmd_animate(args) -> int:
    """``adjointdoc animate``: an animation of a stored solution."""
    # lazy: `import adjointdoc.cli` stays free of NumPy (a command loads what it needs)
    from adjointdoc.animation import animation_frames, write_animation
    from adjointdoc.io import agent_tracks, check_agents_over, check_density_layout, read_netcdf

    ds = read_netcdf(args.file, require=("density",))
    check_density_layout(ds, args.file)
    agents = read_netcdf(args.agents) if args.agents else None
    if agents is not None:
        check_agents_over(agent_tracks(agents, args.agents), ds, args.agents, args.file)
    out = Path(args.output) if args.output else Path(args.file).with_suffix(".gif")
    write_animation(ds, agents, out, fps=args.fps, max_frames=args.max_frames)
    n = len(animation_frames(ds.sizes["time"], args.max_frames))
    print(f"wrote {out} ({n} frames, {out.stat().st_size / 1e6:.2f} MB)")
    return EXIT_OK


def cmd_study(args) -> int:
    """``adjointdoc study``: a parameter study."""
    # lazy: `import adjointdoc.cli` stays free of NumPy (a command loads what it needs)
    from adjointdoc.io import read_netcdf
    from adjointdoc.studies import run_study_file, summary_table

    out = run_study_file(args.study, scheduler=args.scheduler, workers=args.workers,
                         out=args.out, overrides=args.overrides, limits=resource_limits(args),
                         plan=lambda line: print(line, flush=True), overwrite=args.overwrite)
    print(summary_table(read_netcdf(out)))
    print(f"wrote {out}")
    return EXIT_OK
