"""`berry-edge chip ...` as a user runs it: output, JSON keys, plots, one-line errors."""

import json
import subprocess
import sys

import pytest

from berry_edge.cli import main


def run(*args):
    return subprocess.run([sys.executable, "-m", "berry_edge.cli", *args],
                          capture_output=True, text=True, timeout=120)


def test_public_api_imports():
    from berry_edge.hw import SRAM, Chip

    assert SRAM(8, chip=Chip.load("chip2"), vdd=0.70).read(0, 8).dtype.name == "uint8"


def test_chip_show_json(capsys):
    assert main(["chip", "show", "chip2", "--vdd", "0.70", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("name", "vdd_rel", "vdd_volts", "ber", "observed_flip_rate",
                "stuck_at_1_fraction", "energy_savings_vs_nominal", "cells", "faulty_cells"):
        assert key in out
    assert out["name"] == "chip2" and out["vdd_volts"] == pytest.approx(0.49)
    assert out["faulty_cells"] / out["cells"] == pytest.approx(2 * out["ber"], rel=0.1)
    assert out["observed_flip_rate"] == pytest.approx(out["ber"], rel=0.1)
    assert out["stuck_at_1_fraction"] > 0.85


def test_chip_show_volts_and_plot(tmp_path, capsys):
    png = tmp_path / "chip1.png"
    assert main(["chip", "show", "chip1", "--vdd", "0.49V", "--plot", str(png)]) == 0
    assert png.stat().st_size > 10_000
    assert "observed_flip_rate" in capsys.readouterr().out


def test_chip_list(capsys):
    assert main(["chip", "list"]) == 0
    out = capsys.readouterr().out
    assert "chip1" in out and "chip2" in out


@pytest.mark.parametrize(("args", "message"), [
    (["chip", "show", "chip7"], "unknown chip 'chip7'"),
    (["chip", "show", "chip1", "--vdd", "0"], "vdd must be a positive"),
    (["chip", "show", "chip1", "--vdd", "-0.5"], "vdd must be a positive"),
    (["chip", "show", "chip1", "--vdd", "0.2"], "outside the profiled range of chip"),
    (["chip", "show", "chip1", "--vdd", "fast"], "cannot read vdd"),
    (["chip", "show", "chip1", "--die", "-1"], "die must be >= 0"),
    (["chip", "show", "nothere.yaml"], "chip file not found"),
    (["chip", "frobnicate"], "invalid choice"),
])
def test_bad_input_is_one_line_and_exit_2(args, message):
    result = run(*args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert "Traceback" not in result.stderr


def test_malformed_profile_is_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema: 1\n  name: : [\n")
    result = run("chip", "show", str(bad))
    assert result.returncode == 2 and "malformed YAML" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
