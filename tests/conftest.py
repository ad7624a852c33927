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


#: the one UDUNITS spelling per quantity that adjointdoc files use
UNIT_SPELLINGS = {"km", "h", "min", "s", "km h-1", "km-2", "h km-2", "rad", "rad-1", "1"}
#: canonical units of the CF standard names adjointdoc uses (CF standard name table)
CF_CANONICAL = {"projection_x_coordinate": "m", "projection_y_coordinate": "m", "time": "s"}


def assert_cf_file(path) -> dict:
    """Check a NetCDF file against the CF attributes adjointdoc promises; return its globals.

    Independent of the writer: the file is read with netCDF4 itself, and every
    ``units`` string is parsed by pyudunits2 (a UDUNITS-2 grammar and database)
    and compared with the canonical units of its ``standard_name``.
    """
    import netCDF4
    import pyudunits2

    system = pyudunits2.UnitSystem.from_udunits2_xml()
    with netCDF4.Dataset(path) as nc:
        g = {k: nc.getncattr(k) for k in nc.ncattrs()}
        assert g["Conventions"] == "CF-1.10"
        assert g["title"].strip(), "empty title"
        assert g["source"].startswith("adjointdoc ")
        newest = g["history"].splitlines()[0]
        stamp, command = newest.split(" ", 1)
        import datetime

        datetime.datetime.strptime(stamp, "%Y-%m-%dT%H:%M:%SZ")
        assert command.strip()
        for dim in nc.dimensions:
            assert dim in nc.variables, f"dimension {dim!r} has no coordinate variable"
        aux = {c for v in nc.variables.values() if "coordinates" in v.ncattrs()
               for c in v.coordinates.split()}
        for name, var in nc.variables.items():
            attrs = set(var.ncattrs())
            is_coord = name in nc.dimensions or name in aux
            if is_coord:
                assert "_FillValue" not in attrs, f"coordinate {name!r} has a _FillValue"
            if var.dtype == str or getattr(var.dtype, "kind", "") in "SUO":
                continue  # labels and status strings carry no units
            assert "units" in attrs, f"{name!r} has no units"
            assert "long_name" in attrs, f"{name!r} has no long_name"
            assert var.units in UNIT_SPELLINGS, f"{name!r}: units {var.units!r}"
            unit = system.unit(var.units)
            if "standard_name" in attrs:
                canon = system.unit(CF_CANONICAL[var.standard_name])
                assert unit.is_convertible_to(canon), (name, var.units, var.standard_name)
            if not is_coord and var.ndim > 0:
                f = var.filters()
                assert f["zlib"] and f["complevel"] == 4, f"{name!r} is not compressed"
    return g


def zero_control_solution(problem, phi0):
    """The solution Dataset of ``problem`` from ``phi0`` with the control zero."""
    from adjointdoc.io import solution_dataset

    u = problem.zero_control()
    return solution_dataset(problem, problem.forward(phi0, u), u)


def short_window_scenario(**kw):
    """Three intervals of 30 min, 1 h windows starting every interval; targets outrun sensors.

    15 x 14 cells on 30 x 27 km; ``kw`` overrides any key.
    """
    from adjointdoc.scenario import Scenario

    base = dict(Lx=30.0, Ly=27.0, nx=15, ny=14, horizon_hours=1.5, interval_minutes=30.0,
                window_hours=1.0, window_stride_intervals=1, sensor_range_km=3.0,
                speed_min_kmh=8.0, speed_max_kmh=12.0, n_headings=4, n_speeds=2,
                kernel_supersample=3, n_agents=20, gamma=3, heading_kappa=1.0)
    return Scenario(**{**base, **kw})


def random_path(rng, sc, speed=5.0):
    """A positive density path of unit mass and a velocity field of speeds up to ``speed``."""
    g = sc.grid
    phi = rng.random((sc.n_intervals + 1, *g.shape)) + 0.2
    phi /= phi.sum(axis=(1, 2), keepdims=True) * g.cell_area
    vel = rng.uniform(-1.0, 1.0, (sc.n_intervals, 2, *g.shape)) * speed / np.sqrt(2)
    return phi, vel
