"""The scripted pilot solves every world; `berry-edge world show`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from berry_edge.cli import main
from berry_edge.nav.env import UavNavEnv
from berry_edge.nav.planner import CELL_M, fly, wavefront

SEEDS = range(12)


@pytest.mark.parametrize("world", ["sparse", "medium", "dense"])
def test_every_world_is_solvable_by_the_scripted_pilot(world):
    env = UavNavEnv(world)
    episodes = [fly(env, seed) for seed in SEEDS]
    success = [e.info["success"] for e in episodes]
    assert np.mean(success) >= 0.9
    flown = [e.info["flight_distance_m"] for e in episodes if e.info["success"]]
    # 15 m apart, reached within 1 m: at least 14 m, detours and climbing add a little
    assert 14.0 <= np.mean(flown) <= 17.5
    for e in episodes:
        assert e.steps == len(e.path) - 1 and e.steps <= env.world.max_steps


def test_wavefront_is_shortest_path_length():
    blocked = np.zeros((10, 10), dtype=bool)
    blocked[5, :9] = True                      # a wall with a gap at the far end
    cost = wavefront(blocked, (0, 0))
    assert cost[0, 9] == pytest.approx(9 * CELL_M)
    assert cost[3, 3] == pytest.approx(3 * math.sqrt(2) * CELL_M)
    assert np.isinf(cost[5, 0])
    # around the wall through the gap at (5, 9)
    assert cost[9, 0] > cost[4, 0] + 9 * CELL_M


def test_world_show_cli(tmp_path, capsys):
    png = tmp_path / "medium.png"
    assert main(["world", "show", "medium", "--seed", "4", "--png", str(png), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert report["world"] == "medium" and report["seed"] == 4
    assert report["start_goal_m"] == pytest.approx(15.0)
    again = fly(UavNavEnv("medium"), 4)
    assert report["flight_energy_J"] == again.info["flight_energy_J"]


@pytest.mark.parametrize("argv, needle", [
    (["world", "show", "atlantis"], "unknown world 'atlantis'"),
    (["world", "show", "no/such.yaml"], "world file not found"),
    (["world", "show", "sparse", "--png", "/nonexistent/dir/x.png"], "cannot write"),
])
def test_world_show_bad_input(capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1


def test_world_from_a_user_file(tmp_path, capsys):
    source = Path(__file__).parents[1] / "sim" / "worlds" / "dense.yaml"
    path = tmp_path / "boxes.yaml"
    path.write_text(source.read_text().replace("box_fraction: 0.0", "box_fraction: 0.5")
                    .replace("name: dense", "name: boxes"))
    env = UavNavEnv(path)
    env.reset(seed=2)
    assert 0 < (env.layout.kind == 1).sum() < 40
    assert main(["world", "show", str(path), "--seed", "2"]) == 0
    assert "boxes" in capsys.readouterr().out
