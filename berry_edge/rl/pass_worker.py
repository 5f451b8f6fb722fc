"""BERRY's perturbed pass in a worker process, beside the clean pass in this one.

Run on two threads of one process, the two passes of a BERRY update each ran 20-25 % slower
than alone: every numba kernel and BLAS call hands the GIL over, and each hand-over may
wait for the other thread. Two processes do not wait for each other. The worker holds a
replica of the error-free accelerator (the same architecture, layout and decoding); for each
update it gets the weight SRAM's image (every code of both networks), the scales and
biases, the batch and the bit-error key, runs `td_pass` with `FreshBitErrors` keyed by the
update, and hands back the loss, the mean Q and the gradients. The gradients are bit for bit
those of the same pass on a thread: the same codes, scales, biases, batch and error draws,
one BLAS thread.

The worker is a plain `python -m berry_edge.rl.pass_worker` child (not a multiprocessing
one, which would import the caller's main script again), in its own process group (Ctrl-C
is the parent's to handle). Transport: the SRAM image and the gradients live in one file
mapped by both processes (in /dev/shm where there is one), unlinked as soon as the worker
has mapped it, so a killed run leaves nothing behind; the small messages are pickled over
a socket pair. A worker whose parent dies reads end-of-file and exits.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import traceback
from collections.abc import Mapping
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

import berry_edge
from berry_edge.accelerator import Accelerator
from berry_edge.blas import one_blas_thread
from berry_edge.hw.biterrors import FreshBitErrors
from berry_edge.nn.network import Network


def _is_weight(name: str) -> bool:
    return name.endswith(".W")


def _spec(acc: Accelerator) -> dict[str, Any]:
    """What a replica of the error-free `acc` is built from."""
    return {"arch": acc.nets["q"].arch, "weight_offset": acc.weight_offset,
            "unsigned_activations": acc.unsigned_activations,
            "nonnegative_inputs": list(acc.nonnegative_inputs)}


def _grad_layout(net: Network) -> list[tuple[str, tuple[int, ...], int]]:
    """(name, shape, float32 offset) of every parameter's gradient in the shared file."""
    layout, offset = [], 0
    for name, p in net.params().items():
        layout.append((name, p.shape, offset))
        offset += p.size
    return layout


def _views(mapped: np.ndarray, image_bytes: int, layout: list[tuple[str, tuple[int, ...], int]]
           ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    grads = mapped[image_bytes:].view(np.float32)
    return mapped[:image_bytes], {name: grads[offset:offset + int(np.prod(shape))]
                                  .reshape(shape) for name, shape, offset in layout}


def _file_bytes(image_bytes: int, layout: list[tuple[str, tuple[int, ...], int]]) -> int:
    _, shape, offset = layout[-1]
    return image_bytes + 4 * (offset + int(np.prod(shape)))


class PerturbedPassWorker:
    """A warm worker process that runs BERRY's perturbed pass for the accelerators built
    like the one it was started for (`matches`)."""

    def __init__(self, acc: Accelerator) -> None:
        self.spec = _spec(acc)
        self.image_bytes = acc.weight_sram.size
        layout = _grad_layout(acc.nets["q"])
        folder = "/dev/shm" if os.path.isdir("/dev/shm") else None
        fd, path = tempfile.mkstemp(prefix="berry-edge-pass-", dir=folder)
        try:
            os.ftruncate(fd, _file_bytes(self.image_bytes, layout))
            mapped = np.memmap(path, dtype=np.uint8, mode="r+")
            self._proc, self._conn = _start_worker()
            self._conn.send((path, self.spec, layout))
            self._receive()  # the worker has mapped the file
        finally:
            os.close(fd)
            os.unlink(path)
        self._image, self._grads = _views(mapped, self.image_bytes, layout)

    def matches(self, acc: Accelerator) -> bool:
        return _spec(acc) == self.spec and acc.weight_sram.size == self.image_bytes

    def submit(self, acc: Accelerator, batch: Mapping[str, Any], delta: float, p: float,
               seed: int, update: int, activations: bool) -> None:
        """Starts the perturbed pass of update `update` on the weights `acc` holds now."""
        self._image[:] = acc.weight_sram.read(0, self.image_bytes)
        biases = {which: {k: v for k, v in net.params().items() if not _is_weight(k)}
                  for which, net in acc.nets.items()}
        self._conn.send((acc.scales, biases, dict(batch), delta, p, seed, update,
                         activations))

    def result(self) -> tuple[float, float, dict[str, np.ndarray]]:
        """Loss, mean Q and gradients of the pass submitted last. The gradients are views
        of the shared file, valid until the next `submit`."""
        loss, q_mean = self._receive()
        return loss, q_mean, self._grads

    def _receive(self) -> Any:
        try:
            kind, value = self._conn.recv()
        except EOFError:
            raise RuntimeError(f"the perturbed-pass worker exited (code "
                               f"{self._proc.wait()})") from None
        if kind == "error":
            raise RuntimeError(f"the perturbed-pass worker failed:\n{value}")
        return value

    def close(self) -> None:
        try:
            self._conn.send(None)
        except OSError:
            pass
        try:
            self._proc.wait(5)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._conn.close()


def _start_worker() -> tuple[subprocess.Popen, Connection]:
    """The worker process and this end of its socket pair."""
    mine, theirs = socket.socketpair()
    env = dict(os.environ)  # the worker imports this very package
    root = str(Path(berry_edge.__file__).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    with theirs:
        proc = subprocess.Popen([sys.executable, "-m", "berry_edge.rl.pass_worker",
                                 str(theirs.fileno())], pass_fds=(theirs.fileno(),),
                                env=env, process_group=0)
    return proc, Connection(mine.detach())


def _serve(conn: Connection) -> None:
    """The worker's loop: one perturbed pass per message, until None or end-of-file."""
    from berry_edge.rl.update import perturbed_pass

    try:
        path, spec, layout = conn.recv()
        acc = Accelerator(None, weight_offset=spec["weight_offset"],
                          unsigned_activations=spec["unsigned_activations"],
                          nonnegative_inputs=spec["nonnegative_inputs"])
        acc.load(Network(spec["arch"], seed=None).astype(np.float32))
        mapped = np.memmap(path, dtype=np.uint8, mode="r+")
        image, grads_out = _views(mapped, acc.weight_sram.size, layout)
    except Exception:  # reported to the parent, which raises it
        conn.send(("error", traceback.format_exc()))
        return
    conn.send(("ready", None))
    with one_blas_thread():
        while True:
            try:
                message = conn.recv()
            except EOFError:  # the parent is gone
                return
            if message is None:
                return
            try:
                scales, biases, batch, delta, p, seed, update, activations = message
                acc.weight_sram.write(0, image)
                acc.scales = scales
                for which, values in biases.items():
                    params = acc.nets[which].params()
                    for k, v in values.items():
                        params[k][...] = v
                errors = FreshBitErrors(p, seed, pass_key=update, activations=activations)
                loss, q_mean, grads = perturbed_pass(acc, batch, delta, errors)
                for k, g in grads.items():
                    grads_out[k][...] = g
                conn.send(("done", (loss, q_mean)))
            except Exception:  # reported to the parent, which raises it
                conn.send(("error", traceback.format_exc()))


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    _serve(Connection(int(sys.argv[1])))
