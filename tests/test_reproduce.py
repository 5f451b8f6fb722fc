"""`berry-edge reproduce`: every paper number has a row, missing policies are `not run` with
their command, kill-and-resume and Dask give the same numbers, bad input writes nothing."""

import csv
import re
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from berry_edge.cli import main
from berry_edge.experiments.evaluate import Case, run_task, summarize
from berry_edge.experiments.reproduce import TABLES, Budget, Policies, reproduce
from berry_edge.experiments.reproduce.policies import TRAIN_COMMANDS
from berry_edge.experiments.reproduce.stats import (
    AGREES,
    CLASSES,
    DIFFERS,
    FITTED,
    MODEL,
    NOT_RUN,
    PREDICTED,
    VERDICTS,
    Cause,
    Missions,
    half_unit,
    modelled,
    sampled,
)
from berry_edge.experiments.reproduce.tables import SWEEP_VDD, Plan, Results, RobustVoltage
from berry_edge.nav.flight import Airframe
from berry_edge.reference import paper_table
from berry_edge.stats import Resampler

ROOT = Path(__file__).resolve().parent.parent

TINY_BUDGET = Budget(maps=1, episodes=1, dies=1, learn_steps=(40, 60), learn_episodes=1,
                     learning_starts=32)
REFERENCE_OF = {"robustness": "success_rate_vs_ber", "chips": "profiled_chips",
                "voltage": "voltage_sweep", "environments": "environments",
                "uavs-models": "uavs_models", "on-device": "on_device",
                "flight-chain": "platforms"}
LABELS = {"scheme", "chip", "pattern", "vdd_rel", "environment", "uav", "policy", "mode",
          "learning_steps", "key", "source"}
"""Columns that say which row it is, not a result."""


def _read(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


def _tiny_policies(tiny_policy):
    return Policies({"c3f2-classical": tiny_policy, "c3f2-berry": tiny_policy}, bundled=False)


@pytest.fixture(scope="module")
def every_table(tiny_policy, tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "all"
    outcomes = reproduce(list(TABLES), TINY_BUDGET, out, workers=1,
                         policies=_tiny_policies(tiny_policy), progress=False,
                         command="berry-edge reproduce all")
    return out, outcomes


def test_every_paper_number_has_a_row(every_table):
    out, outcomes = every_table
    assert [o.table for o in outcomes] == list(TABLES)
    for table, reference in REFERENCE_OF.items():
        cells = sorted(v for row in paper_table(reference) for k, v in row.items()
                       if k not in LABELS and v != "")
        rows = _read(out / table / "comparison.csv")
        assert sorted(r["paper"] for r in rows) == sorted(str(float(c)) for c in cells), table
        assert {r["verdict"] for r in rows} <= set(VERDICTS)
        assert {r["label"] for r in rows} <= {FITTED, PREDICTED}
        assert all(r["fixes"] for r in rows if r["label"] == FITTED)
        assert all(r["class"] in CLASSES and r["cause"] for r in rows
                   if r["verdict"] == DIFFERS), table
        assert _read(out / table / "shapes.csv"), table  # at least one shape check a table
        report = (out / table / "report.md").read_text()
        assert f"{len(rows)} paper numbers" in report
    index = (out / "report.md").read_text()
    assert all(f"[{t}/report.md]" in index for t in TABLES)


def test_missing_policies_are_not_run_with_the_command_that_trains_them(every_table):
    out, _ = every_table
    env = _read(out / "environments" / "comparison.csv")
    assert {r["verdict"] for r in env if not r["section"].startswith("medium")} == {NOT_RUN}
    assert NOT_RUN not in {r["verdict"] for r in env if r["section"].startswith("medium")}
    report = (out / "environments" / "report.md").read_text()
    for name in ("c3f2-classical-sparse", "c3f2-berry-sparse", "c3f2-classical-dense",
                 "c3f2-berry-dense"):
        assert TRAIN_COMMANDS[name] in report
        assert f"--world {name.rsplit('-', 1)[1]}" in TRAIN_COMMANDS[name]
    uavs = _read(out / "uavs-models" / "comparison.csv")
    c5f4 = [r for r in uavs if "C5F4" in r["section"]]
    assert [r["verdict"] for r in c5f4].count(NOT_RUN) == 2  # the shares need no policy
    assert "--policy c5f4" in (out / "uavs-models" / "report.md").read_text()


def test_outputs_per_table(every_table):
    out, _ = every_table
    for table in TABLES:
        assert list((out / table).glob("*.png")), table
    missions = _read(out / "voltage" / "missions.csv")
    assert len(missions) == 29 * TINY_BUDGET.maps * TINY_BUDGET.episodes
    assert {"case", "seed", "success", "flight_energy_J", "budget"} <= set(missions[0])
    dies = _read(out / "on-device" / "dies.csv")
    assert {r["mode"] for r in dies} == {"on_device_berry", "offline_berry", "baseline"}
    assert "Die 0 on its own" in (out / "on-device" / "report.md").read_text()


def test_the_smoke_budget_says_so_in_every_output(tmp_path):
    reproduce(["flight-chain"], Budget.smoke(), tmp_path, progress=False)
    label = Budget.smoke().label
    assert label.startswith("SMOKE RUN")
    assert label in (tmp_path / "flight-chain" / "report.md").read_text()
    assert all(r["budget"] == label
               for r in _read(tmp_path / "flight-chain" / "comparison.csv"))
    assert "SMOKE" not in Budget().label


def test_missions_metrics_match_the_library_summary(tiny_policy):
    case = Case(policy=tiny_policy, ber=0.01, episodes=3)
    per_map = [run_task(case, k) for k in range(3)]
    ours = Missions.of(per_map, Airframe.load(case.uav).battery_J)
    point = np.arange(3)[None]
    summary = summarize(case, per_map)
    assert ours.success_rate(point)[0] == pytest.approx(summary["success_rate"], abs=1e-12)
    assert ours.flight_energy(point)[0] == pytest.approx(summary["flight_energy_J"], rel=1e-12,
                                                         nan_ok=True)  # NaN: none succeeded
    assert ours.missions(point)[0] == pytest.approx(summary["missions"], rel=1e-12)


def test_verdicts_allow_the_papers_rounding_and_name_the_gap():
    assert half_unit("88.4") == pytest.approx(0.05)
    assert half_unit("1.96e-6") == pytest.approx(5e-9)
    cause = Cause(MODEL, "why")
    assert sampled("s", "q", "80.0", (75.0, 70.0, 79.96), cause=cause, paper_error=0.0,
                   ).verdict == AGREES  # 80.0 - 0.05
    far = sampled("s", "q", "80.0", (75.0, 70.0, 79.0), cause=cause, paper_error=0.0)
    assert far.verdict == DIFFERS and "-0.95" in far.reason  # 79 - 80 + 0.05
    assert (far.kind, far.cause) == (MODEL, "why")
    assert modelled("s", "q", "2.67", 2.678, 0.01, cause=cause).verdict == AGREES
    assert modelled("s", "q", "1.98", 2.03, 0.0, cause=cause).verdict == DIFFERS


def _synthetic(rates_by_key, maps=40, episodes=10, energies=None):
    """Missions whose per-map successes hit each rate exactly (deterministic), each flown at
    its energy in `energies` (40 J by default)."""
    out = {}
    for key, rate in rates_by_key.items():
        success = np.zeros((maps, episodes))
        success.flat[: round(rate * maps * episodes)] = 1
        success = success.T.reshape(maps, episodes)  # spread the successes over the maps
        ones = np.ones_like(success)
        energy = (energies or {}).get(key, 40.0)
        out[key] = Missions(success, energy * ones, 6 * ones, 15 * ones, 3330.0)
    return out


def test_robust_voltage_scans_down_and_stops_at_the_first_miss():
    rates = {"w berry@nominal": 0.90, "w classical@nominal": 0.90}
    drops = dict.fromkeys(SWEEP_VDD, 0.90)
    drops[SWEEP_VDD[5]] = 0.85  # the first voltage more than 1 point below
    drops[SWEEP_VDD[8]] = 0.90  # recovered lower down: not counted
    rates.update({f"w berry@{v:g}": r for v, r in drops.items()})
    res = Results(TINY_BUDGET, Plan(), _synthetic(rates), {}, Resampler(40))
    crit = RobustVoltage(res, "w ")
    assert crit.vdd(res.resampler.point)[0] == SWEEP_VDD[4]
    assert "cannot resolve the 1-point criterion" in crit.resolution_note()


RUN_SCRIPT = """
import sys
from pathlib import Path
from berry_edge.experiments.reproduce import Budget, Policies, reproduce
budget = Budget(maps=2, episodes=1, dies=1, learn_steps=(100, 150), learn_episodes=2,
                learning_starts=32)
policies = Policies({"c3f2-classical": sys.argv[1], "c3f2-berry": sys.argv[1]}, bundled=False)
reproduce(["robustness", "on-device"], budget, Path(sys.argv[2]), workers=1,
          policies=policies, progress=False)
"""


@pytest.mark.slow
def test_kill_and_resume_gives_the_same_numbers_bit_for_bit(tiny_policy, tmp_path):
    def run(out):
        return [sys.executable, "-c", RUN_SCRIPT, tiny_policy, str(out)]

    whole = subprocess.run(run(tmp_path / "whole"), capture_output=True, text=True,
                           timeout=600)
    assert whole.returncode == 0, whole.stderr
    cut = tmp_path / "cut"
    proc = subprocess.Popen(run(cut), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.time() + 300
    while time.time() < deadline and not list(cut.glob("runs/*/state.npz")):
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)  # no chance to clean up
    proc.communicate(timeout=60)
    done = len(list((cut / "tasks").glob("*.json")))
    assert done < len(list((tmp_path / "whole" / "tasks").glob("*.json")))
    again = subprocess.run(run(cut), capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    for table, name in (("robustness", "comparison.csv"), ("robustness", "missions.csv"),
                        ("robustness", "summary.csv"), ("on-device", "comparison.csv"),
                        ("on-device", "dies.csv")):
        assert ((cut / table / name).read_bytes()
                == (tmp_path / "whole" / table / name).read_bytes()), (table, name)


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_rows(tiny_policy, tmp_path):
    distributed = pytest.importorskip("distributed")
    budget = replace(TINY_BUDGET, maps=2)
    policies = _tiny_policies(tiny_policy)
    reproduce(["robustness"], budget, tmp_path / "local", workers=1, policies=policies,
              progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        reproduce(["robustness"], budget, tmp_path / "dask", policies=policies,
                  scheduler=cluster.scheduler_address, progress=False)
    for name in ("missions.csv", "comparison.csv"):
        assert ((tmp_path / "dask" / "robustness" / name).read_bytes()
                == (tmp_path / "local" / "robustness" / name).read_bytes())


@pytest.mark.parametrize("args, message", [
    (["tables"], "invalid choice"),
    (["robustness", "--maps", "0"], "--maps must be >= 1"),
    (["robustness", "--out", "/proc/berry-edge-test"], "not writable"),
    (["robustness", "--out", "a-file/out"], "is not a directory"),
    (["robustness", "--scheduler", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler"),
    (["robustness", "--policy", "c3f2-berry=/nonexistent.npz"], "file not found"),
])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(args, message, tmp_path, capsys,
                                                         monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a-file").write_text("")
    if "--out" not in args:
        args = [*args, "--out", str(tmp_path / "out")]
    try:
        code = main(["reproduce", *args, "--no-progress"])
    except SystemExit as exc:  # argparse's usage errors
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert [p.name for p in tmp_path.iterdir()] == ["a-file"]


def test_the_readme_quotes_the_committed_indexes_as_the_command_wrote_them():
    readme = (ROOT / "README.md").read_text()
    blocks = dict(re.findall(r"<!-- reproduce-summary: (\S+)[^>]*-->\n(.*?)"
                             r"<!-- /reproduce-summary -->", readme, re.S))
    assert "results/paper/report.md" in blocks
    assert set(blocks) <= {"results/paper/report.md", "results/paper-quick/report.md"}
    for path, block in blocks.items():  # the index's first table: the counts per table
        lines = (ROOT / path).read_text().splitlines()
        first = next(i for i, line in enumerate(lines) if line.startswith("|"))
        end = next((i for i in range(first, len(lines)) if not lines[i].startswith("|")),
                   len(lines))
        assert block.splitlines() == lines[first:end], path
    quick, full = ((ROOT / "results" / name / "report.md").read_text()
                   for name in ("paper-quick", "paper"))
    assert "SMOKE RUN" in quick and "Command: `berry-edge reproduce all --quick" in quick
    assert "SMOKE" not in full and "Budget: 500 maps x 2 missions per case" in full


def test_the_index_sums_the_wall_time_of_every_invocation(tiny_policy, tmp_path):
    policies = Policies({"c3f2-classical": tiny_policy, "c3f2-berry": tiny_policy})
    for _ in range(2):  # the second invocation finds every task done
        reproduce(["robustness", "flight-chain"], TINY_BUDGET, tmp_path, policies=policies,
                  progress=False, command="cmd")
    rows = _read(tmp_path / "invocations.csv")
    assert [r["command"] for r in rows] == ["cmd", "cmd"]
    assert int(rows[0]["tasks_run"]) > 0 and rows[1]["tasks_run"] == "0"
    total = sum(float(r["wall_time_s"]) for r in rows)
    assert f"Wall time: {total:.0f} s" in (tmp_path / "report.md").read_text()
    assert "over 2 invocations" in (tmp_path / "report.md").read_text()


def test_an_interrupted_invocation_keeps_its_row(tiny_policy, tmp_path, monkeypatch):
    """Ctrl-C in the middle of the tasks: the invocation still has its row (with the tasks
    it finished), and the index of the next one sums both."""
    import berry_edge.experiments.reproduce as repro

    policies = Policies({"c3f2-classical": tiny_policy, "c3f2-berry": tiny_policy})
    run_all_tasks = repro.execute

    def interrupted(tasks, *args, **kwargs):
        run_all_tasks(tasks[:2], *args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(repro, "execute", interrupted)
    tables = ["robustness", "flight-chain"]
    with pytest.raises(KeyboardInterrupt):
        reproduce(tables, TINY_BUDGET, tmp_path, policies=policies, progress=False,
                  command="cmd")
    assert not (tmp_path / "report.md").exists()
    assert [r["tasks_run"] for r in _read(tmp_path / "invocations.csv")] == ["2"]
    monkeypatch.setattr(repro, "execute", run_all_tasks)
    reproduce(tables, TINY_BUDGET, tmp_path, policies=policies, progress=False, command="cmd")
    rows = _read(tmp_path / "invocations.csv")
    assert len(rows) == 2 and int(rows[1]["tasks_run"]) > 0
    assert "over 2 invocations" in (tmp_path / "report.md").read_text()


def test_the_readme_and_docs_quote_reproduce_outputs_verbatim():
    """Every table line the README and docs/results.md quote from a committed report is a
    line of that report (blocks `<!-- quoted: PATH -->` .. `<!-- /quoted -->`), so no quoted
    number is typed."""
    readme = (ROOT / "README.md").read_text() + (ROOT / "docs" / "results.md").read_text()
    blocks = re.findall(r"<!-- quoted: (\S+) -->\n(.*?)<!-- /quoted -->", readme, re.S)
    assert blocks, "docs/results.md quotes the paper's tables from results/paper"
    for path, block in blocks:
        source = set((ROOT / path).read_text().splitlines())
        quoted = [line for line in block.splitlines() if line.startswith("|")]
        assert quoted, path
        missing = [line for line in quoted if line not in source]
        assert not missing, (path, missing[:2])


def test_on_device_flight_energy_is_the_mean_over_successful_missions_of_all_dies():
    from types import SimpleNamespace

    from berry_edge.experiments.reproduce.budget import PAPER_LEARN_STEPS
    from berry_edge.experiments.reproduce.tables import compare_on_device

    def row(mode, die):
        # offline: die 1 never succeeds (no flight energy), die 0 succeeds 3 times in 4
        success = {"offline_berry": (75.0, 0.0), "on_device_berry": (50.0, 100.0),
                   "baseline": (100.0, 100.0)}[mode][die]
        return {"mode": mode, "success_rate_percent": success, "learning_steps": 10,
                "flight_energy_J": None if success == 0 else 100.0 + 100 * die,
                "missions": 1.0, "learning_compute_J": 1.0, "processing_energy_savings_x": 1.0}

    modes = ("on_device_berry", "offline_berry", "baseline")
    learned = {f"{steps} steps @{vdd} die {die}": {"report": {"rows": [row(m, die)
                                                                       for m in modes]}}
               for steps in PAPER_LEARN_STEPS for vdd in ("0.77", "0.70") for die in (0, 1)}
    res = SimpleNamespace(budget=replace(TINY_BUDGET, dies=2, learn_episodes=4),
                          learned=learned)
    flight = {r.section: r for r in compare_on_device(res) if r.quantity == "flight energy J"}
    offline = flight["offline_berry 0 steps @0.70"]
    assert offline.ours == 100.0 and "1 without one" in offline.reason
    # on-device: die 0 (100 J) succeeds half as often as die 1 (200 J)
    assert flight["on_device_berry 6000 steps @0.70"].ours == pytest.approx(
        (50 * 100 + 100 * 200) / 150)


def test_uavs_models_and_flight_chain_rows_follow_the_deployed_network_and_takeoff_mass():
    """The uavs-models table's power shares come from each row's own network (the C5F4's
    systolic cost on the Tello, not the C3F2's), and the flight-chain table's take-off masses
    are the paper's by construction."""
    from berry_edge.experiments.reproduce.tables import compare_flight_chain, compare_uavs_models

    res = Results(TINY_BUDGET, Plan(), {}, {}, Resampler(40))
    share = {(r.section, r.quantity): r.ours for r in compare_uavs_models(res)}
    c3f2, c5f4 = share[("dji_tello C3F2", "compute power %")], share[("dji_tello C5F4",
                                                                       "compute power %")]
    assert c3f2 == pytest.approx(2.8, rel=1e-3) and c5f4 == pytest.approx(5.59, abs=0.01)
    assert share[("dji_tello C5F4", "rotor power %")] == pytest.approx(100 - c5f4)
    mass = {r.quantity: r.ours for r in compare_flight_chain(res)}
    assert mass["crazyflie_takeoff_mass_g"] == pytest.approx(27.0)
    assert mass["tello_takeoff_mass_g"] == pytest.approx(80.0)
