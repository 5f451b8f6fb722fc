"""Airframes and the cyber-physical chain from supply voltage to missions per battery.

One function per link (docs/architecture.md, §5), for the network the accelerator runs
(`Compute`: its systolic cycles and energy per inference; the C3F2 unless given):

    compute power  P_c(V) = P_c,nom * (E_net / E_C3F2) * (V / V_nom)^2
                   (a fixed decision rate: a network draws in proportion to its systolic energy
                   per inference, berry_edge.hw.systolic; energy_scale for the voltage)
    TDP            = P_c(V)   (the accelerator's sustained power)
    heatsink       m_hs = offset + grams_per_W * TDP
    mass           m = m_frame + m_hs,  m_frame = m_takeoff - m_hs(C3F2 at 1 V): the take-off
                   mass the paper states is the airframe flying the C3F2 at 1 V
    acceleration   a_max = F_max / m - g
    safe velocity  paper_fit:          v = v_ref * (a_max / a_ref)^beta
                   stopping_distance:  v = sqrt(2 * a_max * d_stop)  (stop within d_stop)
    flight time    from the flown legs (`fly_leg`): per leg the command latency (the network's
                   forward pass on the accelerator at V, cycles / f(V)), braking into the
                   corner to the speed its arc allows at the turn acceleration, then
                   accelerating at a_max up to v_safe
    flight energy  E = (P_rotor(m) + P_c) * T,  P_rotor(m) = P_ref * (m / m_takeoff)^k
    missions       N = SR * E_battery / E_mission

Every constant of `sim/uavs/*.yaml` is fitted by `python tools/calibrate_flight.py` (the
heatsink law, thrust and velocity law to the paper's pairs at 1.28 and 0.79 Vmin; the turn
acceleration, the accelerator's clock, the powers and the rotor exponent on the scripted
planner's missions over the medium world's report maps, to the paper's 1 V and 0.77 Vmin
rows); each is marked in the YAML with the number it reproduces.

The reference mission `flight` reports is those planner missions (`sim/missions/`), timed
by the chain: the missions the calibration flew. A straight mission of a given length is
on request (`straight_mission`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from berry_edge import libm
from berry_edge.errors import BerryError
from berry_edge.hw.chip import parse_vdd
from berry_edge.hw.energy import NOMINAL_VOLTS, energy_scale, frequency_hz, rel_to_volts
from berry_edge.hw.systolic import NetworkCost
from berry_edge.nav.actions import LEG_LENGTH_M
from berry_edge.resources import data_dir, resolve
from berry_edge.schema import Section, read_yaml

GRAVITY = 9.81
VELOCITY_MODES = ("paper_fit", "stopping_distance")
SCHEMA_VERSION = 2
"""2: the take-off mass (`mass.takeoff_g`) replaced the frame mass, and the deployed network's
cost left the airframe (`Compute`)."""
PAPER_SUCCESS_RATE = 0.884
"""The paper's success rate at nominal 1 V (voltage sweep table, 1 V row): the missions per
battery of `flight_report` use it unless given a measured one."""
REFERENCE_MISSIONS = "planner_medium"
"""The flown reference missions (sim/missions/planner_medium.npz): the scripted planner's
successful missions on the medium world's first 250 report maps, which
`tools/calibrate_flight.py` fits the chain to."""
Real = float | np.ndarray


@dataclass(frozen=True)
class Compute:
    """The network the accelerator runs for every decision: its systolic cost per inference
    (batch 1, the default array), which sets the chain's compute power and command latency."""

    network: str
    cycles: int
    energy_nominal_J: float

    @classmethod
    def of(cls, network: str, cost: NetworkCost) -> Compute:
        return cls(network, cost.cycles, cost.energy_j())


C3F2 = Compute("c3f2", 106_793, 1.92893481e-06)
"""The paper's reference policy, the chain's default network and the unit of compute power:
its forward pass (`berry-edge policy show c3f2`; tests/test_flight.py holds these to
`network_cost` of the C3F2)."""


@dataclass(frozen=True)
class Chain:
    """The chain evaluated at one supply voltage for one network (SI units, masses in grams)."""

    uav: str
    network: str
    vdd_rel: float
    vdd_volts: float
    compute_power_W: float
    tdp_W: float
    heatsink_g: float
    mass_g: float
    a_max_mps2: float
    v_safe_mps: float
    velocity_mode: str
    rotor_power_W: float
    total_power_W: float
    turn_acceleration_mps2: float
    command_latency_s: float

    @property
    def compute_share(self) -> float:
        """Compute power as a fraction of the total power."""
        return self.compute_power_W / self.total_power_W

    def as_dict(self) -> dict[str, float | str]:
        return {**asdict(self), "compute_share": self.compute_share}


@dataclass(frozen=True)
class Mission:
    distance_m: float
    time_s: float
    energy_J: float


@dataclass(frozen=True)
class Missions:
    """Flown missions as NaN-padded leg tables (row i: mission i's legs in order, lengths in m,
    turns in rad); their legs do not depend on the voltage or the airframe, which only time
    them."""

    seeds: np.ndarray
    lengths: np.ndarray
    turns: np.ndarray

    @property
    def mean_legs(self) -> float:
        return float(np.mean((~np.isnan(self.lengths)).sum(axis=1)))

    @property
    def mean_distance_m(self) -> float:
        return float(np.mean(np.nansum(self.lengths, axis=1)))

    def save(self, path: Path) -> None:
        np.savez_compressed(path, seeds=self.seeds, lengths=self.lengths, turns=self.turns)

    @classmethod
    def load(cls, path: Path) -> Missions:
        with np.load(path) as data:
            return cls(data["seeds"], data["lengths"], data["turns"])


@functools.cache
def reference_missions() -> Missions:
    """The flown reference missions (REFERENCE_MISSIONS), read once."""
    return Missions.load(data_dir("sim/missions") / f"{REFERENCE_MISSIONS}.npz")


@dataclass(frozen=True)
class Airframe:
    """One UAV: the physical constants of `sim/uavs/NAME.yaml` (see the file for each one)."""

    name: str
    description: str
    battery_J: float
    takeoff_mass_g: float
    max_thrust_N: float
    compute_nominal_W: float
    heatsink_g_per_W: float
    heatsink_offset_g: float
    velocity_mode: str
    v_ref_mps: float
    a_ref_mps2: float
    velocity_exponent: float
    stopping_distance_m: float
    rotor_ref_W: float
    rotor_exponent: float
    turn_acceleration_fraction: float
    straight_distance_m: float

    @classmethod
    def load(cls, name_or_path: str | Path) -> Airframe:
        """A bundled airframe ('crazyflie', 'tello') or a path to a UAV YAML file."""
        return _parse(resolve("sim/uavs", name_or_path, ".yaml", "uav"))

    def heatsink_g(self, tdp_W: float) -> float:
        """The heatsink for a sustained power of `tdp_W` (never negative)."""
        return max(self.heatsink_offset_g + self.heatsink_g_per_W * tdp_W, 0.0)

    @property
    def frame_mass_g(self) -> float:
        """Everything but the heatsink: the take-off mass less the C3F2's heatsink at 1 V."""
        return self.takeoff_mass_g - self.heatsink_g(self.compute_nominal_W)

    def chain(self, vdd_rel: float, velocity_mode: str | None = None,
              compute: Compute = C3F2) -> Chain:
        """Every link of the chain at `vdd_rel` (multiples of V_min = 0.70 V) with the
        accelerator running `compute`'s network."""
        if not math.isfinite(vdd_rel) or vdd_rel <= 0:
            raise BerryError(f"vdd must be positive, got {vdd_rel}")
        mode = velocity_mode or self.velocity_mode
        if mode not in VELOCITY_MODES:
            raise BerryError(f"velocity mode must be one of {VELOCITY_MODES}, got {mode!r}")
        volts = rel_to_volts(vdd_rel)
        power = self.compute_nominal_W * compute.energy_nominal_J / C3F2.energy_nominal_J \
            * energy_scale(volts, NOMINAL_VOLTS)
        heatsink = self.heatsink_g(power)
        mass = self.frame_mass_g + heatsink
        a_max = self.max_thrust_N / (mass * 1e-3) - GRAVITY
        if a_max <= 0:
            raise BerryError(f"uav '{self.name}': max_thrust_N {self.max_thrust_N:g} cannot lift "
                             f"{mass:.1f} g (with the {compute.network} heatsink at "
                             f"{vdd_rel:g} Vmin)")
        if mode == "paper_fit":
            v_safe = self.v_ref_mps * (a_max / self.a_ref_mps2) ** self.velocity_exponent
        else:
            v_safe = math.sqrt(2.0 * a_max * self.stopping_distance_m)
        rotor = self.rotor_ref_W * (mass / self.takeoff_mass_g) ** self.rotor_exponent
        return Chain(uav=self.name, network=compute.network, vdd_rel=vdd_rel, vdd_volts=volts,
                     compute_power_W=power, tdp_W=power, heatsink_g=heatsink, mass_g=mass,
                     a_max_mps2=a_max, v_safe_mps=v_safe, velocity_mode=mode,
                     rotor_power_W=rotor, total_power_W=rotor + power,
                     turn_acceleration_mps2=self.turn_acceleration_fraction * a_max,
                     command_latency_s=compute.cycles / frequency_hz(volts))

    def missions(self, success_rate: float, mission_energy_J: float) -> float:
        return missions(success_rate, mission_energy_J, self.battery_J)


def fly_leg(chain: Chain, speed_in: Real, turn_rad: Real, length_m: Real) -> tuple[Real, Real]:
    """(time, speed at the end) of one straight leg entered at `speed_in` after a `turn_rad` turn.

    The leg starts when its command is out (the command latency). The corner is flown on the
    widest arc that fits the leg geometry (tangent at mid-leg, radius R = (L/2) / tan(turn/2)),
    so the UAV brakes at a_max to at most sqrt(a_turn R) and pays the time that braking costs
    over cruising; along the leg it re-accelerates at a_max up to v_safe. A sharper turn is a
    tighter arc and a slower corner, so time grows with how much the path turns. Floats give
    floats; arrays (many missions' legs at once) give arrays.
    """
    a, v = chain.a_max_mps2, chain.v_safe_mps
    s = np.minimum(speed_in, v)
    half_turn = np.minimum(np.abs(turn_rad), math.pi) / 2
    with np.errstate(divide="ignore"):
        radius = np.where(half_turn < math.pi / 2, 0.5 * length_m / libm.tan(half_turn), 0.0)
    corner = np.minimum(s, np.sqrt(chain.turn_acceleration_mps2 * radius))
    braking = (s - corner) ** 2 / (2.0 * a * np.maximum(s, 1e-300))
    ramp = (v * v - corner * corner) / (2.0 * a)
    short = ramp >= length_m
    end = np.where(short, np.sqrt(corner * corner + 2.0 * a * length_m), v)
    moving = np.where(short, (end - corner) / a,
                      (v - corner) / a + (length_m - np.minimum(ramp, length_m)) / v)
    time = chain.command_latency_s + braking + moving
    if np.ndim(time) == 0:
        return float(time), float(end)
    return time, end


def flight_times(chain: Chain, lengths: np.ndarray, turns: np.ndarray) -> np.ndarray:
    """Times of missions flown in lock-step, each from hover: row i holds mission i's legs in
    order (lengths in m, turns in rad), NaN after its last leg."""
    lengths, turns = np.atleast_2d(lengths), np.atleast_2d(turns)
    total, speed = np.zeros(len(lengths)), np.zeros(len(lengths))
    for length, turn in zip(lengths.T, turns.T, strict=True):
        flown = ~np.isnan(length)
        dt, end = fly_leg(chain, speed, np.where(flown, turn, 0.0), np.where(flown, length, 1.0))
        total += np.where(flown, dt, 0.0)
        speed = np.where(flown, end, speed)
    return total


def flight_time(chain: Chain, legs: Iterable[tuple[float, float]]) -> float:
    """Time to fly (length_m, turn_rad) legs in order, starting from hover."""
    table = np.asarray(list(legs), dtype=float).reshape(-1, 2)
    return float(flight_times(chain, table[None, :, 0], table[None, :, 1])[0])


def mission_energy(chain: Chain, time_s: float) -> float:
    """Flight energy of a mission of `time_s` seconds: (rotor + compute power) x time."""
    return chain.total_power_W * time_s


def missions(success_rate: float, mission_energy_J: float, battery_J: float) -> float:
    """Successful missions per battery charge, N = SR x E_battery / E_mission."""
    if mission_energy_J <= 0:
        raise ValueError(f"mission energy must be positive, got {mission_energy_J}")
    return success_rate * battery_J / mission_energy_J


def straight_mission(chain: Chain, distance_m: float) -> Mission:
    """A straight mission of `distance_m` flown in LEG_LENGTH_M legs from hover."""
    full = int(distance_m // LEG_LENGTH_M)
    legs = [(LEG_LENGTH_M, 0.0)] * full
    rest = distance_m - full * LEG_LENGTH_M
    if rest > 1e-9:
        legs.append((rest, 0.0))
    time = flight_time(chain, legs)
    return Mission(distance_m, time, mission_energy(chain, time))


def reference_mission(chain: Chain, flown: Missions | None = None) -> Mission:
    """The mean of the flown reference missions (`flown`, default `reference_missions()`)
    timed by `chain`: the mission the calibration fits to the paper's baseline flight."""
    flown = flown or reference_missions()
    times = flight_times(chain, flown.lengths, flown.turns)
    return Mission(flown.mean_distance_m, float(times.mean()),
                   mission_energy(chain, float(times.mean())))


MAX_DISTANCE_M = 100_000.0
"""The longest straight mission (100 km: far beyond any battery of the airframes here)."""


def flight_report(uav: str | Path, vdd: str | float, success_rate: float | None = None,
                  distance_m: float | None = None, velocity_mode: str | None = None,
                  compute: Compute = C3F2) -> dict[str, Any]:
    """Every link of the chain at `vdd` and a mission, as `flight --json` prints.

    The mission is the flown reference mission (`reference_mission`), or with `distance_m`
    a straight one of that length (`straight_mission`); `mission` says which. The missions
    per battery use `success_rate` (a measured one) or, if None, the paper's
    PAPER_SUCCESS_RATE; `success_rate_source` says which.
    """
    given = success_rate is not None
    rate = success_rate if given else PAPER_SUCCESS_RATE
    if not 0.0 <= rate <= 1.0:
        raise BerryError(f"the success rate (--success-rate) must be a fraction in [0, 1], "
                         f"got {rate:g}")
    if distance_m is not None and not 0 < distance_m <= MAX_DISTANCE_M:
        raise BerryError(f"--distance must be in (0, {MAX_DISTANCE_M:g}] m, got {distance_m:g}")
    airframe = Airframe.load(uav)
    chain = airframe.chain(parse_vdd(vdd), velocity_mode, compute)
    if distance_m is None:
        mission, kind = reference_mission(chain), (
            f"reference: mean of the {len(reference_missions().seeds)} calibration missions "
            f"flown (sim/missions/{REFERENCE_MISSIONS}.npz)")
    else:
        mission, kind = straight_mission(chain, distance_m), "straight"
    return {**chain.as_dict(), "battery_J": airframe.battery_J, "mission": kind,
            "mission_distance_m": mission.distance_m, "mission_time_s": mission.time_s,
            "mission_energy_J": mission.energy_J, "success_rate": rate,
            "success_rate_source": "given" if given else "paper, 1 V baseline",
            "missions": airframe.missions(rate, mission.energy_J)}


def _parse(path: Path) -> Airframe:
    top = Section(path, read_yaml(path), "", {"schema", "name", "description", "battery", "mass",
                                              "compute", "heatsink", "safe_velocity",
                                              "rotor_power", "autonomy", "straight_mission"})
    if top.integer("schema", lo=1) != SCHEMA_VERSION:
        top.fail("schema", f"this version reads schema {SCHEMA_VERSION}")
    battery = top.section("battery", {"volts", "capacity_mAh"})
    mass = top.section("mass", {"takeoff_g", "max_thrust_N"})
    compute = top.section("compute", {"nominal_power_W"})
    heatsink = top.section("heatsink", {"grams_per_W", "offset_g"})
    velocity = top.section("safe_velocity", {"mode", "v_ref_mps", "a_ref_mps2", "exponent",
                                             "stopping_distance_m"})
    rotor = top.section("rotor_power", {"ref_W", "exponent"})
    autonomy = top.section("autonomy", {"turn_acceleration_fraction"})
    straight = top.section("straight_mission", {"distance_m"})
    airframe = Airframe(
        name=top.text("name"),
        description=top.text("description", ""),
        battery_J=battery.number("volts", positive=True)
        * battery.number("capacity_mAh", positive=True) * 3.6,
        takeoff_mass_g=mass.number("takeoff_g", positive=True),
        max_thrust_N=mass.number("max_thrust_N", positive=True),
        compute_nominal_W=compute.number("nominal_power_W", lo=0.0),
        heatsink_g_per_W=heatsink.number("grams_per_W", lo=0.0),
        heatsink_offset_g=heatsink.number("offset_g"),
        velocity_mode=velocity.choice("mode", VELOCITY_MODES),
        v_ref_mps=velocity.number("v_ref_mps", positive=True),
        a_ref_mps2=velocity.number("a_ref_mps2", positive=True),
        velocity_exponent=velocity.number("exponent", lo=0.0),
        stopping_distance_m=velocity.number("stopping_distance_m", positive=True),
        rotor_ref_W=rotor.number("ref_W", positive=True),
        rotor_exponent=rotor.number("exponent", lo=0.0),
        turn_acceleration_fraction=autonomy.number("turn_acceleration_fraction", positive=True),
        straight_distance_m=straight.number("distance_m", positive=True),
    )
    if airframe.frame_mass_g <= 0:
        heatsink = airframe.heatsink_g(airframe.compute_nominal_W)
        mass.fail("mass.takeoff_g", f"is below the {heatsink:.3g} g heatsink of the C3F2 at 1 V")
    if airframe.max_thrust_N <= airframe.takeoff_mass_g * 1e-3 * GRAVITY:
        mass.fail("mass.max_thrust_N", f"cannot lift the {airframe.takeoff_mass_g:g} g take-off "
                                       "mass")
    return airframe
