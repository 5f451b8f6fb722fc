"""The Accelerator: memory map, fault semantics of weight/activation reads and write-backs,
bit errors, int8 forward against an integer reference, and the straight-through backward."""

from __future__ import annotations

import numpy as np
import pytest

from berry_edge.accelerator import Accelerator, QuantConfig, unsigned_decode_masks
from berry_edge.accelerator.steps import STEPS, GemmCache, PassContext, ReluCache, fused_stage
from berry_edge.errors import BerryError
from berry_edge.hw import quant
from berry_edge.hw.biterrors import FreshBitErrors, Site
from berry_edge.hw.chip import Chip
from berry_edge.hw.kernels import gemm_int8_reference
from berry_edge.hw.requant import quantize_per_sample
from berry_edge.nn.losses import huber_loss
from berry_edge.nn.network import Network
from berry_edge.nn.optim import Adam

TINY = {"name": "tiny", "input": "depth", "obs": {"depth": [1, 12, 12], "goal": [4]},
        "layers": [{"type": "conv2d", "out": 4, "kernel": 3, "stride": 2, "padding": 1},
                   {"type": "relu"}, {"type": "maxpool2d", "kernel": 2},
                   {"type": "conv2d", "out": 6, "kernel": 2}, {"type": "relu"},
                   {"type": "flatten"}, {"type": "concat", "key": "goal"},
                   {"type": "linear", "out": 16}, {"type": "relu"},
                   {"type": "linear", "out": 5}]}

LATE_CONCAT = {**TINY, "name": "late-concat", "layers": [
    *TINY["layers"][:6], {"type": "linear", "out": 8}, {"type": "relu"},
    {"type": "concat", "key": "goal"}, {"type": "linear", "out": 5}]}
"""The goal concatenated after a linear layer, as SB3's CombinedExtractor does after
NatureCNN's linear features (`experiments.policy_import`)."""


def _obs(batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"depth": rng.random((batch, 1, 12, 12), dtype=np.float32),
            "goal": rng.uniform(-1, 1, (batch, 4)).astype(np.float32)}


@pytest.fixture(scope="module")
def chip() -> Chip:
    return Chip.load("chip1")


def test_memory_map_row_major_with_offset():
    net = Network(TINY, seed=1)
    target = Network(TINY, seed=2)
    acc = Accelerator(weight_offset=100)
    acc.load(net, target)
    addr = 100
    for which, n in (("q", net), ("target", target)):
        for i in (0, 3, 7, 9):
            w = n.layers[i].params["W"]
            assert acc.layout[which][i] == (addr, w.shape)
            raw = acc.weight_sram.read(addr, w.size).view(np.int8)
            np.testing.assert_array_equal(raw, quant.quantize(w).codes.ravel())
            addr += w.size
    assert acc.weight_sram.size == addr


def test_fault_free_forward_matches_integer_reference_and_float_net():
    lin = {"name": "lin", "input": "depth", "obs": {"depth": [1, 12, 12], "goal": [4]},
           "layers": [{"type": "flatten"}, {"type": "linear", "out": 5}]}
    net = Network(lin, seed=3)
    net.layers[1].params["b"][:] = np.arange(5)
    acc = Accelerator()
    acc.load(net)
    obs = _obs(3)
    codes, xs = quantize_per_sample(obs["depth"].reshape(3, -1))
    assert codes.min() >= 0 and codes.max() == 127  # depth in [0, 1]: per-sample max -> 127
    ref = gemm_int8_reference(codes, acc.read_weights("q", 1)).astype(np.float32)
    ref = ref * (xs * np.float32(acc.scales["q"][1]))[:, None] + net.layers[1].params["b"]
    np.testing.assert_array_equal(acc.q_values(obs), ref)
    # and the whole int8 network stays close to the float one
    net = Network(TINY, seed=3)
    acc.load(net)
    q, qf = acc.q_values(obs), net.forward(obs)
    assert np.abs(q - qf).max() < 0.05 * np.abs(qf).max()


def test_same_inputs_same_bits_and_bit_errors_are_seeded():
    net = Network(TINY, seed=4)
    acc = Accelerator()
    acc.load(net)
    obs = _obs(4)
    clean = acc.q_values(obs)
    np.testing.assert_array_equal(clean, acc.q_values(obs))
    p1, _ = acc.forward(obs, errors=FreshBitErrors(0.05, seed=7))
    p2, _ = acc.forward(obs, errors=FreshBitErrors(0.05, seed=7))
    np.testing.assert_array_equal(p1, p2)
    assert not np.array_equal(p1, clean)
    pa, _ = acc.forward(obs, errors=FreshBitErrors(0.05, seed=7, weights=False,
                                                   activations=True))
    assert not np.array_equal(pa, clean)
    np.testing.assert_array_equal(clean, acc.q_values(obs))  # errors never stick


def test_faulty_weight_reads_and_write_back_keep_stuck_bits(chip):
    net = Network(TINY, seed=5)
    acc = Accelerator(chip, vdd=0.60, die=3)
    acc.load(net)
    wsram = acc.weight_sram
    mask = wsram.faulty_mask(0, wsram.size)
    stuck = wsram.stuck_values(0, wsram.size)
    assert mask.any(), "expected faulty cells at 0.60 Vmin"
    for _ in range(2):  # before and after an optimizer step + write-back
        for which in ("q", "target"):
            for i, (addr, _shape) in acc.layout[which].items():
                ideal = quant.quantize(acc.nets[which].layers[i].params["W"]).codes
                expect = (ideal.view(np.uint8).ravel() & ~mask[addr:addr + ideal.size]) | (
                    stuck[addr:addr + ideal.size] & mask[addr:addr + ideal.size])
                np.testing.assert_array_equal(acc.read_weights(which, i).view(np.uint8).ravel(),
                                              expect)
        obs = _obs(2)
        q, cache = acc.forward(obs)
        grads = acc.backward(cache, huber_loss(q, np.zeros_like(q))[1])
        Adam(lr=1e-2).step(net.params(), grads)
        acc.write_back("q")


def test_activation_faults_switch(chip):
    net = Network(TINY, seed=6)
    obs = _obs(3)
    on = Accelerator(chip, vdd=0.60, die=1)
    off = Accelerator(chip, vdd=0.60, die=1, activation_faults=False)
    on.load(net)
    off.load(net)
    assert on.act_sram.faulty_mask(0, on.act_sram.size).any()
    assert not off.act_sram.faulty_mask(0, off.act_sram.size).any()
    np.testing.assert_array_equal(on.read_weights("q", 7), off.read_weights("q", 7))
    assert not np.array_equal(on.q_values(obs), off.q_values(obs))
    # every sample of a batch sees the same faulty activation cells
    same = {"depth": np.repeat(obs["depth"][:1], 3, axis=0),
            "goal": np.repeat(obs["goal"][:1], 3, axis=0)}
    q = on.q_values(same)
    np.testing.assert_array_equal(q[0], q[2])
    np.testing.assert_array_equal(q[:1], on.q_values({k: v[:1] for k, v in same.items()}))


def test_lowering_vdd_adds_faults(chip):
    acc = Accelerator(chip, vdd=0.70)
    acc.load(Network(TINY))
    before = acc.weight_sram.faulty_cells
    acc.vdd = 0.60
    assert acc.weight_sram.faulty_cells > before
    assert acc.act_sram.vdd == 0.60


def test_backward_uses_the_weights_actually_read():
    net = Network(TINY, seed=8)
    acc = Accelerator()
    acc.load(net)
    obs = _obs(3)
    errors = FreshBitErrors(0.1, seed=1)
    q, cache = acc.forward(obs, errors=errors)
    dq = np.random.default_rng(0).standard_normal(q.shape).astype(np.float32)
    grads = acc.backward(cache, dq)
    # last layer: dW = dq^T x_used; the layer before sees dq @ W_used (with the bit errors)
    last, relu, fc1 = cache.layers[-1], cache.layers[-2], cache.layers[-3]
    assert isinstance(last, GemmCache) and last.index == 9
    x_used = last.a_codes.astype(np.float32) * last.a_scale[:, None]
    np.testing.assert_allclose(grads["9.W"], dq.T @ x_used, rtol=1e-5)
    w_used = quant.dequantize(last.w_codes, last.w_scale)
    assert not np.array_equal(last.w_codes, acc.read_weights("q", 9))  # errors were injected
    assert isinstance(relu, ReluCache) and isinstance(fc1, GemmCache) and fc1.index == 7
    dh = (dq @ w_used) * relu.positive
    np.testing.assert_allclose(grads["7.W"], dh.T @ (fc1.a_codes * fc1.a_scale[:, None]),
                               rtol=1e-4, atol=1e-6)
    assert set(grads) == set(net.params())


@pytest.mark.parametrize("arch", [TINY, LATE_CONCAT], ids=["tiny", "late-concat"])
@pytest.mark.parametrize("unsigned", [False, True])
def test_int8_forward_and_backward_close_to_float(arch, unsigned):
    net = Network(arch, seed=9)
    acc = Accelerator(unsigned_activations=unsigned, nonnegative_inputs=("depth",))
    acc.load(net)
    obs = _obs(32)  # a batch of 8 leaves the late concat's 8 ReLU units too few samples
    q, cache = acc.forward(obs)
    assert np.abs(q - net.forward(obs)).max() < 0.05 * np.abs(q).max()
    dq = np.ones_like(q) / q.size
    grads = acc.backward(cache, dq)
    net.forward(obs)
    net.backward(dq)
    for name, g in net.grads().items():
        assert np.linalg.norm(grads[name] - g) <= 0.1 * np.linalg.norm(g) + 1e-6, name


def test_sync_target_and_clipping():
    q, target = Network(TINY, seed=1), Network(TINY, seed=2)
    acc = Accelerator(quant_config=QuantConfig(clip_std=3.0))
    acc.load(q, target)
    obs = _obs(2)
    assert not np.array_equal(acc.q_values(obs, "q"), acc.q_values(obs, "target"))
    acc.sync_target()
    np.testing.assert_array_equal(acc.q_values(obs, "q"), acc.q_values(obs, "target"))
    w = q.layers[7].params["W"]
    assert acc.scales["q"][7] == pytest.approx(min(3.0 * w.std(), np.abs(w).max()) / 127)


def test_unloaded_and_mismatched():
    acc = Accelerator()
    with pytest.raises(RuntimeError):
        acc.forward(_obs(1))
    other = dict(TINY, layers=[*TINY["layers"][:-1], {"type": "linear", "out": 3}])
    with pytest.raises(BerryError):
        acc.load(Network(TINY), Network(other))
    acc.load(Network(TINY))
    with pytest.raises(BerryError):
        acc.forward({"depth": np.zeros((1, 1, 10, 10), np.float32), "goal": np.zeros((1, 4))})


def test_unsigned_decode_masks_follow_the_architecture():
    from berry_edge.nn.policies import c3f2

    net = Network(c3f2(), seed=0)
    masks = unsigned_decode_masks(net, ("depth",))
    assert sorted(masks) == [0, 3, 6, 10, 12]
    for i in (0, 3, 6, 12):  # the depth image, post-ReLU(+pool) features
        assert masks[i].shape == net.shapes[i] and np.all(masks[i] == 0x7F)
    fc1 = masks[10]  # 1024 post-ReLU features, then the signed goal vector
    assert np.all(fc1[:1024] == 0x7F) and np.all(fc1[1024:] == 0xFF)
    assert np.all(unsigned_decode_masks(net)[0] == 0xFF)  # the input not declared >= 0


def _sign_bit_flips(codes: np.ndarray, site: Site) -> np.ndarray:
    """Activation corruptor: bit 7 of the first five codes of every sample flipped."""
    if site.buffer != "activations":
        return codes
    out = codes.copy().reshape(codes.shape[0], -1).view(np.uint8)
    out[:, :5] ^= 0x80
    return out.view(np.int8).reshape(codes.shape)


def test_unsigned_decoding_changes_nothing_fault_free_and_ignores_sign_flips(chip):
    net = Network(TINY, seed=4)
    obs = _obs(6, seed=2)
    signed, unsigned = Accelerator(), Accelerator(unsigned_activations=True,
                                                  nonnegative_inputs=("depth",))
    signed.load(net)
    unsigned.load(net)
    clean = signed.q_values(obs)
    np.testing.assert_array_equal(unsigned.q_values(obs), clean)
    hit = signed.forward(obs, "q", errors=_sign_bit_flips)[0]
    assert not np.array_equal(hit, clean)  # the flips matter on the signed path ...
    np.testing.assert_array_equal(
        unsigned.forward(obs, "q", errors=_sign_bit_flips)[0], clean)  # ... not here
    # a persistent fault map too: no non-negative input code read on the device has bit 7
    signed_faulty = Accelerator(chip, 0.66)
    signed_faulty.load(net)
    assert signed_faulty.forward(obs)[1].layers[0].a_codes.min() < 0
    faulty = Accelerator(chip, 0.66, unsigned_activations=True, nonnegative_inputs=("depth",))
    faulty.load(net)
    _, cache = faulty.forward(obs)
    gemms = {c.index: c for c in cache.layers if isinstance(c, GemmCache)}
    assert sorted(gemms) == [0, 3, 7, 9]
    for i in (0, 3, 9):
        assert gemms[i].a_codes.min() >= 0
    fc1_codes = gemms[7].a_codes
    assert fc1_codes[:, :-4].min() >= 0  # post-ReLU features: bit 7 ignored
    assert fc1_codes[:, -4:].min() < 0  # the signed goal keeps its sign bit


@pytest.mark.parametrize("protection", [
    {}, {"weight_ecc": True}, {"weight_ecc": True, "activation_ecc": True},
    {"write_verify": True, "activation_remap": True}])
@pytest.mark.parametrize("offset", [0, 3, 4])  # TINY: Q ends mid-word at 0 and 3
def test_inference_load_reads_what_a_full_load_reads(protection, offset):
    from berry_edge.hw.protection import Protection

    net = Network(TINY, seed=4)
    obs = _obs(3, seed=2)
    accs = []
    for inference in (False, True):
        acc = Accelerator(Chip.load("chip2"), 0.64, die=1, weight_offset=offset,
                          protection=Protection(**protection))
        acc.load(net, inference=inference)
        accs.append(acc)
    full, deployed = accs
    q_end = offset + sum(full.nets["q"].layers[i].params["W"].size for i in full.gemm_number)
    assert np.array_equal(full.q_values(obs), deployed.q_values(obs))
    assert np.array_equal(full.weight_sram.read(0, q_end), deployed.weight_sram.read(0, q_end))
    assert deployed.act_sram.origin == full.act_sram.origin
    q_only = not protection.get("weight_ecc") or q_end % 8 == 0
    assert set(deployed.nets) == ({"q"} if q_only else {"q", "target"})
    if q_only:
        assert deployed.weight_sram.size == q_end < full.weight_sram.size
        with pytest.raises(RuntimeError, match="not on the device"):
            deployed.q_values(obs, "target")


def test_network_without_seed_is_zero_and_clone_is_independent():
    blank = Network(TINY, seed=None)
    assert all(not v.any() for v in blank.params().values())
    net = Network(TINY, seed=1)
    twin = net.clone()
    assert all(np.array_equal(net.params()[k], v) for k, v in twin.params().items())
    twin.params()["0.W"][...] = 0
    assert net.params()["0.W"].any()


def test_weight_reads_are_kept_only_while_the_sram_is_unchanged(chip):
    acc = Accelerator(chip, 0.66, die=2)
    acc.load(Network(TINY, seed=3))
    first = acc.read_weights("q", 7)
    assert acc.read_weights("q", 7) is first and not first.flags.writeable
    acc.nets["q"].params()["7.W"][...] *= -1
    acc.write_back("q")
    again = acc.read_weights("q", 7)
    assert again is not first and not np.array_equal(again, first)
    addr, shape = acc.layout["q"][7]
    assert np.array_equal(again, acc.weight_sram.read(addr, again.size).view(np.int8)
                          .reshape(shape))
    acc.vdd = 0.64  # more stuck cells: the kept read is stale
    assert acc.read_weights("q", 7) is not again


@pytest.mark.parametrize("errors", [None, FreshBitErrors(0.05, 3, pass_key=2, activations=True)])
def test_fused_output_stages_equal_the_layer_by_layer_pass(chip, errors):
    """`forward_layers` runs a GEMM's ReLU (and a convolution's max-pool) in its output
    stage: the same output, the same caches and the same gradients as each layer's own
    step in turn, on a faulty die with bit errors too."""
    acc = Accelerator(chip, vdd=0.7)
    net = Network(TINY, seed=4)
    acc.load(net)
    obs = _obs(3, seed=5)
    assert [fused_stage(net, i) for i in (0, 3, 7, 9)] == [
        ("relu", "maxpool2d"), ("relu",), ("relu",), ()]
    y, cache = acc.forward(obs, "q", errors)
    ctx = PassContext(acc, "q", net, obs, net.check_obs(obs), errors)
    x, layer_caches = obs["depth"], []
    for i, layer in enumerate(net.layers):
        x, layer_cache = STEPS[layer.kind].forward(ctx, i, layer, x)
        layer_caches.append(layer_cache)
    np.testing.assert_array_equal(y, x)
    assert [type(c) for c in cache.layers] == [type(c) for c in layer_caches]
    for fused, plain in zip(cache.layers, layer_caches, strict=True):
        for name, value in vars(plain).items():
            if name != "channels_last":  # a memory layout, not a value
                np.testing.assert_array_equal(getattr(fused, name), value)
    dq = np.random.default_rng(6).standard_normal(y.shape).astype(np.float32)
    fused_grads = acc.backward(cache, dq)
    cache.layers[:] = layer_caches
    for name, g in acc.backward(cache, dq).items():
        np.testing.assert_array_equal(fused_grads[name], g)
