"""The argument parser of the command line (its choices from their one definition).
"""

from __future__ import annotations

import argparse

from adjointdoc._version import __version__
from adjointdoc.choices import (
    ANIMATION_FPS,
    ANIMATION_MAX_FRAMES,
    COVERAGE_MODELS,
    DEFAULT_MAX_WORK,
    DETECTION_FORMS,
    MEMORY_FRACTION,
    OPTIMISERS,
)
from adjointdoc.cli.codes import EXIT_INPUT
from adjointdoc.cli.commands import (
    CHECKPOINT,
    cmd_animate,
    cmd_evaluate,
    cmd_fly,
    cmd_list_keys,
    cmd_paper,
    cmd_plot,
    cmd_run,
    cmd_study,
    cmd_verify,
)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (exit 2), like every other adjointdoc error."""

    def error(self, message: str):
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


class _Subcommand(_Parser):
    """A subcommand whose positionals (``key=value`` overrides) may stand among its options.

    ``run nx=24 --levels 1 ny=24`` gives the overrides ``nx=24 ny=24``: the options
    are parsed first, then the words left over as the positionals.
    """

    _intermixing = False

    def parse_known_args(self, args=None, namespace=None):
        # parse_known_intermixed_args parses in two passes, each through this method
        if self._intermixing:
            return super().parse_known_args(args, namespace)
        self._intermixing = True
        try:
            return self.parse_known_intermixed_args(args, namespace)
        finally:
            self._intermixing = False


class _ListKeys(argparse.Action):
    """``--list-keys``: print the scenario keys and exit, like ``--help``."""

    def __init__(self, option_strings, dest, help=None):
        super().__init__(option_strings, dest, nargs=0, default=None, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        cmd_list_keys()
        parser.exit(0)


#: ``fly``'s controllers and default Monte Carlo size: the values of
#: ``adjointdoc.agents.controller.MODES`` and ``adjointdoc.agents.flight.MC_TARGETS``,
#: restated because importing the agents loads xarray, which every other command's
#: start would pay for (tests/test_fly.py checks that they agree)
FLY_MODES = ("feedforward", "potential")
FLY_TARGETS = 20_000


# -------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command."""
    p = _Parser(
        prog="adjointdoc",
        description="Distributed optimal control of agent densities by the adjoint method.",
    )
    p.add_argument("--version", action="version", version=f"adjointdoc {__version__}",
                   help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND",
                           parser_class=_Subcommand)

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

    s = sub.add_parser("run", help="solve a scenario by the adjoint method (from the "
                                   "initial density its key initial names)")
    s.add_argument("scenario", nargs="?", default="",
                   help="scenario TOML file (default: the paper's Section VI)")
    s.add_argument("overrides", nargs="*", metavar="key=value",
                   help="scenario overrides, anywhere among the options (default: none; "
                        "--list-keys shows the keys)")
    s.add_argument("--list-keys", action=_ListKeys,
                   help="print every scenario key with its type, default and allowed range, "
                        "and exit (default: off)")
    s.add_argument("--out", required=True,
                   help="output folder for solution.nc and summary.json (required, no default)")
    s.add_argument("--method", default="projected_lbfgs",
                   choices=list(OPTIMISERS),
                   help="optimiser: projected_lbfgs on the speed disk, fbsm (needs "
                        "control_effort > 0), projected_gradient, or lbfgsb on the "
                        "non-admissible box; initial=joint takes its own solve and only the "
                        "default (default projected_lbfgs)")
    s.add_argument("--maxiter", type=int, default=200, metavar="N",
                   help="at most N iterations per grid level of each solve (the DOC, and "
                        "the static optimum of initial=static_optimum); a solve stops on its "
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
                   help="base scenario overrides, anywhere among the options; a key the sweep, "
                        "a variant or the calibration sets is refused (default: none; "
                        "'adjointdoc run --list-keys' shows the keys)")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="address of an existing Dask scheduler, e.g. tcp://host:8786 "
                        "(default: none, an embedded LocalCluster)")
    g.add_argument("--workers", type=int, metavar="N",
                   help="worker processes of the embedded LocalCluster (default: the cores "
                        "available, at most one per case to run)")
    s.add_argument("--out", help="output folder (default: from the study file)")
    s.add_argument("--overwrite", action="store_true",
                   help="replace OUT/NAME.nc when it holds the result of another study of the "
                        "same name (default: off, refuse)")
    _limit_options(s)
    s.set_defaults(func=cmd_study)

    s = sub.add_parser("fly", help="fly agents over a solution's plan and score their P_t "
                                   "by Monte Carlo")
    s.add_argument("file", help="solution NetCDF file written by run or paper")
    s.add_argument("--agents", dest="n_agents", type=int, default=None, metavar="N",
                   help="agents to fly (default: the file's n_agents)")
    s.add_argument("--mode", choices=list(FLY_MODES), default=FLY_MODES[0],
                   help="controller: feedforward flies the stored control with the "
                        "potential-field correction, potential the potential field alone "
                        f"(default {FLY_MODES[0]})")
    s.add_argument("--seed", type=int, default=None, metavar="S",
                   help="seed of the deployment; the targets take S + 100 (default: the "
                        "scenario's seed)")
    s.add_argument("--targets", type=int, default=FLY_TARGETS, metavar="M",
                   help=f"targets of the Monte Carlo (default {FLY_TARGETS})")
    s.add_argument("-o", "--output", required=True, metavar="AGENTS.nc",
                   help="agents file to write (required, no default)")
    s.add_argument("--overwrite", action="store_true",
                   help="replace an existing agents file (default: off, refuse)")
    s.set_defaults(func=cmd_fly)

    s = sub.add_parser("plot", help="plot a solution, agents or study NetCDF file")
    s.add_argument("file", help="solution, agents or study NetCDF file")
    s.add_argument("-o", "--output", help="PNG path (default: FILE with .png)")
    s.set_defaults(func=cmd_plot)

    s = sub.add_parser("animate", help="animate a solution file, its agents moving over it")
    s.add_argument("file", help="solution NetCDF file (density on time, y, x)")
    s.add_argument("--agents", metavar="AGENTS.nc",
                   help="agents NetCDF file of the same run (default: none, the density only)")
    s.add_argument("-o", "--output", metavar="OUT.gif|OUT.mp4",
                   help="animation file: .gif (Pillow) or .mp4 (needs ffmpeg) "
                        "(default: FILE with .gif)")
    s.add_argument("--fps", type=int, default=ANIMATION_FPS,
                   help=f"frames per second (default {ANIMATION_FPS})")
    s.add_argument("--max-frames", type=int, default=ANIMATION_MAX_FRAMES, metavar="N",
                   help=f"at most N frames, evenly spread over the horizon "
                        f"(default {ANIMATION_MAX_FRAMES})")
    s.set_defaults(func=cmd_animate)

    s = sub.add_parser("evaluate", help="P_t of a stored density")
    s.add_argument("file", help="solution NetCDF file written by run or paper")
    s.add_argument("--form", choices=list(DETECTION_FORMS), default=None,
                   help="detection form (default: the one stored in the file)")
    s.add_argument("--coverage", choices=list(COVERAGE_MODELS), default=None,
                   help="coverage model of P_t (default: the one stored in the file)")
    s.add_argument("--json", action="store_true",
                   help="print JSON (default: off, one line per value)")
    _limit_options(s)
    s.set_defaults(func=cmd_evaluate)
    return p


def _limit_options(s: argparse.ArgumentParser) -> None:
    s.add_argument("--max-memory-gb", type=float, default=None, metavar="GB",
                   help=f"largest planned peak memory (default: {MEMORY_FRACTION:g} of the "
                        f"machine's memory)")
    s.add_argument("--max-work", type=float, default=None, metavar="OPS",
                   help=f"largest planned work in operations of ~1 ns (default "
                        f"{DEFAULT_MAX_WORK:.0e})")
