"""The ``adjointdoc`` command line.

Subcommands: ``run``, ``paper``, ``verify``, ``study``, ``plot``, ``animate``,
``evaluate``.
Every error adjointdoc raises on purpose is printed as one line without a
traceback, with exit code 2 (bad input) or 3 (numerical failure); a failed
verification exits with 1. Any other exception is a bug: it is printed as one
line naming the command and the file holding the full traceback, with exit
code 4. Arguments, paths and the resources a command needs are checked before
any work starts.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

__all__ = ["main", "EXIT_OK", "EXIT_FAIL", "EXIT_INPUT", "EXIT_NUMERIC", "EXIT_INTERNAL",
           "EXIT_INTERRUPTED"]

EXIT_OK, EXIT_FAIL, EXIT_INPUT, EXIT_NUMERIC = 0, 1, 2, 3
#: an unexpected exception (a bug): one line, the traceback in a file
EXIT_INTERNAL = 4
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (exit 2), like every other adjointdoc error."""

    def error(self, message: str):
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _out_dir(path: str, overwrite: bool, marker: str) -> Path:
    """Prepare the folder ``path`` and refuse it if it holds ``marker`` (unless ``overwrite``)."""
    from adjointdoc.locking import prepare_folder

    out = prepare_folder(path)
    _refuse_existing(out, path, marker, overwrite)
    return out


def _refuse_existing(out: Path, path: str, marker: str, overwrite: bool) -> None:
    from adjointdoc.errors import OutputError

    if (out / marker).exists() and not overwrite:
        raise OutputError(
            f"{path!r} already holds {marker}; pass --overwrite to replace it or choose "
            f"another --out folder"
        )


def _lock(out: Path, command: str):
    """The output-folder lock, with a stale-lock warning printed as one line."""
    from adjointdoc.locking import OutputLock

    def warn(msg: str) -> None:
        print(f"adjointdoc {command}: warning: {msg}", file=sys.stderr)

    return OutputLock(out, command, warn=warn)


def _exists(path: str | Path) -> bool:
    try:
        return Path(path).exists()
    except (OSError, ValueError):  # a name too long for the file system, a NUL byte
        return False


def _checked_path(option: str, path: str | Path) -> str:
    """``path`` if the file system can look it up (it need not exist); else a clear error."""
    from adjointdoc.errors import ValidationError

    try:
        os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        pass
    except (OSError, ValueError) as e:
        why = getattr(e, "strerror", None) or str(e)
        shown = str(path) if len(str(path)) <= 80 else f"{str(path)[:60]}...({len(str(path))} " \
                                                          f"characters)"
        raise ValidationError(f"{option} {shown!r} cannot be used as a path ({why}); give a "
                              f"shorter or valid path") from None
    return str(path)


def _check_paths(args) -> None:
    """Every path argument of the command can be looked up (before any work)."""
    for option, attr in (("--out", "out"), ("-o", "output"), ("FILE", "file"),
                         ("STUDY", "study")):
        value = getattr(args, attr, None)
        if value:
            _checked_path(option, value)


def _limits(args):
    from adjointdoc.resources import Limits

    return Limits.default(args.max_memory_gb, args.max_work)


def _at_least(option: str, value: int, low: int, what: str) -> None:
    from adjointdoc.errors import ValidationError

    if value < low:
        raise ValidationError(f"{option} {value} must be >= {low} ({what}); use e.g. "
                              f"{option} {max(low, 5)}")


# ----------------------------------------------------------------- commands


def cmd_paper(args) -> int:
    from adjointdoc.locking import check_owner, prepare_folder
    from adjointdoc.paper import run_paper

    out = prepare_folder(args.out)
    with _lock(out, "paper"):
        # paper replaces its own earlier outputs, never another command's
        check_owner(out, "paper", args.overwrite)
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

    if path and "=" in path and not _exists(path):
        # argparse binds the first positional to the scenario file, so
        # ``run n_agents=40`` means an override, not a file called "n_agents=40"
        overrides = [path, *overrides]
        path = ""
    if path and not _exists(_checked_path("scenario file", path)):
        raise ConfigError(
            f"scenario file {path!r} does not exist; give the path of a TOML file, or omit it "
            f"to use the paper's Section VI scenario"
        )
    sc = Scenario.from_toml(path) if path else Scenario()
    return sc.with_overrides(overrides) if overrides else sc


def _check_run(args, sc) -> None:
    """Every argument of ``run``, and the run's memory and work, before anything is written."""
    from adjointdoc import resources
    from adjointdoc.errors import ValidationError

    _at_least("--maxiter", args.maxiter, 1, "optimiser iterations")
    _at_least("--checkpoint-every", args.checkpoint_every, 1, "iterations between checkpoints")
    if args.method == "fbsm" and sc.control_effort == 0:
        raise ValidationError(
            "--method fbsm needs a positive effort weight, but the scenario has "
            "control_effort=0; set e.g. control_effort=1e-5 (FBSM solves dH/du = 0, which "
            "has no pointwise solution without the effort term) or use --method projected_lbfgs"
        )
    est = resources.estimate_run(sc, args.method, args.maxiter)

    def again(d, opts):
        return resources.estimate_run(d, args.method, (opts or {}).get("maxiter", args.maxiter))

    resources.check(est, _limits(args), scenario=sc, estimate_of=again,
                    options={"maxiter": (args.maxiter, 200)})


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
    from adjointdoc.errors import OutputError, ValidationError
    from adjointdoc.locking import check_owner, prepare_folder

    sc = _load_scenario(args.scenario, args.overrides)
    _check_run(args, sc)
    ckpt = Path(args.out) / CHECKPOINT
    if args.resume and not ckpt.is_file():
        raise ValidationError(
            f"--resume: {str(ckpt)!r} does not exist; there is no interrupted run in "
            f"{args.out!r} to continue, so run without --resume"
        )
    out = prepare_folder(args.out)
    with _lock(out, "run"):
        # checked under the lock: another run may have finished meanwhile
        check_owner(out, "run", args.overwrite)
        _refuse_existing(out, args.out, "solution.nc", args.overwrite)
        if ckpt.is_file() and not (args.resume or args.overwrite):
            raise OutputError(
                f"{args.out!r} holds {CHECKPOINT} from an interrupted run; pass --resume to "
                f"continue it or --overwrite to start again"
            )
        return _solve(args, sc, out, ckpt)


def _solve(args, sc, out: Path, ckpt: Path) -> int:
    from adjointdoc.atomic import atomic_write_text
    from adjointdoc.detection import TargetModel
    from adjointdoc.io import write_netcdf
    from adjointdoc.methods import Budget, Case, get_method
    from adjointdoc.optimize import Checkpointing
    from adjointdoc.progress import RunProgress, format_seconds, probability_tracker

    model = TargetModel.from_scenario(sc)
    progress = RunProgress(args.maxiter, label=args.method)

    def level(i, n, J):
        # each grid of the continuation gets its own set-up line, counter and P_t
        progress.new_level(f"grid {i + 1}/{n}: {J.problem.grid.nx} x {J.problem.grid.ny}")
        progress.probability = probability_tracker(J)

    checkpointing = Checkpointing(ckpt, every=args.checkpoint_every,
                                  resume=ckpt if args.resume else None)
    try:
        found = get_method("doc_adjoint")(Case(
            sc, model, Budget(iterations=args.maxiter),
            options={"method": args.method, "levels": args.levels, "callback": progress,
                     "on_level": level, "checkpointing": checkpointing}))
    finally:
        progress.close()
    res, J, P = found.solution, found.functional, found.P_t
    ds = res.to_dataset(J, scenario=sc.to_dict(), seed=sc.seed, P_t=P, title=_run_title(args))
    ds = ds.assign(model.to_dataset_vars())
    ds.attrs.update(model.to_attrs())
    write_netcdf(ds, out / "solution.nc")
    summary = {"P_t": P, "J": res.J, "status": res.status, "message": res.message,
               "iterations": res.n_iter, "projected_residual": res.residual,
               "relative_residual": res.relative_residual, "seconds": res.seconds,
               "levels": [vars(lv) for lv in res.levels], "scenario": sc.to_dict()}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    # solution.nc now holds everything the checkpoint did
    ckpt.unlink(missing_ok=True)
    print(f"P_t = {P:.4f} ({res.status} after {res.n_iter} iterations, "
          f"{format_seconds(progress.seconds)}); wrote {out}")
    return EXIT_OK


def cmd_evaluate(args) -> int:
    from adjointdoc import resources
    from adjointdoc.detection import evaluate_dataset
    from adjointdoc.io import read_netcdf
    from adjointdoc.solution_check import validate_solution

    ds = read_netcdf(args.file, require=("density", "heading_pdf"))
    sizes = validate_solution(ds, args.file)
    resources.check(resources.estimate_evaluation(sizes), _limits(args))
    result = evaluate_dataset(ds, form=args.form)
    if args.json:
        print(json.dumps(result, indent=1, default=float))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return EXIT_OK


def _plot_target(output: str | None, source: str) -> Path:
    """The figure path: a known image extension, in a folder that can be written."""
    from matplotlib.backend_bases import FigureCanvasBase

    from adjointdoc.errors import OutputError, ValidationError

    option = "-o" if output else "the default output (FILE with .png)"
    out = Path(output) if output else Path(source).with_suffix(".png")
    formats = sorted(FigureCanvasBase.get_supported_filetypes())
    if out.is_dir():
        raise OutputError(f"{option} {str(out)!r} is a folder; give a file name such as "
                          f"{str(out / 'figure.png')!r}")
    ext = out.suffix.lower().lstrip(".")
    if not ext:
        raise ValidationError(f"{option} {str(out)!r} has no file extension, which picks the "
                              f"image format; add one of {formats} (e.g. "
                              f"{str(out.with_suffix('.png'))!r})")
    if ext not in formats:
        raise ValidationError(f"{option} {str(out)!r}: '.{ext}' is not an image format "
                              f"matplotlib writes; use one of {formats}")
    parent = out.parent
    while not parent.exists():  # save_figure creates the missing folders
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"cannot create the folder of {option} {str(out)!r}: "
                          f"{str(parent)!r} is a file")
    import os

    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write {option} {str(out)!r}: the folder {str(parent)!r} is "
                          f"not writable; choose another path")
    return out


def cmd_plot(args) -> int:
    from adjointdoc.io import read_netcdf
    from adjointdoc.plotting import plot_dataset

    _plot_target(args.output, args.file)  # before reading: a bad path fails at once
    ds = read_netcdf(args.file)
    if "density" not in ds.variables and "x" not in ds.data_vars:
        from adjointdoc.errors import ValidationError

        raise ValidationError(
            f"{args.file!r} holds neither a density (solution file) nor agent tracks; "
            f"give a file written by adjointdoc"
        )
    out = _plot_target(args.output, args.file)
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
                         out=args.out, overrides=args.overrides, limits=_limits(args),
                         plan=lambda line: print(line, flush=True))
    print(summary_table(read_netcdf(out)))
    print(f"wrote {out}")
    return EXIT_OK


# -------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    # the parser's choices come from their one definition; imported here, not at the
    # top, so that importing the command line module stays free of NumPy
    from adjointdoc import animation
    from adjointdoc.choices import DETECTION_FORMS
    from adjointdoc.optimize import METHODS as OPTIMISERS

    p = _Parser(
        prog="adjointdoc",
        description="Distributed optimal control of agent densities by the adjoint method.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("paper", help="regenerate Fig. 1, Fig. 3 and Table I")
    s.add_argument("--out", default="paper_output", help="output folder (default paper_output)")
    s.add_argument("--quick", action="store_true",
                   help="reduced grid, quadrature and Monte Carlo, a smoke run of a few minutes "
                        "instead of the full run (default: off)")
    s.add_argument("--overwrite", action="store_true",
                   help="write into a folder that holds another command's outputs (default: "
                        "off, refuse)")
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
    s.add_argument("--method", default="projected_lbfgs",
                   choices=list(OPTIMISERS),
                   help="optimiser: projected_lbfgs on the speed disk, fbsm (needs "
                        "control_effort > 0), projected_gradient, or lbfgsb on the "
                        "non-admissible box (default projected_lbfgs)")
    s.add_argument("--maxiter", type=int, default=200, metavar="N",
                   help="at most N iterations per grid level; the solve stops on its "
                        "tolerance first (default 200)")
    s.add_argument("--levels", type=int, default=None, metavar="L",
                   help="coarse-to-fine grid levels, 1 for the scenario grid only "
                        "(default: halvings down to 10 cells a side)")
    s.add_argument("--overwrite", action="store_true",
                   help="replace an existing solution (default: off, refuse)")
    s.add_argument("--resume", action="store_true",
                   help=f"continue an interrupted run from OUT/{CHECKPOINT} (default: off)")
    s.add_argument("--checkpoint-every", type=int, default=5, metavar="N",
                   help=f"write OUT/{CHECKPOINT} every N iterations (default 5)")
    _limit_options(s)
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
    _limit_options(s)
    s.set_defaults(func=cmd_study)

    s = sub.add_parser("plot", help="plot a solution or agents NetCDF file")
    s.add_argument("file", help="solution or agents NetCDF file")
    s.add_argument("-o", "--output", help="PNG path (default: FILE with .png)")
    s.set_defaults(func=cmd_plot)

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
    s.add_argument("--form", choices=list(DETECTION_FORMS), default=None,
                   help="detection form (default: the one stored in the file)")
    s.add_argument("--json", action="store_true",
                   help="print JSON (default: off, one line per value)")
    _limit_options(s)
    s.set_defaults(func=cmd_evaluate)
    return p


def _limit_options(s: argparse.ArgumentParser) -> None:
    from adjointdoc.resources import DEFAULT_MAX_WORK, MEMORY_FRACTION

    s.add_argument("--max-memory-gb", type=float, default=None, metavar="GB",
                   help=f"largest planned peak memory (default: {MEMORY_FRACTION:g} of the "
                        f"machine's memory)")
    s.add_argument("--max-work", type=float, default=None, metavar="OPS",
                   help=f"largest planned work in operations of ~1 ns (default "
                        f"{DEFAULT_MAX_WORK:.0e})")


def _terminate(signum, frame):
    # SIGTERM (a batch scheduler, ``kill``) gets the same orderly exit as Ctrl-C
    raise KeyboardInterrupt


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _internal_error(command: str, exc: BaseException) -> str:
    """Write the traceback of an unexpected exception to a file; the one-line report."""
    import os
    import tempfile
    import traceback

    from adjointdoc._version import __version__

    what = f"{type(exc).__name__}: {_one_line(exc)}"[:300]
    try:
        fd, path = tempfile.mkstemp(prefix=f"adjointdoc-{command}-", suffix=".log")
        with os.fdopen(fd, "w") as f:
            f.write(f"adjointdoc {__version__}, argv {sys.argv!r}\n")
            f.write("".join(traceback.format_exception(exc)))
        where = f"the full traceback is in {path}"
    except OSError as e:
        where = f"the traceback could not be written ({e.strerror})"
    return (f"adjointdoc {command}: internal error (a bug, exit {EXIT_INTERNAL}): {what}; "
            f"{where}; please report it")


def _interrupted(args) -> str:
    hint = ""
    if args.command == "run":
        ckpt = Path(args.out) / CHECKPOINT
        if ckpt.is_file():
            hint = f"; continue with --resume from {str(ckpt)!r}"
        else:
            hint = (f"; no checkpoint was written yet (the first comes after "
                    f"{args.checkpoint_every} iterations), so start the run again")
    return (f"adjointdoc {args.command}: interrupted; outputs already written are "
            f"complete{hint}")


def main(argv: list[str] | None = None) -> int:
    import signal

    from adjointdoc.errors import AdjointdocError, NumericalError

    parser = build_parser()
    args = parser.parse_args(argv)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        _check_paths(args)
        return args.func(args)
    except NumericalError as e:
        print(f"adjointdoc {args.command}: numerical failure: {e}", file=sys.stderr)
        return EXIT_NUMERIC
    except AdjointdocError as e:
        print(f"adjointdoc {args.command}: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print(_interrupted(args), file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:  # the last resort: a bug must still end in one line
        print(_internal_error(args.command, e), file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
