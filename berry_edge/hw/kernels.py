"""int8 x int8 -> int32 GEMM kernels of the emulated systolic array, with numpy twins.

A layer is one GEMM: A (M, K) int8 activations (im2col rows for a convolution) times the
weights B^T given as (N, K) int8 (a convolution's (O, C*R*S) or a linear layer's (out, in),
i.e. the row-major order the weights have in the weight SRAM) -> C (M, N) int32.

Arithmetic is exactly that of a fault-free PE array with int32 accumulators: products are
formed in int32 and summed modulo 2^32 (two's complement wrap, like `np.int32` in numpy).
Integer addition is associative, so the order in which the systolic array folds K and N does
not change a single bit: the kernel is free to use the loop order that runs fastest here.
Cycle and access counts of the array are computed in closed form (`berry_edge.hw.systolic`).

Kernel: register-blocked 4 x 4 output tiles. K is consumed 32 int8 at a time: each chunk of
a row is sign-extended to 32 int16 and multiplied pairwise into 16 int32 lanes
(`pmaddwd`, fused with the accumulate into `vpdpwssd` on AVX-512 VNNI); the 16 vector
accumulators of a tile are folded by one transposing shuffle/add tree into the 16 sums.
int8 * int8 fits int16 and a pair of such products fits int32, so every partial sum is the
exact int32 (wrapping) sum. Numba cannot express vector types, so the tile body is written in
LLVM IR (`numba.extending.intrinsic`); without AVX-512BW the same tile uses plain vector IR
(still exact, slower). A K that is not a multiple of 32 ends with one chunk overlapping the
previous one, its already-summed lanes zeroed; K < 32 zero-pads B^T to 32 columns and reads
A rows 32 bytes at a time (the extra bytes meet the zero columns), rows too close to the end
of A going through the scalar loop.
"""

from __future__ import annotations

import llvmlite.binding as llvm
import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

_VL = 32  # int8 lanes per K chunk: one 512-bit vector of int16 after widening
_W = _VL // 2  # int32 lanes of an accumulator
_HAS_AVX512BW = "avx512bw" in llvm.get_host_cpu_features().flatten()


def _make_tile(mr: int, nr: int):
    """Intrinsic tile(a, bt, out, i, j): out[i:i+mr, j:j+nr] = a[i:i+mr] @ bt[j:j+nr].T.

    The number of K columns summed is bt.shape[1] (>= 32); a rows are read with a's stride.
    """

    @intrinsic
    def tile(typingctx, a, bt, out, i, j):
        sig = types.void(a, bt, out, i, j)

        def codegen(context, builder, signature, args):
            aty, bty, oty = signature.args[:3]
            av = context.make_array(aty)(context, builder, args[0])
            bv = context.make_array(bty)(context, builder, args[1])
            ov = context.make_array(oty)(context, builder, args[2])
            ii, jj = args[3], args[4]
            i8, i16, i32, i64 = (ir.IntType(b) for b in (8, 16, 32, 64))
            v8, v16, v32 = ir.VectorType(i8, _VL), ir.VectorType(i16, _VL), ir.VectorType(i32, _W)

            def const(n):
                return ir.Constant(i64, n)

            def lanes(idx):
                return ir.Constant(ir.VectorType(i32, len(idx)), list(idx))

            kk = cgutils.unpack_tuple(builder, bv.shape)[1]
            sa = cgutils.unpack_tuple(builder, av.strides)[0]
            sb = cgutils.unpack_tuple(builder, bv.strides)[0]
            so = cgutils.unpack_tuple(builder, ov.strides)[0]

            def row(arr, start, r, stride):
                base = builder.bitcast(arr.data, i8.as_pointer())
                return builder.gep(base, [builder.mul(builder.add(start, const(r)), stride)])

            arow = [row(av, ii, r, sa) for r in range(mr)]
            brow = [row(bv, jj, c, sb) for c in range(nr)]
            accs = [[cgutils.alloca_once_value(builder, ir.Constant(v32, None))
                     for _ in range(nr)] for _ in range(mr)]
            if _HAS_AVX512BW:
                madd_fn = cgutils.get_or_insert_function(
                    builder.module, ir.FunctionType(v32, [v16, v16]),
                    "llvm.x86.avx512.pmaddw.d.512")

                def madd(x, y):
                    return builder.call(madd_fn, [x, y])
            else:
                even, odd = lanes(range(0, _VL, 2)), lanes(range(1, _VL, 2))

                def madd(x, y):
                    def half(v, sel):
                        return builder.sext(builder.shuffle_vector(v, v, sel), v32)
                    return builder.add(builder.mul(half(x, even), half(y, even)),
                                       builder.mul(half(x, odd), half(y, odd)))

            def load(ptr, off):
                p = builder.bitcast(builder.gep(ptr, [off]), v8.as_pointer())
                return builder.load(p, align=1)

            def step(off, mask=None):
                xs = []
                for r in range(mr):
                    x = load(arow[r], off)
                    if mask is not None:
                        x = builder.select(mask, x, ir.Constant(v8, None))
                    xs.append(builder.sext(x, v16))
                ys = [builder.sext(load(brow[c], off), v16) for c in range(nr)]
                for r in range(mr):
                    for c in range(nr):
                        acc = builder.add(builder.load(accs[r][c]), madd(xs[r], ys[c]))
                        builder.store(acc, accs[r][c])

            with cgutils.for_range(builder, builder.udiv(kk, const(_VL))) as loop:
                step(builder.mul(loop.index, const(_VL)))
            rem = builder.urem(kk, const(_VL))
            with builder.if_then(builder.icmp_unsigned("!=", rem, const(0))):
                # the last chunk overlaps the previous one; the lanes already summed are zeroed
                skip = builder.sub(const(_VL), rem)
                vskip = builder.insert_element(ir.Constant(ir.VectorType(i64, _VL), None), skip,
                                               ir.Constant(i32, 0))
                vskip = builder.shuffle_vector(vskip, vskip, lanes([0] * _VL))
                iota = ir.Constant(ir.VectorType(i64, _VL), list(range(_VL)))
                step(builder.sub(kk, const(_VL)), builder.icmp_unsigned(">=", iota, vskip))

            def out_row(r):
                p = row(ov, ii, r, so)
                return builder.gep(builder.bitcast(p, i32.as_pointer()), [jj])

            if mr * nr == _W:
                # transposing tree: 16 accumulators -> one vector holding the 16 sums in order
                vs = [builder.load(accs[r][c]) for r in range(mr) for c in range(nr)]
                b = _W
                while len(vs) > 1:
                    lo = [blk * b + t for blk in range(_W // b) for t in range(b // 2)]
                    hi = [x + b // 2 for x in lo]
                    lo, hi = lo + [x + _W for x in lo], hi + [x + _W for x in hi]
                    vs = [builder.add(builder.shuffle_vector(x, y, lanes(lo)),
                                      builder.shuffle_vector(x, y, lanes(hi)))
                          for x, y in zip(vs[::2], vs[1::2], strict=True)]
                    b //= 2
                vrow = ir.VectorType(i32, nr)
                for r in range(mr):
                    part = builder.shuffle_vector(vs[0], vs[0], lanes(range(r * nr, r * nr + nr)))
                    builder.store(part, builder.bitcast(out_row(r), vrow.as_pointer()), align=4)
            else:
                red = cgutils.get_or_insert_function(
                    builder.module, ir.FunctionType(i32, [v32]), f"llvm.vector.reduce.add.v{_W}i32")
                for r in range(mr):
                    p = out_row(r)
                    for c in range(nr):
                        builder.store(builder.call(red, [builder.load(accs[r][c])]),
                                      builder.gep(p, [const(c)]))
            return context.get_dummy_value()

        return sig, codegen

    return tile


_tile44 = _make_tile(4, 4)
_tile14 = _make_tile(1, 4)
_tile41 = _make_tile(4, 1)
_tile11 = _make_tile(1, 1)


@numba.njit(cache=True, inline="always")
def _dot_int8(x: np.ndarray, y: np.ndarray) -> np.int32:
    acc = np.int32(0)
    for k in range(x.shape[0]):
        acc = np.int32(acc + np.int32(x[k]) * np.int32(y[k]))
    return acc


@numba.njit(cache=True)
def _gemm_int8_numba(a: np.ndarray, bt: np.ndarray, out: np.ndarray) -> None:
    # a (M, K) and bt (N, Kb) C-contiguous, Kb = max(K, 32) (bt zero-padded when K < 32).
    # Single-threaded on purpose: on this 2-core machine `parallel=True` (OpenMP layer) was
    # no faster and its spinning threads slowed the float32 BLAS of the backward pass.
    m, k = a.shape
    n = bt.shape[0]
    # rows a tile may read 32 bytes from: all of them when K >= 32, else those whose 32-byte
    # read stays inside A; the rest go through the scalar loop
    mt = m if k >= 32 else max(0, m - (32 + k - 1) // k)
    m4, n4 = mt - mt % 4, n - n % 4
    if bt.shape[0] * bt.shape[1] > a.shape[0] * a.shape[1]:
        # large weights (linear layers): a block of 4 weight rows stays in L1, A streams past
        for j in range(0, n4, 4):
            for i in range(0, m4, 4):
                _tile44(a, bt, out, i, j)
            for i in range(m4, mt):
                _tile14(a, bt, out, i, j)
        for j in range(n4, n):
            for i in range(0, m4, 4):
                _tile41(a, bt, out, i, j)
            for i in range(m4, mt):
                _tile11(a, bt, out, i, j)
    else:
        # small weights (convolutions): all of B^T stays in L1, A rows stream once
        for i in range(0, m4, 4):
            for j in range(0, n4, 4):
                _tile44(a, bt, out, i, j)
            for j in range(n4, n):
                _tile41(a, bt, out, i, j)
        for i in range(m4, mt):
            for j in range(0, n4, 4):
                _tile14(a, bt, out, i, j)
            for j in range(n4, n):
                _tile11(a, bt, out, i, j)
    for i in range(mt, m):
        for j in range(n):
            out[i, j] = _dot_int8(a[i], bt[j])


def _check(a: np.ndarray, bt: np.ndarray) -> None:
    if a.dtype != np.int8 or bt.dtype != np.int8:
        raise TypeError(f"int8 operands expected, got {a.dtype} and {bt.dtype}")
    if a.ndim != 2 or bt.ndim != 2 or a.shape[1] != bt.shape[1]:
        raise ValueError(f"GEMM shapes do not match: A {a.shape}, B^T {bt.shape}")


def gemm_int8(a: np.ndarray, bt: np.ndarray) -> np.ndarray:
    """C = A @ B (int32, wrapping) for A (M, K) int8 and B^T (N, K) int8; numba kernel."""
    _check(a, bt)
    m, k = a.shape
    n = bt.shape[0]
    out = np.empty((m, n), dtype=np.int32)
    if m == 0 or n == 0:
        return out
    if k == 0:
        out[...] = 0
        return out
    if k < _VL:
        btp = np.zeros((n, _VL), dtype=np.int8)
        btp[:, :k] = bt
    else:
        btp = np.ascontiguousarray(bt)
    _gemm_int8_numba(np.ascontiguousarray(a), btp, out)
    return out


def gemm_int8_reference(a: np.ndarray, bt: np.ndarray) -> np.ndarray:
    """Plain-numpy twin of `gemm_int8` (int32 matmul, same wrap-around): the test oracle."""
    _check(a, bt)
    return a.astype(np.int32) @ bt.astype(np.int32).T
