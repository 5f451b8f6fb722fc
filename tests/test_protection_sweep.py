"""The protection comparison: its grid, its criterion, and protected evaluations end to end."""

from __future__ import annotations

import pytest
from conftest import EASY_WORLD

from berry_edge.accelerator import DeviceSpec
from berry_edge.errors import BerryError
from berry_edge.experiments.evaluate import Case, evaluate
from berry_edge.experiments.sweep import (
    PROTECTION_GRID,
    SCHEMES,
    protection_cases,
    scheme_of,
    task_id,
)
from berry_edge.experiments.sweep_report import lowest_robust_vdd, markdown


def test_grid_has_every_scheme_chip_and_voltage_with_a_nominal_reference():
    cases = protection_cases(["a", "b"], Case(policy="x"))
    assert len(cases) == 2 * 2 * (1 + len(SCHEMES) * len(PROTECTION_GRID))
    assert {scheme_of(c) for c in cases} == set(SCHEMES)
    nominal = [c for c in cases if c.device.vdd_rel > 1]
    assert [(c.policy, c.device.chip, scheme_of(c)) for c in nominal] == [
        ("a", "chip1", "none"), ("a", "chip2", "none"), ("b", "chip1", "none"),
        ("b", "chip2", "none")]
    assert cases[0] is nominal[0]  # each (policy, chip) block starts with its reference
    ids = {task_id(c, 0) for c in cases}
    assert len(ids) == len(cases), "every scheme is its own task"


def test_protection_is_left_out_of_unprotected_task_ids():
    case = Case(policy="p", device=DeviceSpec("chip2", 0.7))
    assert task_id(case.with_device(write_verify=False), 1) == task_id(case, 1)
    assert task_id(case.with_device(ecc="weights"), 1) != task_id(case, 1)


def _row(v: float, sr: float) -> dict:
    return {"vdd_rel": v, "success_rate": sr}


def test_lowest_robust_vdd_stops_at_the_first_drop():
    rows = [_row(0.77, 0.88), _row(0.70, 0.80), _row(0.68, 0.70), _row(0.66, 0.85)]
    assert lowest_robust_vdd(rows, 0.9)["vdd_rel"] == 0.70  # 0.80 >= 0.85 x 0.9; 0.70 is not
    assert lowest_robust_vdd([_row(0.77, 0.5)], 0.9) is None


def test_protected_evaluation_charges_its_overhead(tiny_policy):
    base = Case(policy=tiny_policy, device=DeviceSpec("chip2", 0.72), world=EASY_WORLD,
                episodes=2)
    _, plain = evaluate(base, maps=1, workers=1)
    _, ecc = evaluate(base.with_device(ecc="all"),
                      maps=1, workers=1)
    assert plain["protection"] == "none" and ecc["protection"] == "ecc-weights+ecc-activations"
    assert ecc["energy_savings_vs_nominal"] < plain["energy_savings_vs_nominal"]
    assert ecc["energy_savings_vs_nominal"] > 0.8 * plain["energy_savings_vs_nominal"]


def test_protection_needs_a_chip(tiny_policy):
    with pytest.raises(BerryError, match="chip"):
        evaluate(Case(policy=tiny_policy, device=DeviceSpec(write_verify=True), ber=0.01,
                      world=EASY_WORLD, episodes=1), maps=1, workers=1)


def test_protection_table_reads_each_scheme_against_the_nominal_reference():
    cases = [c for c in protection_cases(["p"], Case(policy="p")) if c.device.chip == "chip1"]
    rates = {"none": (0.6, 0.2), "write-verify": (0.85, 0.7)}
    summaries = []
    for c in cases:
        scheme = scheme_of(c)
        if c.device.vdd_rel > 1:
            sr = 0.9
        else:
            high, low = rates.get(scheme, (0.5, 0.4))
            sr = high if c.device.vdd_rel >= 0.70 else low
        vdd = c.device.vdd_rel
        summaries.append({"policy": "p", "chip": "chip1", "vdd_rel": vdd,
                          "success_rate": sr, "energy_savings_vs_nominal": 1 / vdd ** 2,
                          "flight_energy_J": 60.0, "missions": 40.0})
    table = markdown("protection", summaries, cases)
    lines = {line.split(" | ")[2]: line for line in table.splitlines() if line.startswith("| p |")}
    assert set(lines) == set(SCHEMES)
    # threshold 0.85 x 0.9 = 0.765: write-verify holds down to 0.70 Vmin, none nowhere
    assert "| 90.0 | 85.0 | 85.0 | 85.0 | 70.0 | 70.0 | 70.0 |" in lines["write-verify"]
    assert lines["write-verify"].endswith("| 0.7 | 2.04 | 60.00 | 40.00 |")
    assert "| - |" in lines["none"]


def test_task_ids_of_the_first_protection_sweep_are_kept():
    """Options added to Protection later are left out of the id at their defaults."""
    case = Case(policy="c3f2-berry", device=DeviceSpec("chip2", 0.7, ecc="all"), episodes=2)
    assert task_id(case, 3) == "084043cd6bf66b618a2f"  # written by that sweep
    remap = case.with_device(ecc=None, write_verify=True, remap_activations=True)
    assert task_id(remap, 3) != task_id(remap.with_device(remap_activations=False), 3)
