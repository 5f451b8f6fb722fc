"""The report's rules held to known cases: the verdict with both sampling errors, the
`unresolved` resolutions, each class rule of a `differs`, fitted vs predicted labels, and
each shape check on synthetic missions whose answer is known."""

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from test_reproduce import TINY_BUDGET, _synthetic

from berry_edge.experiments.reproduce.budget import PAPER_LEARN_STEPS
from berry_edge.experiments.reproduce.report import Outcome, summary_lines
from berry_edge.experiments.reproduce.shapes import (
    robust_ber,
    robust_ber_estimate,
    shapes_chips,
    shapes_environments,
    shapes_flight_chain,
    shapes_on_device,
    shapes_robustness,
    shapes_uavs_models,
    shapes_voltage,
)
from berry_edge.experiments.reproduce.stats import (
    AGREES,
    DIFFERS,
    FITTED,
    LEARNING,
    MODEL,
    NOT_RUN,
    PREDICTED,
    SIMULATOR,
    STATISTICS,
    UNRESOLVED,
    Cause,
    binomial_error,
    by_factor,
    on_grid,
    relative,
    sampled,
    scaled_error,
)
from berry_edge.experiments.reproduce.tables import (
    OPERATING_VDD,
    SWEEP_VDD,
    Plan,
    Results,
    RobustVoltage,
    chip_rows,
    compare_flight_chain,
    compare_voltage,
    fault_free_in_effect,
    robust_voltage_cause,
    robustness_bers,
    success_cause,
)
from berry_edge.stats import Resampler

WHY = Cause(MODEL, "a named simplification")


def _results(rates, maps=40, episodes=10, energies=None, budget=TINY_BUDGET):
    missions = _synthetic(rates, maps, episodes, energies)
    return Results(replace(budget, maps=maps, episodes=episodes), Plan(), missions, {},
                   Resampler(maps))


# -- verdicts -----------------------------------------------------------------------------

def test_the_papers_binomial_error_at_500_missions_and_our_scaled_one():
    assert binomial_error(88.4) == pytest.approx(100 * 1.959964 * np.sqrt(0.884 * 0.116 / 500))
    assert binomial_error(88.4, 33.0) == pytest.approx(np.hypot(binomial_error(88.4),
                                                                binomial_error(33.0)))
    assert scaled_error((0.0, -1.0, 1.0), ours=20) == pytest.approx(np.sqrt(20 / 500))
    assert scaled_error((0.0, float("nan"), float("nan")), ours=20) == 0.0


def test_the_papers_error_turns_a_near_miss_into_agreement_in_quadrature():
    est = (90.0, 89.0, 91.0)  # ours +-1; the paper 2.5 below
    alone = sampled("s", "q", "87.5", est, cause=WHY, paper_error=0.0)
    assert alone.verdict == DIFFERS and alone.kind == MODEL and alone.cause == WHY.why
    both = sampled("s", "q", "87.5", est, cause=WHY, paper_error=2.5)  # hypot(1, 2.5) = 2.69
    assert both.verdict == AGREES and both.kind == "" and both.cause == ""
    short = sampled("s", "q", "87.0", est, cause=WHY, paper_error=2.5)  # 3 > 2.69 + 0.05
    assert short.verdict == DIFFERS


def test_a_wide_interval_is_unresolved_not_agrees_but_a_clear_miss_still_differs():
    wide = sampled("s", "q", "10.0", (10.0, 5.0, 15.0), cause=WHY, paper_error=0.0)
    assert wide.verdict == UNRESOLVED and "30%" in wide.reason
    assert sampled("s", "q", "10.0", (10.0, 9.0, 11.0), cause=WHY,
                   paper_error=0.0).verdict == AGREES  # 2 <= 30 % of 10
    assert sampled("s", "q", "100", (10.0, 5.0, 15.0), cause=WHY,
                   paper_error=0.0).verdict == DIFFERS
    assert relative(0.5).too_wide(5.0, 15.0, 10.0) is not relative(0.5).too_wide(5, 10, 10)


def test_grid_and_factor_resolutions():
    grid = on_grid([0.80, 0.79, 0.77, 0.76], points=2)
    assert not grid.too_wide(0.77, 0.79, 0.77) and grid.too_wide(0.76, 0.79, 0.77)
    on = sampled("s", "v", "0.77", (0.77, 0.76, 0.80), cause=WHY, paper_error=0.0,
                 resolution=grid)
    assert on.verdict == UNRESOLVED
    assert not by_factor(2).too_wide(1.0, 2.0, 1.5) and by_factor(2).too_wide(1.0, 2.1, 1.5)
    assert by_factor(2).too_wide(0.0, 1.0, 0.5)


# -- classes ------------------------------------------------------------------------------

def test_a_cause_must_name_a_known_class():
    with pytest.raises(ValueError, match="unknown class"):
        Cause("luck", "no")


def test_success_is_simulator_where_the_papers_faults_do_not_show_else_learning():
    assert fault_free_in_effect(88.0, 88.4) and not fault_free_in_effect(74.8, 88.8)
    assert success_cause("88.0", "88.4").kind == SIMULATOR
    assert success_cause("74.8", "88.8").kind == LEARNING
    # the paper's rate is flat here but ours falls below our own error-free rate: learning
    assert success_cause("88.0", "88.4", (-10.0, -15.0, -5.0)).kind == LEARNING
    assert success_cause("88.0", "88.4", (-1.0, -3.0, 1.0)).kind == SIMULATOR


def test_learning_energy_of_a_shorter_budget_is_statistics_not_the_model():
    from berry_edge.experiments.reproduce.tables import compare_on_device

    def row(mode, steps):
        return {"mode": mode, "success_rate_percent": 80.0, "learning_steps": steps,
                "flight_energy_J": 100.0, "missions": 1.0, "learning_compute_J": 1.0,
                "processing_energy_savings_x": 1.0}

    def learned(steps_of):
        return {f"{steps} steps @{vdd} die 0": {"report": {"rows": [
            row(m, steps_of(steps)) for m in ("on_device_berry", "offline_berry", "baseline")]}}
            for steps in PAPER_LEARN_STEPS for vdd in ("0.77", "0.70")}

    for steps_of, kind in ((lambda s: s // 10, STATISTICS), (lambda s: s, MODEL)):
        res = SimpleNamespace(budget=replace(TINY_BUDGET, dies=1), learned=learned(steps_of))
        energy = [r for r in compare_on_device(res) if r.quantity == "learning energy J"]
        assert {r.verdict for r in energy} == {DIFFERS} and {r.kind for r in energy} == {kind}


def _voltage_results(berry_top_J, berry_J, classical_J=50.0, maps=40):
    rates = {"classical@nominal": 0.9, "berry@nominal": 0.9,
             **{f"berry@{v:g}": 0.9 for v in SWEEP_VDD}}
    energies = {"classical@nominal": classical_J, "berry@nominal": berry_top_J,
                **{f"berry@{v:g}": berry_J for v in SWEEP_VDD}}
    return _results(rates, maps=maps, energies=energies)


def test_a_change_is_simulator_when_only_the_reference_policy_makes_the_difference():
    # BERRY flies 40 J at 1 V and 33.752 J at every voltage: the paper's -15.62 % against
    # itself, but -32.5 % against the classical policy's 50 J at 1 V
    res = _voltage_results(berry_top_J=40.0, berry_J=33.752)
    rows = {(r.section, r.quantity): r for r in compare_voltage(res)}
    row = rows[("0.7714 Vmin (BERRY)", "flight energy change %")]  # paper -15.62
    assert row.ours == pytest.approx(-32.496) and row.same_policy[0] == pytest.approx(-15.62)
    assert row.verdict == DIFFERS and row.kind == SIMULATOR
    # the same policy at 1 V flies the classical's 50 J: the voltage alone misses, so the
    # class is the flight chain's voltage response
    res = _voltage_results(berry_top_J=50.0, berry_J=33.752)
    row = {(r.section, r.quantity): r for r in compare_voltage(res)}[
        ("0.7714 Vmin (BERRY)", "flight energy change %")]
    assert row.verdict == DIFFERS and row.kind == MODEL


def test_numbers_read_at_the_robust_voltage_are_statistics_when_unresolved():
    rates = {"w berry@nominal": 0.9, "w classical@nominal": 0.9,
             **{f"w berry@{v:g}": 0.9 for v in SWEEP_VDD}}
    few = RobustVoltage(_results(rates, maps=10, episodes=2), "w ")
    assert robust_voltage_cause(few).kind == STATISTICS
    many = RobustVoltage(_results(rates, maps=100, episodes=100), "w ")
    assert many.resolved() and robust_voltage_cause(many).kind == LEARNING


def test_calibration_targets_are_fitted_and_name_their_constant():
    rows = {(r.section, r.quantity): r for r in compare_voltage(_voltage_results(40.0, 33.752))}
    assert rows[("0.8571 Vmin (BERRY)", "BER %")].label == FITTED
    assert "m, s" in rows[("0.8571 Vmin (BERRY)", "BER %")].fixes
    assert rows[("1 V (classical DQN)", "flight energy J")].label == FITTED
    assert rows[("0.7714 Vmin (BERRY)", "flight energy J")].label == FITTED
    assert rows[("0.7714 Vmin (BERRY)", "success rate %")].label == PREDICTED
    assert rows[("0.8571 Vmin (BERRY)", "flight energy J")].label == PREDICTED
    chain = {r.quantity: r for r in compare_flight_chain(SimpleNamespace(budget=TINY_BUDGET))}
    assert chain["heatsink_g_at_1.28vmin"].label == FITTED
    mass = chain["crazyflie_takeoff_mass_g"]  # the frame is the stated mass less the heatsink
    assert mass.label == FITTED and mass.verdict == AGREES and "frame" in mass.fixes
    assert chain["fault_maps_per_case"].kind == STATISTICS  # 1 map, not 500


# -- shape checks -------------------------------------------------------------------------

GRID = np.array([0.0, 1e-4, 5e-4, 1e-3, 5e-3, 1e-2])


def test_robust_ber_interpolates_in_log_p_and_censors_at_the_grid_ends():
    paper_classical = np.array([88.4, 84.0, 78.2, 69.2, 48.6, 33.0])
    t = (78.2 - 0.85 * 88.4) / (78.2 - 69.2)
    assert robust_ber(GRID, paper_classical) == pytest.approx(5e-4 * 2 ** t)
    curves = np.array([[90, 50, 40, 30, 20, 10],   # falls at the first p > 0
                       [90, 90, 90, 90, 90, 90],   # never falls
                       [90, 90, 90, 90, 90, 90]], dtype=float)
    curves[2, 0] = np.nan
    np.testing.assert_equal(robust_ber(GRID, curves), [1e-4, 1e-2, np.nan])
    point, low, high = robust_ber_estimate(GRID, paper_classical,
                                           paper_classical + np.array([[0, 0, 0, 5, 0, 0],
                                                                       [0, 0, -5, 0, 0, 0]]))
    assert low < point < high
    with pytest.raises(ValueError, match="increase from 0"):
        robust_ber(GRID[1:], paper_classical[1:])


def _robustness_results(classical, berry, maps=40, episodes=10):
    rates = {f"{s} p={p:g}": r / 100 for s, curve in (("classical_dqn", classical),
                                                      ("berry", berry))
             for p, r in zip(robustness_bers(), curve, strict=True)}
    return _results(rates, maps, episodes)


def test_robustness_shapes_recover_the_ratio_differences_and_retention():
    classical, berry = [90, 80, 70, 50, 30, 20], [90, 90, 85, 80, 78, 70]
    checks = {r.quantity: r for r in shapes_robustness(_robustness_results(classical, berry))}
    ratio = checks["robust BER ratio berry / classical_dqn x"]
    expected = robust_ber(GRID, np.array(berry)) / robust_ber(GRID, np.array(classical))
    assert ratio.ours == pytest.approx(expected) and float(ratio.paper) > 1
    assert checks["berry - classical_dqn success points at p = 0.1 %"].ours == pytest.approx(30)
    retention = checks["berry retention % at p = 1 % (of its error-free rate)"]
    assert retention.ours == pytest.approx(100 * 70 / 90)
    assert float(retention.paper) == pytest.approx(100 * 74.8 / 88.8, abs=0.01)
    missing = shapes_robustness(_results({}, 4, 1))
    assert {r.verdict for r in missing} == {NOT_RUN}


def test_voltage_shapes_find_the_energy_minimum_and_where_missions_fall_below_1v():
    grid = list(SWEEP_VDD)
    rates = {"classical@nominal": 0.9, "berry@nominal": 0.9,
             **{f"berry@{v:g}": 0.9 if v >= 0.74 else 0.5 for v in grid}}
    energies = {"classical@nominal": 50.0, "berry@nominal": 50.0,
                **{f"berry@{v:g}": 45.0 + 10 * abs(v - OPERATING_VDD) for v in grid}}
    checks = shapes_voltage(_results(rates, energies=energies))
    robust, minimum, below = (c.ours for c in checks)
    assert robust == min(v for v in grid if v >= 0.74)  # the last before the drop
    assert minimum == OPERATING_VDD
    assert below == max(v for v in grid if v < 0.74)  # half the success: fewer missions
    assert [float(c.paper) for c in checks] == pytest.approx([0.77, OPERATING_VDD, 0.7286])


def test_chip_shapes_are_paired_success_differences():
    rates = dict(zip([key for _, _, key in chip_rows()], (0.84, 0.76, 0.86, 0.80),
                     strict=True))
    checks = {c.quantity: c for c in shapes_chips(_results(rates))}
    drop = checks["chip1 success drop points, higher-BER minus lower-BER voltage"]
    assert drop.ours == pytest.approx(-8.0) and float(drop.paper) == pytest.approx(-6.8)
    assert checks["chip2 - chip1 success points at voltage 2"].ours == pytest.approx(4.0)


def test_environment_shapes_order_the_worlds_robust_voltages():
    rates = {}
    for world, last in (("dense", 0.80), ("medium", 0.77), ("sparse", 0.76)):
        rates.update({f"{world} berry@nominal": 0.9, f"{world} classical@nominal": 0.9})
        rates.update({f"{world} berry@{v:g}": 0.9 if v >= last - 1e-3 else 0.5
                      for v in SWEEP_VDD})
    checks = {c.quantity: c for c in shapes_environments(_results(rates))}
    dense = checks["lowest robust vdd, dense - medium (x Vmin)"]
    assert dense.ours == pytest.approx(SWEEP_VDD[4] - SWEEP_VDD[6])  # 0.8 - 0.7714
    assert float(dense.paper) == pytest.approx(0.03)


def test_uav_shapes_compare_reductions_between_airframes():
    rates, energies = {}, {}
    for (uav, model), (top, low) in {("crazyflie", "C3F2"): (50.0, 40.0),
                                     ("dji_tello", "C3F2"): (300.0, 270.0),
                                     ("dji_tello", "C5F4"): (300.0, 255.0)}.items():
        for case, energy in (("classical@nominal", top), ("berry@nominal", top),
                             (f"berry@{OPERATING_VDD:g}", low)):
            rates[f"{uav} {model} {case}"] = 0.9
            energies[f"{uav} {model} {case}"] = energy
    checks = shapes_uavs_models(_results(rates, energies=energies))
    assert [c.ours for c in checks] == pytest.approx([10.0 - 20.0, 15.0 - 10.0])
    assert float(checks[0].paper) == pytest.approx(9.91 - 15.62)


def test_on_device_shapes_are_the_paired_gain_over_dies():
    def row(mode, steps, die):
        success = {"on_device_berry": 80.0 + (5.0 if steps == 6000 else 0.0) + die,
                   "offline_berry": 60.0 + die, "baseline": 85.0}[mode]
        return {"mode": mode, "success_rate_percent": success}

    learned = {f"{steps} steps @{vdd} die {die}": {"report": {"rows": [
        row(m, steps, die) for m in ("on_device_berry", "offline_berry", "baseline")]}}
        for steps in PAPER_LEARN_STEPS for vdd in ("0.77", "0.70") for die in range(3)}
    res = SimpleNamespace(budget=replace(TINY_BUDGET, dies=3), learned=learned)
    gain_77, _, over_offline = shapes_on_device(res)
    assert gain_77.ours == pytest.approx(5.0) and float(gain_77.paper) == pytest.approx(0.4)
    assert over_offline.ours == pytest.approx(25.0)
    assert over_offline.low == over_offline.high == pytest.approx(25.0)  # paired: no spread


def test_the_flight_chain_shape_names_the_per_airframe_compute_power():
    (check,) = shapes_flight_chain(SimpleNamespace(budget=TINY_BUDGET))
    assert check.ours == 0.0 and float(check.paper) == pytest.approx(1.3)
    assert check.verdict == DIFFERS and check.kind == MODEL


def test_the_index_counts_predicted_and_fitted_apart_and_classes_per_table(tmp_path):
    rows = [sampled("s", "q", "1.0", (1.0, 0.99, 1.01), cause=WHY, paper_error=0.0),
            sampled("s", "q", "9.0", (1.0, 0.99, 1.01), cause=WHY, paper_error=0.0),
            sampled("s", "q", "1.0", (1.0, 0.99, 1.01), cause=WHY, paper_error=0.0,
                    fixes="a constant")]
    checks = [sampled("shape", "q", "5.0", (1.0, 0.99, 1.01),
                      cause=Cause(LEARNING, "x"), paper_error=0.0)]
    o = Outcome.of("t", rows, checks, tmp_path / "t" / "report.md")
    assert o.predicted[AGREES] == 1 and o.predicted[DIFFERS] == 1 and o.numbers == 3
    assert o.fitted[AGREES] == 1 and o.shapes[DIFFERS] == 1
    assert o.classes == {SIMULATOR: 0, MODEL: 1, STATISTICS: 0, LEARNING: 1}
    lines = summary_lines([o], tmp_path)
    assert lines[2].startswith("| t | 3 | 1 | 2 | 1 | 0 | 1 | 0 | 1 | 0 | 0 | 1 |")
    assert "| t | 0 | 1 | 0 | 1 |" in lines

