"""Same numbers on every x86-64 CPU with AVX2: the code an AVX2-only CPU runs (numba's
target, numpy's SIMD dispatch and OpenBLAS's kernel forced to AVX2, `hw.cpu.AVX2_ENVIRONMENT`)
gives the pinned evaluation rows, the update digest and a short learn run bit for bit as the
machine's own path does. On an AVX2-only machine both runs take the same path, and the
digests and pinned rows still hold them to the committed numbers."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from berry_edge.hw.cpu import AVX2_ENVIRONMENT

pytestmark = pytest.mark.slow

HERE = Path(__file__).resolve().parent
UPDATE_DIGEST = "cb116ccdf7261405"
"""`portable_probe.update_digest()`: the training arithmetic (fixed-order GEMMs and norms,
docs/architecture.md §9). Re-make it only for a change meant to change training's rounding,
and say so."""
FLOAT_UPDATE_DIGEST = "44de0a9888a55b97"
"""`portable_probe.update_digest(float_clean_pass=True)`: the paper recipe's training
arithmetic (the float clean pass, `rl.float_pass`); the same rule."""


def _probe(out: Path, env: dict[str, str]) -> dict:
    result = subprocess.run([sys.executable, str(HERE / "portable_probe.py"), str(out)],
                            env={**os.environ, **env}, capture_output=True, text=True,
                            timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(result.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def probes(tmp_path_factory) -> tuple[dict, dict]:
    out = tmp_path_factory.mktemp("portable")
    return _probe(out / "native", {}), _probe(out / "avx2", AVX2_ENVIRONMENT)


def test_the_avx2_run_took_the_avx2_path(probes):
    assert probes[1]["avx512f"] is False


def test_update_digest_is_the_committed_one_on_both_paths(probes):
    native, avx2 = probes
    assert native["update"] == avx2["update"] == UPDATE_DIGEST
    assert native["float_update"] == avx2["float_update"] == FLOAT_UPDATE_DIGEST


def test_pinned_rows_are_the_same_on_both_paths(probes):
    expected: dict[str, list[dict[str, str]]] = {}
    with (HERE / "data" / "pinned_evaluations.csv").open(newline="") as fh:
        for row in csv.DictReader(fh):
            expected.setdefault(row.pop("case"), []).append(row)
    native, avx2 = probes
    assert native["pinned"] == expected
    assert avx2["pinned"] == expected


def test_short_learn_run_is_the_same_on_both_paths(probes):
    native, avx2 = probes
    assert native["learn"] == avx2["learn"]


def test_kernels_equal_their_twins_on_the_avx2_path():
    """The kernel and twin tests, run again on the AVX2 path (on an AVX-512 machine its
    kernels are otherwise never compiled)."""
    tests = [str(HERE / name) for name in ("test_kernels.py", "test_gemm.py",
                                           "test_update_path_twins.py")]
    result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                             *tests], env={**os.environ, **AVX2_ENVIRONMENT},
                            capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout[-3000:]
