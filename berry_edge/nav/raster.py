"""The env's rgb_array frames, drawn straight into a numpy array (no matplotlib per frame).

A `TopDown` is made once per layout: it rasterizes the arena, the obstacles shaded by height,
the goal radius, the start and the goal into a background image. Each `frame()` copies the
background and draws the path flown, the UAV (its disc and heading) and an altitude gauge on
the right-hand edge.
"""

from __future__ import annotations

import math

import numpy as np

from berry_edge.nav.world import CYLINDER, Layout

FRAME_PX = 400
"""Side of a frame in pixels."""
GAUGE_PX = 18
"""Width of the altitude gauge strip at the right-hand edge."""
MARGIN_M = 0.5
"""World margin drawn around the arena's walls."""
VIRIDIS = np.array([
    [0.267004, 0.004874, 0.329415], [0.282327, 0.094955, 0.417331],
    [0.278826, 0.17549, 0.483397], [0.258965, 0.251537, 0.524736],
    [0.229739, 0.322361, 0.545706], [0.19943, 0.387607, 0.554642],
    [0.172719, 0.448791, 0.557885], [0.149039, 0.508051, 0.55725],
    [0.127568, 0.566949, 0.550556], [0.120638, 0.625828, 0.533488],
    [0.157851, 0.683765, 0.501686], [0.24607, 0.73891, 0.452024],
    [0.369214, 0.788888, 0.382914], [0.515992, 0.831158, 0.294279],
    [0.678489, 0.863742, 0.189503], [0.845561, 0.887322, 0.099702],
    [0.993248, 0.906157, 0.143936]])
"""matplotlib's viridis at 17 evenly spaced points (interpolated linearly between them)."""

WHITE, BLACK, GRAY = (255, 255, 255), (0, 0, 0), (200, 200, 200)
RED, BLUE, GREEN = (214, 39, 40), (31, 119, 180), (44, 160, 44)   # matplotlib's tab: colours


def height_color(height: float, ceiling: float) -> tuple[int, int, int]:
    """An obstacle's shade: viridis reversed over [0, ceiling] (dark = tall), clipped."""
    t = 1.0 - min(max(height / ceiling, 0.0), 1.0)
    rgb = [np.interp(t, np.linspace(0.0, 1.0, len(VIRIDIS)), VIRIDIS[:, k]) for k in range(3)]
    return tuple(round(255 * float(c)) for c in rgb)


class TopDown:
    """The top-down view of one layout: world coordinates to pixels, and its frames."""

    def __init__(self, layout: Layout):
        self.layout = layout
        world = layout.world
        width, height = world.size_m
        self.scale = min((FRAME_PX - GAUGE_PX) / (width + 2 * MARGIN_M),
                         FRAME_PX / (height + 2 * MARGIN_M))          # pixels per metre
        self.x0 = -MARGIN_M
        self.y_top = height + MARGIN_M
        self.background = self._background()

    def pixel(self, x: float | np.ndarray, y: float | np.ndarray
              ) -> tuple[float | np.ndarray, float | np.ndarray]:
        """World (x, y) in metres to (column, row) in pixels (fractional)."""
        return (x - self.x0) * self.scale, (self.y_top - y) * self.scale

    def frame(self, path: np.ndarray, altitude: float, heading: float) -> np.ndarray:
        """An (FRAME_PX, FRAME_PX, 3) uint8 frame: the background, the path (an (n, 2+) array
        of positions), the UAV at its last point heading `heading`, and the altitude gauge."""
        image = self.background.copy()
        world = self.layout.world
        col, row = self.pixel(path[:, 0], path[:, 1])
        _polyline(image, col, row, RED, 1.2)
        x, y = float(path[-1, 0]), float(path[-1, 1])
        radius = world.uav_radius_m
        cx, cy = self.pixel(x, y)
        _disc(image, cx, cy, max(radius * self.scale, 2.5), RED)
        hx, hy = self.pixel(x + 3 * radius * math.cos(heading), y + 3 * radius * math.sin(heading))
        _polyline(image, np.array([cx, hx]), np.array([cy, hy]), BLACK, 1.2)
        self._gauge(image, altitude)
        return image

    # -- internals ----------------------------------------------------------------------------
    def _background(self) -> np.ndarray:
        layout, world = self.layout, self.layout.world
        image = np.full((FRAME_PX, FRAME_PX, 3), WHITE, dtype=np.uint8)
        for i in range(len(layout.kind)):
            color = height_color(float(layout.heights[i]), world.ceiling_m)
            cx, cy = self.pixel(float(layout.centers[i, 0]), float(layout.centers[i, 1]))
            half = layout.half[i] * self.scale
            if layout.kind[i] == CYLINDER:
                _disc(image, cx, cy, float(half[0]), color)
            else:      # the box's angle is counter-clockwise in the world, clockwise in rows
                _box(image, cx, cy, float(half[0]), float(half[1]), -float(layout.angles[i]),
                     color)
        width, height = world.size_m
        left, top = self.pixel(0.0, height)
        right, bottom = self.pixel(width, 0.0)
        corners = [(left, top), (right, top), (right, bottom), (left, bottom), (left, top)]
        _polyline(image, np.array([c for c, _ in corners]), np.array([r for _, r in corners]),
                  BLACK, 1.5)
        gx, gy = self.pixel(float(layout.goal[0]), float(layout.goal[1]))
        _ring(image, gx, gy, world.goal_radius_m * self.scale, GREEN, dashes=16)
        _disc(image, gx, gy, 6.0, GREEN)
        sx, sy = self.pixel(float(layout.start[0]), float(layout.start[1]))
        _disc(image, sx, sy, 5.0, BLUE)
        return image

    def _gauge(self, image: np.ndarray, altitude: float) -> None:
        """A bar from the floor (bottom) to the ceiling (top), filled up to `altitude`, with
        the world's altitude band ticked."""
        world = self.layout.world
        left, right = FRAME_PX - GAUGE_PX + 4, FRAME_PX - 4
        top, bottom = 8, FRAME_PX - 8

        def row(z: float) -> int:
            return round(bottom - (bottom - top) * min(max(z / world.ceiling_m, 0.0), 1.0))

        image[top:bottom + 1, left:right + 1] = GRAY
        image[row(altitude):bottom + 1, left:right + 1] = RED
        for z in world.altitude_m:
            image[row(z), left - 3:right + 4] = BLACK


def _window(image: np.ndarray, cx: float, cy: float, reach: float
            ) -> tuple[slice, slice, np.ndarray, np.ndarray]:
    """The pixel window within `reach` of (cx, cy), clipped to the image, and the offsets of
    its pixel centres from (cx, cy) (rows as a column vector, columns as a row vector)."""
    rows, cols = image.shape[:2]
    r0, r1 = max(int(cy - reach), 0), min(int(cy + reach) + 2, rows)
    c0, c1 = max(int(cx - reach), 0), min(int(cx + reach) + 2, cols)
    dy = (np.arange(r0, r1) + 0.5 - cy)[:, None]
    dx = (np.arange(c0, c1) + 0.5 - cx)[None, :]
    return slice(r0, r1), slice(c0, c1), dx, dy


def _disc(image: np.ndarray, cx: float, cy: float, radius: float, color) -> None:
    rs, cs, dx, dy = _window(image, cx, cy, radius)
    image[rs, cs][dx * dx + dy * dy <= radius * radius] = color


def _box(image: np.ndarray, cx: float, cy: float, hu: float, hv: float, angle: float,
         color) -> None:
    """A box of half-sides (hu, hv) in pixels rotated by `angle` (radians, in pixel axes)."""
    rs, cs, dx, dy = _window(image, cx, cy, math.hypot(hu, hv))
    c, s = math.cos(angle), math.sin(angle)
    u, v = c * dx + s * dy, -s * dx + c * dy
    image[rs, cs][(np.abs(u) <= hu) & (np.abs(v) <= hv)] = color


def _ring(image: np.ndarray, cx: float, cy: float, radius: float, color, dashes: int) -> None:
    """A dashed circle 1.5 pixels wide: `dashes` dashes and as many gaps."""
    rs, cs, dx, dy = _window(image, cx, cy, radius + 1.0)
    on_ring = np.abs(np.hypot(dx, dy) - radius) <= 0.75
    dash = np.floor((np.arctan2(dy, dx) + math.pi) * dashes / math.pi).astype(int) % 2 == 0
    image[rs, cs][on_ring & dash] = color


def _polyline(image: np.ndarray, cols: np.ndarray, rows: np.ndarray, color,
              half_width: float) -> None:
    """Segments through the points (cols[k], rows[k]), `half_width` pixels either side."""
    if len(cols) < 2:
        return
    lengths = np.hypot(np.diff(cols), np.diff(rows))
    samples = [np.linspace(0.0, 1.0, max(int(n * 2), 1) + 1) for n in lengths]
    points_c = np.concatenate([c0 + (c1 - c0) * t
                               for c0, c1, t in zip(cols[:-1], cols[1:], samples, strict=True)])
    points_r = np.concatenate([r0 + (r1 - r0) * t
                               for r0, r1, t in zip(rows[:-1], rows[1:], samples, strict=True)])
    reach = math.ceil(half_width)
    offsets = [(a, b) for a in range(-reach, reach + 1) for b in range(-reach, reach + 1)
               if a * a + b * b <= half_width * half_width + 0.5]
    height, width = image.shape[:2]
    for a, b in offsets:
        r = np.floor(points_r).astype(int) + a
        c = np.floor(points_c).astype(int) + b
        keep = (r >= 0) & (r < height) & (c >= 0) & (c < width)
        image[r[keep], c[keep]] = color
