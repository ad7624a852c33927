"""The ``adjointdoc`` command line, each subcommand through a subprocess."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from conftest import assert_cf_file, assert_clean_error, cli

TINY = ["nx=24", "ny=24", "horizon_hours=2", "n_headings=4", "n_speeds=1",
        "kernel_supersample=2"]
SUBCOMMANDS = ("run", "paper", "verify", "study", "plot", "animate", "evaluate", "fly")


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("scenario") / "tiny.toml"
    p.write_text("n_agents = 50\n")
    return p


@pytest.fixture(scope="module")
def run_result(tmp_path_factory, scenario_file):
    out = tmp_path_factory.mktemp("run")
    res = cli("run", scenario_file, *TINY, "--out", out, "--maxiter", "2")
    assert res.returncode == 0, res.stderr
    return out, res


@pytest.fixture(scope="module")
def solution(run_result) -> Path:
    return run_result[0]


# --------------------------------------------------------------------- help
def test_top_level_help():
    res = cli("--help")
    assert res.returncode == 0
    for name in SUBCOMMANDS:
        assert name in res.stdout


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_subcommand_help(name):
    res = cli(name, "--help")
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith(f"usage: adjointdoc {name}")


def test_every_option_states_its_default():
    import argparse

    from adjointdoc.cli import build_parser

    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    assert set(sub.choices) == set(SUBCOMMANDS)
    for name, parser in sub.choices.items():
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction) or (
                    not action.option_strings and action.nargs not in ("?", "*")):
                continue  # --help, and positionals that must be given
            where = f"{name} {'/'.join(action.option_strings) or action.dest}"
            assert action.help and "default" in action.help, where
            if action.default not in (None, False, "", []):
                # the stated default is the real one
                assert f"default {action.default})" in action.help, where


def test_unknown_subcommand_is_a_usage_error():
    res = cli("solve")
    assert res.returncode == 2 and "invalid choice" in res.stderr
    assert "Traceback" not in res.stderr


# ---------------------------------------------------------- run / evaluate
def test_run_writes_solution_and_summary(solution):
    summary = json.loads((solution / "summary.json").read_text())
    assert summary["iterations"] == 2 and 0 < summary["P_t"] < 1
    assert summary["scenario"]["nx"] == 24
    assert (solution / "solution.nc").is_file()


def test_run_prints_progress_and_the_result(run_result, scenario_file):
    out, res = run_result
    lines = res.stdout.splitlines()
    # not a terminal: plain lines; per grid of the continuation a heading, one line for
    # the set-up and one per iteration
    for first, grid in ((0, "grid 1/2: 12 x 12"), (5, "grid 2/2: 24 x 24")):
        assert lines[first] == grid
        assert lines[first + 1].startswith("set-up (detection kernels and spectra")
        assert [ln.split(":")[0] for ln in lines[first + 2:first + 5]] == [
            f"iteration {k}/2" for k in range(3)]
    summary = json.loads((out / "summary.json").read_text())
    assert f"iteration 2/2: P_t = {summary['P_t']:.4f}," in lines[9]
    assert lines[-1].startswith(f"P_t = {summary['P_t']:.4f} (")
    assert lines[-1].endswith(f"); wrote {out}")


def test_run_writes_a_cf_file_saying_what_was_solved(solution, scenario_file):
    g = assert_cf_file(solution / "solution.nc")
    assert g["title"] == (f"Adjoint DOC of scenario {scenario_file.name} ({', '.join(TINY)}): "
                          f"maximise P_t by projected_lbfgs")
    command = g["history"].split(" ", 1)[1]
    assert command.startswith("adjointdoc run ") and "--maxiter 2" in command


def test_evaluate_reproduces_the_run(solution):
    res = cli("evaluate", solution / "solution.nc", "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    summary = json.loads((solution / "summary.json").read_text())
    assert out["P_t"] == pytest.approx(summary["P_t"], rel=1e-10)
    assert out["form"] == "poisson" and (out["nx"], out["ny"]) == (24, 24)
    res = cli("evaluate", solution / "solution.nc", "--form", "binomial")
    assert res.returncode == 0 and "P_t_distinct_binomial" in res.stdout


def test_plot_writes_png(solution, tmp_path):
    png = tmp_path / "sol.png"
    res = cli("plot", solution / "solution.nc", "-o", png)
    assert res.returncode == 0, res.stderr
    assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"


def test_existing_output_needs_overwrite(solution, scenario_file):
    res = cli("run", scenario_file, *TINY, "--out", solution, "--maxiter", "1")
    assert_clean_error(res, "run", "--overwrite")


# ------------------------------------------------------------------ errors
def test_bad_scenario_file_unknown_key(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("n_agnets = 40\n")
    res = cli("run", p, "--out", tmp_path / "o")
    assert_clean_error(res, "run", "unknown scenario key 'n_agnets'")
    assert "n_agents" in res.stderr
    assert not (tmp_path / "o" / "solution.nc").exists()


def test_bad_override(tmp_path, scenario_file):
    res = cli("run", scenario_file, "n_agents=many", "--out", tmp_path / "o")
    assert_clean_error(res, "run", "n_agents='many' cannot be parsed as int")


@pytest.mark.parametrize("first", ["n_agents=40", "missing.toml"])
def test_run_without_scenario_file(tmp_path, first):
    res = cli("run", first, *TINY, "--out", tmp_path / "o", "--maxiter", "1", cwd=tmp_path)
    assert "Traceback" not in res.stderr
    if first == "missing.toml":
        assert_clean_error(res, "run", "scenario file 'missing.toml' does not exist")
    else:
        assert res.returncode == 0


@pytest.mark.parametrize("command", ["evaluate", "plot"])
def test_corrupt_netcdf_fails_cleanly(tmp_path, command):
    bad = tmp_path / "broken.nc"
    bad.write_bytes(b"CDF\x01 this is not a netCDF file" * 10)
    res = cli(command, bad)
    assert_clean_error(res, command, "is not a readable NetCDF-4 file")


@pytest.mark.parametrize("command", ["evaluate", "plot"])
def test_missing_file_fails_cleanly(tmp_path, command):
    res = cli(command, tmp_path / "none.nc")
    assert_clean_error(res, command, "does not exist")


def test_evaluate_needs_a_solution_file(tmp_path):
    import xarray as xr

    p = tmp_path / "other.nc"
    xr.Dataset({"a": ("t", [1.0, 2.0])}).to_netcdf(p)
    res = cli("evaluate", p)
    assert_clean_error(res, "evaluate", "lacks the variable(s)")


# ------------------------------------------------------------------- study
def test_study_runs_and_resumes(tmp_path):
    p = tmp_path / "st.toml"
    p.write_text(
        'name = "cli"\nquick = true\nmethods = ["uniform", "random"]\n'
        f'output = "{(tmp_path / "study").as_posix()}"\n'
        "[scenario]\nnx = 24\nny = 24\nhorizon_hours = 2.0\nn_headings = 4\nn_speeds = 1\n"
        "[sweep]\nn_agents = [20, 40]\n"
    )
    res = cli("study", p, "gamma=2", "--workers", "1")
    assert res.returncode == 0, res.stderr
    nc = tmp_path / "study" / "cli.nc"
    assert f"wrote {nc}" in res.stdout
    # the plan comes first: the cases and the estimated time
    assert re.match(r"study cli: 4 cases \(n_agents \(2 values\) x 2 methods\), 0 already in "
                    r".*, 4 to compute on 1 local worker: about \S+ operations, about ",
                    res.stdout)
    # then a short table of the results
    lines = res.stdout.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith("P_t of study cli"))
    assert lines[i] == "P_t of study cli (4 cases: 4 computed now, 0 from the case files, 0 failed)"
    assert lines[i + 1].split() == ["n_agents", "uniform", "random"]
    import xarray as xr

    with xr.open_dataset(nc) as ds:
        assert dict(ds.sizes) == {"n_agents": 2, "case": 2}
        assert json.loads(ds.attrs["scenario"])["gamma"] == 2
    # --out moves the output
    res = cli("study", p, "--workers", "1", "--out", tmp_path / "elsewhere")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "elsewhere" / "cli.nc").is_file()


def test_study_bad_file(tmp_path):
    p = tmp_path / "st.toml"
    p.write_text("[sweep]\nn_agents = [10, 10]\n")
    res = cli("study", p)
    assert_clean_error(res, "study", "repeats a value")
    res = cli("study", tmp_path / "missing.toml")
    assert_clean_error(res, "study", "does not exist")


def test_study_scheduler_and_workers_exclusive(tmp_path):
    res = cli("study", "x.toml", "--scheduler", "tcp://127.0.0.1:1", "--workers", "2")
    assert res.returncode == 2 and "not allowed with" in res.stderr


# ------------------------------------------------------------------ verify
@pytest.mark.slow  # tests/test_paper.py runs the same pipeline in-process
def test_paper_quick(tmp_path):
    res = cli("paper", "--quick", "--out", tmp_path, timeout=900)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "table1.md").is_file()


def test_verify_quick_json():
    # last: it runs the verification battery of another module
    res = cli("verify", "--quick", "--json", timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr  # every check of the battery passes
    assert "Traceback" not in res.stderr
    rows = json.loads(res.stdout)
    assert isinstance(rows, list) and rows
    for row in rows:
        assert {"check", "value", "threshold", "passed"} <= set(row)
        assert isinstance(row["passed"], bool)
    assert res.returncode == (0 if all(r["passed"] for r in rows) else 1)
