"""`berry-edge tune-vdd`, `chip ecc` and the protection options as a user runs them."""

from __future__ import annotations

import json

import pytest
from conftest import EASY_WORLD

from berry_edge.cli import main


def test_tune_vdd_prints_the_voltage_and_its_figures(tiny_policy, capsys):
    args = ["tune-vdd", "--chip", "chip1", "--policy", tiny_policy, "--world", EASY_WORLD,
            "--batch", "8", "--max-missions", "16", "--workers", "1"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "lowest voltage" in out and "missions per battery" in out
    assert main([*args, "--json", "--write-verify"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["die"] == 0 and report["lowest_vdd_rel"] is not None
    assert report["target"] == ">= 85% of the nominal success rate"


@pytest.mark.parametrize("extra, message", [
    (["--target", "1.5"], "--target must be in (0, 1]"),
    (["--target", "0"], "--target must be in (0, 1]"),
    (["--die", "-1"], "--die must be >= 0"),
    (["--dies", "0"], "--dies must be >= 1"),
    (["--target", "0.8", "--within-points", "1"], "not both"),
    (["--ecc", "weights", "--write-verify"], "does not combine with weight ECC"),
    (["--confidence", "1"], "--confidence must be in (0, 1)"),
])
def test_tune_vdd_bad_input_is_one_line(tiny_policy, capsys, extra, message):
    code = main(["tune-vdd", "--chip", "chip1", "--policy", tiny_policy, "--world",
                 EASY_WORLD, "--workers", "1", *extra])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1


def test_unknown_scheme_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--policy", "c3f2-berry", "--chip", "chip2", "--vdd", "0.7",
              "--ecc", "parity"])
    assert exc.value.code == 2 and "--ecc" in capsys.readouterr().err


def test_protection_needs_a_chip(capsys):
    assert main(["evaluate", "--policy", "c3f2-berry", "--ber", "0.01", "--ecc", "all"]) == 2
    assert "give --chip" in capsys.readouterr().err


def test_chip_ecc_table(capsys):
    assert main(["chip", "ecc", "chip1", "--vdd", "0.73", "--dies", "1", "--words", "5000",
                 "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["rows"]
    assert row["vdd_rel"] == 0.73 and 0 < row["measured_uncorrectable"] < 0.05
