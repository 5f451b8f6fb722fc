"""One DQN update on the accelerator, classical or BERRY (the paper's Algorithm 1).

A TD pass: Double-DQN targets y = R + discount * Q_target(s', argmax_a Q(s', a)), the Huber
loss on Q(s, a), and gradients of the float master weights through the weights and
activations the device actually used (`Accelerator.backward`).

BERRY adds a perturbed pass: the quantized weights of both the Q network and the target
network carry fresh random bit errors at rate p (`FreshBitErrors` keyed by the update: one
pattern per network and layer per update, the same for the online passes on s' and on s, the
O(p n) injector), the loss and the gradient are computed again, and the step uses
the average of the clean and perturbed gradients. The master weights stay clean: the errors
live only in the codes read for that pass. With a second core, the perturbed pass runs in a
worker process beside the clean one (`rl.pass_worker`), with the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from berry_edge.accelerator import Accelerator
from berry_edge.blas import available_cores
from berry_edge.hw.biterrors import Corruptor, FreshBitErrors
from berry_edge.nn.losses import huber_loss
from berry_edge.nn.optim import Adam, clip_grad_norm
from berry_edge.rl.pass_worker import PerturbedPassWorker


@dataclass
class UpdateStats:
    loss: float
    q_mean: float
    grad_norm: float


def td_pass(acc: Accelerator, batch: dict, delta: float, errors: Corruptor | None = None
            ) -> tuple[float, float, dict[str, np.ndarray]]:
    """Loss, mean Q(s, a) and master-weight gradients of one TD pass; `errors` (None:
    clean) corrupts every buffer read of its three forward passes."""
    obs, next_obs = batch["obs"], batch["next_obs"]
    rows, action = np.arange(batch["action"].size), batch["action"]

    def forward(o, net):
        return acc.forward(o, net, errors)

    best = np.argmax(forward(next_obs, "q")[0], axis=1)
    y = batch["ret"] + batch["discount"] * forward(next_obs, "target")[0][rows, best]
    q, cache = forward(obs, "q")
    loss, dq_sa = huber_loss(q[rows, action], y.astype(np.float32), delta)
    dq = np.zeros_like(q)
    dq[rows, action] = dq_sa
    return loss, float(q[rows, action].mean()), acc.backward(cache, dq)


def clip_weights(acc: Accelerator, k_std: float | None) -> None:
    """Per-layer clip of the Q network's master weights to +-k x each layer's std."""
    if k_std is None:
        return
    for name, w in acc.nets["q"].params().items():
        if name.endswith(".W"):
            bound = k_std * float(w.std())
            np.clip(w, -bound, bound, out=w)


def dqn_update(acc: Accelerator, opt: Adam, batch: dict, *, update: int, delta: float,
               max_grad_norm: float, weight_clip_std: float | None, berry_p: float | None,
               perturb_activations: bool, seed: int) -> UpdateStats:
    """One optimizer step: clean pass (+ BERRY's perturbed pass), average, clip, step,
    clip the weights, write the new codes back to the weight SRAM."""
    with np.errstate(over="ignore", invalid="ignore"):  # non-finite results are checked below
        return _step(acc, opt, batch, update, delta, max_grad_norm, weight_clip_std, berry_p,
                     perturb_activations, seed)


def perturbed_pass(acc: Accelerator, batch: dict, delta: float, errors: Corruptor
                   ) -> tuple[float, float, dict[str, np.ndarray]]:
    """BERRY's perturbed TD pass (`td_pass` with `errors`), overflow silenced as in the
    update (errstate is per thread and per process)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return td_pass(acc, batch, delta, errors)


_workers: dict[str, PerturbedPassWorker] = {}


def pass_worker(acc: Accelerator) -> PerturbedPassWorker | None:
    """The warm worker process for the perturbed passes of `acc` (error-free hardware, a
    second core), started at the first BERRY update and replaced when an accelerator
    built otherwise comes; None: the pass runs here, after the clean one."""
    if acc.chip is not None or available_cores() < 2:
        return None
    worker = _workers.get("current")
    if worker is None or not worker.matches(acc):
        if worker is not None:
            worker.close()
        worker = _workers["current"] = PerturbedPassWorker(acc)
    return worker


def _step(acc, opt, batch, update, delta, max_grad_norm, weight_clip_std, berry_p,
          perturb_activations, seed) -> UpdateStats:
    worker = pass_worker(acc) if berry_p is not None else None
    if worker is not None:
        worker.submit(acc, batch, delta, berry_p, seed, update, perturb_activations)
    try:
        loss, q_mean, grads = td_pass(acc, batch, delta)
    finally:  # the worker's answer is collected whatever happened here
        perturbed = worker.result() if worker is not None else None
    if berry_p is not None:
        p_loss, p_q, p_grads = perturbed or perturbed_pass(
            acc, batch, delta, FreshBitErrors(berry_p, seed, pass_key=update,
                                              activations=perturb_activations))
        for k, g in grads.items():  # g <- 0.5 * (g + g_perturbed), in place
            np.add(g, p_grads[k], out=g)
            np.multiply(g, 0.5, out=g)
        loss, q_mean = 0.5 * (loss + p_loss), 0.5 * (q_mean + p_q)
    norm = clip_grad_norm(grads, max_grad_norm)
    if not np.isfinite(norm) or not np.isfinite(loss):
        raise FloatingPointError(f"update {update}: loss {loss}, gradient norm {norm}")
    opt.step(acc.nets["q"].params(), grads)
    clip_weights(acc, weight_clip_std)
    acc.write_back("q")
    return UpdateStats(float(loss), q_mean, norm)
