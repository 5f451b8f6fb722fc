"""The Gymnasium environment `berry_edge/UavNav-v0`: goal-seeking flight in a 2.5D world."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pymunk
from gymnasium import spaces

from berry_edge import libm
from berry_edge.errors import BerryError
from berry_edge.hw.chip import parse_vdd
from berry_edge.nav import actions
from berry_edge.nav.camera import HEIGHT, WIDTH, DepthCamera
from berry_edge.nav.flight import C3F2, Airframe, Compute, fly_leg, mission_energy
from berry_edge.nav.raster import TopDown
from berry_edge.nav.world import WALL, Layout, LayoutSpace, World

GOAL_DISTANCE_SCALE_M = 15.0
"""The goal distance in the observation is divided by this (the start-goal distance)."""
_EVERYTHING = pymunk.ShapeFilter()
SUBSTEPS = 5
"""Collision and goal checks per leg (0.08 m apart, well under the UAV's radius)."""


DEPTH_FORMATS = ("float32", "uint8")
"""`depth_format` of UavNavEnv: float32 in [0, 1] (what the shipped policies see) or uint8 in
[0, 255], the image convention of other RL libraries (Stable-Baselines3 detects it as one)."""
RENDER_FPS = 4
"""Frames per second of a recorded video, one frame per leg: about the 3-4 legs per second a
mission flies."""


def goal_bounds(world: World) -> tuple[np.ndarray, np.ndarray]:
    """The bounds of the goal vector in `world`: sin and cos in [-1, 1], the distance up to the
    arena's diagonal (start, goal and UAV stay inside the walls), the altitude in the world's
    altitude band. Computed as the observation computes its components."""
    floor, ceiling = world.altitude_m
    low = np.array([-1.0, -1.0, 0.0, floor / world.ceiling_m], dtype=np.float32)
    high = np.array([1.0, 1.0, math.hypot(*world.size_m) / GOAL_DISTANCE_SCALE_M,
                     ceiling / world.ceiling_m], dtype=np.float32)
    return low, high


def observation_space(world: World, depth_format: str = "float32") -> spaces.Dict:
    """What a UavNavEnv observes in `world`."""
    if depth_format not in DEPTH_FORMATS:
        raise BerryError(f"depth_format must be one of {', '.join(DEPTH_FORMATS)}, "
                         f"got '{depth_format}'")
    depth = (spaces.Box(0.0, 1.0, (1, HEIGHT, WIDTH), np.float32) if depth_format == "float32"
             else spaces.Box(0, 255, (1, HEIGHT, WIDTH), np.uint8))
    return spaces.Dict({"depth": depth, "goal": spaces.Box(*goal_bounds(world), dtype=np.float32)})


def nonnegative_observations() -> tuple[str, ...]:
    """Observation keys that are >= 0 in every world and depth format (their Box's lower
    bound): the depth image; the goal vector's sin and cos are signed."""
    return ("depth",)


def encode_depth(depth: np.ndarray) -> np.ndarray:
    """A float depth image in [0, 1] as uint8 codes 0..255 (steps of 1/255 of the range):
    the uint8 observation option, and how the replay buffer stores depth images."""
    return np.rint(np.clip(depth, 0.0, 1.0) * 255).astype(np.uint8)


def decode_depth(codes: np.ndarray) -> np.ndarray:
    """uint8 depth codes back to float32 in [0, 1]."""
    return codes.astype(np.float32) * np.float32(1 / 255)


class UavNavEnv(gym.Env):
    """Fly from the start to within the goal radius without touching an obstacle or a wall.

    Observation, a Dict:
      "depth": (1, 48, 48) float32 in [0, 1], the forward depth image / 10 m range
               (1 = nothing within range; see berry_edge.nav.camera); with
               `depth_format="uint8"` the same image as uint8 in [0, 255] (encode_depth);
      "goal":  (4,) float32 [sin b, cos b, goal distance / 15 m, altitude / ceiling], b the goal
               bearing relative to the heading (counter-clockwise positive); bounded by
               goal_bounds(world).
    Action, Discrete(25): yaw index a // 5 and climb index a % 5 into the offsets
      {-36, -18, 0, +18, +36} degrees, +-3 degrees uniform noise on both, then one 0.4 m leg
      (berry_edge.nav.actions). Altitude is clipped to the world's altitude band.
    Reward (the world's `reward:` block; defaults): 0.25 x metres gained toward the goal per
      0.4 m, -0.01 per step, +10 on reaching the goal, -10 on a collision.
    Terminated on goal or collision; truncated after the world's `max_steps` when
      `world_time_limit` (the default), otherwise only by a wrapper such as gym.make's
      TimeLimit.
    `reset(options={"layout": layout})` flies a given `Layout` instead of a generated one.
    Info, every step (cumulative over the episode): success (and is_success, the same, the
      key Stable-Baselines3 reads), collided, flight_distance_m, flight_time_s,
      flight_energy_J, the time and energy from the airframe's flight chain at `vdd` with the
      accelerator running `compute`'s network (berry_edge.nav.flight; the C3F2 unless given:
      its cost sets the compute power and the command latency, not the decisions flown).
      All randomness comes from `reset(seed=...)`.
    `render_mode="rgb_array"`: render() returns a top-down uint8 frame (H, W, 3) of the layout,
      the path flown, the UAV and its altitude gauge, and the goal (berry_edge.nav.raster),
      drawn with numpy (no matplotlib).

    Made directly, the env has float32 depth and the world's time limit: what the project's
    pipeline (training, evaluation, on-device learning) constructs. The registered env
    (`gym.make("berry_edge/UavNav-v0")`) defaults instead to berry_edge.REGISTERED_KWARGS:
      - `depth_format="uint8"`, chosen over a warning on float depth because a default is
        what RL libraries act on without being told: Stable-Baselines3's MultiInputPolicy
        builds its CNN only on a uint8 image space and silently builds an MLP on 2,304 raw
        pixels otherwise, and a warning cannot tell whether the policy is an image policy.
        `gym.make(..., depth_format="float32")` restores the float image;
      - `world_time_limit=False`: the episode length is gym.make's `max_episode_steps`
        (default berry_edge.MAX_EPISODE_STEPS, the bundled worlds' `max_steps`), honoured
        above the world's `max_steps` as well as below it; `max_episode_steps=-1` removes the
        limit. For a world with another `max_steps`, pass it as `max_episode_steps`.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012 (Gymnasium convention)
        "render_modes": ["rgb_array"], "render_fps": RENDER_FPS}

    def __init__(self, world: str | Path | World = "medium",
                 uav: str | Path | Airframe = "crazyflie", vdd: float | str = "nominal",
                 velocity_mode: str | None = None, depth_format: str = "float32",
                 render_mode: str | None = None, world_time_limit: bool = True,
                 compute: Compute = C3F2):
        modes = self.metadata["render_modes"]
        if not isinstance(world_time_limit, bool):
            raise BerryError(f"world_time_limit must be True or False, got {world_time_limit!r}")
        if render_mode is not None and render_mode not in modes:
            raise BerryError(f"render_mode must be None or {' or '.join(modes)}, "
                             f"got '{render_mode}'")
        self.render_mode = render_mode
        self.world = world if isinstance(world, World) else World.load(world)
        self.airframe = uav if isinstance(uav, Airframe) else Airframe.load(uav)
        self.vdd_rel = parse_vdd(vdd)
        self.chain = self.airframe.chain(self.vdd_rel, velocity_mode, compute)
        self.camera = DepthCamera()
        self._space = LayoutSpace(self.world)
        self.observation_space = observation_space(self.world, depth_format)
        self.depth_format = depth_format
        self.world_time_limit = world_time_limit
        self.action_space = spaces.Discrete(actions.N_ACTIONS)
        self.layout: Layout | None = None
        self._top: TopDown | None = None

    # -- Gymnasium API ------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        given = (options or {}).get("layout")
        self.layout = given if given is not None else self.world.generate(self.np_random)
        self.space = self._space.load(self.layout)
        self.position = self.layout.start.copy()
        self.altitude = self.layout.altitude
        self.heading = self.layout.heading
        self._direction = np.array([math.cos(self.heading), math.sin(self.heading), 0.0])
        self._speed = 0.0
        self.steps = 0
        self.success = self.collided = False
        self.flight_distance_m = self.flight_time_s = 0.0
        self._path = [self.position]
        return self._observation(), self._info()

    def step(self, action: int) -> tuple[dict[str, np.ndarray], float, bool, bool,
                                         dict[str, Any]]:
        if self.layout is None:
            raise RuntimeError("call reset() before step()")
        yaw, climb = actions.noisy_angles(int(action), self.np_random)
        self.heading = math.remainder(self.heading + yaw, math.tau)
        ahead = np.array([math.cos(self.heading), math.sin(self.heading)])
        floor, ceiling = self.world.altitude_m
        rise = min(max(self.altitude + actions.LEG_LENGTH_M * math.sin(climb), floor),
                   ceiling) - self.altitude
        run = actions.LEG_LENGTH_M * math.cos(climb)
        before = self._goal_distance()
        start, z0 = self.position, self.altitude
        for k in range(1, SUBSTEPS + 1):
            f = k / SUBSTEPS
            self.position = start + f * run * ahead
            self.altitude = z0 + f * rise
            self.collided = self._collides()
            self.success = not self.collided and self._goal_distance() <= self.world.goal_radius_m
            if self.collided or self.success:
                break
        self._fly(f * run, f * rise)
        self._path.append(self.position)
        self.steps += 1
        r = self.world.reward
        reward = r.progress * (before - self._goal_distance()) / actions.LEG_LENGTH_M + r.step
        reward += r.goal * self.success + r.collision * self.collided
        terminated = self.success or self.collided
        truncated = (self.world_time_limit and not terminated
                     and self.steps >= self.world.max_steps)
        return self._observation(), float(reward), terminated, truncated, self._info()

    def render(self) -> np.ndarray | None:
        if self.render_mode is None or self.layout is None:
            return None
        if self._top is None or self._top.layout is not self.layout:
            self._top = TopDown(self.layout)          # the layout's background, once
        return self._top.frame(np.array(self._path), self.altitude, self.heading)

    # -- internals ----------------------------------------------------------------------------
    def _fly(self, run: float, rise: float) -> None:
        """Account the leg just flown: its length, and its time from the flight chain."""
        length = math.hypot(run, rise)
        if length == 0.0:
            return
        direction = np.array([run * math.cos(self.heading), run * math.sin(self.heading),
                              rise]) / length
        turn = math.acos(min(max(libm.dot3(direction, self._direction), -1.0), 1.0))
        dt, self._speed = fly_leg(self.chain, self._speed, turn, length)
        self._direction = direction
        self.flight_distance_m += length
        self.flight_time_s += dt

    def _collides(self) -> bool:
        """Whether the UAV, a disc of the world's radius at its altitude, touches a wall or the
        footprint of an obstacle taller than its altitude."""
        hits = self.space.point_query(tuple(self.position), self.world.uav_radius_m,
                                      _EVERYTHING)
        for hit in hits:
            kind = hit.shape.collision_type
            if kind == WALL or self.altitude < self.layout.heights[kind - 1]:
                return True
        return False

    def _goal_distance(self) -> float:
        return float(math.dist(self.position, self.layout.goal))

    def _observation(self) -> dict[str, np.ndarray]:
        dx, dy = self.layout.goal - self.position
        bearing = math.atan2(dy, dx) - self.heading
        goal = np.array([math.sin(bearing), math.cos(bearing),
                         math.hypot(dx, dy) / GOAL_DISTANCE_SCALE_M,
                         self.altitude / self.world.ceiling_m], dtype=np.float32)
        depth = self.camera.render(self.space, self.layout, self.position, self.altitude,
                                   self.heading)
        if self.depth_format == "uint8":
            depth = encode_depth(depth)
        return {"depth": depth, "goal": goal}

    def _info(self) -> dict[str, Any]:
        return {"success": self.success, "is_success": self.success, "collided": self.collided,
                "flight_distance_m": self.flight_distance_m, "flight_time_s": self.flight_time_s,
                "flight_energy_J": mission_energy(self.chain, self.flight_time_s)}

