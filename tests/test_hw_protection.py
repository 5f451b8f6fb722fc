"""Protection on the accelerator: ECC on the weight and activation SRAM, write-verify of the
weight writes, and what each costs in the energy model."""

from __future__ import annotations

import numpy as np
import pytest

from berry_edge.accelerator import Accelerator
from berry_edge.hw import quant
from berry_edge.hw.chip import Chip
from berry_edge.hw.protection import NO_PROTECTION, Protection
from berry_edge.nn.network import Network
from berry_edge.nn.policies import c3f2

ARCH = {"name": "small", "input": "depth", "obs": {"depth": [1, 12, 12], "goal": [4]},
        "layers": [{"type": "conv2d", "out": 8, "kernel": 3, "stride": 2, "padding": 1},
                   {"type": "relu"}, {"type": "flatten"}, {"type": "concat", "key": "goal"},
                   {"type": "linear", "out": 256}, {"type": "relu"},
                   {"type": "linear", "out": 25}]}


def _weight_errors(acc: Accelerator, net: Network) -> tuple[int, int]:
    """(bytes that differ from the clean codes, sum of |code error|) over all layers."""
    wrong = total = 0
    for i in acc.layout["q"]:
        clean = quant.quantize(net.layers[i].params["W"]).codes.astype(int)
        held = acc.read_weights("q", i).astype(int)
        wrong += int(np.count_nonzero(held != clean))
        total += int(np.abs(held - clean).sum())
    return wrong, total


@pytest.fixture(scope="module")
def chip():
    return Chip.load("chip1")


def test_weight_ecc_and_write_verify_cut_the_weight_errors(chip):
    net = Network(ARCH, seed=3)
    found = {}
    for name, prot in {"none": NO_PROTECTION, "ecc": Protection(weight_ecc=True),
                       "verify": Protection(write_verify=True)}.items():
        acc = Accelerator(chip, 0.7327, die=1, protection=prot)  # BER 0.4 %: 0.8 % faulty
        acc.load(net)
        found[name] = _weight_errors(acc, net)
        if name == "verify":
            stats = acc.write_verify_stats
            assert stats.stuck_bits_found > 0 and stats.extra_writes > 0
    assert found["none"][0] > 100
    # at 0.8 % faulty cells about 0.4 % of the stored bits are wrong: 3.2 % of plain bytes,
    # but a 72-bit word has two or more wrong bits with probability ~3.5 % (binomial), so
    # ECC leaves about a quarter of the wrong bytes
    assert found["ecc"][0] < 0.35 * found["none"][0]
    # nearest holdable codes: a stuck high bit costs little on a small code, but this
    # untrained net's codes are uniform over [-127, 127], where a stuck sign bit stays costly
    assert found["verify"][1] < 0.5 * found["none"][1]


def test_activation_ecc_buffer_follows_the_weight_cells(chip):
    net = Network(ARCH, seed=4)
    acc = Accelerator(chip, 0.72, protection=Protection(weight_ecc=True, activation_ecc=True))
    acc.load(net)
    assert acc.act_sram.ecc and acc.act_sram.origin == acc.weight_sram.cell_bytes
    assert acc.weight_sram.cell_bytes == 9 * -(-acc.weight_sram.size // 8)
    rng = np.random.default_rng(0)
    obs = {"depth": rng.random((3, 1, 12, 12), dtype=np.float32),
           "goal": rng.uniform(-1, 1, (3, 4)).astype(np.float32)}
    clean = Accelerator()
    clean.load(net)
    plain = Accelerator(chip, 0.72)
    plain.load(net)
    err = np.abs(acc.q_values(obs) - clean.q_values(obs)).max()
    assert err < np.abs(plain.q_values(obs) - clean.q_values(obs)).max()


def test_fault_free_protection_changes_nothing():
    net = Network(ARCH, seed=5)
    rng = np.random.default_rng(1)
    obs = {"depth": rng.random((2, 1, 12, 12), dtype=np.float32),
           "goal": rng.uniform(-1, 1, (2, 4)).astype(np.float32)}
    ref = Accelerator()
    ref.load(net)
    for prot in (Protection(weight_ecc=True, activation_ecc=True), Protection(write_verify=True)):
        acc = Accelerator(protection=prot)
        acc.load(net)
        np.testing.assert_array_equal(acc.q_values(obs), ref.q_values(obs))


def test_protection_rules_and_energy_overhead():
    with pytest.raises(ValueError):
        Protection(weight_ecc=True, write_verify=True)
    with pytest.raises(ValueError):
        Protection(uncorrectable="guess")
    cost = Network(c3f2()).gemm_shapes(1)
    from berry_edge.hw.systolic import network_cost

    net_cost = network_cost(cost)
    base = net_cost.energy_j(1.0)
    assert NO_PROTECTION.energy_overhead_j(net_cost) == 0.0
    assert Protection(write_verify=True).energy_overhead_j(net_cost) == 0.0
    w = Protection(weight_ecc=True).energy_overhead_j(net_cost)
    wa = Protection(weight_ecc=True, activation_ecc=True).energy_overhead_j(net_cost)
    assert 0 < w < wa < 0.5 * base


def test_march_test_finds_every_stuck_cell(chip):
    from berry_edge.hw.sram import SRAM

    sram = SRAM(5000, chip, vdd=0.70, die=2)
    mask, values = sram.march_test(0, 5000)
    np.testing.assert_array_equal(mask, sram.faulty_mask(0, 5000))
    np.testing.assert_array_equal(values, sram.stuck_values(0, 5000))


def test_activation_remap_stores_the_nearest_holdable_codes(chip):
    from berry_edge.hw.writeverify import nearest_codes

    net = Network(ARCH, seed=6)
    acc = Accelerator(chip, 0.70, die=2, protection=Protection(activation_remap=True))
    acc.load(net)
    plain = Accelerator(chip, 0.70, die=2)
    plain.load(net)
    codes = np.random.default_rng(3).integers(-60, 60, (4, 144)).astype(np.int8)
    got = acc.through_activation_sram(codes)
    mask, stuck = acc.act_sram.faulty_mask(0, 144), acc.act_sram.stuck_values(0, 144)
    want = nearest_codes(codes.reshape(-1), np.tile(mask, 4), np.tile(stuck, 4)).reshape(4, 144)
    np.testing.assert_array_equal(got, want)  # the remapped codes survive the buffer
    err = np.abs(got.astype(int) - codes).sum()
    assert err < 0.5 * np.abs(plain.through_activation_sram(codes).astype(int) - codes).sum()
    # where the unsigned decoder ignores bit 7, the decoded value is the nearest among 0..127
    # the other cells allow, whatever bit 7's cell holds
    ignore7 = np.full(144, 0x7F, np.uint8)
    nonneg = np.abs(codes)
    decoded = acc.through_activation_sram(nonneg, ignore7).view(np.uint8) & 0x7F
    m7, s7 = np.tile((mask & 0x7F) | 0x80, 4), np.tile(stuck & 0x7F, 4)
    best = nearest_codes(nonneg.reshape(-1), m7, s7).reshape(4, 144)
    assert best.min() >= 0
    np.testing.assert_array_equal(decoded, best.view(np.uint8))
    plain_decoded = plain.through_activation_sram(nonneg).view(np.uint8) & 0x7F
    assert np.abs(decoded.astype(int) - nonneg).sum() < 0.5 * np.abs(
        plain_decoded.astype(int) - nonneg).sum()
    with pytest.raises(ValueError):
        Protection(activation_remap=True, activation_ecc=True)
