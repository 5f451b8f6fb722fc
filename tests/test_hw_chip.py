"""Chip profiles: the BER curves' calibration against the paper's numbers, validation of every
field, vdd parsing."""

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from berry_edge.errors import BerryError
from berry_edge.hw.chip import Chip, parse_vdd
from berry_edge.hw.normal import norm_cdf, probit
from berry_edge.reference import SWEEP_VOLTS, paper_table, sweep_points

CHIPS = Path(__file__).resolve().parents[1] / "chips"


def test_calibration_regression_chip1_curve_within_10_percent_of_the_paper_sweep():
    """The fitted (m, s) still reproduce the 13-point sweep they were fitted to; not a
    validation."""
    chip = Chip.load("chip1")
    errors = [abs(chip.ber(v) / p - 1) for v, p in sweep_points()]
    assert len(errors) == 13
    assert max(errors) < 0.10, errors
    rms_decades = math.sqrt(np.mean([math.log10(chip.ber(v) / p) ** 2 for v, p in sweep_points()]))
    assert rms_decades < 0.02


def test_sweep_voltages_round_to_the_paper_column():
    rows = [r for r in paper_table("voltage_sweep") if r["vdd_rel"] != "nominal_1V"]
    assert [round(v / 0.70, 2) for v in SWEEP_VOLTS] == [float(r["vdd_rel"]) for r in rows]


@pytest.mark.parametrize("chip_name", ["chip1", "chip2"])
def test_calibration_regression_profiled_chip_table_points(chip_name):
    """The profiled-chip table: chip 1 at 0.16 / 0.74 %, chip 2 at 0.067 / 0.32 %, both at the
    two voltages where chip 1's curve gives those numbers. The fitted shift still reproduces
    chip 2's two numbers it was fitted to (for chip 1 this holds by construction of the
    voltages); not a validation."""
    chip1, chip = Chip.load("chip1"), Chip.load(chip_name)
    rows = [r for r in paper_table("profiled_chips") if r["chip"] == chip_name]
    chip1_rows = [r for r in paper_table("profiled_chips") if r["chip"] == "chip1"]
    for row, ref in zip(rows, chip1_rows, strict=True):
        v = chip1.curve.vdd_at(float(ref["ber_percent"]) / 100)
        assert chip.ber(v) == pytest.approx(float(row["ber_percent"]) / 100, rel=0.10)


def test_calibration_regression_chip2_is_chip1_shifted_about_a_quarter_sigma():
    """Chip 2's curve is chip 1's shifted by the fitted shift_sigma (0.264, the mean of the
    table's two shifts) at every voltage; not a validation."""
    c1, c2 = Chip.load("chip1"), Chip.load("chip2")
    for v in (0.70, 0.72, 0.75):
        assert c1.curve.z(v) - c2.curve.z(v) == pytest.approx(0.27, abs=0.02)


def test_curve_is_monotone_and_inverse():
    chip = Chip.load("chip1")
    v = np.linspace(0.6, 1.4, 50)
    assert np.all(np.diff(chip.curve.ber(v)) < 0)
    assert chip.curve.vdd_at(chip.ber(0.73)) == pytest.approx(0.73, abs=1e-9)


@pytest.mark.parametrize(("text", "expected"), [
    ("0.70", 0.70), ("0.49V", 0.70), ("0.49 v", 0.70), ("nominal", 1.0 / 0.70), (0.8, 0.8),
])
def test_parse_vdd(text, expected):
    assert parse_vdd(text) == pytest.approx(expected)


@pytest.mark.parametrize("text", ["0", "-0.7", "abc", "0.7 mV", "nan", ""])
def test_parse_vdd_rejects(text):
    with pytest.raises(BerryError, match="vdd"):
        parse_vdd(text)


def test_vdd_outside_the_profile_range_is_an_error():
    chip = Chip.load("chip1")
    with pytest.raises(BerryError, match="vdd_range_rel"):
        chip.ber(0.3)
    with pytest.raises(BerryError, match="vdd_range_rel"):
        chip.parse_vdd("2.0")


def _profile(tmp_path, edit):
    data = yaml.safe_load((CHIPS / "chip1.yaml").read_text())
    edit(data)
    path = tmp_path / "custom.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_custom_profile_by_path(tmp_path):
    path = _profile(tmp_path, lambda d: d.update(name="mine", seed=7))
    chip = Chip.load(path)
    assert chip.name == "mine" and chip.seed == 7
    assert chip.ber(0.7) == Chip.load("chip1").ber(0.7)


def _set(path_keys, value):
    def edit(d):
        for k in path_keys[:-1]:
            d = d[k]
        d[path_keys[-1]] = value
    return edit


def _drop(path_keys):
    def edit(d):
        for k in path_keys[:-1]:
            d = d[k]
        del d[path_keys[-1]]
    return edit


@pytest.mark.parametrize(("edit", "field"), [
    (_set(["colour"], "red"), "colour"),
    (_set(["ber_curve", "slope"], 1.0), "ber_curve.slope"),
    (_drop(["seed"]), "seed"),
    (_drop(["geometry", "rows"]), "geometry.rows"),
    (_set(["seed"], "seven"), "seed"),
    (_set(["vmin_volts"], "0.7"), "vmin_volts"),
    (_set(["vmin_volts"], -0.7), "vmin_volts"),
    (_set(["ber_curve", "s"], 0.0), "ber_curve.s"),
    (_set(["ber_curve", "model"], "cubic"), "ber_curve.model"),
    (_set(["spatial", "pattern"], "diagonal"), "spatial.pattern"),
    (_set(["polarity", "p_stuck_at_1"], 1.5), "polarity.p_stuck_at_1"),
    (_set(["geometry", "bit_order"], "middle"), "geometry.bit_order"),
    (_set(["geometry", "word_bits"], 12), "geometry.word_bits"),
    (_set(["schema"], 9), "schema"),
    (_set(["ber_curve", "table"], {"vdd_rel": [0.7, 0.8], "ber": [0.01, 0.02]}),
     "ber_curve.table.ber"),
    (_set(["ber_curve", "table"], {"vdd_rel": [0.7, 0.8], "ber": [-0.01, 0.001]}),
     "ber_curve.table.ber"),
    (_set(["vdd_range_rel"], [0.9, 0.7]), "vdd_range_rel"),
    (_set(["frozen_map"], "missing.npz"), "frozen_map"),
])
def test_validation_names_file_and_field(tmp_path, edit, field):
    path = _profile(tmp_path, edit)
    with pytest.raises(BerryError) as info:
        Chip.load(path)
    assert str(path) in str(info.value)
    assert f"'{field}'" in str(info.value)


def test_malformed_yaml_and_unknown_chip(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema: 1\nname: [unclosed\n")
    with pytest.raises(BerryError, match="malformed YAML"):
        Chip.load(bad)
    with pytest.raises(BerryError, match="unknown chip 'chip9'"):
        Chip.load("chip9")
    with pytest.raises(BerryError, match="not found"):
        Chip.load(tmp_path / "nothere.yaml")


def test_table_curve_interpolates_in_probit_space(tmp_path):
    def edit(d):
        d["ber_curve"] = {"model": "table", "p_means": "bit_error_rate",
                          "table": {"vdd_rel": [0.6, 0.7, 0.8], "ber": [0.2, 0.02, 0.0002]}}
        del d["vdd_range_rel"]
    chip = Chip.load(_profile(tmp_path, edit))
    assert chip.ber(0.7) == pytest.approx(0.02)
    assert chip.faulty_fraction(0.7) == pytest.approx(0.04)
    midpoint = norm_cdf((probit(0.02) + probit(0.0002)) / 2)  # linear in probit space
    assert chip.ber(0.75) == pytest.approx(midpoint, rel=1e-9)
    assert chip.vdd_range_rel == (0.6, 0.8)
    with pytest.raises(BerryError):
        chip.ber(0.85)


def test_p_means_says_whether_the_curve_is_the_bit_error_rate_or_the_faulty_cells(tmp_path):
    """A bundled chip's p(v) is the bit error rate (faulty cells 2p); a profile that does not
    say reads p as the faulty-cell fraction (bit error rate p / 2), as before the field had a
    choice; `with_p_means` switches a loaded chip's reading and nothing else."""
    chip = Chip.load("chip1")
    assert chip.curve.p_means == "bit_error_rate"
    p = float(chip.curve.p(0.7))
    assert chip.ber(0.7) == p and chip.faulty_fraction(0.7) == pytest.approx(2 * p)
    old = chip.with_p_means("faulty_cell_fraction")
    assert old.ber(0.7) == pytest.approx(p / 2) and old.faulty_fraction(0.7) == p
    assert old.curve.fault_z(0.7) == chip.curve.z(0.7)
    assert chip.curve.fault_z(0.7) == pytest.approx(probit(2 * p), rel=1e-9)
    assert old.curve.vdd_at(p / 2) == pytest.approx(chip.curve.vdd_at(p), abs=1e-6)

    def unsaid(d):
        del d["ber_curve"]["p_means"]
    assert Chip.load(_profile(tmp_path, unsaid)).curve.p_means == "faulty_cell_fraction"
    with pytest.raises(BerryError, match="p_means"):
        chip.with_p_means("flips")


def test_a_copied_profile_is_the_same_chip(tmp_path):
    for name in ("chip1", "chip2"):
        shutil.copy(CHIPS / f"{name}.yaml", tmp_path / f"{name}.yaml")
        copy, bundled = Chip.load(tmp_path / f"{name}.yaml"), Chip.load(name)
        assert copy.source != bundled.source
        assert dataclasses.replace(copy, source="") == dataclasses.replace(bundled, source="")
