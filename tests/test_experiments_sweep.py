"""Sweeps: one file per task, resume after a kill, identical results on Dask."""

import json

import pytest
from conftest import EASY_WORLD

from berry_edge.accelerator import DeviceSpec
from berry_edge.experiments.evaluate import Case, evaluate
from berry_edge.experiments.sweep import (
    ROBUSTNESS_BERS,
    chip_cases,
    robustness_cases,
    run_sweep,
    task_id,
)
from berry_edge.experiments.sweep_report import robust_ber, robustness_markdown


def test_robust_ber_is_the_last_p_before_the_first_drop():
    rows = [{"ber": p, "success_rate": s} for p, s in
            [(0.0, 0.9), (0.001, 0.88), (0.01, 0.78), (0.02, 0.7), (0.05, 0.8)]]
    assert robust_ber(rows) == 0.01  # 0.78 >= 0.85 * 0.9 = 0.765; 0.70 is below


def test_grids_cover_the_paper_cases():
    base = Case(policy="a")
    cases = robustness_cases(["a", "b"], base)
    assert len(cases) == 2 * 2 * len(ROBUSTNESS_BERS)
    assert {c.ber for c in cases} >= {0.0, 0.001, 0.01, 0.05, 0.1}
    chips = chip_cases(["a"], base)
    assert {(c.device.chip, round(c.device.vdd_rel, 2)) for c in chips} == {
        ("chip1", 0.75), ("chip1", 0.72), ("chip2", 0.75), ("chip2", 0.72)}


def test_sweep_resumes_and_skips_done_tasks(tmp_path, tiny_policy):
    cases = [Case(policy=tiny_policy, ber=p, world=EASY_WORLD, episodes=2) for p in (0.0, 0.05)]
    first = run_sweep(cases, maps=2, out_dir=tmp_path, workers=1, progress=False)
    files = sorted((tmp_path / "tasks").glob("*.json"))
    assert len(files) == 4
    # a killed sweep: drop one task file and plant a marker in another, then re-run
    victim = tmp_path / "tasks" / f"{task_id(cases[1], 1)}.json"
    victim.unlink()
    kept = tmp_path / "tasks" / f"{task_id(cases[0], 0)}.json"
    record = json.loads(kept.read_text())
    record["rows"][0]["steps"] = -1  # a marker: a skipped task keeps its file
    kept.write_text(json.dumps(record))
    again = run_sweep(cases, maps=2, out_dir=tmp_path, workers=1, progress=False)
    assert victim.is_file()
    assert json.loads(kept.read_text())["rows"][0]["steps"] == -1
    assert [s["success_rate"] for s in again] == [s["success_rate"] for s in first]
    assert (tmp_path / "summary.csv").is_file()
    assert "robust BER" in robustness_markdown(again)


@pytest.mark.slow
def test_dask_gives_the_same_rows_as_local_processes(tiny_policy):
    distributed = pytest.importorskip("distributed")
    case = Case(policy=tiny_policy, ber=0.02, world=EASY_WORLD, episodes=2)
    local, _ = evaluate(case, maps=3, workers=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        remote, _ = evaluate(case, maps=3, scheduler=cluster.scheduler_address)
    assert remote == local


@pytest.mark.slow
def test_unreachable_scheduler_is_one_line(tiny_policy, capsys):
    pytest.importorskip("distributed")
    from berry_edge.cli import main

    code = main(["evaluate", "--policy", tiny_policy, "--ber", "0", "--maps", "1",
                 "--episodes", "1", "--world", EASY_WORLD, "--scheduler", "tcp://127.0.0.1:9",
                 "--json"])
    assert code == 2
    assert "cannot reach the Dask scheduler" in capsys.readouterr().err


def test_task_ids_of_earlier_sweeps_are_kept():

    # ids computed by the code before `unsigned_activations` existed (commit 30efce3)
    case = Case(policy="a", ber=0.01)
    assert task_id(case, 3) == "6b5ec83f5a2165870cfb"
    chip_case = Case(policy="c3f2-berry", device=DeviceSpec("chip2", 0.7), episodes=2)
    assert task_id(chip_case, 0) == "4bed4bdef9f267e205fa"
    assert task_id(case.with_device(unsigned_activations=True), 3) != task_id(case, 3)
    unsigned = robustness_cases(["a"], case.with_device(unsigned_activations=True))
    assert {c.device.activation_faults for c in unsigned} == {True}


def test_tables_say_when_activations_were_decoded_unsigned():
    from berry_edge.experiments.sweep_report import chips_markdown

    row = {"policy": "p.npz", "chip": "chip2", "vdd_rel": 0.7, "ber": 0.01, "success_rate": 0.8,
           "flight_energy_J": 70.0, "missions": 40.0, "energy_savings_vs_nominal": 4.16,
           "activation_faults": True}
    assert "unsigned" not in chips_markdown([{**row, "unsigned_activations": False}])
    assert "decoded unsigned" in chips_markdown([{**row, "unsigned_activations": True}])
    assert "decoded unsigned" in robustness_markdown([{**row, "unsigned_activations": True}])
