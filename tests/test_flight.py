"""The flight-energy chain: its calibration against the paper's numbers
(tests/data/nav_flight_paper.csv), the few of those numbers no constant was fitted to, and
its physics and command line."""

from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path

import pytest
from conftest import assert_names_the_field

from berry_edge.cli import main
from berry_edge.hw.chip import parse_vdd
from berry_edge.nav.flight import (
    Airframe,
    flight_time,
    fly_leg,
    missions,
    reference_mission,
)

DATA = Path(__file__).parent / "data" / "nav_flight_paper.csv"
PAPER_SR = 0.884
UAV_YAML = (Path(__file__).parents[1] / "sim" / "uavs" / "crazyflie.yaml").read_text()


def paper_rows() -> list[dict[str, str]]:
    with DATA.open() as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def model_value(uav: str, vdd_rel: float, quantity: str) -> float:
    airframe = Airframe.load(uav)
    if quantity == "battery_J":
        return airframe.battery_J
    chain = airframe.chain(vdd_rel)
    mission = reference_mission(chain, airframe.reference_distance_m)
    return {"mission_time_s": mission.time_s, "mission_energy_J": mission.energy_J,
            "missions": airframe.missions(PAPER_SR, mission.energy_J),
            "compute_share": chain.compute_share, "heatsink_g": chain.heatsink_g,
            "a_max_mps2": chain.a_max_mps2, "v_safe_mps": chain.v_safe_mps}[quantity]


# The paper numbers of nav_flight_paper.csv that no constant of sim/uavs/*.yaml was fitted to
# (every other row is the target of a "calibrated:" constant or is a battery spec).
HELD_OUT = {
    # the velocity, acceleration and leg-overhead laws are fitted at 1.28 / 0.79 Vmin and 1 V;
    # the rotor exponent at 0.77 Vmin is fitted to the power 44.88 J / 6.35 s, not to the time
    ("crazyflie", "0.77", "mission_time_s"),
    # the missions formula (success rate x battery / mission energy) on the fitted energies
    ("crazyflie", "1.4286", "missions"),
    ("crazyflie", "0.77", "missions"),
}


def _row_id(row: dict[str, str]) -> str:
    return f"{row['uav']}-{row['quantity']}@{row['vdd_rel']}"


def _check_row(row: dict[str, str]) -> None:
    vdd = parse_vdd("nominal") if row["vdd_rel"] == "1.4286" else float(row["vdd_rel"])
    got = model_value(row["uav"], vdd, row["quantity"])
    assert got == pytest.approx(float(row["value"]), rel=0.02)


def _is_held_out(row: dict[str, str]) -> bool:
    return (row["uav"], row["vdd_rel"], row["quantity"]) in HELD_OUT


@pytest.mark.parametrize("row", [r for r in paper_rows() if not _is_held_out(r)], ids=_row_id)
def test_calibration_regression_chain_within_2_percent_of_the_paper(row):
    """The fitted constants still reproduce the numbers they were fitted to; not a
    validation."""
    _check_row(row)


@pytest.mark.parametrize("row", [r for r in paper_rows() if _is_held_out(r)], ids=_row_id)
def test_chain_predicts_held_out_paper_numbers_within_2_percent(row):
    """Paper numbers no constant was fitted to (HELD_OUT) follow from the fitted chain."""
    assert HELD_OUT <= {(r["uav"], r["vdd_rel"], r["quantity"]) for r in paper_rows()}
    _check_row(row)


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
    a, v, overhead = chain.a_max_mps2, chain.v_safe_mps, chain.leg_overhead_s
    # from hover, a short leg is pure acceleration: L = a t^2 / 2
    dt, end = fly_leg(chain, 0.0, 0.0, 0.4)
    assert dt - overhead == pytest.approx(math.sqrt(2 * 0.4 / a))
    assert end == pytest.approx(math.sqrt(2 * a * 0.4))
    # at cruise speed, straight: L / v
    dt, end = fly_leg(chain, v, 0.0, 0.4)
    assert (dt - overhead, end) == pytest.approx((0.4 / v, v))
    # a turn costs time, more for a sharper one; a U-turn starts from rest
    times = [fly_leg(chain, v, math.radians(t), 0.4)[0] for t in (0, 18, 36, 180)]
    assert times == sorted(times) and times[0] < times[1]
    assert times[3] == pytest.approx(fly_leg(chain, 0.0, 0.0, 0.4)[0] + v / (2 * a))
    legs = [(0.4, 0.0)] * 10
    assert flight_time(chain, legs) == pytest.approx(reference_mission(chain, 4.0).time_s)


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


def test_flight_cli_table_and_options(capsys):
    assert main(["flight", "--uav", "tello", "--vdd", "0.77", "--success-rate", "0.5",
                 "--distance", "10", "--velocity-mode", "stopping_distance"]) == 0
    out = capsys.readouterr().out
    assert "tello" in out and "stopping_distance" in out and "mission_distance_m  10" in out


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
