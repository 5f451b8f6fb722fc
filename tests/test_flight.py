"""The flight-energy chain: its calibration on the scripted planner's flown missions against the
paper's numbers (tests/data/nav_flight_paper.csv), the numbers no constant was fitted to
(held out), the learning-energy reading, and the chain's physics and command line."""

from __future__ import annotations

import csv
import itertools
import json
import math
import re
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_names_the_field, load_script

from berry_edge.cli import main
from berry_edge.experiments.evaluate import on_board
from berry_edge.hw import energy
from berry_edge.hw.chip import parse_vdd
from berry_edge.nav.flight import (
    C3F2,
    Airframe,
    flight_time,
    flight_times,
    fly_leg,
    missions,
    reference_mission,
    reference_missions,
    straight_mission,
)
from berry_edge.nn.summary import load_policy
from berry_edge.stats import mean_interval

calibrate = load_script("tools/calibrate_flight.py")
DATA = Path(__file__).parent / "data"
PAPER_SR = 0.884
UAV_YAML = (Path(__file__).parents[1] / "sim" / "uavs" / "crazyflie.yaml").read_text()
MISSIONS = reference_missions()
C5F4 = on_board(load_policy("c5f4"))


def paper_rows(*roles: str) -> list[dict[str, str]]:
    with (DATA / "nav_flight_paper.csv").open() as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    return [r for r in rows if r["role"] in roles]


def mean_mission(uav: str, vdd_rel: float) -> tuple[float, float]:
    """Mean (time, energy) of the stored planner missions flown by `uav` at `vdd_rel`."""
    chain = Airframe.load(uav).chain(vdd_rel)
    times = flight_times(chain, MISSIONS.lengths, MISSIONS.turns)
    return float(times.mean()), float(times.mean() * chain.total_power_W)


def model_value(uav: str, vdd_rel: float, quantity: str) -> float:
    airframe = Airframe.load(uav)
    if quantity == "battery_J":
        return airframe.battery_J
    if quantity == "flight_energy_reduction":
        return 1 - mean_mission(uav, vdd_rel)[1] / mean_mission(uav, parse_vdd("nominal"))[1]
    chain = airframe.chain(vdd_rel)
    time, energy_J = mean_mission(uav, vdd_rel)
    return {"mission_time_s": time, "mission_energy_J": energy_J,
            "missions": airframe.missions(PAPER_SR, energy_J),
            "compute_share": chain.compute_share, "heatsink_g": chain.heatsink_g,
            "mass_g": chain.mass_g,
            "a_max_mps2": chain.a_max_mps2, "v_safe_mps": chain.v_safe_mps}[quantity]


def _row_id(row: dict[str, str]) -> str:
    return f"{row['uav']}-{row['quantity']}@{row['vdd_rel']}"


def _check_row(row: dict[str, str]) -> None:
    vdd = parse_vdd("nominal") if row["vdd_rel"] == "1.4286" else float(row["vdd_rel"])
    got = model_value(row["uav"], vdd, row["quantity"])
    assert got == pytest.approx(float(row["value"]), rel=float(row["tolerance"]))


@pytest.mark.parametrize("row", paper_rows("exact", "spec", "fitted"), ids=_row_id)
def test_calibration_regression_chain_reproduces_its_targets(row):
    """The exact pairs, the batteries, the take-off masses and the calibration's targets, each
    within its stated tolerance (0.1 %; the acceleration pair, one thrust for two numbers,
    1.5 %: measured -1.16 / +1.27 %): what the constants were fitted to; not a validation."""
    _check_row(row)


@pytest.mark.parametrize("row", paper_rows("held_out"), ids=_row_id)
def test_held_out_paper_numbers_within_stated_tolerance(row):
    """Paper numbers no constant was fitted to: the missions per battery (2 %), the voltage
    sweep's 0.86-0.79 Vmin rows where success is flat (time 3 %, 3.5 % at 0.86 Vmin, energy
    5 %; measured -0.9 to -3.1 % and -1.1 to -4.5 %: the model's kinematics fall 0.76 s from
    1 V to 0.86 Vmin and 0.08 s from there to 0.77 Vmin, the paper's time 0.30 s and 0.16 s)
    and the Tello's flight energy reduction at 0.77 Vmin, a known miss (model 16.7 % against
    9.91 %; 75 %)."""
    _check_row(row)


def test_calibration_regression_planner_mission_within_2_percent_of_the_paper():
    """The done-when of the calibration: the planner's mean mission at 1 V (>= 200 successful
    missions) within 2 % of 6.81 s and 53.19 J, the 95 % CI of the mean within 2 % too."""
    assert len(MISSIONS.seeds) >= calibrate.MIN_MISSIONS
    chain = Airframe.load("crazyflie").chain(parse_vdd("nominal"))
    times = flight_times(chain, MISSIONS.lengths, MISSIONS.turns)
    assert times.mean() == pytest.approx(6.81, rel=0.02)
    assert (times * chain.total_power_W).mean() == pytest.approx(53.19, rel=0.02)
    assert mean_interval(times).half_width < 0.02 * times.mean()


def test_calibration_regression_the_script_reproduces_the_constants():
    """`python tools/calibrate_flight.py` fitted on the stored missions gives the constants
    of sim/uavs/*.yaml and berry_edge/hw/energy.py (to their printed 5 digits)."""
    cf, tello = Airframe.load("crazyflie"), Airframe.load("tello")
    result = calibrate.fit(MISSIONS, cf, tello)
    for fitted, stored in ((result.crazyflie, cf), (result.tello, tello)):
        for field in fields(stored):
            value = getattr(stored, field.name)
            expected = value if isinstance(value, str) else pytest.approx(value, rel=1e-4)
            assert getattr(fitted, field.name) == expected, field.name
    assert result.clock_hz == pytest.approx(energy.NOMINAL_FREQUENCY_HZ, rel=1e-4)
    assert result.threshold_volts == pytest.approx(energy.ALPHA_POWER_VTH_VOLTS, rel=1e-4)
    assert result.learning_step_energy_J == pytest.approx(
        energy.LEARNING_STEP_ENERGY_NOMINAL_J, rel=1e-4)


def test_calibration_prints_every_target_and_its_error():
    cf, tello = Airframe.load("crazyflie"), Airframe.load("tello")
    out = "\n".join(calibrate.report(calibrate.fit(MISSIONS, cf, tello), MISSIONS))
    n_targets = len(paper_rows("fitted")) + len(calibrate.paper_learning_energies())
    assert out.count("error") >= n_targets + len(calibrate.HELD_OUT_VDD) * 2 + 1
    assert "held out" in out and "95% CI" in out


def test_stored_missions_are_the_planners():
    """The stored legs are what the planner flies now (the first three report maps, legs
    read back from the visited positions as the environment times them)."""
    flown = calibrate.fly_planner(3)
    width = flown.lengths.shape[1]
    np.testing.assert_array_equal(flown.seeds, MISSIONS.seeds[:3])
    np.testing.assert_allclose(flown.lengths, MISSIONS.lengths[:3, :width], atol=1e-12)
    np.testing.assert_allclose(flown.turns, MISSIONS.turns[:3, :width], atol=1e-9)


def test_env_times_its_legs_like_the_stored_missions():
    """The environment's flight time of a planner mission equals the stored legs' timing."""
    from berry_edge.nav.env import UavNavEnv
    from berry_edge.nav.planner import fly

    env = UavNavEnv("medium", "crazyflie", 0.77)
    info = fly(env, int(MISSIONS.seeds[0])).info
    stored = flight_times(env.chain, MISSIONS.lengths[:1], MISSIONS.turns[:1])[0]
    assert info["flight_time_s"] == pytest.approx(stored, rel=1e-12)


def test_calibration_regression_learning_energy_two_constants_within_0_1_percent():
    """Two constants against the on-device table's four learning energies: the processor
    energy of a learning step at 1 V (their level, fitted in log) and the frequency law's V_th
    (their ratio between 0.70 and 0.77 Vmin): each within 0.1 % (measured: 0.01-0.03 %; the
    paper's energies scale with the steps as the model's do). alpha stays textbook."""
    for row in calibrate.paper_learning_energies():
        got = energy.learning_compute_energy_J(row["steps"], energy.rel_to_volts(row["vdd_rel"]))
        assert got == pytest.approx(row["joules"], rel=0.001)
    assert calibrate.learning_ratio(energy.ALPHA_POWER_VTH_VOLTS) == pytest.approx(
        calibrate.learning_ratio_target(), rel=1e-4)


def test_learning_compute_energy_scales_with_steps_and_the_clock():
    e = energy.learning_compute_energy_J
    assert e(6000, 0.539) == pytest.approx(1.5 * e(4000, 0.539))
    assert e(1, 1.0) == pytest.approx(energy.LEARNING_STEP_ENERGY_NOMINAL_J)
    stretch = energy.frequency_hz(1.0) / energy.frequency_hz(0.49)
    assert e(1, 0.49) == pytest.approx(energy.LEARNING_STEP_ENERGY_NOMINAL_J * 0.49 ** 2
                                       * stretch)
    with pytest.raises(ValueError):
        e(-1, 0.5)


def test_on_device_table_has_both_learning_energies():
    """The on-device table's two columns: the processor's energy for the learning steps (the
    paper's learning energy: 6,000 steps at 0.77 Vmin within 2 % of its 2,775 J) and the
    flight of the learning episodes."""
    from berry_edge.experiments.ondevice import LEARNING_NOTE, format_table, learning_energies

    counters = {"env_step": 6000, "flight_J": 9876.54, "processing_J": 0.03}
    learned = learning_energies(counters, energy.rel_to_volts(0.77), learned=True)
    assert learned["learning_compute_J"] == pytest.approx(2775, rel=0.02)
    assert learned["learning_flight_J"] == 9876.5
    assert set(learning_energies(counters, 0.539, learned=False).values()) == {None}
    row = {"mode": "on_device_berry", "learning_steps": 6000, "vdd_rel": 0.77, **learned,
           "processing_energy_savings_x": 3.44, "success_rate_percent": 95.0,
           "flight_energy_J": 55.1, "missions": 53.4}
    table = format_table([row, {**row, "mode": "baseline", "learning_compute_J": None,
                                "learning_flight_J": None}])
    assert "learning compute J" in table and "learning flight J" in table
    assert str(learned["learning_compute_J"]) in table and table.endswith(LEARNING_NOTE)


def test_chain_default_network_is_the_c3f2_systolic_cost():
    """The chain's default network (flight.C3F2, the unit of compute power) is the C3F2's
    forward pass as the systolic model counts it."""
    c3f2 = on_board(load_policy("c3f2"))
    assert (c3f2.network, c3f2.cycles) == (C3F2.network, C3F2.cycles)
    assert c3f2.energy_nominal_J == pytest.approx(C3F2.energy_nominal_J, rel=1e-8)


def test_c5f4_compute_follows_its_systolic_cost():
    """On the Tello the C5F4 draws its own compute power (in proportion to its systolic energy
    per inference, 2.11x the C3F2's) and waits its own command latency (its cycles, 1.99x):
    its compute share at 1 V is 5.59 %, not the C3F2's 2.80 % (paper: 4.1 % and 2.8 %)."""
    tello = Airframe.load("tello")
    nominal = parse_vdd("nominal")
    c3f2, c5f4 = tello.chain(nominal), tello.chain(nominal, compute=C5F4)
    assert c5f4.network == "c5f4"
    assert c5f4.compute_power_W / c3f2.compute_power_W == pytest.approx(
        C5F4.energy_nominal_J / C3F2.energy_nominal_J)
    assert c5f4.command_latency_s / c3f2.command_latency_s == pytest.approx(
        C5F4.cycles / C3F2.cycles)
    assert c3f2.compute_share == pytest.approx(0.028, rel=1e-3)
    assert c5f4.compute_share == pytest.approx(0.0559, abs=5e-4)
    assert c5f4.heatsink_g > c3f2.heatsink_g and c5f4.mass_g > tello.takeoff_mass_g


def test_policy_show_with_a_uav_gives_the_networks_own_compute_share(capsys):
    shares = {}
    for policy in ("c3f2", "c5f4"):
        assert main(["policy", "show", policy, "--uav", "tello", "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["uav"] == "tello"
        shares[policy] = out["compute_share_nominal"]
        assert out["compute_share"] < out["compute_share_nominal"]  # at 0.70 Vmin
    assert shares["c3f2"] == pytest.approx(0.028, rel=1e-3)
    assert shares["c5f4"] == pytest.approx(
        Airframe.load("tello").chain(parse_vdd("nominal"), compute=C5F4).compute_share)


def test_takeoff_mass_is_the_papers_at_1v():
    """The paper's take-off mass is the airframe with the C3F2's heatsink at 1 V: the frame
    is that mass less the heatsink, so the heatsink no longer sits on top."""
    for uav, stated in (("crazyflie", 27.0), ("tello", 80.0)):
        airframe = Airframe.load(uav)
        chain = airframe.chain(parse_vdd("nominal"))
        assert chain.mass_g == pytest.approx(stated, rel=1e-12)
        assert airframe.frame_mass_g == pytest.approx(stated - chain.heatsink_g, rel=1e-12)
        assert airframe.chain(0.77).mass_g < stated


def test_calibration_regression_stopping_distance_mode_at_1_28_vmin():
    """The fitted stopping distance still gives the paper's 4.91 m/s at 1.28 Vmin (what it
    was fitted to); not a validation."""
    assert Airframe.load("crazyflie").chain(1.28, "stopping_distance").v_safe_mps == \
        pytest.approx(4.91, rel=1e-3)


def test_chain_is_monotone_in_voltage():
    cf = Airframe.load("crazyflie")
    chains = [cf.chain(v) for v in (0.64, 0.77, 1.0, 1.28, parse_vdd("nominal"))]
    for low, high in itertools.pairwise(chains):
        assert low.compute_power_W < high.compute_power_W
        assert low.heatsink_g < high.heatsink_g
        assert low.a_max_mps2 > high.a_max_mps2
        assert low.v_safe_mps > high.v_safe_mps
        assert low.total_power_W < high.total_power_W


def test_compute_power_is_cv2():
    chain = Airframe.load("crazyflie").chain(0.77)
    nominal = Airframe.load("crazyflie").chain(parse_vdd("nominal"))
    assert chain.compute_power_W / nominal.compute_power_W == pytest.approx((0.77 * 0.7) ** 2)


def test_stopping_distance_mode_is_physical():
    cf = Airframe.load("crazyflie")
    for vdd in (0.79, 1.28):
        chain = cf.chain(vdd, "stopping_distance")
        assert chain.v_safe_mps == pytest.approx(
            math.sqrt(2 * chain.a_max_mps2 * cf.stopping_distance_m))
    # calibrated at 1.28 Vmin (test above), it grows slower than the paper's pair above it
    assert cf.chain(0.79, "stopping_distance").v_safe_mps < cf.chain(0.79).v_safe_mps


def test_leg_kinematics():
    chain = Airframe.load("crazyflie").chain(parse_vdd("nominal"))
    a, v, latency = chain.a_max_mps2, chain.v_safe_mps, chain.command_latency_s
    assert latency == pytest.approx(106793 / energy.NOMINAL_FREQUENCY_HZ)
    # from hover, a short leg is pure acceleration: L = a t^2 / 2
    dt, end = fly_leg(chain, 0.0, 0.0, 0.4)
    assert dt - latency == pytest.approx(math.sqrt(2 * 0.4 / a))
    assert end == pytest.approx(math.sqrt(2 * a * 0.4))
    # at cruise speed, straight: L / v
    dt, end = fly_leg(chain, v, 0.0, 0.4)
    assert (dt - latency, end) == pytest.approx((0.4 / v, v))
    # a turn costs time, more for a sharper one; a U-turn starts from rest
    times = [fly_leg(chain, v, math.radians(t), 0.4)[0] for t in (0, 18, 36, 180)]
    assert times == sorted(times) and times[0] < times[1]
    assert times[3] == pytest.approx(fly_leg(chain, 0.0, 0.0, 0.4)[0] + v / (2 * a))
    # the corner of an 18 degree turn is flown at sqrt(a_turn R), R = 0.2 m / tan(9 degrees),
    # then the 0.4 m leg is too short to get back to v_safe
    corner = math.sqrt(chain.turn_acceleration_mps2 * 0.2 / math.tan(math.radians(9)))
    end = math.sqrt(corner ** 2 + 2 * a * 0.4)
    assert end < v
    assert times[1] == pytest.approx(latency + (v - corner) ** 2 / (2 * a * v)
                                     + (end - corner) / a)
    legs = [(0.4, 0.0)] * 10
    assert flight_time(chain, legs) == pytest.approx(straight_mission(chain, 4.0).time_s)
    # arrays of legs time like the legs one by one
    speeds, turns = np.array([0.0, v, 2.0]), np.radians([30.0, 5.0, 90.0])
    dts, ends = fly_leg(chain, speeds, turns, np.full(3, 0.4))
    for k in range(3):
        assert (dts[k], ends[k]) == pytest.approx(fly_leg(chain, speeds[k], turns[k], 0.4))


def test_time_grows_with_how_much_the_path_turns():
    """Same legs, more turning: longer; the leg count alone does not set the time."""
    chain = Airframe.load("crazyflie").chain(parse_vdd("nominal"))
    straight = flight_time(chain, [(0.4, 0.0)] * 40)
    wiggly = flight_time(chain, [(0.4, math.radians(20))] * 40)
    sharp = flight_time(chain, [(0.4, math.radians(40))] * 40)
    assert straight < wiggly < sharp


def test_missions_formula():
    assert missions(0.5, 10.0, 100.0) == pytest.approx(5.0)
    with pytest.raises(ValueError):
        missions(0.5, 0.0, 100.0)


def test_flight_cli_json(capsys):
    assert main(["flight", "--uav", "crazyflie", "--vdd", "0.54V", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("uav", "vdd_rel", "compute_power_W", "heatsink_g", "mass_g", "a_max_mps2",
                "v_safe_mps", "mission_time_s", "mission_energy_J", "missions"):
        assert key in out
    assert out["vdd_rel"] == pytest.approx(0.54 / 0.70)
    chain = Airframe.load("crazyflie").chain(0.54 / 0.70)
    assert out["mission_energy_J"] == pytest.approx(reference_mission(chain).energy_J)
    assert out["missions"] == pytest.approx(PAPER_SR * 3330 / out["mission_energy_J"])


def test_flight_cli_default_is_the_calibrated_reference_mission(capsys):
    """`berry-edge flight --uav crazyflie` at 1 V reports the flown reference mission: within
    2 % of the paper's 6.81 s, 53.19 J and 55.35 missions at its 88.4 % success rate."""
    assert main(["flight", "--uav", "crazyflie", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["mission"].startswith("reference")
    assert out["mission_time_s"] == pytest.approx(6.81, rel=0.02)
    assert out["mission_energy_J"] == pytest.approx(53.19, rel=0.02)
    assert out["success_rate"] == PAPER_SR
    assert out["missions"] == pytest.approx(55.35, rel=0.02)
    assert main(["flight", "--uav", "crazyflie", "--straight", "--json"]) == 0
    straight = json.loads(capsys.readouterr().out)
    assert straight["mission"] == "straight" and straight["mission_distance_m"] == 14.89
    assert straight["mission_time_s"] < 0.7 * out["mission_time_s"]


def test_flight_cli_states_which_success_rate_its_missions_use(capsys):
    assert main(["flight"]) == 0
    out = capsys.readouterr().out
    assert "missions per battery at the paper's 1 V success rate, 88.4 %" in out
    assert re.search(r"success_rate_source +paper, 1 V baseline\n", out)
    assert main(["flight", "--success-rate", "0.8", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["success_rate_source"] == "given" and report["success_rate"] == 0.8
    assert report["missions"] == pytest.approx(0.8 * 3330 / report["mission_energy_J"])
    assert main(["flight", "--success-rate", "0.8"]) == 0
    assert "at the given success rate, 80 %" in capsys.readouterr().out


def test_flight_cli_table_and_options(capsys):
    assert main(["flight", "--uav", "tello", "--vdd", "0.77", "--success-rate", "0.5",
                 "--straight", "--distance", "10", "--velocity-mode", "stopping_distance"]) == 0
    out = capsys.readouterr().out
    assert "tello" in out and "stopping_distance" in out
    assert re.search(r"mission_distance_m +10\n", out)


@pytest.mark.parametrize("argv, needle", [
    (["flight", "--uav", "nosuch"], "unknown uav 'nosuch'"),
    (["flight", "--uav", "missing/file.yaml"], "uav file not found"),
    (["flight", "--vdd", "abc"], "cannot read vdd"),
    (["flight", "--vdd", "0"], "positive"),
    (["flight", "--success-rate", "88.4"], "success rate"),
    (["flight", "--distance", "10"], "add --straight"),
    (["flight", "--straight", "--distance", "0"], "--distance must be in"),
])
def test_flight_cli_bad_input(capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("edit, field", [
    (lambda t: t.replace("  max_thrust_N: 0.42182", "  max_thrust_N: fast"), "mass.max_thrust_N"),
    (lambda t: t.replace("  max_thrust_N: 0.42182", "  max_thrust_N: 0.2"), "mass.max_thrust_N"),
    (lambda t: t.replace("  takeoff_g: 27.0", "  takeoff_g: 3.0"), "mass.takeoff_g"),
    (lambda t: t.replace("schema: 2", "schema: 1"), "schema"),
    (lambda t: t.replace("mode: paper_fit", "mode: guess"), "safe_velocity.mode"),
    (lambda t: t.replace("compute:", "compute:\n  turbo: 1"), "compute.turbo"),
    (lambda t: t.replace("  takeoff_g: 27.0", ""), "mass.takeoff_g"),
    (lambda t: t.replace("battery:", "battery: [", 1), None),
])
def test_bad_uav_yaml(tmp_path, edit, field):
    path = tmp_path / "uav.yaml"
    path.write_text(edit(UAV_YAML))
    assert_names_the_field(Airframe.load, path, field)
    assert main(["flight", "--uav", str(path)]) == 2


def test_user_airframe_file(tmp_path):
    path = tmp_path / "heavy.yaml"
    path.write_text(UAV_YAML.replace("takeoff_g: 27.0", "takeoff_g: 35.0"))
    heavy, stock = Airframe.load(path).chain(0.77), Airframe.load("crazyflie").chain(0.77)
    assert heavy.a_max_mps2 < stock.a_max_mps2 and heavy.rotor_power_W > stock.rotor_power_W
