"""Smoke tests of the scripts in examples/, each with a tiny budget; skipped when the
library a script needs is not installed."""

from __future__ import annotations

import re

import pytest
from conftest import load_script

from berry_edge.stats import wilson


def test_sb3_dqn_trains_saves_and_reports_a_wilson_interval(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    example = load_script("examples/sb3_dqn.py")
    example.main(["--steps", "240", "--learning-starts", "100", "--eval-every", "120",
                  "--selection-missions", "2", "--report-missions", "4", "--world", "sparse",
                  "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert (tmp_path / "best.zip").stat().st_size > 0
    assert out.count("% on the selection maps") == 2                 # steps 120 and 240
    found = re.search(r"success on the 4 report missions: ([\d.]+) % \((\d)/4, 95 % Wilson "
                      r"interval ([\d.]+)-([\d.]+)\)", out)
    assert found, out
    successes = int(found[2])
    low, high = wilson(successes, 4)
    assert [float(found[k]) for k in (1, 3, 4)] == [round(100 * v, 1)
                                                    for v in (successes / 4, low, high)]
    assert "+-" not in out


def test_sb3_dqn_refuses_a_nonpositive_budget(capsys):
    pytest.importorskip("stable_baselines3")
    with pytest.raises(SystemExit):
        load_script("examples/sb3_dqn.py").main(["--steps", "0"])
    assert "argument --steps: must be a positive integer, got 0" in capsys.readouterr().err



@pytest.mark.parametrize("algo, budget", [
    ("ppo", ["--steps", "64", "--ppo-n-steps", "16", "--eval-every", "32"]),
    ("dqn", ["--steps", "240", "--learning-starts", "100", "--eval-every", "120"])])
def test_sb3_stock_trains_a_model_that_imports(tmp_path, capsys, algo, budget):
    """The stock models of the SB3 table: trained a few steps, kept, reported, and their
    zip is one `berry-edge policy import` takes (the Dict observation, ReLU heads)."""
    pytest.importorskip("stable_baselines3")
    from berry_edge.experiments.policy_import import import_policy

    load_script("examples/sb3_stock.py").main([algo, *budget, "--selection-missions", "2",
                                               "--report-missions", "4", "--world", "sparse",
                                               "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert out.count("% on the selection maps") == 2
    assert re.search(r"success on the 4 report missions: [\d.]+ % \(\d/4, 95 % Wilson "
                     r"interval [\d.]+-[\d.]+\)", out), out
    imported = import_policy(tmp_path / f"{algo}.zip", algo)
    assert imported.network.outputs == ("logits" if algo == "ppo" else "q_values")
    assert "concat" in [s["type"] for s in imported.network.arch["layers"]]   # the goal


def test_sb3_table_pairs_policies_on_the_same_missions(tmp_path, capsys):
    """One fault map x one mission per case: every case of the robustness grid and chip 2,
    each cell the Wilson interval of its missions in missions.csv, the paired column the
    difference of the two policies' outcomes on the same missions."""
    import csv

    example = load_script("examples/sb3_table.py")
    example.main(["--policies", "c3f2-berry", "c3f2-classical", "--vdd", "0.70", "--maps", "1",
                  "--episodes", "1", "--workers", "1", "--work", str(tmp_path / "work"),
                  "--out", str(tmp_path / "out")])
    table = (tmp_path / "out" / "table.md").read_text()
    assert table == capsys.readouterr().out.rstrip("\n") + "\n"
    rows = list(csv.DictReader((tmp_path / "out" / "missions.csv").open()))
    cases = {(r["case"], r["faults"]) for r in rows}
    assert len(cases) == 2 * 9 + 1 and len(rows) == 2 * len(cases)
    assert {r["seed"] for r in rows} == {"2000000000"}
    outcome = {(r["policy"], r["case"], r["faults"]): int(r["success"]) for r in rows}
    line = next(li for li in table.splitlines() if li.startswith("| chip2 at 0.7 Vmin |"))
    berry, classical = (outcome[(p, "chip2 at 0.7 Vmin", "weights + activations")]
                        for p in ("c3f2-berry", "c3f2-classical"))
    low, high = wilson(berry, 1)
    assert line.split(" | ")[1] == f"{100 * berry:.1f} [{100 * low:.1f}, {100 * high:.1f}]"
    assert line.split(" | ")[3].rstrip(" |") == f"{100 * (berry - classical):+.1f} +- 0.0"
    assert "| weights only | " in table and "Robust BER" in table
    assert ("same 1 report missions per row (1 fault maps x 1 missions, seeds 2000000000 + i)"
            in table)
