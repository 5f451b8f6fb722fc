"""Evaluation over fault maps: reproducible, paired across policies, one-line errors."""

import csv
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from conftest import EASY_WORLD, TINY_ARCH

from berry_edge.accelerator import DeviceSpec
from berry_edge.cli import main
from berry_edge.errors import BerryError
from berry_edge.experiments.evaluate import (
    RANDOM_MAP_SEED,
    Case,
    evaluate,
    mission_seeds,
    summarize,
)
from berry_edge.hw.biterrors import PersistentBitErrors, Site
from berry_edge.hw.chip import Chip
from berry_edge.nav.flight import C3F2
from berry_edge.nn.checkpoint import save_checkpoint
from berry_edge.nn.network import Network
from berry_edge.nn.summary import load_policy
from berry_edge.stats import wilson


@pytest.fixture(scope="module")
def other_policy(tmp_path_factory):
    path = tmp_path_factory.mktemp("other") / "other.npz"
    save_checkpoint(path, Network(TINY_ARCH, seed=5).astype(np.float32))
    return str(path)


def test_same_case_same_rows_on_any_number_of_workers(tiny_policy):
    case = Case(policy=tiny_policy, device=DeviceSpec("chip2", 0.66), world=EASY_WORLD,
                episodes=3)
    one, s1 = evaluate(case, maps=3, workers=1)
    two, s2 = evaluate(case, maps=3, workers=2)
    assert one == two and s1 == s2
    assert [r["die"] for r in one] == [0] * 3 + [1] * 3 + [2] * 3
    assert s1["ber"] == pytest.approx(Chip.load("chip2").ber(0.66))


def test_policies_fly_the_same_maps_and_missions(tiny_policy, other_policy):
    rows = {}
    for policy in (tiny_policy, other_policy):
        rows[policy], _ = evaluate(Case(policy=policy, ber=0.02, world=EASY_WORLD, episodes=4),
                                   maps=2, workers=1)
    a, b = rows.values()
    assert [(r["die"], r["seed"]) for r in a] == [(r["die"], r["seed"]) for r in b]
    assert mission_seeds(Case(policy="x", episodes=4), 1) == [r["seed"] for r in a[4:]]


def test_random_error_maps_are_fixed_and_nested():
    codes = np.zeros((6, 500), np.int8)
    site = Site("q", "activations", 1, 3)
    low = PersistentBitErrors(0.01, RANDOM_MAP_SEED, 3)
    high = PersistentBitErrors(0.05, RANDOM_MAP_SEED, 3)
    a = low(codes, site)
    assert np.array_equal(a, low(codes, site)), "the map is persistent"
    assert all(np.array_equal(a[0], row) for row in a), "one mask per sample-sized buffer"
    b = high(codes, site)
    assert np.all((a.view(np.uint8) & ~b.view(np.uint8)) == 0), "lower p flips a subset"
    assert not np.array_equal(a, PersistentBitErrors(0.01, RANDOM_MAP_SEED, 4)(codes, site))
    assert not np.array_equal(a, low(codes, Site("q", "activations", 2, 6))), "per layer"
    weights_only = PersistentBitErrors(0.01, RANDOM_MAP_SEED, 3, activations=False)
    assert np.array_equal(weights_only(codes, site), codes)
    w = np.zeros((6, 500), np.int8)
    flipped = low(w, Site("q", "weights", 1, 3))
    assert not all(np.array_equal(flipped[0], row) for row in flipped), "weights: one mask"


def test_summary_fields(tiny_policy):
    _, s = evaluate(Case(policy=tiny_policy, ber=0.0, world=EASY_WORLD, episodes=4), maps=2,
                    workers=1)
    for key in ("success_rate", "success_rate_std", "flight_distance_m", "flight_time_s",
                "flight_energy_J", "missions", "ber", "energy_savings_vs_nominal"):
        assert key in s
    assert 0.0 <= s["success_rate"] <= 1.0
    assert s["energy_savings_vs_nominal"] == pytest.approx(1.0)


def test_the_summary_interval_is_wilsons_over_the_missions():
    """2 successes of 2 missions on two maps: the 95 % interval is Wilson's [0.342, 1], not
    the normal approximation's 1 +- 1.4e-06."""
    case = Case(policy="c3f2-berry", device=DeviceSpec(chip="chip2", vdd_rel=0.70), episodes=1)
    row = {"success": 1, "collided": 0, "flight_energy_J": 50.0, "flight_time_s": 7.0,
           "flight_distance_m": 15.0, "ber": 0.01}
    s = summarize(case, [[row], [row]])
    assert (s["success_rate_ci95_low"], s["success_rate_ci95_high"]) == wilson(2, 2)
    assert 0.34 < s["success_rate_ci95_low"] < 0.35 and s["success_rate_ci95_high"] == 1.0
    lost = summarize(case, [[row], [{**row, "success": 0}]])
    assert (lost["success_rate_ci95_low"], lost["success_rate_ci95_high"]) == wilson(1, 2)


def test_cli_writes_rows_and_never_overwrites(tiny_policy, tmp_path, capsys):
    out = tmp_path / "rows.csv"
    args = ["evaluate", "--policy", tiny_policy, "--ber", "0.001", "--maps", "2",
            "--episodes", "2", "--world", EASY_WORLD, "--workers", "1", "--json"]
    assert main([*args, "--out", str(out)]) == 0
    with out.open() as fh:
        assert len(list(csv.DictReader(fh))) == 4
    before = out.read_text()
    assert main([*args, "--out", str(out)]) == 2
    assert out.read_text() == before


def test_mismatched_observation_shape(tmp_path):
    arch = {**TINY_ARCH, "obs": {"depth": [1, 32, 32], "goal": [4]}}
    path = tmp_path / "small.npz"
    save_checkpoint(path, Network(arch).astype(np.float32))
    with pytest.raises(BerryError, match="expects observations"):
        evaluate(Case(policy=str(path), ber=0.0), maps=1)


@pytest.mark.parametrize(("args", "message"), [
    (["--policy", "nothere.npz", "--ber", "0.01"], "policy file not found"),
    (["--policy", "nosuchpolicy", "--ber", "0.01"], "unknown policy"),
    (["--policy", "POLICY", "--ber", "1.5"], "--ber must be in [0, 1]"),
    (["--policy", "POLICY", "--ber", "-0.1"], "--ber must be in [0, 1]"),
    (["--policy", "POLICY", "--chip", "chip2"], "--chip needs --vdd"),
    (["--policy", "POLICY"], "give either"),
    (["--policy", "POLICY", "--chip", "chip2", "--vdd", "0.1"], "outside the profiled range"),
    (["--policy", "POLICY", "--ber", "0.1", "--maps", "0"], "--maps must be >= 1"),
])
def test_bad_input_is_one_line_exit_2(tiny_policy, args, message):
    args = [tiny_policy if a == "POLICY" else a for a in args]
    result = subprocess.run([sys.executable, "-m", "berry_edge.cli", "evaluate", *args],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr


def test_corrupt_policy_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file at all")
    with pytest.raises(BerryError, match="not a readable"):
        evaluate(Case(policy=str(bad), ber=0.0), maps=1)


def test_unsigned_activation_decoding_is_a_no_op_without_activation_faults(tiny_policy):
    base = Case(policy=tiny_policy, ber=0.05, world=EASY_WORLD, episodes=3)
    for case in (base, replace(base, ber=0.0)):
        weights_only = case.with_device(activation_faults=False)
        same, _ = evaluate(weights_only, maps=2, workers=1)
        assert same == evaluate(weights_only.with_device(unsigned_activations=True), maps=2,
                                workers=1)[0]
    signed_rows, _ = evaluate(base, maps=2, workers=1)
    unsigned_rows, _ = evaluate(base.with_device(unsigned_activations=True), maps=2, workers=1)
    assert [r["seed"] for r in signed_rows] == [r["seed"] for r in unsigned_rows]
    assert signed_rows != unsigned_rows  # at 5 % the activation sign bits matter


def test_kept_environments_and_device_fly_the_same_missions(tiny_policy):
    """A worker keeps its environments, its error-free device and the parsed policy from one
    task to the next; the rows are those of tasks started from nothing, case after case."""
    from berry_edge.experiments import evaluate as ev

    base = Case(policy=tiny_policy, world=EASY_WORLD, episodes=3)
    cases = [replace(base, ber=0.02),
             replace(base.with_device(unsigned_activations=True), ber=0.02),
             base.with_device(chip="chip2", vdd_rel=0.70), replace(base, ber=0.0)]
    cold = []
    for case in cases:
        for m in (0, 1):
            ev._kept.__dict__.clear()  # as in a new worker
            cold.append(ev.run_task(case, m))
    warm = [ev.run_task(case, m) for case in cases for m in (0, 1)]
    assert warm == cold
    assert ev.deployed_network(tiny_policy) is ev.deployed_network(tiny_policy)
    assert ev._kept.accelerator[0] is ev.deployed_network(tiny_policy)


def test_kept_environments_follow_the_world_file(tmp_path):
    """A world file edited between tasks gets new environments; an unchanged one, the kept
    ones; one written just now, never kept (its version could still change unseen)."""
    import os
    import shutil
    import time

    from berry_edge.experiments import evaluate as ev

    world = tmp_path / "world.yaml"
    shutil.copy(EASY_WORLD, world)
    old = time.time_ns() - 10**10
    os.utime(world, ns=(old, old))
    case = Case(policy="c3f2", world=str(world), episodes=2)
    first = ev.warm_envs(case, 1.0, 2, C3F2)
    assert all(a is b for a, b in zip(ev.warm_envs(case, 1.0, 2, C3F2), first, strict=True))
    world.write_text(world.read_text() + "\n# edited\n")
    os.utime(world, ns=(old + 1, old + 1))
    edited = ev.warm_envs(case, 1.0, 2, C3F2)
    assert not any(a is b for a, b in zip(edited, first, strict=True))
    c5f4 = ev.warm_envs(case, 1.0, 2, ev.on_board(load_policy("c5f4")))  # another network
    assert not any(a is b for a, b in zip(c5f4, edited, strict=True))
    assert c5f4[0].chain.network == "c5f4"
    world.touch()  # just written
    assert not any(a is b for a, b in zip(ev.warm_envs(case, 1.0, 2, C3F2), c5f4, strict=True))
