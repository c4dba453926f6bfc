"""The live predictors of core/cached.py against the exact ONNX model and a float64 reference
written here (no bpy)."""

import math

import numpy as np
import pytest
from test_controller import rig_take
from test_onnx import random_net

from swordblock_addon.core import features
from swordblock_addon.core.cached import CachedBlend, ExactBlend, max_relative_deviation
from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.model import Model
from swordblock_addon.core.network import blend_sets
from swordblock_addon.core.onnx_export import export_onnx

TWO_PI = 2 * math.pi


@pytest.fixture(scope="module")
def layout():
    return features.Layout.for_take(rig_take())


@pytest.fixture(scope="module")
def direction_model(layout, tmp_path_factory):
    net = random_net("direction", layout, hidden=48)
    path = tmp_path_factory.mktemp("cached") / "direction.onnx"
    export_onnx(net, layout, path)
    return net, Model.load(path)


def _inputs(net, rng, n):
    x = (rng.normal(size=(n, net.in_dim)) * net.x_std + net.x_mean).astype(np.float32)
    seam = np.array([0.0, 1e-7, -1e-7, TWO_PI, np.nextafter(np.float32(TWO_PI), 0),
                     TWO_PI - 1e-4, -TWO_PI, 3 * TWO_PI + 0.1], np.float32)
    d = np.concatenate([seam, rng.uniform(-TWO_PI, 2 * TWO_PI, n - len(seam))]).astype(np.float32)
    return x, d


def _reference(net, x, direction, bins):
    """Float64: blend the sets at the two neighbouring edges (network.blend_sets, the spline
    by definition), interpolate the layers' outputs linearly between them."""
    out = []
    for xi, di in zip(np.asarray(x, np.float64), direction):
        u = (float(di) % TWO_PI) * bins / TWO_PI
        i = math.floor(u)
        s = u - i
        h = (xi - net.x_mean) / net.x_std
        for l in range(3):
            W, b = net.sets(l)
            z = []
            for edge in (i % bins, (i + 1) % bins):
                theta = TWO_PI * edge / bins
                z.append(h @ blend_sets(W.astype(np.float64), theta)
                         + blend_sets(b.astype(np.float64), theta))
            h = (1 - s) * z[0] + s * z[1]
            if l < 2:
                h = np.where(h > 0, h, np.expm1(np.minimum(h, 0)))
        out.append(h * net.y_std + net.y_mean)
    return np.array(out)


def test_cached_blend_is_within_1e3_of_the_exact_blend(direction_model):
    net, model = direction_model
    cached = CachedBlend(model)
    dev = max_relative_deviation(model, cached, rows=3000, seed=1)
    assert dev < 1e-3
    # and in a second draw that crosses the seam from both sides
    rng = np.random.default_rng(2)
    x, d = _inputs(net, rng, 400)
    exact = model.predict(x, d)
    got = cached.predict(x, d)
    assert (np.abs(got - exact).max(axis=0) / exact.std(axis=0)).max() < 1e-3
    # the coarse bins of PFNN's usual setting are far off for independent sets: the
    # measure is not blind
    assert max_relative_deviation(model, CachedBlend(model, bins=16), rows=500) > 1e-2


def test_cached_blend_is_the_interpolation_it_describes(direction_model):
    net, model = direction_model
    rng = np.random.default_rng(3)
    x, d = _inputs(net, rng, 40)
    for bins in (16, 1024):
        got = CachedBlend(model, bins=bins).predict(x, d)
        want = _reference(net, x, d, bins)
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4 * np.abs(want).max())


def test_at_the_sets_own_directions_it_is_exact(direction_model):
    net, model = direction_model
    rng = np.random.default_rng(4)
    x, _ = _inputs(net, rng, 8)
    d = (np.arange(8) * TWO_PI / 8).astype(np.float32)
    exact = model.predict(x, d)
    got = CachedBlend(model, bins=64).predict(x, d)
    np.testing.assert_allclose(got, exact, rtol=1e-5, atol=1e-5 * np.abs(exact).max())


def test_exact_blend_equals_onnxruntime(direction_model):
    net, model = direction_model
    rng = np.random.default_rng(5)
    x, d = _inputs(net, rng, 300)
    exact = model.predict(x, d)
    np.testing.assert_allclose(ExactBlend(model).predict(x, d), exact, rtol=1e-5,
                               atol=1e-5 * np.abs(exact).max())
    np.testing.assert_allclose(ExactBlend(model).predict(x[:1], d[:1]), exact[:1], rtol=1e-5,
                               atol=1e-5 * np.abs(exact).max())


def test_the_cache_is_bounded_and_does_not_change_results(direction_model):
    net, model = direction_model
    rng = np.random.default_rng(6)
    x, d = _inputs(net, rng, 200)
    big = CachedBlend(model, bins=256)
    small = CachedBlend(model, bins=256, capacity=1)        # one interval, two edges
    assert small.max_entries == 1
    want = big.predict(x, d)
    got = small.predict(x, d)
    assert len(small._cache) <= 1
    np.testing.assert_array_equal(got, want)
    # the same rows again, from a cache in another state, give the same bits
    np.testing.assert_array_equal(small.predict(x, d), want)
    entry = sum(W.nbytes // 8 + b.nbytes // 8 for W, b in (net.sets(l) for l in range(3)))
    assert CachedBlend(model, bins=256, capacity=10 * entry).max_entries == 5


def test_a_sweeping_direction_computes_each_edge_once(direction_model):
    """Neighbouring intervals share an edge: rows in intervals 0 .. 11 blend each of the
    edges 0 .. 12 once (an interval copies its neighbour's), with the same bits as rows
    blended one interval at a time in fresh caches."""
    net, model = direction_model
    x, _ = _inputs(net, np.random.default_rng(9), 12)
    bins = 256
    d = ((np.arange(12) + 0.5) * TWO_PI / bins).astype(np.float32)
    cached = CachedBlend(model, bins=bins)
    rows = cached.predict(x, d)
    assert cached.fills == 13
    for i in range(12):
        fresh = CachedBlend(model, bins=bins)
        fresh.predict(np.repeat(x[i:i + 1], 2, 0), np.repeat(d[i:i + 1], 2))    # fills it
        row = fresh.predict(x[i:i + 1], d[i:i + 1])           # one row, from the cache
        assert fresh.fills == 2 and fresh.exact_steps == fresh.point_steps == 0
        np.testing.assert_array_equal(rows[i:i + 1], row)


def test_single_steps_fill_an_interval_once_the_direction_settles(direction_model):
    """One row at a time (the interactive drive): a direction that moves to a new interval
    every step runs the exact blend and fills nothing; one that drifts inside an interval
    for SETTLE steps fills it and runs the pair; one held still runs one set blended at it.
    Every row is within the cache's deviation of the exact blend."""
    from swordblock_addon.core.cached import POINT_TOL, SETTLE
    net, model = direction_model
    x, _ = _inputs(net, np.random.default_rng(10), 60)
    bins = 1024
    exact = ExactBlend(model)
    cached = CachedBlend(model, bins=bins)

    def check(i, d):
        got, want = cached.predict(x[i:i + 1], [d]), exact.predict(x[i:i + 1], [d])
        assert np.abs(got - want).max() <= 1e-3 * np.abs(want).max()
        return got, want

    moving = ((np.arange(10) * 3 + 0.5) * TWO_PI / bins).astype(np.float32)
    for i, di in enumerate(moving):
        np.testing.assert_array_equal(*check(i, di))
    assert cached.fills == 0 and cached.exact_steps == 10
    # drifting 12 POINT_TOL a step, inside interval 100
    drift = ((100.2 + np.arange(20) * 0.02) * TWO_PI / bins).astype(np.float32)
    assert np.diff(drift).min() > 2 * POINT_TOL
    for i, di in enumerate(drift):
        check(10 + i, di)
    assert cached.exact_steps == 10 + SETTLE - 1 and list(cached._cache) == [100]
    assert cached.fills == 2 and cached.point_steps == 0          # the interval's two edges
    # held: the exact blend at that direction, one set
    held = np.float32(300.7 * TWO_PI / bins)
    for i in range(30, 60):
        got, want = check(i, held)
        if cached.point_steps:
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5 * np.abs(want).max())
    assert cached.point_steps == 30 - (SETTLE - 1) and cached.fills == 3
    assert list(cached._cache) == [100]                             # nothing more filled
    # within the tolerance the held set stays; beyond it the drive moves on
    check(0, np.float32(held + POINT_TOL / 2))
    assert cached.point_steps == 30 - (SETTLE - 1) + 1 and cached.fills == 3


def test_mlp_runs_the_plain_network(layout, tmp_path):
    net = random_net("mlp", layout, hidden=60)
    export_onnx(net, layout, tmp_path / "mlp.onnx")
    model = Model.load(tmp_path / "mlp.onnx")
    rng = np.random.default_rng(7)
    x, d = _inputs(net, rng, 100)
    exact = model.predict(x, d)
    np.testing.assert_allclose(CachedBlend(model).predict(x, d), exact, rtol=1e-5,
                               atol=1e-5 * np.abs(exact).max())
    for predictor in (CachedBlend(model), ExactBlend(model)):       # one row at a time
        rows = np.concatenate([predictor.predict(x[i:i + 1], d[i:i + 1]) for i in range(10)])
        np.testing.assert_allclose(rows, exact[:10], rtol=1e-5, atol=1e-5 * np.abs(exact).max())


def test_the_interface_is_the_models(direction_model, layout):
    _, model = direction_model
    cached = CachedBlend(model)
    assert cached.layout == model.layout and cached.meta is model.meta
    assert (cached.arch, cached.sets, cached.hidden) == (model.arch, model.sets, model.hidden)
    assert cached.fits(layout) is None
    other = features.Layout.for_take(rig_take().slice(0, 30))
    other = type(layout)(**{**other.__dict__, "fps": 60.0})
    with pytest.raises(SwordBlockError, match="fps"):
        cached.fits(other)
    with pytest.raises(ValueError):
        cached.predict(np.zeros((2, layout.in_dim), np.float32), np.zeros(3, np.float32))


def test_single_rows_and_shared_weights(direction_model):
    net, model = direction_model
    rng = np.random.default_rng(8)
    x, d = _inputs(net, rng, 24)                     # the seam directions come first
    exact = model.predict(x, d)
    exact_blend = ExactBlend(model)
    cached = CachedBlend(model, weights_from=exact_blend)
    assert cached._sets is exact_blend._sets
    tol = 1e-5 * np.abs(exact).max()
    for i in range(len(x)):
        np.testing.assert_allclose(exact_blend.predict(x[i:i + 1], d[i:i + 1])[0], exact[i],
                                   rtol=1e-5, atol=tol)
    # far outside [0, 2 pi) the wrap is float32's, as in the model's graph
    far = np.array([1e4, -100.0, 123.456], np.float32)
    for i, di in enumerate(far):
        np.testing.assert_allclose(exact_blend.predict(x[i:i + 1], [di])[0],
                                   model.predict(x[i:i + 1], [di])[0], rtol=1e-5, atol=tol / 10)
    np.testing.assert_array_equal(cached.predict(x, d), CachedBlend(model).predict(x, d))


def test_a_nan_direction_gives_nan_as_the_model_does(direction_model):
    net, model = direction_model
    x = (net.x_mean[None] + 0 * net.x_std).astype(np.float32)
    d = np.array([np.nan], np.float32)
    assert np.isnan(model.predict(x, d)).all()
    for predictor in (ExactBlend(model), CachedBlend(model)):
        assert np.isnan(predictor.predict(x, d)).all()


def test_input_statistics_are_exposed_and_the_file_is_read_once(direction_model, tmp_path):
    """Model, ExactBlend and CachedBlend give x_mean / x_std (the controller's input range
    check reads them); the blends take the arrays Model.load kept, not the file again."""
    import shutil

    from swordblock_addon.core.controller import Controller
    net, model = direction_model
    path = tmp_path / "copy.onnx"
    shutil.copy(model.path, path)
    loaded = Model.load(path)
    path.unlink()                                    # a second parse would fail now
    blends = (ExactBlend(loaded), CachedBlend(loaded))
    for m in (loaded, *blends):
        assert m.x_mean.dtype == m.x_std.dtype == np.float32
        np.testing.assert_array_equal(m.x_mean, net.x_mean.astype(np.float32))
        np.testing.assert_array_equal(m.x_std, net.x_std.astype(np.float32))
    assert set(loaded.initializers()) >= {"x_mean", "x_std", "y_mean", "y_std", "W0", "b2"}
    x, d = _inputs(net, np.random.default_rng(4), 32)
    np.testing.assert_array_equal(blends[0].predict(x, d), ExactBlend(model).predict(x, d))
    take = rig_take()
    for m in (loaded, *blends):
        c = Controller.from_take(m, take, 6)
        assert c._x_mean is not None and c._x_std is not None      # for max_feature_z


def test_single_rows_from_a_one_interval_cache_match_a_large_one(direction_model):
    """Single rows settling in one interval after another with room for one interval: the
    evicted, still bound weights stay valid and every row equals the large cache's; back in
    an evicted interval the small cache runs the exact blend until it settles again."""
    from swordblock_addon.core.cached import SETTLE
    net, model = direction_model
    x, _ = _inputs(net, np.random.default_rng(11), 40)
    bins = 1024
    small = CachedBlend(model, bins=bins, capacity=1)
    big = CachedBlend(model, bins=bins)
    exact = ExactBlend(model)

    def drift(i):               # SETTLE + 2 steps drifting inside interval i
        return ((i + 0.1 + np.arange(SETTLE + 2) * 0.05) * TWO_PI / bins).astype(np.float32)

    k = 0
    for i in (7, 9, 11, 13):
        for dk in drift(i):
            row, k = x[k:k + 1], k + 1
            np.testing.assert_array_equal(small.predict(row, [dk]), big.predict(row, [dk]))
    assert len(small._cache) == 1 and len(big._cache) == 4
    before = small.exact_steps, big.exact_steps
    for dk in drift(7):
        row, k = x[k:k + 1], k + 1
        want = exact.predict(row, [dk])
        for got in (small.predict(row, [dk]), big.predict(row, [dk])):
            assert np.abs(got - want).max() <= 1e-3 * np.abs(want).max()
    assert small.exact_steps - before[0] == SETTLE - 1 and big.exact_steps == before[1]


def test_a_direction_network_of_one_set_runs_as_its_one_set(layout, tmp_path):
    """K = 1: every blend is the one set (no cos/sin inputs, unlike the MLP)."""
    from swordblock_addon.core.network import Network
    rng = np.random.default_rng(3)
    din, dout = layout.in_dim, layout.out_dim
    net = Network("direction", din, dout, hidden=24, sets=1, x_mean=rng.normal(size=din),
                  x_std=rng.uniform(0.2, 3, din), y_mean=rng.normal(size=dout),
                  y_std=rng.uniform(0.2, 3, dout))
    for l in range(3):
        W, b = net.sets(l)
        W[...] = rng.normal(scale=1.5 / math.sqrt(W.shape[1]), size=W.shape)
        b[...] = rng.normal(scale=0.3, size=b.shape)
    net.sync()
    export_onnx(net, layout, tmp_path / "one.onnx")
    model = Model.load(tmp_path / "one.onnx")
    x, d = _inputs(net, rng, 50)
    # the plain network in float64, by hand: ELU between layers, the set's own weights
    h = (x.astype(np.float64) - net.x_mean) / net.x_std
    for l in range(3):
        W, b = net.sets(l)
        h = h @ W[0].astype(np.float64) + b[0]
        if l < 2:
            h = np.where(h > 0, h, np.expm1(np.minimum(h, 0)))
    want = h * net.y_std + net.y_mean
    tol = 1e-4 * np.abs(want).max()
    np.testing.assert_allclose(model.predict(x, d), want, rtol=1e-4, atol=tol)
    for predictor in (ExactBlend(model), CachedBlend(model)):
        np.testing.assert_allclose(predictor.predict(x, d), want, rtol=1e-4, atol=tol)
        np.testing.assert_allclose(predictor.predict(x[:1], d[:1])[0], want[0], rtol=1e-4,
                                   atol=tol)


@pytest.mark.parametrize("arch", ["direction", "mlp"])
def test_outputs_computes_those_columns_only(layout, tmp_path, arch):
    from swordblock_addon.core.controller import outputs_read
    net = random_net(arch, layout, hidden=40)
    export_onnx(net, layout, tmp_path / "net.onnx")
    model = Model.load(tmp_path / "net.onnx")
    cols = outputs_read(layout)
    x, d = _inputs(net, np.random.default_rng(11), 60)
    want = model.predict(x, d)[:, cols]
    tol = 1e-5 * np.abs(want).max()
    exact = ExactBlend(model, outputs=cols)
    shared = CachedBlend(model, weights_from=exact)
    assert exact.out_dim == len(cols) and list(shared.outputs) == list(cols)
    # the last layer's weights hold those columns only
    assert exact._dims[-1] == (40, len(cols))
    cached = CachedBlend(model).predict(x, d)[:, cols]     # the cache's own interpolation
    for predictor, full in ((exact, want), (CachedBlend(model, outputs=cols), cached),
                            (shared, cached)):
        np.testing.assert_allclose(predictor.predict(x, d), full, rtol=1e-5, atol=tol)
    for predictor in (exact, CachedBlend(model, outputs=cols)):     # single rows: exact here
        rows = np.concatenate([predictor.predict(x[i:i + 1], d[i:i + 1]) for i in range(8)])
        np.testing.assert_allclose(rows, want[:8], rtol=1e-5, atol=tol)
    assert max_relative_deviation(model, shared) < 1e-3          # against the file's columns
    np.testing.assert_array_equal(ExactBlend(model, outputs=np.arange(layout.out_dim)).predict(
        x, d), ExactBlend(model).predict(x, d))                 # every column: all
    for bad in ([3, 2], [0, 0], [-1], [layout.out_dim], [], [0.5]):
        with pytest.raises(ValueError, match="sorted unique"):
            ExactBlend(model, outputs=bad)
    with pytest.raises(ValueError, match="other outputs"):
        CachedBlend(model, outputs=cols[1:], weights_from=exact)
