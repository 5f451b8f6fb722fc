"""The numba int8 GEMM is bit-exact against its plain-numpy twin."""

from __future__ import annotations

import ctypes
import mmap
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from berry_edge.hw import kernels
from berry_edge.hw.kernels import gemm_int8, gemm_int8_reference


@settings(max_examples=80, deadline=None)
@given(m=st.integers(1, 200), k=st.integers(1, 300), n=st.integers(1, 90),
       seed=st.integers(0, 2**31))
def test_random_ragged_shapes_both_kernels(m, k, n, seed):
    rng = np.random.default_rng(seed)
    a = rng.integers(-128, 128, (m, k), dtype=np.int8)
    bt = rng.integers(-128, 128, (n, k), dtype=np.int8)
    _both_paths(a, bt)


@pytest.mark.parametrize("va,vb", [(-128, -128), (127, 127), (-128, 127), (127, -128)])
def test_extreme_values(va, vb):
    a = np.full((3, 33), va, dtype=np.int8)
    bt = np.full((5, 33), vb, dtype=np.int8)
    out = gemm_int8(a, bt)
    assert out.dtype == np.int32
    assert (out == 33 * va * vb).all()


def test_accumulation_near_int32_range():
    # 131071 products of (-128)^2 = 2^14 sum to 2^31 - 2^14: one step short of overflow.
    k = 2**17 - 1
    a = np.full((2, k), -128, dtype=np.int8)
    bt = np.full((3, k), -128, dtype=np.int8)
    bt[1] = 127
    out = gemm_int8(a, bt)
    assert out[0, 0] == 2**31 - 2**14
    assert out[0, 1] == -128 * 127 * k
    np.testing.assert_array_equal(out, gemm_int8_reference(a, bt))


def test_wraps_like_int32_past_the_range():
    k = 2**17 + 5
    a = np.full((1, k), -128, dtype=np.int8)
    np.testing.assert_array_equal(gemm_int8(a, a), gemm_int8_reference(a, a))
    assert gemm_int8(a, a)[0, 0] == np.int64(k * 2**14 - 2**32)


def test_non_contiguous_inputs_and_bad_dtypes():
    rng = np.random.default_rng(0)
    a = rng.integers(-128, 128, (40, 30), dtype=np.int8)[::2, ::3]
    bt = rng.integers(-128, 128, (10, 20), dtype=np.int8)[:, ::2]
    np.testing.assert_array_equal(gemm_int8(a, bt), gemm_int8_reference(a, bt))
    with pytest.raises(TypeError):
        gemm_int8(a.astype(np.int16), bt)
    with pytest.raises(ValueError):
        gemm_int8(a, bt[:, :5])


# --- the vpdpbusd kernel (output channels in vector lanes), forced and through dispatch ---

vnni = pytest.mark.skipif(not kernels._HAS_VNNI, reason="host CPU has no AVX-512 VNNI")


def _both_paths(a, bt):
    """Each kernel (where the CPU has it) and the dispatching entry point agree with the oracle."""
    ref = gemm_int8_reference(a, bt)
    np.testing.assert_array_equal(gemm_int8(a, bt), ref)
    np.testing.assert_array_equal(kernels._gemm(a, bt, False), ref)
    if kernels._HAS_VNNI:
        got = kernels._gemm(a, bt, True)
        assert got.dtype == np.int32 and got.shape == ref.shape
        np.testing.assert_array_equal(got, ref)


@vnni
def test_conv_layer_shapes_dispatch_to_the_vnni_kernel():
    for m, k, n in [(15488, 25, 16), (484, 25, 16), (2592, 144, 32), (81, 144, 32),
                    (512, 288, 64), (512, 576, 64), (16, 576, 64), (32, 1028, 1024),
                    (32, 64, 25), (1, 25, 16)]:
        assert kernels.use_vnni(m, k, n)
    for m, k, n in [(1, 1028, 1024), (1, 64, 25), (15, 288, 64)]:
        assert not kernels.use_vnni(m, k, n)


def test_dispatch_without_vnni_falls_back_exactly(monkeypatch):
    # a host without AVX-512 VNNI runs every shape through the dot-product kernel
    monkeypatch.setattr(kernels, "_HAS_VNNI", False)
    assert not kernels.use_vnni(15488, 25, 16)
    rng = np.random.default_rng(3)
    for m, k, n in [(484, 25, 16), (81, 144, 32), (40, 7, 20)]:
        a = rng.integers(-128, 128, (m, k), dtype=np.int8)
        bt = rng.integers(-128, 128, (n, k), dtype=np.int8)
        np.testing.assert_array_equal(gemm_int8(a, bt), gemm_int8_reference(a, bt))


@pytest.mark.parametrize("k", range(1, 41))
def test_small_k_all_channel_tails(k):
    # K not a multiple of 4 (zero-padded packing), N below / not a multiple of 16 (masked
    # stores), N over 64 (several groups of 4 x 16 channels), M tails of every register block
    rng = np.random.default_rng(k)
    for m, n in [(1, 1), (3, 5), (7, 16), (9, 17), (13, 31), (6, 33), (17, 48), (25, 64),
                 (11, 65), (8, 100), (5, 129)]:
        a = rng.integers(-128, 128, (m, k), dtype=np.int8)
        bt = rng.integers(-128, 128, (n, k), dtype=np.int8)
        _both_paths(a, bt)


@pytest.mark.parametrize("n", [16, 32, 40, 64, 80, 130])
def test_row_blocks_and_overlapping_last_block(n):
    # register blocks of 6-8 rows: every M from 1 (single-row tiles) past two blocks (the
    # last partial block overlaps the previous one), 1..4 channel groups and group chunks
    rng = np.random.default_rng(n)
    bt = rng.integers(-128, 128, (n, 37), dtype=np.int8)
    for m in range(1, 20):
        _both_paths(rng.integers(-128, 128, (m, 37), dtype=np.int8), bt)


@pytest.fixture(scope="module")
def guarded_page():
    """A writable page followed by an inaccessible one (Linux): reads past its end fault."""
    if not sys.platform.startswith("linux"):
        pytest.skip("needs mprotect")
    page = mmap.PAGESIZE
    buf = mmap.mmap(-1, 2 * page)
    arr = np.frombuffer(buf, dtype=np.int8)
    libc = ctypes.CDLL(None, use_errno=True)
    libc.mprotect.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    assert libc.mprotect(arr.ctypes.data + page, page, 0) == 0  # PROT_NONE
    yield arr[:page]
    assert libc.mprotect(arr.ctypes.data + page, page, 3) == 0  # PROT_READ | PROT_WRITE


@pytest.mark.parametrize("k", [1, 2, 3, 5, 7, 25, 33, 144])
def test_last_rows_do_not_read_past_a(k, guarded_page):
    # the vnni kernel copies row blocks into its scratch by (masked) 64-byte loads, which must
    # stop at the end of A; the dot-product kernel's 32-byte reads too. A ends at a guard page.
    rng = np.random.default_rng(k)
    for m in (1, 2, 3, 4, 9, 20):
        a = guarded_page[guarded_page.size - m * k:].reshape(m, k)
        a[...] = rng.integers(-128, 128, (m, k), dtype=np.int8)
        bt = rng.integers(-128, 128, (19, k), dtype=np.int8)
        _both_paths(a, bt)


@vnni
@pytest.mark.parametrize("k", [1, 3, 4, 8, 25, 61, 64, 65, 144, 150])
def test_tile_scratch_stays_inside_its_allocation(k, guarded_page):
    # the vnni tiles copy each row block (xor 0x80) into a scratch ending at a guard page
    rng = np.random.default_rng(k)
    size = kernels._scratch_bytes(k)
    assert size <= guarded_page.size
    scratch = guarded_page[guarded_page.size - size:]
    for m, n in [(1, 16), (5, 20), (8, 40), (13, 64), (31, 70)]:
        a = rng.integers(-128, 128, (m, k), dtype=np.int8)
        bt = rng.integers(-128, 128, (n, k), dtype=np.int8)
        pb, corr = kernels._pack_bt(bt)
        out = np.empty((m, n), dtype=np.int32)
        for g0 in range(0, pb.shape[0], 4):
            kernels._ntile_rows(a, scratch, pb, corr, out, m, g0, min(4, pb.shape[0] - g0), n)
        np.testing.assert_array_equal(out, gemm_int8_reference(a, bt))


@pytest.mark.parametrize("va,vb", [(-128, -128), (127, 127), (-128, 127), (127, -128)])
@pytest.mark.parametrize("k", [3, 25, 30])
def test_extreme_values_small_k(va, vb, k):
    a = np.full((37, k), va, dtype=np.int8)
    bt = np.full((20, k), vb, dtype=np.int8)
    _both_paths(a, bt)
    assert (gemm_int8(a, bt) == k * va * vb).all()


@vnni
def test_vnni_wraps_like_int32():
    # all -128: the products sum past 2^31 and the column correction 128 * sum(b) wraps too
    k = 2**17 + 6
    a = np.full((9, k), -128, dtype=np.int8)
    bt = np.full((17, k), -128, dtype=np.int8)
    bt[3] = 127
    out = kernels._gemm(a, bt, True)
    np.testing.assert_array_equal(out, gemm_int8_reference(a, bt))
    assert out[0, 0] == np.int64(k * 2**14 - 2**32)


def test_non_contiguous_inputs_large_m():
    rng = np.random.default_rng(1)
    a = rng.integers(-128, 128, (400, 60), dtype=np.int8)[::2, 3:30]
    bt = rng.integers(-128, 128, (40, 54), dtype=np.int8)[::2, ::2]
    _both_paths(a, bt)
    _both_paths(np.asfortranarray(a), bt.T.copy().T)


def test_plain_vector_tile_without_avx512bw_is_exact(tmp_path):
    # the dot-product tile's plain-IR fallback (no AVX2, AVX-512BW or VNNI), compiled in a
    # fresh process with an empty numba cache so the flag is read at code generation
    script = """
import numpy as np
from berry_edge.hw import kernels
kernels._HAS_AVX512BW = kernels._HAS_VNNI = kernels._HAS_AVX2 = False
rng = np.random.default_rng(3)
for m, k, n in [(1, 1, 1), (5, 31, 3), (9, 32, 4), (17, 33, 9), (8, 100, 5), (3, 1000, 7)]:
    a = rng.integers(-128, 128, (m, k), dtype=np.int8)
    bt = rng.integers(-128, 128, (n, k), dtype=np.int8)
    assert np.array_equal(kernels.gemm_int8(a, bt), kernels.gemm_int8_reference(a, bt))
a = np.full((4, 70000), -128, np.int8)
assert np.array_equal(kernels.gemm_int8(a, a[:3]), kernels.gemm_int8_reference(a, a[:3]))
print("exact")
"""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            env=env, timeout=300)
    assert result.returncode == 0 and "exact" in result.stdout, result.stderr[-2000:]


@pytest.mark.parametrize("seed", range(25))
def test_avx2_pair_kernel_is_exact(seed):
    rng = np.random.default_rng(seed)
    m, n = (int(v) for v in rng.integers(1, 40, 2))
    k = int(rng.integers(1, 70))
    a = rng.integers(-128, 128, (m, k), dtype=np.int8)
    bt = rng.integers(-128, 128, (n, k), dtype=np.int8)
    if seed % 4 == 0:
        a[:] = -128
        bt[:] = -128
    np.testing.assert_array_equal(kernels.gemm_int8_pairs(a, bt),
                                  kernels.gemm_int8_reference(a, bt))


def test_pair_kernel_is_chosen_only_without_vnni_for_small_k_or_many_rows():
    avx2_only = kernels._HAS_AVX2 and not kernels._HAS_VNNI
    assert kernels.use_pairs(15488, 25, 16) == avx2_only
    assert kernels.use_pairs(2592, 144, 32) == avx2_only
    assert not kernels.use_pairs(32, 1028, 1024)
    assert not kernels.use_pairs(81, 288, 32)
