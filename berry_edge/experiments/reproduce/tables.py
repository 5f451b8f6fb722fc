"""The paper's tables as declared experiments: what each one runs and how each paper number
is read from the runs.

A table `plan`s evaluation cases (each flown on maps 0..maps-1 by `run_task`) and on-device
learning runs (`experiments.ondevice.learn`, one per die), then `compare`s: one Comparison
per number of the paper's table (`berry_edge/reference/`), none left out. A case whose policy
is neither shipped nor given is not planned, and the numbers that need it are `not run` rows
naming the policy and the command that trains it.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

import numpy as np

from berry_edge.constants import REFERENCE_CHIP
from berry_edge.experiments.evaluate import Case, on_board
from berry_edge.experiments.reproduce.budget import PAPER_LEARN_STEPS, Budget
from berry_edge.experiments.reproduce.policies import TRAIN_COMMANDS, Policies
from berry_edge.experiments.reproduce.stats import (
    DIFFERS,
    LEARNING,
    MODEL,
    SIMULATOR,
    STATISTICS,
    Cause,
    Comparison,
    Missions,
    at_least_wilson,
    binomial_error,
    modelled,
    not_run,
    on_grid,
    sampled,
    scaled_error,
)
from berry_edge.experiments.sweep import PROFILED_BERS, chip_cases
from berry_edge.hw.chip import Chip
from berry_edge.nav.actions import N_ACTIONS
from berry_edge.nav.flight import GRAVITY, Airframe
from berry_edge.nn.network import Network
from berry_edge.nn.policies import ARCHITECTURES
from berry_edge.reference import paper_table, sweep_points
from berry_edge.rl.config import LearnConfig
from berry_edge.stats import Resampler, normal_half_width

SWEEP_VDD = tuple(round(v, 4) for v, _ in sweep_points())
"""The paper's 13 sweep voltages in multiples of V_min (0.600 V .. 0.450 V over 0.70 V)."""
OPERATING_VDD = SWEEP_VDD[6]
"""0.77 Vmin (0.54 V): the paper's operating point of the UAVs and on-device tables."""
ON_DEVICE_VDD = {"0.77": OPERATING_VDD, "0.70": 0.70}
WITHIN_POINTS = 1.0
"""The paper's robust-voltage criterion: at most 1 point below the success rate at 1 V."""


def nominal() -> float:
    return Chip.load(REFERENCE_CHIP).nominal_rel


@dataclass(frozen=True)
class Plan:
    """What a table runs: cases by key, learning runs by key, and the policies it lacks."""

    cases: dict[str, Case] = field(default_factory=dict)
    learns: dict[str, LearnConfig] = field(default_factory=dict)
    missing: dict[str, str] = field(default_factory=dict)
    """Policy name -> the command that trains it."""


@dataclass
class Results:
    """A table's plan with what its runs produced."""

    budget: Budget
    plan: Plan
    missions: dict[str, Missions]
    learned: dict[str, dict[str, Any]]
    resampler: Resampler

    def estimate(self, fn: Callable[[np.ndarray], np.ndarray]) -> tuple[float, float, float]:
        return self.resampler.estimate(fn)

    def success_estimate(self, key: str) -> tuple[float, float, float]:
        """A case's success rate in %: the bootstrap interval over maps, widened to the
        Wilson interval over its missions where that is wider (a bootstrap of a sample that
        is all successes, or all failures, has no spread to resample)."""
        m = self.missions[key]
        return at_least_wilson(self.estimate(lambda idx: 100 * m.success_rate(idx)),
                               int(m.success.sum()), m.success.size)

    @property
    def missions_per_case(self) -> int:
        return self.budget.maps * self.budget.episodes

    def success_row(self, section: str, quantity: str, paper: str, key: str, cause: Cause,
                    **kw: Any) -> Comparison:
        """A case's success rate against the paper's, whose error is a binomial over its
        `PAPER_MISSIONS` missions."""
        return sampled(section, quantity, paper, self.success_estimate(key), cause=cause,
                       paper_error=binomial_error(float(paper)), method=SUCCESS_METHOD, **kw)

    def sampled_row(self, section: str, quantity: str, paper: str,
                    estimate: tuple[float, float, float], cause: Cause, **kw: Any
                    ) -> Comparison:
        """Any other sampled number against the paper's, whose error is ours scaled to its
        missions (`stats.scaled_error`)."""
        return sampled(section, quantity, paper, estimate, cause=cause,
                       paper_error=scaled_error(estimate, self.missions_per_case), **kw)

    def change_row(self, section: str, quantity: str, paper: str, form: str,
                   ours: Callable[[np.ndarray], np.ndarray],
                   classical: Callable[[np.ndarray], np.ndarray],
                   same: Callable[[np.ndarray], np.ndarray], otherwise: Cause,
                   fixes: str = "") -> Comparison:
        """A change (`form`: change, reduction or increase, in %) of `ours` against the
        paper's reference, `classical` (the classical policy at 1 V: the verdict's), with the
        same change against `same` (the same policy at 1 V: the voltage alone) as the row's
        second value; all paired. Class rule: `simulator` when the change against the same
        policy does not differ from the paper's (the reference policy's own 1 V missions,
        another path shape, make the difference), else `otherwise`."""
        f = CHANGES[form]
        against_same = self.estimate(lambda idx: f(ours(idx), same(idx)))
        alone = self.sampled_row(section, quantity, paper, against_same, cause=otherwise)
        cause = otherwise if alone.verdict == DIFFERS else Cause(
            SIMULATOR, f"against the same policy at 1 V it is {against_same[0]:.3g} % "
                       f"({alone.verdict}): the reference policy flies other paths at 1 V")
        return self.sampled_row(section, quantity, paper, self.estimate(
            lambda idx: f(ours(idx), classical(idx))), cause=cause, fixes=fixes,
            same_policy=against_same, note="against the classical policy at 1 V, paired "
                                            "maps")

    def drop(self, key: str, error_free: str) -> tuple[float, float, float]:
        """A case's success rate minus that of the same policy without faults, in points,
        paired (for `success_cause`)."""
        m, top = self.missions[key], self.missions[error_free]
        return self.estimate(lambda idx: 100 * (m.success_rate(idx) - top.success_rate(idx)))

    def missing_note(self, *names: str) -> str:
        """Which of `names` a `not run` row waits for (the report lists their commands)."""
        gone = [f"`{n}`" for n in names if n in self.plan.missing]
        return f"needs {' and '.join(gone)}, not shipped (training commands above)"


@dataclass(frozen=True)
class Table:
    """One of the paper's tables as an experiment."""

    name: str
    reproduces: str
    plan: Callable[[Budget, Policies], Plan]
    compare: Callable[[Results], list[Comparison]]
    notes: Callable[[Results], str] = lambda res: ""
    """Markdown after the comparison (e.g. the on-device table's die 0)."""
    max_maps: int | None = None
    """Fault maps per case at most (None: the budget's), for a table beyond the paper whose
    size is its own choice."""

    def budget(self, budget: Budget) -> Budget:
        """The budget this table flies: `budget` with its maps capped at `max_maps`."""
        if self.max_maps is None or budget.maps <= self.max_maps:
            return budget
        return replace(budget, maps=self.max_maps)


def _planner(needed: list[str], budget: Budget, policies: Policies) -> tuple[Case, Plan]:
    base = Case(policy="", device=budget.device, episodes=budget.episodes)
    return base, Plan(missing={n: TRAIN_COMMANDS[n] for n in policies.missing(needed)})


SUCCESS_METHOD = "bootstrap over maps (at least Wilson over missions)"
CHANGES: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "change": lambda ours, ref: 100 * (ours / ref - 1),
    "increase": lambda ours, ref: 100 * (ours / ref - 1),
    "reduction": lambda ours, ref: 100 * (1 - ours / ref)}
"""A change in % of our value against a reference value, as the paper words it."""

WORLD = Cause(SIMULATOR, "our world, policy and flight chain fly other missions than the "
                         "paper's: the path shape sets distance, time and energy")
CV2 = "the processing-energy model's form: pure CV^2, no leakage, as this column implies"
CV2_CAUSE = Cause(MODEL, "pure CV^2; the paper truncates to two decimals")
BY_DEFINITION = "by definition: the reference row"


def fault_free_in_effect(paper_rate: float, paper_error_free: float) -> bool:
    """Whether the paper's success rate is within its own sampling error (`binomial_error`
    of both) of its error-free rate: there the faults do not show in the paper's numbers."""
    return abs(paper_rate - paper_error_free) <= binomial_error(paper_rate, paper_error_free)


def success_cause(paper_rate: str, paper_error_free: str,
                  our_drop: tuple[float, float, float] | None = None) -> Cause:
    """A success number's class rule: `simulator` where the faults show neither in the
    paper's numbers (`fault_free_in_effect`) nor in ours (`our_drop`, our rate minus our
    error-free rate with its paired interval, is not below 0; None: not measured), so a
    difference is the world's and the policy's; `learning` where they show (the learned
    robustness differs)."""
    ours_fall = our_drop is not None and np.isfinite(our_drop[2]) and our_drop[2] < 0
    if fault_free_in_effect(float(paper_rate), float(paper_error_free)) and not ours_fall:
        return Cause(SIMULATOR, "the faults show neither in the paper's rate nor in ours: "
                                "another world and policy set the success rate")
    return Cause(LEARNING, "the faults show here, and the learned policy's robustness to "
                           "them differs")


# -- robustness ---------------------------------------------------------------------------

SCHEMES = {"classical_dqn": "c3f2-classical", "berry": "c3f2-berry"}
"""The robustness table's rows: the paper's scheme -> our policy."""


def _ber_of(column: str) -> float:
    """'error_free' -> 0, 'p_0.05pct' -> 5e-4."""
    if column == "error_free":
        return 0.0
    return float(re.fullmatch(r"p_([\d.]+)pct", column).group(1)) / 100


def robustness_bers() -> list[float]:
    return [_ber_of(c) for c in paper_table("success_rate_vs_ber")[0] if c != "scheme"]


def plan_robustness(budget: Budget, policies: Policies) -> Plan:
    base, plan = _planner(list(SCHEMES.values()), budget, policies)
    for scheme, name in SCHEMES.items():
        if name not in plan.missing:
            for p in robustness_bers():
                plan.cases[f"{scheme} p={p:g}"] = replace(base, policy=policies.find(name),
                                                          ber=p)
    return plan


def compare_robustness(res: Results) -> list[Comparison]:
    rows = []
    for ref in paper_table("success_rate_vs_ber"):
        scheme = ref["scheme"]
        for column, paper in ref.items():
            if column == "scheme":
                continue
            p = _ber_of(column)
            quantity = f"success rate % at p = {100 * p:g} %"
            key = f"{scheme} p={p:g}"
            if key not in res.missions:
                rows.append(not_run(scheme, quantity, paper,
                                    res.missing_note(SCHEMES[scheme])))
                continue
            rows.append(res.success_row(scheme, quantity, paper, key,
                                        success_cause(paper, ref["error_free"],
                                                      res.drop(key, f"{scheme} p=0"))))
    return rows


# -- profiled chips -----------------------------------------------------------------------

def plan_chips(budget: Budget, policies: Policies) -> Plan:
    base, plan = _planner(["c3f2-berry"], budget, policies)
    if not plan.missing:
        for case in chip_cases([policies.find("c3f2-berry")], base):
            plan.cases[f"{case.device.chip}@{case.device.vdd_rel:g}"] = case
    return plan


CHIPS_ERROR_FREE = "88.4"
"""The profiled-chip table's baseline: p = 0 at 1 V, SR 88.4 % (its caption)."""


def chip_rows() -> list[tuple[dict[str, str], float, str]]:
    """(paper row, vdd, case key) of each row of the profiled-chip table: each chip's rows
    are at the two voltages where chip 1 shows the paper's BERs, in order."""
    ref_chip = Chip.load(REFERENCE_CHIP)
    volts = [round(ref_chip.curve.vdd_at(p), 4) for p in PROFILED_BERS[REFERENCE_CHIP]]
    rows, seen = [], {}
    for ref in paper_table("profiled_chips"):
        vdd = volts[seen.setdefault(ref["chip"], 0)]
        seen[ref["chip"]] += 1
        rows.append((ref, vdd, f"{ref['chip']}@{vdd:g}"))
    return rows


def compare_chips(res: Results) -> list[Comparison]:
    rows = []
    for ref, vdd, key in chip_rows():
        chip = Chip.load(ref["chip"])
        section = f"{ref['chip']} at {vdd:g} Vmin"
        fixes = ("by construction: the voltage is where chip 1's curve gives this BER"
                 if ref["chip"] == REFERENCE_CHIP else
                 "chip 2's shift_sigma (0.264: the mean of the shifts this table's two chip 2 "
                 "BERs imply)")
        rows.append(modelled(section, "BER %", ref["ber_percent"], 100 * chip.ber(vdd), 0.10,
                             relative=True, fixes=fixes,
                             cause=Cause(MODEL, "one shift of chip 1's curve for both "
                                               "voltages")))
        if key not in res.missions:
            note = res.missing_note("c3f2-berry")
            rows += [not_run(section, "BERRY success rate %", ref["success_rate_percent"], note),
                     not_run(section, "BERRY flight energy J", ref["flight_energy_J"], note)]
            continue
        rows.append(res.success_row(section, "BERRY success rate %",
                                    ref["success_rate_percent"], key,
                                    success_cause(ref["success_rate_percent"],
                                                  CHIPS_ERROR_FREE)))
        rows.append(res.sampled_row(section, "BERRY flight energy J", ref["flight_energy_J"],
                                    res.estimate(res.missions[key].flight_energy), WORLD))
    return rows


# -- voltage sweep ------------------------------------------------------------------------

def grid_cases(base: Case, classical: str, berry: str, chip: str = REFERENCE_CHIP,
               world: str = "medium", uav: str = "crazyflie", prefix: str = ""
               ) -> dict[str, Case]:
    """The classical policy at nominal, BERRY at nominal and at the paper's 13 voltages."""
    case = replace(base.with_device(chip=chip), ber=None, world=world, uav=uav)
    top = Chip.load(chip).nominal_rel
    return {f"{prefix}classical@nominal": replace(case.with_device(vdd_rel=top),
                                                  policy=classical),
            f"{prefix}berry@nominal": replace(case.with_device(vdd_rel=top), policy=berry),
            **{f"{prefix}berry@{v:g}": replace(case.with_device(vdd_rel=v), policy=berry)
               for v in SWEEP_VDD}}


def plan_voltage(budget: Budget, policies: Policies) -> Plan:
    base, plan = _planner(["c3f2-classical", "c3f2-berry"], budget, policies)
    if not plan.missing:
        classical, berry = policies.find("c3f2-classical"), policies.find("c3f2-berry")
        plan.cases.update(grid_cases(base, classical, berry))
        chip2 = grid_cases(base, classical, berry, chip="chip2", prefix="chip2 ")
        del chip2["chip2 classical@nominal"]
        plan.cases.update(chip2)
    return plan


VOLTAGE_COLUMNS = (("flight distance m", "flight_distance_m", "flight_distance"),
                   ("flight time s", "flight_time_s", "flight_time"),
                   ("flight energy J", "flight_energy_J", "flight_energy"),
                   ("missions per battery", "missions", "missions"))


MISSION_FITS = {
    (None, "flight_time_s"): "the turn acceleration and clock, fitted to it on the scripted "
                             "planner's missions (tools/calibrate_flight.py), not on a policy's",
    (None, "flight_energy_J"): "the compute and rotor power at 1 V, fitted to it on the "
                               "scripted planner's missions, not on a policy's",
    (OPERATING_VDD, "flight_time_s"): "the turn acceleration and clock, fitted to it on the "
                                      "planner's missions at 0.77 Vmin",
    (OPERATING_VDD, "flight_energy_J"): "the rotor exponent k, fitted to it on the planner's "
                                        "missions at 0.77 Vmin",
    (OPERATING_VDD, "flight_energy_change_percent"): "the rotor exponent k, fitted to the "
                                                     "planner's 44.88 J against 53.19 J"}
"""The voltage sweep's numbers a flight-chain constant was fitted to: (vdd, column) ->
which (None: the 1 V row; sim/uavs/crazyflie.yaml)."""
VOLTAGE_RESPONSE = Cause(MODEL, "the flight chain's voltage response: the frequency law's "
                                "textbook V_th and alpha, the rotor exponent fitted at "
                                "0.77 Vmin only")


def compare_voltage(res: Results) -> list[Comparison]:
    chip = Chip.load(REFERENCE_CHIP)
    refs = paper_table("voltage_sweep")
    error_free = refs[0]["success_rate_percent"]
    rows = []
    base_key = "classical@nominal"
    for ref, vdd in zip(refs, (None, *SWEEP_VDD), strict=True):
        key = base_key if vdd is None else f"berry@{vdd:g}"
        v = chip.nominal_rel if vdd is None else vdd
        section = ("1 V (classical DQN)" if vdd is None else f"{v:.4g} Vmin (BERRY)")
        rows.append(modelled(section, "BER %", ref["ber_percent"], 100 * chip.ber(v), 0.10,
                             relative=True, note="chip 1's fitted V-BER curve",
                             fixes="" if vdd is None else "chip 1's BER curve (m, s), "
                                                          "fitted to these 13 points",
                             cause=Cause(MODEL, "the two-parameter probit curve's residual")))
        rows.append(modelled(section, "processing energy savings x",
                             ref["processing_energy_savings_x"], chip.energy_savings(v), 0.01,
                             fixes=BY_DEFINITION if vdd is None else CV2, cause=CV2_CAUSE))
        changes = (("flight energy change %", "flight_energy_change_percent", "flight_energy"),
                   ("missions change %", "missions_change_percent", "missions"))
        if key not in res.missions:
            note = res.missing_note("c3f2-classical", "c3f2-berry")
            rows.append(not_run(section, "success rate %", ref["success_rate_percent"], note))
            rows += [not_run(section, q, ref[c], note, fixes=MISSION_FITS.get((vdd, c), ""))
                     for q, c, _ in (*VOLTAGE_COLUMNS, *changes)]
            continue
        m, b = res.missions[key], res.missions[base_key]
        same = res.missions["berry@nominal"]
        success = success_cause(ref["success_rate_percent"], error_free,
                                None if vdd is None else res.drop(key, "berry@nominal"))
        rows.append(res.success_row(section, "success rate %", ref["success_rate_percent"],
                                    key, success))
        for quantity, column, metric in VOLTAGE_COLUMNS:
            rows.append(res.sampled_row(section, quantity, ref[column],
                                        res.estimate(getattr(m, metric)), WORLD,
                                        fixes=MISSION_FITS.get((vdd, column), "")))
        for quantity, column, metric in changes:
            if vdd is None:
                rows.append(modelled(section, quantity, ref[column], 0.0, 0.0,
                                     method="by definition", fixes=BY_DEFINITION,
                                     cause=Cause(MODEL, "0 by definition")))
                continue
            otherwise = (VOLTAGE_RESPONSE if metric == "flight_energy"
                         or success.kind == SIMULATOR else success)
            rows.append(res.change_row(section, quantity, ref[column], "change",
                                       getattr(m, metric), getattr(b, metric),
                                       getattr(same, metric), otherwise,
                                       fixes=MISSION_FITS.get((vdd, column), "")))
    return rows


# -- environments -------------------------------------------------------------------------

WORLDS = ("sparse", "medium", "dense")


def world_policies(world: str) -> tuple[str, str]:
    """(classical, BERRY) policy names of a world: the shipped pair on medium."""
    if world == "medium":
        return "c3f2-classical", "c3f2-berry"
    return f"c3f2-classical-{world}", f"c3f2-berry-{world}"


def plan_environments(budget: Budget, policies: Policies) -> Plan:
    needed = [n for w in WORLDS for n in world_policies(w)]
    base, plan = _planner(needed, budget, policies)
    for world in WORLDS:
        classical, berry = world_policies(world)
        if classical not in plan.missing and berry not in plan.missing:
            plan.cases.update(grid_cases(base, policies.find(classical), policies.find(berry),
                                         world=world, prefix=f"{world} "))
    return plan


class RobustVoltage:
    """The paper's criterion on one world, per resampled map set: the lowest grid voltage,
    scanning down from the highest, whose BERRY success rate is within 1 point of BERRY's
    rate at 1 V (stopping at the first voltage that is not)."""

    def __init__(self, res: Results, prefix: str) -> None:
        self.res, self.prefix = res, prefix
        self.grid = np.array(SWEEP_VDD)
        self.berry = [res.missions[f"{prefix}berry@{v:g}"] for v in SWEEP_VDD]
        self.top = res.missions[f"{prefix}berry@nominal"]
        self.classical = res.missions[f"{prefix}classical@nominal"]

    def pick(self, idx: np.ndarray) -> np.ndarray:
        """Index into the grid per set (-1: not even the highest voltage qualifies)."""
        top = self.top.success_rate(idx)
        rates = np.stack([m.success_rate(idx) for m in self.berry])
        fails = rates < top - WITHIN_POINTS / 100 - 1e-12
        first = np.where(fails.any(axis=0), fails.argmax(axis=0), len(self.berry))
        return first - 1

    def at_pick(self, values: Callable[[Missions, np.ndarray], np.ndarray],
                idx: np.ndarray) -> np.ndarray:
        pick = self.pick(idx)
        stacked = np.stack([values(m, idx) for m in self.berry])
        chosen = stacked[np.maximum(pick, 0), np.arange(len(pick))]
        return np.where(pick >= 0, chosen, np.nan)

    def vdd(self, idx: np.ndarray) -> np.ndarray:
        pick = self.pick(idx)
        return np.where(pick >= 0, self.grid[np.maximum(pick, 0)], np.nan)

    def half_width(self) -> float:
        """The half-width, in points, of the 95 % interval of BERRY's success difference
        between the chosen voltage and 1 V (the bootstrap's, or the binomial one of two
        independent rates where that is wider)."""
        _, low, high = self.res.estimate(lambda idx: 100 * (
            self.at_pick(lambda m, i: m.success_rate(i), idx) - self.top.success_rate(idx)))
        rate, n = float(self.top.success.mean()), self.top.success.size
        binomial = 100 * normal_half_width(2 * max(rate * (1 - rate), 1 / n), n)
        return max((high - low) / 2 if np.isfinite(low) else np.inf, binomial)

    def resolved(self) -> bool:
        """Whether the missions resolve the 1-point criterion."""
        return self.half_width() <= WITHIN_POINTS

    def resolution_note(self) -> str:
        half = self.half_width()
        if self.resolved():
            return f"the success difference is resolved to +-{half:.2g} points"
        return (f"the missions cannot resolve the 1-point criterion: the 95 % interval of a "
                f"success difference to 1 V is +-{half:.2g} points with "
                f"{self.top.success.size} missions per case")


def robust_voltage_cause(crit: RobustVoltage) -> Cause:
    """The class rule of a number read at the lowest robust voltage: `statistics` where the
    missions cannot resolve the paper's 1-point criterion (the voltage it picks is noise),
    `learning` where they can (BERRY's success falls at another voltage than the paper's)."""
    if crit.resolved():
        return Cause(LEARNING, "BERRY's success falls more than 1 point below its 1 V rate "
                               "at another voltage than the paper's")
    return Cause(STATISTICS, f"the missions cannot resolve the 1-point criterion "
                             f"(+-{crit.half_width():.2g} points)")


def compare_environments(res: Results) -> list[Comparison]:
    chip = Chip.load(REFERENCE_CHIP)
    savings = np.array([chip.energy_savings(v) for v in SWEEP_VDD])
    rows = []
    for ref in paper_table("environments"):
        world = ref["environment"].split("_")[0]
        section = ref["environment"]
        quantities = (("lowest robust vdd (x Vmin)", "lowest_robust_vdd_rel"),
                      ("processing energy savings x", "processing_energy_savings_x"),
                      ("flight energy reduction %", "flight_energy_reduction_percent"),
                      ("missions increase %", "missions_increase_percent"))
        if f"{world} berry@nominal" not in res.missions:
            note = res.missing_note(*world_policies(world))
            rows += [not_run(section, q, ref[c], note) for q, c in quantities]
            continue
        crit = RobustVoltage(res, f"{world} ")
        cause = robust_voltage_cause(crit)
        vdd = res.estimate(crit.vdd)
        rows.append(res.sampled_row(section, quantities[0][0], ref[quantities[0][1]], vdd,
                                    cause, note=crit.resolution_note(),
                                    resolution=on_grid(SWEEP_VDD)))
        rows.append(res.sampled_row(section, quantities[1][0], ref[quantities[1][1]],
                                    res.estimate(lambda idx, c=crit: np.where(
                                        c.pick(idx) >= 0, savings[np.maximum(c.pick(idx), 0)],
                                        np.nan)), cause, note="at our lowest robust voltage"))
        for (quantity, column), form, metric in zip(quantities[2:], ("reduction", "increase"),
                                                    (Missions.flight_energy, Missions.missions),
                                                    strict=True):
            rows.append(res.change_row(
                section, quantity, ref[column], form,
                lambda idx, c=crit, f=metric: c.at_pick(f, idx),
                lambda idx, c=crit, f=metric: f(c.classical, idx),
                lambda idx, c=crit, f=metric: f(c.top, idx), cause))
    return rows


# -- UAVs and models ----------------------------------------------------------------------

UAV_MODELS = {("crazyflie", "C3F2"): ("c3f2-classical", "c3f2-berry"),
              ("dji_tello", "C3F2"): ("c3f2-classical", "c3f2-berry"),
              ("dji_tello", "C5F4"): ("c5f4-classical", "c5f4-berry")}
UAV_FILES = {"crazyflie": "crazyflie", "dji_tello": "tello"}


def plan_uavs_models(budget: Budget, policies: Policies) -> Plan:
    base, plan = _planner(sorted({n for pair in UAV_MODELS.values() for n in pair}), budget,
                          policies)
    for (uav, model), (classical, berry) in UAV_MODELS.items():
        if classical in plan.missing or berry in plan.missing:
            continue
        case = replace(base.with_device(chip=REFERENCE_CHIP), ber=None, uav=UAV_FILES[uav])
        plan.cases[f"{uav} {model} classical@nominal"] = replace(
            case.with_device(vdd_rel=nominal()), policy=policies.find(classical))
        plan.cases[f"{uav} {model} berry@{OPERATING_VDD:g}"] = replace(
            case.with_device(vdd_rel=OPERATING_VDD), policy=policies.find(berry))
        plan.cases[f"{uav} {model} berry@nominal"] = replace(  # the voltage alone
            case.with_device(vdd_rel=nominal()), policy=policies.find(berry))
    return plan


UAV_FITS = {("crazyflie", "C3F2"): "the Crazyflie's compute (0.508 W) and rotor (7.30 W) "
                                  "power at 1 V (sim/uavs/crazyflie.yaml)",
            ("dji_tello", "C3F2"): "the Tello's rotor power at 1 V, 17.6 W (sim/uavs/tello.yaml)"}
"""The power shares a flight-chain constant was fitted to."""
UAV_CAUSES = {
    ("crazyflie", "C3F2"): VOLTAGE_RESPONSE,
    ("dji_tello", "C3F2"): Cause(MODEL, "the Tello's chain: thrust-to-weight 1.10 at 1 V, so "
                                        "the lighter heatsink speeds it up (16.7 % on the "
                                        "planner against 9.91 %, held out)"),
    ("dji_tello", "C5F4"): Cause(MODEL, "the C5F4's compute power scaled from the C3F2's by "
                                        "systolic energy per inference (2.11x): its heatsink "
                                        "weighs on the Tello's thin thrust margin")}
"""Why a row's numbers would differ once the reference policy is ruled out."""


def compare_uavs_models(res: Results) -> list[Comparison]:
    rows = []
    for ref in paper_table("uavs_models"):
        uav, model = ref["uav"], ref["policy"]
        section = f"{uav} {model}"
        compute = on_board(Network(ARCHITECTURES[model.lower()](), seed=0))
        share = Airframe.load(UAV_FILES[uav]).chain(nominal(), compute=compute).compute_share
        note = (f"the flight chain at 1 V with the {model}: compute power from its systolic "
                "energy per inference")
        fixes = UAV_FITS.get((uav, model), "")
        cause = UAV_CAUSES[(uav, model)]
        rows.append(modelled(section, "rotor power %", ref["rotor_power_percent"],
                             100 * (1 - share), 0.0, note=note, fixes=fixes, cause=cause))
        rows.append(modelled(section, "compute power %", ref["compute_power_percent"],
                             100 * share, 0.0, note=note, fixes=fixes,
                             cause=cause))
        key = f"{uav} {model} berry@{OPERATING_VDD:g}"
        quantities = (("BERRY flight energy reduction %", "flight_energy_reduction_percent",
                       "reduction", Missions.flight_energy),
                      ("BERRY missions increase %", "missions_increase_percent", "increase",
                       Missions.missions))
        if key not in res.missions:
            note = res.missing_note(*UAV_MODELS[(uav, model)])
            rows += [not_run(section, q, ref[c], note) for q, c, _, _ in quantities]
            continue
        b, c, same = (res.missions[f"{uav} {model} {k}"] for k in (
            f"berry@{OPERATING_VDD:g}", "classical@nominal", "berry@nominal"))
        for quantity, column, form, metric in quantities:
            rows.append(res.change_row(
                section, quantity, ref[column], form, partial(metric, b), partial(metric, c),
                partial(metric, same), cause,
                fixes=MISSION_FITS[(OPERATING_VDD, "flight_energy_change_percent")]
                if (uav, model, form) == ("crazyflie", "C3F2", "reduction") else ""))
    return rows


# -- on-device ----------------------------------------------------------------------------

ON_DEVICE_COLUMNS = (("learning energy J", "learning_energy_J", "learning_compute_J"),
                     ("processing energy savings x", "processing_energy_savings_x",
                      "processing_energy_savings_x"),
                     ("success rate %", "success_rate_percent", "success_rate_percent"),
                     ("flight energy J", "flight_energy_J", "flight_energy_J"),
                     ("missions per battery", "missions", "missions"))
"""(quantity, the paper's column, the column of `learn`'s report rows)."""


def learn_key(paper_steps: int, vdd: str, die: int) -> str:
    return f"{paper_steps} steps @{vdd} die {die}"


GUARDED = "guarded"
"""The on-device table's extra rows: this project's guarded learner (`rl.guard`, the main
job's default) at the longest run and 0.70 Vmin, beside the paper's learner."""


def guarded_key(die: int) -> str:
    return f"{GUARDED} {learn_key(PAPER_LEARN_STEPS[-1], '0.70', die)}"


def plan_on_device(budget: Budget, policies: Policies) -> Plan:
    """The paper's on-device learner (no guard: it learns and deploys its last weights) at
    both step counts and voltages, on every die; and the guarded learner as extra rows."""
    _, plan = _planner(["c3f2-classical", "c3f2-berry"], budget, policies)
    if plan.missing:
        return plan

    def config(vdd: float, die: int, steps: int, guard_window: int) -> LearnConfig:
        return LearnConfig(device=replace(budget.device, chip="chip2", vdd_rel=vdd, die=die),
                           steps=steps, uav="tello", world="medium",
                           eval_episodes=budget.learn_episodes,
                           learning_starts=budget.learning_starts,
                           init_from=policies.find("c3f2-berry"),
                           baseline=policies.find("c3f2-classical"),
                           guard_window=guard_window)

    for paper_steps, steps in zip(PAPER_LEARN_STEPS, budget.learn_steps, strict=True):
        for label, vdd in ON_DEVICE_VDD.items():
            for die in range(budget.dies):
                plan.learns[learn_key(paper_steps, label, die)] = config(vdd, die, steps, 0)
    for die in range(budget.dies):
        plan.learns[guarded_key(die)] = config(ON_DEVICE_VDD["0.70"], die,
                                               budget.learn_steps[-1],
                                               LearnConfig.guard_window)
    return plan


def on_device_values(res: Results, ref: dict[str, str], column: str) -> np.ndarray:
    """The per-die values of one paper cell: on-device rows from the run with its steps and
    vdd; the offline and baseline rows (the same die and missions in every run of a die)
    from the longest run at its vdd (the baseline: at 0.77 Vmin)."""
    mode = ref["mode"]
    steps = int(ref["learning_steps"]) if mode == "on_device_berry" else PAPER_LEARN_STEPS[-1]
    vdd = ref["vdd_rel"] if mode != "baseline" else "0.77"
    values = []
    for die in range(res.budget.dies):
        report = res.learned[learn_key(steps, vdd, die)]["report"]
        row = next(r for r in report["rows"] if r["mode"] == mode)
        values.append(np.nan if row[column] is None else float(row[column]))
    return np.array(values)


def _on_device_cells(res: Results):
    for ref in paper_table("on_device"):
        section = f"{ref['mode']} {ref['learning_steps']} steps @{ref['vdd_rel']}"
        for quantity, column, ours in ON_DEVICE_COLUMNS:
            if ref[column]:
                yield ref, section, quantity, column, ours


def dies_resampler(res: Results) -> Resampler:
    """The on-device table's resampler: its unit is the die."""
    return Resampler(res.budget.dies)


LEARNING_ENERGY_FIT = ("e1, the learning energy per step at 1 V, fitted in log to the four "
                       "learning energies (hw/energy.learning_compute_energy_J)")
BASELINE_ENERGY_FIT = ("the Tello's thrust (0.908 N), fitted to it on the scripted planner's "
                       "missions, not on a policy's")


def compare_on_device(res: Results) -> list[Comparison]:
    rows = []
    resampler = dies_resampler(res)
    baseline_ref = next(r for r in paper_table("on_device") if r["mode"] == "baseline")
    error_free = baseline_ref["success_rate_percent"]
    baseline = (on_device_values(res, baseline_ref, "success_rate_percent") if res.learned
                else None)
    for ref, section, quantity, column, ours in _on_device_cells(res):
        if not res.learned:
            rows.append(not_run(section, quantity, ref[column],
                                res.missing_note("c3f2-classical", "c3f2-berry")))
            continue
        values = on_device_values(res, ref, ours)
        defined = values[np.isfinite(values)]
        spread = (f"over {len(defined)} dies: sd {np.std(defined, ddof=1):.3g}, "
                  f"{defined.min():.4g} to {defined.max():.4g}" if len(defined) > 1
                  else f"{len(defined)} die{'s' * (len(defined) != 1)}")
        note = spread
        if column == "processing_energy_savings_x":
            rows.append(modelled(section, quantity, ref[column], float(values.mean()), 0.01,
                                 note="CV^2; the paper truncates to two decimals",
                                 fixes=BY_DEFINITION if ref["mode"] == "baseline" else CV2,
                                 cause=CV2_CAUSE))
            continue
        if column == "learning_energy_J":  # steps x energy per step at vdd: no sampling
            steps = res.learned[learn_key(int(ref["learning_steps"]), ref["vdd_rel"], 0)][
                "report"]["rows"][0]["learning_steps"]
            cause = (Cause(MODEL, "the frequency law's textbook V_th and alpha set the step "
                                  "time at vdd") if steps == int(ref["learning_steps"]) else
                     Cause(STATISTICS, f"this budget learns {steps} steps, not the paper's "
                                       f"{ref['learning_steps']}"))
            rows.append(modelled(section, quantity, ref[column], float(values.mean()), 0.02,
                                 relative=True, note=f"{steps} steps learned; the processor's "
                                 "energy for the learning steps at vdd (not the flight)",
                                 fixes=LEARNING_ENERGY_FIT, cause=cause))
            continue
        method = "bootstrap over dies"
        if column != "flight_energy_J":
            estimate = resampler.estimate(lambda idx, v=values: v[idx].mean(axis=1))
        else:
            # the mean over the successful missions of all dies (as over maps): each die
            # weighted by its successes, so a die without one (no flight energy) counts 0
            weight = on_device_values(res, ref, "success_rate_percent")
            v = np.where(np.isfinite(values), values, 0.0)
            estimate = resampler.estimate(
                lambda idx, w=weight, v=v: (w[idx] * v[idx]).sum(axis=1) / w[idx].sum(axis=1))
            note += "; the mean over the successful missions of all dies"
            if len(defined) < len(values):
                note += f" ({len(values) - len(defined)} without one)"
        missions = res.budget.learn_episodes  # per die
        paper_error = scaled_error(estimate, missions * len(values))
        if column == "success_rate_percent":  # pooled for the Wilson floor
            estimate = at_least_wilson(estimate, round(float(values.sum()) * missions / 100),
                                       missions * len(values))
            method += " (at least Wilson over missions)"
            paper_error = binomial_error(float(ref[column]))
        if column == "flight_energy_J":
            cause = WORLD
        else:
            drop = resampler.estimate(lambda idx, r=ref, b=baseline: (
                on_device_values(res, r, "success_rate_percent") - b)[idx].mean(axis=1))
            cause = success_cause(ref["success_rate_percent"], error_free,
                                  None if ref["mode"] == "baseline" else drop)
        rows.append(sampled(section, quantity, ref[column], estimate, method=method,
                            note=note, cause=cause, paper_error=paper_error,
                            fixes=BASELINE_ENERGY_FIT if (ref["mode"], column) == (
                                "baseline", "flight_energy_J") else ""))
    return rows


def notes_guarded(res: Results) -> list[str]:
    """The guarded learner beside the paper's, on the same dies at 0.70 Vmin (paired)."""
    keys = [(learn_key(PAPER_LEARN_STEPS[-1], "0.70", d), guarded_key(d))
            for d in range(res.budget.dies)]
    if not all(k in res.learned for pair in keys for k in pair):
        return []
    resampler = dies_resampler(res)
    lines = ["## The guarded learner (beyond the paper)", "",
             "This project's self-judging learner (`berry-edge learn`'s default: weights "
             "frozen per window of 25 missions, the best kept by a one-sided test, rollback "
             f"when worse), {PAPER_LEARN_STEPS[-1]:,} paper steps at 0.70 Vmin on the same "
             "dies and missions as the paper's learner above; mean over dies, 95 % bootstrap "
             "interval over dies, paired.", "",
             "| quantity | paper's learner | guarded | guarded - paper's |", "|---|---|---|---|"]
    for quantity, column in (("success rate %", "success_rate_percent"),
                             ("missions per battery", "missions")):
        per = {}
        for name, pick in (("paper", 0), ("guarded", 1)):
            values = []
            for pair in keys:
                row = next(r for r in res.learned[pair[pick]]["report"]["rows"]
                           if r["mode"] == "on_device_berry")
                values.append(np.nan if row[column] is None else float(row[column]))
            per[name] = np.array(values)
        cells = [resampler.estimate(lambda idx, v=v: v[idx].mean(axis=1))
                 for v in (per["paper"], per["guarded"], per["guarded"] - per["paper"])]
        lines.append(f"| {quantity} | " + " | ".join(
            f"{p:.4g} ({lo:.4g} to {hi:.4g})" for p, lo, hi in cells) + " |")
    return [*lines, ""]


def notes_on_device(res: Results) -> str:
    """The guarded learner's extra rows, and die 0 on its own: the same cells, no interval
    (one die, one set of missions)."""
    if not res.learned:
        return ""
    lines = [*notes_guarded(res), "## Die 0 on its own", "",
             "The main job's die (`berry-edge learn` defaults to die 0): one die, "
             f"{res.budget.learn_episodes} missions per row, no interval over dies.", "",
             "| row | quantity | paper | die 0 | difference |", "|---|---|---|---|---|"]
    for ref, section, quantity, column, ours in _on_device_cells(res):
        value = on_device_values(res, ref, ours)[0]
        lines.append(f"| {section} | {quantity} | {ref[column]} | {value:.4g} | "
                     f"{value - float(ref[column]):+.3g} |")
    return "\n".join(lines) + "\n"


# -- the flight chain ---------------------------------------------------------------------

CHAIN_FIT = Cause(MODEL, "the flight chain's fit (sim/uavs/crazyflie.yaml)")
STATED_FITS = {"heatsink_g": "the heatsink law (grams_per_W, offset_g)",
               "acceleration_mps2": "the frame mass and thrust (max_thrust_N, frame_g)",
               "safe_velocity_mps": "the safe-velocity law's exponent (v_ref is the paper's "
                                    "number at 1.28 Vmin)"}
"""The Crazyflie's stated pairs at 1.28 and 0.79 Vmin: which constants they fixed."""


def compare_flight_chain(res: Results) -> list[Comparison]:
    chips = Chip.load(REFERENCE_CHIP)
    frames = {uav: Airframe.load(uav) for uav in ("crazyflie", "tello")}
    top = {uav: a.chain(nominal()) for uav, a in frames.items()}
    c3f2, c5f4 = (Network(ARCHITECTURES[n](), seed=0).n_params() for n in ("c3f2", "c5f4"))
    rows = []
    for ref in paper_table("platforms"):
        key, paper = ref["key"], ref["value"]
        uav = key.split("_")[0]
        if uav in frames:
            rows.append(_platform_row(key, paper, ref["source"], frames[uav], top[uav]))
        elif key == "action_space_size":
            rows.append(modelled("policy", key, paper, N_ACTIONS, 0.0,
                                 fixes="by construction: PEDRA's 5 x 5 action grid",
                                 cause=Cause(MODEL, "the action grid")))
        elif key == "c3f2_params_MB":
            rows.append(modelled("policy", key, paper, c3f2 / 1e6, 0.0,
                                 note="int8 bytes of the C3F2 network",
                                 fixes="the C3F2's layer sizes, chosen to give it",
                                 cause=Cause(MODEL, "the C3F2's layer sizes")))
        elif key == "c5f4_params_ratio_vs_c3f2":
            rows.append(modelled("policy", key, paper, c5f4 / c3f2, 0.0,
                                 note="the paper gives no C5F4 layer list; the layers are the "
                                      "project's choice (berry_edge/nn/policies.py)",
                                 cause=Cause(MODEL, "the paper's C5F4 layer sizes are not "
                                                    "given in full: ours are a guess")))
        elif key == "fault_maps_per_case":
            rows.append(modelled("budget", key, paper, res.budget.maps, 0.0,
                                 method="this run's budget", fixes="this run's budget",
                                 cause=Cause(STATISTICS, "a smaller budget than the "
                                                         "paper's")))
        elif key == "operating_energy_reduction_1.28_to_0.79vmin_x":
            ratio = chips.energy_savings(0.55 / 0.70) / chips.energy_savings(0.90 / 0.70)
            rows.append(modelled("processor", key, paper, ratio, 0.01,
                                 note="CV^2 between 0.9 V and 0.55 V; the paper truncates",
                                 fixes=CV2, cause=CV2_CAUSE))
        else:
            match = re.fullmatch(r"(\w+?)_at_([\d.]+)vmin", key)
            quantity, vdd = match.group(1), float(match.group(2))
            chain = frames["crazyflie"].chain(vdd)
            ours = {"heatsink_g": chain.heatsink_g, "acceleration_mps2": chain.a_max_mps2,
                    "safe_velocity_mps": chain.v_safe_mps}[quantity]
            rows.append(modelled("crazyflie", key, paper, ours, 0.0,
                                 note="calibrated to this number (sim/uavs/crazyflie.yaml)",
                                 fixes=STATED_FITS[quantity], cause=CHAIN_FIT))
    return rows


THRUST_FROM_ACCELERATION = ("the thrust is fitted to the paper's acceleration pair, not to "
                            "its payload")


def _platform_row(key: str, paper: str, source: str, frame: Airframe, top) -> Comparison:
    uav = key.split("_")[0]
    if key.endswith("takeoff_mass_g"):
        return modelled(uav, key, paper, top.mass_g, 0.0, method="by construction",
                        note="frame + the C3F2's heatsink at 1 V; the frame is the stated "
                             "take-off mass less that heatsink",
                        fixes="the frame mass (take-off mass less the 1 V heatsink)",
                        cause=Cause(MODEL, "the frame is derived from this number"))
    if key.endswith("max_payload_g"):
        return modelled(uav, key, paper, frame.max_thrust_N / GRAVITY * 1e3 - top.mass_g, 0.0,
                        note="thrust / g minus the 1 V mass; the thrust is fitted to the "
                             "acceleration pair, not to the payload",
                        cause=Cause(MODEL, THRUST_FROM_ACCELERATION))
    if key.endswith("battery_mAh"):
        volts = float(re.search(r"([\d.]+) V", source).group(1))
        return modelled(uav, key, paper, frame.battery_J / (3.6 * volts), 0.0,
                        method="by construction", note=f"battery J / ({volts} V x 3.6)",
                        fixes="by construction: the battery's joules",
                        cause=Cause(MODEL, "the battery's joules"))
    return modelled(uav, key, paper, frame.battery_J / top.total_power_W / 60, 0.0,
                    note="battery over the rotor + compute power at 1 V (hover)",
                    cause=Cause(MODEL, "hover at the 1 V power of a mass with the heatsink "
                                       "on top of the stated take-off mass"))


TABLES: dict[str, Table] = {t.name: t for t in (
    Table("robustness", "success rate under random bit errors p = 0 .. 1 % "
          "(classical DQN vs BERRY, weights and activations)",
          plan_robustness, compare_robustness),
    Table("chips", "BERRY on the two profiled chips at the voltages where chip 1 shows "
          "0.16 % and 0.74 % (success rate, flight energy)", plan_chips, compare_chips),
    Table("voltage", "the voltage sweep 0.86 .. 0.64 Vmin: BER, processing energy savings, "
          "success, flight distance / time / energy, missions (chip 1; chip 2 in the figure)",
          plan_voltage, compare_voltage),
    Table("environments", "sparse / medium / dense worlds: lowest robust voltage and there "
          "the energy savings, flight energy reduction and missions increase",
          plan_environments, compare_environments),
    Table("uavs-models", "Crazyflie C3F2, Tello C3F2, Tello C5F4 at 0.77 Vmin: power shares, "
          "flight energy reduction, missions increase", plan_uavs_models, compare_uavs_models),
    Table("on-device", "on-device learning on chip 2 (Tello): 4,000 and 6,000 steps at 0.77 "
          "and 0.70 Vmin over dies, against offline BERRY and the 1 V baseline",
          plan_on_device, compare_on_device, notes_on_device),
    Table("flight-chain", "the cyber-physical chain's stated numbers: heatsink, acceleration, "
          "safe velocity, airframe facts, the policy sizes",
          lambda budget, policies: Plan(), compare_flight_chain),
)}
