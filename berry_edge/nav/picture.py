"""`world show --png`: a top-down picture of a layout and the scripted pilot's flight."""

from __future__ import annotations

from pathlib import Path

from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon, Rectangle

from berry_edge.errors import BerryError
from berry_edge.nav.planner import Episode
from berry_edge.nav.world import CYLINDER, Layout, box_corners

STRIP_FRAMES = 8


def draw(layout: Layout, episode: Episode, title: str, path: Path) -> None:
    """Layout (obstacles shaded by height), start, goal, flown path, and a strip of
    STRIP_FRAMES depth images taken evenly along the flight."""
    world = layout.world
    fig = Figure(figsize=(10, 8.2))
    top = fig.add_axes((0.08, 0.3, 0.84, 0.62))
    cmap, norm = colormaps["viridis_r"], Normalize(0.0, world.ceiling_m)
    top.add_patch(Rectangle((0, 0), *world.size_m, fill=False, lw=2, color="black"))
    for i in range(len(layout.kind)):
        color = cmap(norm(min(layout.heights[i], world.ceiling_m)))
        if layout.kind[i] == CYLINDER:
            patch = Circle(tuple(layout.centers[i]), layout.half[i, 0], color=color)
        else:
            patch = Polygon(box_corners(tuple(layout.centers[i]), layout.half[i],
                                         layout.angles[i]), color=color)
        top.add_patch(patch)
    top.add_patch(Circle(tuple(layout.goal), world.goal_radius_m, fill=False, ls="--",
                         color="tab:green"))
    top.plot(*episode.path[:, :2].T, "-", color="tab:red", lw=1.5, label="scripted pilot")
    top.plot(*layout.start, "o", color="tab:blue", ms=8, label="start")
    top.plot(*layout.goal, "*", color="tab:green", ms=14, label="goal")
    top.set_xlim(-0.5, world.size_m[0] + 0.5)
    top.set_ylim(-0.5, world.size_m[1] + 0.5)
    top.set_aspect("equal")
    top.legend(loc="upper right", fontsize=8)
    top.set_title(title, fontsize=10)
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
    except OSError as exc:
        raise BerryError(f"cannot write {path}: {exc}") from None
