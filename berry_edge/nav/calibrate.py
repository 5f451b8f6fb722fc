"""Fit the flight chain's time and energy constants on flown missions, once, from scratch.

    python -m berry_edge.nav.calibrate

The missions are the scripted planner's (berry_edge.nav.planner) on the medium world's first
MAPS report maps (seeds REPORT_SEED_BASE + i), the successful ones: a fixed reference that no
trained policy changes (about 20 s to fly). Their legs do not depend on the voltage or the
airframe (the chain only times them), so they are flown once and timed at every voltage. The
heatsink, a_max and v_safe constants are not refitted: they reproduce the paper's pairs at
1.28 / 0.79 Vmin exactly.

Fitted together, each target the paper's (voltage sweep table unless named):

- the turn acceleration (a fraction of a_max) and the accelerator's clock at 1 V: the 1 V
  mission takes 6.81 s and the 0.77 Vmin mission 6.35 s. The command latency adds the same to
  every leg (the forward pass, cycles / f(V)), so for each turn fraction the clock follows in
  closed form from the 1 V time and the 0.77 Vmin time fixes the fraction;
- the compute and rotor powers: 53.19 J at 1 V with compute 6.5 % of the power (UAVs table);
- the rotor exponent: 44.88 J at 0.77 Vmin;
- the Tello (same accelerator, turn law and rotor exponent): rotor power for compute 2.8 % of
  its power (UAVs table), thrust for 294.7 J at 1 V (on-device table, baseline row);
- the processor energy of one learning step at 1 V: one constant for the on-device table's
  four learning energies, through `berry_edge.hw.energy.learning_compute_energy_J`.

It prints every target with the model's value and error, then the held-out numbers (the sweep's
0.86-0.79 Vmin rows, the Tello's flight energy reduction at 0.77 Vmin), then the constants to
write into `sim/uavs/*.yaml` and `berry_edge/hw/energy.py`. The tests time the same missions
from `tests/data/planner_missions_medium.npz`; after a change to the planner or the world,
rewrite it with `fly_planner(MAPS).save(path)`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from berry_edge.errors import BerryError
from berry_edge.hw import energy
from berry_edge.hw.chip import parse_vdd
from berry_edge.nav.env import UavNavEnv
from berry_edge.nav.flight import GRAVITY, Airframe, Chain, flight_times
from berry_edge.nav.planner import fly
from berry_edge.reference import paper_table

REPORT_SEED_BASE = 2_000_000_000
"""The report maps' first seed, berry_edge.rl.rollout.REPORT_SEED_BASE (nav may not import rl;
a test keeps the two equal)."""
MAPS = 250
NOMINAL = parse_vdd("nominal")
MIN_MISSIONS = 200
PAPER = {"time_1V_s": 6.81, "energy_1V_J": 53.19, "compute_share_1V": 0.065,
         "time_077_s": 6.35, "energy_077_J": 44.88, "tello_compute_share_1V": 0.028,
         "tello_energy_1V_J": 294.7, "tello_reduction_077": 0.0991}
"""The paper's numbers the fit uses (voltage sweep, UAVs and on-device tables)."""
HELD_OUT_VDD = (0.86, 0.84, 0.83, 0.81, 0.80, 0.79)
"""Voltage-sweep rows the fit does not use: success is flat there, so the paper's missions are
the same missions as at 1 V and 0.77 Vmin."""


@dataclass(frozen=True)
class Missions:
    """Flown missions as NaN-padded leg tables (row i: mission i's legs in order)."""

    seeds: np.ndarray
    lengths: np.ndarray
    turns: np.ndarray

    @property
    def mean_legs(self) -> float:
        return float(np.mean((~np.isnan(self.lengths)).sum(axis=1)))

    def save(self, path: Path) -> None:
        np.savez_compressed(path, seeds=self.seeds, lengths=self.lengths, turns=self.turns)

    @classmethod
    def load(cls, path: Path) -> Missions:
        with np.load(path) as data:
            return cls(data["seeds"], data["lengths"], data["turns"])


def episode_legs(path: np.ndarray, heading: float) -> tuple[np.ndarray, np.ndarray]:
    """(lengths, turns) of the legs between the visited positions of an episode, as the
    environment times them (the first turn from the initial heading)."""
    steps = np.diff(path, axis=0)
    lengths = np.linalg.norm(steps, axis=1)
    directions = steps / lengths[:, None]
    before = np.vstack([[math.cos(heading), math.sin(heading), 0.0], directions[:-1]])
    turns = np.arccos(np.clip((directions * before).sum(axis=1), -1.0, 1.0))
    return lengths, turns


def fly_planner(maps: int, world: str = "medium") -> Missions:
    """The scripted planner on the first `maps` report maps of `world`, successful missions."""
    env = UavNavEnv(world)
    seeds, legs = [], []
    for i in range(maps):
        seed = REPORT_SEED_BASE + i
        episode = fly(env, seed)
        if episode.info["success"]:
            seeds.append(seed)
            legs.append(episode_legs(episode.path, env.layout.heading))
    width = max(len(length) for length, _ in legs)
    table = np.full((2, len(legs), width), np.nan)
    for row, (length, turn) in enumerate(legs):
        table[0, row, :len(length)] = length
        table[1, row, :len(turn)] = turn
    return Missions(np.array(seeds), table[0], table[1])


def timed_chain(airframe: Airframe, vdd_rel: float, clock_hz: float) -> Chain:
    """The airframe's chain at `vdd_rel` with the accelerator clocked at `clock_hz` at 1 V."""
    chain = airframe.chain(vdd_rel)
    f = energy.frequency_hz(chain.vdd_volts) * clock_hz / energy.NOMINAL_FREQUENCY_HZ
    return replace(chain, command_latency_s=airframe.decision_cycles / f)


def mean_time(airframe: Airframe, vdd_rel: float, clock_hz: float, missions: Missions) -> float:
    return float(flight_times(timed_chain(airframe, vdd_rel, clock_hz),
                              missions.lengths, missions.turns).mean())


def bisect(f: Callable[[float], float], lo: float, hi: float, rel_tol: float = 1e-10) -> float:
    """A root of f in [lo, hi] (f(lo) and f(hi) of opposite signs)."""
    f_lo = f(lo)
    if (f_lo > 0) == (f(hi) > 0):
        raise BerryError(f"calibration: no root in [{lo:g}, {hi:g}]")
    while hi - lo > rel_tol * abs(hi):
        mid = 0.5 * (lo + hi)
        f_mid = f(mid)
        if (f_mid > 0) == (f_lo > 0):
            lo, f_lo = mid, f_mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class Fit:
    turn_acceleration_fraction: float
    clock_hz: float
    compute_nominal_W: float
    rotor_ref_W: float
    rotor_ref_mass_g: float
    rotor_exponent: float
    tello_max_thrust_N: float
    tello_rotor_ref_W: float
    tello_rotor_ref_mass_g: float
    learning_step_energy_J: float

    def airframes(self, crazyflie: Airframe, tello: Airframe) -> tuple[Airframe, Airframe]:
        shared = {"turn_acceleration_fraction": self.turn_acceleration_fraction,
                  "compute_nominal_W": self.compute_nominal_W,
                  "rotor_exponent": self.rotor_exponent}
        return (replace(crazyflie, **shared, rotor_ref_W=self.rotor_ref_W,
                        rotor_ref_mass_g=self.rotor_ref_mass_g),
                replace(tello, **shared, max_thrust_N=self.tello_max_thrust_N,
                        rotor_ref_W=self.tello_rotor_ref_W,
                        rotor_ref_mass_g=self.tello_rotor_ref_mass_g))


def fit(missions: Missions, crazyflie: Airframe, tello: Airframe) -> Fit:
    """Every time and energy constant, from the missions and the paper's numbers (PAPER)."""
    if len(missions.seeds) < MIN_MISSIONS:
        raise BerryError(f"calibration needs >= {MIN_MISSIONS} successful missions, "
                         f"got {len(missions.seeds)}")
    legs = missions.mean_legs
    slow_down = energy.frequency_hz(NOMINAL * energy.VMIN_VOLTS) / energy.frequency_hz(
        0.77 * energy.VMIN_VOLTS)  # command latency at 0.77 Vmin / at 1 V
    free = math.inf  # no latency: the kinematic time alone

    def latency_1v(fraction: float) -> float:
        cf = replace(crazyflie, turn_acceleration_fraction=fraction)
        return (PAPER["time_1V_s"] - mean_time(cf, NOMINAL, free, missions)) / legs

    def time_077_error(fraction: float) -> float:
        cf = replace(crazyflie, turn_acceleration_fraction=fraction)
        return (mean_time(cf, 0.77, free, missions) + legs * latency_1v(fraction) * slow_down
                - PAPER["time_077_s"])

    lowest = bisect(latency_1v, 0.05, 5.0)  # below it the kinematics alone take too long
    fraction = bisect(time_077_error, lowest * (1 + 1e-9), 5.0)
    clock = crazyflie.decision_cycles / latency_1v(fraction)
    cf = replace(crazyflie, turn_acceleration_fraction=fraction)

    power_1v = PAPER["energy_1V_J"] / mean_time(cf, NOMINAL, clock, missions)
    compute = PAPER["compute_share_1V"] * power_1v
    rotor_ref = power_1v - compute
    cf = replace(cf, compute_nominal_W=compute, rotor_ref_W=rotor_ref)
    ref_mass = cf.chain(NOMINAL).mass_g
    low = cf.chain(0.77)
    rotor_077 = PAPER["energy_077_J"] / mean_time(cf, 0.77, clock, missions) \
        - low.compute_power_W
    exponent = math.log(rotor_077 / rotor_ref) / math.log(low.mass_g / ref_mass)

    tello = replace(tello, turn_acceleration_fraction=fraction, compute_nominal_W=compute,
                    rotor_exponent=exponent)
    tello_power = compute / PAPER["tello_compute_share_1V"]
    tello_time = PAPER["tello_energy_1V_J"] / tello_power
    tello_mass = tello.chain(NOMINAL).mass_g  # the thrust does not change the mass
    weight = tello_mass * 1e-3 * GRAVITY
    thrust = bisect(lambda t: mean_time(replace(tello, max_thrust_N=t), NOMINAL, clock,
                                        missions) - tello_time, weight * 1.001, weight * 5)
    return Fit(fraction, clock, compute, rotor_ref, ref_mass, exponent, thrust,
               tello_power - compute, tello_mass, learning_step_energy())


def paper_learning_energies() -> list[dict[str, float]]:
    """The on-device table's rows with a learning energy: steps, volts, joules."""
    rows = paper_table("on_device")
    return [{"steps": int(r["learning_steps"]), "vdd_rel": float(r["vdd_rel"]),
             "joules": float(r["learning_energy_J"])} for r in rows if r["learning_energy_J"]]


def learning_step_energy() -> float:
    """The one constant for all four learning energies: least squares in log (the geometric
    mean of paper / model-per-joule)."""
    ratios = [r["joules"] / energy.learning_compute_energy_J(
        r["steps"], energy.rel_to_volts(r["vdd_rel"]), step_energy_nominal_J=1.0)
        for r in paper_learning_energies()]
    return float(np.exp(np.mean(np.log(ratios))))


def mission_figures(airframe: Airframe, vdd_rel: float, clock_hz: float,
                    missions: Missions) -> tuple[np.ndarray, np.ndarray]:
    """Per-mission flight time and energy at `vdd_rel`."""
    chain = timed_chain(airframe, vdd_rel, clock_hz)
    times = flight_times(chain, missions.lengths, missions.turns)
    return times, times * chain.total_power_W


def ci95(values: np.ndarray) -> float:
    return float(1.96 * np.std(values, ddof=1) / math.sqrt(len(values)))


def report(result: Fit, missions: Missions, crazyflie: Airframe, tello: Airframe) -> list[str]:
    """The lines the script prints: targets, held-out numbers, constants."""
    cf, te = result.airframes(crazyflie, tello)
    clock = result.clock_hz

    def line(name: str, paper: float, model: float, spread: float | None = None) -> str:
        ci = f" +- {spread:.3f} (95% CI)" if spread is not None else ""
        return (f"  {name:<44} paper {paper:>9.4g}   model {model:>9.4f}{ci}   "
                f"error {100 * (model / paper - 1):+6.2f} %")

    t1, e1 = mission_figures(cf, NOMINAL, clock, missions)
    t77, e77 = mission_figures(cf, 0.77, clock, missions)
    _, et1 = mission_figures(te, NOMINAL, clock, missions)
    _, et77 = mission_figures(te, 0.77, clock, missions)
    chain = cf.chain(NOMINAL)
    lines = [f"{len(missions.seeds)} successful planner missions on the medium world's report "
             f"maps, {missions.mean_legs:.2f} legs and "
             f"{np.nanmean(np.nansum(missions.lengths, axis=1)):.2f} m on average",
             "fitted targets:",
             line("crazyflie 1 V mission time s", PAPER["time_1V_s"], t1.mean(), ci95(t1)),
             line("crazyflie 1 V mission energy J", PAPER["energy_1V_J"], e1.mean(), ci95(e1)),
             line("crazyflie 1 V compute share", PAPER["compute_share_1V"], chain.compute_share),
             line("crazyflie 0.77 Vmin mission time s", PAPER["time_077_s"], t77.mean(),
                  ci95(t77)),
             line("crazyflie 0.77 Vmin mission energy J", PAPER["energy_077_J"], e77.mean(),
                  ci95(e77)),
             line("tello 1 V compute share", PAPER["tello_compute_share_1V"],
                  te.chain(NOMINAL).compute_share),
             line("tello 1 V mission energy J", PAPER["tello_energy_1V_J"], et1.mean(),
                  ci95(et1))]
    for row in paper_learning_energies():
        model = energy.learning_compute_energy_J(
            row["steps"], energy.rel_to_volts(row["vdd_rel"]), result.learning_step_energy_J)
        lines.append(line(f"learning energy J, {row['steps']} steps at {row['vdd_rel']} Vmin",
                          row["joules"], model))
    lines.append("held out (no constant fitted to them):")
    for vdd, paper_row in sweep_rows().items():
        t, e = mission_figures(cf, vdd, clock, missions)
        lines.append(line(f"crazyflie {vdd} Vmin mission time s", paper_row["flight_time_s"],
                          t.mean(), ci95(t)))
        lines.append(line(f"crazyflie {vdd} Vmin mission energy J",
                          paper_row["flight_energy_J"], e.mean(), ci95(e)))
    lines.append(line("tello flight energy reduction at 0.77 Vmin",
                      PAPER["tello_reduction_077"], 1 - et77.mean() / et1.mean()))
    lines += ["exact pairs (not refitted):"] + [
        f"  {vdd} Vmin: heatsink {c.heatsink_g:.3f} g, a_max {c.a_max_mps2:.3f} m/s^2, "
        f"v_safe {c.v_safe_mps:.3f} m/s" for vdd, c in ((v, cf.chain(v)) for v in (1.28, 0.79))]
    lines += ["constants:",
              f"  both uavs  autonomy.turn_acceleration_fraction  "
              f"{result.turn_acceleration_fraction:.5g}",
              f"  both uavs  compute.nominal_power_W              {result.compute_nominal_W:.5g}",
              f"  both uavs  rotor_power.exponent                 {result.rotor_exponent:.5g}",
              f"  crazyflie  rotor_power.ref_W                    {result.rotor_ref_W:.5g}",
              f"  crazyflie  rotor_power.ref_mass_g               {result.rotor_ref_mass_g:.5g}",
              f"  tello      mass.max_thrust_N                    {result.tello_max_thrust_N:.5g}",
              f"  tello      rotor_power.ref_W                    {result.tello_rotor_ref_W:.5g}",
              f"  tello      rotor_power.ref_mass_g               "
              f"{result.tello_rotor_ref_mass_g:.5g}",
              f"  energy.py  NOMINAL_FREQUENCY_HZ                 {result.clock_hz:.5g}",
              f"  energy.py  LEARNING_STEP_ENERGY_NOMINAL_J       "
              f"{result.learning_step_energy_J:.5g}",
              f"  (command latency at 1 V: {1e3 * cf.decision_cycles / clock:.3g} ms per leg; "
              f"1 V mission: {t1.mean():.3f} s of which "
              f"{missions.mean_legs * cf.decision_cycles / clock:.3f} s latency)"]
    return lines


def sweep_rows() -> dict[float, dict[str, float]]:
    """The held-out rows of the paper's voltage sweep: vdd -> time, energy."""
    rows = {r["vdd_rel"]: r for r in paper_table("voltage_sweep")}
    return {v: {k: float(rows[f"{v:.2f}"][k]) for k in ("flight_time_s", "flight_energy_J")}
            for v in HELD_OUT_VDD}


def main() -> int:
    missions = fly_planner(MAPS)
    crazyflie, tello = Airframe.load("crazyflie"), Airframe.load("tello")
    print("\n".join(report(fit(missions, crazyflie, tello), missions, crazyflie, tello)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
