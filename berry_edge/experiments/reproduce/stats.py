"""Our value of a paper number with its 95 % interval, and the verdict against the paper.

Intervals are percentile bootstraps over fault maps (over dies for the on-device table):
the missions of one map share its faults, so they are not independent draws and a Wilson
interval over missions would be too narrow. Every case of a table is resampled with the same
map indices (the cases fly the same maps and missions), so differences between cases
(energy reductions, the lowest robust voltage) are paired. The resampling is seeded: the same
missions give the same intervals bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from berry_edge.experiments.tune import wilson

Z95 = 1.959964
RESAMPLES = 1000
BOOTSTRAP_SEED = 2023
CONFIDENCE = 0.95
AGREES, DIFFERS, NOT_RUN = "agrees", "differs", "not run"

Estimator = Callable[[np.ndarray], np.ndarray]
"""Index sets (B, units) -> one value per set (B,)."""


class Resampler:
    """The point index set (every unit once) and RESAMPLES bootstrap index sets."""

    def __init__(self, units: int) -> None:
        rng = np.random.default_rng(BOOTSTRAP_SEED)
        self.units = units
        self.point = np.arange(units)[None]
        self.boot = rng.integers(0, units, (RESAMPLES, units))

    def estimate(self, fn: Estimator) -> tuple[float, float, float]:
        """(point value, low, high) of the 95 % percentile interval; NaN where undefined."""
        with np.errstate(divide="ignore", invalid="ignore"):  # e.g. no mission succeeded
            point = float(fn(self.point)[0])
            values = fn(self.boot)
        values = values[np.isfinite(values)]
        if not values.size:
            return point, float("nan"), float("nan")
        tail = (1 - CONFIDENCE) / 2
        low, high = np.quantile(values, [tail, 1 - tail], method="inverted_cdf")
        return point, float(low), float(high)


def at_least_wilson(estimate: tuple[float, float, float], successes: int, n: int
                    ) -> tuple[float, float, float]:
    """A success rate's (point, low, high) in %, its interval widened to the Wilson interval
    of its `n` missions where that is wider: a bootstrap of a sample that is all successes
    (or all failures, or a single map) has no spread to resample."""
    point, low, high = estimate
    w_low, w_high = wilson(successes, n, Z95)
    return point, min(low, 100 * w_low), max(high, 100 * w_high)


@dataclass(frozen=True)
class Missions:
    """One case's missions as (maps, episodes) arrays; the metrics follow
    `experiments.evaluate.summarize` (success rate over all missions, flight figures of the
    successful ones, NaN when none succeeded; missions per battery, 0 when none succeeded)."""

    success: np.ndarray
    energy: np.ndarray
    time: np.ndarray
    distance: np.ndarray
    battery_J: float

    @classmethod
    def of(cls, per_map: Sequence[Sequence[dict[str, Any]]], battery_J: float) -> Missions:
        def col(name: str) -> np.ndarray:
            return np.array([[r[name] for r in rows] for rows in per_map], dtype=float)

        return cls(col("success"), col("flight_energy_J"), col("flight_time_s"),
                   col("flight_distance_m"), battery_J)

    def success_rate(self, idx: np.ndarray) -> np.ndarray:
        return self.success[idx].mean(axis=(1, 2))

    def _of_successful(self, values: np.ndarray, idx: np.ndarray) -> np.ndarray:
        ok = self.success[idx]
        n = ok.sum(axis=(1, 2))
        mean_ok = (values[idx] * ok).sum(axis=(1, 2)) / np.maximum(n, 1)
        return np.where(n > 0, mean_ok, np.nan)

    def flight_energy(self, idx: np.ndarray) -> np.ndarray:
        return self._of_successful(self.energy, idx)

    def flight_time(self, idx: np.ndarray) -> np.ndarray:
        return self._of_successful(self.time, idx)

    def flight_distance(self, idx: np.ndarray) -> np.ndarray:
        return self._of_successful(self.distance, idx)

    def missions(self, idx: np.ndarray) -> np.ndarray:
        per_battery = self.success_rate(idx) * self.battery_J / self.flight_energy(idx)
        return np.where(np.isnan(per_battery), 0.0, per_battery)  # NaN: nothing succeeded


@dataclass(frozen=True)
class Comparison:
    """One paper number side by side with ours."""

    section: str
    quantity: str
    paper: str
    ours: float | None
    low: float | None
    high: float | None
    method: str
    verdict: str
    reason: str = ""

    def as_row(self) -> dict[str, Any]:
        paper = float(self.paper)
        return {"section": self.section, "quantity": self.quantity, "paper": paper,
                "ours": self.ours, "ci_low": self.low, "ci_high": self.high,
                "difference": None if self.ours is None else self.ours - paper,
                "method": self.method, "verdict": self.verdict, "reason": self.reason}


def half_unit(text: str) -> float:
    """Half a unit of the last digit the paper prints ('88.4' -> 0.05, '1.96e-6' -> 5e-9):
    the paper's own rounding."""
    mantissa, _, exponent = text.lower().partition("e")
    decimals = len(mantissa.partition(".")[2])
    return 0.5 * 10.0 ** (-decimals + (int(exponent) if exponent else 0))


def sampled(section: str, quantity: str, paper: str, estimate: tuple[float, float, float],
            method: str = "bootstrap over maps", note: str = "") -> Comparison:
    """A measured number: agrees when the paper's value (give or take its rounding) lies in
    our 95 % interval."""
    point, low, high = estimate
    value = float(paper)
    if not np.isfinite(point):
        return Comparison(section, quantity, paper, None, None, None, method, DIFFERS,
                          note or "undefined on these missions")
    if not (np.isfinite(low) and np.isfinite(high)):
        low = high = point
    slack = half_unit(paper)
    if low - slack <= value <= high + slack:
        return Comparison(section, quantity, paper, point, low, high, method, AGREES, note)
    side = "above" if value > high else "below"
    gap = value - high if value > high else low - value
    reason = f"the paper's value is {gap:.3g} {side} our 95 % interval"
    return Comparison(section, quantity, paper, point, low, high, method, DIFFERS,
                      f"{reason}; {note}" if note else reason)


def modelled(section: str, quantity: str, paper: str, ours: float, tolerance: float,
             relative: bool = False, note: str = "", method: str = "model") -> Comparison:
    """A number of the deterministic models (no sampling error): agrees within `tolerance`
    (absolute, or relative to the paper's value), never tighter than the paper's rounding."""
    value = float(paper)
    allowed = max(tolerance * abs(value) if relative else tolerance, half_unit(paper))
    stated = f"{tolerance:.0%} of the paper's value" if relative else f"{allowed:.3g}"
    if abs(ours - value) <= allowed:
        return Comparison(section, quantity, paper, ours, None, None, method, AGREES, note)
    reason = f"off by {ours - value:+.3g} (tolerance {stated})"
    return Comparison(section, quantity, paper, ours, None, None, method, DIFFERS,
                      f"{reason}; {note}" if note else reason)


def not_run(section: str, quantity: str, paper: str, reason: str) -> Comparison:
    return Comparison(section, quantity, paper, None, None, None, "-", NOT_RUN, reason)
