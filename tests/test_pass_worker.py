"""BERRY's perturbed pass in a worker process: the same gradients bit for bit as the pass
run here, the same updates, errors reported, and a worker that outlives nobody."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import TINY_ARCH

from berry_edge.accelerator import Accelerator
from berry_edge.hw.biterrors import FreshBitErrors
from berry_edge.nav.env import nonnegative_observations
from berry_edge.nn.network import Network
from berry_edge.nn.optim import Adam
from berry_edge.rl import update as update_module
from berry_edge.rl.pass_worker import PerturbedPassWorker
from berry_edge.rl.update import dqn_update, perturbed_pass


def _batch(rng: np.random.Generator, size: int = 16) -> dict:
    obs = {"depth": rng.random((size, 1, 48, 48)).astype(np.float32),
           "goal": rng.standard_normal((size, 4)).astype(np.float32)}
    return {"obs": obs, "next_obs": {k: v[::-1].copy() for k, v in obs.items()},
            "action": rng.integers(0, 25, size),
            "ret": rng.standard_normal(size).astype(np.float32),
            "discount": np.full(size, 0.9, np.float32)}


def _accelerator(unsigned: bool, seed: int = 1) -> Accelerator:
    acc = Accelerator(unsigned_activations=unsigned,
                      nonnegative_inputs=nonnegative_observations())
    acc.load(Network(TINY_ARCH, seed=seed).astype(np.float32))
    return acc


@pytest.mark.parametrize("unsigned,activations", [(False, False), (True, True)])
def test_the_worker_computes_the_perturbed_pass_bit_for_bit(unsigned, activations):
    acc = _accelerator(unsigned)
    worker = PerturbedPassWorker(acc)
    try:
        for update in (0, 5):  # a second pass on other weights and biases
            batch = _batch(np.random.default_rng(update))
            here = perturbed_pass(acc, batch, 1.0, FreshBitErrors(
                0.05, 3, pass_key=update, activations=activations))
            worker.submit(acc, batch, 1.0, 0.05, 3, update, activations)
            there = worker.result()
            assert there[:2] == here[:2]
            assert set(there[2]) == set(here[2])
            assert all(np.array_equal(there[2][k], g) for k, g in here[2].items())
            for w in acc.nets["q"].params().values():
                w += np.float32(0.01)
            acc.write_back("q")
    finally:
        worker.close()


def _train(steps: int) -> dict[str, np.ndarray]:
    acc, opt = _accelerator(False, seed=2), Adam(lr=1e-3)
    for update in range(steps):
        dqn_update(acc, opt, _batch(np.random.default_rng(100 + update)), update=update,
                   delta=1.0, max_grad_norm=10.0, weight_clip_std=3.0, berry_p=0.02,
                   perturb_activations=True, seed=7)
        if update == 2:
            acc.sync_target()
    return {k: v.copy() for k, v in acc.nets["q"].params().items()}


def test_updates_with_the_worker_equal_updates_on_one_core(monkeypatch):
    with_worker = _train(5)
    assert update_module._workers, "two cores here: the perturbed passes ran in the worker"
    monkeypatch.setattr(update_module, "available_cores", lambda: 1)
    one_core = _train(5)
    assert all(np.array_equal(with_worker[k], v) for k, v in one_core.items())


def test_a_failed_pass_is_reported_and_the_worker_goes_on():
    acc = _accelerator(False)
    worker = PerturbedPassWorker(acc)
    try:
        bad = _batch(np.random.default_rng(0))
        bad["obs"] = {"depth": bad["obs"]["depth"][:, :, :10]}  # no goal, wrong depth
        worker.submit(acc, bad, 1.0, 0.05, 3, 0, False)
        with pytest.raises(RuntimeError, match="perturbed-pass worker failed"):
            worker.result()
        worker.submit(acc, _batch(np.random.default_rng(0)), 1.0, 0.05, 3, 0, False)
        loss, _, grads = worker.result()
        assert np.isfinite(loss) and grads
    finally:
        worker.close()


PARENT = """
import numpy as np, sys, time
sys.path.insert(0, sys.argv[1])
from conftest import TINY_ARCH
from berry_edge.accelerator import Accelerator
from berry_edge.nn.network import Network
from berry_edge.rl.pass_worker import PerturbedPassWorker
acc = Accelerator()
acc.load(Network(TINY_ARCH, seed=1).astype(np.float32))
worker = PerturbedPassWorker(acc)
print(worker._proc.pid, flush=True)
time.sleep(60)
"""


@pytest.mark.skipif(not os.path.isdir("/proc") or not os.path.isdir("/dev/shm"),
                    reason="Linux: /proc and /dev/shm")
def test_a_killed_run_leaves_no_worker_and_no_shared_file():
    def ours() -> set[str]:
        return {f for f in os.listdir("/dev/shm") if f.startswith("berry-edge-pass-")}

    before = ours()
    parent = subprocess.Popen([sys.executable, "-c", PARENT, os.path.dirname(__file__)],
                              stdout=subprocess.PIPE, text=True)
    pid = int(parent.stdout.readline())
    assert ours() == before, "the shared file is unlinked once both have mapped it"
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 10
    while _running(pid):
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            pytest.fail("the worker outlived its killed parent")
        time.sleep(0.05)


def _running(pid: int) -> bool:
    """Whether `pid` still runs (an exited, not yet reaped orphan is a zombie: 'Z')."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
