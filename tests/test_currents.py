"""Currents files: exact interval means of a rotating current, units, lon/lat, missing values.

The current is a solid-body rotation about the box's centre, linear in x and y,
so bilinear interpolation reproduces it exactly at the cell centres; in time it
is modulated by 1 + 0.5 sin(2 pi t / T) sampled at the file's times, and the
expected interval mean is the integral of the piecewise-linear interpolant,
computed independently by the trapezoid rule on every breakpoint (exact for a
piecewise-linear function).
"""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from adjointdoc.currents import interval_mean_weights, read_currents, write_currents
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.geography import Region
from adjointdoc.grid import Grid

GRID = Grid(12, 10, 30.0, 24.0)
#: the file's nodes: the centres of a finer grid (0.5 .. 29.5 km, 0.48 .. 23.52 km)
FINE = Grid(30, 25, 30.0, 24.0)
OMEGA = 0.25  # rad/h: up to 4.8 km/h at the corners
DT, K = 0.5, 6
HORIZON = K * DT
#: file times: not aligned with the intervals, starting before the plan
TIMES = np.array([-0.35, 0.35, 1.05, 1.75, 2.45, 3.15])


def rotation(grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Solid-body rotation about the box centre, km/h, each (ny, nx)."""
    X, Y = grid.mesh()
    return -OMEGA * (Y - 12.0), OMEGA * (X - 15.0)


def modulation(t):
    return 1.0 + 0.5 * np.sin(2.0 * np.pi * np.asarray(t) / HORIZON)


def interval_means(times=TIMES) -> np.ndarray:
    """Mean over each interval of the piecewise-linear interpolant of the modulation."""
    out = []
    for k in range(K):
        a, b = k * DT, (k + 1) * DT
        t = np.union1d([a, b], times[(times > a) & (times < b)])
        g = np.interp(t, times, modulation(times))
        out.append(np.sum(0.5 * (g[1:] + g[:-1]) * np.diff(t)) / DT)
    return np.array(out)


def expected(grid: Grid = GRID, means=None) -> np.ndarray:
    means = interval_means() if means is None else means
    u, v = rotation(grid)
    return means[:, None, None, None] * np.stack([u, v])[None]


def write_rotation(path, *, units="m s-1", region=None, times=TIMES, grid=FINE):
    u, v = rotation(grid)
    m = modulation(times)[:, None, None]
    scale = 1.0 / 3.6 if units == "m s-1" else 1.0
    return write_currents(path, grid, times, m * u * scale, m * v * scale, units=units,
                          region=region)


def test_interval_mean_weights():
    W = interval_mean_weights(TIMES, np.arange(K + 1) * DT)
    np.testing.assert_allclose(W.sum(axis=1), 1.0, rtol=0, atol=1e-15)
    assert np.all(W >= 0)
    np.testing.assert_allclose(W @ modulation(TIMES), interval_means(), rtol=0, atol=1e-14)
    # a linear function has the value at the interval's midpoint as its mean
    np.testing.assert_allclose(W @ (2.0 + 3.0 * TIMES), 2.0 + 3.0 * (np.arange(K) + 0.5) * DT,
                               rtol=0, atol=1e-13)


def test_rotating_current_in_metres_per_second(tmp_path):
    path = write_rotation(tmp_path / "c.nc")
    w = read_currents(path, GRID, DT, K)
    assert w.shape == (K, 2, 10, 12) and w.dtype == np.float64 and w.flags.c_contiguous
    want = expected()
    assert np.max(np.abs(w - want)) < 1e-12 * np.max(np.abs(want))
    # the modulation is seen: the interval means differ by more than 10 %
    assert np.ptp(interval_means()) > 0.1


def test_km_per_hour_and_metres_per_second_agree(tmp_path):
    a = read_currents(write_rotation(tmp_path / "ms.nc", units="m s-1"), GRID, DT, K)
    b = read_currents(write_rotation(tmp_path / "kmh.nc", units="km h-1"), GRID, DT, K)
    np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-14)
    with xr.open_dataset(tmp_path / "kmh.nc") as ds:
        assert ds["u_east"].attrs["units"] == "km h-1"
    # the other spellings of the units are read too
    for units in ("m/s", "m s**-1", "km/h", "km h**-1"):
        with xr.open_dataset(tmp_path / ("ms.nc" if units.startswith("m ") or units == "m/s"
                                         else "kmh.nc")) as ds:
            ds = ds.load()
        for n in ("u_east", "v_north"):
            ds[n].attrs["units"] = units
        ds.to_netcdf(tmp_path / "spelt.nc")
        np.testing.assert_allclose(read_currents(tmp_path / "spelt.nc", GRID, DT, K), a,
                                   rtol=1e-14, atol=1e-14)


def test_longitude_latitude_file_with_a_region(tmp_path):
    region = Region.from_corner(-74.5, 39.3, 30.0, 24.0)
    grid = Grid(12, 10, *region.extent_km)
    fine = Grid(30, 25, *region.extent_km)
    path = write_rotation(tmp_path / "ll.nc", region=region, grid=fine)
    with xr.open_dataset(path) as ds:
        assert ds["u_east"].dims == ("time", "lat", "lon")
        assert ds["lon"].attrs["units"] == "degrees_east"
    w = read_currents(path, grid, DT, K, region=region)
    want = expected(grid)
    assert np.max(np.abs(w - want)) < 1e-11 * np.max(np.abs(want))
    with pytest.raises(ValidationError, match="needs the region"):
        read_currents(path, grid, DT, K)


def test_time_units_since_a_date(tmp_path):
    path = write_rotation(tmp_path / "c.nc")
    want = read_currents(path, GRID, DT, K)
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    for units, factor in (("hours since 2024-06-01 00:00:00", 1.0),
                          ("seconds since 2024-06-01T00:00:00Z", 3600.0),
                          ("hours", 1.0)):
        ds["time"] = ("time", TIMES * factor, {"units": units, "standard_name": "time"})
        ds.to_netcdf(tmp_path / "since.nc")
        np.testing.assert_allclose(read_currents(tmp_path / "since.nc", GRID, DT, K), want,
                                   rtol=1e-13, atol=1e-14)
    ds["time"] = ("time", TIMES, {"units": "fortnights since 2024-06-01"})
    ds.to_netcdf(tmp_path / "bad.nc")
    with pytest.raises(ValidationError, match="'fortnights since 2024-06-01'"):
        read_currents(tmp_path / "bad.nc", GRID, DT, K)


def test_steady_current(tmp_path):
    u, v = rotation(FINE)
    path = write_currents(tmp_path / "s.nc", FINE, None, u, v, units="km/h")
    with xr.open_dataset(path) as ds:
        assert "time" not in ds.dims
    w = read_currents(path, GRID, DT, K)
    want = expected(means=np.ones(K))
    assert np.max(np.abs(w - want)) < 1e-13


def test_a_depth_level_is_squeezed(tmp_path):
    path = write_rotation(tmp_path / "c.nc")
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    one = ds.expand_dims(depth=[0.5], axis=1)
    one.to_netcdf(tmp_path / "one.nc")
    np.testing.assert_array_equal(read_currents(tmp_path / "one.nc", GRID, DT, K),
                                  read_currents(path, GRID, DT, K))
    two = xr.concat([one, one.assign_coords(depth=[5.0])], dim="depth")
    two.to_netcdf(tmp_path / "two.nc")
    with pytest.raises(ValidationError, match=r"isel\(depth=0\)"):
        read_currents(tmp_path / "two.nc", GRID, DT, K)


def nan_file(tmp_path, *, fill=False):
    """The rotation with missing values at the file's nodes west of x = 6 km."""
    u, v = rotation(FINE)
    m = modulation(TIMES)[:, None, None]
    u, v = m * u, m * v
    dry = FINE.mesh()[0] < 6.0
    u[:, dry] = np.nan
    v[:, dry] = np.nan
    path = write_currents(tmp_path / "nan.nc", FINE, TIMES, u, v, units="km h-1")
    if fill:  # packed integers with a _FillValue, as model outputs store them
        with xr.open_dataset(path) as ds:
            ds = ds.load()
        enc = {"dtype": "int16", "scale_factor": 1e-3, "_FillValue": -32767}
        ds.to_netcdf(tmp_path / "fill.nc", encoding={"u_east": enc, "v_north": enc})
        path = tmp_path / "fill.nc"
    return path


@pytest.mark.parametrize("fill", [False, True])
def test_missing_values_on_land_are_allowed(tmp_path, fill):
    path = nan_file(tmp_path, fill=fill)
    land = np.zeros(GRID.shape, dtype=bool)
    # coarse centres at 1.25, 3.75, 6.25 km: the bilinear stencil of 6.25 reaches 5.5 km
    land[:, :3] = True
    w = read_currents(path, GRID, DT, K, land=land)
    assert np.all(w[:, :, land] == 0.0)
    want = expected()
    tol = 1e-12 if not fill else 1e-3  # packed to 1e-3 km/h
    assert np.max(np.abs(w[:, :, ~land] - want[:, :, ~land])) < tol
    land[:, 2] = False  # the cell at 6.25 km needs the node at 5.5 km
    with pytest.raises(ValidationError, match=r"water cell \(j=0, i=2\) at x=6.25 km"):
        read_currents(path, GRID, DT, K, land=land)
    with pytest.raises(ValidationError, match="pass the land mask"):
        read_currents(path, GRID, DT, K)


def test_missing_value_outside_the_horizon_is_not_needed(tmp_path):
    u, v = rotation(FINE)
    m = modulation(TIMES)[:, None, None]
    u, v = m * u, m * v
    t = np.append(TIMES, 4.0)
    u = np.concatenate([u, np.full((1, *FINE.shape), np.nan)])
    v = np.concatenate([v, np.full((1, *FINE.shape), np.nan)])
    path = write_currents(tmp_path / "late.nc", FINE, t, u, v, units="km h-1")
    # 3.15 h > 3 h: the sample at 4 h has no weight in any interval
    want = expected()
    assert np.max(np.abs(read_currents(path, GRID, DT, K) - want)) < 1e-12


def test_files_that_do_not_cover_are_refused(tmp_path):
    half = Grid(15, 25, 15.0, 24.0)
    u, v = rotation(half)
    path = write_currents(tmp_path / "half.nc", half, None, u, v)
    with pytest.raises(ValidationError, match=r"nodes span x in \[0.5, 14.5\] km.*cell centres "
                                              r"span x in \[1.25, 28.75\] km"):
        read_currents(path, GRID, DT, K)
    path = write_rotation(tmp_path / "short.nc", times=np.array([0.0, 1.0, 2.0]))
    with pytest.raises(ValidationError, match=r"covers t in \[0, 2\] h.*needs \[0, 3\] h"):
        read_currents(path, GRID, DT, K)
    path = write_rotation(tmp_path / "late.nc", times=np.array([0.5, 2.0, 3.5]))
    with pytest.raises(ValidationError, match=r"covers t in \[0.5, 3.5\] h"):
        read_currents(path, GRID, DT, K)
    with xr.open_dataset(path) as ds:
        ds.isel(time=[0]).load().to_netcdf(tmp_path / "one.nc")
    with pytest.raises(ValidationError, match=r"without the time dimension \(ds.isel\(time=0"):
        read_currents(tmp_path / "one.nc", GRID, DT, K)


def test_file_errors(tmp_path):
    path = write_rotation(tmp_path / "c.nc")
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    bad = ds.copy()
    bad["u_east"].attrs["units"] = "knots"
    bad.to_netcdf(tmp_path / "knots.nc")
    with pytest.raises(ValidationError, match="units 'knots'"):
        read_currents(tmp_path / "knots.nc", GRID, DT, K)
    bad = ds.copy()
    bad["v_north"].attrs["standard_name"] = "northward_wind"
    bad.to_netcdf(tmp_path / "wind.nc")
    with pytest.raises(ValidationError, match="no variable with standard_name "
                                              "'northward_sea_water_velocity'"):
        read_currents(tmp_path / "wind.nc", GRID, DT, K)
    bad = ds.isel(time=slice(None, None, -1))
    bad.to_netcdf(tmp_path / "back.nc")
    with pytest.raises(ValidationError, match="strictly increasing"):
        read_currents(tmp_path / "back.nc", GRID, DT, K)
    with pytest.raises(ValidationError, match="does not exist"):
        read_currents(tmp_path / "none.nc", GRID, DT, K)
    with pytest.raises(ValidationError, match="interval_hours"):
        read_currents(path, GRID, 0.0, K)
    with pytest.raises(ValidationError, match="n_intervals"):
        read_currents(path, GRID, DT, 0)
    with pytest.raises(ShapeError, match="expected"):
        write_currents(tmp_path / "w.nc", FINE, TIMES, np.zeros(FINE.shape),
                       np.zeros(FINE.shape))
    with pytest.raises(ValidationError, match="not a velocity unit"):
        write_currents(tmp_path / "w.nc", FINE, None, np.zeros(FINE.shape),
                       np.zeros(FINE.shape), units="knots")
