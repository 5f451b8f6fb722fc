"""The standard normal CDF and its inverse (probit), for scalars and numpy arrays.

The BER curves live in probit space; the standard library has the scalar functions and numpy
has none, so this module vectorises them (no SciPy dependency).
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np

_STD = NormalDist()
_cdf = np.vectorize(lambda x: 0.5 * math.erfc(-x / math.sqrt(2.0)), otypes=[np.float64])
_ppf = np.vectorize(_STD.inv_cdf, otypes=[np.float64])


def norm_cdf(x: float | np.ndarray) -> float | np.ndarray:
    """Phi(x), accurate in the far tails (via erfc), elementwise on arrays."""
    if np.ndim(x) == 0:
        return 0.5 * math.erfc(-float(x) / math.sqrt(2.0))
    return _cdf(np.asarray(x, dtype=np.float64))


def probit(p: float | np.ndarray) -> float | np.ndarray:
    """Phi^-1(p) for p in (0, 1), elementwise on arrays."""
    if np.ndim(p) == 0:
        return _STD.inv_cdf(float(p))
    return _ppf(np.asarray(p, dtype=np.float64))
