"""The standard normal CDF and its inverse (probit), for scalars and numpy arrays.

The BER curves live in probit space; the standard library has the scalar functions and numpy
has none. Arrays (one value per SRAM column of a fault map) go through numba loops: the
probit is Wichura's AS241, operation for operation as `statistics.NormalDist.inv_cdf`
computes it, and the CDF is libm's erfc as `math.erfc` calls it, so the loops return the
standard library's values bit for bit (a test holds them equal) at about 100x the speed of
calling it per element.
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np
from numba import njit

_STD = NormalDist()


@njit(cache=True, nogil=True)
def _cdf_nb(x):  # pragma: no cover - numba
    out = np.empty_like(x)
    for i in range(x.size):
        out[i] = 0.5 * math.erfc(-x[i] / math.sqrt(2.0))
    return out


@njit(cache=True, nogil=True)
def _inv_cdf_one(p):  # pragma: no cover - numba
    q = p - 0.5
    if math.fabs(q) <= 0.425:
        r = 0.180625 - q * q
        num = (((((((2.5090809287301226727e+3 * r +
                     3.3430575583588128105e+4) * r +
                     6.7265770927008700853e+4) * r +
                     4.5921953931549871457e+4) * r +
                     1.3731693765509461125e+4) * r +
                     1.9715909503065514427e+3) * r +
                     1.3314166789178437745e+2) * r +
                     3.3871328727963666080e+0) * q
        den = (((((((5.2264952788528545610e+3 * r +
                     2.8729085735721942674e+4) * r +
                     3.9307895800092710610e+4) * r +
                     2.1213794301586595867e+4) * r +
                     5.3941960214247511077e+3) * r +
                     6.8718700749205790830e+2) * r +
                     4.2313330701600911252e+1) * r +
                     1.0)
        return num / den
    r = p if q <= 0.0 else 1.0 - p
    r = math.sqrt(-math.log(r))
    if r <= 5.0:
        r = r - 1.6
        num = (((((((7.7454501427834140764e-4 * r +
                     2.2723844989269184583e-2) * r +
                     2.4178072517745061177e-1) * r +
                     1.2704582524523683826e+0) * r +
                     3.6478483247632046050e+0) * r +
                     5.7694972214606914055e+0) * r +
                     4.6303378461565452959e+0) * r +
                     1.4234371107496835773e+0)
        den = (((((((1.0507500716444168432e-9 * r +
                     5.4759380849953449460e-4) * r +
                     1.5198666563616457197e-2) * r +
                     1.4810397642748007459e-1) * r +
                     6.8976733498510000455e-1) * r +
                     1.6763848301838038494e+0) * r +
                     2.0531916266377588219e+0) * r +
                     1.0)
    else:
        r = r - 5.0
        num = (((((((2.0103343992922881327e-7 * r +
                     2.7115555687434875782e-5) * r +
                     1.2426609473880784386e-3) * r +
                     2.6532189526576123093e-2) * r +
                     2.9656057182850489123e-1) * r +
                     1.7848265399172913358e+0) * r +
                     5.4637849111641143699e+0) * r +
                     6.6579046435011037772e+0)
        den = (((((((2.0442631033899397856e-15 * r +
                     1.4215117583164458887e-7) * r +
                     1.8463183175100546818e-5) * r +
                     7.8686913114561329059e-4) * r +
                     1.4875361290850614852e-2) * r +
                     1.3692988092273580531e-1) * r +
                     5.9983220655588793769e-1) * r +
                     1.0)
    x = num / den
    return -x if q < 0.0 else x


@njit(cache=True, nogil=True)
def _inv_cdf_nb(p):  # pragma: no cover - numba
    out = np.empty_like(p)
    for i in range(p.size):
        out[i] = _inv_cdf_one(p[i])
    return out


def norm_cdf(x: float | np.ndarray) -> float | np.ndarray:
    """Phi(x), accurate in the far tails (via erfc), elementwise on arrays."""
    if np.ndim(x) == 0:
        return 0.5 * math.erfc(-float(x) / math.sqrt(2.0))
    x = np.asarray(x, dtype=np.float64)
    return _cdf_nb(x.reshape(-1)).reshape(x.shape)


def norm_cdf_reference(x: np.ndarray) -> np.ndarray:
    """Plain twin of the array path of `norm_cdf`: `math.erfc` per element."""
    return np.array([0.5 * math.erfc(-v / math.sqrt(2.0)) for v in np.ravel(x)],
                    dtype=np.float64).reshape(np.shape(x))


def probit(p: float | np.ndarray) -> float | np.ndarray:
    """Phi^-1(p) for p in (0, 1), elementwise on arrays."""
    if np.ndim(p) == 0:
        return _STD.inv_cdf(float(p))
    p = np.asarray(p, dtype=np.float64)
    if p.size and not (np.all(p > 0.0) and np.all(p < 1.0)):
        raise ValueError("probit takes probabilities strictly between 0 and 1")
    return _inv_cdf_nb(p.reshape(-1)).reshape(p.shape)


def probit_reference(p: np.ndarray) -> np.ndarray:
    """Plain twin of the array path of `probit`: `NormalDist().inv_cdf` per element."""
    return np.array([_STD.inv_cdf(float(v)) for v in np.ravel(p)],
                    dtype=np.float64).reshape(np.shape(p))
