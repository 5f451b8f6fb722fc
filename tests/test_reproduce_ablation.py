"""`reproduce ablation` and the paper-faithful on-device plan, held to known cases."""

from __future__ import annotations

import numpy as np
import pytest

import berry_edge.experiments.evaluate as evaluate_module
from berry_edge.experiments.evaluate import Case, run_task
from berry_edge.experiments.reproduce import Budget, Policies
from berry_edge.experiments.reproduce.ablation import (
    CONFIGURATIONS,
    case_key,
    compare_ablation,
    measure,
    notes_ablation,
    paper_ratio,
    plan_ablation,
)
from berry_edge.experiments.reproduce.policies import TRAIN_COMMANDS
from berry_edge.experiments.reproduce.stats import Missions
from berry_edge.experiments.reproduce.tables import (
    Plan,
    Results,
    guarded_key,
    learn_key,
    plan_on_device,
    robustness_bers,
)
from berry_edge.experiments.sweep import task_id
from berry_edge.hw.biterrors import StuckAtBitErrors
from berry_edge.hw.chip import Chip
from berry_edge.stats import Resampler

ABLATION_POLICIES = sorted({n for c in CONFIGURATIONS for n in (c.classical, c.berry)})


def test_every_ablation_policy_has_a_training_command():
    assert set(ABLATION_POLICIES) <= set(TRAIN_COMMANDS)
    assert "--quantization-aware" in TRAIN_COMMANDS["c3f2-classical-qat"]
    assert "--per-sample-activation-errors" in TRAIN_COMMANDS["c3f2-berry-per-sample"]
    assert "--warmup-updates 7500" in TRAIN_COMMANDS["c3f2-berry-warmup"]
    assert "best-error-free.npz" in TRAIN_COMMANDS["c3f2-berry-error-free-selection"]


def test_the_plan_flies_each_policy_and_reading_of_p_once(tiny_policy):
    plan = plan_ablation(Budget(maps=3), Policies({n: tiny_policy for n in ABLATION_POLICIES},
                                                  bundled=False))
    # classical and BERRY under both readings of p, five variants under flips; and BERRY on
    # chip 1 at the voltage of each p > 0
    grid = robustness_bers()
    assert len(plan.cases) == 9 * len(grid) + len(grid) - 1 and not plan.missing
    on_chip = [c for c in plan.cases.values() if c.device.chip is not None]
    assert [c.device.chip for c in on_chip] == ["chip1"] * (len(grid) - 1)
    assert [Chip.load("chip1").ber(c.device.vdd_rel) for c in on_chip] == pytest.approx(grid[1:],
                                                                                rel=0.01)
    stuck = [c for k, c in plan.cases.items() if " stuck " in k]
    assert len(stuck) == 2 * len(robustness_bers())
    assert {c.ber_means for c in stuck} == {"faulty_cell_fraction"}
    missing = plan_ablation(Budget(maps=3), Policies({"c3f2-classical": tiny_policy},
                                                     bundled=False))
    assert "c3f2-berry" in missing.missing and all("c3f2-classical" in k
                                                   for k in missing.cases)


def _results(curves: dict[str, list[float]], maps: int = 4) -> Results:
    """Results whose every map of policy P at grid point i succeeds at curves[P][i] %
    (10 missions a map)."""
    missions = {}
    for policy, rates in curves.items():
        for p, rate in zip(robustness_bers(), rates, strict=True):
            success = np.zeros((maps, 10))
            success[:, : round(rate / 10)] = 1
            ones = np.ones_like(success)
            missions[case_key(policy, "bit_error_rate", p)] = Missions(success, ones, ones,
                                                                       ones, 1.0)
    return Results(Budget(maps=maps, episodes=10), Plan(), missions, {}, Resampler(maps))


def test_the_ratio_of_known_curves():
    """Classical falls below 85 % of its 90 % between 0.01 and 0.05 %, BERRY one decade
    later between 0.1 and 0.5 %, at the same fraction of the step in log p: ratio 10."""
    res = _results({"c3f2-classical": [90, 90, 70, 60, 40, 30],
                    "c3f2-berry": [90, 90, 90, 90, 70, 60]})
    row = measure(res, CONFIGURATIONS[0])
    step = (90 - 0.85 * 90) / (90 - 70)
    assert row.classical[0] == pytest.approx(0.01 * 5**step)
    assert row.berry[0] == pytest.approx(0.1 * 5**step)
    assert row.ratio == pytest.approx((10, 10, 10))
    (faithful, *others) = compare_ablation(res)
    assert faithful.ours == pytest.approx(10) and faithful.paper == f"{paper_ratio():.3g}"
    assert {r.verdict for r in others} == {"not run"}  # their policies were not flown
    assert "| paper-faithful | 0.0" in notes_ablation(res)
    assert "equal p" not in notes_ablation(res)  # no chip cases flown here


def test_paper_ratio_from_its_own_table():
    """The paper's table: classical keeps 85 % of its 88.4 (75.14) at 0.05 % (78.2) but not
    at 0.1 % (69.2), BERRY keeps 75.48 at 0.5 % (79.2) but not at 1 % (74.8): one grid step
    each past 0.05 % and 0.5 %, interpolated a little further for BERRY, so above 10x."""
    assert 10 < paper_ratio() < 20


def test_stuck_cases_fly_stuck_at_maps_and_have_their_own_ids(tiny_policy, monkeypatch):
    made = []

    class Spy(StuckAtBitErrors):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(evaluate_module, "StuckAtBitErrors", Spy)
    case = Case(policy=tiny_policy, ber=0.01, episodes=1, world="medium")
    stuck = Case(policy=tiny_policy, ber=0.01, episodes=1, world="medium",
                 ber_means="faulty_cell_fraction")
    run_task(case, 0)
    assert not made
    run_task(stuck, 0)
    assert made and made[0].p == 0.01
    assert task_id(case, 0) != task_id(stuck, 0)
    assert evaluate_module.case_vdd(stuck) > evaluate_module.case_vdd(case)  # half the BER


def test_on_device_plan_is_the_papers_learner_with_the_guarded_one_beside(tiny_policy):
    budget = Budget(dies=2, learn_steps=(40, 60))
    plan = plan_on_device(budget, Policies({"c3f2-classical": tiny_policy,
                                            "c3f2-berry": tiny_policy}, bundled=False))
    paper = [cfg for key, cfg in plan.learns.items() if not key.startswith("guarded")]
    assert len(paper) == 2 * 2 * 2 and {c.guard_window for c in paper} == {0}
    guarded = [plan.learns[guarded_key(d)] for d in range(2)]
    assert {c.guard_window for c in guarded} == {25}
    assert all(c.steps == 60 and c.device.vdd_rel == 0.70 for c in guarded)
    unguarded = plan.learns[learn_key(6000, "0.70", 1)]
    assert guarded[1].device.die == unguarded.device.die == 1


def test_a_table_may_cap_its_maps_below_the_budget():
    from berry_edge.experiments.reproduce.ablation import MAPS, TABLE

    assert MAPS >= 300
    assert TABLE.budget(Budget(maps=500)).maps == MAPS
    assert TABLE.budget(Budget.smoke()).maps == Budget.smoke().maps
    assert f"{MAPS} maps" in TABLE.budget(Budget()).label
