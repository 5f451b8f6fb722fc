"""Navigation worlds: `sim/worlds/*.yaml` definitions and the seeded layouts they generate.

A world is a generator: `World.generate(rng)` draws one mission (start, heading, altitude,
goal, obstacles) from a `numpy.random.Generator`, so an episode seed gives a different but
reproducible layout. The world is 2.5D: obstacles are footprints (cylinders or rotated boxes)
standing on the floor with a height; the arena is walled; the UAV flies at an altitude it may
change between `altitude_m[0]` and `altitude_m[1]`. `Layout.space()` builds the pymunk space
the camera and the collision checks query.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pymunk

from berry_edge import libm
from berry_edge.errors import BerryError
from berry_edge.resources import resolve
from berry_edge.schema import Section, read_yaml

SCHEMA_VERSION = 1
CYLINDER, BOX = 0, 1
WALL = 0
"""pymunk collision_type of the arena walls; obstacle i has collision_type i + 1."""
WALL_CATEGORY = 0b10
"""pymunk shape category of the walls (obstacles keep the default, 0b01)."""


@dataclass(frozen=True)
class Reward:
    """Per step: progress * (metres gained toward the goal / leg length) + step; plus goal or
    collision once at the end."""

    progress: float
    step: float
    goal: float
    collision: float


@dataclass(frozen=True)
class World:
    name: str
    description: str
    size_m: tuple[float, float]
    ceiling_m: float
    roof: bool
    altitude_m: tuple[float, float]
    uav_radius_m: float
    count: int
    box_fraction: float
    radius_m: tuple[float, float]
    tall_fraction: float
    tall_height_m: float
    height_m: tuple[float, float]
    start_goal_m: tuple[float, float]
    keep_out_m: float
    wall_margin_m: float
    heading_spread_deg: float
    start_altitude_m: tuple[float, float]
    goal_radius_m: float
    max_steps: int
    reward: Reward

    @classmethod
    def load(cls, name_or_path: str | Path) -> World:
        """A bundled world ('sparse', 'medium', 'dense') or a path to a world YAML file."""
        return _parse(resolve("sim/worlds", name_or_path, ".yaml", "world"))

    def generate(self, rng: np.random.Generator) -> Layout:
        """One seeded mission: start and goal first, then obstacles clear of both."""
        start, goal = self._start_goal(rng)
        bearing = math.atan2(goal[1] - start[1], goal[0] - start[0])
        spread = math.radians(self.heading_spread_deg)
        heading = bearing + float(rng.uniform(-spread, spread))
        altitude = float(rng.uniform(*self.start_altitude_m))
        parts, found = [], 0
        while found < self.count:
            batch = self._candidates(rng, 2 * self.count + 8)
            clear = footprint_distance(np.array([start, goal]), batch).min(axis=0)
            keep = {k: v[clear >= self.keep_out_m] for k, v in batch.items()}
            parts.append(keep)
            found += len(keep["kind"])
        if not parts:  # an obstacle-free world
            parts.append(self._candidates(rng, 0))
        obstacles = {k: np.concatenate([p[k] for p in parts])[: self.count] for k in parts[0]}
        return Layout(self, np.array(start), float(heading), altitude, np.array(goal),
                      **obstacles)

    def _candidates(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """n obstacles drawn independently (before the keep-out filter)."""
        kind = np.where(rng.random(n) < self.box_fraction, BOX, CYLINDER)
        centers = rng.uniform((0.0, 0.0), self.size_m, size=(n, 2))
        half = rng.uniform(*self.radius_m, size=(n, 2))
        half[kind == CYLINDER, 1] = half[kind == CYLINDER, 0]
        angles = np.where(kind == BOX, rng.uniform(0.0, math.pi, size=n), 0.0)
        tall = rng.random(n) < self.tall_fraction
        heights = np.where(tall, self.tall_height_m, rng.uniform(*self.height_m, size=n))
        return {"kind": kind, "centers": centers, "half": half, "angles": angles,
                "heights": heights}

    def _start_goal(self, rng: np.random.Generator) -> tuple[tuple[float, float], ...]:
        m, (w, h) = self.wall_margin_m, self.size_m
        for _ in range(10_000):
            start = (float(rng.uniform(m, w - m)), float(rng.uniform(m, h - m)))
            distance = float(rng.uniform(*self.start_goal_m))
            theta = float(rng.uniform(-math.pi, math.pi))
            goal = (start[0] + distance * math.cos(theta), start[1] + distance * math.sin(theta))
            if m <= goal[0] <= w - m and m <= goal[1] <= h - m:
                return start, goal
        raise BerryError(f"world '{self.name}': no start/goal pair {self.start_goal_m} m apart "
                         f"fits in the {w:g} x {h:g} m arena with margin {m:g} m")


def footprint_distance(points: np.ndarray, obstacles: dict[str, np.ndarray]) -> np.ndarray:
    """(P, N) signed horizontal distance from each point to each footprint (< 0 inside)."""
    rel = points[:, None, :] - obstacles["centers"][None, :, :]
    cos, sin = libm.cos(obstacles["angles"]), libm.sin(obstacles["angles"])
    u = rel[..., 0] * cos + rel[..., 1] * sin
    v = -rel[..., 0] * sin + rel[..., 1] * cos
    half = obstacles["half"]
    circle = np.hypot(u, v) - half[:, 0]
    qu, qv = np.abs(u) - half[:, 0], np.abs(v) - half[:, 1]
    box = np.hypot(np.maximum(qu, 0.0), np.maximum(qv, 0.0)) + np.minimum(np.maximum(qu, qv), 0.0)
    return np.where(obstacles["kind"] == BOX, box, circle)


@dataclass
class Layout:
    """One generated mission. Obstacle i: kind (CYLINDER or BOX), center, half sizes (a
    cylinder's radius twice), rotation, height; all arrays have one row per obstacle."""

    world: World
    start: np.ndarray
    heading: float
    altitude: float
    goal: np.ndarray
    kind: np.ndarray
    centers: np.ndarray
    half: np.ndarray
    angles: np.ndarray
    heights: np.ndarray

    @property
    def obstacles(self) -> dict[str, np.ndarray]:
        return {"kind": self.kind, "centers": self.centers, "half": self.half,
                "angles": self.angles, "heights": self.heights}


class LayoutSpace:
    """The static pymunk space of one world, re-posed for each of its layouts.

    Walls have collision_type WALL and category WALL_CATEGORY, obstacle i of the loaded layout
    has collision_type i + 1. The obstacle
    shapes are kept and moved between layouts (building new pymunk shapes costs five times
    more, at every reset).
    """

    def __init__(self, world: World):
        self.space = pymunk.Space()
        w, h = world.size_m
        corners = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)]
        for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
            wall = pymunk.Segment(self.space.static_body, a, b, 0.0)
            wall.collision_type = WALL
            wall.filter = pymunk.ShapeFilter(categories=WALL_CATEGORY)
            self.space.add(wall)
        self._pools: dict[int, list[pymunk.Shape]] = {CYLINDER: [], BOX: []}

    def load(self, layout: Layout) -> pymunk.Space:
        used = {CYLINDER: 0, BOX: 0}
        for i, kind in enumerate(layout.kind.tolist()):
            pool = self._pools[kind]
            if used[kind] == len(pool):
                pool.append(self._new_shape(kind))
                self.space.add(pool[-1])
            shape = pool[used[kind]]
            used[kind] += 1
            center = (float(layout.centers[i, 0]), float(layout.centers[i, 1]))
            if kind == CYLINDER:
                shape.unsafe_set_radius(float(layout.half[i, 0]))
                shape.unsafe_set_offset(center)
            else:
                shape.unsafe_set_vertices(box_corners(center, layout.half[i], layout.angles[i]))
            shape.collision_type = i + 1
        for kind, pool in self._pools.items():
            while len(pool) > used[kind]:
                self.space.remove(pool.pop())
        self.space.reindex_static()
        return self.space

    def _new_shape(self, kind: int) -> pymunk.Shape:
        body = self.space.static_body
        if kind == CYLINDER:
            return pymunk.Circle(body, 1.0)
        return pymunk.Poly(body, box_corners((0.0, 0.0), (1.0, 1.0), 0.0))


def box_corners(center: tuple[float, float], half: np.ndarray | tuple[float, float],
                 angle: float) -> list[tuple[float, float]]:
    c, s = math.cos(angle), math.sin(angle)
    hu, hv = float(half[0]), float(half[1])
    return [(center[0] + c * x - s * y, center[1] + s * x + c * y)
            for x, y in ((-hu, -hv), (hu, -hv), (hu, hv), (-hu, hv))]


def _parse(path: Path) -> World:
    top = Section(path, read_yaml(path), "", {"schema", "name", "description", "arena",
                                              "obstacles", "mission", "reward"})
    if top.integer("schema", lo=1) != SCHEMA_VERSION:
        top.fail("schema", f"this version reads schema {SCHEMA_VERSION}")
    arena = top.section("arena", {"size_m", "ceiling_m", "roof", "altitude_m", "uav_radius_m"})
    obstacles = top.section("obstacles", {"count", "box_fraction", "radius_m", "tall_fraction",
                                          "tall_height_m", "height_m"})
    mission = top.section("mission", {"start_goal_m", "keep_out_m", "wall_margin_m",
                                      "heading_spread_deg", "start_altitude_m", "goal_radius_m",
                                      "max_steps"})
    reward = top.section("reward", {"progress", "step", "goal", "collision"})
    size = arena.interval("size_m", lo=1.0)
    ceiling = arena.number("ceiling_m", positive=True)
    altitude = arena.interval("altitude_m", lo=0.0, hi=ceiling)
    world = World(
        name=top.text("name"),
        description=top.text("description", ""),
        size_m=size,
        ceiling_m=ceiling,
        roof=arena.flag("roof"),
        altitude_m=altitude,
        uav_radius_m=arena.number("uav_radius_m", positive=True),
        count=obstacles.integer("count"),
        box_fraction=obstacles.number("box_fraction", 0.0, 1.0),
        radius_m=obstacles.interval("radius_m", lo=0.01),
        tall_fraction=obstacles.number("tall_fraction", 0.0, 1.0),
        tall_height_m=obstacles.number("tall_height_m", positive=True),
        height_m=obstacles.interval("height_m", lo=0.0),
        start_goal_m=mission.interval("start_goal_m", lo=0.0, hi=math.hypot(*size)),
        keep_out_m=mission.number("keep_out_m", lo=0.0),
        wall_margin_m=mission.number("wall_margin_m", lo=0.0, hi=min(size) / 2),
        heading_spread_deg=mission.number("heading_spread_deg", 0.0, 180.0),
        start_altitude_m=mission.interval("start_altitude_m", *altitude),
        goal_radius_m=mission.number("goal_radius_m", positive=True),
        max_steps=mission.integer("max_steps", lo=1),
        reward=Reward(*(reward.number(k) for k in ("progress", "step", "goal", "collision"))),
    )
    if world.wall_margin_m < world.uav_radius_m:
        mission.fail("mission.wall_margin_m", "must be at least arena.uav_radius_m")
    return world
