"""The cases a review of the command line found, each one line naming what the user typed
and what to do (exit 2), and the smaller defects it listed: vdd limits alike across
commands, no advice to load a policy with pickle, the --resume that train now has, a warning
for a run too short to learn, flight figures empty when no mission succeeded."""

import contextlib
import io
import math

import pytest
from conftest import EASY_WORLD

from berry_edge import cli
from berry_edge.errors import BerryError


def in_process(argv: list[str]) -> tuple[int, list[str], str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = cli.main(argv)
        except SystemExit as exc:
            code = exc.code
    return code, [line for line in err.getvalue().splitlines() if line.strip()], out.getvalue()


@pytest.fixture
def text_policy(tmp_path):
    path = tmp_path / "notes.npz"
    path.write_text("a text file, not a policy\n")
    return str(path)


@pytest.fixture
def full_dir(tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    return str(tmp_path / "full")


@pytest.mark.parametrize(("argv", "says", "never"), [
    (["world", "show", "medium", "--seed", "-3"], "--seed must be >= 0", "gymnasium"),
    (["evaluate", "--policy", "c3f2-berry", "--ber", "0.01", "--workers", "-3"],
     "--workers: must be from 1 to 1024, got -3", "max_workers"),
    (["evaluate", "--policy", "c3f2-berry", "--ber", "0.01", "--workers", "0"],
     "--workers: must be from 1 to 1024, got 0", "max_workers"),
    (["tune-vdd", "--chip", "chip2", "--policy", "c3f2-berry", "--workers",
      "99999999999999999999"], "--workers: must be from 1 to 1024", "Overflow"),
    (["chip", "show", "chip2", "--plot", "/proc/x/a.png"], "cannot write --plot /proc/x/a.png",
     "Traceback"),
    (["policy", "show", "TEXT"], "not a readable .npz checkpoint: not a zip archive",
     "allow_pickle"),
    (["learn", "--episodes", "0"], "--episodes must be >= 1, got 0", "eval_episodes"),
    (["chip", "show", "chip2", "--vdd", "5"],
     "outside the profiled range of chip chip2, 0.6..1.45 Vmin", "''s"),
    (["policy", "show", "c3f2", "--vdd", "5"],
     "outside the profiled range of chip chip1, 0.6..1.45 Vmin", "Traceback"),
    (["flight", "--vdd", "5"], "outside the profiled range of chip chip1", "cannot lift"),
    (["train", "--out", "FULL"], "continue it with: berry-edge train --resume", "Traceback"),
    (["learn", "--out", "FULL"], "continue it with: berry-edge learn --resume", "Traceback"),
    (["train", "--resume", "\x1e"], "\\x1e: not a training run directory", "\x1e"),
])
def test_each_case_is_one_line_exit_2(argv, says, never, text_policy, full_dir):
    argv = [{"TEXT": text_policy, "FULL": full_dir}.get(a, a) for a in argv]
    code, lines, _ = in_process(argv)
    assert code == 2 and len(lines) == 1, lines
    assert lines[0].startswith("berry-edge: error: ") and says in lines[0], lines
    assert never not in lines[0]


def test_a_run_too_short_to_learn_is_said_after_train(tmp_path, tiny_policy):
    code, lines, out = in_process(["train", "--from", tiny_policy, "--world", EASY_WORLD,
                                   "--steps", "64", "--set", "num_envs=2", "--set",
                                   "eval_episodes=1", "--no-progress", "--out",
                                   str(tmp_path / "run")])
    assert code == 0 and "{" not in out  # a summary line, not raw JSON
    assert out.startswith(f"trained classical, from {tiny_policy}, in world {EASY_WORLD}")
    assert ": 64 steps, 0 updates, " in out.splitlines()[0]
    assert out.splitlines()[1].startswith(f"run directory: {tmp_path / 'run'} (best.npz")
    assert len(lines) == 1 and "warning: --steps 64 ends before learning starts" in lines[0]
    assert "learning_starts = 5000" in lines[0] and "takes no update" in lines[0]
    assert "give train more --steps or a lower --set learning_starts=N" in lines[0]


def test_flight_figures_are_empty_when_no_mission_succeeded():
    from berry_edge.accelerator import DeviceSpec
    from berry_edge.experiments.evaluate import Case, summarize
    from berry_edge.experiments.sweep_report import chips_markdown

    case = Case(policy="c3f2-berry", device=DeviceSpec("chip2", 0.64), episodes=2)
    failed = [{"success": 0, "collided": 1, "flight_energy_J": 3.0, "flight_time_s": 1.0,
               "flight_distance_m": 0.4, "ber": 0.1}] * 2
    s = summarize(case, [failed])
    assert s["success_rate"] == 0 and s["missions"] == 0.0
    assert all(math.isnan(s[k]) for k in ("flight_energy_J", "flight_time_s",
                                          "flight_distance_m"))
    assert "| 0.0 |  | 0.00 |" in chips_markdown([s])
    flown = summarize(case, [[{**failed[0], "success": 1, "flight_energy_J": 40.0},
                              failed[1]]])
    assert flown["flight_energy_J"] == 40.0  # the mean over the successful missions only


@pytest.fixture
def learning_stub(monkeypatch):
    """`learn`'s library call replaced by one that notes what stderr held when learning would
    have started, and stops there."""
    import sys

    seen = []

    def stub(*args, **kwargs):
        seen.append(sys.stderr.getvalue())
        raise BerryError("stub: no learning in this test")

    monkeypatch.setattr("berry_edge.cli.learn.learn", stub)
    return seen


@pytest.mark.parametrize(("options", "says"), [
    (["--steps", "300", "--set", "learning_starts=100", "--episodes", "10"],
     "warning: with the guard, updates wait until a window of 25 missions closes, and a "
     "mission that reaches its goal takes at least 35 legs in world medium, so the first "
     "window needs at least 875 steps and --steps 300 ends before"),
    (["--steps", "600", "--set", "learning_starts=100", "--guard-window", "20"],
     "window of 20 missions closes"),
    (["--steps", "300"], "warning: --steps 300 ends before learning starts (after "
                         "learning_starts = 1000 env steps)"),
])
def test_a_learn_run_too_short_to_learn_is_said_up_front(tmp_path, learning_stub, options,
                                                         says):
    code, lines, _ = in_process(["learn", *options, "--out", str(tmp_path / "run")])
    assert code == 2 and len(lines) == 2 and lines[1].endswith("stub: no learning in this test")
    assert says in lines[0], lines
    assert learning_stub and says in learning_stub[0]  # before learning starts
    assert "with train" not in lines[0] and "give learn more --steps" in lines[0]
    assert ("--guard-window" in lines[0]) != ("learning_starts=N" in lines[0])


@pytest.mark.parametrize("options", [
    ["--steps", "300", "--set", "learning_starts=100", "--guard-window", "0"],
    ["--steps", "900", "--set", "learning_starts=100"],
])
def test_a_learn_run_that_can_learn_gets_no_warning(tmp_path, learning_stub, options):
    code, lines, _ = in_process(["learn", *options, "--out", str(tmp_path / "run")])
    assert code == 2 and len(lines) == 1 and "stub" in lines[0], lines
