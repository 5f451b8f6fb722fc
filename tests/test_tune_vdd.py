"""The per-die voltage search: its targets, its bisection and its bad input (its Wilson
interval: tests/test_stats.py)."""

from __future__ import annotations

import pytest
from conftest import EASY_WORLD

from berry_edge.accelerator import DeviceSpec
from berry_edge.errors import BerryError
from berry_edge.experiments.evaluate import Case
from berry_edge.experiments.tune import Target, tune_vdd


def test_targets():
    assert Target().threshold(0.9) == pytest.approx(0.765)
    assert Target(fraction=None, within_points=1.0).threshold(0.9) == pytest.approx(0.89)
    for bad in ({"fraction": 0.0}, {"fraction": 1.5}, {"fraction": None},
                {"fraction": 0.8, "within_points": 1.0}):
        with pytest.raises(BerryError):
            Target(**bad)


def test_search_brackets_the_lowest_voltage_that_meets_the_target(tiny_policy):
    case = Case(policy=tiny_policy, device=DeviceSpec("chip1"), world=EASY_WORLD)
    report = tune_vdd(case, die=1, batch=8, max_missions=16, workers=1)
    probes = {p["vdd_rel"]: p for p in report["probes"]}
    low = report["lowest_vdd_rel"]
    assert low is not None and probes[low]["verdict"].startswith("meets")
    below = report["next_lower_vdd_rel"]
    if below is not None:
        assert below == pytest.approx(low - 0.01) and probes[below]["verdict"].startswith(
            "misses")
    assert report["evaluations"] <= 8, "bisection, not a scan of the 41-point grid"
    assert report["energy_savings_vs_nominal"] > 1
    again = tune_vdd(case, die=1, batch=8, max_missions=16, workers=1)
    assert again == report, "same die, same missions, same answer"


def test_bad_input(tiny_policy):
    case = Case(policy=tiny_policy, device=DeviceSpec("chip1"), world=EASY_WORLD)
    with pytest.raises(BerryError, match="die"):
        tune_vdd(case, die=-1)
    with pytest.raises(BerryError, match="confidence"):
        tune_vdd(case, die=0, confidence=1.0)
