"""Gymnasium conventions and what other RL libraries read: registration on `import
berry_edge`, bounded spaces, the registered time limit and gym.make's max_episode_steps, the
registered env's uint8 depth, rgb_array rendering, check_env without warnings, the uint8 depth
option and info["is_success"]."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from test_nav_env import hand_layout

import berry_edge
from berry_edge.errors import BerryError
from berry_edge.nav.env import (
    UavNavEnv,
    encode_depth,
    goal_bounds,
    nonnegative_observations,
    observation_space,
)
from berry_edge.nav.world import World

BUNDLED_WORLDS = ("sparse", "medium", "dense")
CIRCLE = 22            # yaw +36 degrees, level: a 1.3 m circle that never ends the episode


def run_python(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=False)
    assert done.returncode == 0, done.stderr
    return done.stdout


@pytest.mark.parametrize("imports", [
    "import berry_edge; import gymnasium as gym",
    "import gymnasium as gym; import berry_edge",
    "import berry_edge.nav; import gymnasium as gym",
    "import berry_edge, importlib.util; importlib.util.find_spec('gymnasium')\n"
    "import gymnasium as gym",
])
def test_the_env_is_registered_once_on_import(imports):
    out = run_python(f"import warnings; warnings.simplefilter('error')\n{imports}\n"
                     "import berry_edge.nav\n"
                     f"env = gym.make({berry_edge.ENV_ID!r}, world='sparse')\n"
                     "print(env.spec.max_episode_steps, type(env.unwrapped).__name__)")
    assert out.split() == [str(berry_edge.MAX_EPISODE_STEPS), "UavNavEnv"]


def test_import_berry_edge_loads_neither_gymnasium_nor_numpy():
    out = run_python("import sys, berry_edge\nprint('gymnasium' in sys.modules, "
                     "'numpy' in sys.modules)")
    assert out.split() == ["False", "False"]


def test_import_berry_edge_exposes_nav_on_first_use():
    out = run_python("import sys, berry_edge\nprint('berry_edge.nav' in sys.modules, "
                     "'nav' in dir(berry_edge))\nprint(berry_edge.nav.UavNavEnv.__name__, "
                     "berry_edge.nav.ENV_ID)\ntry:\n    berry_edge.navigation\n"
                     "except AttributeError as exc:\n    print(exc)")
    assert out.splitlines() == ["False True", f"UavNavEnv {berry_edge.ENV_ID}",
                                "module 'berry_edge' has no attribute 'navigation'"]


def test_registered_time_limit_truncates_with_the_env():
    assert {World.load(w).max_steps for w in BUNDLED_WORLDS} == {berry_edge.MAX_EPISODE_STEPS}
    ends = []
    for env in (gym.make(berry_edge.ENV_ID, world="sparse"), UavNavEnv("sparse")):
        env.reset(seed=0, options={"layout": hand_layout(env.unwrapped.world)})
        steps, terminated, truncated = 0, False, False
        while not (terminated or truncated):
            obs, reward, terminated, truncated, _ = env.step(CIRCLE)
            steps += 1
        ends.append((steps, terminated, truncated, obs["goal"].tobytes(), reward))
    assert ends[0] == ends[1]
    assert ends[0][:3] == (berry_edge.MAX_EPISODE_STEPS, False, True)


def circle_until_the_end(env: gym.Env) -> tuple[int, bool, bool]:
    """Fly CIRCLE on the hand layout until the episode ends: (steps, terminated, truncated)."""
    env.reset(seed=0, options={"layout": hand_layout(env.unwrapped.world)})
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        _, _, terminated, truncated, _ = env.step(CIRCLE)
        steps += 1
    return steps, terminated, truncated


@pytest.mark.parametrize("limit", [40, 2 * berry_edge.MAX_EPISODE_STEPS])
def test_max_episode_steps_is_honoured_above_and_below_the_worlds_limit(limit):
    env = gym.make(berry_edge.ENV_ID, world="sparse", max_episode_steps=limit)
    assert limit != env.unwrapped.world.max_steps
    assert circle_until_the_end(env) == (limit, False, True)


def test_max_episode_steps_minus_one_lifts_the_limit():
    env = gym.make(berry_edge.ENV_ID, world="sparse", max_episode_steps=-1)
    env.reset(seed=0, options={"layout": hand_layout(env.unwrapped.world)})
    ends = [env.step(CIRCLE)[2:4] for _ in range(berry_edge.MAX_EPISODE_STEPS + 20)]
    assert not any(any(end) for end in ends)


def test_direct_env_keeps_the_worlds_time_limit():
    assert circle_until_the_end(UavNavEnv("sparse")) == (100, False, True)
    env = UavNavEnv("sparse", world_time_limit=False)
    env.reset(seed=0, options={"layout": hand_layout(env.world)})
    assert not any(any(env.step(CIRCLE)[2:4]) for _ in range(120))
    with pytest.raises(BerryError, match="world_time_limit must be True or False, got 'no'"):
        UavNavEnv("sparse", world_time_limit="no")


def test_registered_env_defaults_to_uint8_depth_and_the_direct_env_to_float32():
    made = gym.make(berry_edge.ENV_ID, world="sparse")
    assert made.spec.kwargs["depth_format"] == "uint8"
    obs, _ = made.reset(seed=3)
    assert made.observation_space["depth"].dtype == np.uint8 and obs["depth"].dtype == np.uint8
    float_made = gym.make(berry_edge.ENV_ID, world="sparse", depth_format="float32")
    direct = UavNavEnv("sparse")
    for env in (float_made, direct):
        assert env.observation_space["depth"].dtype == np.float32
    depth = direct.reset(seed=3)[0]["depth"]
    np.testing.assert_array_equal(obs["depth"], encode_depth(depth))
    np.testing.assert_array_equal(float_made.reset(seed=3)[0]["depth"], depth)


@pytest.mark.parametrize("world", BUNDLED_WORLDS)
def test_goal_bounds_hold_and_are_reached(world):
    """Random flights (some climbing and some diving all the way) stay inside the bounds, and
    the altitude component reaches both of its bounds."""
    env = UavNavEnv(world)
    low, high = goal_bounds(env.world)
    rng = np.random.default_rng(7)
    seen = []
    for episode in range(40):
        obs, _ = env.reset(seed=episode)
        climb = (None, 4, 0)[episode % 3]     # random climb, always up, always down
        done = False
        while not done:
            seen.append(obs["goal"])
            assert env.observation_space.contains(obs)
            action = rng.integers(25) if climb is None else 5 * rng.integers(5) + climb
            obs, _, terminated, truncated, _ = env.step(int(action))
            done = terminated or truncated
        seen.append(obs["goal"])
    seen = np.array(seen)
    assert (seen >= low).all() and (seen <= high).all()
    assert seen[:, 3].min() == low[3] and seen[:, 3].max() == high[3]
    assert low[2] == 0 and high[2] == pytest.approx(np.hypot(*env.world.size_m) / 15)


@pytest.mark.parametrize("depth_format", ["float32", "uint8"])
def test_nonnegative_observations_follow_the_spaces(depth_format):
    for world in BUNDLED_WORLDS:
        space = observation_space(World.load(world), depth_format)
        assert nonnegative_observations() == tuple(
            key for key, box in space.items() if np.all(box.low >= 0))


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("depth_format", ["float32", "uint8"])
def test_check_env_passes_without_warnings(depth_format):
    env = gym.make(berry_edge.ENV_ID, world="sparse", depth_format=depth_format)
    check_env(env.unwrapped)          # with the render check of every declared render mode


def test_uint8_depth_is_the_float_depth_encoded():
    plain, coded = UavNavEnv("medium"), UavNavEnv("medium", depth_format="uint8")
    box = coded.observation_space["depth"]
    assert (box.dtype, box.shape, box.low.min(), box.high.max()) == (np.uint8, (1, 48, 48), 0, 255)
    observations = [plain.reset(seed=4)[0], coded.reset(seed=4)[0]]
    for action in [12, 7, 17, 12, 11, 13, 12, 12]:
        assert observations[1]["depth"].dtype == np.uint8
        np.testing.assert_array_equal(observations[1]["depth"],
                                      encode_depth(observations[0]["depth"]))
        np.testing.assert_array_equal(observations[1]["goal"], observations[0]["goal"])
        observations = [env.step(action)[0] for env in (plain, coded)]
    assert 0 < encode_depth(observations[0]["depth"]).mean() < 255


def test_uint8_depth_is_an_image_to_stable_baselines3():
    preprocessing = pytest.importorskip("stable_baselines3.common.preprocessing")
    coded = UavNavEnv("medium", depth_format="uint8").observation_space["depth"]
    assert preprocessing.is_image_space(coded)
    assert preprocessing.is_image_space(gym.make(berry_edge.ENV_ID).observation_space["depth"])
    assert not preprocessing.is_image_space(UavNavEnv("medium").observation_space["depth"])


def test_is_success_is_success():
    env = UavNavEnv("sparse")
    _, info = env.reset(seed=0, options={"layout": hand_layout(env.world, goal=(6.3, 10.0))})
    infos = [info]
    while not (infos[-1]["success"] or infos[-1]["collided"]):
        infos.append(env.step(12)[-1])
    assert infos[-1]["is_success"] is True
    assert all(i["is_success"] == i["success"] for i in infos)


def test_rgb_array_render_draws_the_flight():
    env = gym.make(berry_edge.ENV_ID, world="medium", render_mode="rgb_array")
    assert env.metadata["render_fps"] > 0
    env.reset(seed=2)
    first = env.render()
    for _ in range(6):
        env.step(12)
    later = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    assert first.shape == later.shape and len(np.unique(first.reshape(-1, 3), axis=0)) > 5
    assert (first != later).any()              # the UAV moved and its path grew
    assert UavNavEnv("medium").render() is None


def test_bad_depth_format_and_render_mode():
    with pytest.raises(BerryError, match="depth_format must be one of float32, uint8"):
        UavNavEnv("medium", depth_format="float16")
    with pytest.raises(BerryError, match="render_mode must be None or rgb_array"):
        UavNavEnv("medium", render_mode="human")
