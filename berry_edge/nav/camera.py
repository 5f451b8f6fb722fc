"""The forward depth camera of the 2.5D world.

A pinhole camera on the UAV, looking along its heading, pitch 0, 90 x 90 degree field of view,
10 m range, H x W = 48 x 48 pixels. Every image column shares one horizontal ray; pymunk
segment queries along it return the footprints the ray crosses with the distance where it
enters each (0 when the camera is above a footprint): all of them up to the nearest wall or
obstacle that reaches the roof of an indoor world, which hides everything behind it. Each pixel's ray then climbs or sinks
with its elevation: it stops at the first footprint whose vertical extent [0, height] it is
inside of while over the footprint (a side, or a top seen from above), at the floor, at the
roof of an indoor world, or at a wall. The pixel value is the distance along its ray divided
by the range, clipped to 1 (1 = nothing within range).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pymunk
from pymunk._chipmunk import ffi, lib

from berry_edge.nav.world import BOX, OCCLUDER, OPEN, WALL, Layout

HEIGHT = 48
WIDTH = 48
FOV_DEG = 90.0
RANGE_M = 10.0

_OCCLUDERS = ffi.new("cpShapeFilter *", tuple(pymunk.ShapeFilter(mask=OCCLUDER)))[0]
_OPEN = ffi.new("cpShapeFilter *", tuple(pymunk.ShapeFilter(mask=OPEN)))[0]
_FIRST = ffi.new("cpSegmentQueryInfo *")
_TYPES: list[int] = []
_ALPHAS: list[float] = []


@ffi.callback("void(cpShape *, cpVect, cpVect, cpFloat, void *)")
def _collect(shape, point, normal, alpha, data):  # Chipmunk's callback signature
    _TYPES.append(lib.cpShapeGetCollisionType(shape))
    _ALPHAS.append(alpha)


def cast(space: pymunk.Space, start: tuple[float, float], ends: list[tuple[float, float]]
         ) -> tuple[list[int], list[float], list[int], list[float]]:
    """The hits that can show in the image along each segment from `start` to an end.

    Per segment: the nearest OCCLUDER (pymunk's segment_query_first) and every OPEN shape in
    front of it (pymunk's segment_query), as collision types, entry alphas along the searched
    part, hits per segment and the searched fraction of each segment. These are Chipmunk's
    queries called directly, without building a Shape, two Vec2d and a SegmentQueryInfo per
    hit, which doubles the camera's cost; a test checks them against `Space.segment_query`.
    """
    _TYPES.clear()
    _ALPHAS.clear()
    counts, searched = [], []
    first, every, handle = lib.cpSpaceSegmentQueryFirst, lib.cpSpaceSegmentQuery, space._space
    x0, y0 = start
    for end in ends:
        before = len(_TYPES)
        shape = first(handle, start, end, 0.0, _OCCLUDERS, _FIRST)
        if shape == ffi.NULL:
            every(handle, start, end, 0.0, _OPEN, _collect, ffi.NULL)
            searched.append(1.0)
        else:
            a = _FIRST.alpha
            near = (x0 + a * (end[0] - x0), y0 + a * (end[1] - y0))
            every(handle, start, near, 0.0, _OPEN, _collect, ffi.NULL)
            _TYPES.append(lib.cpShapeGetCollisionType(shape))
            _ALPHAS.append(1.0)
            searched.append(a)
        counts.append(len(_TYPES) - before)
    return list(_TYPES), list(_ALPHAS), counts, searched


class DepthCamera:
    """Renders (1, HEIGHT, WIDTH) float32 depth images of one layout."""

    def __init__(self, height: int = HEIGHT, width: int = WIDTH, fov_deg: float = FOV_DEG,
                 range_m: float = RANGE_M):
        self.range_m = range_m
        half = math.tan(math.radians(fov_deg) / 2)
        u = ((np.arange(width) + 0.5) / width * 2.0 - 1.0) * half    # image x, left to right
        v = (1.0 - (np.arange(height) + 0.5) / height * 2.0) * half   # image y, top to bottom
        self.column_angles = -np.arctan(u)      # left of the heading = counter-clockwise
        horiz = np.sqrt(1.0 + u * u)            # horizontal length of the pixel ray (x = 1)
        self.tan_elevation = v[:, None] / horiz[None, :]
        self.stretch = np.sqrt(1.0 + self.tan_elevation**2)   # ray length per horizontal metre

    def render(self, space: pymunk.Space, layout: Layout, position: np.ndarray, altitude: float,
               heading: float) -> np.ndarray:
        px, py = float(position[0]), float(position[1])
        angles = heading + self.column_angles
        dx, dy = np.cos(angles), np.sin(angles)
        ends = list(zip((px + self.range_m * dx).tolist(), (py + self.range_m * dy).tolist(),
                        strict=True))
        types, alphas, counts, searched = cast(space, (px, py), ends)
        columns = np.repeat(np.arange(len(ends)), counts)
        entries = np.array(alphas) * np.repeat(np.array(searched) * self.range_m, counts)
        world = layout.world
        roof = world.ceiling_m if world.roof else math.inf
        image = np.empty((1, *self.tan_elevation.shape), dtype=np.float32)
        _render(image[0], columns, np.array(types, dtype=np.int64),
                entries, dx, dy, px, py, altitude, roof,
                layout.kind, layout.centers, layout.half, layout.angles, layout.heights,
                self.tan_elevation, self.stretch, self.range_m)
        return image


@numba.njit(cache=True)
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


@numba.njit(cache=True)
def _slab_exit(origin, direction, half):
    if abs(direction) < 1e-12:
        return math.inf
    return max((-half - origin) / direction, (half - origin) / direction)


@numba.njit(cache=True)
def _render(out, columns, types, entries, dx, dy, px, py, z, roof, kind, centers, half,
            angles, heights, tan_e, stretch, range_m):
    n_rows, n_cols = out.shape
    horizontal = np.empty((n_rows, n_cols))
    for i in range(n_rows):
        for j in range(n_cols):
            s = tan_e[i, j]
            t = (-z / s) if s < 0 else ((roof - z) / s if s > 0 else math.inf)
            horizontal[i, j] = t                          # floor or roof
    for k in range(len(columns)):
        j, t_in = columns[k], entries[k]
        if types[k] == WALL:
            height, t_out = math.inf, math.inf
        else:
            o = types[k] - 1
            height = heights[o]
            t_out = _exit_distance(kind[o], centers[o, 0], centers[o, 1], half[o, 0],
                                   half[o, 1], angles[o], px, py, dx[j], dy[j])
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
