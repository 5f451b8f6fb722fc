"""Airframes and the cyber-physical chain from supply voltage to missions per battery.

One function per link (docs/architecture.md, §5):

    compute power  P_c(V) = P_c,nom * (V / V_nom)^2          (berry_edge.hw.energy.energy_scale)
    TDP            = P_c(V)   (the accelerator runs at a fixed decision rate: its sustained power)
    heatsink       m_hs = offset + grams_per_W * TDP
    mass           m = m_frame + m_hs
    acceleration   a_max = F_max / m - g
    safe velocity  paper_fit:          v = v_ref * (a_max / a_ref)^beta
                   stopping_distance:  v = sqrt(2 * a_max * d_stop)  (stop within d_stop)
    flight time    from the flown legs (`fly_leg`): per leg the command latency (the policy's
                   forward pass on the accelerator at V, cycles / f(V)), braking into the
                   corner to the speed its arc allows at the turn acceleration, then
                   accelerating at a_max up to v_safe
    flight energy  E = (P_rotor(m) + P_c) * T,  P_rotor(m) = P_ref * (m / m_ref)^k
    missions       N = SR * E_battery / E_mission

The heatsink / acceleration / velocity constants of `sim/uavs/*.yaml` reproduce the paper's
pairs at 1.28 and 0.79 Vmin exactly. The time and energy constants (the turn acceleration, the
accelerator's clock, the powers and the rotor exponent) are fitted together by
`python -m berry_edge.nav.calibrate` on the scripted planner's missions over the medium
world's report maps, to the paper's 1 V and 0.77 Vmin rows; each is marked in the YAML with
the number it reproduces.
"""

from __future__ import annotations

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
from berry_edge.nav.actions import LEG_LENGTH_M
from berry_edge.resources import resolve
from berry_edge.schema import Section, read_yaml

GRAVITY = 9.81
VELOCITY_MODES = ("paper_fit", "stopping_distance")
SCHEMA_VERSION = 1
PAPER_SUCCESS_RATE = 0.884
"""The paper's success rate at nominal 1 V (voltage sweep table, 1 V row): the missions per
battery of `flight_report` use it unless given a measured one."""
Real = float | np.ndarray


@dataclass(frozen=True)
class Chain:
    """The chain evaluated at one supply voltage (SI units, masses in grams)."""

    uav: str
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
class Airframe:
    """One UAV: the physical constants of `sim/uavs/NAME.yaml` (see the file for each one)."""

    name: str
    description: str
    battery_J: float
    frame_mass_g: float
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
    rotor_ref_mass_g: float
    rotor_exponent: float
    turn_acceleration_fraction: float
    decision_cycles: int
    reference_distance_m: float

    @classmethod
    def load(cls, name_or_path: str | Path) -> Airframe:
        """A bundled airframe ('crazyflie', 'tello') or a path to a UAV YAML file."""
        return _parse(resolve("sim/uavs", name_or_path, ".yaml", "uav"))

    def chain(self, vdd_rel: float, velocity_mode: str | None = None) -> Chain:
        """Every link of the chain at `vdd_rel` (multiples of V_min = 0.70 V)."""
        if not math.isfinite(vdd_rel) or vdd_rel <= 0:
            raise BerryError(f"vdd must be positive, got {vdd_rel}")
        mode = velocity_mode or self.velocity_mode
        if mode not in VELOCITY_MODES:
            raise BerryError(f"velocity mode must be one of {VELOCITY_MODES}, got {mode!r}")
        volts = rel_to_volts(vdd_rel)
        compute = self.compute_nominal_W * energy_scale(volts, NOMINAL_VOLTS)
        tdp = compute
        heatsink = max(self.heatsink_offset_g + self.heatsink_g_per_W * tdp, 0.0)
        mass = self.frame_mass_g + heatsink
        a_max = self.max_thrust_N / (mass * 1e-3) - GRAVITY
        if a_max <= 0:
            raise BerryError(f"uav '{self.name}': max_thrust_N {self.max_thrust_N:g} cannot lift "
                             f"{mass:.1f} g (with the heatsink at {vdd_rel:g} Vmin)")
        if mode == "paper_fit":
            v_safe = self.v_ref_mps * (a_max / self.a_ref_mps2) ** self.velocity_exponent
        else:
            v_safe = math.sqrt(2.0 * a_max * self.stopping_distance_m)
        rotor = self.rotor_ref_W * (mass / self.rotor_ref_mass_g) ** self.rotor_exponent
        return Chain(self.name, vdd_rel, volts, compute, tdp, heatsink, mass, a_max, v_safe,
                     mode, rotor, rotor + compute, self.turn_acceleration_fraction * a_max,
                     self.decision_cycles / frequency_hz(volts))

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


def reference_mission(chain: Chain, distance_m: float) -> Mission:
    """A straight mission of `distance_m` flown in LEG_LENGTH_M legs from hover."""
    full = int(distance_m // LEG_LENGTH_M)
    legs = [(LEG_LENGTH_M, 0.0)] * full
    rest = distance_m - full * LEG_LENGTH_M
    if rest > 1e-9:
        legs.append((rest, 0.0))
    time = flight_time(chain, legs)
    return Mission(distance_m, time, mission_energy(chain, time))


MAX_DISTANCE_M = 100_000.0
"""The longest reference mission (100 km: far beyond any battery of the airframes here)."""


def flight_report(uav: str | Path, vdd: str | float, success_rate: float | None = None,
                  distance_m: float | None = None, velocity_mode: str | None = None
                  ) -> dict[str, Any]:
    """Every link of the chain at `vdd` and the reference mission, as `flight --json` prints.

    The missions per battery use `success_rate` (a measured one) or, if None, the paper's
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
    chain = airframe.chain(parse_vdd(vdd), velocity_mode)
    mission = reference_mission(chain, distance_m or airframe.reference_distance_m)
    return {**chain.as_dict(), "battery_J": airframe.battery_J,
            "mission_distance_m": mission.distance_m, "mission_time_s": mission.time_s,
            "mission_energy_J": mission.energy_J, "success_rate": rate,
            "success_rate_source": "given" if given else "paper, 1 V baseline",
            "missions": airframe.missions(rate, mission.energy_J)}


def _parse(path: Path) -> Airframe:
    top = Section(path, read_yaml(path), "", {"schema", "name", "description", "battery", "mass",
                                              "compute", "heatsink", "safe_velocity",
                                              "rotor_power", "autonomy", "reference_mission"})
    if top.integer("schema", lo=1) != SCHEMA_VERSION:
        top.fail("schema", f"this version reads schema {SCHEMA_VERSION}")
    battery = top.section("battery", {"volts", "capacity_mAh"})
    mass = top.section("mass", {"frame_g", "max_thrust_N"})
    compute = top.section("compute", {"nominal_power_W"})
    heatsink = top.section("heatsink", {"grams_per_W", "offset_g"})
    velocity = top.section("safe_velocity", {"mode", "v_ref_mps", "a_ref_mps2", "exponent",
                                             "stopping_distance_m"})
    rotor = top.section("rotor_power", {"ref_W", "ref_mass_g", "exponent"})
    autonomy = top.section("autonomy", {"turn_acceleration_fraction", "decision_cycles"})
    reference = top.section("reference_mission", {"distance_m"})
    airframe = Airframe(
        name=top.text("name"),
        description=top.text("description", ""),
        battery_J=battery.number("volts", positive=True)
        * battery.number("capacity_mAh", positive=True) * 3.6,
        frame_mass_g=mass.number("frame_g", positive=True),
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
        rotor_ref_mass_g=rotor.number("ref_mass_g", positive=True),
        rotor_exponent=rotor.number("exponent", lo=0.0),
        turn_acceleration_fraction=autonomy.number("turn_acceleration_fraction", positive=True),
        decision_cycles=autonomy.integer("decision_cycles", lo=0),
        reference_distance_m=reference.number("distance_m", positive=True),
    )
    if airframe.max_thrust_N <= airframe.frame_mass_g * 1e-3 * GRAVITY:
        mass.fail("mass.max_thrust_N", f"cannot lift the {airframe.frame_mass_g:g} g frame")
    return airframe
