"""Voltage -> bit-error-rate curves: how many SRAM bits read wrong at a supply voltage.

`v` is the supply in multiples of V_min (the paper's convention). A curve gives p(v), read
as the profile's `p_means` says:

- ``bit_error_rate`` (the bundled chips): p(v) is the rate at which stored bits read wrong,
  the p the paper prints for a voltage and injects at it ("bit flips from 1-to-0 and 0-to-1
  are both injected at a given voltage/bit error rate"): its robustness table (random flips
  at p) and its voltage table (the chip's p(V)) agree at equal p. The fault model keeps
  stuck-at cells (`berry_edge.hw.faultmap`), and a stuck cell reads wrong only where the
  value written differs from its stuck value, half the time on random data, so the
  faulty-cell fraction is 2 p(v) (at most 1). That doubling is this project's reading.
- ``faulty_cell_fraction`` (profiles that do not say, and the bundled chips before
  2026-12-22): p(v) is the faulty-cell fraction, and bits read wrong at about p(v) / 2.

Three models of p(v):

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
    p_means: str = "faulty_cell_fraction"
    """'bit_error_rate' or 'faulty_cell_fraction': what p(v) is (module docstring)."""

    def z(self, vdd_rel: float | np.ndarray) -> float | np.ndarray:
        """Phi^-1(p(v)): the curve in probit space."""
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

    def p(self, vdd_rel: float | np.ndarray) -> float | np.ndarray:
        """p(v) as the profile gives it (in the meaning `p_means`)."""
        return norm_cdf(self.z(vdd_rel))

    def ber(self, vdd_rel: float | np.ndarray) -> float | np.ndarray:
        """The bit error rate at `vdd_rel` (multiples of V_min): the rate at which random
        data stored in the SRAM reads wrong."""
        p = self.p(vdd_rel)
        return p if self.p_means == "bit_error_rate" else 0.5 * p

    def faulty_fraction(self, vdd_rel: float | np.ndarray) -> float | np.ndarray:
        """The fraction of faulty (stuck) cells at `vdd_rel`: twice the bit error rate."""
        return np.minimum(1.0, 2.0 * self.ber(vdd_rel))

    def fault_z(self, vdd_rel: float | np.ndarray) -> float | np.ndarray:
        """Phi^-1 of the faulty-cell fraction: a cell is faulty iff its latent is below it
        (`berry_edge.hw.faultmap`); the curve's own z where p is that fraction."""
        if self.p_means == "faulty_cell_fraction":
            return self.z(vdd_rel)
        z = probit(np.asarray(self.faulty_fraction(vdd_rel), dtype=np.float64))
        return float(z) if np.ndim(z) == 0 else z

    def vdd_at(self, ber: float) -> float:
        """The voltage (multiples of V_min) at which the bit error rate reaches `ber`
        (bisection)."""
        lo, hi = 0.05, 3.0
        for _ in range(100):
            mid = 0.5 * (lo + hi)
            if self.ber(mid) > ber:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)
