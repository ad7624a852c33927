"""The ``adjointdoc`` command line.

Subcommands: ``run``, ``paper``, ``verify``, ``study``, ``plot``, ``animate``,
``evaluate``.
Every error adjointdoc raises on purpose is printed as one line without a
traceback, with exit code 2 (bad input) or 3 (numerical failure); a failed
verification exits with 1.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["main"]

EXIT_OK, EXIT_FAIL, EXIT_INPUT, EXIT_NUMERIC = 0, 1, 2, 3


def _out_dir(path: str, overwrite: bool, marker: str) -> Path:
    from adjointdoc.errors import OutputError

    out = Path(path)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {path!r} is a file; give a folder")
    if (out / marker).exists() and not overwrite:
        raise OutputError(
            f"{path!r} already holds {marker}; pass --overwrite to replace it or choose "
            f"another --out folder"
        )
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create the output folder {path!r}: {e.strerror}") from e
    probe = out / ".adjointdoc-write-test"
    try:
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise OutputError(
            f"the output folder {path!r} is not writable ({e.strerror}); choose another --out"
        ) from e
    return out


# ----------------------------------------------------------------- commands


def cmd_paper(args) -> int:
    from adjointdoc.paper import run_paper

    out = _out_dir(args.out, True, "summary.json")
    s = run_paper(out, quick=args.quick, overwrite=True)
    print(f"Table I ({out / 'table1.md'}):")
    print((out / "table1.md").read_text())
    print(f"total {s['total_seconds']:.1f} s")
    return EXIT_OK


def cmd_verify(args) -> int:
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


def _load_scenario(path: str, overrides: list[str]):
    from adjointdoc.errors import ConfigError
    from adjointdoc.scenario import Scenario

    if path and "=" in path and not Path(path).exists():
        # argparse binds the first positional to the scenario file, so
        # ``run n_agents=40`` means an override, not a file called "n_agents=40"
        overrides = [path, *overrides]
        path = ""
    if path and not Path(path).is_file():
        raise ConfigError(
            f"scenario file {path!r} does not exist; give the path of a TOML file, or omit it "
            f"to use the paper's Section VI scenario"
        )
    sc = Scenario.from_toml(path) if path else Scenario()
    return sc.with_overrides(overrides) if overrides else sc


CHECKPOINT = "checkpoint.npz"


def _run_title(args) -> str:
    """What ``run`` solved, for the CF title of solution.nc (and the plot made from it)."""
    given = [args.scenario, *args.overrides] if args.scenario else list(args.overrides)
    files = [a for a in given if Path(a).is_file()]
    overrides = [a for a in given if a not in files]
    what = f"scenario {Path(files[0]).name}" if files else "the Section VI scenario"
    if overrides:
        what += f" ({', '.join(overrides)})"
    return f"Adjoint DOC of {what}: maximise P_t by {args.method}"


def cmd_run(args) -> int:
    from adjointdoc.detection import TargetModel, probability
    from adjointdoc.doc import doc_functional
    from adjointdoc.errors import OutputError, ValidationError
    from adjointdoc.io import atomic_write_text, write_netcdf
    from adjointdoc.optimize import minimize
    from adjointdoc.progress import RunProgress, format_seconds, probability_tracker

    sc = _load_scenario(args.scenario, args.overrides)
    if args.checkpoint_every < 1:
        raise ValidationError(
            f"--checkpoint-every {args.checkpoint_every} must be >= 1 (iterations between "
            f"checkpoints); use e.g. --checkpoint-every 5"
        )
    ckpt = Path(args.out) / CHECKPOINT
    if args.resume and not ckpt.is_file():
        raise ValidationError(
            f"--resume: {str(ckpt)!r} does not exist; there is no interrupted run in "
            f"{args.out!r} to continue, so run without --resume"
        )
    if ckpt.is_file() and not (args.resume or args.overwrite):
        raise OutputError(
            f"{args.out!r} holds {CHECKPOINT} from an interrupted run; pass --resume to "
            f"continue it or --overwrite to start again"
        )
    out = _out_dir(args.out, args.overwrite, "solution.nc")
    progress = RunProgress(args.maxiter, label=args.method)
    model = TargetModel.from_scenario(sc)

    # the same steps as doc.solve_adjoint_doc, plus the checkpoint of this output folder
    J = doc_functional(sc, model=model)
    progress.probability = probability_tracker(J)
    try:
        res = minimize(J, J.problem.zero_control(), method=args.method, maxiter=args.maxiter,
                       rtol=1e-4, callback=progress, checkpoint=ckpt,
                       checkpoint_every=args.checkpoint_every,
                       resume=ckpt if args.resume else None, scenario=sc.to_dict())
    finally:
        progress.close()
    phi = J.state(res.u)
    P = probability(phi[:-1], model, sc.grid)
    ds = res.to_dataset(J, scenario=sc.to_dict(), seed=sc.seed, P_t=P, title=_run_title(args))
    ds = ds.assign(model.to_dataset_vars())
    ds.attrs.update(model.to_attrs())
    write_netcdf(ds, out / "solution.nc")
    summary = {"P_t": P, "J": res.J, "status": res.status, "iterations": res.n_iter,
               "projected_residual": res.residual, "seconds": res.seconds,
               "scenario": sc.to_dict()}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    # solution.nc now holds everything the checkpoint did
    ckpt.unlink(missing_ok=True)
    print(f"P_t = {P:.4f} ({res.status} after {res.n_iter} iterations, "
          f"{format_seconds(progress.seconds)}); wrote {out}")
    return EXIT_OK


def cmd_evaluate(args) -> int:
    from adjointdoc.detection import evaluate_dataset
    from adjointdoc.io import read_netcdf

    ds = read_netcdf(args.file, require=("density", "heading_pdf"))
    result = evaluate_dataset(ds, form=args.form)
    if args.json:
        print(json.dumps(result, indent=1, default=float))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return EXIT_OK


def cmd_plot(args) -> int:
    from adjointdoc.io import read_netcdf
    from adjointdoc.plotting import plot_dataset

    ds = read_netcdf(args.file)
    if "density" not in ds.variables and "x" not in ds.data_vars:
        from adjointdoc.errors import ValidationError

        raise ValidationError(
            f"{args.file!r} holds neither a density (solution file) nor agent tracks; "
            f"give a file written by adjointdoc"
        )
    out = Path(args.output) if args.output else Path(args.file).with_suffix(".png")
    plot_dataset(ds, out)
    print(f"wrote {out}")
    return EXIT_OK


def cmd_animate(args) -> int:
    from adjointdoc.animation import animation_frames, write_animation
    from adjointdoc.io import read_netcdf

    ds = read_netcdf(args.file, require=("density",))
    agents = read_netcdf(args.agents, require=("x", "y")) if args.agents else None
    out = Path(args.output) if args.output else Path(args.file).with_suffix(".gif")
    write_animation(ds, agents, out, fps=args.fps, max_frames=args.max_frames)
    n = len(animation_frames(ds.sizes["time"], args.max_frames))
    print(f"wrote {out} ({n} frames, {out.stat().st_size / 1e6:.2f} MB)")
    return EXIT_OK


def cmd_study(args) -> int:
    from adjointdoc.io import read_netcdf
    from adjointdoc.studies import run_study_file, summary_table

    out = run_study_file(args.study, scheduler=args.scheduler, workers=args.workers,
                         out=args.out, overrides=args.overrides)
    print(summary_table(read_netcdf(out)))
    print(f"wrote {out}")
    return EXIT_OK


# -------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="adjointdoc",
        description="Distributed optimal control of agent densities by the adjoint method.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("paper", help="regenerate Fig. 1, Fig. 3 and Table I")
    s.add_argument("--out", default="paper_output", help="output folder (default paper_output)")
    s.add_argument("--quick", action="store_true",
                   help="reduced grid and iterations, a smoke run of about 2 min instead of "
                        "the full run (default: off)")
    s.set_defaults(func=cmd_paper)

    s = sub.add_parser("verify", help="run the verification battery (dot, Taylor, LQ, ...)")
    s.add_argument("--json", action="store_true",
                   help="print a JSON list of checks (default: off, a table)")
    s.add_argument("--quick", action="store_true",
                   help="skip the slower checks (default: off, run them all)")
    s.set_defaults(func=cmd_verify)

    s = sub.add_parser("run", help="solve a scenario by the adjoint method")
    s.add_argument("scenario", nargs="?", default="",
                   help="scenario TOML file (default: the paper's Section VI)")
    s.add_argument("overrides", nargs="*", metavar="key=value",
                   help="scenario overrides (default: none)")
    s.add_argument("--out", required=True,
                   help="output folder for solution.nc and summary.json (required, no default)")
    s.add_argument("--method", default="lbfgsb", choices=["lbfgsb", "projected_gradient", "fbsm"],
                   help="optimiser; fbsm needs control_effort > 0 (default lbfgsb)")
    s.add_argument("--maxiter", type=int, default=60, metavar="N",
                   help="at most N optimiser iterations (default 60)")
    s.add_argument("--overwrite", action="store_true",
                   help="replace an existing solution (default: off, refuse)")
    s.add_argument("--resume", action="store_true",
                   help=f"continue an interrupted run from OUT/{CHECKPOINT} (default: off)")
    s.add_argument("--checkpoint-every", type=int, default=5, metavar="N",
                   help=f"write OUT/{CHECKPOINT} every N iterations (default 5)")
    s.set_defaults(func=cmd_run)

    s = sub.add_parser("study", help="run a parameter study (on Dask)")
    s.add_argument("study", help="study TOML file")
    s.add_argument("overrides", nargs="*", metavar="key=value",
                   help="base scenario overrides (default: none)")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="address of an existing Dask scheduler, e.g. tcp://host:8786 "
                        "(default: none, an embedded LocalCluster)")
    g.add_argument("--workers", type=int, metavar="N",
                   help="worker processes of the embedded LocalCluster (default: the cores "
                        "available, at most one per case to run)")
    s.add_argument("--out", help="output folder (default: from the study file)")
    s.set_defaults(func=cmd_study)

    s = sub.add_parser("plot", help="plot a solution or agents NetCDF file")
    s.add_argument("file", help="solution or agents NetCDF file")
    s.add_argument("-o", "--output", help="PNG path (default: FILE with .png)")
    s.set_defaults(func=cmd_plot)

    from adjointdoc import animation

    s = sub.add_parser("animate", help="animate a solution file, its agents moving over it")
    s.add_argument("file", help="solution NetCDF file (density on time, y, x)")
    s.add_argument("--agents", metavar="AGENTS.nc",
                   help="agents NetCDF file of the same run (default: none, the density only)")
    s.add_argument("-o", "--output", metavar="OUT.gif|OUT.mp4",
                   help="animation file: .gif (Pillow) or .mp4 (needs ffmpeg) "
                        "(default: FILE with .gif)")
    s.add_argument("--fps", type=int, default=animation.FPS,
                   help=f"frames per second (default {animation.FPS})")
    s.add_argument("--max-frames", type=int, default=animation.MAX_FRAMES, metavar="N",
                   help=f"at most N frames, evenly spread over the horizon "
                        f"(default {animation.MAX_FRAMES})")
    s.set_defaults(func=cmd_animate)

    s = sub.add_parser("evaluate", help="P_t of a stored density")
    s.add_argument("file", help="solution NetCDF file written by run or paper")
    s.add_argument("--form", choices=["poisson", "binomial"], default=None,
                   help="detection form (default: the one stored in the file)")
    s.add_argument("--json", action="store_true",
                   help="print JSON (default: off, one line per value)")
    s.set_defaults(func=cmd_evaluate)
    return p


def _terminate(signum, frame):
    # SIGTERM (a batch scheduler, ``kill``) gets the same orderly exit as Ctrl-C
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    import signal

    from adjointdoc.errors import AdjointdocError, NumericalError

    parser = build_parser()
    args = parser.parse_args(argv)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return args.func(args)
    except NumericalError as e:
        print(f"adjointdoc {args.command}: numerical failure: {e}", file=sys.stderr)
        return EXIT_NUMERIC
    except AdjointdocError as e:
        print(f"adjointdoc {args.command}: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        hint = ""
        if args.command == "run":
            hint = f"; continue with --resume from {str(Path(args.out) / CHECKPOINT)!r}"
        print(f"adjointdoc {args.command}: interrupted; outputs already written are "
              f"complete{hint}", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
