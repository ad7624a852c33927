"""The commands shown in the README and docs/ are the commands the code accepts.

Fast: every ``adjointdoc ...`` command of a fenced block is parsed by the real
parser, every inline one names a real subcommand and real options, every
subcommand's ``--help`` runs, and the synopsis blocks list every option. Slow:
the concrete commands of the blocks run for real on a small scenario.
"""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest
from conftest import cli

from adjointdoc.cli import build_parser, main

ROOT = Path(__file__).parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
         ROOT / "paper_figures" / "README.md"]
SYNOPSES = [ROOT / "README.md", ROOT / "docs" / "studies.md"]
TINY = ["nx=24", "ny=24", "horizon_hours=2", "n_headings=4", "n_speeds=1",
        "kernel_supersample=2", "window_hours=1"]


def subparsers() -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def fenced_commands(path: Path) -> list[str]:
    """``adjointdoc`` lines of the fenced blocks, continuation lines joined, comments cut."""
    out: list[str] = []
    for block in re.findall(r"^```[a-z]*\n(.*?)^```", path.read_text(), re.S | re.M):
        for line in block.splitlines():
            code = line.split(" #", 1)[0].rstrip()
            if code.startswith("adjointdoc "):
                out.append(code)
            elif out and code[:1] == " " and code.strip().startswith("[") and \
                    out[-1].startswith("adjointdoc "):
                out[-1] += " " + code.strip()
    return out


def inline_commands(path: Path) -> list[str]:
    """Inline ``adjointdoc SUBCOMMAND ...`` spans (not titles like `adjointdoc solution: x`)."""
    spans = re.findall(r"`(adjointdoc [a-z][^`]*)`", path.read_text())
    return [c for c in spans if c.split()[1] in subparsers()]


def options(parser) -> dict[str, argparse.Action]:
    return {o: a for a in parser._actions for o in a.option_strings if o not in ("-h", "--help")}


ALL = [(p.relative_to(ROOT).as_posix(), c) for p in PAGES for c in fenced_commands(p)]
SYNOPSIS = [c for c in ALL if "[" in c[1]]
# complete commands: those of the blocks, and the inline ones that name an output
CONCRETE = [c for c in ALL if "[" not in c[1]] + [
    (p.relative_to(ROOT).as_posix(), c) for p in PAGES for c in inline_commands(p)
    if " --out " in c]


def test_the_pages_show_commands():
    assert len(SYNOPSIS) == 2 * len(subparsers()) and len(CONCRETE) >= 6


@pytest.mark.parametrize("page, line", CONCRETE)
def test_concrete_commands_parse(page, line):
    try:
        build_parser().parse_args(shlex.split(line)[1:])
    except SystemExit as e:  # argparse's way to reject a command line
        pytest.fail(f"{page}: {line!r} is not accepted by the parser (exit {e.code})")


@pytest.mark.parametrize("page, line", SYNOPSIS)
def test_synopsis_options_and_choices_exist(page, line):
    words = line.split()
    parser = subparsers()[words[1]]
    known = options(parser)
    for i, w in enumerate(words):
        opt = re.match(r"\[?(--?[a-z][a-z-]*)", w)
        if not opt:
            continue
        assert opt[1] in known, f"{page}: {opt[1]} is not an option of {words[1]}"
        action = known[opt[1]]
        if action.choices and i + 1 < len(words):
            shown = words[i + 1].strip("[]").split("|")
            assert shown == list(action.choices), f"{page}: {opt[1]} choices {shown}"


@pytest.mark.parametrize("page", [p.relative_to(ROOT).as_posix() for p in SYNOPSES])
def test_synopsis_blocks_list_every_subcommand_and_option(page):
    lines = {ln.split()[1]: ln for p, ln in SYNOPSIS if p == page}
    assert set(lines) == set(subparsers()), page
    for name, parser in subparsers().items():
        shown = set(re.findall(r"(?<![\w-])(--?[a-z][a-z-]*)", lines[name]))
        assert shown <= set(options(parser)), f"{page}: {name} shows {sorted(shown)}"
        for action in set(options(parser).values()):  # each option, by one of its spellings
            assert shown & set(action.option_strings), f"{page}: {name} lacks {action.dest}"


@pytest.mark.parametrize("page, line", [(p.relative_to(ROOT).as_posix(), c)
                                        for p in PAGES for c in inline_commands(p)])
def test_inline_commands_name_real_options(page, line):
    words = line.split()
    known = options(subparsers()[words[1]])
    for w in words[2:]:
        if w.startswith("-"):
            assert w.split("=")[0] in known, f"{page}: {w} in {line!r}"


@pytest.mark.parametrize("name", sorted(subparsers()))
def test_help_of_every_subcommand(name, capsys):
    with pytest.raises(SystemExit) as e:
        main([name, "--help"])
    assert e.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: adjointdoc {name}")


# -------------------------------------------------------------- for real
@pytest.mark.slow
@pytest.mark.parametrize("page, line", [c for c in CONCRETE
                                        if c[1].split()[1] in ("run", "study")])
def test_concrete_commands_run_on_a_small_scenario(page, line, tmp_path):
    """Each run/study command of the pages, on the small scenario, outputs under tmp."""
    import contextlib

    from distributed import LocalCluster

    words = shlex.split(line)[1:]
    # the small scenario's overrides go with the positionals, before any option
    first = next((i for i, w in enumerate(words) if w.startswith("-")), len(words))
    words[first:first] = TINY
    with contextlib.ExitStack() as stack:
        if words[0] == "run":
            out = words.index("--out")
            words[out + 1] = str(tmp_path / words[out + 1])
            for w in words[1:]:  # a scenario file the page assumes: the defaults
                if w.endswith(".toml"):
                    (tmp_path / w).write_text("")
            words += ["--maxiter", "2"]
            cwd = tmp_path
        else:
            words += ["--out", str(tmp_path / "study")]
            cwd = ROOT
            if "--scheduler" in words:
                cluster = stack.enter_context(LocalCluster(
                    n_workers=1, threads_per_worker=1, dashboard_address=None,
                    env={"NUMBA_NUM_THREADS": "1"}))
                words[words.index("--scheduler") + 1] = cluster.scheduler_address
        res = cli(*words, cwd=cwd, timeout=900)
    assert res.returncode == 0, f"{page}: {line}\n{res.stderr}"
    assert "wrote" in res.stdout.splitlines()[-1]
