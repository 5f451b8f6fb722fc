"""Top-down pictures of a layout and a flight for `world show --png` (matplotlib; the env's
rgb_array frames are berry_edge.nav.raster's)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon, Rectangle

from berry_edge.errors import BerryError
from berry_edge.nav.planner import Episode
from berry_edge.nav.world import CYLINDER, Layout, box_corners

STRIP_FRAMES = 8


def _height_scale(layout: Layout) -> tuple[object, Normalize]:
    return colormaps["viridis_r"], Normalize(0.0, layout.world.ceiling_m)


def draw_top(ax: Axes, layout: Layout, path_xy: np.ndarray, path_label: str) -> None:
    """The arena, the obstacles shaded by height, the goal radius, start, goal and the flown
    path (an (n, 2+) array of positions) on `ax`."""
    world = layout.world
    cmap, norm = _height_scale(layout)
    ax.add_patch(Rectangle((0, 0), *world.size_m, fill=False, lw=2, color="black"))
    for i in range(len(layout.kind)):
        color = cmap(norm(min(layout.heights[i], world.ceiling_m)))
        if layout.kind[i] == CYLINDER:
            patch = Circle(tuple(layout.centers[i]), layout.half[i, 0], color=color)
        else:
            patch = Polygon(box_corners(tuple(layout.centers[i]), layout.half[i],
                                         layout.angles[i]), color=color)
        ax.add_patch(patch)
    ax.add_patch(Circle(tuple(layout.goal), world.goal_radius_m, fill=False, ls="--",
                        color="tab:green"))
    ax.plot(*path_xy[:, :2].T, "-", color="tab:red", lw=1.5, label=path_label)
    ax.plot(*layout.start, "o", color="tab:blue", ms=8, label="start")
    ax.plot(*layout.goal, "*", color="tab:green", ms=14, label="goal")
    ax.set_xlim(-0.5, world.size_m[0] + 0.5)
    ax.set_ylim(-0.5, world.size_m[1] + 0.5)
    ax.set_aspect("equal")


def draw(layout: Layout, episode: Episode, title: str, path: Path) -> None:
    """`world show --png`: the top-down view of the scripted pilot's flight and a strip of
    STRIP_FRAMES depth images taken evenly along it."""
    fig = Figure(figsize=(10, 8.2))
    top = fig.add_axes((0.08, 0.3, 0.84, 0.62))
    draw_top(top, layout, episode.path, "scripted pilot")
    top.legend(loc="upper right", fontsize=8)
    top.set_title(title, fontsize=10)
    cmap, norm = _height_scale(layout)
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=top,
                 label="obstacle height (m; ceiling and above)")
    frames = episode.depth
    picks = sorted({round(k * (len(frames) - 1) / (STRIP_FRAMES - 1)) for k in range(STRIP_FRAMES)})
    for n, k in enumerate(picks):
        ax = fig.add_axes((0.02 + n * 0.12, 0.04, 0.11, 0.18))
        ax.imshow(frames[k], cmap="gray", vmin=0.0, vmax=1.0)
        ax.set_title(f"step {k}", fontsize=8)
        ax.axis("off")
    try:
        fig.savefig(path, dpi=110)
    except (OSError, ValueError) as exc:  # ValueError: a suffix matplotlib cannot write
        raise BerryError(f"cannot write --png {path}: {exc}") from None
