"""Every layer, the losses and whole networks against float64 central finite differences."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from berry_edge.nn import functional as F
from berry_edge.nn.layers import Concat, Conv2d, Flatten, Linear, MaxPool2d, ReLU
from berry_edge.nn.losses import huber_loss, mse_loss
from berry_edge.nn.network import Network

EPS = 1e-6


def _numeric(f, x: np.ndarray, idx: tuple) -> float:
    old = x[idx]
    x[idx] = old + EPS
    up = f()
    x[idx] = old - EPS
    down = f()
    x[idx] = old
    return (up - down) / (2 * EPS)


def _sample(rng: np.random.Generator, shape: tuple, n: int = 6) -> list[tuple]:
    return [tuple(int(rng.integers(0, d)) for d in shape) for _ in range(n)]


def _check_layer(layer, x: np.ndarray, rng: np.random.Generator, **kw) -> None:
    """Analytic d(sum(g * layer(x)))/d(x, params) vs finite differences at sampled entries."""
    layer.astype(np.float64)
    g = rng.standard_normal(layer.forward(x, **kw).shape)

    def loss() -> float:
        return float(np.sum(g * layer.forward(x, **kw)))

    layer.forward(x, **kw)
    dx = layer.backward(g)
    grads = {k: v.copy() for k, v in layer.grads.items()}
    for idx in _sample(rng, x.shape):
        np.testing.assert_allclose(dx[idx], _numeric(loss, x, idx), rtol=1e-5, atol=1e-7)
    for key, p in layer.params.items():
        for idx in _sample(rng, p.shape):
            np.testing.assert_allclose(grads[key][idx], _numeric(loss, p, idx),
                                       rtol=1e-5, atol=1e-7)


@settings(max_examples=25, deadline=None)
@given(batch=st.integers(1, 3), cin=st.integers(1, 3), cout=st.integers(1, 4),
       size=st.integers(5, 10), kernel=st.integers(1, 4), stride=st.integers(1, 3),
       padding=st.integers(0, 2), seed=st.integers(0, 2**31))
def test_conv2d(batch, cin, cout, size, kernel, stride, padding, seed):
    rng = np.random.default_rng(seed)
    layer = Conv2d(cin, cout, kernel, stride, padding, rng)
    layer.params["b"] = rng.standard_normal(cout)
    x = rng.standard_normal((batch, cin, size, size + 1))
    _check_layer(layer, x, rng)


def test_conv2d_matches_direct_convolution():
    rng = np.random.default_rng(3)
    layer = Conv2d(2, 3, 3, stride=2, padding=1, rng=rng).astype(np.float64)
    x = rng.standard_normal((2, 2, 7, 6))
    w, b = layer.params["W"], layer.params["b"]
    xp = np.pad(x, ((0, 0), (0, 0), (1, 1), (1, 1)))
    y = layer.forward(x)
    for oh in range(y.shape[2]):
        for ow in range(y.shape[3]):
            win = xp[:, :, 2 * oh:2 * oh + 3, 2 * ow:2 * ow + 3]
            np.testing.assert_allclose(y[:, :, oh, ow],
                                       np.einsum("bcrs,ocrs->bo", win, w) + b, rtol=1e-12)


@settings(max_examples=20, deadline=None)
@given(batch=st.integers(1, 4), nin=st.integers(1, 20), nout=st.integers(1, 20),
       seed=st.integers(0, 2**31))
def test_linear(batch, nin, nout, seed):
    rng = np.random.default_rng(seed)
    layer = Linear(nin, nout, rng)
    layer.params["b"] = rng.standard_normal(nout)
    _check_layer(layer, rng.standard_normal((batch, nin)), rng)


@settings(max_examples=20, deadline=None)
@given(shape=st.tuples(st.integers(1, 3), st.integers(1, 3), st.integers(2, 9),
                       st.integers(2, 9)), kernel=st.integers(1, 3), seed=st.integers(0, 2**31))
def test_relu_maxpool_flatten(shape, kernel, seed):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(shape)
    _check_layer(ReLU(), x, rng)
    _check_layer(Flatten(), x, rng)
    if shape[2] >= kernel and shape[3] >= kernel:
        _check_layer(MaxPool2d(kernel), x, rng)


def test_maxpool_drops_remainder_and_picks_max():
    x = np.arange(2 * 5 * 5, dtype=np.float64).reshape(1, 2, 5, 5)
    y, _ = F.maxpool_forward(x, 2)
    assert y.shape == (1, 2, 2, 2)
    assert y[0, 0].tolist() == [[6, 8], [16, 18]]


def test_concat_passes_features_gradient():
    rng = np.random.default_rng(1)
    extra = rng.standard_normal((3, 4))
    _check_layer(Concat("goal", 4), rng.standard_normal((3, 5)), rng, extra=extra)


@settings(max_examples=20, deadline=None)
@given(shape=st.tuples(st.integers(1, 5), st.integers(1, 6)), scale=st.floats(0.1, 5.0),
       seed=st.integers(0, 2**31))
def test_losses(shape, scale, seed):
    rng = np.random.default_rng(seed)
    pred, target = scale * rng.standard_normal(shape), scale * rng.standard_normal(shape)
    for fn in (huber_loss, mse_loss):
        _, grad = fn(pred, target)
        for idx in _sample(rng, shape, 4):
            num = _numeric(lambda fn=fn: fn(pred, target)[0], pred, idx)
            np.testing.assert_allclose(grad[idx], num, rtol=1e-5, atol=1e-8)


def _random_arch(rng: np.random.Generator) -> dict:
    """Random convolutions over the 11 x 10 input that leave the 2 x 2 max-pool at least
    2 x 2 (a conv that would shrink it below falls back to stride 1, 'same' padding)."""
    layers, size = [], 10
    for _ in range(int(rng.integers(1, 3))):
        kernel, stride, padding = (int(rng.integers(1, 4)), int(rng.integers(1, 3)),
                                   int(rng.integers(0, 2)))
        if (size + 2 * padding - kernel) // stride + 1 < 2:
            stride, padding = 1, kernel // 2
        size = (size + 2 * padding - kernel) // stride + 1
        layers += [{"type": "conv2d", "out": int(rng.integers(1, 4)), "kernel": kernel,
                    "stride": stride, "padding": padding}, {"type": "relu"}]
    layers += [{"type": "maxpool2d", "kernel": 2}, {"type": "flatten"},
               {"type": "concat", "key": "goal"}, {"type": "linear", "out": 7},
               {"type": "relu"}, {"type": "linear", "out": 5}]
    return {"name": "rand", "input": "depth", "obs": {"depth": [2, 11, 10], "goal": [3]},
            "layers": layers}


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_whole_network(seed):
    rng = np.random.default_rng(seed)
    net = Network(_random_arch(rng), seed=seed).astype(np.float64)
    for p in net.params().values():
        p += 0.1 * rng.standard_normal(p.shape)
    obs = {"depth": rng.standard_normal((2, 2, 11, 10)), "goal": rng.standard_normal((2, 3))}
    target = rng.standard_normal((2, 5))

    def loss() -> float:
        return huber_loss(net.forward(obs), target)[0]

    _, dq = huber_loss(net.forward(obs), target)
    net.backward(dq)
    grads = {k: v.copy() for k, v in net.grads().items()}
    for name, p in net.params().items():
        for idx in _sample(rng, p.shape, 3):
            np.testing.assert_allclose(grads[name][idx], _numeric(loss, p, idx),
                                       rtol=1e-5, atol=1e-8)
