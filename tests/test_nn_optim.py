"""Optimizers and gradient clipping against hand-written reference updates."""

from __future__ import annotations

import numpy as np
import pytest

from berry_edge.nn.optim import (
    SGD,
    Adam,
    clip_grad_norm,
    lane_sum,
    lane_sum_reference,
    std,
    sum_squares,
)


def test_adam_matches_reference_formula():
    rng = np.random.default_rng(0)
    p0 = rng.standard_normal((4, 3))
    grads = [rng.standard_normal((4, 3)) for _ in range(3)]
    params = {"w": p0.copy()}
    opt = Adam(lr=0.01, betas=(0.9, 0.99), eps=1e-4)
    m = v = np.zeros_like(p0)
    ref = p0.copy()
    for t, g in enumerate(grads, start=1):
        opt.step(params, {"w": g})
        m = 0.9 * m + 0.1 * g
        v = 0.99 * v + 0.01 * g * g
        mhat, vhat = m / (1 - 0.9**t), v / (1 - 0.99**t)
        ref = ref - 0.01 * mhat / (np.sqrt(vhat) + 1e-4)
        np.testing.assert_allclose(params["w"], ref, rtol=1e-10)


def test_sgd_momentum():
    params = {"w": np.array([1.0, -2.0])}
    opt = SGD(lr=0.1, momentum=0.5)
    opt.step(params, {"w": np.array([1.0, 1.0])})
    opt.step(params, {"w": np.array([1.0, 1.0])})
    np.testing.assert_allclose(params["w"], [1.0 - 0.1 - 0.15, -2.0 - 0.1 - 0.15])


def test_adam_keeps_float32():
    params = {"w": np.ones(5, dtype=np.float32)}
    Adam().step(params, {"w": np.ones(5, dtype=np.float32)})
    assert params["w"].dtype == np.float32


def test_clip_grad_norm():
    grads = {"a": np.array([3.0]), "b": np.array([4.0])}
    assert clip_grad_norm(grads, 1.0) == 5.0
    np.testing.assert_allclose([grads["a"][0], grads["b"][0]], [0.6, 0.8])
    assert clip_grad_norm(grads, 10.0) < 1.0 + 1e-9


def test_fused_adam_kernel_equals_numpy_twin():
    from berry_edge.nn.optim import adam_update_nb, adam_update_reference

    rng = np.random.default_rng(7)
    for size in (1, 17, 100_003):
        p, g, m = (rng.standard_normal(size).astype(np.float32) for _ in range(3))
        v = rng.random(size).astype(np.float32)
        fused, plain = [a.copy() for a in (p, g, m, v)], [a.copy() for a in (p, g, m, v)]
        args = (0.9, 0.999, 2.5e-3, 0.03, 1e-4)
        adam_update_nb(*fused, *args)
        adam_update_reference(*plain, *args)
        for a, b in zip(fused, plain, strict=True):
            assert np.array_equal(a, b)


@pytest.mark.parametrize("seed", range(12))
def test_lane_sums_equal_their_twin_and_numpy_closely(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 200)) if seed % 3 else int(rng.integers(10_000, 50_000))
    x = (rng.standard_normal(n) * 10.0 ** rng.integers(-4, 3) + seed).astype(
        (np.float32, np.float64)[seed % 2])
    center = float(rng.standard_normal())
    for square in (False, True):
        assert lane_sum(x, center, square) == lane_sum_reference(x, center, square)
    assert sum_squares(x) == lane_sum_reference(x, 0.0, True)
    assert sum_squares(x) == pytest.approx(float(np.sum(x.astype(np.float64) ** 2)), rel=1e-12)
    if n:
        assert std(x) == pytest.approx(float(np.std(x.astype(np.float64))), rel=1e-9)


def test_lane_sum_order_is_the_stated_one():
    # lane 0 holds 1e16 and -1e16 (index 0 and 16), lane 1 holds 1.0: folded by halves the
    # 1.0 survives; a plain left-to-right sum would lose it to 1e16 first
    x = np.zeros(32)
    x[0], x[1], x[16] = 1e16, 1.0, -1e16
    assert lane_sum(x) == 1.0
    assert (1e16 + 1.0) - 1e16 != 1.0
