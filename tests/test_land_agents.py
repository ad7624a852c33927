"""Land as obstacles for the agents: few rectangles, exactly the land cells, never entered."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from adjointdoc.agents import ControllerParams, obstacle_distance, simulate_agents
from adjointdoc.agents.obstacles import land_obstacles, land_rectangles
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.vehicle import VehicleParams

GRID = Grid(16, 14, 16.0, 14.0)
K = 18  # 3 h of 10 min intervals: every agent can cross the region
TIMES = np.arange(K + 1) / 6.0
VEHICLE = VehicleParams(u_max_kmh=5.4)
#: a controller that does not steer clear of obstacles: the agents fly into the coast
#: and only the hard guard keeps them out
RECKLESS = ControllerParams(obstacle_strength=0.0, obstacle_length_km=1e-3)


def coast_and_island() -> np.ndarray:
    land = np.zeros(GRID.shape, bool)
    land[:, :3] = True  # a coastal strip along the west wall
    land[5:9, 3:5] = True  # a peninsula: two concave corners where it meets the strip
    land[9:11, 9:12] = True  # an island
    land[11, 9] = True  # ... L-shaped: one more concave corner
    return land


def in_land(land: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The land cell of each point, by the cell the point lies in (floor of x / dx)."""
    i = np.clip(np.floor(x / GRID.dx).astype(int), 0, GRID.nx - 1)
    j = np.clip(np.floor(y / GRID.dy).astype(int), 0, GRID.ny - 1)
    return land[j, i]


def rasterise(rects: np.ndarray, shape) -> np.ndarray:
    """How many blocks cover each cell."""
    out = np.zeros(shape, int)
    for i0, i1, j0, j1 in rects:
        out[j0:j1, i0:i1] += 1
    return out


def heading_plan(degrees: float) -> tuple[np.ndarray, np.ndarray]:
    """Uniform density on the water, and a control of full speed towards ``degrees``."""
    land = coast_and_island()
    phi = np.repeat(GRID.normalize((~land).astype(float))[None], K + 1, axis=0)
    u = np.zeros((K, 2, *GRID.shape))
    a = np.deg2rad(degrees)
    u[:, 0], u[:, 1] = VEHICLE.u_max_kmh * np.cos(a), VEHICLE.u_max_kmh * np.sin(a)
    return phi, u


# ------------------------------------------------------------------ rectangles
def test_rectangles_of_the_coast_and_island():
    rects = land_rectangles(coast_and_island())
    # strip rows 0-4, strip and peninsula rows 5-8, strip rows 9-13, island, its foot
    assert sorted(map(tuple, rects.tolist())) == sorted(
        [(0, 3, 0, 5), (0, 5, 5, 9), (0, 3, 9, 14), (9, 12, 9, 11), (9, 10, 11, 12)])


@pytest.mark.parametrize("seed", range(6))
def test_rectangles_cover_exactly_the_land_cells_and_are_few(seed):
    rng = np.random.default_rng(seed)
    # blobs of land: random cells, smoothed, so that rows repeat their runs
    land = rng.random(GRID.shape) < 0.35
    land = land | np.roll(land, 1, axis=0) if seed % 2 else land
    rects = land_rectangles(land)
    cover = rasterise(rects, GRID.shape)
    assert np.array_equal(cover > 0, land) and cover.max() <= 1  # exact and disjoint
    runs = sum(int(np.sum(np.diff(np.concatenate(([0], row.astype(int), [0]))) == 1))
               for row in land)
    assert len(rects) <= runs
    # the obstacles in km: a cell centre lies inside a rectangle exactly on land
    obs = land_obstacles(land, GRID)
    assert len(obs) == len(rects)
    X, Y = GRID.mesh()
    inside = (obstacle_distance(X.ravel(), Y.ravel(), obs) < 0).any(axis=0)
    assert np.array_equal(inside.reshape(GRID.shape), land)


def test_a_straight_coast_is_one_rectangle():
    land = np.zeros(GRID.shape, bool)
    land[:, 11:] = True
    (rect,) = land_obstacles(land, GRID)
    assert np.allclose(rect.vertices, [(11, 0), (16, 0), (16, 14), (11, 14)])


@pytest.mark.parametrize("mask, error, match", [
    (np.zeros((3, 3), bool), ShapeError, "expected \\(ny, nx\\)"),
    (np.ones(GRID.shape, bool), ValidationError, "every cell"),
    (np.full(GRID.shape, 0.5), ShapeError, "boolean mask"),
])
def test_bad_land_masks_are_refused(mask, error, match):
    with pytest.raises(error, match=match):
        land_obstacles(mask, GRID)


# ------------------------------------------------------------- no agent on land
def _fly(phi, u, land, *, controller=RECKLESS, mode="feedforward", initial="sample", seed=1):
    c = ControllerParams(**{**controller.to_dict(), "mode": mode})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # samples redrawn off the land
        return simulate_agents(phi, TIMES, GRID, 80, controller=c, vehicle=VEHICLE,
                               control=u if mode == "feedforward" else None, initial=initial,
                               seed=seed, record_every=1, land=land)


@pytest.mark.parametrize("degrees", [180, 200, 225, 160, 135])
def test_agents_flown_at_the_land_never_end_on_it(degrees):
    land = coast_and_island()
    phi, u = heading_plan(degrees)
    ds = _fly(phi, u, land)
    x, y = ds.agent_x.values, ds.agent_y.values
    assert not in_land(land, x, y).any()
    # strictly outside every rectangle, at every recorded time
    d = obstacle_distance(x.ravel(), y.ravel(), land_obstacles(land, GRID))
    assert d.min() > 0
    # the agents did reach the coast: the guard was needed
    assert ds.attrs["guard_projections"] > 1000
    near = d.min(axis=0).reshape(x.shape)[-1]
    assert np.mean(near < 0.05) > 0.3  # most agents end pressed against the land


def test_agents_pulled_onto_land_by_the_potential_field_stay_off_it():
    land = coast_and_island()
    X, Y = GRID.mesh()
    # the target sits on the island: the attraction points into the land
    phi = np.repeat(GRID.normalize(np.exp(-((X - 10.5) ** 2 + (Y - 10) ** 2) / 2.0))[None],
                    K + 1, axis=0)
    ds = _fly(phi, None, land, mode="potential", initial="random")
    x, y = ds.agent_x.values, ds.agent_y.values
    assert not in_land(land, x, y).any()
    dist = np.hypot(x[-1] - 10.5, y[-1] - 10.0)
    assert np.median(dist) < np.median(np.hypot(x[0] - 10.5, y[0] - 10.0))  # they went


def test_the_deployment_avoids_the_land():
    land = coast_and_island()
    X, _ = GRID.mesh()
    # half the initial mass on land: those samples are redrawn on the water, with a warning
    phi = np.repeat(GRID.normalize(np.where(X < 5, 1.0, 0.3))[None], K + 1, axis=0)
    with pytest.warns(UserWarning, match="fell inside an obstacle"):
        ds = simulate_agents(phi, TIMES, GRID, 80, controller=ControllerParams(mode="potential"),
                             vehicle=VEHICLE, seed=2, land=land, record_every=18)
    assert not in_land(land, ds.agent_x.values[0], ds.agent_y.values[0]).any()


def test_an_all_water_mask_changes_nothing():
    # the land branch of the kernel reads the mask and never acts: the same numbers
    phi, u = heading_plan(200)
    open_sea = _fly(phi, u, None, controller=ControllerParams())
    no_land = _fly(phi, u, np.zeros(GRID.shape, bool), controller=ControllerParams())
    for v in ("agent_x", "agent_y", "agent_vx", "agent_vy"):
        assert np.array_equal(open_sea[v].values, no_land[v].values)
    assert no_land.attrs["land_cells"] == 0 and "land_cells" not in open_sea.attrs


def test_the_agents_file_records_the_land():
    import json

    land = coast_and_island()
    phi, u = heading_plan(180)
    ds = _fly(phi, u, land, controller=ControllerParams())
    assert ds.attrs["land_cells"] == int(land.sum())
    rects = json.loads(ds.attrs["land_rectangles"])
    assert len(rects) == 5 and json.loads(ds.attrs["obstacles"]) == []
    area = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in rects)
    assert area == pytest.approx(land.sum() * GRID.cell_area)
