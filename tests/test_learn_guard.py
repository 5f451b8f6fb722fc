"""The self-judging learner (rl/guard.py), write-verify in learn, and `learn --dies K`."""

import hashlib
import json
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest
from conftest import EASY_WORLD, TINY_ARCH

from berry_edge.accelerator import Accelerator, DeviceSpec
from berry_edge.errors import BerryError
from berry_edge.experiments.ondevice import learn
from berry_edge.experiments.ondevice_dies import learn_dies
from berry_edge.hw.chip import Chip
from berry_edge.hw.protection import Protection
from berry_edge.nn.checkpoint import load_checkpoint, save_checkpoint
from berry_edge.nn.network import Network
from berry_edge.rl.config import LearnConfig
from berry_edge.rl.guard import PolicyGuard, Window
from berry_edge.stats import two_proportion_z


def _acc() -> Accelerator:
    acc = Accelerator()
    acc.load(Network(TINY_ARCH, seed=3).astype(np.float32))
    return acc


def _fly(guard: PolicyGuard, successes: int, missions: int) -> None:
    for k in range(missions):
        guard.record(k < successes)


def _q(acc: Accelerator) -> dict[str, np.ndarray]:
    return {k: v.copy() for k, v in acc.nets["q"].params().items()}


def _perturb(acc: Accelerator, by: float) -> None:
    for v in acc.nets["q"].params().values():
        v += by
    acc.write_back("q")


def z_score(a: Window, b: Window) -> float:
    """The guard's test statistic of window a over window b."""
    return two_proportion_z(a.successes, a.missions, b.successes, b.missions)


def test_guard_adopts_only_significantly_better_weights_and_rolls_back_worse_ones():
    acc, guard = _acc(), PolicyGuard(window=20, confidence=0.95, rollback_confidence=0.95)
    offline = _q(acc)
    _fly(guard, 12, 20)  # the warm start: 60 %
    assert not guard.due(0) and guard.due(5)
    guard.close(acc)
    guard.open(800, 5)
    assert guard.incumbent.rate == 0.6
    _perturb(acc, 0.01)
    _fly(guard, 15, 20)  # 75 %: better, but not significantly
    guard.close(acc)
    assert guard.incumbent.rate == 0.6 and guard.rollbacks == 0
    assert not np.array_equal(_q(acc)["5.W"], offline["5.W"]), "kept learning from there"
    guard.open(1600, 10)
    _perturb(acc, 0.01)
    _fly(guard, 3, 20)  # 15 %: significantly worse -> back to the incumbent
    guard.close(acc)
    assert guard.rollbacks == 1
    assert all(np.array_equal(v, offline[k]) for k, v in _q(acc).items())
    guard.open(2400, 15)
    _perturb(acc, 0.02)
    better = _q(acc)
    _fly(guard, 20, 20)  # 100 %: significantly better -> the new incumbent
    guard.close(acc)
    assert guard.incumbent == Window(2400, 15, 20, 20)
    guard.open(3200, 20)
    _perturb(acc, 0.5)
    _fly(guard, 1, 4)  # the last, partial window is judged too
    deployed = guard.finish(acc)
    assert deployed == Window(2400, 15, 20, 20)
    assert all(np.array_equal(v, better[k]) for k, v in _q(acc).items())
    assert [w["missions"] for w in guard.summary()["windows"]] == [20, 20, 20, 20, 4]


def test_guard_state_round_trips():
    acc, guard = _acc(), PolicyGuard(window=5, confidence=0.9, rollback_confidence=0.99)
    _fly(guard, 3, 5)
    guard.close(acc)
    guard.open(100, 2)
    _fly(guard, 1, 2)
    counters, arrays = guard.state()
    again = PolicyGuard(window=5, confidence=0.9, rollback_confidence=0.99)
    again.restore(json.loads(json.dumps(counters)), arrays)
    assert again.summary() == guard.summary() and again.current == guard.current
    assert all(np.array_equal(again.best[k], v) for k, v in guard.best.items())


def _cfg(tiny_policy, device=None, **kw) -> LearnConfig:
    return LearnConfig(device=DeviceSpec("chip2", 0.66, **(device or {})), init_from=tiny_policy,
                       baseline=tiny_policy, world=EASY_WORLD, steps=1200, eval_episodes=6,
                       learning_starts=300, **kw)


@pytest.mark.slow
def test_guard_and_write_verify_reach_learning_and_the_report(tiny_policy, tmp_path):
    cfg = _cfg(tiny_policy, {"write_verify": True, "remap_activations": True}, guard_window=4)
    assert cfg.device.protection == Protection(write_verify=True, activation_remap=True)
    report = learn(cfg, tmp_path, progress=False)
    guard = report["guard"]
    assert report["write_verify"] is True and report["remap_activations"] is True
    plain = Chip.load("chip2").energy_savings(0.66)
    savings = [r["processing_energy_savings_x"] for r in report["rows"]]
    assert savings[0] == savings[1] < round(plain, 2), "the remap's overhead is charged at vdd"
    assert savings[2] == 1.0, "the nominal baseline runs unprotected"
    assert len(guard["windows"]) >= 2 and guard["deployed"] in guard["windows"]
    assert guard["windows"][0]["updates"] == 0, "the first window flies the warm start"
    with np.load(tmp_path / "ondevice.npz", allow_pickle=False) as learned:
        assert any(k.startswith("param/") for k in learned.files)
        assert "weight_scales" in learned.files


@pytest.mark.slow
def test_guarded_run_resumes_bit_identically(tiny_policy, tmp_path):
    cmd = [sys.executable, "-m", "berry_edge.cli", "learn", "--chip", "chip2", "--vdd", "0.66",
           "--from", tiny_policy, "--baseline", tiny_policy, "--world", EASY_WORLD,
           "--steps", "1600", "--episodes", "4", "--no-progress", "--guard-window", "4",
           "--write-verify", "--steer-masters", "1", "--set", "learning_starts=300"]
    whole = subprocess.run([*cmd, "--out", str(tmp_path / "whole")], capture_output=True,
                           text=True, timeout=300)
    assert whole.returncode == 0, whole.stderr
    cut = tmp_path / "cut"
    proc = subprocess.Popen([*cmd, "--out", str(cut)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline:  # past a checkpoint that holds a closed window
        if (cut / "state.npz").is_file() and len((cut / "metrics.csv").read_text()
                                                 .splitlines()) > 25:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    resumed = subprocess.run([sys.executable, "-m", "berry_edge.cli", "learn", "--resume",
                              str(cut), "--no-progress"], capture_output=True, text=True,
                             timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    a, b = (json.loads((d / "report.json").read_text()) for d in (cut, tmp_path / "whole"))
    assert a["rows"] == b["rows"] and a["guard"] == b["guard"]
    assert (cut / "metrics.csv").read_text() == (tmp_path / "whole" / "metrics.csv").read_text()


@pytest.mark.slow
def test_dies_job_rows_are_the_single_die_runs_and_it_resumes_per_die(tiny_policy, tmp_path):
    cfg = _cfg(tiny_policy, dies=2, guard_window=4)
    job = tmp_path / "job"
    job.mkdir()
    report = learn_dies(cfg, job, workers=2, progress=False)
    assert [d["die"] for d in report["dies"]] == [0, 1]
    single = tmp_path / "die0"
    single.mkdir()
    one = learn(_cfg(tiny_policy, guard_window=4), single, progress=False)
    die0 = json.loads((job / "die-0" / "report.json").read_text())
    assert die0["rows"] == one["rows"], "die 0's row is the single-die run"
    assert report["dies"][0]["on_device_berry"] == one["rows"][0]["success_rate_percent"]
    rates = [d["on_device_berry"] for d in report["dies"]]
    assert report["mean"]["on_device_berry"]["mean"] == pytest.approx(np.mean(rates), abs=0.05)
    assert (job / "learning.png").is_file() and "mean" in (job / "table.txt").read_text()

    (job / "report.json").unlink()  # as if killed while die 1 was learning
    shutil.rmtree(job / "die-1")
    again = learn_dies(cfg, job, resume=True, workers=1, progress=False)
    for r in (again, report):
        for d in r["dies"]:
            del d["learning_wall_time_s"]
    assert again == report


@pytest.mark.parametrize(("edit", "message"), [
    (["--dies", "0"], "--dies must be >= 1"),
    (["--workers", "0"], "argument --workers: must be from 1 to"),
    (["--guard-window", "-1"], "guard_window must be >= 0"),
    (["--set", "guard_confidence=1.5"], "guard_confidence must be in"),
])
def test_bad_dies_or_guard_options_are_one_line_exit_2(tiny_policy, tmp_path, edit, message):
    cmd = [sys.executable, "-m", "berry_edge.cli", "learn", "--from", tiny_policy,
           "--baseline", tiny_policy, "--world", EASY_WORLD, "--out", str(tmp_path / "run"),
           *edit]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(("rollback_confidence", "rolled_back"), [(0.95, True), (0.99, False)])
def test_rolling_back_takes_its_own_confidence(rollback_confidence, rolled_back):
    acc = _acc()
    guard = PolicyGuard(window=25, confidence=0.9, rollback_confidence=rollback_confidence)
    _fly(guard, 16, 25)
    guard.close(acc)
    guard.open(1000, 10)
    _perturb(acc, 0.01)
    learned = _q(acc)
    _fly(guard, 9, 25)  # 36 % against 64 %: z = 1.98, between the two levels
    assert 1.645 < z_score(guard.incumbent, guard.current) < 2.326
    guard.close(acc)
    assert guard.rollbacks == int(rolled_back)
    assert np.array_equal(_q(acc)["5.W"], learned["5.W"]) != rolled_back


@pytest.mark.parametrize("kw, message", [
    ({"steer_masters": 0.5}, "needs --write-verify"),
    ({"steer_masters": 1.5, "write_verify": True}, r"must be in \[0, 1\]"),
    ({"steer_masters": float("nan"), "write_verify": True}, r"must be in \[0, 1\]")])
def test_steering_needs_write_verify_and_a_rate_in_0_1(kw, message):
    with pytest.raises(BerryError, match=message):
        LearnConfig(device=DeviceSpec("chip2", 0.70, **kw)).validate()


def test_steering_leaves_the_ids_of_stored_learning_tasks_alone():
    from berry_edge.experiments.reproduce.runner import learn_id

    cfg = LearnConfig()
    fields = cfg.to_dict()
    del fields["steer_masters"]
    before = "learn-" + hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()
    assert learn_id(cfg) == before[:26]
    verified = replace(cfg, device=replace(cfg.device, write_verify=True))
    steered = replace(verified, device=replace(verified.device, steer_masters=1.0))
    assert learn_id(steered) != learn_id(verified)


@pytest.mark.parametrize("rate", [0.5, 1.0])
def test_steered_weights_restore_to_the_same_masters_and_cells(rate):
    """A checkpoint's masters and scales give back the same masters and the same stored
    codes, and so does the guard's snapshot: restoring steers nothing again."""
    from berry_edge.rl.agent import DQNAgent

    def steered_agent():
        acc = Accelerator(Chip.load("chip2"), 0.64, die=1, steer_masters=rate,
                          protection=Protection(write_verify=True))
        acc.load(Network(TINY_ARCH, seed=4))
        device = DeviceSpec("chip2", 0.64, die=1, write_verify=True, steer_masters=rate)
        return DQNAgent(acc, LearnConfig(device=device), seed=0)

    agent = steered_agent()
    agent.acc.write_back("q")  # a second steered write-back, as after an update
    state = {k: v.copy() for k, v in agent.state().items()}
    again = steered_agent()
    again.restore(state)
    for which in ("q", "target"):
        mine, theirs = agent.acc.nets[which].params(), again.acc.nets[which].params()
        assert all(np.array_equal(mine[k], theirs[k]) for k in mine), which
    cells = agent.acc.weight_sram.read(0, agent.acc.weight_sram.size)
    assert np.array_equal(cells, again.acc.weight_sram.read(0, again.acc.weight_sram.size))
    snapshot = again.acc.weights_state()  # the guard's snapshot
    again.acc.restore_weights(snapshot)
    assert all(np.array_equal(snapshot[f"q/{k}"], v)
               for k, v in again.acc.nets["q"].params().items())
    assert np.array_equal(cells, again.acc.weight_sram.read(0, again.acc.weight_sram.size))


@pytest.mark.parametrize("rate", [0.5, 1.0])
def test_a_steered_policy_deploys_the_codes_the_learner_held(rate, tmp_path):
    """A learned policy keeps the scales its codes were held with, so deploying it on its
    die writes the very codes the learner (and its guard) flew. Re-quantized from the
    steered masters alone they would not be those where the layer's largest weight sits in
    cells that cannot hold its code +127: steering moves it down, and the layer's scale
    (max |w| / 127) with it."""
    chip = Chip.load("chip2")
    vdd = 0.6611  # 13.7 % faulty cells (BER 6.9 %): the die's map this test was built on
    acc = Accelerator(chip, vdd, die=1, steer_masters=rate,
                      protection=Protection(write_verify=True))
    acc.load(Network(TINY_ARCH, seed=4).astype(np.float32))
    layer = max(acc.layout["q"], key=lambda i: acc.layout["q"][i][1])
    addr, shape = acc.layout["q"][layer]
    stuck, value = acc.weight_sram.march_test(addr, int(np.prod(shape)))
    cannot_hold_127 = np.flatnonzero((np.uint8(0x7F) & stuck) != (value & stuck))
    assert cannot_hold_127.size, "the die has such a byte in the layer"
    w = acc.nets["q"].layers[layer].params["W"].reshape(-1)
    w[cannot_hold_127[0]] = 1.5 * np.abs(w).max()  # the layer's peak, in those cells
    acc.write_back("q")  # as after an update: these codes, the masters steered on from them
    held = {i: acc.read_weights("q", i) for i in acc.layout["q"]}
    path = save_checkpoint(tmp_path / "learned.npz", acc.nets["q"],
                           weight_scales=acc.scales["q"])

    def deployed(net: Network) -> dict[int, np.ndarray]:
        device = Accelerator(chip, vdd, die=1, protection=Protection(write_verify=True))
        device.load(net, inference=True)
        return {i: device.read_weights("q", i) for i in device.layout["q"]}

    net = load_checkpoint(path).network
    assert all(np.array_equal(c, held[i]) for i, c in deployed(net).items())
    net.weight_scales = None
    assert not np.array_equal(deployed(net)[layer], held[layer])


def test_the_guard_adopts_on_the_one_sided_quantile():
    """At confidence 0.9 the guard adopts a window whose z over the incumbent is 1.43
    (17/25 against 12/25): above the one-sided quantile 1.28, below the two-sided 1.64, so
    a guard that tested two-sided would keep the incumbent."""

    class Device:
        def __init__(self):
            self.saved = 0

        def weights_state(self):
            self.saved += 1
            return {"q/0.W": np.zeros(1)}

        def restore_weights(self, state):
            raise AssertionError("no rollback expected")

    incumbent, candidate = Window(0, 0, 12, 25), Window(100, 10, 17, 25)
    assert 1.2816 < z_score(candidate, incumbent) < 1.6449
    for confidence, adopts in ((0.9, True), (0.95, False)):
        guard, device = PolicyGuard(25, confidence, 0.99, incumbent=incumbent), Device()
        guard.current = candidate
        guard.close(device)
        assert (guard.incumbent is candidate) == adopts and device.saved == int(adopts)
