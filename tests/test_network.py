"""The numpy network: the grid blend, exact gradients, and the blend-of-outputs identity."""

import math

import numpy as np
import pytest

from swordblock_addon.core.model import network
from swordblock_addon.core.model.network import (
    Network,
    blend_sets,
    catmull_rom,
    grid_blend,
    levels_of,
    segments,
)


def _net(arch, dtype=np.float64, **kw):
    rng = np.random.default_rng(3)
    din, dout = 7, 5
    net = Network(arch, din, dout, hidden=kw.pop("hidden", 6), sets=kw.pop("sets", 8),
                  levels=kw.pop("levels", 2),
                  x_mean=rng.normal(size=din), x_std=rng.uniform(0.5, 2, din),
                  y_mean=rng.normal(size=dout), y_std=rng.uniform(0.5, 2, dout), dtype=dtype)
    # Distinct sets (they start equal) so that the blend matters.
    for W, b in (net.sets(l) for l in range(3)):
        W[...] = rng.normal(scale=0.5, size=W.shape)
        b[...] = rng.normal(scale=0.5, size=b.shape)
    net.sync()
    return net


def test_catmull_rom_hand_values():
    # t = 0: exactly the set k; t = 1: exactly the set k+1; t = 1/2: (-1, 9, 9, -1) / 16.
    np.testing.assert_allclose(catmull_rom(np.array(0.0)), [0, 1, 0, 0])
    np.testing.assert_allclose(catmull_rom(np.array(1.0)), [0, 0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(catmull_rom(np.array(0.5)), np.array([-1, 9, 9, -1]) / 16)


def test_thrust_levels_hand_values():
    # 2 levels: (1 - s, s); 3 levels at s = 0.75: halfway between levels 1 and 2; clamped
    # outside [0, 1]; 1 level: always 1.
    np.testing.assert_allclose(levels_of([0.0, 0.25, 1.0, -3.0, 7.0], 2),
                               [[1, 0], [0.75, 0.25], [0, 1], [1, 0], [0, 1]])
    np.testing.assert_allclose(levels_of([0.75], 3), [[0, 0.5, 0.5]])
    np.testing.assert_allclose(levels_of([0.3, 0.9], 1), [[1], [1]])


def test_grid_coefficients_are_the_products():
    # direction 2 pi (3.5 / 8) with K = 8: segment 3, u = 1/2 -> (-1, 9, 9, -1) / 16 on sets
    # 2..5; thrust 0.25 -> (0.75, 0.25): each set (j, t) gets their product, j T + t.
    seg, c = grid_blend([2 * math.pi * 3.5 / 8], [0.25], 8, 2)
    assert seg[0] == 3
    cr = np.array([-1, 9, 9, -1]) / 16
    np.testing.assert_allclose(c[0], np.outer(cr, [0.75, 0.25]).ravel(), atol=1e-6)
    assert c[0].sum() == pytest.approx(1.0)


def test_blend_equals_control_set_at_its_grid_point():
    rng = np.random.default_rng(0)
    sets = rng.normal(size=(8, 2, 3, 2))
    for k in range(8):
        for t, s in enumerate((0.0, 1.0)):
            np.testing.assert_allclose(blend_sets(sets, 2 * math.pi * k / 8, s), sets[k, t],
                                       atol=1e-5)
    # halfway along the thrust: the mean of the two levels' sets
    np.testing.assert_allclose(blend_sets(sets, 2 * math.pi * 3 / 8, 0.5),
                               sets[3].mean(axis=0), atol=1e-5)


def test_blend_continuous_across_the_seam():
    rng = np.random.default_rng(1)
    sets = rng.normal(size=(8, 2, 4)).astype(np.float32)
    eps = 1e-4
    for s in (0.0, 0.4):
        below = blend_sets(sets, 2 * math.pi - eps, s)
        above = blend_sets(sets, eps, s)
        at = blend_sets(sets, 0.0, s)
        np.testing.assert_allclose(below, at, atol=1e-3)
        np.testing.assert_allclose(above, at, atol=1e-3)
    # Any real angle wraps: -theta and theta + 4 pi are the same directions.
    np.testing.assert_allclose(blend_sets(sets, -1.0, 0.3),
                               blend_sets(sets, 2 * math.pi - 1.0, 0.3), atol=1e-5)
    np.testing.assert_allclose(blend_sets(sets, 1.0 + 4 * math.pi, 0.3),
                               blend_sets(sets, 1.0, 0.3), atol=1e-4)


def test_segments_wrap_large_and_negative():
    seg, c = segments(np.array([0.0, -1e-7, 2 * math.pi, 13 * math.pi + 0.1, -7.0]), 8)
    assert seg.min() >= 0 and seg.max() < 8
    np.testing.assert_allclose(c.sum(axis=1), 1.0, atol=1e-6)


def test_forward_is_the_blended_weight_network():
    """Blending layer outputs (the network) equals a plain MLP with blended matrices."""
    net = _net("direction")
    rng = np.random.default_rng(5)
    x = rng.normal(size=(9, net.in_dim))
    d = rng.uniform(-10, 10, 9)
    s = rng.uniform(-0.2, 1.2, 9)
    y = net.predict(x, d, s)
    K, T = net.K, net.T
    for i in range(9):
        h = (x[i] - net.x_mean) / net.x_std
        for l in range(3):
            W, b = net.sets(l)
            h = (h @ blend_sets(W.reshape(K, T, *W.shape[1:]), d[i], s[i])
                 + blend_sets(b.reshape(K, T, -1), d[i], s[i]))
            if l < 2:
                h = np.where(h > 0, h, np.expm1(h))
        np.testing.assert_allclose(y[i], h * net.y_std + net.y_mean, rtol=1e-5, atol=1e-5)


def test_mlp_matches_the_parameter_budget():
    d = Network("direction", 315, 297)
    m = Network("mlp", 315, 297)
    assert abs(m.num_parameters() - d.num_parameters()) / d.num_parameters() < 0.002
    assert m.hidden == network.mlp_hidden_for(315, 297)


@pytest.mark.parametrize("arch,sets,levels", [("direction", 8, 2), ("direction", 4, 2),
                                              ("direction", 4, 3), ("direction", 8, 1),
                                              ("mlp", 1, 1)])
def test_gradients_match_finite_differences(arch, sets, levels):
    net = _net(arch, sets=sets, levels=levels)
    rng = np.random.default_rng(7)
    N = 11
    d = rng.uniform(0, 2 * math.pi, N)
    d[:3] = [0.0, 2 * math.pi - 1e-3, 2 * math.pi * 3 / 8]
    s = rng.uniform(0, 1, N)
    s[:4] = [0.0, 1.0, 0.5, 1.0]   # on the levels and between them
    xn = net.normalise(rng.normal(size=(N, net.in_dim)), d, s)
    target = rng.normal(size=(N, net.out_dim))
    seg, coef = net.blend_of(d, s)
    order = np.argsort(seg, kind="stable")
    xn, seg, coef, target = xn[order], seg[order], coef[order], target[order]

    def loss():
        y = net.forward(xn, seg, coef)
        return 0.5 * np.sum((y - target) ** 2)

    y = net.forward(xn, seg, coef, keep=True)
    net.backward(y - target)
    eps = 1e-6
    for p, g in net.parameters():
        flat, gflat = p.reshape(-1), g.reshape(-1)
        for i in rng.choice(flat.size, size=min(25, flat.size), replace=False):
            old = flat[i]
            flat[i] = old + eps
            net.sync()
            up = loss()
            flat[i] = old - eps
            net.sync()
            down = loss()
            flat[i] = old
            net.sync()
            numeric = (up - down) / (2 * eps)
            assert gflat[i] == pytest.approx(numeric, rel=1e-5, abs=1e-7)


def test_dropout_gradients_use_the_same_mask():
    net = _net("direction")
    rng = np.random.default_rng(2)
    N = 6
    d = np.sort(rng.uniform(0, 2 * math.pi, N))
    s = rng.uniform(0, 1, N)
    xn = net.normalise(rng.normal(size=(N, net.in_dim)), d, s)
    seg, coef = net.blend_of(d, s)
    order = np.argsort(seg, kind="stable")
    xn, seg, coef = xn[order], seg[order], coef[order]
    y = net.forward(xn, seg, coef, dropout=0.3, rng=np.random.default_rng(9), keep=True)
    net.backward(np.ones_like(y))
    W0, dW0 = net.parameters()[0]
    i = np.unravel_index(np.argmax(np.abs(dW0)), dW0.shape)
    old = W0[i]
    W0[i] = old + 1e-6
    net.sync()
    up = net.forward(xn, seg, coef, dropout=0.3, rng=np.random.default_rng(9)).sum()
    W0[i] = old - 1e-6
    net.sync()
    down = net.forward(xn, seg, coef, dropout=0.3, rng=np.random.default_rng(9)).sum()
    assert dW0[i] == pytest.approx((up - down) / 2e-6, rel=1e-5)
