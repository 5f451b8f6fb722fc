"""Our value of a paper number with its 95 % interval, and the verdict against the paper.

Intervals are percentile bootstraps over fault maps (over dies for the on-device table,
`berry_edge.stats.Resampler`): the missions of one map share its faults, so they are not
independent draws and a Wilson interval over missions would be too narrow. Every case of a
table is resampled with the same map indices (the cases fly the same maps and missions), so
differences between cases (energy reductions, the lowest robust voltage) are paired. The
resampling is seeded: the same missions give the same intervals bit for bit.

Every paper number is `fitted` (a calibration target: some constant of this project was fixed
to reproduce it, and the row says which) or `predicted`; only predicted numbers test the
reproduction. A sampled number's verdict allows for the paper's sampling error as well as ours
(`PAPER_MISSIONS`, `sampled`), and an agreement whose interval is too wide to say much
(`Resolution`) is `unresolved`. Every `differs` carries a `Cause`: its class (`CLASSES`) and a
one-line reason.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from berry_edge.stats import normal_half_width, wilson

AGREES, UNRESOLVED, DIFFERS, NOT_RUN = "agrees", "unresolved", "differs", "not run"
VERDICTS = (AGREES, UNRESOLVED, DIFFERS, NOT_RUN)
FITTED, PREDICTED = "fitted", "predicted"
SIMULATOR, MODEL, STATISTICS, LEARNING = "simulator", "model", "statistics", "learning"
CLASSES = (SIMULATOR, MODEL, STATISTICS, LEARNING)
"""Why a number differs: `simulator` (another world, policy or simulator than the paper's: not
expected to match), `model` (a named simplification of this project's models), `statistics`
(the criterion or the resolution), `learning` (the learned result differs)."""

PAPER_MISSIONS = 500
"""The paper's sample size per case, assumed: "For each case, we evaluate 500 different fault
maps", one mission each (every success rate it prints is a multiple of 0.2 % = 1/500)."""
RELATIVE_RESOLUTION = 0.30
"""An agreement whose 95 % interval is wider than this fraction of the paper's value is
`unresolved`."""
GRID_RESOLUTION = 2
"""An agreement on a grid value (a voltage of the sweep) whose 95 % interval covers more than
this many grid points is `unresolved`."""
FACTOR_RESOLUTION = 2.0
"""An agreement on a log-scale value (a robust BER, a ratio of them) whose 95 % interval spans
more than this factor is `unresolved`."""


def at_least_wilson(estimate: tuple[float, float, float], successes: int, n: int
                    ) -> tuple[float, float, float]:
    """A success rate's (point, low, high) in %, its interval widened to the Wilson interval
    of its `n` missions where that is wider: a bootstrap of a sample that is all successes
    (or all failures, or a single map) has no spread to resample."""
    point, low, high = estimate
    w_low, w_high = wilson(successes, n)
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
class Cause:
    """Why a number differs, should it: its class (one of `CLASSES`) and a one-line reason.
    Every comparison is given one, and a `differs` row carries it."""

    kind: str
    why: str

    def __post_init__(self) -> None:
        if self.kind not in CLASSES:
            raise ValueError(f"unknown class {self.kind!r} (classes: {', '.join(CLASSES)})")


@dataclass(frozen=True)
class Resolution:
    """When our interval is too wide for `agrees`: `too_wide(low, high, paper)`; `stated` says
    the rule in the report."""

    stated: str
    too_wide: Callable[[float, float, float], bool]


def relative(fraction: float = RELATIVE_RESOLUTION) -> Resolution:
    """Too wide: an interval wider than `fraction` of the paper's value."""
    return Resolution(f"interval wider than {fraction:.0%} of the paper's value",
                      lambda low, high, paper: high - low > fraction * abs(paper))


def on_grid(grid: Sequence[float], points: int = GRID_RESOLUTION) -> Resolution:
    """Too wide: an interval covering more than `points` points of `grid`."""
    values = np.asarray(grid, dtype=float)
    return Resolution(f"interval covers more than {points} grid points",
                      lambda low, high, paper: int(np.count_nonzero(
                          (values >= low - 1e-9) & (values <= high + 1e-9))) > points)


def by_factor(factor: float = FACTOR_RESOLUTION) -> Resolution:
    """Too wide: an interval whose ends differ by more than `factor` (log-scale values)."""
    return Resolution(f"interval spans more than a factor {factor:g}",
                      lambda low, high, paper: not (low > 0 and high <= factor * low))


RELATIVE = relative()


def binomial_error(*rates_percent: float, n: int = PAPER_MISSIONS) -> float:
    """The paper's 95 % sampling error, in points, of a success rate it prints (a binomial
    proportion over `n` missions), or of a difference between several of its rates (their
    errors in quadrature: independent cases). The normal approximation's half-width: it must
    be symmetric to combine in quadrature with ours (`sampled`), and the paper's rates over
    its 500 missions are far enough from 0 and 100 % for it."""
    return 100 * normal_half_width(sum((r / 100) * (1 - r / 100) for r in rates_percent), n)


def scaled_error(estimate: tuple[float, float, float], ours: int, paper: int = PAPER_MISSIONS
                 ) -> float:
    """The paper's 95 % sampling error of a sampled number that is not a success rate (flight
    figures, missions, changes, robust voltages and BERs), assumed: the spread of the same
    statistic over its `paper` missions, i.e. our interval's half-width scaled by
    sqrt(ours / paper) for our `ours` missions (0 where our interval is undefined)."""
    _, low, high = estimate
    if not (np.isfinite(low) and np.isfinite(high)):
        return 0.0
    return (high - low) / 2 * float(np.sqrt(ours / paper))


@dataclass(frozen=True)
class Comparison:
    """One paper number side by side with ours: `label` fitted (`fixes` names the constant it
    fixed) or predicted; `kind` and `cause` say why a `differs` row differs; `paper_error` is
    the assumed 95 % sampling error of the paper's value; `same_policy` is a change measured
    against the same policy at 1 V (point, low, high) next to the paper's definition."""

    section: str
    quantity: str
    paper: str
    ours: float | None
    low: float | None
    high: float | None
    method: str
    verdict: str
    reason: str = ""
    label: str = PREDICTED
    fixes: str = ""
    kind: str = ""
    cause: str = ""
    paper_error: float | None = None
    same_policy: tuple[float, float, float] | None = None

    def as_row(self) -> dict[str, Any]:
        paper = float(self.paper)
        same = self.same_policy or (None, None, None)
        return {"section": self.section, "quantity": self.quantity, "paper": paper,
                "ours": self.ours, "ci_low": self.low, "ci_high": self.high,
                "difference": None if self.ours is None else self.ours - paper,
                "paper_error": self.paper_error, "method": self.method,
                "verdict": self.verdict, "label": self.label, "fixes": self.fixes,
                "class": self.kind, "cause": self.cause, "reason": self.reason,
                "vs_same_policy": same[0], "vs_same_policy_low": same[1],
                "vs_same_policy_high": same[2]}


def half_unit(text: str) -> float:
    """Half a unit of the last digit the paper prints ('88.4' -> 0.05, '1.96e-6' -> 5e-9):
    the paper's own rounding."""
    mantissa, _, exponent = text.lower().partition("e")
    decimals = len(mantissa.partition(".")[2])
    return 0.5 * 10.0 ** (-decimals + (int(exponent) if exponent else 0))


def _joined(*parts: str) -> str:
    return "; ".join(p for p in parts if p)


def sampled(section: str, quantity: str, paper: str, estimate: tuple[float, float, float],
            *, cause: Cause, paper_error: float, resolution: Resolution = RELATIVE,
            method: str = "bootstrap over maps", note: str = "", fixes: str = "",
            same_policy: tuple[float, float, float] | None = None) -> Comparison:
    """A measured number. The difference ours - paper has the 95 % interval whose halves
    combine, in quadrature, our interval's half on that side and the paper's `paper_error`
    (then widened by the paper's rounding): `agrees` when it contains 0, `unresolved` instead
    of agrees when `resolution` finds our interval too wide, `differs` (with `cause`)
    otherwise."""
    point, low, high = estimate
    value = float(paper)
    common = {"label": FITTED if fixes else PREDICTED, "fixes": fixes,
              "paper_error": paper_error, "same_policy": same_policy}
    if not np.isfinite(point):
        return Comparison(section, quantity, paper, None, None, None, method, DIFFERS,
                          _joined("undefined on these missions", note), kind=cause.kind,
                          cause=cause.why, **common)
    if not (np.isfinite(low) and np.isfinite(high)):
        low = high = point
    slack = half_unit(paper)
    below = point - value - float(np.hypot(point - low, paper_error)) - slack
    above = point - value + float(np.hypot(high - point, paper_error)) + slack
    row = Comparison(section, quantity, paper, point, low, high, method, AGREES, note,
                     **common)
    if below <= 0 <= above:
        if resolution.too_wide(low, high, value):
            return _with(row, UNRESOLVED, _joined(resolution.stated, note))
        return row
    reason = (f"the difference's 95 % interval ({below:+.3g} to {above:+.3g}, the paper's "
              f"error +-{paper_error:.2g} included) excludes 0")
    return _with(row, DIFFERS, _joined(reason, note), cause)


def _with(row: Comparison, verdict: str, reason: str, cause: Cause | None = None
          ) -> Comparison:
    return replace(row, verdict=verdict, reason=reason, kind=cause.kind if cause else "",
                   cause=cause.why if cause else "")


def modelled(section: str, quantity: str, paper: str, ours: float, tolerance: float, *,
             cause: Cause, relative: bool = False, note: str = "", method: str = "model",
             fixes: str = "") -> Comparison:
    """A number of the deterministic models (no sampling error): agrees within `tolerance`
    (absolute, or relative to the paper's value), never tighter than the paper's rounding;
    a `differs` row carries `cause`."""
    value = float(paper)
    allowed = max(tolerance * abs(value) if relative else tolerance, half_unit(paper))
    stated = f"{tolerance:.0%} of the paper's value" if relative else f"{allowed:.3g}"
    row = Comparison(section, quantity, paper, ours, None, None, method, AGREES, note,
                     label=FITTED if fixes else PREDICTED, fixes=fixes)
    if abs(ours - value) <= allowed:
        return row
    return _with(row, DIFFERS, _joined(f"off by {ours - value:+.3g} (tolerance {stated})",
                                       note), cause)


def not_run(section: str, quantity: str, paper: str, reason: str, fixes: str = ""
            ) -> Comparison:
    return Comparison(section, quantity, paper, None, None, None, "-", NOT_RUN, reason,
                      label=FITTED if fixes else PREDICTED, fixes=fixes)
