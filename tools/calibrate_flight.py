"""Fit every constant of the flight chain, once, from scratch.

    python tools/calibrate_flight.py

A script of the repository, not of the package: it writes nothing, and what it fits is
copied by hand into the data and modules the package reads at run time (the constants of
`sim/uavs/*.yaml` and `berry_edge/hw/energy.py`, the flown reference missions
`sim/missions/planner_medium.npz` that `berry-edge flight` and `reproduce`'s flight-chain
table time). The package never imports it; `tests/test_flight.py` does, to hold the stored
constants to a fresh fit.

The missions are the scripted planner's (berry_edge.nav.planner) on the medium world's first
MAPS report maps (seeds REPORT_SEED_BASE + i), the successful ones: a fixed reference that no
trained policy changes (about 20 s to fly), stored as the flown reference missions
(berry_edge.nav.flight.REFERENCE_MISSIONS). Their legs do not depend on the voltage or the
airframe (the chain only times them), so they are flown once and timed at every voltage.

Fitted, each to the paper's numbers named (voltage sweep table unless named):

- the heatsink law (exact) to 3.26 / 1.22 g at 1.28 / 0.79 Vmin. The take-off mass is the
  paper's (27 g), so the frame is 27 g less the heatsink at 1 V, and one constant is left for
  the acceleration pair: the thrust, least squares in relative error, to a_max 6.37 / 7.56
  m/s^2. The velocity law (exact) to 4.91 / 5.43 m/s at the chain's a_max there;
- the frequency law's threshold V_th to the ratio of the on-device table's learning energies
  at 0.70 and 0.77 Vmin (at equal steps), and the processor energy of one learning step at
  1 V to their level (one constant for the four, least squares in log);
- the turn acceleration (a fraction of a_max) and the accelerator's clock at 1 V: the 1 V
  mission takes 6.81 s and the 0.77 Vmin mission 6.35 s. The command latency adds the same to
  every leg (the C3F2 forward pass, cycles / f(V)), so for each turn fraction the clock follows
  in closed form from the 1 V time and the 0.77 Vmin time fixes the fraction;
- the compute and rotor powers: 53.19 J at 1 V with compute 6.5 % of the power (UAVs table);
- the rotor exponent: 44.88 J at 0.77 Vmin;
- the Tello (the same accelerator, heatsink, velocity and turn laws and rotor exponent; its own
  80 g take-off mass): rotor power for compute 2.8 % of its power (UAVs table), thrust for
  294.7 J at 1 V (on-device table, baseline row).

The exact heatsink pair makes the heatsink at every voltage independent of the compute power,
so the kinematics are fitted before the powers, and the heatsink law is refitted once with the
fitted power.

It prints every target with the model's value and error, then the held-out numbers (the sweep's
0.86-0.79 Vmin rows with the kinematic time alone, the Tello's flight energy reduction at
0.77 Vmin with the thrust that would meet it, the airframe facts),
then the constants to write into `sim/uavs/*.yaml` and `berry_edge/hw/energy.py`. The tests
time the stored missions; after a change to the planner or the world, rewrite them with
`fly_planner(MAPS).save(Path("sim/missions/planner_medium.npz"))`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from berry_edge.constants import REPORT_SEED_BASE
from berry_edge.errors import BerryError
from berry_edge.hw import energy
from berry_edge.hw.chip import parse_vdd
from berry_edge.nav.env import UavNavEnv
from berry_edge.nav.flight import (
    C3F2,
    GRAVITY,
    Airframe,
    Chain,
    Compute,
    Missions,
    flight_times,
)
from berry_edge.nav.planner import fly
from berry_edge.reference import paper_table
from berry_edge.stats import mean_interval

MAPS = 250
NOMINAL = parse_vdd("nominal")
MIN_MISSIONS = 200
PAIR_VDD = (1.28, 0.79)
"""The voltages of the paper's heatsink / acceleration / velocity pairs."""
PAPER = {"time_1V_s": 6.81, "energy_1V_J": 53.19, "compute_share_1V": 0.065,
         "time_077_s": 6.35, "energy_077_J": 44.88, "tello_compute_share_1V": 0.028,
         "tello_energy_1V_J": 294.7, "tello_reduction_077": 0.0991}
"""The paper's numbers the fit uses or holds out (voltage sweep, UAVs and on-device tables)."""
HELD_OUT_VDD = (0.86, 0.84, 0.83, 0.81, 0.80, 0.79)
"""Voltage-sweep rows the fit does not use: success is flat there, so the paper's missions are
the same missions as at 1 V and 0.77 Vmin."""
YAML_KEYS = {"mass.max_thrust_N": "max_thrust_N", "compute.nominal_power_W": "compute_nominal_W",
             "heatsink.grams_per_W": "heatsink_g_per_W", "heatsink.offset_g": "heatsink_offset_g",
             "safe_velocity.a_ref_mps2": "a_ref_mps2",
             "safe_velocity.exponent": "velocity_exponent",
             "safe_velocity.stopping_distance_m": "stopping_distance_m",
             "rotor_power.ref_W": "rotor_ref_W", "rotor_power.exponent": "rotor_exponent",
             "autonomy.turn_acceleration_fraction": "turn_acceleration_fraction"}
"""The fitted constants of sim/uavs/*.yaml: YAML key -> Airframe field."""


def pair(quantity: str) -> tuple[float, float]:
    """The paper's `quantity` (heatsink_g, acceleration_mps2, safe_velocity_mps) at PAIR_VDD."""
    table = {r["key"]: float(r["value"]) for r in paper_table("platforms")}
    high, low = (table[f"{quantity}_at_{v}vmin"] for v in PAIR_VDD)
    return high, low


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


def timed_chain(airframe: Airframe, vdd_rel: float, clock_hz: float, threshold_volts: float,
                compute: Compute = C3F2) -> Chain:
    """The airframe's chain at `vdd_rel` with the accelerator clocked at `clock_hz` at 1 V and
    the frequency law's threshold at `threshold_volts`."""
    chain = airframe.chain(vdd_rel, compute=compute)
    f = clock_hz * energy.clock_ratio(chain.vdd_volts, threshold_volts)
    return replace(chain, command_latency_s=compute.cycles / f)


def mission_figures(airframe: Airframe, vdd_rel: float, clock_hz: float,
                    threshold_volts: float, missions: Missions, compute: Compute = C3F2
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Per-mission flight time and energy at `vdd_rel`."""
    chain = timed_chain(airframe, vdd_rel, clock_hz, threshold_volts, compute)
    times = flight_times(chain, missions.lengths, missions.turns)
    return times, times * chain.total_power_W


def mean_time(airframe: Airframe, vdd_rel: float, clock_hz: float, threshold_volts: float,
              missions: Missions) -> float:
    return float(mission_figures(airframe, vdd_rel, clock_hz, threshold_volts,
                                 missions)[0].mean())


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
    """Every fitted constant: the two airframes as fitted, the frequency law's threshold and
    clock at 1 V, and the processor energy of one learning step at 1 V."""

    crazyflie: Airframe
    tello: Airframe
    threshold_volts: float
    clock_hz: float
    learning_step_energy_J: float


def fit_kinematics(airframe: Airframe) -> Airframe:
    """The heatsink law, thrust and velocity law fitted to the paper's pairs at PAIR_VDD, for
    the airframe's compute power and take-off mass."""
    (hs_hi, hs_lo), (a_hi, a_lo), (v_hi, v_lo) = (pair(q) for q in (
        "heatsink_g", "acceleration_mps2", "safe_velocity_mps"))
    tdp_hi, tdp_lo = (airframe.compute_nominal_W * energy.energy_scale(energy.rel_to_volts(v))
                      for v in PAIR_VDD)
    per_w = (hs_hi - hs_lo) / (tdp_hi - tdp_lo)
    fitted = replace(airframe, heatsink_g_per_W=per_w, heatsink_offset_g=hs_hi - per_w * tdp_hi)
    frame_kg = fitted.frame_mass_g * 1e-3
    # a_max = F / m - g against (a_hi, a_lo): relative residuals F x_i - c_i, least squares
    x = np.array([1 / ((frame_kg + hs_hi * 1e-3) * a_hi), 1 / ((frame_kg + hs_lo * 1e-3) * a_lo)])
    c = np.array([1 + GRAVITY / a_hi, 1 + GRAVITY / a_lo])
    fitted = replace(fitted, max_thrust_N=float(x @ c / (x @ x)))
    chain_hi, chain_lo = (fitted.chain(v).a_max_mps2 for v in PAIR_VDD)
    return replace(fitted, v_ref_mps=v_hi, a_ref_mps2=chain_hi,
                   velocity_exponent=math.log(v_lo / v_hi) / math.log(chain_lo / chain_hi),
                   stopping_distance_m=v_hi ** 2 / (2 * chain_hi))


def learning_ratio_target() -> float:
    """The paper's learning energy at 0.70 over 0.77 Vmin at equal steps (the geometric mean
    of its two ratios, 4,000 and 6,000 steps)."""
    by = {(r["steps"], r["vdd_rel"]): r["joules"] for r in paper_learning_energies()}
    ratios = [by[(s, 0.70)] / by[(s, 0.77)] for s in sorted({s for s, _ in by})]
    return float(np.exp(np.mean(np.log(ratios))))


def learning_ratio(threshold_volts: float) -> float:
    """The model's learning energy at 0.70 over 0.77 Vmin with V_th = `threshold_volts`."""
    low, high = (energy.learning_compute_energy_J(1, energy.rel_to_volts(v), 1.0,
                                                  threshold_volts) for v in (0.70, 0.77))
    return low / high


def fit_threshold() -> float:
    """V_th for which the step time the clock stretches gives the paper's learning-energy
    ratio between 0.70 and 0.77 Vmin (alpha stays textbook: one ratio, one constant)."""
    target = learning_ratio_target()
    return bisect(lambda t: learning_ratio(t) - target, 0.0,
                  energy.rel_to_volts(0.70) * (1 - 1e-6))


def fit(missions: Missions, crazyflie: Airframe, tello: Airframe) -> Fit:
    """Every constant, from the missions and the paper's numbers (PAPER, the platforms and
    on-device tables)."""
    if len(missions.seeds) < MIN_MISSIONS:
        raise BerryError(f"calibration needs >= {MIN_MISSIONS} successful missions, "
                         f"got {len(missions.seeds)}")
    threshold = fit_threshold()
    legs = missions.mean_legs
    slow_down = 1 / energy.clock_ratio(energy.rel_to_volts(0.77), threshold)  # latency / 1 V's
    free = math.inf  # no latency: the kinematic time alone
    cf = fit_kinematics(crazyflie)

    def latency_1v(fraction: float) -> float:
        turned = replace(cf, turn_acceleration_fraction=fraction)
        return (PAPER["time_1V_s"] - mean_time(turned, NOMINAL, free, threshold, missions)) / legs

    def time_077_error(fraction: float) -> float:
        turned = replace(cf, turn_acceleration_fraction=fraction)
        return (mean_time(turned, 0.77, free, threshold, missions)
                + legs * latency_1v(fraction) * slow_down - PAPER["time_077_s"])

    lowest = bisect(latency_1v, 0.05, 5.0)  # below it the kinematics alone take too long
    fraction = bisect(time_077_error, lowest * (1 + 1e-9), 5.0)
    clock = C3F2.cycles / latency_1v(fraction)
    cf = replace(cf, turn_acceleration_fraction=fraction)

    power_1v = PAPER["energy_1V_J"] / mean_time(cf, NOMINAL, clock, threshold, missions)
    compute = PAPER["compute_share_1V"] * power_1v
    cf = fit_kinematics(replace(cf, compute_nominal_W=compute, rotor_ref_W=power_1v - compute))
    low = cf.chain(0.77)
    rotor_077 = PAPER["energy_077_J"] / mean_time(cf, 0.77, clock, threshold, missions) \
        - low.compute_power_W
    cf = replace(cf, rotor_exponent=math.log(rotor_077 / cf.rotor_ref_W)
                 / math.log(low.mass_g / cf.takeoff_mass_g))

    shared = {field: getattr(cf, field) for field in YAML_KEYS.values()
              if field not in ("max_thrust_N", "rotor_ref_W")}
    tello_power = compute / PAPER["tello_compute_share_1V"]
    tello = replace(tello, **shared, v_ref_mps=cf.v_ref_mps, rotor_ref_W=tello_power - compute)
    tello = tello_with_thrust(tello, lambda t: mean_time(t, NOMINAL, clock, threshold, missions)
                              - PAPER["tello_energy_1V_J"] / tello_power)
    return Fit(cf, tello, threshold, clock, learning_step_energy(threshold))


def tello_with_thrust(tello: Airframe, error: Callable[[Airframe], float]) -> Airframe:
    """The Tello with the thrust for which `error` (of the Tello with that thrust) is zero,
    between just lifting its take-off mass and five times that."""
    weight = tello.takeoff_mass_g * 1e-3 * GRAVITY
    thrust = bisect(lambda t: error(replace(tello, max_thrust_N=t)), weight * 1.001, weight * 5)
    return replace(tello, max_thrust_N=thrust)


def reduction_077(airframe: Airframe, result: Fit, missions: Missions) -> float:
    """The flight energy reduction from 1 V to 0.77 Vmin on the missions."""
    e1, e77 = (mission_figures(airframe, v, result.clock_hz, result.threshold_volts,
                               missions)[1].mean() for v in (NOMINAL, 0.77))
    return float(1 - e77 / e1)


def paper_learning_energies() -> list[dict[str, float]]:
    """The on-device table's rows with a learning energy: steps, volts, joules."""
    rows = paper_table("on_device")
    return [{"steps": int(r["learning_steps"]), "vdd_rel": float(r["vdd_rel"]),
             "joules": float(r["learning_energy_J"])} for r in rows if r["learning_energy_J"]]


def learning_step_energy(threshold_volts: float) -> float:
    """The one constant for all four learning energies: least squares in log (the geometric
    mean of paper / model-per-joule)."""
    ratios = [r["joules"] / energy.learning_compute_energy_J(
        r["steps"], energy.rel_to_volts(r["vdd_rel"]), 1.0, threshold_volts)
        for r in paper_learning_energies()]
    return float(np.exp(np.mean(np.log(ratios))))


def ci95(values: np.ndarray) -> float:
    """The half-width of the 95 % interval of the mean over the missions."""
    return mean_interval(values).half_width


def report(result: Fit, missions: Missions) -> list[str]:
    """The lines the script prints: targets, held-out numbers, constants."""
    cf, te = result.crazyflie, result.tello
    clock, threshold = result.clock_hz, result.threshold_volts

    def line(name: str, paper: float, model: float, spread: float | None = None) -> str:
        ci = f" +- {spread:.3f} (95% CI)" if spread is not None else ""
        return (f"  {name:<44} paper {paper:>9.4g}   model {model:>9.4f}{ci}   "
                f"error {100 * (model / paper - 1):+6.2f} %")

    def figures(airframe: Airframe, vdd: float) -> tuple[np.ndarray, np.ndarray]:
        return mission_figures(airframe, vdd, clock, threshold, missions)

    t1, e1 = figures(cf, NOMINAL)
    t77, e77 = figures(cf, 0.77)
    _, et1 = figures(te, NOMINAL)
    lines = [f"{len(missions.seeds)} successful planner missions on the medium world's report "
             f"maps, {missions.mean_legs:.2f} legs and {missions.mean_distance_m:.2f} m on "
             "average", "fitted targets:"]
    for quantity, attr in (("heatsink_g", "heatsink_g"), ("acceleration_mps2", "a_max_mps2"),
                           ("safe_velocity_mps", "v_safe_mps")):
        lines += [line(f"crazyflie {vdd} Vmin {quantity}", paper, getattr(cf.chain(vdd), attr))
                  for vdd, paper in zip(PAIR_VDD, pair(quantity), strict=True)]
    lines += [line("crazyflie 1 V mission time s", PAPER["time_1V_s"], t1.mean(), ci95(t1)),
              line("crazyflie 1 V mission energy J", PAPER["energy_1V_J"], e1.mean(), ci95(e1)),
              line("crazyflie 1 V compute share", PAPER["compute_share_1V"],
                   cf.chain(NOMINAL).compute_share),
              line("crazyflie 0.77 Vmin mission time s", PAPER["time_077_s"], t77.mean(),
                   ci95(t77)),
              line("crazyflie 0.77 Vmin mission energy J", PAPER["energy_077_J"], e77.mean(),
                   ci95(e77)),
              line("tello 1 V compute share", PAPER["tello_compute_share_1V"],
                   te.chain(NOMINAL).compute_share),
              line("tello 1 V mission energy J", PAPER["tello_energy_1V_J"], et1.mean(),
                   ci95(et1)),
              line("learning energy 0.70 / 0.77 Vmin (V_th)", learning_ratio_target(),
                   learning_ratio(threshold))]
    for row in paper_learning_energies():
        model = energy.learning_compute_energy_J(
            row["steps"], energy.rel_to_volts(row["vdd_rel"]), result.learning_step_energy_J,
            threshold)
        lines.append(line(f"learning energy J, {row['steps']} steps at {row['vdd_rel']} Vmin",
                          row["joules"], model))
    lines.append("held out (no constant fitted to them):")
    for vdd, paper_row in sweep_rows().items():
        t, e = figures(cf, vdd)
        lines.append(line(f"crazyflie {vdd} Vmin mission time s", paper_row["flight_time_s"],
                          t.mean(), ci95(t)))
        lines.append(line(f"crazyflie {vdd} Vmin mission energy J",
                          paper_row["flight_energy_J"], e.mean(), ci95(e)))
    kinematic = {v: mean_time(cf, v, math.inf, threshold, missions)
                 for v in (NOMINAL, 0.86, 0.77)}
    lines.append(f"  (kinematics alone, no command latency: {kinematic[NOMINAL]:.3f} s at 1 V, "
                 f"{kinematic[0.86]:.3f} s at 0.86 Vmin, {kinematic[0.77]:.3f} s at 0.77 Vmin; "
                 "the paper's time falls 0.30 s and then 0.16 s)")
    lines.append(line("tello flight energy reduction at 0.77 Vmin",
                      PAPER["tello_reduction_077"], reduction_077(te, result, missions)))
    met = tello_with_thrust(te, lambda t: reduction_077(t, result, missions)
                            - PAPER["tello_reduction_077"])
    lines.append(line(f"  with thrust {met.max_thrust_N:.4g} N for it: tello 1 V energy J",
                      PAPER["tello_energy_1V_J"], figures(met, NOMINAL)[1].mean()))
    facts = {r["key"]: float(r["value"]) for r in paper_table("platforms")}
    for airframe in (cf, te):
        name, chain = airframe.name, airframe.chain(NOMINAL)
        lines.append(line(f"{name} hover time at 1 V min", facts[f"{name}_max_flight_time_min"],
                          airframe.battery_J / chain.total_power_W / 60))
    lines.append(line("crazyflie max payload g", facts["crazyflie_max_payload_g"],
                      cf.max_thrust_N / GRAVITY * 1e3 - cf.takeoff_mass_g))
    lines.append("constants:")
    for airframe in (cf, te):
        lines += [f"  {airframe.name:<10} {key:<38} {getattr(airframe, field):.5g}"
                  for key, field in YAML_KEYS.items()]
    lines += [f"  energy.py  ALPHA_POWER_VTH_VOLTS                  {threshold:.5g}",
              f"  energy.py  NOMINAL_FREQUENCY_HZ                   {clock:.5g}",
              f"  energy.py  LEARNING_STEP_ENERGY_NOMINAL_J         "
              f"{result.learning_step_energy_J:.5g}",
              f"  (frames {cf.frame_mass_g:.4g} g and {te.frame_mass_g:.4g} g; command latency "
              f"at 1 V {1e3 * C3F2.cycles / clock:.3g} ms per leg; 1 V mission "
              f"{t1.mean():.3f} s, of which {missions.mean_legs * C3F2.cycles / clock:.3f} s "
              "latency)"]
    return lines


def sweep_rows() -> dict[float, dict[str, float]]:
    """The held-out rows of the paper's voltage sweep: vdd -> time, energy."""
    rows = {r["vdd_rel"]: r for r in paper_table("voltage_sweep")}
    return {v: {k: float(rows[f"{v:.2f}"][k]) for k in ("flight_time_s", "flight_energy_J")}
            for v in HELD_OUT_VDD}


def main() -> int:
    missions = fly_planner(MAPS)
    result = fit(missions, Airframe.load("crazyflie"), Airframe.load("tello"))
    print("\n".join(report(result, missions)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
