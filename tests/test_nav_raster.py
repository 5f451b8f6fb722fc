"""The env's rgb_array frames (berry_edge.nav.raster): obstacles where the layout puts them,
shaded as `world show --png` shades them, the UAV and gauge drawn, and no matplotlib."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from berry_edge.nav.raster import FRAME_PX, RED, WHITE, TopDown, height_color
from berry_edge.nav.world import BOX, CYLINDER, Layout, World


def box_layout() -> Layout:
    world = World.load("medium")
    return Layout(world, np.array([3.0, 10.0]), 0.0, 2.0, np.array([17.0, 10.0]),
                  kind=np.array([BOX, BOX, CYLINDER]),
                  centers=np.array([[8.0, 14.0], [12.0, 6.0], [10.0, 10.0]]),
                  half=np.array([[3.0, 0.5], [2.0, 1.0], [1.0, 1.0]]),
                  angles=np.array([0.5, -0.3, 0.0]), heights=np.array([1.0, 6.0, 3.0]))


def color_at(image: np.ndarray, view: TopDown, x: float, y: float) -> tuple[int, ...]:
    col, row = view.pixel(x, y)
    return tuple(int(v) for v in image[int(row), int(col)])


def test_obstacles_are_drawn_where_the_layout_puts_them():
    layout = box_layout()
    view = TopDown(layout)
    image = view.frame(np.array([[3.0, 10.0], [5.0, 11.0]]), 2.0, 0.0)
    assert image.shape == (FRAME_PX, FRAME_PX, 3) and image.dtype == np.uint8
    for i in range(len(layout.kind)):
        color = height_color(float(layout.heights[i]), layout.world.ceiling_m)
        c, s = math.cos(layout.angles[i]), math.sin(layout.angles[i])
        for u, v in [(0.0, 0.0), (0.9, 0.0), (-0.9, 0.0), (0.0, 0.9), (0.0, -0.9),
                     (1.15, 0.0), (0.0, 1.15), (-1.15, 0.0)]:
            hu, hv = layout.half[i] * (u, v)
            if layout.kind[i] == CYLINDER:
                hv = layout.half[i, 0] * v
            x = layout.centers[i, 0] + c * hu - s * hv
            y = layout.centers[i, 1] + s * hu + c * hv
            inside = max(abs(u), abs(v)) < 1
            assert color_at(image, view, x, y) == (color if inside else WHITE), (i, u, v)


def test_shades_follow_matplotlibs_viridis_reversed():
    """Within 4 of 255 per channel: viridis interpolated linearly between 17 points."""
    colormaps = pytest.importorskip("matplotlib").colormaps
    for height in np.linspace(0.0, 6.0, 25):
        want = np.array(colormaps["viridis_r"](min(height / 5.0, 1.0))[:3]) * 255
        assert np.abs(np.array(height_color(height, 5.0)) - want).max() <= 4


def test_frame_draws_the_uav_its_gauge_and_leaves_the_background_alone():
    view = TopDown(box_layout())
    before = view.background.copy()
    low = view.frame(np.array([[3.0, 10.0], [4.0, 10.0]]), 0.5, 0.0)
    high = view.frame(np.array([[3.0, 10.0], [4.0, 10.0]]), 4.5, 0.0)
    np.testing.assert_array_equal(view.background, before)
    assert color_at(low, view, 4.0, 9.85) == RED          # the UAV's disc, beside its heading
    gauge = slice(FRAME_PX - 10, FRAME_PX - 8)
    assert (high[:, gauge] == RED).all(axis=2).sum() > 3 * (low[:, gauge] == RED).all(axis=2).sum()


def test_rendering_imports_no_matplotlib():
    code = ("import sys\nfrom berry_edge.nav.env import UavNavEnv\n"
            "env = UavNavEnv('medium', render_mode='rgb_array')\nenv.reset(seed=1)\n"
            "env.step(12)\nprint(env.render().shape, 'matplotlib' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["(400,", "400,", "3)", "False"]
