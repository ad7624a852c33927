"""NetCDF outputs: CF-1.10 attributes, UDUNITS spellings, coordinates, lossless compression."""

from __future__ import annotations

import shlex
import sys

import numpy as np
import pytest
import xarray as xr
from conftest import assert_cf_file

from adjointdoc import Grid, TransportProblem
from adjointdoc._version import __version__
from adjointdoc.io import read_netcdf, solution_dataset, write_netcdf

HISTORY = {"objective": [1.0, 0.5, 0.25], "residual": [1.0, 0.1, 0.01], "step": [0.0, 0.2, 0.1]}


@pytest.fixture(scope="module")
def solution():
    """A 48 x 44 density path with history: the size of a quick scenario."""
    g = Grid(48, 44, 90.0, 82.51)
    p = TransportProblem(g, 1 / 6, 36, 6.5)
    X, _ = g.mesh()
    u = np.zeros(p.control_shape)
    u[:, 0] = 3.0
    u[:, 1] = -2.0 * np.sin(X / 20.0)
    phi = p.forward(g.gaussian(mean=(30.0, 40.0), cov=60.0), u)
    return solution_dataset(p, phi, u, costate=np.cos(phi), history=HISTORY, method="test")


def test_solution_file_is_cf(solution, tmp_path):
    g = assert_cf_file(write_netcdf(solution, tmp_path / "s.nc"))
    assert g["title"] == "adjointdoc solution: test"
    assert g["source"] == f"adjointdoc {__version__}"
    ds = read_netcdf(tmp_path / "s.nc")
    assert ds.x.attrs["standard_name"] == "projection_x_coordinate" and ds.x.axis == "X"
    assert ds.y.attrs["standard_name"] == "projection_y_coordinate" and ds.y.axis == "Y"
    assert ds.time.attrs["standard_name"] == "time" and ds.time.units == "h"
    # index coordinates, so that every dimension can be selected by label
    np.testing.assert_array_equal(ds.interval.values, np.arange(36))
    np.testing.assert_array_equal(ds.iteration.values, np.arange(3))
    np.testing.assert_allclose(ds.interval_start.values, ds.time.values[:-1], rtol=0, atol=0)
    for name in HISTORY:
        assert ds[name].units == "1" and ds[name].dims == ("iteration",)


def test_history_names_the_command_and_keeps_the_trail(solution, tmp_path):
    write_netcdf(solution, tmp_path / "a.nc")
    first = read_netcdf(tmp_path / "a.nc")
    stamp, command = first.attrs["history"].split(" ", 1)
    # the default is this process's own command line, in shell quoting
    assert shlex.split(command)[1:] == sys.argv[1:]
    write_netcdf(first, tmp_path / "b.nc", history="adjointdoc again")
    lines = read_netcdf(tmp_path / "b.nc").attrs["history"].splitlines()
    assert lines[0].endswith(" adjointdoc again") and lines[1] == f"{stamp} {command}"
    assert len(lines) == 2


def test_roundtrip_is_lossless_and_the_dataset_is_not_changed(solution, tmp_path):
    before = {k: dict(v.attrs) for k, v in solution.variables.items()}
    attrs_before = dict(solution.attrs)
    write_netcdf(solution, tmp_path / "s.nc")
    ds = read_netcdf(tmp_path / "s.nc")
    for name, var in solution.variables.items():
        np.testing.assert_array_equal(ds[name].values, var.values, err_msg=name)  # bitwise
    assert {k: dict(v.attrs) for k, v in solution.variables.items()} == before
    assert dict(solution.attrs) == attrs_before and "Conventions" not in solution.attrs


def test_compression_shrinks_the_file(solution, tmp_path):
    plain = tmp_path / "plain.nc"
    solution.to_netcdf(plain, engine="netcdf4")  # what the files used to be
    packed = write_netcdf(solution, tmp_path / "packed.nc")
    # measured 6.1 MB -> 1.1 MB for this path; demand at least a factor 3
    assert packed.stat().st_size * 3 < plain.stat().st_size


def test_numbers_without_units_are_dimensionless(tmp_path):
    ds0 = xr.Dataset(
        {"speed": ("time", [1.0, 2.0], {"units": "km h-1", "long_name": "speed"}),
         "weight": ("time", [0.5, 0.5], {"long_name": "quadrature weight"}),
         "label": ("time", ["a", "b"], {"long_name": "a label"})},
        coords={"time": ("time", [0.0, 1.0], {"units": "h", "long_name": "time"})},
    )
    assert_cf_file(write_netcdf(ds0, tmp_path / "l.nc"))
    ds = read_netcdf(tmp_path / "l.nc")
    assert (ds.speed.units, ds.time.units) == ("km h-1", "h")
    assert ds.weight.units == "1" and "units" not in ds.label.attrs
    assert ds.attrs["title"] == "adjointdoc output l"
    assert "units" not in ds0.weight.attrs  # the caller's dataset keeps its attributes


def test_agents_file_is_cf(solution, tmp_path):
    from adjointdoc.agents import simulate_agents

    g = Grid(48, 44, 90.0, 82.51)
    ag = simulate_agents(solution.density.values[:4], solution.time.values[:4], g, 5, seed=1,
                         record_every=6)
    glob = assert_cf_file(write_netcdf(ag, tmp_path / "agents.nc"))
    assert glob["title"] == "adjointdoc agent trajectories (5 agents)"
    ds = read_netcdf(tmp_path / "agents.nc")
    assert (ds.agent_vx.units, ds.agent_time.units) == ("km h-1", "h")
