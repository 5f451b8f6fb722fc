"""One BERRY update (C3F2 or C5F4, batch 32) on the emulated accelerator vs a PyTorch CPU baseline.

    python benchmarks/bench_update.py [--updates 20] [--p 0.01] [--policy c3f2|c5f4]
        [--clean-pass float|int8]

The update (paper Algorithm 1 with Double DQN, 1-step for brevity): berry-edge runs the
library's `berry_edge.rl.update.dqn_update` as training does: a clean pass (Q on s with
backward, Q on s' for the argmax, target on s') and a perturbed pass with fresh random bit
errors at rate p on the int8 codes of the Q and target weights (the same three forwards; the
two passes run on two threads when there are two cores), gradients averaged, norm clipped at
10, Adam step, re-quantize and write the Q codes back. The clean pass runs on the float
networks (`--clean-pass float`, the paper's recipe and training's default) or through the
int8 accelerator (`int8`, the quantization-aware variant). The PyTorch twin takes the
perturbed pass's argmax from the clean pass (one forward fewer, in its favour). berry-edge
runs every int8 weight read through the emulated weight SRAM; PyTorch runs the same
algorithm with fake quantization (per-tensor weights, per-sample activations) where
berry-edge is int8, and XOR bit flips on uint8 views of the codes. PyTorch is the optional
`bench` extra.

OpenBLAS is pinned to one thread (OPENBLAS_NUM_THREADS=1 unless set): on this 2-core machine,
once numba is imported, 2-thread OpenBLAS calls stall for milliseconds each and the update
runs 5x slower (2 vs 10 updates/s). PyTorch runs in a child process that never imports
numba, with 1 and with 2 threads; the faster is the baseline (on this VM 2-thread PyTorch
was 3x slower than 1-thread, the same thread hand-over stall).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy is imported

import argparse
import multiprocessing
import time

import numpy as np

from berry_edge.nn.network import Network
from berry_edge.nn.optim import Adam
from berry_edge.nn.policies import ARCHITECTURES

GAMMA = 0.98


def make_batch(rng: np.random.Generator, batch: int = 32) -> dict[str, np.ndarray]:
    def obs() -> dict[str, np.ndarray]:
        return {"depth": rng.random((batch, 1, 48, 48), dtype=np.float32),
                "goal": rng.uniform(-1, 1, (batch, 4)).astype(np.float32)}

    return {"s": obs(), "s2": obs(), "a": rng.integers(0, 25, batch),
            "r": rng.standard_normal(batch).astype(np.float32),
            "done": (rng.random(batch) < 0.1).astype(np.float32)}


def berry_update(acc, opt: Adam, b: dict, p: float, seed: int, clean) -> float:
    """One update through the library's `dqn_update`, as training runs it, its clean pass on
    `clean` (numba is imported only in the parent process)."""
    from berry_edge.rl.update import BerryPass, dqn_update

    batch = {"obs": b["s"], "next_obs": b["s2"], "action": b["a"], "ret": b["r"],
             "discount": (GAMMA * (1 - b["done"])).astype(np.float32)}
    return dqn_update(acc, opt, batch, update=seed, delta=1.0, max_grad_norm=10.0,
                      weight_clip_std=None, berry=BerryPass(p, activations=False),
                      seed=0, clean=clean).loss


def torch_update_fn(arch: dict, params: dict[str, np.ndarray], p: float, float_clean: bool):
    import torch
    import torch.nn.functional as tf

    torch.manual_seed(0)
    q = {k: torch.tensor(v, requires_grad=True) for k, v in params.items()}
    tgt = {k: torch.tensor(v) for k, v in params.items()}
    opt = torch.optim.Adam(list(q.values()), lr=2.5e-4, eps=1e-4)

    def flip(codes: torch.Tensor) -> torch.Tensor:
        u8 = codes.view(torch.uint8).flatten()
        n_bits = u8.numel() * 8
        count = int(torch.distributions.Binomial(n_bits, torch.tensor(p)).sample())
        pos = torch.randint(0, n_bits, (count,))
        mask = torch.zeros(u8.numel(), dtype=torch.uint8)
        mask.index_put_((pos // 8,), (1 << (pos % 8)).to(torch.uint8), accumulate=False)
        return (u8 ^ mask).view(torch.int8).view(codes.shape)

    def fq_weight(w: torch.Tensor, errors: bool) -> torch.Tensor:
        s = w.detach().abs().max() / 127
        codes = torch.clamp(torch.round(w.detach() / s), -127, 127).to(torch.int8)
        if errors:
            codes = flip(codes)
        return w + (codes.float() * s - w).detach()  # straight-through

    def fq_act(x: torch.Tensor) -> torch.Tensor:
        flat = x.detach().reshape(x.shape[0], -1)
        s = (flat.abs().amax(1).clamp_min(1e-12) / 127).reshape(-1, *([1] * (x.dim() - 1)))
        return x + (torch.clamp(torch.round(x.detach() / s), -127, 127) * s - x).detach()

    def forward(w: dict, obs: dict, errors: bool) -> torch.Tensor:
        quantized = errors or not float_clean  # the paper's clean pass is float
        x = obs["depth"]
        for i, spec in enumerate(arch["layers"]):
            kind = spec["type"]
            if kind in ("conv2d", "linear"):
                xq, wq = ((fq_act(x), fq_weight(w[f"{i}.W"], errors)) if quantized
                          else (x, w[f"{i}.W"]))
            if kind == "conv2d":
                x = tf.conv2d(xq, wq, w[f"{i}.b"], stride=spec["stride"],
                              padding=spec["padding"])
            elif kind == "linear":
                x = tf.linear(xq, wq, w[f"{i}.b"])
            elif kind == "relu":
                x = torch.relu(x)
            elif kind == "maxpool2d":
                x = tf.max_pool2d(x, spec["kernel"])
            elif kind == "flatten":
                x = x.flatten(1)
            else:
                x = torch.cat([x, obs[spec["key"]]], 1)
        return x

    def update(b: dict) -> float:
        s = {k: torch.from_numpy(v) for k, v in b["s"].items()}
        s2 = {k: torch.from_numpy(v) for k, v in b["s2"].items()}
        a, r = torch.from_numpy(b["a"]), torch.from_numpy(b["r"])
        done = torch.from_numpy(b["done"])
        opt.zero_grad()
        with torch.no_grad():
            a2 = forward(q, s2, False).argmax(1)
        total = 0.0
        for errors in (False, True):
            with torch.no_grad():
                q_next = forward(tgt, s2, errors).gather(1, a2[:, None])[:, 0]
                target = r + GAMMA * (1 - done) * q_next
            pred = forward(q, s, errors).gather(1, a[:, None])[:, 0]
            loss = 0.5 * tf.smooth_l1_loss(pred, target)
            loss.backward()
            total += float(loss.detach())
        torch.nn.utils.clip_grad_norm_(list(q.values()), 10.0)
        opt.step()
        return total

    return update


def torch_rate(updates: int, p: float, threads: int, policy: str, float_clean: bool
               ) -> tuple[str, float]:
    """PyTorch updates/s on the same batches, in a fresh process without numba."""
    import torch

    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    batches = [make_batch(rng) for _ in range(4)]
    arch = ARCHITECTURES[policy]()
    update = torch_update_fn(arch, Network(arch, seed=0).params(), p, float_clean)
    update(batches[0])
    t = time.perf_counter()
    for i in range(updates):
        update(batches[i % 4])
    rate = updates / (time.perf_counter() - t)
    return f"PyTorch {torch.__version__} ({torch.get_num_threads()} threads)", rate


def main() -> None:
    from berry_edge.accelerator import FAULT_FREE, Accelerator
    from berry_edge.rl.float_pass import FloatPasses

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--p", type=float, default=0.01)
    parser.add_argument("--policy", choices=sorted(ARCHITECTURES), default="c3f2")
    parser.add_argument("--clean-pass", choices=("float", "int8"), default="float",
                        help="where the clean pass runs: on the float networks (the paper's "
                        "recipe, how training runs it) or through the int8 accelerator (the "
                        "quantization-aware variant)")
    args = parser.parse_args()
    float_clean = args.clean_pass == "float"
    try:
        import torch  # noqa: F401
    except ImportError:
        theirs = None
        print("PyTorch not installed (pip install '.[bench]'): no baseline")
    else:
        rates = []
        for threads in (1, 2):
            with multiprocessing.get_context("spawn").Pool(1) as pool:
                name, rate = pool.apply(torch_rate, (args.updates, args.p, threads, args.policy,
                                                     float_clean))
            print(f"{name}: {rate:.1f} updates/s")
            rates.append(rate)
        theirs = max(rates)
    rng = np.random.default_rng(0)
    batches = [make_batch(rng) for _ in range(4)]
    acc = Accelerator.from_spec(FAULT_FREE, Network(ARCHITECTURES[args.policy](), seed=0))
    opt = Adam()
    clean = FloatPasses(acc) if float_clean else acc
    berry_update(acc, opt, batches[0], args.p, seed=0, clean=clean)  # warm-up (numba cache)
    t = time.perf_counter()
    for i in range(args.updates):
        berry_update(acc, opt, batches[i % 4], args.p, seed=i + 1, clean=clean)
    ours = args.updates / (time.perf_counter() - t)
    from berry_edge.hw.cpu import target_features
    from berry_edge.nn.gemm import kernel_name

    isa = [f for f in ("avx2", "avx512f", "avx512bw", "avx512vnni") if f in target_features()]
    print(f"numba target: {os.environ.get('NUMBA_CPU_NAME', 'host')} ({', '.join(isa)}); "
          f"float GEMM {kernel_name()}")
    print(f"berry-edge: {ours:.1f} updates/s ({args.policy.upper()}, batch 32, p={args.p}, "
          f"{args.clean_pass} clean pass)")
    if theirs:
        print(f"ratio berry-edge / best PyTorch: {ours / theirs:.2f}")


if __name__ == "__main__":
    main()
