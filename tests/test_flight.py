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
from conftest import assert_names_the_field

from berry_edge.cli import main
from berry_edge.hw import energy
from berry_edge.hw.chip import parse_vdd
from berry_edge.nav import calibrate
from berry_edge.nav.flight import (
    Airframe,
    flight_time,
    flight_times,
    fly_leg,
    missions,
    reference_mission,
)
from berry_edge.nn.summary import policy_summary
from berry_edge.rl.rollout import REPORT_SEED_BASE

DATA = Path(__file__).parent / "data"
PAPER_SR = 0.884
UAV_YAML = (Path(__file__).parents[1] / "sim" / "uavs" / "crazyflie.yaml").read_text()
MISSIONS = calibrate.Missions.load(DATA / "planner_missions_medium.npz")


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
            "a_max_mps2": chain.a_max_mps2, "v_safe_mps": chain.v_safe_mps}[quantity]


def _row_id(row: dict[str, str]) -> str:
    return f"{row['uav']}-{row['quantity']}@{row['vdd_rel']}"


def _check_row(row: dict[str, str]) -> None:
    vdd = parse_vdd("nominal") if row["vdd_rel"] == "1.4286" else float(row["vdd_rel"])
    got = model_value(row["uav"], vdd, row["quantity"])
    assert got == pytest.approx(float(row["value"]), rel=float(row["tolerance"]))


@pytest.mark.parametrize("row", paper_rows("exact", "spec", "fitted"), ids=_row_id)
def test_calibration_regression_chain_reproduces_its_targets(row):
    """The exact pairs, the batteries and the calibration's targets, each within its stated
    tolerance (0.1 %): what the constants were fitted to; not a validation."""
    _check_row(row)


@pytest.mark.parametrize("row", paper_rows("held_out"), ids=_row_id)
def test_held_out_paper_numbers_within_stated_tolerance(row):
    """Paper numbers no constant was fitted to: the missions per battery (2 %), the voltage
    sweep's 0.86-0.79 Vmin rows where success is flat (time 3 %, energy 5 %: the paper's time
    falls faster from 1 V to 0.86 Vmin than the model's) and the Tello's flight energy
    reduction at 0.77 Vmin, a known miss (model 16.4 % against 9.91 %; 70 %)."""
    _check_row(row)


def test_calibration_regression_planner_mission_within_2_percent_of_the_paper():
    """The done-when of the calibration: the planner's mean mission at 1 V (>= 200 successful
    missions) within 2 % of 6.81 s and 53.19 J, the 95 % CI of the mean within 2 % too."""
    assert len(MISSIONS.seeds) >= calibrate.MIN_MISSIONS
    chain = Airframe.load("crazyflie").chain(parse_vdd("nominal"))
    times = flight_times(chain, MISSIONS.lengths, MISSIONS.turns)
    assert times.mean() == pytest.approx(6.81, rel=0.02)
    assert (times * chain.total_power_W).mean() == pytest.approx(53.19, rel=0.02)
    assert calibrate.ci95(times) < 0.02 * times.mean()


def test_calibration_regression_the_script_reproduces_the_constants():
    """`python -m berry_edge.nav.calibrate` fitted on the stored missions gives the constants
    of sim/uavs/*.yaml and berry_edge/hw/energy.py (to their printed 5 digits)."""
    cf, tello = Airframe.load("crazyflie"), Airframe.load("tello")
    result = calibrate.fit(MISSIONS, cf, tello)
    fitted_cf, fitted_tello = result.airframes(cf, tello)
    for fitted, stored in ((fitted_cf, cf), (fitted_tello, tello)):
        for field in fields(stored):
            value = getattr(stored, field.name)
            expected = value if isinstance(value, str) else pytest.approx(value, rel=1e-4)
            assert getattr(fitted, field.name) == expected, field.name
    assert result.clock_hz == pytest.approx(energy.NOMINAL_FREQUENCY_HZ, rel=1e-4)
    assert result.learning_step_energy_J == pytest.approx(
        energy.LEARNING_STEP_ENERGY_NOMINAL_J, rel=1e-4)


def test_calibration_prints_every_target_and_its_error():
    cf, tello = Airframe.load("crazyflie"), Airframe.load("tello")
    out = "\n".join(calibrate.report(calibrate.fit(MISSIONS, cf, tello), MISSIONS, cf, tello))
    n_targets = len(paper_rows("fitted")) + len(calibrate.paper_learning_energies())
    assert out.count("error") >= n_targets + len(calibrate.HELD_OUT_VDD) * 2 + 1
    assert "held out" in out and "95% CI" in out


def test_stored_missions_are_the_planners():
    """The stored legs are what the planner flies now (the first three report maps, legs
    read back from the visited positions as the environment times them)."""
    assert calibrate.REPORT_SEED_BASE == REPORT_SEED_BASE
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


def test_calibration_regression_learning_energy_one_constant_within_2_percent():
    """One constant (the processor energy of a learning step at 1 V, fitted in log) against
    the on-device table's four learning energies: each within 2 % (measured: 1.7-1.8 %). The
    frequency law's V_th and alpha are textbook values, not fitted to them; the 0.70 / 0.77
    Vmin step-time ratio they give, 1.225, is the paper's 1.185 + 3.4 %."""
    for row in calibrate.paper_learning_energies():
        got = energy.learning_compute_energy_J(row["steps"], energy.rel_to_volts(row["vdd_rel"]))
        assert got == pytest.approx(row["joules"], rel=0.02)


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


def test_decision_cycles_are_the_c3f2_forward_pass():
    for uav in ("crazyflie", "tello"):
        assert Airframe.load(uav).decision_cycles == policy_summary("c3f2")["cycles"]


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
    assert flight_time(chain, legs) == pytest.approx(reference_mission(chain, 4.0).time_s)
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
    assert out["mission_energy_J"] == pytest.approx(
        reference_mission(chain, 14.89).energy_J)
    assert out["missions"] == pytest.approx(PAPER_SR * 3330 / out["mission_energy_J"])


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
                 "--distance", "10", "--velocity-mode", "stopping_distance"]) == 0
    out = capsys.readouterr().out
    assert "tello" in out and "stopping_distance" in out
    assert re.search(r"mission_distance_m +10\n", out)


@pytest.mark.parametrize("argv, needle", [
    (["flight", "--uav", "nosuch"], "unknown uav 'nosuch'"),
    (["flight", "--uav", "missing/file.yaml"], "uav file not found"),
    (["flight", "--vdd", "abc"], "cannot read vdd"),
    (["flight", "--vdd", "0"], "positive"),
    (["flight", "--success-rate", "88.4"], "success rate"),
])
def test_flight_cli_bad_input(capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("edit, field", [
    (lambda t: t.replace("  max_thrust_N: 0.48179", "  max_thrust_N: fast"), "mass.max_thrust_N"),
    (lambda t: t.replace("  max_thrust_N: 0.48179", "  max_thrust_N: 0.2"), "mass.max_thrust_N"),
    (lambda t: t.replace("mode: paper_fit", "mode: guess"), "safe_velocity.mode"),
    (lambda t: t.replace("compute:", "compute:\n  turbo: 1"), "compute.turbo"),
    (lambda t: t.replace("  frame_g: 26.517", ""), "mass.frame_g"),
    (lambda t: t.replace("battery:", "battery: [", 1), None),
])
def test_bad_uav_yaml(tmp_path, edit, field):
    path = tmp_path / "uav.yaml"
    path.write_text(edit(UAV_YAML))
    assert_names_the_field(Airframe.load, path, field)
    assert main(["flight", "--uav", str(path)]) == 2


def test_user_airframe_file(tmp_path):
    path = tmp_path / "heavy.yaml"
    path.write_text(UAV_YAML.replace("frame_g: 26.517", "frame_g: 35.0"))
    heavy, stock = Airframe.load(path).chain(0.77), Airframe.load("crazyflie").chain(0.77)
    assert heavy.a_max_mps2 < stock.a_max_mps2 and heavy.rotor_power_W > stock.rotor_power_W
