"""Figures: colour scales, colour bars with units, legends, the region outline, titles."""

from __future__ import annotations

import json

import numpy as np
import pytest

from adjointdoc import Grid, TransportProblem
from adjointdoc.io import solution_dataset
from adjointdoc.plotting import (
    CLIP_PERCENTILE,
    agent_tracks_figure,
    density_panels_figure,
    plot_dataset,
    sensors_over_density_figure,
    solution_title,
)

GRID = Grid(30, 26, 90.0, 82.51)


@pytest.fixture(scope="module")
def solution():
    """A smooth start that concentrates: the case where one colour scale hides t = 0."""
    p = TransportProblem(GRID, 0.5, 8, 6.5)
    X, Y = GRID.mesh()
    cx, cy = GRID.centre
    u = np.zeros(p.control_shape)
    u[:, 0], u[:, 1] = -6.0 * np.tanh((X - cx) / 10.0), -6.0 * np.tanh((Y - cy) / 10.0)
    phi = p.forward(GRID.gaussian(mean=(cx, cy), cov=400.0), u)
    return solution_dataset(p, phi, u, history={"objective": [-0.1, -0.3], "residual": [1, .5],
                                                "step": [0, .1]},
                            title="Test solve: converge on the centre", method="lbfgsb",
                            status="max_iterations", P_t=0.4321,
                            scenario=json.dumps({"n_agents": 50}))


@pytest.fixture(scope="module")
def agents(solution):
    from adjointdoc.agents import simulate_agents

    return simulate_agents(solution.density.values[:3], solution.time.values[:3], GRID, 50,
                           seed=3, record_every=30)


def meshes(fig):
    from matplotlib.collections import QuadMesh

    return [c for ax in fig.axes if ax.get_label() != "<colorbar>"
            for c in ax.collections if isinstance(c, QuadMesh)]


def outline(ax):
    from matplotlib.patches import Rectangle

    (r,) = [p for p in ax.patches if isinstance(p, Rectangle)]
    return r.get_x(), r.get_x() + r.get_width(), r.get_y(), r.get_y() + r.get_height()


def colorbar_labels(fig):
    return [ax.get_ylabel() for ax in fig.axes if ax.get_label() == "<colorbar>"]


def test_solution_plot_scales_each_panel_and_says_what_was_solved(solution):
    ks = [0, 4, 8]
    fig = density_panels_figure(solution, solution.time.values[ks], solution_title(solution),
                                scale="per_panel")
    for mesh, k in zip(meshes(fig), ks, strict=True):
        d = solution.density.values[k]
        assert mesh.norm.vmin == 0
        assert mesh.norm.vmax == pytest.approx(np.percentile(d, CLIP_PERCENTILE), rel=1e-12)
    # the start is 10x flatter than the end: a shared scale would leave it one colour
    assert meshes(fig)[0].norm.vmax < 0.2 * solution.density.values[8].max()
    labels = colorbar_labels(fig)
    assert len(labels) == 3 and labels[-1] == "density (km$^{-2}$)"
    title = fig._suptitle.get_text()
    assert title.startswith("Test solve: converge on the centre\n")
    assert "P_t = 0.4321" in title and "after 1 iterations" in title
    assert "30 x 26 grid" in title and "N = 50 agents" in title
    for ax in fig.axes[:3]:
        assert outline(ax) == pytest.approx((0, 90.0, 0, 82.51), abs=1e-9)


def test_shared_scale_is_one_scale(solution):
    fig = density_panels_figure(solution, [0, 2, 4], scale="shared")
    vmax = {m.norm.vmax for m in meshes(fig)}
    assert vmax == {float(solution.density.values[[0, 4, 8]].max())}
    assert colorbar_labels(fig) == ["density (km$^{-2}$)"]
    with pytest.raises(ValueError, match="scale='log' must be 'shared' or 'per_panel'"):
        density_panels_figure(solution, [0], scale="log")


def test_fig3_one_colour_scale_colour_bar_legend_and_outline(solution, agents):
    fig = sensors_over_density_figure(solution, agents, [0, 1], title="Fig. 3")
    norms = {id(m.norm) for m in meshes(fig)}
    assert len(norms) == 1  # one colour scale across the panels
    shown = solution.density.values[[0, 2]]
    assert meshes(fig)[0].norm.vmax == pytest.approx(np.percentile(shown, CLIP_PERCENTILE))
    (label,) = colorbar_labels(fig)
    assert "km$^{-2}$" in label and "square-root" in label
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend[0] == "sensor (AUV) positions, N = 50" and "region boundary" in legend
    ax = fig.axes[1]
    assert outline(ax) == pytest.approx((0, 90.0, 0, 82.51), abs=1e-9)
    # the diamonds of panel (b) are the agents at t = 1 h
    ka = int(np.argmin(np.abs(agents.agent_time.values - 1.0)))
    (dots,) = [ln for ln in ax.get_lines() if ln.get_marker() == "D"]
    np.testing.assert_array_equal(dots.get_xdata(), agents.agent_x.values[ka])


def test_agent_plot_colours_markers_title(agents):
    fig = agent_tracks_figure(agents)
    ax = fig.axes[0]
    tracks = [ln for ln in ax.get_lines() if ln.get_marker() in ("None", "", None)]
    assert len(tracks) == 50
    colours = {tuple(np.round(ln.get_color(), 6)) for ln in tracks}
    assert len(colours) == 50  # no colour repeats, unlike the 10-colour cycle
    (start,) = [ln for ln in ax.get_lines() if ln.get_label() == "start"]
    (end,) = [ln for ln in ax.get_lines() if ln.get_label() == "end"]
    np.testing.assert_array_equal(start.get_xdata(), agents.agent_x.values[0])
    np.testing.assert_array_equal(end.get_ydata(), agents.agent_y.values[-1])
    assert outline(ax) == pytest.approx((0, 90.0, 0, 82.51))
    assert ax.get_title() == "Tracks of 50 agents, t = 0 to 1 h"


def test_plot_dataset_writes_both_kinds(solution, agents, tmp_path):
    for ds, name in ((solution, "s.png"), (agents, "a.png")):
        png = plot_dataset(ds, tmp_path / name)
        assert png.read_bytes()[:4] == b"\x89PNG"
    # written atomically: no temporary file is left beside them
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "s.png"]
