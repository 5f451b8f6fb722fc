"""A run directory records what made it (run.json: the command, its config and the config's
digest): resume refuses a hand-edited or emptied config.json in one line naming the field,
and a directory another command made in one line naming that command; nothing is written."""

import json
from pathlib import Path

import pytest
from conftest import EASY_WORLD
from test_cli_messages import in_process

from berry_edge.runio import RUN_FILE, config_digest, first_difference


def _files(run: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(run.iterdir())}


@pytest.fixture(scope="module")
def learn_run(tmp_path_factory, tiny_policy) -> Path:
    """A learning run stopped after its learning (state.npz holds the finished learning)."""
    from test_interrupts import signal_self

    import berry_edge.experiments.ondevice as ondevice

    out = tmp_path_factory.mktemp("learn") / "run"
    argv = ["learn", "--chip", "chip2", "--vdd", "0.66", "--from", tiny_policy, "--baseline",
            tiny_policy, "--world", EASY_WORLD, "--steps", "120", "--episodes", "1",
            "--workers", "1", "--no-progress", "--out", str(out)]
    with pytest.MonkeyPatch.context() as m:
        m.setattr(ondevice, "plot_on_device", signal_self())
        code, lines, _ = in_process(argv)
    assert code == 130, lines
    assert (out / "state.npz").is_file() and (out / RUN_FILE).is_file()
    return out


@pytest.fixture(scope="module")
def train_run(tmp_path_factory, tiny_policy) -> Path:
    out = tmp_path_factory.mktemp("train") / "run"
    code, lines, _ = in_process(["train", "--from", tiny_policy, "--world", EASY_WORLD,
                                 "--steps", "64", "--set", "num_envs=2", "--set",
                                 "eval_episodes=1", "--no-progress", "--out", str(out)])
    assert code == 0, lines
    return out


def _copy(run: Path, tmp_path: Path) -> Path:
    import shutil

    return Path(shutil.copytree(run, tmp_path / run.parent.name))


def _edit(run: Path, **changes) -> None:
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, **changes}, indent=2) + "\n")


def test_the_record_holds_the_command_and_the_digest_of_config_json(learn_run, train_run):
    for run, command in ((learn_run, "learn"), (train_run, "train")):
        record = json.loads((run / RUN_FILE).read_text())
        config = json.loads((run / "config.json").read_text())
        assert record["command"] == command and record["config"] == config
        assert record["config_sha256"] == config_digest(config)


@pytest.mark.parametrize(("command", "changes", "says"), [
    ("learn", {"die": 5, "vdd_rel": 0.77},
     "vdd_rel is 0.77, the run was started with 0.66 (and 1 more field)"),
    ("learn", {"die": 5}, "die is 5, the run was started with 0;"),
    ("learn", {"seed": 0.0}, "seed is 0.0, the run was started with 0"),
    ("train", {"lr": 1e-3}, "lr is 0.001, the run was started with 0.00025"),
])
def test_resume_refuses_an_edited_config_naming_the_field(learn_run, train_run, tmp_path,
                                                          command, changes, says):
    run = _copy({"learn": learn_run, "train": train_run}[command], tmp_path)
    _edit(run, **changes)
    before = _files(run)
    code, lines, out = in_process([command, "--resume", str(run), "--no-progress"])
    assert code == 2 and len(lines) == 1 and not out, lines
    assert "config.json was edited after the run started" in lines[0] and says in lines[0]
    assert _files(run) == before


@pytest.mark.parametrize("command", ["learn", "train"])
def test_resume_refuses_an_empty_config(learn_run, train_run, tmp_path, command):
    run = _copy({"learn": learn_run, "train": train_run}[command], tmp_path)
    (run / "config.json").write_text("{}\n")
    before = _files(run)
    code, lines, _ = in_process([command, "--resume", str(run), "--no-progress"])
    assert code == 2 and len(lines) == 1, lines
    assert "gamma is missing (the run was started with 0.98) (and " in lines[0], lines
    assert _files(run) == before


@pytest.mark.parametrize(("command", "other", "legacy"), [
    ("learn", "train", False), ("train", "learn", False),
    ("learn", "train", True), ("train", "learn", True)])
def test_resume_of_another_commands_directory_says_which_command_made_it(
        learn_run, train_run, tmp_path, command, other, legacy):
    run = _copy({"learn": learn_run, "train": train_run}[other], tmp_path)
    if legacy:  # a directory made before run.json: told by config.json's keys
        (run / RUN_FILE).unlink()
    before = _files(run)
    code, lines, _ = in_process([command, "--resume", str(run), "--no-progress"])
    assert code == 2 and len(lines) == 1, lines
    assert f"was made by `berry-edge {other}`, not `berry-edge {command}`" in lines[0]
    assert f"berry-edge {other} --resume {run}" in lines[0]
    assert "unknown config key" not in lines[0]
    assert _files(run) == before


def test_an_unedited_run_still_resumes(learn_run, tmp_path):
    run = _copy(learn_run, tmp_path)
    code, lines, _ = in_process(["learn", "--resume", str(run), "--workers", "1",
                                 "--no-progress"])
    assert code == 0 and (run / "report.json").is_file(), lines


def test_first_difference_names_missing_changed_and_added_fields():
    started = {"a": 1, "b": 2.0}
    assert first_difference(started, {"b": 2.0}) == "a is missing (the run was started with 1)"
    assert first_difference(started, {}) == (
        "a is missing (the run was started with 1) (and 1 more field)")
    assert first_difference(started, {"a": 1, "b": 3.0}) == (
        "b is 3.0, the run was started with 2.0")
    assert first_difference(started, {"a": True, "b": 2.0}).startswith("a is True")
    assert first_difference(started, {**started, "c": 0}) == (
        "c was added (the run was started without it)")
