"""An animation of the swarm: the density as a background, the agents moving over it.

:func:`write_animation` writes a GIF (matplotlib's Pillow writer, always
available) or an MP4 (matplotlib's ffmpeg writer, only where an ``ffmpeg``
executable is installed); :func:`write_still` writes one frame as a PNG. Both
read stored datasets: a solution (``density`` on ``(time, y, x)``) and,
optionally, an agents file (``agent_x``, ``agent_y`` on ``(agent_time, agent)``),
as written by ``adjointdoc run``/``paper`` and
:func:`adjointdoc.agents.simulate_agents`. Both are checked first: the density
(:func:`adjointdoc.io.check_density_layout`), the tracks
(:func:`adjointdoc.io.agent_tracks`) and that they belong together, on one
region and one horizon (:func:`adjointdoc.io.check_agents_over`).

The density keeps one colour scale over the whole animation (square root, up
to the :data:`~adjointdoc.plotting.CLIP_PERCENTILE` of all frames, as in
Fig. 3), so that brightness means the same in every frame. A solution with a
``land`` mask has its land cells drawn in
:data:`~adjointdoc.plotting.LAND_COLOUR` over the density in every frame, the
density's colour scale untouched. Frames and agents are subsampled
(``max_frames``, ``max_agents``) to keep files small.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from adjointdoc.choices import ANIMATION_FPS, ANIMATION_MAX_FRAMES
from adjointdoc.errors import OutputError, ValidationError
from adjointdoc.plotting import (
    LAND_COLOUR,
    add_colorbar,
    atomic_output,
    coordinate_units,
    density_label,
    draw_land,
    draw_region,
    pyplot,
    region_of,
    sqrt_norm,
    sqrt_ticks,
    unit_text,
)
from adjointdoc.solution_check import (
    agent_tracks,
    check_agents_over,
    check_density_layout,
    stored_land,
)

__all__ = ["WRITERS", "write_animation", "write_still", "animation_frames"]

#: output suffix -> matplotlib animation writer
WRITERS = {".gif": "pillow", ".mp4": "ffmpeg"}
#: hours of track drawn behind each agent
TAIL_HOURS = 0.5
#: defaults of :func:`write_animation`: agents drawn at most, and dots per inch
MAX_AGENTS, DPI = 200, 72


def _check_inputs(ds, agents, source: str = "the solution",
                  agents_source: str = "the agents dataset"):
    """The checked tracks of ``agents`` over the solution ``ds`` (None without agents)."""
    if "density" not in ds.variables or "time" not in ds.coords:
        raise ValidationError(
            f"the animation needs a solution dataset with 'density' on (time, y, x); got "
            f"variables {sorted(map(str, ds.data_vars))}; give a solution file written by "
            f"adjointdoc"
        )
    check_density_layout(ds, source)

    stored_land(ds, source)  # a bad mask fails here, before a figure is made
    if agents is None:
        return None
    tracks = agent_tracks(agents, agents_source)
    check_agents_over(tracks, ds, agents_source, source)
    return tracks


def _positive_int(name: str, value, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ValidationError(f"{name}={value!r} must be an integer >= {low}; use e.g. "
                              f"{name}={max(low, 8)}")
    return int(value)


def animation_frames(n_times: int, max_frames: int):
    """Indices of the stored times shown (an int array), at most ``max_frames``.

    Every ``s``-th time, with the smallest stride ``s`` that fits, so that the
    frames are equally spaced in time; the last time is always included.
    """
    stride = max(1, -(-(n_times - 1) // max(max_frames - 1, 1)))
    idx = np.arange(0, n_times, stride)
    # len(idx) = floor((n - 1) / stride) + 1 <= max_frames, with equality only when
    # the last index is n - 1 already, so appending it never exceeds max_frames
    return idx if idx[-1] == n_times - 1 else np.append(idx, n_times - 1)


class _Scene:
    """One figure whose artists are updated to show time level ``k``."""

    def __init__(self, ds, tracks, *, max_agents: int, title: str | None, dpi: int):
        # lazy: Matplotlib loads only when a figure is drawn
        from matplotlib.collections import LineCollection
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        self.ds = ds
        # a fixed layout, no layout engine: an engine would lay the figure out
        # again before every frame the writer grabs
        self.fig = pyplot().figure(figsize=(5.6, 5.0), dpi=dpi)
        self.ax = self.fig.add_axes((0.09, 0.17, 0.7, 0.71))
        cax = self.fig.add_axes((0.86, 0.22, 0.03, 0.58))
        d = self.density = ds.density.transpose("time", "y", "x").values
        self.norm = sqrt_norm(d)
        self.mesh = self.ax.pcolormesh(ds.x.values, ds.y.values, d[0], shading="auto",
                                       cmap="YlGn", norm=self.norm)
        # the land does not move: one mesh, drawn once, over every frame's density
        self.land = draw_land(self.ax, ds)
        draw_region(self.ax, region_of(ds), units=coordinate_units(ds))
        self.ax.set_ylabel(f"y ({unit_text(coordinate_units(ds, 'y'))})")
        add_colorbar(self.fig, self.mesh, self.ax, f"{density_label(ds)}, square-root scale",
                     extend="max", ticks=sqrt_ticks(self.norm.vmax), cax=cax)

        head = title or str(ds.attrs.get("title") or ds.attrs.get("method") or "")
        self.head = textwrap.fill(head, 60)  # the layout is fixed: wrap, do not clip
        self.label = self.ax.set_title("", fontsize=10)
        self.dots = self.tail = None
        handles = []
        if tracks is not None:
            n = tracks.n_agents
            keep = animation_frames(n, max_agents)  # evenly spread agent indices
            self.xy = tracks.x[:, keep], tracks.y[:, keep]
            self.ta = tracks.time
            self.tail = LineCollection([], colors="tab:blue", linewidths=1.2, alpha=0.6,
                                       zorder=5)
            self.ax.add_collection(self.tail)
            (self.dots,) = self.ax.plot([], [], "D", ms=3.5, color="tab:blue", mec="navy",
                                        mew=0.5, zorder=6)
            shown = f"{len(keep)} of {n}" if len(keep) < n else f"{n}"
            handles.append(Line2D([], [], ls="none", marker="D", ms=4, color="tab:blue",
                                  mec="navy", mew=0.5,
                                  label=f"agents ({shown}), last {TAIL_HOURS:g} h of track"))
        if self.land is not None:
            handles.append(Patch(facecolor=LAND_COLOUR, edgecolor="none", label="land"))
        if handles:
            self.fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.45, 0.0),
                            ncol=len(handles), frameon=False)

    def draw(self, k: int):
        t = float(self.ds.time.values[k])
        self.mesh.set_array(self.density[k].ravel())
        self.label.set_text(f"{self.head}\nt = {t:.2f} h" if self.head else f"t = {t:.2f} h")
        if self.dots is not None:
            x, y = self.xy
            ka = int(np.argmin(np.abs(self.ta - t)))
            k0 = int(np.searchsorted(self.ta, t - TAIL_HOURS))
            self.dots.set_data(x[ka], y[ka])
            seg = np.stack([x[k0:ka + 1], y[k0:ka + 1]], axis=-1).transpose(1, 0, 2)
            self.tail.set_segments(list(seg) if ka > k0 else [])
        return self.mesh, self.label

    def close(self) -> None:
        pyplot().close(self.fig)


def _writer(path: Path, fps: int):
    # lazy: Matplotlib loads only when a figure is drawn
    from matplotlib import animation

    name = WRITERS.get(path.suffix.lower())
    if name is None:
        raise ValidationError(
            f"animation output {str(path)!r} has the suffix {path.suffix!r}; allowed: "
            f"{', '.join(f'{s} ({w})' for s, w in WRITERS.items())}, e.g. -o swarm.gif"
        )
    if not animation.writers.is_available(name):
        raise OutputError(
            f"cannot write {str(path)!r}: the {name} movie writer is not available (no "
            f"'{name}' executable on PATH); write a GIF instead (-o swarm.gif) or install "
            f"{name}"
        )
    return animation.writers[name](fps=fps)


def write_animation(ds, agents=None, path="swarm.gif", *, fps: int = ANIMATION_FPS,
                    max_frames: int = ANIMATION_MAX_FRAMES, max_agents: int = MAX_AGENTS,
                    dpi: int = DPI,
                    title: str | None = None) -> Path:
    """Animate the density of ``ds`` with the agents of ``agents`` moving over it.

    Parameters
    ----------
    ds : xarray.Dataset
        A solution: ``density`` on ``(time, y, x)``.
    agents : xarray.Dataset, optional
        Agents: ``agent_x``, ``agent_y`` on ``(agent_time, agent)``, simulated on
        the solution's region over its horizon; each frame shows them at the
        recorded time nearest to the density's, with their last
        :data:`TAIL_HOURS` of track.
    path : path
        ``.gif`` (Pillow) or ``.mp4`` (ffmpeg, if installed); written atomically.
    fps : int
        Frames per second.
    max_frames : int
        At most this many of the stored times are shown, evenly spread, the
        first and last included.
    max_agents : int
        At most this many agents are drawn, evenly spread over the indices.
    dpi : int
        Resolution; the figure is 5.6 x 4.9 inches.
    title : str, optional
        First line of the title; default ``ds.attrs["title"]``.

    Returns
    -------
    Path

    Raises
    ------
    ValidationError
        On a dataset without a density, agents without tracks or from another
        horizon, an unknown suffix or a bad number.
    OutputError
        For ``.mp4`` without ffmpeg, or an output that cannot be written.
    """
    path = Path(path)
    fps = _positive_int("fps", fps, 1)
    max_frames = _positive_int("max_frames", max_frames, 2)
    max_agents = _positive_int("max_agents", max_agents, 1)
    dpi = _positive_int("dpi", dpi, 20)
    tracks = _check_inputs(ds, agents)
    writer = _writer(path, fps)
    scene = _Scene(ds, tracks, max_agents=max_agents, title=title, dpi=dpi)
    try:
        # the writer's own loop: FuncAnimation would draw every frame twice
        with atomic_output(path) as tmp, writer.saving(scene.fig, tmp, dpi):
            for k in animation_frames(ds.sizes["time"], max_frames):
                scene.draw(int(k))
                writer.grab_frame()
    finally:
        scene.close()
    return path


def write_still(ds, agents=None, path="swarm.png", *, time: float | None = None,
                max_agents: int = MAX_AGENTS, dpi: int = 100,
                title: str | None = None) -> Path:
    """One frame of :func:`write_animation` as a PNG: the stored time nearest ``time`` (h).

    ``time`` defaults to the middle of the horizon.
    """
    tracks = _check_inputs(ds, agents)
    t = ds.time.values
    k = len(t) // 2 if time is None else int(np.argmin(np.abs(t - time)))
    scene = _Scene(ds, tracks, max_agents=_positive_int("max_agents", max_agents, 1),
                   title=title, dpi=_positive_int("dpi", dpi, 20))
    try:
        scene.draw(k)
        with atomic_output(path) as tmp:
            scene.fig.savefig(tmp, dpi=dpi)
    finally:
        scene.close()
    return Path(path)
