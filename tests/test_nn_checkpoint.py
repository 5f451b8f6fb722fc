"""Checkpoints round-trip without pickle; corrupt or mismatched files are clear errors;
the named policies have the paper's sizes; `berry-edge policy show` reports them."""

from __future__ import annotations

import json
import os
import time
from fractions import Fraction

import numpy as np
import pytest

from berry_edge.cli import main
from berry_edge.errors import BerryError
from berry_edge.nn.checkpoint import load_checkpoint, save_checkpoint
from berry_edge.nn.network import Network
from berry_edge.nn.policies import c3f2, c5f4

TINY = {"name": "tiny", "input": "depth", "obs": {"depth": [1, 8, 8], "goal": [4]},
        "layers": [{"type": "conv2d", "out": 2, "kernel": 3}, {"type": "relu"},
                   {"type": "flatten"}, {"type": "concat", "key": "goal"},
                   {"type": "linear", "out": 25}]}


def _conv(out: int, channels: int, kernel: int) -> int:
    return out * channels * kernel * kernel + out


def _linear(out: int, features: int) -> int:
    return out * features + out


# By hand from nn/policies.py, on the 1 x 48 x 48 depth image: conv 5x5/2 -> 22 x 22 x 16,
# pool -> 11 x 11, (C5F4: conv 3x3 pad 1 -> 11 x 11 x 32), conv 3x3 -> 9 x 9 x 32,
# pool -> 4 x 4, conv 3x3 pad 1 -> 4 x 4 x 64 (C5F4: twice), flatten 1024 + goal 4 = 1028.
C3F2_PARAMS = (_conv(16, 1, 5) + _conv(32, 16, 3) + _conv(64, 32, 3)
               + _linear(1024, 1028) + _linear(25, 1024))
C5F4_PARAMS = (_conv(16, 1, 5) + _conv(32, 16, 3) + _conv(32, 32, 3) + _conv(64, 32, 3)
               + _conv(64, 64, 3) + _linear(1024, 1028) + _linear(1024, 1024)
               + _linear(64, 1024) + _linear(25, 64))


def test_policy_sizes():
    small, big = Network(c3f2()), Network(c5f4())
    assert 1.0e6 <= small.n_params() <= 1.4e6
    assert (small.n_params(), big.n_params()) == (C3F2_PARAMS, C5F4_PARAMS) == (1_102_873,
                                                                                2_240_249)
    # 2.031x (the paper: about 1.98x)
    assert Fraction(big.n_params(), small.n_params()) == Fraction(2_240_249, 1_102_873)
    assert round(big.n_params() / small.n_params(), 3) == 2.031
    assert small.n_outputs == big.n_outputs == 25
    convs = [sum(layer.kind == k for layer in n.layers) for n in (small, big)
             for k in ("conv2d", "linear")]
    assert convs == [3, 2, 5, 4]


def test_roundtrip(tmp_path):
    net = Network(TINY, seed=11)
    path = save_checkpoint(tmp_path / "p.npz", net, quant={"clip_std": 3.0},
                           train_config={"lr": 1e-4})
    ck = load_checkpoint(path)
    assert ck.network.arch == net.arch
    assert ck.quant == {"clip_std": 3.0} and ck.train_config == {"lr": 1e-4}
    assert len(ck.git_commit) > 0
    for k, v in net.params().items():
        np.testing.assert_array_equal(ck.network.params()[k], v)
    with np.load(path, allow_pickle=False) as data:
        assert "param/4.W" in data.files
    assert ck.network.weight_scales is None, "a policy without scales quantizes its own"


def test_weight_scales_roundtrip_and_survive_a_copy(tmp_path):
    scales = {0: 0.0123456789, 4: 3.3e-4}
    path = save_checkpoint(tmp_path / "p.npz", Network(TINY, seed=1), weight_scales=scales)
    net = load_checkpoint(path).network
    assert net.weight_scales == scales  # float64 rows: every bit of the scale kept
    assert net.clone().weight_scales == scales
    assert net.clone().weight_scales is not net.weight_scales


def test_weight_scales_are_checked_on_save(tmp_path):
    with pytest.raises(BerryError, match="weight_scales"):
        save_checkpoint(tmp_path / "p.npz", Network(TINY), weight_scales={0: 0.1, 3: 0.1})
    assert not (tmp_path / "p.npz").exists()


def test_a_network_forgets_its_file_scales_once_the_device_requantizes_it(tmp_path):
    """Loaded from a learned policy, a network's codes keep the file's scales; once the
    device re-quantizes its masters (an update's write-back), a later load or save of that
    network uses the masters' own scales, not the file's."""
    from berry_edge.accelerator import Accelerator

    net = Network(TINY, seed=4).astype(np.float32)
    given = {i: 0.5 for i in net.gemm_layers()}
    loaded = load_checkpoint(save_checkpoint(tmp_path / "p.npz", net,
                                             weight_scales=given)).network
    acc = Accelerator()
    acc.load(loaded)
    assert acc.scales["q"] == given == loaded.weight_scales
    acc.write_back("q")  # as after an update
    assert loaded.weight_scales is None and acc.scales["q"] != given
    again = Accelerator()
    again.load(loaded, inference=True)
    assert again.scales["q"] == acc.scales["q"]
    saved = save_checkpoint(tmp_path / "q.npz", loaded)
    assert load_checkpoint(saved).network.weight_scales is None


def _rewrite(path, **changes):
    with np.load(path, allow_pickle=False) as data:
        contents = {k: data[k] for k in data.files}
    contents.update(changes)
    for k in [k for k, v in changes.items() if v is None]:
        del contents[k]
    np.savez(path, **contents)


@pytest.mark.parametrize("change,message", [
    ({"param/4.W": np.zeros((25, 3), np.float32)}, "shape"),
    ({"format": np.array("something-else")}, "format"),
    ({"arch": np.array("{not json")}, "corrupt"),
    ({"obs_shape": np.array(json.dumps({"depth": [1, 9, 9], "goal": [4]}))}, "observation"),
    ({"git_commit": None}, "missing"),
    ({"param/0.b": np.full(2, np.nan, np.float32)}, "NaN"),
    ({"weight_scales": np.array([[0.0, 0.1]])}, "weight_scales"),
    ({"weight_scales": np.array([[0.0, 0.1], [3.0, 0.1]])}, "weight_scales"),
    ({"weight_scales": np.array([[0.0, 0.1], [4.0, -0.1]])}, "weight_scales"),
    ({"weight_scales": np.array([[0.0, 0.1], [4.0, np.inf]])}, "weight_scales"),
])
def test_mismatched_files(tmp_path, change, message):
    path = save_checkpoint(tmp_path / "p.npz", Network(TINY))
    _rewrite(path, **change)
    with pytest.raises(BerryError, match=message):
        load_checkpoint(path)


def test_corrupt_and_missing(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"this is not a zip file")
    with pytest.raises(BerryError, match="readable"):
        load_checkpoint(bad)
    with pytest.raises(BerryError, match="not found"):
        load_checkpoint(tmp_path / "none.npz")


def test_policy_show_cli(tmp_path, capsys):
    assert main(["policy", "show", "c3f2", "--json", "--vdd", "0.70"]) == 0
    row = json.loads(capsys.readouterr().out)
    for key in ("policy", "params", "int8_bytes", "macs", "cycles", "energy_per_inference_J",
                "energy_per_inference_nominal_J", "latency_s"):
        assert key in row
    assert row["energy_per_inference_J"] == pytest.approx(
        0.49**2 * row["energy_per_inference_nominal_J"])  # 0.70 Vmin = 0.49 V
    path = save_checkpoint(tmp_path / "t.npz", Network(TINY))
    assert main(["policy", "show", str(path), "--chip", "chip2", "--vdd", "nominal"]) == 0
    assert "tiny" in capsys.readouterr().out
    assert main(["policy", "show", "nope"]) == 2
    assert "unknown policy" in capsys.readouterr().err
    assert main(["policy", "show", str(tmp_path / "x.npz")]) == 2


def test_the_shared_policy_is_read_only(tmp_path):
    from berry_edge.nn.summary import load_policy

    path = save_checkpoint(tmp_path / "p.npz", Network(TINY, seed=2))
    os.utime(path, ns=(time.time_ns() - 10**10,) * 2)  # settled: the cache keeps it
    shared = load_policy(str(path), copy=False)
    assert load_policy(str(path), copy=False) is shared
    with pytest.raises(ValueError, match="read-only"):
        shared.params()["0.W"][0] = 1.0
    mine = load_policy(str(path))
    mine.params()["0.W"][0] = 1.0  # a copy is the caller's
    assert not np.array_equal(mine.params()["0.W"], shared.params()["0.W"])


def test_load_policy_hands_out_independent_copies_and_sees_a_new_file(tmp_path):
    from berry_edge.nn.checkpoint import save_checkpoint
    from berry_edge.nn.network import Network
    from berry_edge.nn.policies import ARCHITECTURES
    from berry_edge.nn.summary import load_policy

    path = tmp_path / "p.npz"
    save_checkpoint(path, Network(ARCHITECTURES["c3f2"](), seed=1))
    first = load_policy(path)
    first.params()["0.W"][...] = 0
    second = load_policy(path)
    assert second.params()["0.W"].any()
    save_checkpoint(path, Network(ARCHITECTURES["c3f2"](), seed=2))
    third = load_policy(path)
    assert not np.array_equal(third.params()["0.W"], second.params()["0.W"])


def test_what_the_outputs_are_is_kept_and_checked(tmp_path):
    """An imported actor's logits stay marked as such through a save and a load (learn
    refuses them), a network without the field has Q-values, and an unknown kind is refused."""
    assert Network(TINY).outputs == "q_values"
    path = save_checkpoint(tmp_path / "actor.npz", Network({**TINY, "outputs": "logits"}))
    assert load_checkpoint(path).network.outputs == "logits"
    assert load_checkpoint(path).network.clone().outputs == "logits"
    with pytest.raises(BerryError, match="'outputs' must be one of q_values, logits"):
        Network({**TINY, "outputs": "values"})
