"""Shared fixtures and helpers for the test-suite."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from adjointdoc.transport import Discretization

# The machine has 2 cores; the threaded kernels are exercised explicitly.
os.environ.setdefault("NUMBA_NUM_THREADS", "2")


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


def fitted_order(h, err) -> float:
    """Least-squares slope of log(err) against log(h)."""
    return float(np.polyfit(np.log(h), np.log(err), 1)[0])


#: every scheme x limiter x stepper combination of the transport solver
DISCS = [
    Discretization("donor", stepper="euler"),
    Discretization("donor", stepper="ssprk2"),
    Discretization("muscl", "minmod", "euler"),
    Discretization("muscl", "minmod", "ssprk2"),
    Discretization("muscl", "vanleer", "euler"),
    Discretization("muscl", "vanleer", "ssprk2"),
]
DISC_IDS = [f"{d.scheme}-{d.limiter}-{d.stepper}" for d in DISCS]


def cli(*args, cwd=None, timeout=300) -> subprocess.CompletedProcess:
    """Run ``adjointdoc ARGS`` in a subprocess (one Numba thread, no display)."""
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-m", "adjointdoc.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, env=env, timeout=timeout)


def assert_clean_error(res: subprocess.CompletedProcess, command: str, match: str) -> None:
    """Exit 2, one line on stderr naming the subcommand, no traceback."""
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f"adjointdoc {command}: error:")
    assert match in lines[0], lines[0]
