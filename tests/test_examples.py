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

