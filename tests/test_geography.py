"""The region's projection and the land masks: the GLOBE coast, NetCDF and GeoJSON files.

The file masks are checked against the exact area fraction of each cell inside
the land (unions of rectangles, whose edges lie on the files' pixel edges): the
designs keep every fraction away from 1/2, so the sub-point majority must give
exactly the cells more than half covered.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest
import xarray as xr
from scipy import ndimage

from adjointdoc.errors import ConfigError, ValidationError
from adjointdoc.geography import (
    EARTH_RADIUS_KM,
    Region,
    coast_mask,
    keep_connected_water,
    read_land_mask,
)
from adjointdoc.grid import Grid

#: 12 x 10 cells of 2 km; the files have 0.5 km pixels
GRID = Grid(12, 10, 24.0, 20.0)
PIXEL = 0.5


def region_for(grid: Grid = GRID) -> Region:
    return Region.from_corner(5.0, 43.0, grid.Lx, grid.Ly)


def overlap(grid: Grid, rect) -> np.ndarray:
    """Area fraction of each cell inside the rectangle (x0, x1, y0, y1) km, (ny, nx)."""
    x0, x1, y0, y1 = rect
    ox = np.clip(np.minimum(grid.x_edges[1:], x1) - np.maximum(grid.x_edges[:-1], x0), 0, None)
    oy = np.clip(np.minimum(grid.y_edges[1:], y1) - np.maximum(grid.y_edges[:-1], y0), 0, None)
    return np.outer(oy, ox) / grid.cell_area


def majority(frac: np.ndarray) -> np.ndarray:
    # the designs below keep every fraction clear of 1/2
    assert np.all(np.abs(frac - 0.5) > 0.05)
    return frac > 0.5


#: land west of x = 7.5 km and a cape north of y = 14.5 km west of x = 17.5 km
WEST = (-1.0, 7.5, -1.0, 21.0)
CAPE = (7.5, 17.5, 14.5, 21.0)


def cape_fraction(grid: Grid = GRID) -> np.ndarray:
    return overlap(grid, WEST) + overlap(grid, CAPE)


def pixel_axes(L: float) -> np.ndarray:
    return (np.arange(round(L / PIXEL)) + 0.5) * PIXEL


def in_rects(X, Y, rects) -> np.ndarray:
    return np.any([(X > a) & (X < b) & (Y > c) & (Y < d) for a, b, c, d in rects], axis=0)


def write_mask(path, x, y, values, *, xname="x", yname="y", xattrs=None, yattrs=None,
               attrs=None, name="lsm"):
    xattrs = {"units": "km", "standard_name": "projection_x_coordinate"} if xattrs is None \
        else xattrs
    yattrs = {"units": "km", "standard_name": "projection_y_coordinate"} if yattrs is None \
        else yattrs
    attrs = {"standard_name": "land_binary_mask", "units": "1"} if attrs is None else attrs
    ds = xr.Dataset({name: ((yname, xname), values, attrs)},
                    coords={xname: (xname, x, xattrs), yname: (yname, y, yattrs)})
    ds.to_netcdf(path)
    return path


# --------------------------------------------------------------------- Region
def test_region_round_trip_and_formula(rng):
    r = Region(lon=(-74.5, -73.45), lat=(39.3, 40.04))
    lon = rng.uniform(*r.lon, 50)
    lat = rng.uniform(*r.lat, 50)
    x, y = r.to_km(lon, lat)
    back_lon, back_lat = r.to_lonlat(x, y)
    assert np.max(np.abs(back_lon - lon)) < 1e-9 and np.max(np.abs(back_lat - lat)) < 1e-9
    # the formula of the docstring, written out
    c = math.cos(math.radians(0.5 * (39.3 + 40.04)))
    np.testing.assert_allclose(x, EARTH_RADIUS_KM * c * np.radians(lon + 74.5), rtol=1e-13)
    np.testing.assert_allclose(y, EARTH_RADIUS_KM * np.radians(lat - 39.3), rtol=1e-13)
    assert r.to_km(-74.5, 39.3) == (0.0, 0.0)
    np.testing.assert_allclose(r.to_km(-73.45, 40.04), r.extent_km, rtol=1e-14)
    assert Region.from_dict(r.to_dict()) == r
    assert json.loads(json.dumps(r.to_dict())) == {"lon": [-74.5, -73.45], "lat": [39.3, 40.04]}
    assert hash(Region(lon=[-74.5, -73.45], lat=[39.3, 40.04])) == hash(r)


@pytest.mark.parametrize("corner, size", [((-74.5, 39.3), (90.0, 82.51)),
                                          ((140.0, -60.0), (1999.0, 1500.0)),
                                          ((-10.0, 0.0), (3.0, 7.0))])
def test_from_corner_has_the_asked_extent(corner, size):
    r = Region.from_corner(*corner, *size)
    np.testing.assert_allclose(r.extent_km, size, rtol=1e-13)
    assert (r.lon[0], r.lat[0]) == corner


@pytest.mark.parametrize("kwargs, match", [
    ({"lon": (-190.0, -73.0), "lat": (39.0, 40.0)}, "outside the allowed"),
    ({"lon": (-74.0, -73.0), "lat": (79.0, 81.0)}, "outside the allowed"),
    ({"lon": (-73.0, -74.0), "lat": (39.0, 40.0)}, "must be increasing"),
    ({"lon": (-74.0, -73.0), "lat": (40.0, 40.0)}, "must be increasing"),
    ({"lon": (-80.0, -50.0), "lat": (39.0, 40.0)}, "at most 2000 km"),
    ({"lon": (-74.0, -73.0), "lat": (20.0, 40.0)}, "at most 2000 km"),
    ({"lon": (-74.0,), "lat": (39.0, 40.0)}, "two numbers"),
    ({"lon": ("a", "b"), "lat": (39.0, 40.0)}, "two numbers"),
    ({"lon": (True, 2.0), "lat": (39.0, 40.0)}, "two numbers"),
    ({"lon": (-74.0, float("nan")), "lat": (39.0, 40.0)}, "finite"),
])
def test_region_refuses_bad_boxes(kwargs, match):
    with pytest.raises(ValidationError, match=match):
        Region(**kwargs)


def test_region_from_dict_and_corner_errors():
    with pytest.raises(ConfigError, match="did you mean 'lat'"):
        Region.from_dict({"lon": [0, 1], "lats": [0, 1]})
    with pytest.raises(ConfigError, match="table"):
        Region.from_dict([0, 1, 0, 1])
    with pytest.raises(ValidationError, match="Ly=-1"):
        Region.from_corner(0.0, 0.0, 10.0, -1.0)


# ----------------------------------------------------------------- coast mask
def test_coast_mask_off_new_jersey():
    pytest.importorskip("global_land_mask", reason="the optional extra adjointdoc[coast] "
                        "(global-land-mask) is not installed")
    r = Region(lon=(-74.5, -73.45), lat=(39.3, 40.04))
    grid = Grid(32, 30, *r.extent_km)
    land = coast_mask(r, grid)
    assert land.shape == (30, 32) and land.dtype == bool
    assert not land[:, -1].any()  # the open Atlantic at the east edge
    assert land[-1, 0]  # north-west corner: New Jersey
    assert not land[0, -1]
    assert 0.15 < land.mean() < 0.4
    # land grows westwards: the west column is more land than the middle one
    assert land[:, 0].sum() > land[:, 16].sum()
    # the water left is one body connected through faces
    assert ndimage.label(~land)[1] == 1
    # another grid of the same region reuses the cropped mask and agrees on the coarse picture
    coarse = coast_mask(r, Grid(16, 15, *r.extent_km))
    assert abs(coarse.mean() - land.mean()) < 0.05 and not coarse[:, -1].any()
    with pytest.raises(ValidationError, match="build the grid on the region"):
        coast_mask(r, Grid(32, 30, 90.0, 82.51))


def test_coast_mask_without_the_package_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "global_land_mask", None)
    r = Region(lon=(10.0, 10.5), lat=(54.0, 54.3))  # a box no other test caches
    with pytest.raises(ConfigError, match=r'pip install "adjointdoc\[coast\]"'):
        coast_mask(r, Grid(8, 8, *r.extent_km))


# ------------------------------------------------------- connected water rule
def test_keep_connected_water_closes_lagoons():
    land = np.zeros((6, 8), dtype=bool)
    land[1:4, 1:4] = True
    land[2, 2] = False  # a lagoon inside the island
    land[5, 6] = True
    land[4, 7] = True  # (5, 7) touches the sea only at a corner
    out = keep_connected_water(land)
    want = land.copy()
    want[2, 2] = want[5, 7] = True
    np.testing.assert_array_equal(out, want)
    # two equal seas split by a land bar: both stay
    bar = np.zeros((4, 5), dtype=bool)
    bar[:, 2] = True
    np.testing.assert_array_equal(keep_connected_water(bar), bar)
    with pytest.raises(ValidationError, match="land on every cell"):
        keep_connected_water(np.ones((3, 3), dtype=bool))


def test_a_closed_lagoon_in_a_mask_file_becomes_land(tmp_path):
    # a land ring around a 4 x 4 km pond (cells i = 8, 9; j = 2, 3), east of the coast
    ring = [(14.0, 22.0, 2.0, 4.0), (14.0, 22.0, 8.0, 10.0), (14.0, 16.0, 4.0, 8.0),
            (20.0, 22.0, 4.0, 8.0)]
    x, y = pixel_axes(GRID.Lx), pixel_axes(GRID.Ly)
    X, Y = np.meshgrid(x, y)
    values = in_rects(X, Y, [WEST, *ring]).astype(np.int8)
    path = write_mask(tmp_path / "lagoon.nc", x, y, values)
    want = majority(overlap(GRID, WEST) + sum(overlap(GRID, r) for r in ring))
    assert not want[2:4, 8:10].any()  # water in the pond by area ...
    want[2:4, 8:10] = True  # ... but sensors cannot reach it
    np.testing.assert_array_equal(read_land_mask(path, GRID), want)


# ------------------------------------------------------------------ mask files
def test_netcdf_xy_mask_in_metres_with_descending_y(tmp_path):
    x, y = pixel_axes(GRID.Lx), pixel_axes(GRID.Ly)
    X, Y = np.meshgrid(x, y)
    values = in_rects(X, Y, [WEST, CAPE]).astype(np.int8)
    path = write_mask(tmp_path / "m.nc", x * 1000.0, y[::-1] * 1000.0, values[::-1],
                      xattrs={"units": "m"}, yattrs={"units": "m"})
    want = majority(cape_fraction())
    np.testing.assert_array_equal(read_land_mask(path, GRID), want)
    # the same mask on a finer grid: the sub-points follow the file's pixels
    fine = Grid(24, 20, GRID.Lx, GRID.Ly)
    frac = cape_fraction(fine)
    got = read_land_mask(path, fine)
    np.testing.assert_array_equal(got[np.abs(frac - 0.5) > 0.05], frac[np.abs(frac - 0.5) > 0.05]
                                  > 0.5)


@pytest.mark.parametrize("shift", [0.0, 360.0])
def test_netcdf_lonlat_mask(tmp_path, shift):
    region = region_for()
    x, y = pixel_axes(GRID.Lx), pixel_axes(GRID.Ly)
    lon = region.to_lonlat(x, 0.0)[0] + shift
    lat = region.to_lonlat(0.0, y)[1]
    X, Y = np.meshgrid(x, y)
    values = in_rects(X, Y, [WEST, CAPE]).astype(np.int8)
    path = write_mask(tmp_path / "ll.nc", lon, lat, values, xname="lon", yname="lat",
                      xattrs={"units": "degrees_east"}, yattrs={"units": "degrees_north"})
    np.testing.assert_array_equal(read_land_mask(path, GRID, region=region),
                                  majority(cape_fraction()))
    with pytest.raises(ValidationError, match="needs the region"):
        read_land_mask(path, GRID)


def geojson_frame(region: Region):
    """Land: a frame about the box (outline beyond it, a hole inside) and two islands."""
    hole = (3.5, 20.5, 2.5, 17.5)
    islands = [(6.5, 9.5, 5.5, 8.5), (13.5, 17.5, 11.5, 14.5)]

    def ring(rect):
        x0, x1, y0, y1 = rect
        lon, lat = region.to_lonlat([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0])
        return [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]

    doc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"name": "coast"},
         "geometry": {"type": "Polygon", "coordinates": [ring((-5.0, 30.0, -5.0, 25.0)),
                                                        ring(hole)[::-1]]}},
        {"type": "Feature", "properties": {}, "geometry": None},
        {"type": "Feature", "properties": {"name": "islands"},
         "geometry": {"type": "MultiPolygon", "coordinates": [[ring(r)] for r in islands]}},
    ]}
    frac = 1.0 - overlap(GRID, hole) + sum(overlap(GRID, r) for r in islands)
    return doc, frac


def test_geojson_polygon_with_a_hole_and_islands(tmp_path):
    region = region_for()
    doc, frac = geojson_frame(region)
    path = tmp_path / "land.geojson"
    path.write_text(json.dumps(doc))
    want = majority(frac)
    assert want[0].all() and not want[3, 5] and want[3, 4]  # the frame, the sea, an island
    np.testing.assert_array_equal(read_land_mask(path, GRID, region=region), want)
    # a bare geometry is read as well
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps(doc["features"][0]["geometry"]))
    np.testing.assert_array_equal(read_land_mask(bare, GRID, region=region),
                                  majority(1.0 - overlap(GRID, (3.5, 20.5, 2.5, 17.5))))
    with pytest.raises(ValidationError, match="needs the region"):
        read_land_mask(path, GRID)


# ---------------------------------------------------------------- error cases
def _xy_mask(tmp_path, name="m.nc", L=(GRID.Lx, GRID.Ly), **kw):
    x, y = pixel_axes(L[0]), pixel_axes(L[1])
    X, Y = np.meshgrid(x, y)
    values = kw.pop("values", in_rects(X, Y, [WEST]).astype(np.int8))
    return write_mask(tmp_path / name, x, y, values, **kw)


def test_mask_errors(tmp_path):
    with pytest.raises(ValidationError, match="does not exist"):
        read_land_mask(tmp_path / "nothing.nc", GRID)
    text = tmp_path / "mask.txt"
    text.write_text("0 1 0\n")
    with pytest.raises(ValidationError, match="neither NetCDF nor GeoJSON"):
        read_land_mask(text, GRID)
    p = _xy_mask(tmp_path, "nosn.nc", attrs={"units": "1"})
    with pytest.raises(ValidationError, match="no variable with standard_name "
                                              "'land_binary_mask'"):
        read_land_mask(p, GRID)
    p = _xy_mask(tmp_path, "ft.nc", xattrs={"units": "ft"})
    with pytest.raises(ValidationError, match="units 'ft'"):
        read_land_mask(p, GRID)
    p = _xy_mask(tmp_path, "half.nc", L=(12.0, GRID.Ly))
    with pytest.raises(ValidationError, match=r"does not cover the grid: the file covers x in "
                                              r"\[0, 12\] km.*the grid needs x in \[0, 24\] km"):
        read_land_mask(p, GRID)
    p = _xy_mask(tmp_path, "land.nc", values=np.ones((40, 48), dtype=np.int8))
    with pytest.raises(ValidationError, match="land on every cell"):
        read_land_mask(p, GRID)
    p = _xy_mask(tmp_path, "two.nc", values=np.full((40, 48), 2, dtype=np.int8))
    with pytest.raises(ValidationError, match="other than 0 and 1"):
        read_land_mask(p, GRID)
    p = _xy_mask(tmp_path, "mixed.nc", yname="lat", yattrs={"units": "degrees_north"})
    with pytest.raises(ValidationError, match="mixes projection and longitude"):
        read_land_mask(p, GRID)
    x, y = pixel_axes(GRID.Lx), pixel_axes(GRID.Ly)
    ds = xr.Dataset({"lsm": (("depth", "y", "x"), np.zeros((2, 40, 48), np.int8),
                             {"standard_name": "land_binary_mask"})},
                    coords={"x": ("x", x, {"units": "km"}), "y": ("y", y, {"units": "km"}),
                            "depth": ("depth", [0.0, 5.0])})
    ds.to_netcdf(tmp_path / "depth.nc")
    with pytest.raises(ValidationError, match=r"keep one level.*isel\(depth=0\)"):
        read_land_mask(tmp_path / "depth.nc", GRID)
    ds.isel(depth=[0]).to_netcdf(tmp_path / "depth1.nc")  # one level is fine
    assert not read_land_mask(tmp_path / "depth1.nc", GRID).any()
    region = region_for()
    lon, lat = region.to_lonlat(x, 0.0)[0], region.to_lonlat(0.0, y)[1]
    p = write_mask(tmp_path / "ll.nc", lon, lat, np.zeros((40, 48), np.int8), xname="lon",
                   yname="lat", xattrs={"units": "degrees_east"},
                   yattrs={"units": "degrees_north"})
    with pytest.raises(ValidationError, match="build the grid on the region"):
        read_land_mask(p, Grid(12, 10, 25.0, 20.0), region=region)
    p = write_mask(tmp_path / "rad.nc", np.radians(lon), lat, np.zeros((40, 48), np.int8),
                   xname="lon", yname="lat", xattrs={"units": "radians",
                                                     "standard_name": "longitude"},
                   yattrs={"units": "degrees_north"})
    with pytest.raises(ValidationError, match="'radians'; longitude and latitude must be in "
                                              "degrees"):
        read_land_mask(p, GRID, region=region)


def test_geojson_errors(tmp_path):
    region = region_for()
    cases = {
        "bad.geojson": ("{not json", "not valid GeoJSON"),
        "point.geojson": (json.dumps({"type": "Point", "coordinates": [5.1, 43.1]}),
                          "'Point' is not a land area"),
        "empty.geojson": (json.dumps({"type": "FeatureCollection", "features": []}),
                          "holds no Polygon"),
        "short.geojson": (json.dumps({"type": "Polygon", "coordinates": [[[5, 43], [6, 43],
                                                                          [5, 43]]]}),
                          "at least 4 finite"),
        "swapped.geojson": (json.dumps({"type": "Polygon", "coordinates": [
            [[43, 95], [44, 95], [44, 96], [43, 95]]]}), "RFC 7946"),
        "typo.geojson": (json.dumps({"type": "Polygn", "coordinates": []}),
                         "did you mean 'Polygon'"),
    }
    for name, (text, match) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(ValidationError, match=match):
            read_land_mask(tmp_path / name, GRID, region=region)
    with pytest.raises(ValidationError, match="samples=0"):
        read_land_mask(tmp_path / "point.geojson", GRID, region=region, samples=0)
