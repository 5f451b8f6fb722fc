"""Per-layer symmetric 8-bit quantization with rounding (the paper), optional clipping.

codes = rint(clip(w, -c, c) / scale) in [-127, 127] with scale = max|clip(w)| / 127, computed
from the clean master weights; the scale travels with the codes (`QTensor`). Faults may turn a
code into -128; dequantization handles every int8 value. The round-trip error is at most half
a step (scale / 2) for weights inside the clipping range.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numba
import numpy as np

QMAX = 127


@dataclass(frozen=True)
class QTensor:
    """int8 codes and the float scale that turns them back into weights."""

    codes: np.ndarray
    scale: float

    def dequantize(self) -> np.ndarray:
        return dequantize(self.codes, self.scale)


@numba.njit(cache=True, nogil=True)
def peak_bits_nb(bits):
    """max over int32 float bit patterns with the sign bit cleared (max |x| as bits)."""
    top = np.int32(0)
    for k in range(bits.size):
        v = bits[k] & np.int32(0x7FFFFFFF)
        top = v if v > top else top
    return top


def peak_magnitude(w: np.ndarray) -> float:
    """max |w| (NaN if w holds a NaN, 0 if empty). float32 arrays take a numba pass over the
    bit patterns with the sign cleared (integers in the order of the values, NaNs above
    infinity; an integer max vectorises where a float one does not), 3x numpy's
    abs-then-max on the 1 M weights of a write-back; other dtypes take numpy."""
    if not np.size(w):
        return 0.0
    if w.dtype != np.float32:
        return float(np.max(np.abs(w)))
    top = int(peak_bits_nb(np.ascontiguousarray(w).reshape(-1).view(np.int32)))
    return math.nan if top > 0x7F800000 else float(np.int32(top).view(np.float32))


def scale_for(w: np.ndarray, clip: float | None = None) -> float:
    """The symmetric scale of a tensor: max |w| (after clipping) / 127; 1.0 for all zeros."""
    peak = peak_magnitude(w)
    if clip is not None:
        if clip <= 0:
            raise ValueError(f"clip must be positive, got {clip}")
        peak = min(peak, float(clip))
    return peak / QMAX if peak > 0 else 1.0


@numba.njit(cache=True, nogil=True)
def _codes_nb(w, scale, codes):
    for k in range(w.size):
        q = np.rint(np.float64(w[k]) / scale)
        # NaN -> 0 explicitly: a float-to-int cast of NaN is undefined in LLVM, and AVX2 and
        # AVX-512 code gave different codes
        codes[k] = 0 if q != q else (-QMAX if q < -QMAX else (QMAX if q > QMAX else q))


def quantize_codes(w: np.ndarray, scale: float) -> np.ndarray:
    """int8 codes rint(w / scale) saturated to +-127 (division in float64): one numba pass.

    A NaN gets code 0 (the update stops on a NaN loss before it writes one back).
    """
    flat = np.ascontiguousarray(w).reshape(-1)
    if flat.dtype == np.float16:  # numba has no float16; float32 holds it exactly
        flat = flat.astype(np.float32)
    codes = np.empty(flat.size, dtype=np.int8)
    _codes_nb(flat, float(scale), codes)
    return codes.reshape(np.shape(w))


def quantize_codes_reference(w: np.ndarray, scale: float) -> np.ndarray:
    """Plain-numpy twin of `quantize_codes`."""
    w64 = np.asarray(w, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        q = np.clip(np.rint(w64 / scale), -QMAX, QMAX)
    return np.where(np.isnan(q), 0.0, q).astype(np.int8)


def quantize(w: np.ndarray, clip: float | None = None, scale: float | None = None) -> QTensor:
    """Symmetric int8 codes of `w` (values beyond +-clip saturate); `scale` overrides the
    computed one (e.g. to reuse a scale from the protected domain)."""
    s = scale_for(w, clip) if scale is None else float(scale)
    return QTensor(quantize_codes(w, s), s)


@numba.njit(cache=True, nogil=True)
def _dequantize_nb(codes, scale, out):
    for k in range(codes.size):
        out[k] = np.float32(codes[k]) * scale


def dequantize(codes: np.ndarray, scale: float) -> np.ndarray:
    """int8 codes -> float32 weights: code x scale in float32, one numba pass (numpy's
    convert-then-multiply made two over the 1 M weights of a backward pass)."""
    if codes.dtype != np.int8:
        return dequantize_reference(codes, scale)
    flat = np.ascontiguousarray(codes).reshape(-1)
    out = np.empty(flat.size, dtype=np.float32)
    _dequantize_nb(flat, np.float32(scale), out)
    return out.reshape(codes.shape)


def dequantize_reference(codes: np.ndarray, scale: float) -> np.ndarray:
    """Plain-numpy twin of `dequantize`."""
    return codes.astype(np.float32) * np.float32(scale)


def scale_rows(scales: Mapping[int, float]) -> np.ndarray:
    """Per-layer scales {layer: scale} as (layer, scale) float64 rows, by layer: how a
    checkpoint or a policy file stores them (float64 keeps every bit of a scale)."""
    return np.array(sorted(scales.items()), dtype=np.float64).reshape(-1, 2)


def scales_of_rows(rows: np.ndarray) -> dict[int, float]:
    """The {layer: scale} of `scale_rows`."""
    return {int(i): float(scale) for i, scale in rows}
