"""The forward depth camera of the 2.5D world.

A pinhole camera on the UAV, looking along its heading, pitch 0, 90 x 90 degree field of view,
10 m range, H x W = 48 x 48 pixels. Every image column shares one horizontal ray; a pymunk
segment query along it returns all footprints the ray crosses with the distance where it
enters each (0 when the camera is above a footprint). The walls, the sides of the arena's box,
are left out of that query (a category filter) and met where the ray leaves the box. Each
pixel's ray then climbs or sinks with its elevation: it stops at the first footprint whose
vertical extent [0, height] it is inside of while over the footprint (a side, or a top seen
from above), at the floor, at the roof of an indoor world, or at a wall. The pixel value is the
distance along its ray divided by the range, clipped to 1 (1 = nothing within range).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pymunk
from pymunk._chipmunk import ffi, lib

from berry_edge import libm
from berry_edge.nav.world import BOX, WALL_CATEGORY, Layout

HEIGHT = 48
WIDTH = 48
FOV_DEG = 90.0
RANGE_M = 10.0

OBSTACLES = pymunk.ShapeFilter(mask=pymunk.ShapeFilter.ALL_MASKS() ^ WALL_CATEGORY)
_OBSTACLES = ffi.new("cpShapeFilter *", tuple(OBSTACLES))[0]
_TYPES: list[int] = []
_ALPHAS: list[float] = []
_RAISED: list[BaseException] = []


def _keep_exception(kind, value, traceback):
    """cffi would print an exception raised inside the callback ("Exception ignored from cffi
    callback") and drop it, a Ctrl-C among them: keep it for `_cast` to raise."""
    _RAISED.append(value)


@ffi.callback("void(cpShape *, cpVect, cpVect, cpFloat, void *)", onerror=_keep_exception)
def _collect(shape, point, normal, alpha, data):  # Chipmunk's callback signature
    _TYPES.append(lib.cpShapeGetCollisionType(shape))
    _ALPHAS.append(alpha)


def _cast(space: pymunk.Space, start: tuple[float, float], ends: list[tuple[float, float]]
          ) -> tuple[list[int], list[float], list[int]]:
    """Segment queries from `start` to each end: (collision types, entry alphas, hits per end).

    The same Chipmunk query as `pymunk.Space.segment_query(start, end, 0, OBSTACLES)`, without
    building a Shape, two Vec2d and a SegmentQueryInfo per hit, which doubles the camera's
    cost; a test checks that the two agree.
    """
    _TYPES.clear()
    _ALPHAS.clear()
    counts = []
    query, handle = lib.cpSpaceSegmentQuery, space._space
    for end in ends:
        before = len(_TYPES)
        query(handle, start, end, 0.0, _OBSTACLES, _collect, ffi.NULL)
        counts.append(len(_TYPES) - before)
        if _RAISED:
            raised = _RAISED.pop()
            _RAISED.clear()
            raise raised
    return list(_TYPES), list(_ALPHAS), counts


class DepthCamera:
    """Renders (1, HEIGHT, WIDTH) float32 depth images of one layout."""

    def __init__(self, height: int = HEIGHT, width: int = WIDTH, fov_deg: float = FOV_DEG,
                 range_m: float = RANGE_M):
        self.range_m = range_m
        half = math.tan(math.radians(fov_deg) / 2)
        u = ((np.arange(width) + 0.5) / width * 2.0 - 1.0) * half    # image x, left to right
        v = (1.0 - (np.arange(height) + 0.5) / height * 2.0) * half   # image y, top to bottom
        self.column_angles = -libm.arctan(u)      # left of the heading = counter-clockwise
        horiz = np.sqrt(1.0 + u * u)            # horizontal length of the pixel ray (x = 1)
        self.tan_elevation = v[:, None] / horiz[None, :]
        self.stretch = np.sqrt(1.0 + self.tan_elevation**2)   # ray length per horizontal metre

    def render(self, space: pymunk.Space, layout: Layout, position: np.ndarray, altitude: float,
               heading: float) -> np.ndarray:
        px, py = float(position[0]), float(position[1])
        angles = heading + self.column_angles
        dx, dy = libm.cos(angles), libm.sin(angles)
        ends = list(zip((px + self.range_m * dx).tolist(), (py + self.range_m * dy).tolist(),
                        strict=True))
        types, alphas, counts = _cast(space, (px, py), ends)
        columns = np.repeat(np.arange(len(ends)), counts)
        world = layout.world
        roof = world.ceiling_m if world.roof else math.inf
        image = np.empty((1, *self.tan_elevation.shape), dtype=np.float32)
        _render(image[0], columns, np.array(types, dtype=np.int64),
                np.array(alphas) * self.range_m, dx, dy, px, py, altitude, roof, *world.size_m,
                layout.kind, layout.centers, layout.half, layout.angles, layout.heights,
                self.tan_elevation, self.stretch, self.range_m)
        return image


@numba.njit(cache=True, nogil=True)
def _exit_distance(kind, cx, cy, hu, hv, angle, px, py, dx, dy):
    """Distance along the ray (p, d) where it leaves footprint (kind, center, half, angle)."""
    rx, ry = cx - px, cy - py
    if kind != BOX:
        along = rx * dx + ry * dy
        perp2 = max(hu * hu - (rx * rx + ry * ry - along * along), 0.0)
        return along + math.sqrt(perp2)
    c, s = math.cos(angle), math.sin(angle)
    # ray origin and direction in the box frame
    ox, oy = -(rx * c + ry * s), -(-rx * s + ry * c)
    ux, uy = dx * c + dy * s, -dx * s + dy * c
    return min(_slab_exit(ox, ux, hu), _slab_exit(oy, uy, hv))


@numba.njit(cache=True, nogil=True)
def _slab_exit(origin, direction, half):
    if abs(direction) < 1e-12:
        return math.inf
    return max((-half - origin) / direction, (half - origin) / direction)


@numba.njit(cache=True, nogil=True)
def _render(out, columns, types, entries, dx, dy, px, py, z, roof, size_x, size_y, kind,
            centers, half, angles, heights, tan_e, stretch, range_m):
    n_rows, n_cols = out.shape
    horizontal = np.empty((n_rows, n_cols))
    for j in range(n_cols):
        wall = min(_slab_exit(px - 0.5 * size_x, dx[j], 0.5 * size_x),
                   _slab_exit(py - 0.5 * size_y, dy[j], 0.5 * size_y))
        for i in range(n_rows):
            s = tan_e[i, j]
            t = (-z / s) if s < 0 else ((roof - z) / s if s > 0 else math.inf)
            horizontal[i, j] = min(t, wall)               # floor or roof, or a wall
    for k in range(len(columns)):
        j, t_in, o = columns[k], entries[k], types[k] - 1
        height = heights[o]
        t_out = _exit_distance(kind[o], centers[o, 0], centers[o, 1], half[o, 0], half[o, 1],
                               angles[o], px, py, dx[j], dy[j])
        for i in range(n_rows):
            s = tan_e[i, j]
            # the ray is inside [0, height] for t in [lo, hi]
            if s < 0:
                lo, hi = (z - height) / -s, z / -s
            elif s > 0:
                lo, hi = -math.inf, (height - z) / s
            else:
                lo, hi = (-math.inf, math.inf) if z <= height else (math.inf, -math.inf)
            t = max(t_in, lo)
            if t <= min(t_out, hi) and t < horizontal[i, j]:
                horizontal[i, j] = t
    for i in range(n_rows):
        for j in range(n_cols):
            out[i, j] = min(horizontal[i, j] * stretch[i, j] / range_m, 1.0)
