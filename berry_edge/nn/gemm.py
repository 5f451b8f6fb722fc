"""Float GEMM with one summation order on every CPU: the backward pass's and float layers' matmuls.

`matmul(a, b)` is C = A @ B for A (M, K) of any strides and B (K, N), float32 or float64,
with

    c = 0;  c = fma(a[i,k], b[k,j], c) for k = 0, 1, ..., K-1;  C[i, j] = c

one fused multiply-add per k in order (each rounded once, as IEEE 754 defines it), no
reassociation. A BLAS library picks its kernel, its blocking of K and its use of FMA by CPU
(OpenBLAS's Haswell and SkylakeX sgemm differ in the last bits for the same operands), so
training through BLAS gave other weights on an AVX2-only CPU than on an AVX-512 one
(docs/architecture.md §9). Here only the vector width follows the CPU, and the lanes of a
vector are different outputs, so every x86-64 CPU computes the same bits.

The kernel keeps a register tile of C (8 rows x 3 vectors with AVX-512, 6 x 2 with AVX2) for
the whole of K: per k it broadcasts one element of A per row and loads the tile's stretch of
a row of B. The tile body is LLVM
IR (`numba.extending.intrinsic`) because numba cannot hold a vector in a register across a
loop. `matmul_reference` is its plain-numpy twin (one rank-1 update per k, with an exact numpy
emulation of the fused multiply-add), held bit-equal by a test.
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from berry_edge.hw.cpu import target_features
from berry_edge.hw.kernels import block_start

_VECTOR_BYTES = 64 if "avx512f" in target_features() else 32
# tile: _MR rows x _NV vectors of accumulators (24 of AVX-512's 32 registers, 12 of AVX2's 16)
_MR, _NV = (8, 3) if _VECTOR_BYTES == 64 else (6, 2)


def _make_tile(mr: int, masked: bool):
    """Intrinsic tile(a, b, c, i, j, n): c[i:i+mr, j:j+w] = a[i:i+mr] @ b[:, j:j+w] in the
    fixed order, w = _NV vectors; `masked`: only the columns < n are read and written."""

    @intrinsic
    def tile(typingctx, a, b, c, i, j, n):
        sig = types.void(a, b, c, i, j, n)

        def codegen(context, builder, signature, args):
            aty = signature.args[0]
            av, bv, cv = (context.make_array(t)(context, builder, v)
                          for t, v in zip(signature.args[:3], args[:3], strict=True))
            ii, jj, nn = args[3:]
            i1, i8, i32, i64 = (ir.IntType(w) for w in (1, 8, 32, 64))
            elt = context.get_value_type(aty.dtype)
            size = aty.dtype.bitwidth // 8
            lanes = _VECTOR_BYTES // size
            vec = ir.VectorType(elt, lanes)

            def const(x):
                return ir.Constant(i64, x)

            def at(base, off):
                return builder.gep(base, [off])

            kk = cgutils.unpack_tuple(builder, av.shape)[1]
            sa_row, sa_k = cgutils.unpack_tuple(builder, av.strides)
            sb = cgutils.unpack_tuple(builder, bv.strides)[0]
            sc = cgutils.unpack_tuple(builder, cv.strides)[0]
            abase, bbase, cbase = (builder.bitcast(x.data, i8.as_pointer()) for x in (av, bv, cv))
            col = builder.mul(jj, const(size))
            arows = [at(abase, builder.mul(builder.add(ii, const(r)), sa_row)) for r in range(mr)]
            crows = [at(cbase, builder.add(builder.mul(builder.add(ii, const(r)), sc), col))
                     for r in range(mr)]
            bcol = at(bbase, col)
            masks = []
            if masked:
                iota = ir.Constant(ir.VectorType(i64, lanes), list(range(lanes)))
                for v in range(_NV):
                    left = builder.sub(nn, builder.add(jj, const(v * lanes)))
                    splat = builder.insert_element(ir.Constant(ir.VectorType(i64, lanes), None),
                                                   left, ir.Constant(i32, 0))
                    splat = builder.shuffle_vector(
                        splat, splat, ir.Constant(ir.VectorType(i32, lanes), None))
                    masks.append(builder.icmp_signed("<", iota, splat))
                suffix = f"v{lanes}{'f32' if size == 4 else 'f64'}.p0"
                mask_ty = ir.VectorType(i1, lanes)
                mload = cgutils.get_or_insert_function(
                    builder.module, ir.FunctionType(vec, [vec.as_pointer(), i32, mask_ty, vec]),
                    f"llvm.masked.load.{suffix}")
                mstore = cgutils.get_or_insert_function(
                    builder.module,
                    ir.FunctionType(ir.VoidType(), [vec, vec.as_pointer(), i32, mask_ty]),
                    f"llvm.masked.store.{suffix}")

            def vptr(base, v):
                return builder.bitcast(at(base, const(v * lanes * size)), vec.as_pointer())

            zero = ir.Constant(vec, None)
            fma = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(vec, [vec, vec, vec]),
                f"llvm.fma.v{lanes}{'f32' if size == 4 else 'f64'}")
            accs = [[cgutils.alloca_once_value(builder, zero) for _ in range(_NV)]
                    for _ in range(mr)]
            with cgutils.for_range(builder, kk) as loop:
                brow = at(bcol, builder.mul(loop.index, sb))
                if masked:
                    bs = [builder.call(mload, [vptr(brow, v), ir.Constant(i32, size), masks[v],
                                               zero]) for v in range(_NV)]
                else:
                    bs = [builder.load(vptr(brow, v), align=size) for v in range(_NV)]
                for r in range(mr):
                    x = builder.load(builder.bitcast(at(arows[r], builder.mul(loop.index, sa_k)),
                                                     elt.as_pointer()), align=size)
                    xv = builder.insert_element(zero, x, ir.Constant(i32, 0))
                    xv = builder.shuffle_vector(xv, xv, ir.Constant(ir.VectorType(i32, lanes),
                                                                    None))
                    for v in range(_NV):
                        # llvm.fma: a * b + acc rounded once, on every target
                        acc = builder.call(fma, [xv, bs[v], builder.load(accs[r][v])])
                        builder.store(acc, accs[r][v])
            for r in range(mr):
                for v in range(_NV):
                    value = builder.load(accs[r][v])
                    if masked:
                        builder.call(mstore, [value, vptr(crows[r], v), ir.Constant(i32, size),
                                              masks[v]])
                    else:
                        builder.store(value, vptr(crows[r], v), align=size)
            return context.get_dummy_value()

        return sig, codegen

    return tile


_tile_rows, _tile_rows_masked = _make_tile(_MR, False), _make_tile(_MR, True)
_tile_row, _tile_row_masked = _make_tile(1, False), _make_tile(1, True)


@numba.njit(cache=True, nogil=True)
def _panel(a, b, c, j, n, masked):
    # c[:, j:j+w] for every row: tiles of _MR rows (`block_start`), single rows when M < _MR
    m = a.shape[0]
    nb = (m + _MR - 1) // _MR if m >= _MR else 0
    for blk in range(nb):
        i = block_start(blk, nb, m, _MR)
        if masked:
            _tile_rows_masked(a, b, c, i, j, n)
        else:
            _tile_rows(a, b, c, i, j, n)
    for i in range(m if nb == 0 else 0):
        if masked:
            _tile_row_masked(a, b, c, i, j, n)
        else:
            _tile_row(a, b, c, i, j, n)


@numba.njit(cache=True, nogil=True)
def _matmul_nb(a, b, c):
    # a (M, K) any strides, b (K, N) and c (M, N) C-contiguous, M, N >= 1
    n = b.shape[1]
    width = _NV * (_VECTOR_BYTES // b.itemsize)
    full = n - n % width
    for j in range(0, full, width):  # column panels outside: a panel of B is reused by all rows
        _panel(a, b, c, j, n, False)
    if full < n:
        _panel(a, b, c, full, n, True)


def kernel_name() -> str:
    """The float GEMM's tile on this target (for benchmarks and reports)."""
    return f"fixed-order-{8 * _VECTOR_BYTES}bit-{_MR}x{_NV}vec"


_FLOATS = (np.dtype(np.float32), np.dtype(np.float64))


def _operands(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(a), np.asarray(b)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[0]:
        raise ValueError(f"matmul shapes do not match: {a.shape} @ {b.shape}")
    dtype = np.result_type(a, b)
    if dtype not in _FLOATS:
        dtype = np.dtype(np.float64) if dtype.itemsize > 4 else np.dtype(np.float32)
    return a.astype(dtype, copy=False), b.astype(dtype, copy=False)


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """C = A @ B (float32 or float64, as numpy promotes; float16 and integers as float32) in
    the fixed order of the module docstring; `a` may be any strided view (e.g. a transpose)."""
    a, b = _operands(a, b)
    c = np.empty((a.shape[0], b.shape[1]), dtype=a.dtype)
    if c.size:
        _matmul_nb(a, np.ascontiguousarray(b), c)
    return c


def matmul_nt(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """C = A @ B.T for B (N, K) row-major (a Linear layer's x @ W.T), with the bits of
    `matmul(a, b.T)`: computed as (B @ A.T).T, whose every output is the same products
    summed in the same order (fma(a, b, c) = fma(b, a, c)). B's N rows become the kernel's
    long side and A.T (small for a batch) is the only operand copied, where `matmul(a, b.T)`
    would copy all of B.T and stream it once per tile of A's few rows."""
    a, b = _operands(a, np.asarray(b).T)
    return np.ascontiguousarray(matmul(b.T, a.T).T)


def matmul_reference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Plain-numpy twin of `matmul`: C = 0, then C = fma(A[:, k], B[k], C) for k in order."""
    a, b = _operands(a, b)
    c = np.zeros((a.shape[0], b.shape[1]), dtype=a.dtype)
    for k in range(a.shape[1]):
        c = fma_reference(a[:, k, None], b[None, k], c)
    return c


def _two_sum(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # s = RN(x + y) and the exact error x + y - s (Knuth)
    s = x + y
    yy = s - x
    return s, (x - (s - yy)) + (y - yy)


def _add_round_to_odd(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    # x + y rounded to odd: the nearest value if exact, else the neighbour with an odd last bit
    s, err = _two_sum(x, y)
    ints = np.int32 if s.dtype == np.float32 else np.int64
    even = (s.view(ints) & 1) == 0
    toward = np.where(err > 0, np.inf, -np.inf).astype(s.dtype)
    return np.where((err != 0) & even & np.isfinite(s), np.nextafter(s, toward), s)


def fma_reference(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """x * y + z rounded once (a fused multiply-add), elementwise in numpy, float32 or float64.

    numpy has no fma. float32: the product is exact in float64, and the sum rounded to odd in
    float64 then to nearest in float32 is the single rounding (53 >= 24 + 2 bits). float64:
    Boldo and Melquiond's emulation (IEEE Trans. Computers 57(4), 2008): the product split
    exactly (Dekker), the sum of its three parts rounded to odd, then to nearest. Finite
    operands away from overflow and underflow, as the test data are.
    """
    x, y, z = np.broadcast_arrays(*(np.asarray(v) for v in (x, y, z)))
    if x.dtype == np.float32:
        return _add_round_to_odd(x.astype(np.float64) * y, z.astype(np.float64)).astype(
            np.float32)
    split = 2.0**27 + 1.0  # Veltkamp: x = hi + lo with 26-bit halves
    xh = x * split - (x * split - x)
    yh = y * split - (y * split - y)
    xl, yl = x - xh, y - yh
    uh = x * y
    ul = ((xh * yh - uh) + xh * yl + xl * yh) + xl * yl  # x * y = uh + ul exactly
    th, tl = _two_sum(z, uh)
    return th + _add_round_to_odd(tl, ul)
