"""The swarm animation: frames are written, the file opens, errors are clear."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_clean_error, cli

from adjointdoc import Grid, TransportProblem
from adjointdoc.animation import animation_frames, write_animation, write_still
from adjointdoc.errors import OutputError, ValidationError
from adjointdoc.io import solution_dataset, write_netcdf

GRID = Grid(24, 22, 90.0, 82.51)


@pytest.fixture(scope="module")
def case():
    """A blob carried east at 6 km/h for 3 h, and 12 agents that follow it."""
    from adjointdoc.agents import simulate_agents

    p = TransportProblem(GRID, 0.25, 12, 6.5)
    u = np.zeros(p.control_shape)
    u[:, 0] = 6.0
    phi = p.forward(GRID.gaussian(mean=(25.0, 40.0), cov=50.0), u)
    ds = solution_dataset(p, phi, u, title="Blob carried east")
    agents = simulate_agents(phi, p.times, GRID, 12, seed=0, record_every=30)
    return ds, agents


def gif_frames(path):
    from PIL import Image

    with Image.open(path) as im:
        assert im.format == "GIF"
        frames = []
        for i in range(im.n_frames):
            im.seek(i)
            frames.append(np.asarray(im.convert("RGB"), dtype=float))
        return frames, im.info


def test_gif_frames_are_written_and_the_file_opens(case, tmp_path):
    ds, agents = case
    path = write_animation(ds, agents, tmp_path / "swarm.gif", max_frames=5, fps=4, dpi=50)
    frames, info = gif_frames(path)
    assert len(frames) == 5 and info["duration"] == 250  # ms per frame at 4 fps
    h, w, _ = frames[0].shape
    assert (w, h) == (round(5.6 * 50), round(5.0 * 50))
    # the blob moves 18 km east (a fifth of the map): its green pixels follow it
    def green_x(f):
        f = f[:, : int(0.8 * w)]  # the map, left of the colour bar
        r, g, b = f[..., 0], f[..., 1], f[..., 2]
        _, xs = np.nonzero((g - r > 30) & (g > b))  # YlGn greens; not the blue agents
        return xs.mean()

    assert green_x(frames[-1]) > green_x(frames[0]) + 0.1 * w
    assert sorted(p.name for p in tmp_path.iterdir()) == ["swarm.gif"]  # no temporary left


def test_frames_are_equally_spaced_over_the_horizon():
    def count(n, s):  # frames of stride s, the last time included
        return len(range(0, n, s)) + ((n - 1) % s != 0)

    for n in range(2, 80):
        for m in range(2, 20):
            f = animation_frames(n, m)
            assert f[0] == 0 and f[-1] == n - 1 and len(f) == count(n, f[1]) <= m
            steps = np.diff(f)
            assert np.all(steps[:-1] == steps[0]) and 0 < steps[-1] <= steps[0]
            # the smallest stride that fits: one less would need more than m frames
            assert steps[0] == 1 or count(n, steps[0] - 1) > m


def test_density_only_and_a_still(case, tmp_path):
    ds, _ = case
    frames, _ = gif_frames(write_animation(ds, None, tmp_path / "d.gif", max_frames=2, dpi=40))
    assert len(frames) == 2
    png = write_still(ds, case[1], tmp_path / "still.png", time=1.5, dpi=60)
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_mp4_without_ffmpeg_is_a_clear_error(case, tmp_path, monkeypatch):
    from matplotlib import animation

    monkeypatch.setattr(animation.writers, "is_available", lambda name: False)
    with pytest.raises(OutputError, match=r"ffmpeg movie writer is not available.*-o swarm.gif"):
        write_animation(case[0], None, tmp_path / "s.mp4")
    assert not list(tmp_path.iterdir())


@pytest.mark.skipif("not __import__('shutil').which('ffmpeg')", reason="ffmpeg not installed")
def test_mp4_with_ffmpeg(case, tmp_path):
    path = write_animation(case[0], case[1], tmp_path / "s.mp4", max_frames=4, dpi=40)
    assert path.stat().st_size > 1000 and path.read_bytes()[4:8] == b"ftyp"


@pytest.mark.parametrize("kwargs, err, match", [
    ({"path": "s.avi"}, ValidationError, r"suffix '.avi'; allowed: .gif \(pillow\), .mp4"),
    ({"fps": 0}, ValidationError, r"fps=0 must be an integer >= 1"),
    ({"max_frames": 1}, ValidationError, r"max_frames=1 must be an integer >= 2"),
])
def test_bad_arguments(case, tmp_path, kwargs, err, match):
    kwargs = {"path": "s.gif", **kwargs}
    kwargs["path"] = tmp_path / kwargs["path"]
    with pytest.raises(err, match=match):
        write_animation(case[0], case[1], **kwargs)


def test_agents_of_another_horizon(case, tmp_path):
    ds, agents = case
    late = agents.assign_coords(agent_time=agents.agent_time + 10.0)
    with pytest.raises(ValidationError, match=r"agents cover t = 10 to 13 h but the density"):
        write_animation(ds, late, tmp_path / "s.gif")
    with pytest.raises(ValidationError, match=r"needs a solution dataset with 'density'"):
        write_animation(agents, None, tmp_path / "s.gif")


def test_cli_animate(case, tmp_path):
    ds, agents = case
    write_netcdf(ds, tmp_path / "sol.nc")
    write_netcdf(agents, tmp_path / "ag.nc")
    res = cli("animate", tmp_path / "sol.nc", "--agents", tmp_path / "ag.nc", "--max-frames", "3")
    assert res.returncode == 0, res.stderr
    out = tmp_path / "sol.gif"  # the default: FILE with .gif
    assert res.stdout.startswith(f"wrote {out} (3 frames, ")
    assert len(gif_frames(out)[0]) == 3
    res = cli("animate", tmp_path / "sol.nc", "-o", tmp_path / "x.avi")
    assert_clean_error(res, "animate", "has the suffix '.avi'")
    res = cli("animate", tmp_path / "sol.nc", "--agents", tmp_path / "sol.nc")
    assert_clean_error(res, "animate", "sol.nc: holds no agent tracks (agent_x, agent_y")
