"""Per-die voltage search: the lowest supply at which a policy still meets its target.

`berry-edge tune-vdd --chip C --die D --policy P` answers the hardware engineer's question
"how low can *this* die go?". The target is stated one of two ways:

- `fraction` (default `constants.ROBUST_FRACTION`): the success rate at V is at least
  that fraction of the policy's rate on the same die at nominal supply (the reference, flown
  on the same missions);
- `within_points` (the paper's criterion, e.g. 1.0): at most that many percentage points
  below the reference.

A voltage is *decided* against the target threshold t with a stated confidence: missions are
flown in batches (the same missions at every voltage, paired) until the Wilson interval of
the success rate at V (`berry_edge.stats.wilson`) lies wholly above t (meets) or wholly
below it (misses), or the mission budget runs out (then the point estimate decides and the
result says "undecided"). The threshold itself comes from the reference rate measured on
`max_missions` missions.

The search is a bisection over a 0.01 Vmin grid between the chip's lowest profiled voltage
and `high`: a die's faulty cells at a lower voltage include those at a higher one (nested
fault maps), so success falls with the voltage up to mission noise, and bisection needs
about log2(grid size) decided voltages instead of one per grid point.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

from berry_edge.blas import available_cores
from berry_edge.constants import ROBUST_FRACTION
from berry_edge.errors import BerryError
from berry_edge.experiments.backends import process_pool, run_dask, run_tasks
from berry_edge.experiments.evaluate import (
    MAX_EPISODES,
    Case,
    check_count,
    run_task,
    summarize,
    validate_case,
)
from berry_edge.hw.chip import Chip
from berry_edge.stats import wilson

GRID_STEP = 0.01
SEED_STRIDE = 1_000_000
"""Mission seeds of batch b start at b x SEED_STRIDE past the report seeds (disjoint from
every die's and batch's others)."""


@dataclass
class Probe:
    """What was flown at one voltage."""

    vdd_rel: float
    successes: int = 0
    missions: int = 0
    rows: list[dict[str, Any]] = field(default_factory=list)
    verdict: str = ""
    """"meets", "misses", or "meets (undecided)" / "misses (undecided)"."""

    @property
    def rate(self) -> float:
        return self.successes / self.missions if self.missions else 0.0

    @property
    def meets(self) -> bool:
        return self.verdict.startswith("meets")


@dataclass(frozen=True)
class Target:
    fraction: float | None = ROBUST_FRACTION
    within_points: float | None = None

    def __post_init__(self) -> None:
        if (self.fraction is None) == (self.within_points is None):
            raise BerryError("give one target: a fraction of the nominal rate or points below it")
        if self.fraction is not None and not 0 < self.fraction <= 1:
            raise BerryError(f"--target must be in (0, 1], got {self.fraction}")
        if self.within_points is not None and not 0 <= self.within_points < 100:
            raise BerryError(f"--within-points must be in [0, 100), got {self.within_points}")

    def threshold(self, reference_rate: float) -> float:
        if self.fraction is not None:
            return self.fraction * reference_rate
        return reference_rate - self.within_points / 100

    def describe(self) -> str:
        if self.fraction is not None:
            return f">= {self.fraction:.0%} of the nominal success rate"
        return f"within {self.within_points:g} points of the nominal success rate"


class Search:
    """Flies batches of missions of one case on one die, voltage by voltage."""

    def __init__(self, case: Case, die: int, batch: int, max_missions: int, confidence: float,
                 run: Callable[[list], Any]):
        self.case, self.die, self.batch = case, die, batch
        self.max_batches = max(1, -(-max_missions // batch))
        self.confidence, self.run = confidence, run
        self.probes: dict[float, Probe] = {}

    def fly(self, vdd: float, batches: int) -> Probe:
        """Makes sure `batches` batches have been flown at `vdd` (two at a time)."""
        probe = self.probes.setdefault(vdd, Probe(vdd))
        done = probe.missions // self.batch
        tasks = [(replace(self.case.with_device(vdd_rel=vdd), episodes=self.batch,
                          seed_offset=b * SEED_STRIDE), self.die) for b in range(done, batches)]
        for _, rows in sorted(self.run(tasks)):
            probe.rows += rows
            probe.missions += len(rows)
            probe.successes += sum(r["success"] for r in rows)
        return probe

    def decide(self, vdd: float, threshold: float) -> Probe:
        """Flies until the Wilson interval at `vdd` clears `threshold` or the budget ends."""
        batches = min(2, self.max_batches)
        while True:
            probe = self.fly(vdd, batches)
            lo, hi = wilson(probe.successes, probe.missions, self.confidence)
            if lo >= threshold:
                probe.verdict = "meets"
                return probe
            if hi < threshold:
                probe.verdict = "misses"
                return probe
            if batches >= self.max_batches:
                probe.verdict = ("meets" if probe.rate >= threshold else "misses") + \
                    " (undecided)"
                return probe
            batches = min(self.max_batches, batches * 2)


def check_search(case: Case, dies: Sequence[int], *, high: float, confidence: float,
                 batch: int, max_missions: int) -> Chip:
    """The chip of a search of `case` on `dies` with these settings, or the BerryError of
    its first bad input."""
    for die in dies:
        if die < 0:
            raise BerryError(f"--die must be >= 0, got {die}")
    check_count("--max-missions", max_missions, MAX_EPISODES)
    if batch < 1 or max_missions < batch:
        raise BerryError(f"need 1 <= batch <= max missions, got {batch} and {max_missions}")
    if not 0 < confidence < 1:
        raise BerryError(f"--confidence must be in (0, 1), got {confidence}")
    chip = Chip.load(case.device.chip)
    chip.check_vdd(high)
    validate_case(case.with_device(vdd_rel=high))
    return chip


def tune_dies(case: Case, dies: Sequence[int], target: Target = Target(), *,
              high: float = 1.0, confidence: float = 0.95, batch: int = 50,
              max_missions: int = 400, workers: int | None = None, scheduler: Any = None
              ) -> Iterator[tuple[int, dict[str, Any]]]:
    """(position in `dies`, report of `tune_vdd`) for each die, as its search finishes.

    Locally, and for one die on a Dask cluster, the dies are searched one after another,
    each flying its batches as parallel tasks. On a cluster with several dies, each die's
    whole search is one task instead: a search is sequential and flies at most a few
    batches at a time, so its batches would keep few workers busy, while the dies are
    independent. The reports are the same either way (a mission depends only on its case,
    die and seed), and a die's report exists only once its search has finished."""
    settings = {"high": high, "confidence": confidence, "batch": batch,
                "max_missions": max_missions}
    if scheduler is None or len(dies) < 2:
        for i, die in enumerate(dies):
            yield i, tune_vdd(case, die, target, **settings, workers=workers,
                              scheduler=scheduler)
        return
    check_search(case, dies, **settings)  # bad input: one line here, not from a worker
    search = partial(tune_vdd, target=target, **settings, workers=1)
    yield from run_dask(search, [(case, die) for die in dies], scheduler)


def tune_vdd(case: Case, die: int, target: Target = Target(), *, high: float = 1.0,
             confidence: float = 0.95, batch: int = 50, max_missions: int = 400,
             workers: int | None = None, scheduler: Any = None) -> dict[str, Any]:
    """The lowest grid voltage at which `case` (a policy on a chip, with its decoding and
    protection; its vdd is ignored) meets `target` on die `die`. Returns the report."""
    chip = check_search(case, [die], high=high, confidence=confidence, batch=batch,
                        max_missions=max_missions)
    low = chip.vdd_range_rel[0]
    workers = workers or available_cores()
    with ExitStack() as stack:
        pool = (stack.enter_context(process_pool(workers))
                if scheduler is None and workers > 1 else None)

        def run(tasks: list) -> Any:
            return run_tasks(run_task, tasks, workers, scheduler, pool)

        search = Search(case, die, batch, max_missions, confidence, run)
        reference = search.fly(chip.nominal_rel, search.max_batches)
        threshold = target.threshold(reference.rate)
        steps = round((high - low) / GRID_STEP)
        grid = [round(low + i * GRID_STEP, 4) for i in range(steps + 1)]  # ascending
        # bisection invariant: grid[hi_i] meets the target, grid[lo_i] misses it (index -1:
        # below the grid); hi_i = len(grid) when even the top voltage misses
        lo_i, hi_i = -1, len(grid) - 1
        if not search.decide(grid[hi_i], threshold).meets:
            hi_i = len(grid)
        while hi_i < len(grid) and hi_i - lo_i > 1:
            mid = (lo_i + hi_i) // 2
            if search.decide(grid[mid], threshold).meets:
                hi_i = mid
            else:
                lo_i = mid
    return _report(case, chip, die, target, confidence, reference, threshold, grid, hi_i,
                   lo_i, search)


def _report(case: Case, chip: Chip, die: int, target: Target, confidence: float,
            reference: Probe, threshold: float, grid: list[float], hi_i: int, lo_i: int,
            search: Search) -> dict[str, Any]:
    found = hi_i < len(grid)
    best = search.probes[grid[hi_i]] if found else None
    probes = [{"vdd_rel": p.vdd_rel, "missions": p.missions, "success_rate": p.rate,
               "ci": wilson(p.successes, p.missions, confidence), "verdict": p.verdict}
              for v, p in sorted(search.probes.items(), reverse=True) if v != chip.nominal_rel]
    report: dict[str, Any] = {
        "policy": case.policy, "chip": chip.name, "die": die, "target": target.describe(),
        "confidence": confidence,
        "reference_success_rate": reference.rate,
        "reference_ci": wilson(reference.successes, reference.missions, confidence),
        "threshold": threshold,
        "lowest_vdd_rel": best.vdd_rel if best else None,
        "next_lower_vdd_rel": grid[lo_i] if found and lo_i >= 0 else None,
        "probes": probes,
        "evaluations": len(probes),
        "missions_flown": reference.missions + sum(p["missions"] for p in probes),
    }
    if best is not None:
        summary = summarize(replace(case.with_device(vdd_rel=best.vdd_rel),
                                    episodes=search.batch),
                            [best.rows])
        report |= {"success_rate": best.rate,
                   "success_ci": wilson(best.successes, best.missions, confidence),
                   "verdict": best.verdict, "ber": summary["ber"],
                   "energy_savings_vs_nominal": summary["energy_savings_vs_nominal"],
                   "flight_energy_J": summary["flight_energy_J"],
                   "missions_per_battery": summary["missions"]}
    return report
