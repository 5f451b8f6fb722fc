"""The depth camera against hand-computed depths, and its fast pymunk query against pymunk's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from berry_edge.nav.camera import OBSTACLES, RANGE_M, DepthCamera, _cast
from berry_edge.nav.world import BOX, CYLINDER, Layout, LayoutSpace, World

CAM = DepthCamera()


def layout(world: str, obstacles: list[tuple[int, float, float, float, float, float]],
           ) -> Layout:
    """A hand-built layout: obstacles as (kind, x, y, half_u, half_v, height), no rotation."""
    table = np.array(obstacles, dtype=float).reshape(-1, 6)
    return Layout(World.load(world), np.array([2.0, 10.0]), 0.0, 2.0, np.array([17.0, 10.0]),
                  kind=table[:, 0].astype(np.int64), centers=table[:, 1:3], half=table[:, 3:5],
                  angles=np.zeros(len(table)), heights=table[:, 5])


def render(lay: Layout, x: float, y: float, z: float, heading: float) -> np.ndarray:
    space = LayoutSpace(lay.world).load(lay)
    image = CAM.render(space, lay, np.array([x, y]), z, heading)
    assert image.shape == (1, 48, 48) and image.dtype == np.float32
    return image[0]


def pixel_depth(i: int, j: int, horizontal: float) -> float:
    """Ray length / range of pixel (i, j) for a hit `horizontal` metres away."""
    return min(horizontal * math.sqrt(1 + CAM.tan_elevation[i, j] ** 2) / RANGE_M, 1.0)


def row_with(j: int, lo: float, hi: float) -> int:
    """A row of column j whose elevation tangent lies in (lo, hi)."""
    rows = np.flatnonzero((CAM.tan_elevation[:, j] > lo) & (CAM.tan_elevation[:, j] < hi))
    assert rows.size, (lo, hi)
    return int(rows[rows.size // 2])


def test_geometry_of_the_pinhole():
    half = math.tan(math.radians(45))
    u = (47.5 / 48 * 2 - 1) * half
    assert CAM.column_angles[0] == pytest.approx(math.atan(u))      # left edge, CCW positive
    assert CAM.column_angles[-1] == pytest.approx(-math.atan(u))
    assert CAM.tan_elevation[0, 0] == pytest.approx(u / math.sqrt(1 + u * u))  # top row, up


def test_floor_and_roof_in_an_empty_hall():
    z = 2.0
    indoor = render(layout("medium", []), 5.0, 10.0, z, 0.0)
    outdoor = render(layout("sparse", []), 5.0, 10.0, z, 0.0)
    t = CAM.tan_elevation
    assert indoor[47, 0] == pytest.approx(pixel_depth(47, 0, z / -t[47, 0]), rel=1e-5)
    assert indoor[0, 0] == pytest.approx(pixel_depth(0, 0, (5.0 - z) / t[0, 0]), rel=1e-5)
    assert outdoor[0, 0] == 1.0                    # open sky, the wall is 14 m away
    assert outdoor[47, 0] == indoor[47, 0]
    # the wall at x = 20 is 15 m ahead: beyond range for level rows
    assert indoor[23, 24] == 1.0


def test_tall_cylinder_ahead():
    img = render(layout("sparse", [(CYLINDER, 8.0, 10.0, 0.5, 0.5, 6.0)]), 5.0, 10.0, 2.0, 0.0)
    for j in (23, 24):
        phi = CAM.column_angles[j]
        d, r = 3.0, 0.5
        t = d * math.cos(phi) - math.sqrt(r * r - (d * math.sin(phi)) ** 2)
        for i in (10, 23, 24, 30):
            assert img[i, j] == pytest.approx(pixel_depth(i, j, t), rel=1e-5)
    # it is 0.5 m wide at 3 m: columns far off-axis miss it
    assert img[23, 0] == 1.0


def test_short_obstacle_side_top_and_over():
    lay = layout("sparse", [(CYLINDER, 8.0, 10.0, 0.5, 0.5, 1.0)])
    z, j = 2.0, 24
    img = render(lay, 5.0, 10.0, z, 0.0)
    phi = CAM.column_angles[j]
    t_in = 3.0 * math.cos(phi) - math.sqrt(0.25 - (3.0 * math.sin(phi)) ** 2)
    t_out = 3.0 * math.cos(phi) + math.sqrt(0.25 - (3.0 * math.sin(phi)) ** 2)
    # steep enough to meet its side (altitude at t_in within [0, 1], floor farther)
    side = row_with(j, -z / t_in + 0.02, -(z - 1.0) / t_in - 0.02)
    assert img[side, j] == pytest.approx(pixel_depth(side, j, t_in), rel=1e-5)
    # passes over the rim but comes down onto its top before leaving the footprint
    top = row_with(j, -(z - 1.0) / t_in + 0.01, -(z - 1.0) / t_out - 0.01)
    tan_e = CAM.tan_elevation[top, j]
    assert img[top, j] == pytest.approx(pixel_depth(top, j, (z - 1.0) / -tan_e), rel=1e-5)
    # level rows fly over it: nothing within range
    assert img[23, j] == 1.0 and img[24, j] == 1.0


def test_camera_above_a_footprint_sees_its_top():
    lay = layout("sparse", [(CYLINDER, 8.0, 10.0, 1.0, 1.0, 1.0)])
    img = render(lay, 8.0, 10.0, 1.5, 0.0)
    i, j = 47, 24
    assert img[i, j] == pytest.approx(pixel_depth(i, j, 0.5 / -CAM.tan_elevation[i, j]),
                                      rel=1e-5)


def test_box_face_and_walls():
    lay = layout("sparse", [(BOX, 8.0, 10.0, 0.5, 1.0, 6.0)])
    img = render(lay, 5.0, 10.0, 2.0, 0.0)
    for j in (20, 24, 27):   # columns within the box's 1 m half-width at 2.5 m
        t = 2.5  # horizontal distance along the heading to the face x = 7.5 ...
        along = t / math.cos(CAM.column_angles[j])  # ... along the column's ray
        assert img[23, j] == pytest.approx(pixel_depth(23, j, along), rel=1e-5)
    # facing the wall x = 0 from 3 m away
    img = render(layout("sparse", []), 3.0, 10.0, 2.0, math.pi)
    assert img[23, 24] == pytest.approx(pixel_depth(23, 24, 3.0 / math.cos(
        CAM.column_angles[24])), rel=1e-5)


@pytest.mark.parametrize("name", ["sparse", "dense"])
def test_fast_query_matches_pymunk_segment_query(name):
    world = World.load(name)
    lay = world.generate(np.random.default_rng(7))
    space = LayoutSpace(world).load(lay)
    start = (float(lay.start[0]), float(lay.start[1]))
    ends = [(start[0] + 10 * math.cos(a), start[1] + 10 * math.sin(a))
            for a in np.linspace(0, 2 * math.pi, 48, endpoint=False)]
    types, alphas, counts = _cast(space, start, ends)
    assert sum(counts) == len(types) > len(lay.kind)
    offset = 0
    for end, n in zip(ends, counts, strict=True):
        ours = sorted(zip(types[offset:offset + n], alphas[offset:offset + n], strict=True))
        hits = space.segment_query(start, end, 0.0, OBSTACLES)
        theirs = sorted((h.shape.collision_type, h.alpha) for h in hits)
        assert ours == theirs
        offset += n
