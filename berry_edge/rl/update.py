"""One DQN update, classical or BERRY (the paper's Algorithm 1).

A TD pass: Double-DQN targets y = R + discount * Q_target(s', argmax_a Q(s', a)), the Huber
loss on Q(s, a), and gradients of the float master weights. The clean pass runs where the
caller says: on the float networks (`rl.float_pass.FloatPasses`, the paper's way) or on the
accelerator (quantization-aware, and always on a faulty chip), whose gradients flow through
the weights and activations the device actually used (`Accelerator.backward`).

BERRY adds a perturbed pass, always on the accelerator: the quantized weights of both the Q
network and the target network carry fresh random bit errors at rate p (`FreshBitErrors`
keyed by the update: one pattern per network and layer per update, the same for the online
passes on s' and on s, the O(p n) injector), the loss and the gradient are computed again,
and the step uses the average of the clean and perturbed gradients. The master weights stay
clean: the errors live only in the codes read for that pass.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cache

import numpy as np

from berry_edge.accelerator import Accelerator
from berry_edge.blas import available_cores
from berry_edge.hw.biterrors import WEIGHTS, Corruptor, FreshBitErrors, Site
from berry_edge.nn.losses import huber_loss
from berry_edge.nn.optim import Adam, clip_grad_norm, std
from berry_edge.rl.float_pass import FloatPasses

Passes = Accelerator | FloatPasses
"""Where a TD pass runs: both have forward(obs, which, errors), backward(cache, dq)."""


@dataclass
class UpdateStats:
    loss: float
    q_mean: float
    grad_norm: float


def td_pass(acc: Passes, batch: dict, delta: float, errors: Corruptor | None = None
            ) -> tuple[float, float, dict[str, np.ndarray]]:
    """Loss, mean Q(s, a) and master-weight gradients of one TD pass on `acc`; `errors`
    (None: clean) corrupts every buffer read of its three forward passes. The pass on s,
    which the gradients differentiate, is the last forward of the Q network."""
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
            bound = k_std * std(w)  # fixed summation order (docs/architecture.md §9)
            np.clip(w, -bound, bound, out=w)


@dataclass(frozen=True)
class BerryPass:
    """BERRY's perturbed pass: bit errors at rate `p` (BErr_p) in the weights, and with
    `activations` in the activation buffer, one mask per layer shared by the batch
    (`shared_activations`, a persistent buffer's kind of fault) or fresh per sample."""

    p: float
    activations: bool = True
    shared_activations: bool = True


def dqn_update(acc: Accelerator, opt: Adam, batch: dict, *, update: int, delta: float,
               max_grad_norm: float, weight_clip_std: float | None, berry: BerryPass | None,
               seed: int, clean: Passes | None = None) -> UpdateStats:
    """One optimizer step: clean pass on `clean` (default: the accelerator), plus BERRY's
    perturbed pass on the accelerator; average, clip, step, clip the weights, write the new
    codes back to the weight SRAM."""
    with np.errstate(over="ignore", invalid="ignore"):  # non-finite results are checked below
        return _step(acc, clean if clean is not None else acc, opt, batch, update, delta,
                     max_grad_norm, weight_clip_std, berry, seed)


def _perturbed_pass(acc: Accelerator, batch: dict, delta: float, errors: Corruptor
                    ) -> tuple[float, float, dict[str, np.ndarray]]:
    with np.errstate(over="ignore", invalid="ignore"):  # errstate is per thread
        return td_pass(acc, batch, delta, errors)


@cache
def _pass_thread() -> ThreadPoolExecutor | None:
    """The thread that runs BERRY's perturbed pass beside the clean one, if there is a
    second core. The passes only read the device (fault-free SRAMs: nothing is written
    until the step) and write their own arrays, and the numba kernels and BLAS release the
    GIL, so each pass computes exactly what it computes alone."""
    return ThreadPoolExecutor(1, "berry-perturbed-pass") if available_cores() > 1 else None


def _draw_target_errors(acc: Accelerator, errors: FreshBitErrors) -> None:
    """The target network's weight errors of the perturbed pass, drawn on this thread while
    the perturbed pass runs its first forward (on Q): that pass then finds the flipped codes
    kept (`FreshBitErrors` returns them for the same read), so the two threads finish
    closer together; the same codes whichever thread draws them."""
    for i, k in acc.gemm_number.items():
        errors(acc.read_weights("target", i), Site("target", WEIGHTS, k, i))


def _step(acc, clean, opt, batch, update, delta, max_grad_norm, weight_clip_std, berry,
          seed) -> UpdateStats:
    perturbed = None
    if berry is not None:
        errors = FreshBitErrors(berry.p, seed, pass_key=update, activations=berry.activations,
                                shared_activations=berry.shared_activations)
        thread = _pass_thread() if acc.chip is None else None
        perturbed = (thread.submit(_perturbed_pass, acc, batch, delta, errors) if thread
                     else None)
        if perturbed is not None:
            _draw_target_errors(acc, errors)
    loss, q_mean, grads = td_pass(clean, batch, delta)
    if berry is not None:
        p_loss, p_q, p_grads = (perturbed.result() if perturbed is not None
                                else td_pass(acc, batch, delta, errors))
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
