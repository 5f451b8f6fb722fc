"""The Gymnasium environment: API conformance, determinism, collisions, goal, time limit."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import assert_names_the_field
from gymnasium.utils.env_checker import check_env

import berry_edge.nav
from berry_edge.errors import BerryError
from berry_edge.nav.env import UavNavEnv
from berry_edge.nav.flight import mission_energy
from berry_edge.nav.world import CYLINDER, Layout, World

STRAIGHT = 12          # yaw index 2 (0 deg), climb index 2 (level)
CLIMB = 14             # yaw 0, climb +36 deg
END_KEYS = {"success", "collided", "flight_distance_m", "flight_time_s", "flight_energy_J"}


def hand_layout(world: World, obstacles=(), goal=(17.0, 10.0), altitude=2.0) -> Layout:
    """Start at (3, 10) heading +x; obstacles as (x, y, radius, height) cylinders."""
    table = np.array(obstacles, dtype=float).reshape(-1, 4)
    return Layout(world, np.array([3.0, 10.0]), 0.0, altitude, np.array(goal, dtype=float),
                  kind=np.full(len(table), CYLINDER), centers=table[:, :2],
                  half=table[:, [2, 2]], angles=np.zeros(len(table)), heights=table[:, 3])


def fly_straight(env: UavNavEnv, layout: Layout, action: int = STRAIGHT, seed: int = 0):
    env.reset(seed=seed, options={"layout": layout})
    rewards = []
    while True:
        _, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        if terminated or truncated:
            return rewards, terminated, truncated, info


@pytest.mark.filterwarnings("error")
def test_check_env_and_registration():
    check_env(UavNavEnv("sparse"), skip_render_check=True)
    env = gym.make(berry_edge.nav.ENV_ID, world="dense", uav="tello", vdd=0.77)
    assert env.unwrapped.chain.uav == "tello" and env.unwrapped.vdd_rel == 0.77
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert env.action_space.n == 25


def test_same_seed_same_rollout_bit_for_bit():
    def rollout(seed):
        env, actions = UavNavEnv("medium"), np.random.default_rng(99).integers(0, 25, 60)
        obs, _ = env.reset(seed=seed)
        trace = [obs["depth"].tobytes() + obs["goal"].tobytes()]
        for a in actions:
            obs, reward, terminated, truncated, info = env.step(int(a))
            trace.append(obs["depth"].tobytes() + obs["goal"].tobytes()
                         + np.float64([reward, info["flight_energy_J"]]).tobytes())
            if terminated or truncated:
                obs, _ = env.reset()
                trace.append(obs["goal"].tobytes())
        return trace

    assert rollout(5) == rollout(5)
    assert rollout(5) != rollout(6)


def test_layouts_follow_the_recipe():
    world = World.load("medium")
    distances = []
    for seed in range(30):
        env = UavNavEnv(world)
        env.reset(seed=seed)
        lay = env.layout
        distances.append(math.dist(lay.start, lay.goal))
        assert len(lay.kind) == 25
        assert (np.hypot(*(lay.centers - lay.start).T) - lay.half[:, 0]).min() >= 1.5
        assert (np.hypot(*(lay.centers - lay.goal).T) - lay.half[:, 0]).min() >= 1.5
        bearing = math.atan2(*(lay.goal - lay.start)[::-1])
        assert abs(math.remainder(lay.heading - bearing, math.tau)) <= math.radians(45)
        assert 1.0 <= lay.altitude <= 2.0
        assert ((lay.half[:, 0] >= 0.4) & (lay.half[:, 0] <= 1.0)).all()
    assert np.mean(distances) == pytest.approx(15.0)


def test_collision_with_a_tall_obstacle_ends_the_episode():
    env = UavNavEnv("sparse")
    rewards, terminated, truncated, info = fly_straight(
        env, hand_layout(env.world, [(5.0, 10.0, 0.5, 6.0)]))
    assert terminated and not truncated
    assert info["collided"] and not info["success"]
    assert len(rewards) == 4                 # touches at 4.25 m, within the 4th leg
    assert rewards[-1] < -9.0
    # stopped where it touched (x = 4.25), at the first 0.08 m substep past it
    assert 1.25 <= info["flight_distance_m"] <= 1.33


def test_overflies_a_short_obstacle_and_hits_it_when_low():
    env = UavNavEnv("sparse")
    obstacle = [(5.0, 10.0, 0.5, 1.5)]
    *_, info = fly_straight(env, hand_layout(env.world, obstacle, goal=(8.0, 10.0)))
    assert info["success"] and not info["collided"]
    *_, info = fly_straight(env, hand_layout(env.world, obstacle, goal=(8.0, 10.0),
                                             altitude=1.0))
    assert info["collided"]


def test_reaching_the_goal():
    env = UavNavEnv("sparse")
    rewards, terminated, _, info = fly_straight(env, hand_layout(env.world, goal=(6.3, 10.0)))
    assert terminated and info["success"] and not info["collided"]
    # within 1 m after 2.3 m: at the first 0.08 m substep past it, in the 6th leg
    assert len(rewards) == 6 and rewards[-1] > 10.0
    assert info["flight_distance_m"] == pytest.approx(2.32)
    assert sum(rewards) == pytest.approx(0.25 * 2.32 / 0.4 - 0.06 + 10.0, abs=0.01)


def test_time_limit_truncates_and_walls_collide():
    world = dataclasses.replace(World.load("sparse"), max_steps=3)
    env = UavNavEnv(world)
    _, terminated, truncated, info = fly_straight(env, hand_layout(world))
    assert truncated and not terminated and set(info) >= END_KEYS
    env = UavNavEnv("sparse")  # heading at the wall 3 m behind the start
    lay = dataclasses.replace(hand_layout(env.world), heading=math.pi)
    rewards, terminated, _, info = fly_straight(env, lay)
    assert terminated and info["collided"] and len(rewards) == 7


def test_altitude_stays_in_its_band():
    env = UavNavEnv("medium")
    env.reset(seed=0, options={"layout": hand_layout(env.world)})
    for _ in range(20):
        env.step(CLIMB if env.steps < 15 else 10)   # climb, then dive (yaw 0, climb -36)
        assert 0.3 <= env.altitude <= 4.7
        assert 0.0 <= env._observation()["goal"][3] <= 1.0


def test_flight_time_and_energy_come_from_the_chain_at_vdd():
    low, nominal = UavNavEnv("medium", vdd=0.77), UavNavEnv("medium", vdd="nominal")
    ends = []
    for env in (low, nominal):
        env.reset(seed=3)
        for a in [12, 7, 12, 17, 12, 11, 12, 13]:
            *_, info = env.step(a)
        assert info["flight_energy_J"] == pytest.approx(
            mission_energy(env.chain, info["flight_time_s"]))
        ends.append(info)
    # the same noisy trajectory (same seed), flown faster and with less power at low vdd
    assert ends[0]["flight_distance_m"] == ends[1]["flight_distance_m"]
    assert ends[0]["flight_time_s"] < ends[1]["flight_time_s"]
    assert ends[0]["flight_energy_J"] < ends[1]["flight_energy_J"]


WORLD_YAML = (Path(__file__).parents[1] / "sim" / "worlds" / "medium.yaml").read_text()


@pytest.mark.parametrize("edit, field", [
    (lambda t: t.replace("  count: 25", "  count: many"), "obstacles.count"),
    (lambda t: t.replace("  count: 25", "  count: -1"), "obstacles.count"),
    (lambda t: t.replace("  radius_m: [0.4, 1.0]", "  radius_m: [1.0, 0.4]"), "obstacles.radius_m"),
    (lambda t: t.replace("  roof: true", "  roof: 1"), "arena.roof"),
    (lambda t: t.replace("reward:", "reward:\n  bonus: 3"), "reward.bonus"),
    (lambda t: t.replace("  max_steps: 100", ""), "mission.max_steps"),
    (lambda t: t.replace("  start_goal_m: [15.0, 15.0]", "  start_goal_m: [15.0, 99.0]"),
     "mission.start_goal_m"),
    (lambda t: t + "\nextra: {", None),
])
def test_bad_world_yaml(tmp_path, edit, field):
    path = tmp_path / "world.yaml"
    path.write_text(edit(WORLD_YAML))
    assert_names_the_field(World.load, path, field)


def test_unknown_world_and_uav_and_vdd():
    with pytest.raises(BerryError, match="unknown world 'nowhere'"):
        UavNavEnv("nowhere")
    with pytest.raises(BerryError, match="unknown uav"):
        UavNavEnv("medium", uav="blimp")
    with pytest.raises(BerryError, match="vdd"):
        UavNavEnv("medium", vdd="-1")


def test_impossible_start_goal_is_a_clear_error(tmp_path):
    path = tmp_path / "small.yaml"
    path.write_text(WORLD_YAML.replace("size_m: [20.0, 20.0]", "size_m: [8.0, 8.0]")
                    .replace("start_goal_m: [15.0, 15.0]", "start_goal_m: [11.0, 11.0]"))
    with pytest.raises(BerryError, match="no start/goal pair"):
        UavNavEnv(path).reset(seed=0)


def test_an_obstacle_free_world_works(tmp_path):
    import yaml

    profile = yaml.safe_load((Path(__file__).parent / "data" / "world_easy.yaml").read_text())
    profile["obstacles"]["count"] = 0
    path = tmp_path / "empty.yaml"
    path.write_text(yaml.safe_dump(profile))
    env = UavNavEnv(str(path))
    obs, _ = env.reset(seed=3)
    assert env.layout.heights.size == 0
    assert obs["depth"].shape == (1, 48, 48)
