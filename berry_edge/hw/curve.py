"""Voltage -> bit-error-rate curves: the fraction of faulty SRAM cells at a supply voltage.

`v` is the supply in multiples of V_min (the paper's convention). Three models:

- ``probit_quadratic``: p(v) = Phi((m - v^2) / s - shift). Fitted to the paper's 13-point
  voltage sweep (chip 1): m = 0.35179, s = 0.06979, rms error 0.015 decades.
- ``gaussian_volts``: p(V) = Phi((mu - V) / sigma - shift), V in volts: the textbook physics
  model (cell critical voltages normally distributed). It fits the sweep only within +-34%.
- ``table``: measured (v, p) points, interpolated linearly in probit space (p -> Phi^-1(p)).

`shift` is a per-chip robustness offset in standard deviations: a positive shift moves the
whole curve towards fewer faults, which is how chip 2 is "about 0.27 sigma more robust".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from berry_edge.hw.normal import norm_cdf, probit


@dataclass(frozen=True)
class BerCurve:
    """p(v) for one chip. Built and validated by `berry_edge.hw.chip`."""

    model: str
    params: dict[str, float]
    shift_sigma: float
    vmin_volts: float
    table_vdd_rel: tuple[float, ...] = ()
    table_ber: tuple[float, ...] = ()

    def z(self, vdd_rel: float | np.ndarray) -> float | np.ndarray:
        """Phi^-1(p(v)): the curve in probit space (a cell is faulty iff its latent < z)."""
        v = np.asarray(vdd_rel, dtype=np.float64)
        if self.model == "probit_quadratic":
            z = (self.params["m"] - v * v) / self.params["s"]
        elif self.model == "gaussian_volts":
            volts = v * self.vmin_volts
            z = (self.params["mu_volts"] - volts) / self.params["sigma_volts"]
        else:  # table: linear in probit space; np.interp wants increasing x
            xs = np.asarray(self.table_vdd_rel)
            zs = np.asarray(probit(np.asarray(self.table_ber)))
            order = np.argsort(xs)
            z = np.interp(v, xs[order], zs[order])
        z = z - self.shift_sigma
        return float(z) if np.ndim(z) == 0 else z

    def ber(self, vdd_rel: float | np.ndarray) -> float | np.ndarray:
        """Fraction of faulty cells at `vdd_rel` (multiples of V_min)."""
        return norm_cdf(self.z(vdd_rel))

    def vdd_at(self, ber: float) -> float:
        """The voltage (multiples of V_min) at which the curve reaches `ber` (bisection)."""
        lo, hi = 0.05, 3.0
        for _ in range(100):
            mid = 0.5 * (lo + hi)
            if self.ber(mid) > ber:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)
