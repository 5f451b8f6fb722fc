"""A scripted reference pilot: shortest paths on an occupancy grid, flown with the 25 actions.

It shows that a world's layouts are solvable and gives the reference flight distance and time
of a mission. The grid marks the footprints (inflated by the UAV radius and a margin) of the
obstacles the UAV cannot overfly at its cruise altitude, and a wavefront from the goal gives
every free cell its shortest 8-connected path length to the goal (A* from every cell at once,
so noisy legs can be re-planned anywhere for free). Each step the pilot tries the 25 nominal
actions, drops those whose leg would touch an obstacle at the altitudes it passes (or a wall),
and takes the one ending lowest on path length + distance from the cruise altitude + a small
cost per turn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from berry_edge import libm
from berry_edge.nav import actions
from berry_edge.nav.env import SUBSTEPS, UavNavEnv
from berry_edge.nav.world import Layout, footprint_distance

CELL_M = 0.2
MARGIN_M = 0.15
"""Clearance beyond the UAV radius the pilot keeps (covers the +-3 degree action noise)."""
CRUISE_BELOW_CEILING_M = 0.2
TURN_COST_M = 0.02
"""Score per 18 degrees of yaw: keeps the pilot from zig-zagging between grid directions."""
_NEIGHBOURS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


@dataclass(frozen=True)
class Episode:
    """One flown episode: its info at the end, its return and the visited positions."""

    info: dict
    reward: float
    steps: int
    path: np.ndarray  # (steps + 1, 3): x, y, altitude
    depth: list[np.ndarray]


class Pilot:
    """The scripted pilot of one layout (build a new one after each reset)."""

    def __init__(self, env: UavNavEnv):
        self.env = env
        layout: Layout = env.layout
        world = layout.world
        self.cruise = world.altitude_m[1] - CRUISE_BELOW_CEILING_M
        self.clearance = world.uav_radius_m + MARGIN_M
        nx, ny = (round(s / CELL_M) for s in world.size_m)
        centers = (np.stack(np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"), -1)
                   .reshape(-1, 2) + 0.5) * CELL_M
        blocked = self._unsafe(centers, np.full(len(centers), self.cruise)).reshape(nx, ny)
        self.cost = wavefront(blocked, tuple(int(g // CELL_M) for g in layout.goal))

    def act(self) -> int:
        env = self.env
        moves = [actions.nominal_angles(a) for a in range(actions.N_ACTIONS)]
        yaw = np.array([m[0] for m in moves]) + env.heading
        climb = np.array([m[1] for m in moves])
        floor, ceiling = env.world.altitude_m
        z_end = np.clip(env.altitude + actions.LEG_LENGTH_M * libm.sin(climb), floor, ceiling)
        run = actions.LEG_LENGTH_M * libm.cos(climb)
        f = np.arange(1, SUBSTEPS + 1) / SUBSTEPS
        xy = env.position + (f[None, :, None] * run[:, None, None]
                             * np.stack([libm.cos(yaw), libm.sin(yaw)], -1)[:, None, :])
        z = env.altitude + f[None, :] * (z_end - env.altitude)[:, None]
        unsafe = self._unsafe(xy.reshape(-1, 2), z.ravel()).reshape(len(moves), SUBSTEPS)
        score = (self._cost_at(xy[:, -1]) + np.abs(z_end - self.cruise)
                 + TURN_COST_M * np.abs(yaw - env.heading) / np.radians(actions.CELL_DEG))
        reached = np.hypot(*(xy - env.layout.goal).transpose(2, 0, 1)) <= env.world.goal_radius_m
        score[reached.any(axis=1)] = -1.0
        score[unsafe.any(axis=1)] = np.inf
        if np.isinf(score).all():  # boxed in: the least unsafe way toward the goal
            score = unsafe.sum(axis=1) + np.hypot(*(xy[:, -1] - env.layout.goal).T)
        return int(np.argmin(score))

    def _unsafe(self, xy: np.ndarray, z: np.ndarray) -> np.ndarray:
        layout, world = self.env.layout, self.env.world
        near = footprint_distance(xy, layout.obstacles) < self.clearance
        hit = (near & (z[:, None] < layout.heights[None, :] + MARGIN_M)).any(axis=1)
        w, h = world.size_m
        c = self.clearance
        return hit | (xy[:, 0] < c) | (xy[:, 0] > w - c) | (xy[:, 1] < c) | (xy[:, 1] > h - c)

    def _cost_at(self, xy: np.ndarray) -> np.ndarray:
        idx = np.clip((xy // CELL_M).astype(np.int64), 0, np.array(self.cost.shape) - 1)
        return self.cost[idx[:, 0], idx[:, 1]]


def wavefront(blocked: np.ndarray, goal: tuple[int, int]) -> np.ndarray:
    """Shortest 8-connected path length (metres) from every cell to `goal`; inf if cut off."""
    cost = np.full(blocked.shape, np.inf)
    cost[goal] = 0.0
    free = ~blocked
    free[goal] = True
    padded = np.full((blocked.shape[0] + 2, blocked.shape[1] + 2), np.inf)
    while True:
        padded[1:-1, 1:-1] = cost
        best = cost.copy()
        for di, dj in _NEIGHBOURS:
            step = CELL_M * math.hypot(di, dj)
            shifted = padded[1 + di: padded.shape[0] - 1 + di, 1 + dj: padded.shape[1] - 1 + dj]
            np.minimum(best, shifted + step, out=best)
        best[~free] = np.inf
        if np.array_equal(best, cost):
            return cost
        cost = best


def fly(env: UavNavEnv, seed: int, keep_depth: bool = False) -> Episode:
    """Reset `env` with `seed` and fly the episode with the scripted pilot."""
    obs, info = env.reset(seed=seed)
    pilot = Pilot(env)
    path = [(*env.position, env.altitude)]
    depth = [obs["depth"][0]] if keep_depth else []
    total, steps, done = 0.0, 0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(pilot.act())
        total += reward
        steps += 1
        done = terminated or truncated
        path.append((*env.position, env.altitude))
        if keep_depth:
            depth.append(obs["depth"][0])
    return Episode(info, total, steps, np.array(path), depth)
