"""int8 x int8 -> int32 GEMM kernels of the emulated systolic array, with numpy twins.

A layer is one GEMM: A (M, K) int8 activations (im2col rows for a convolution) times the
weights B^T given as (N, K) int8 (a convolution's (O, C*R*S) or a linear layer's (out, in),
i.e. the row-major order the weights have in the weight SRAM) -> C (M, N) int32.

Arithmetic is exactly that of a fault-free PE array with int32 accumulators: products are
formed in int32 and summed modulo 2^32 (two's complement wrap, like `np.int32` in numpy).
Integer addition is associative, so the order in which the systolic array folds K and N does
not change a single bit: the kernel is free to use the loop order that runs fastest here.
Cycle and access counts of the array are computed in closed form (`berry_edge.hw.systolic`).

Three kernels, all exact; numba cannot express vector types, so their tile bodies are LLVM IR
(`numba.extending.intrinsic`).

Dot-product kernel (any x86-64; the only one without AVX-512 VNNI): register-blocked output
tiles of MR x NR = one accumulator per int32 lane (4 x 4 with AVX-512BW, 2 x 4 with AVX2, whose
16 vector registers would spill 16 accumulators). K is consumed VL int8 at a time (32 with
AVX-512BW, 16 with AVX2): each chunk of a row is sign-extended to VL int16 and multiplied
pairwise into VL / 2 int32 lanes (`pmaddwd`, fused with the accumulate into `vpdpwssd` on
VNNI); the accumulators of a tile are folded by one transposing shuffle/add tree into its
sums. int8 * int8 fits int16 and a pair of such products fits int32, so every partial sum is
the exact int32 (wrapping) sum. Without AVX2 the same tile uses plain vector IR (slower). A K
that is not a multiple of VL ends with one chunk overlapping the previous one, its
already-summed lanes zeroed; K < VL zero-pads B^T to VL columns and reads A rows VL bytes at a
time (the extra bytes meet the zero columns), rows too close to the end of A going through the
scalar loop. For small K the reduction tree costs as much as the products, which is why
convolutions get the second kernel where there is VNNI.

Channel kernel (AVX-512 VNNI): 16 output channels per vector, no reduction at all. B^T is
repacked on every call into pb (ceil(N/16), ceil(K/4), 16) int32, pb[g, q, l] = the 4 bytes
b[16g + l, 4q:4q+4] (zero past K and N): one AVX-512 gather per 16 words, each channel group
contiguous (one pb row per q puts the rows 4 KiB apart when N = 1024, measured 2x slower).
Each register block of A rows (6-8 rows x up to 4 groups) is first copied, xor 0x80
(a + 128 as u8), into a small scratch by 64-byte (masked) loads, one block ahead of its use;
4-byte words of it are broadcast to 16 lanes and `vpdpbusd` (u8 x s8, 4 products into each
int32 lane, wrapping, NOT the saturating vpdpbusds) adds them times pb[g, q]. The
accumulators start at -128 * sum_k b[n, k] (summed by vpdpbusd while packing), which removes
the +128 exactly (mod 2^32). A word may run up to 3 bytes past a row end, into the next row
or the scratch's zero padding, where the weights are zero; nothing past A is read. A last
partial row block overlaps the previous one; masked stores where N is not a multiple of 16.
Why the scratch: xor on each broadcast word costs a port-5 op per word (10-20% slower), the
same xor on the broadcast vector is rewritten by LLVM 22 into a form its x86 code generation
never finishes (the compile "hang" of an earlier attempt). Why one block ahead: words right
behind the copy's stores stalled on store forwarding when K = 25.

Dispatch (`use_vnni`): the channel kernel when VNNI is present and (K < 32 or M >= 16),
else the dot-product kernel. Measured on a grid M 1..24 x K 25..1028 x N 16..1024 (and the
layer shapes of benchmarks/bench_gemm.py): from M = 16 rows on the channel kernel won on
every shape (1.0-2.5x), linear layers at batch 32 included; with fewer rows and K >= 32 the
repacking of B^T (~50 us for 1 MiB) is not amortized, so batch-1 linear layers keep the
dot-product kernel. For K < 32 the channel kernel always won (the dot-product tile pads K to
32).

Pair kernel (AVX2 without VNNI, K < 32 or many rows of few channels: `use_pairs`): the
channel kernel's shape with AVX2's vpmaddwd. A and B^T are widened to int16, read as int32
words of two int16: A's rows in one flat buffer (`_widen_rows`; an odd K's last word takes the
next row's first value, which B's zero pad cancels), B^T's rows padded to an even K (`_pairs`)
and regrouped 8 channels per vector; a word of A, broadcast, times a vector of B words gives 8
channels' sums of two products, added into 6 rows x 2 channel groups of
accumulators. No reduction tree and no K padding beyond an even K.
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from berry_edge.hw.cpu import target_features

_FEATURES = target_features()  # of the CPU numba compiles for (berry_edge.hw.cpu)
_HAS_AVX512BW = "avx512bw" in _FEATURES
_HAS_VNNI = _HAS_AVX512BW and "avx512vnni" in _FEATURES
_HAS_AVX2 = "avx2" in _FEATURES
# int8 lanes per K chunk: one vector register of int16 after widening (512 or 256 bits)
_VL = 32 if _HAS_AVX512BW else 16
_W = _VL // 2  # int32 lanes of an accumulator
# the dot-product tile: MR x NR accumulators, MR * NR = _W (one transposing tree); 16 zmm
# on AVX-512, 8 ymm on AVX2 (16 would not fit its 16 registers beside the operands)
_MR, _NR = (4, 4) if _W == 16 else (2, 4)
_NL = 16  # int32 lanes (output channels) of one vpdpbusd accumulator


def _make_tile(mr: int, nr: int):
    """Intrinsic tile(a, bt, out, i, j): out[i:i+mr, j:j+nr] = a[i:i+mr] @ bt[j:j+nr].T.

    The number of K columns summed is bt.shape[1] (>= _VL); a rows are read with a's stride.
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
            elif _HAS_AVX2:  # vpmaddwd: 16 int16 pairs -> 8 int32 lanes
                madd_fn = cgutils.get_or_insert_function(
                    builder.module, ir.FunctionType(v32, [v16, v16]), "llvm.x86.avx2.pmadd.wd")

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


_tile_mn = _make_tile(_MR, _NR)
_tile_1n = _make_tile(1, _NR)
_tile_m1 = _make_tile(_MR, 1)
_tile_11 = _make_tile(1, 1)


def _emit_xor_copy(builder, abase, sa, row, rows, dst) -> None:
    """IR: rows x row stride sa bytes of A from row `row` on, xor 0x80, to dst (zero-padded).

    By 64-byte loads, the last one masked, so nothing past those rows is read; then one more
    64 bytes of zeros, which the word loads that run past a row's end may read. Writes
    dst[0 : L + 128) at most, L = rows * sa.
    """
    i1, i8, i32, i64 = (ir.IntType(b) for b in (1, 8, 32, 64))
    v8 = ir.VectorType(i8, 4 * _NL)

    def const(x):
        return ir.Constant(i64, x)

    length = builder.mul(sa, rows)  # >= 1
    src = builder.gep(abase, [builder.mul(row, sa)])
    mload = cgutils.get_or_insert_function(
        builder.module, ir.FunctionType(v8, [v8.as_pointer(), i32, ir.VectorType(i1, 4 * _NL),
                                             v8]), "llvm.masked.load.v64i8.p0")
    flip8 = ir.Constant(v8, [-128] * (4 * _NL))

    def vp(base, off):
        return builder.bitcast(builder.gep(base, [off]), v8.as_pointer())

    nfull = builder.udiv(builder.sub(length, const(1)), const(64))
    with cgutils.for_range(builder, nfull) as loop:
        off = builder.mul(loop.index, const(64))
        builder.store(builder.xor(builder.load(vp(src, off), align=1), flip8), vp(dst, off),
                      align=1)
    off = builder.mul(nfull, const(64))
    lv = builder.insert_element(ir.Constant(v8, None), builder.trunc(builder.sub(length, off), i8),
                                ir.Constant(i32, 0))  # 1 .. 64 bytes left
    lv = builder.shuffle_vector(lv, lv, ir.Constant(ir.VectorType(i32, 4 * _NL), None))
    mask = builder.icmp_unsigned("<", ir.Constant(v8, list(range(4 * _NL))), lv)
    x = builder.call(mload, [vp(src, off), ir.Constant(i32, 1), mask, ir.Constant(v8, None)])
    builder.store(builder.select(mask, builder.xor(x, flip8), ir.Constant(v8, None)),
                  vp(dst, off), align=1)
    builder.store(ir.Constant(v8, None), vp(dst, builder.add(off, const(64))), align=1)


def _scratch_half(context, builder, sty, s, t):
    """IR: pointer to half t (0 or 1) of the scratch array s, both halves 64-byte aligned."""
    i8, i64 = ir.IntType(8), ir.IntType(64)
    sv = context.make_array(sty)(context, builder, s)
    base = builder.ptrtoint(sv.data, i64)
    base = builder.and_(builder.add(base, ir.Constant(i64, 63)), ir.Constant(i64, -64))
    half = builder.and_(builder.udiv(builder.sub(cgutils.unpack_tuple(builder, sv.shape)[0],
                                                 ir.Constant(i64, 64)), ir.Constant(i64, 2)),
                        ir.Constant(i64, -64))
    return builder.inttoptr(builder.add(base, builder.mul(t, half)), i8.as_pointer())


@intrinsic
def _xor_block(typingctx, a, s, i, rows):
    """Half 0 of the scratch s = a[i:i+rows] xor 0x80 (the first block of `_ntile_rows`)."""
    sig = types.void(a, s, i, rows)

    def codegen(context, builder, signature, args):
        av = context.make_array(signature.args[0])(context, builder, args[0])
        sa = cgutils.unpack_tuple(builder, av.strides)[0]
        dst = _scratch_half(context, builder, signature.args[1], args[1], ir.Constant(sa.type, 0))
        _emit_xor_copy(builder, builder.bitcast(av.data, ir.IntType(8).as_pointer()), sa, args[2],
                       args[3], dst)
        return context.get_dummy_value()

    return sig, codegen


def _make_ntile(mr: int, ng: int):
    """Intrinsic ntile(a, s, t, pb, corr, out, i, inext, g0, n): vpdpbusd tile over channels.

    out[i+r, 16g+l] = corr[16g+l] + sum_q dot4(a[i+r, 4q:4q+4] ^ 0x80, pb[g, q, l]) for
    r < mr and the ng groups g from g0, stored only where 16g+l < n (masked store). pb and
    corr as made by `_pack_group`. The words come from half t of the scratch s, which holds
    rows i .. i+mr-1 xor 0x80 (`_emit_xor_copy`); first rows inext .. are copied into the
    other half for the next tile (none if inext < 0).
    """

    @intrinsic
    def ntile(typingctx, a, s, t, pb, corr, out, i, inext, g0, n):
        sig = types.void(a, s, t, pb, corr, out, i, inext, g0, n)

        def codegen(context, builder, signature, args):
            av, _, _, pv, cv, ov = (context.make_array(ty)(context, builder, v)
                                     if isinstance(ty, types.Array) else None
                                     for ty, v in zip(signature.args[:6], args[:6], strict=True))
            tt = args[2]
            ii, inext, g0, nn = args[6:]
            i1, i8, i32, i64 = (ir.IntType(b) for b in (1, 8, 32, 64))
            v32 = ir.VectorType(i32, _NL)

            def const(x):
                return ir.Constant(i64, x)

            def splat(x, ty, lanes=_NL):
                v = builder.insert_element(ir.Constant(ir.VectorType(ty, lanes), None), x,
                                           ir.Constant(i32, 0))
                return builder.shuffle_vector(v, v, ir.Constant(ir.VectorType(i32, lanes), None))

            def vptr(base, off, ty=v32):
                return builder.bitcast(builder.gep(base, [off]), ty.as_pointer())

            qq = cgutils.unpack_tuple(builder, pv.shape)[1]
            sa = cgutils.unpack_tuple(builder, av.strides)[0]
            sg, sp = cgutils.unpack_tuple(builder, pv.strides)[:2]
            so = cgutils.unpack_tuple(builder, ov.strides)[0]
            abase, pbase, obase = (builder.bitcast(x.data, i8.as_pointer())
                                   for x in (av, pv, ov))
            cur = _scratch_half(context, builder, signature.args[1], args[1], tt)
            nxt = _scratch_half(context, builder, signature.args[1], args[1],
                                builder.sub(const(1), tt))
            # A words are xor 0x80 (a + 128 as u8) in the scratch, not one by one (see the
            # module docstring); the next block is copied one tile ahead, as loads right
            # behind the copy's stores stalled on store forwarding (K = 25).
            with builder.if_then(builder.icmp_signed(">=", inext, const(0))):
                _emit_xor_copy(builder, abase, sa, inext, const(mr), nxt)
            col0 = builder.mul(g0, const(_NL))  # first output channel of the tile
            cbase = builder.gep(builder.bitcast(cv.data, i32.as_pointer()), [col0])
            pcols = [builder.gep(pbase, [builder.mul(builder.add(g0, const(g)), sg)])
                     for g in range(ng)]
            arow = [builder.gep(cur, [builder.mul(const(r), sa)]) for r in range(mr)]
            accs = [[cgutils.alloca_once_value(
                builder, builder.load(vptr(cbase, const(_NL * g)), align=4))
                for g in range(ng)] for r in range(mr)]
            dp = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(v32, [v32, v32, v32]),
                "llvm.x86.avx512.vpdpbusd.512")
            with cgutils.for_range(builder, qq) as loop:
                poff = builder.mul(loop.index, sp)
                bs = [builder.load(vptr(pcols[g], poff), align=4) for g in range(ng)]
                off = builder.mul(loop.index, const(4))
                for r in range(mr):
                    x = builder.load(builder.bitcast(builder.gep(arow[r], [off]), i32.as_pointer()),
                                     align=1)
                    xv = splat(x, i32)  # vpbroadcastd from memory: a load, no port-5 op
                    for g in range(ng):
                        acc = builder.call(dp, [builder.load(accs[r][g]), xv, bs[g]])
                        builder.store(acc, accs[r][g])
            mask_ty = ir.VectorType(i1, _NL)
            mstore = cgutils.get_or_insert_function(
                builder.module,
                ir.FunctionType(ir.VoidType(), [v32, v32.as_pointer(), i32, mask_ty]),
                "llvm.masked.store.v16i32.p0")
            iota = ir.Constant(ir.VectorType(i64, _NL), list(range(_NL)))
            masks = [builder.icmp_signed("<", iota, splat(builder.sub(nn, builder.add(
                col0, const(_NL * g))), i64)) for g in range(ng)]
            orows = [builder.gep(builder.bitcast(builder.gep(obase, [builder.mul(
                builder.add(ii, const(r)), so)]), i32.as_pointer()), [col0]) for r in range(mr)]
            # plain stores when every lane is a real channel, masked ones for a last group
            full = builder.icmp_signed(">=", nn, builder.add(col0, const(_NL * ng)))
            with builder.if_else(full) as (then, otherwise):
                with then:
                    for r in range(mr):
                        for g in range(ng):
                            builder.store(builder.load(accs[r][g]),
                                          vptr(orows[r], const(_NL * g)), align=4)
                with otherwise:
                    for r in range(mr):
                        for g in range(ng):
                            builder.call(mstore, [builder.load(accs[r][g]),
                                                  vptr(orows[r], const(_NL * g)),
                                                  ir.Constant(i32, 4), masks[g]])
            return context.get_dummy_value()

        return sig, codegen

    return ntile


@intrinsic
def _pack_group(typingctx, bt32, pb, corr, g, n):
    """Pack output channels 16g .. 16g+15 of B^T and their corrections, by gather.

    bt32 (N * Q,) int32 is B^T (N, 4Q) as words: pb[g, t, l] = bt32[(16g + l) * Q + t],
    0 for channels >= n; corr[16g + l] = -128 * (sum of the channel's bytes), by vpdpbusd.
    """
    sig = types.void(bt32, pb, corr, g, n)

    def codegen(context, builder, signature, args):
        bv, pv, cv = (context.make_array(t)(context, builder, v)
                      for t, v in zip(signature.args[:3], args[:3], strict=True))
        gg, nn = args[3:]
        i1, i8, i32, i64 = (ir.IntType(b) for b in (1, 8, 32, 64))
        v32 = ir.VectorType(i32, _NL)
        qq = cgutils.unpack_tuple(builder, pv.shape)[1]
        sg, sp = cgutils.unpack_tuple(builder, pv.strides)[:2]
        col0 = builder.mul(gg, ir.Constant(i64, _NL))

        def splat(x):
            v = builder.insert_element(ir.Constant(v32, None), x, ir.Constant(i32, 0))
            return builder.shuffle_vector(v, v, ir.Constant(v32, None))

        chan = builder.add(splat(builder.trunc(col0, i32)), ir.Constant(v32, list(range(_NL))))
        mask = builder.icmp_signed("<", chan, splat(builder.trunc(nn, i32)))
        base = builder.mul(chan, splat(builder.trunc(qq, i32)))  # word index of (chan, t=0)
        gather = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(v32, [v32, i8.as_pointer(), v32,
                                                  ir.VectorType(i1, _NL), i32]),
            "llvm.x86.avx512.mask.gather.dpi.512")
        dp = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(v32, [v32, v32, v32]), "llvm.x86.avx512.vpdpbusd.512")
        bbase = builder.bitcast(bv.data, i8.as_pointer())
        pcol = builder.gep(builder.bitcast(pv.data, i8.as_pointer()), [builder.mul(gg, sg)])
        acc = cgutils.alloca_once_value(builder, ir.Constant(v32, None))
        with cgutils.for_range(builder, qq) as loop:
            idx = builder.add(base, splat(builder.trunc(loop.index, i32)))
            w = builder.call(gather, [ir.Constant(v32, None), bbase, idx, mask,
                                      ir.Constant(i32, 4)])
            dst = builder.gep(pcol, [builder.mul(loop.index, sp)])
            builder.store(w, builder.bitcast(dst, v32.as_pointer()), align=4)
            flip = ir.Constant(v32, [-0x7F7F7F80] * _NL)  # 128 in every byte
            builder.store(builder.call(dp, [builder.load(acc), flip, w]), acc)
        dst = builder.gep(builder.bitcast(cv.data, i32.as_pointer()), [col0])
        builder.store(builder.neg(builder.load(acc)), builder.bitcast(dst, v32.as_pointer()),
                      align=4)
        return context.get_dummy_value()

    return sig, codegen


_NTILE_MR = (8, 8, 6, 6)  # rows per register block for 1..4 channel groups (<= 24 accumulators)


@numba.njit(cache=True, inline="always")
def block_start(b: int, nb: int, m: int, mr: int) -> int:
    """Row of block b of nb over m >= mr rows: full blocks of mr rows, a last partial one
    overlapping the previous (its rows are computed again, with the same values); -1 past
    the last. For numba callers (the tiled kernels here and in `berry_edge.nn.gemm`)."""
    if b >= nb:
        return -1
    return b * mr if (b + 1) * mr <= m else m - mr


def _make_rows(tile, row_tile, mr: int):
    """rows(...): all m rows for one channel-group count, in blocks of mr rows (single-row
    tiles, latency-bound and ~4x slower per row, only when m < mr)."""

    @numba.njit(cache=True, nogil=True)
    def rows(a, s, pb, corr, out, m, g0, n):
        if m >= mr:
            nb = (m + mr - 1) // mr
            _xor_block(a, s, 0, mr)
            for b in range(nb):
                tile(a, s, b % 2, pb, corr, out, block_start(b, nb, m, mr),
                     block_start(b + 1, nb, m, mr), g0, n)
        else:
            _xor_block(a, s, 0, 1)
            for b in range(m):
                row_tile(a, s, b % 2, pb, corr, out, b, b + 1 if b + 1 < m else -1, g0, n)

    return rows


_rows1, _rows2, _rows3, _rows4 = (
    _make_rows(_make_ntile(mr, g + 1), _make_ntile(1, g + 1), mr)
    for g, mr in enumerate(_NTILE_MR))


@numba.njit(cache=True, nogil=True)
def _ntile_rows(a, s, pb, corr, out, m, g0, ng, n):
    # all m rows, channel groups g0 .. g0 + ng - 1 (ng <= 4)
    if ng == 1:
        _rows1(a, s, pb, corr, out, m, g0, n)
    elif ng == 2:
        _rows2(a, s, pb, corr, out, m, g0, n)
    elif ng == 3:
        _rows3(a, s, pb, corr, out, m, g0, n)
    else:
        _rows4(a, s, pb, corr, out, m, g0, n)


@numba.njit(cache=True, nogil=True)
def _pack_bt(bt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # bt (N, K) C-contiguous, K >= 1 -> pb (ceil(N/16), ceil(K/4), 16) int32, corr (16 * that)
    n, k = bt.shape
    q = (k + 3) // 4
    ng = (n + _NL - 1) // _NL
    if k % 4:
        btp = np.zeros((n, 4 * q), dtype=np.int8)
        btp[:, :k] = bt
    else:
        btp = bt
    bt32 = btp.reshape(n * 4 * q).view(np.int32)  # bt32[j * q + t] = b[j, 4t:4t+4]
    pb = np.empty((ng, q, _NL), dtype=np.int32)  # contiguous per channel group
    corr = np.empty(ng * _NL, dtype=np.int32)
    for g in range(ng):
        _pack_group(bt32, pb, corr, g, n)
    return pb, corr


@numba.njit(cache=True, nogil=True)
def _scratch_bytes(k: int) -> int:
    # two tile scratches: copying mr * k bytes writes < mr * k + 128 (`_emit_xor_copy`), and
    # each half is 64-byte aligned and rounded down to 64 bytes (`_scratch_half`)
    return 2 * (max(_NTILE_MR) * k + 256) + 64


@numba.njit(cache=True, nogil=True)
def gemm_int8_vnni_into(a: np.ndarray, bt: np.ndarray, out: np.ndarray) -> None:
    """out (M, N) int32 = A @ B through the VNNI channel kernel, for numba callers that
    fuse the GEMM with its output stage: a (M, K) and bt (N, K) int8 C-contiguous, K >= 1,
    and `use_vnni(M, K, N)` true (`gemm_int8` is the checked entry point)."""
    # Packs B^T, then vpdpbusd tiles over channels.
    m, k = a.shape
    n = bt.shape[0]
    pb, corr = _pack_bt(bt)
    s = np.empty(_scratch_bytes(k), dtype=np.int8)
    for g0 in range(0, pb.shape[0], 4):
        _ntile_rows(a, s, pb, corr, out, m, g0, min(4, pb.shape[0] - g0), n)


_PL = 8  # int32 lanes (output channels) of one AVX2 pair-kernel accumulator
_PAIR_MR, _PAIR_NG = 6, 2  # rows x channel groups per tile: 12 of AVX2's 16 registers


def _make_ptile(mr: int, ng: int):
    """Intrinsic ptile(a16, pb, out, i, g0, n): AVX2 pair tile over channels.

    out[i+r, 8g+l] = sum_q pmaddwd(a16[i+r, 2q:2q+2], pb[g, q, l]) for r < mr and the ng
    groups g from g0, stored where 8g+l < n; a16 holds A widened to int16 (`_widen_rows`:
    a row's last word of an odd K reaches one int16 past it, which meets B's zero pad), pb two
    int16 per int32 word (`_pairs`).
    """

    @intrinsic
    def ptile(typingctx, a16, pb, out, i, g0, n):
        sig = types.void(a16, pb, out, i, g0, n)

        def codegen(context, builder, signature, args):
            av, pv, ov = (context.make_array(t)(context, builder, v)
                          for t, v in zip(signature.args[:3], args[:3], strict=True))
            ii, gg, nn = args[3:]
            i1, i8, i16, i32, i64 = (ir.IntType(b) for b in (1, 8, 16, 32, 64))
            v32, v16 = ir.VectorType(i32, _PL), ir.VectorType(i16, 2 * _PL)

            def const(x):
                return ir.Constant(i64, x)

            def at(base, off):
                return builder.gep(base, [off])

            qq = cgutils.unpack_tuple(builder, pv.shape)[1]
            sa = cgutils.unpack_tuple(builder, av.strides)[0]
            sg, sq = cgutils.unpack_tuple(builder, pv.strides)[:2]
            so = cgutils.unpack_tuple(builder, ov.strides)[0]
            abase, pbase, obase = (builder.bitcast(x.data, i8.as_pointer()) for x in (av, pv, ov))
            arows = [at(abase, builder.mul(builder.add(ii, const(r)), sa)) for r in range(mr)]
            pcols = [at(pbase, builder.mul(builder.add(gg, const(g)), sg)) for g in range(ng)]
            madd = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(v32, [v16, v16]), "llvm.x86.avx2.pmadd.wd")
            accs = [[cgutils.alloca_once_value(builder, ir.Constant(v32, None))
                     for _ in range(ng)] for _ in range(mr)]
            with cgutils.for_range(builder, qq) as loop:
                poff = builder.mul(loop.index, sq)
                bs = [builder.bitcast(builder.load(builder.bitcast(at(pcols[g], poff),
                                                                   v32.as_pointer()), align=4),
                                      v16) for g in range(ng)]
                aoff = builder.mul(loop.index, const(4))
                for r in range(mr):
                    word = builder.load(builder.bitcast(at(arows[r], aoff), i32.as_pointer()),
                                        align=2)
                    xv = builder.insert_element(ir.Constant(v32, None), word,
                                                ir.Constant(i32, 0))
                    xv = builder.bitcast(builder.shuffle_vector(
                        xv, xv, ir.Constant(ir.VectorType(i32, _PL), None)), v16)
                    for g in range(ng):
                        acc = builder.add(builder.load(accs[r][g]),
                                          builder.call(madd, [xv, bs[g]]))
                        builder.store(acc, accs[r][g])
            mstore = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(ir.VoidType(), [v32, v32.as_pointer(), i32,
                                                                ir.VectorType(i1, _PL)]),
                "llvm.masked.store.v8i32.p0")
            iota = ir.Constant(ir.VectorType(i64, _PL), list(range(_PL)))
            col0 = builder.mul(gg, const(_PL))
            for g in range(ng):
                left = builder.sub(nn, builder.add(col0, const(_PL * g)))
                splat = builder.insert_element(ir.Constant(ir.VectorType(i64, _PL), None), left,
                                               ir.Constant(i32, 0))
                splat = builder.shuffle_vector(splat, splat,
                                               ir.Constant(ir.VectorType(i32, _PL), None))
                mask = builder.icmp_signed("<", iota, splat)
                for r in range(mr):
                    orow = at(obase, builder.mul(builder.add(ii, const(r)), so))
                    dst = at(builder.bitcast(orow, i32.as_pointer()),
                             builder.add(col0, const(_PL * g)))
                    builder.call(mstore, [builder.load(accs[r][g]),
                                          builder.bitcast(dst, v32.as_pointer()),
                                          ir.Constant(i32, 4), mask])
            return context.get_dummy_value()

        return sig, codegen

    return ptile


_ptile_rows, _ptile_row = _make_ptile(_PAIR_MR, _PAIR_NG), _make_ptile(1, _PAIR_NG)


@numba.njit(cache=True, nogil=True)
def _pairs(x: np.ndarray) -> np.ndarray:
    # (R, K) int8 -> (R, ceil(K/2)) int32: word t holds x[:, 2t] (low int16) and x[:, 2t+1]
    # (high int16, 0 past K): a widening copy into int16, seen as int32 (little-endian)
    r, k = x.shape
    wide = np.zeros((r, 2 * ((k + 1) // 2)), dtype=np.int16)
    wide[:, :k] = x
    return wide.reshape(-1).view(np.int32).reshape(r, (k + 1) // 2)


@numba.njit(cache=True, nogil=True)
def _widen_rows(x: np.ndarray) -> np.ndarray:
    # (R, K) int8 -> (R, K) int16 rows of one flat buffer with one zero int16 after the last
    # row, so a 4-byte word at any even column is inside the buffer. One flat loop: a copy
    # per row (or a padded row layout) does not vectorize for a K this short.
    r, k = x.shape
    flat = x.reshape(-1)
    wide = np.empty(r * k + 1, dtype=np.int16)
    for t in range(r * k):
        wide[t] = flat[t]
    wide[r * k] = 0
    return wide[:r * k].reshape(r, k)


@numba.njit(cache=True, nogil=True)
def _gemm_int8_pairs_nb(a: np.ndarray, bt: np.ndarray, out: np.ndarray) -> None:
    # out (M, N) = A @ B through the AVX2 pair kernel; a (M, K), bt (N, K) C-contiguous
    m = a.shape[0]
    n = bt.shape[0]
    a16 = _widen_rows(a)
    words = _pairs(bt)  # (N, Q)
    # channel groups contiguous, their count rounded up to whole tiles: a tile's missing
    # group reads zeros and stores nothing (its channels are >= n)
    ng = -(-n // (_PL * _PAIR_NG)) * _PAIR_NG
    pb = np.zeros((ng, words.shape[1], _PL), dtype=np.int32)
    for j in range(n):
        pb[j // _PL, :, j % _PL] = words[j]
    nb = (m + _PAIR_MR - 1) // _PAIR_MR
    for g0 in range(0, ng, _PAIR_NG):
        if m >= _PAIR_MR:
            for b in range(nb):
                _ptile_rows(a16, pb, out, block_start(b, nb, m, _PAIR_MR), g0, n)
        else:
            for i in range(m):
                _ptile_row(a16, pb, out, i, g0, n)


@numba.njit(cache=True, inline="always")
def _dot_int8(x: np.ndarray, y: np.ndarray) -> np.int32:
    acc = np.int32(0)
    for k in range(x.shape[0]):
        acc = np.int32(acc + np.int32(x[k]) * np.int32(y[k]))
    return acc


@numba.njit(cache=True, nogil=True)
def _gemm_int8_numba(a: np.ndarray, bt: np.ndarray, out: np.ndarray) -> None:
    # a (M, K) and bt (N, Kb) C-contiguous, Kb = max(K, _VL) (bt zero-padded when K < _VL).
    # Single-threaded on purpose: on a 2-core machine `parallel=True` (OpenMP layer) was no
    # faster, and its spinning threads slowed the other work of an update.
    m, k = a.shape
    n = bt.shape[0]
    # rows a tile may read _VL bytes from: all of them when K >= _VL, else those whose read
    # stays inside A; the rest go through the scalar loop
    mt = m if k >= _VL else max(0, m - (_VL + k - 1) // k)
    mm, nn = mt - mt % _MR, n - n % _NR
    if bt.shape[0] * bt.shape[1] > a.shape[0] * a.shape[1]:
        # large weights (linear layers): a block of weight rows stays in L1, A streams past
        for j in range(0, nn, _NR):
            for i in range(0, mm, _MR):
                _tile_mn(a, bt, out, i, j)
            for i in range(mm, mt):
                _tile_1n(a, bt, out, i, j)
        for j in range(nn, n):
            for i in range(0, mm, _MR):
                _tile_m1(a, bt, out, i, j)
            for i in range(mm, mt):
                _tile_11(a, bt, out, i, j)
    else:
        # small weights (convolutions): all of B^T stays in L1, A rows stream once
        for i in range(0, mm, _MR):
            for j in range(0, nn, _NR):
                _tile_mn(a, bt, out, i, j)
            for j in range(nn, n):
                _tile_m1(a, bt, out, i, j)
        for i in range(mm, mt):
            for j in range(0, nn, _NR):
                _tile_1n(a, bt, out, i, j)
            for j in range(nn, n):
                _tile_11(a, bt, out, i, j)
    for i in range(mt, m):
        for j in range(n):
            out[i, j] = _dot_int8(a[i], bt[j])


_I8 = np.dtype(np.int8)


def _check(a: np.ndarray, bt: np.ndarray) -> None:
    if a.dtype != np.int8 or bt.dtype != np.int8:
        raise TypeError(f"int8 operands expected, got {a.dtype} and {bt.dtype}")
    if a.ndim != 2 or bt.ndim != 2 or a.shape[1] != bt.shape[1]:
        raise ValueError(f"GEMM shapes do not match: A {a.shape}, B^T {bt.shape}")


def use_vnni(m: int, k: int, n: int) -> bool:
    """The dispatch rule of `gemm_int8` (measured; see the module docstring)."""
    # (the packing gathers B^T words with int32 indices: n * ceil(k / 4) must fit)
    return _HAS_VNNI and (k < _VL or m >= 16) and n * ((k + 3) // 4) < 2**31


def use_pairs(m: int, k: int, n: int) -> bool:
    """The AVX2 pair kernel's dispatch rule: without VNNI, for K < 32, where the dot-product
    tile's 16-int8 chunks pad or overlap K, and for GEMMs of many rows and few channels (the
    convolutions at batch size 32), where the tile's reduction tree costs more than the
    pair kernel's broadcasts; the dot-product tile keeps the linear layers and short-M
    convolutions (measured on an AVX2-only CPU: benchmarks/README.md)."""
    return _HAS_AVX2 and not _HAS_VNNI and (k < 32 or (m >= 512 and n <= 64))


def kernel_name(m: int, k: int, n: int) -> str:
    """Which kernel `gemm_int8` runs for an (M, K) x (K, N) GEMM on this target (for
    benchmarks and reports)."""
    if use_vnni(m, k, n):
        return "vnni-channel"
    if use_pairs(m, k, n):
        return "pairs-avx2"
    isa = "avx512bw" if _HAS_AVX512BW else ("avx2" if _HAS_AVX2 else "plain")
    return f"dot-{isa}-{_MR}x{_NR}"


def gemm_int8(a: np.ndarray, bt: np.ndarray) -> np.ndarray:
    """C = A @ B (int32, wrapping) for A (M, K) int8 and B^T (N, K) int8; numba kernel."""
    # batch-1 layers take a few microseconds: the checks here are the cheap ones, in order
    if (a.dtype is not _I8 or bt.dtype is not _I8 or a.ndim != 2 or bt.ndim != 2
            or a.shape[1] != bt.shape[1]):
        _check(a, bt)
    m, k = a.shape
    n = bt.shape[0]
    if m and n and k and use_vnni(m, k, n):
        out = np.empty((m, n), dtype=np.int32)
        gemm_int8_vnni_into(np.ascontiguousarray(a), np.ascontiguousarray(bt), out)
        return out
    if m and n and k and use_pairs(m, k, n):
        return gemm_int8_pairs(a, bt)
    return _gemm(a, bt, False)


def gemm_int8_pairs(a: np.ndarray, bt: np.ndarray) -> np.ndarray:
    """C = A @ B through the AVX2 pair kernel (any target with AVX2; `gemm_int8` chooses it
    by `use_pairs`), for checked operands with M, N, K >= 1."""
    out = np.empty((a.shape[0], bt.shape[0]), dtype=np.int32)
    _gemm_int8_pairs_nb(np.ascontiguousarray(a), np.ascontiguousarray(bt), out)
    return out


def _gemm(a: np.ndarray, bt: np.ndarray, vnni: bool) -> np.ndarray:
    # gemm_int8 on checked operands with the kernel chosen (tests force each one)
    m, k = a.shape
    n = bt.shape[0]
    out = np.empty((m, n), dtype=np.int32)
    if m == 0 or n == 0:
        return out
    if k == 0:
        out[...] = 0
        return out
    if vnni:
        gemm_int8_vnni_into(np.ascontiguousarray(a), np.ascontiguousarray(bt), out)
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
