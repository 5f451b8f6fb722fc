"""The numbers the portable-path test compares between CPU paths (run as a script).

    python tests/portable_probe.py OUT_DIR

prints one JSON object: the pinned evaluation rows (`test_pinned_numbers.CASES`, 2 maps x 2
missions), digests of the Q master weights after 3 classical and 10 BERRY updates of the
C3F2 (p = 1 %, activations perturbed, weights clipped at 3 std; once with the accelerator's
int8 clean pass and per-sample flips, once as the paper's recipe trains: the float clean
pass and flips shared by the batch), and the files of a short
`berry-edge learn` on chip 2 at 0.70 Vmin (400 steps, 75 updates, no guard) written to
OUT_DIR. `test_portable_path.py` runs it once as the machine is and once with
`berry_edge.hw.cpu.AVX2_ENVIRONMENT`.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_pinned_numbers import CASES

LEARN_ARGS = ["learn", "--chip", "chip2", "--vdd", "0.70", "--steps", "400", "--set",
              "learning_starts=100", "--guard-window", "0", "--episodes", "2", "--no-progress"]


def update_digest(float_clean_pass: bool = False) -> str:
    """sha256 (16 hex digits) of the Q master weights after 3 classical + 10 BERRY updates:
    by default the arithmetic the first digest was pinned with (per-sample activation
    flips, the accelerator's clean pass), so a change of semantics elsewhere leaves it as
    it was; `float_clean_pass`: the paper recipe's (`FloatPasses`, shared flips)."""
    from berry_edge.accelerator import Accelerator
    from berry_edge.nn.network import Network
    from berry_edge.nn.optim import Adam
    from berry_edge.nn.policies import ARCHITECTURES
    from berry_edge.rl.float_pass import FloatPasses
    from berry_edge.rl.update import BerryPass, dqn_update

    perturbed = BerryPass(0.01, activations=True, shared_activations=float_clean_pass)
    rng = np.random.default_rng(0)
    acc = Accelerator()
    acc.load(Network(ARCHITECTURES["c3f2"](), seed=0))
    clean = FloatPasses(acc) if float_clean_pass else None
    opt = Adam()
    for update in range(13):
        obs = [{"depth": rng.random((32, 1, 48, 48), dtype=np.float32),
                "goal": rng.uniform(-1, 1, (32, 4)).astype(np.float32)} for _ in range(2)]
        batch = {"obs": obs[0], "next_obs": obs[1], "action": rng.integers(0, 25, 32),
                 "ret": rng.standard_normal(32).astype(np.float32),
                 "discount": np.full(32, 0.98, np.float32)}
        berry = update >= 3
        dqn_update(acc, opt, batch, update=update, delta=1.0, max_grad_norm=10.0,
                   weight_clip_std=3.0 if berry else None, seed=7,
                   berry=perturbed if berry else None, clean=clean)
    digest = hashlib.sha256()
    for name, w in sorted(acc.nets["q"].params().items()):
        digest.update(name.encode() + np.ascontiguousarray(w).tobytes())
    return digest.hexdigest()[:16]


def pinned_rows() -> dict[str, list[dict[str, str]]]:
    from berry_edge.experiments.evaluate import evaluate

    return {name: [{k: str(v) for k, v in row.items()} for row in
                   evaluate(case, maps=2, workers=1)[0]] for name, case in CASES.items()}


def learn_files(out: Path) -> dict[str, str]:
    """The short learn run's text files, and a digest of its learned policy's arrays."""
    from berry_edge.cli import main

    code = main([*LEARN_ARGS, "--out", str(out)])
    if code:
        raise SystemExit(f"learn exited {code}")
    files = {name: (out / name).read_text() for name in ("metrics.csv", "table.txt")}
    with np.load(out / "ondevice.npz", allow_pickle=False) as policy:
        digest = hashlib.sha256()
        for name in sorted(policy.files):
            digest.update(name.encode() + policy[name].tobytes())
    files["ondevice.npz"] = digest.hexdigest()[:16]
    return files


if __name__ == "__main__":
    from berry_edge.hw.cpu import target_features

    print(json.dumps({"avx512f": "avx512f" in target_features(), "update": update_digest(),
                      "float_update": update_digest(float_clean_pass=True),
                      "pinned": pinned_rows(), "learn": learn_files(Path(sys.argv[1]))}))
