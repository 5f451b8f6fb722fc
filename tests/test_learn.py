"""`berry-edge learn`: resume equivalence, SIGINT, bad input, stuck bits, determinism."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import EASY_WORLD, TINY_ARCH

from berry_edge.accelerator import Accelerator, DeviceSpec
from berry_edge.errors import BerryError
from berry_edge.experiments.ondevice import learn
from berry_edge.hw.chip import Chip
from berry_edge.nn.checkpoint import save_checkpoint
from berry_edge.nn.network import Network
from berry_edge.rl.agent import DQNAgent
from berry_edge.rl.config import LearnConfig

STEPS = "1200"


def learn_cmd(policy, out, *extra):
    return [sys.executable, "-m", "berry_edge.cli", "learn", "--chip", "chip2", "--vdd", "0.66",
            "--from", policy, "--baseline", policy, "--world", EASY_WORLD, "--steps", STEPS,
            "--episodes", "6", "--no-progress", "--out", str(out), *extra]


def _rows(path: Path) -> list[str]:
    return path.read_text().splitlines()


@pytest.fixture(scope="module")
def uninterrupted(tiny_policy, tmp_path_factory):
    out = tmp_path_factory.mktemp("learn") / "whole"
    result = subprocess.run(learn_cmd(tiny_policy, out), capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    assert "on_device from tiny" in result.stdout and "baseline" in result.stdout
    return out


def test_run_directory_contents(uninterrupted):
    for name in ("config.json", "metrics.csv", "state.npz", "ondevice.npz", "report.json",
                 "table.txt", "learning.png"):
        assert (uninterrupted / name).is_file(), name
    report = json.loads((uninterrupted / "report.json").read_text())
    modes = [r["mode"] for r in report["rows"]]
    assert modes == ["on_device_berry", "offline_berry", "baseline"]
    on_device = report["rows"][0]
    assert on_device["learning_steps"] == int(STEPS)
    assert on_device["learning_energy_J"] > report["learning_processing_energy_J"] > 0
    assert report["rows"][2]["processing_energy_savings_x"] == 1.0


@pytest.mark.slow
def test_sigint_checkpoints_and_resume_matches_the_uninterrupted_run(tiny_policy, tmp_path,
                                                                     uninterrupted):
    out = tmp_path / "cut"
    proc = subprocess.Popen(learn_cmd(tiny_policy, out), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    metrics = out / "metrics.csv"
    deadline = time.time() + 120
    while time.time() < deadline:  # wait until it is past its first checkpoint
        if (out / "state.npz").is_file() and metrics.is_file() and len(_rows(metrics)) > 15:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "resume with: berry-edge learn --resume" in err
    assert not (out / "report.json").exists()
    with np.load(out / "state.npz", allow_pickle=False) as state:
        progress = json.loads(str(state["progress"]))
    assert 0 < progress["env_step"] < int(STEPS)

    result = subprocess.run([sys.executable, "-m", "berry_edge.cli", "learn", "--resume",
                             str(out), "--no-progress"], capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    assert _rows(out / "metrics.csv") == _rows(uninterrupted / "metrics.csv")
    metrics = (out / "metrics.csv").read_bytes()  # one line ending throughout, as before
    assert metrics == (uninterrupted / "metrics.csv").read_bytes()
    assert metrics.count(b"\n") == metrics.count(b"\r\n") > 15
    report = json.loads((out / "report.json").read_text())  # both sessions' wall time
    assert report["learning_wall_time_s"] >= round(progress["wall_time_s"], 1) > 0
    assert (json.loads((out / "report.json").read_text())["rows"]
            == json.loads((uninterrupted / "report.json").read_text())["rows"])
    a, b = (np.load(d / "ondevice.npz", allow_pickle=False) for d in (out, uninterrupted))
    assert all(np.array_equal(a[k], b[k]) for k in a.files if k.startswith("param/"))


def _interrupt_the_final_evaluation(policy, out, signals):
    """Starts learn (with progress bars), sends `signals` as soon as the learned policy is
    saved (the final evaluation starts then, on worker processes) and waits for the exit."""
    cmd = [a for a in learn_cmd(policy, out) if a != "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "ondevice.npz").is_file():
        time.sleep(0.01)
    time.sleep(0.3)  # the pool is starting or its workers are flying
    sent = time.time()
    for signum in signals:
        proc.send_signal(signum)
        time.sleep(0.05)
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err, time.time() - sent


@pytest.mark.slow
def test_sigterm_in_the_final_evaluation_stops_at_once_and_resumes_to_the_same_table(
        tiny_policy, tmp_path, uninterrupted):
    out = tmp_path / "cut"
    code, err, took = _interrupt_the_final_evaluation(tiny_policy, out, [signal.SIGTERM])
    assert code == 143, err
    assert took < 10, f"took {took:.1f} s to stop"
    assert "evaluate 3 policies x 6 missions" in err  # the phase's progress bar
    assert "after learning" in err and f"resume with: berry-edge learn --resume {out}" in err
    assert "Traceback" not in err and "Exception ignored" not in err
    assert not (out / "report.json").exists()
    result = subprocess.run([sys.executable, "-m", "berry_edge.cli", "learn", "--resume",
                             str(out), "--no-progress"], capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    assert (json.loads((out / "report.json").read_text())["rows"]
            == json.loads((uninterrupted / "report.json").read_text())["rows"])


def test_a_second_ctrl_c_in_the_final_evaluation_leaves_at_once(tiny_policy, tmp_path):
    out = tmp_path / "cut"
    code, err, took = _interrupt_the_final_evaluation(tiny_policy, out, [signal.SIGINT] * 2)
    # 130, or killed by the SIGINT itself if it lands while Python finalizes (the shell
    # shows 130 for both)
    assert code in (130, -signal.SIGINT) and took < 10, err
    assert "Traceback" not in err and "Exception ignored" not in err
    with np.load(out / "state.npz", allow_pickle=False) as state:  # the checkpoint is whole
        assert json.loads(str(state["progress"]))["env_step"] == int(STEPS)


def test_the_docs_name_every_file_of_a_finished_run(uninterrupted):
    readme = (Path(__file__).resolve().parents[1] / "docs" / "running.md").read_text()
    section = readme[readme.index("A finished run directory"):]
    section = section[:section.index("Ctrl-C or SIGTERM")]
    for path in uninterrupted.iterdir():
        assert f"`{path.name}`" in section, path.name


def test_same_seed_same_table_in_process(tiny_policy, tmp_path, uninterrupted):
    cfg = LearnConfig.from_dict(json.loads((uninterrupted / "config.json").read_text()))
    (tmp_path / "again").mkdir()
    report = learn(cfg, tmp_path / "again", progress=False)
    assert report["rows"] == json.loads((uninterrupted / "report.json").read_text())["rows"]


def test_stuck_bits_survive_weight_updates_on_device(tiny_policy):
    chip = Chip.load("chip2")
    net = Network(TINY_ARCH, seed=2).astype(np.float32)
    acc = Accelerator(chip, 0.62, die=4)
    acc.load(net)
    cfg = LearnConfig(learning_starts=32, batch_size=8, buffer_size=100, lr=1e-2)
    agent = DQNAgent(acc, cfg, seed=0)
    rng = np.random.default_rng(0)
    for k in range(40):
        obs = {"depth": rng.random((1, 48, 48)).astype(np.float32),
               "goal": rng.standard_normal(4).astype(np.float32)}
        agent.observe(0, obs, k % 25, float(rng.standard_normal()), obs, k % 7 == 0, False)
    before = acc.weight_sram.read(0, acc.weight_sram.size)
    for _ in range(3):
        agent.update()
    after = acc.weight_sram.read(0, acc.weight_sram.size)
    mask = acc.weight_sram.faulty_mask(0, acc.weight_sram.size)
    stuck = acc.weight_sram.stuck_values(0, acc.weight_sram.size)
    assert np.unpackbits(mask).sum() > 100
    assert not np.array_equal(before, after), "the updates changed the stored codes"
    assert np.array_equal(after & mask, stuck & mask), "stuck bits stayed stuck"


def _bad_chip(tmp_path):
    profile = yaml.safe_load(open(Chip.load("chip1").source))
    profile["vdd_range_rel"] = [0.45, 1.45]
    path = tmp_path / "weak.yaml"
    path.write_text(yaml.safe_dump(profile))
    return path


@pytest.mark.parametrize(("edit", "message"), [
    (["--chip", "chip9"], "unknown chip"),
    (["--die", "-1"], "--die must be >= 0"),
    (["--vdd", "0"], "vdd must be a positive"),
    (["--vdd", "-0.7"], "vdd must be a positive"),
    (["--vdd", "WEAK"], "BER is"),
    (["--from", "missing.npz"], "policy file not found"),
    (["--from", "CORRUPT"], "not a readable"),
    (["--from", "MISMATCH"], "expects observations"),
    (["--from", "ACTOR"], "not Q-values"),
    (["--world", "BADYAML"], "YAML"),
    (["--out", "UNWRITABLE"], "output"),
    (["--steps", "0"], "steps must be >= 1"),
])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tiny_policy, tmp_path, edit, message):
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"\x00" * 100)
    small = tmp_path / "small.npz"
    save_checkpoint(small, Network({**TINY_ARCH, "obs": {"depth": [1, 32, 32], "goal": [4]}}))
    actor = tmp_path / "actor.npz"  # an imported PPO's actor (berry-edge policy import)
    save_checkpoint(actor, Network({**TINY_ARCH, "outputs": "logits"}))
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("schema: 1\nname: [broken\n")
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    subs = {"CORRUPT": str(corrupt), "MISMATCH": str(small), "ACTOR": str(actor),
            "BADYAML": str(bad_yaml), "UNWRITABLE": str(blocker / "run"), "WEAK": "0.5"}
    args = [subs.get(a, a) for a in edit]
    cmd = learn_cmd(tiny_policy, tmp_path / "run")
    if "--vdd" in args and args[-1] == "0.5":
        cmd[cmd.index("--chip") + 1] = str(_bad_chip(tmp_path))
    for flag, value in zip(args[::2], args[1::2], strict=True):
        if flag in cmd:
            cmd[cmd.index(flag) + 1] = value
        else:
            cmd += [flag, value]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert not (tmp_path / "run").exists()


def test_existing_run_is_never_overwritten(tiny_policy, uninterrupted):
    before = (uninterrupted / "metrics.csv").read_text()
    result = subprocess.run(learn_cmd(tiny_policy, uninterrupted), capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 2 and "--force" in result.stderr
    assert (uninterrupted / "metrics.csv").read_text() == before
    again = subprocess.run([sys.executable, "-m", "berry_edge.cli", "learn", "--resume",
                            str(uninterrupted)], capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and "already finished" in again.stderr


def test_resuming_a_finished_run_from_python_refuses_and_keeps_its_report(uninterrupted):
    cfg = LearnConfig.from_dict(json.loads((uninterrupted / "config.json").read_text()))
    before = {name: (uninterrupted / name).read_bytes()
              for name in ("report.json", "metrics.csv", "state.npz")}
    with pytest.raises(BerryError, match="already finished"):
        learn(cfg, uninterrupted, resume=True, progress=False)
    assert all((uninterrupted / name).read_bytes() == data for name, data in before.items())


def test_resume_refuses_another_config_or_a_run_without_checkpoint(uninterrupted, tmp_path):
    import dataclasses
    import shutil

    cfg = LearnConfig.from_dict(json.loads((uninterrupted / "config.json").read_text()))
    run = tmp_path / "cut"
    run.mkdir()
    shutil.copy(uninterrupted / "config.json", run)
    with pytest.raises(BerryError, match="no checkpoint yet"):
        learn(cfg, run, resume=True, progress=False)
    shutil.copy(uninterrupted / "state.npz", run)
    with pytest.raises(BerryError, match="started with seed=0, not 1"):
        learn(dataclasses.replace(cfg, seed=1), run, resume=True, progress=False)
    assert sorted(p.name for p in run.iterdir()) == ["config.json", "state.npz"]


def test_divergence_stops_and_keeps_the_last_good_checkpoint(tiny_policy, tmp_path):
    from berry_edge.experiments.learning import Diverged

    cfg = LearnConfig(device=DeviceSpec("chip2", 0.66), init_from=tiny_policy,
                      baseline=tiny_policy, world=EASY_WORLD, steps=1500, eval_episodes=2, lr=1e37,
                      learning_starts=600, checkpoint_every_episodes=5)
    with pytest.raises(Diverged, match="the last good checkpoint is"):
        learn(cfg, tmp_path, progress=False)
    with np.load(tmp_path / "state.npz", allow_pickle=False) as state:
        weights = [state[k] for k in state.files if k.startswith("q/")]
    assert weights and all(np.isfinite(w).all() for w in weights)
    assert not (tmp_path / "report.json").exists()


def test_unsigned_activation_decoding_reaches_learning_and_the_table(uninterrupted, tmp_path):
    import dataclasses

    cfg = LearnConfig.from_dict(json.loads((uninterrupted / "config.json").read_text()))
    cfg = dataclasses.replace(cfg, device=dataclasses.replace(cfg.device,
                                                              unsigned_activations=True))
    (tmp_path / "unsigned").mkdir()
    report = learn(cfg, tmp_path / "unsigned", progress=False)
    saved = json.loads((tmp_path / "unsigned" / "config.json").read_text())
    assert saved["unsigned_activations"] is True
    signed = json.loads((uninterrupted / "report.json").read_text())["rows"]
    assert [r["mode"] for r in report["rows"]] == [r["mode"] for r in signed]
    assert report["rows"] != signed  # chip 2 at 0.66 Vmin: the decoding changes what is flown


def test_no_keep_checkpoint_deletes_the_checkpoint_of_a_finished_run_only(tiny_policy, tmp_path,
                                                                           uninterrupted):
    out = tmp_path / "dropped"
    result = subprocess.run(learn_cmd(tiny_policy, out, "--no-keep-checkpoint"),
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert not (out / "state.npz").exists()
    assert "checkpoint deleted" in result.stdout
    for name in ("config.json", "metrics.csv", "ondevice.npz", "report.json", "table.txt",
                 "learning.png"):
        assert (out / name).is_file(), name
    assert _rows(out / "table.txt") == _rows(uninterrupted / "table.txt")
    assert (uninterrupted / "state.npz").is_file()  # the default keeps it


def test_the_documented_checkpoint_sizes_are_the_arrays_it_holds():
    """The state.npz breakdown in docs/running.md is what the learner stores: both C3F2
    networks' masters with Adam's two moments, the guard's copy of both networks, and the
    replay buffer's bytes per transition."""
    from berry_edge.nn.policies import ARCHITECTURES
    from berry_edge.rl.replay import ReplayBuffer

    readme = (Path(__file__).resolve().parents[1] / "docs" / "running.md").read_text()
    params = Network(ARCHITECTURES["c3f2"]()).n_params()
    replay = ReplayBuffer(1, (1, 48, 48), 4)
    per_step = sum(a.nbytes for a in vars(replay).values() if isinstance(a, np.ndarray))
    assert f"both networks with Adam's moments, {4 * 4 * params / 1e6:.1f} MB" in readme
    assert f"networks, {2 * 4 * params / 1e6:.1f} MB" in readme
    assert f"the replay buffer, {per_step / 1e3:.1f} kB per learning step" in readme
