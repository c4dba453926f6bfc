"""Fast predictors for live use and the bake: the model file's network in numpy, read from
the ONNX file's initializers (the graph of core/onnx_export.py: ``x_mean``, ``x_std``,
``W{l}`` (K din, dout) the K sets stacked, ``b{l}`` (K, dout), ``y_std``, ``y_mean``).

The exact model blends four weight sets per layer at every step (core/model.py:
onnxruntime, about 1.3 ms at batch 1, bound by reading 9.2 MB of weights):

- ``NumpyBlend``: the same exact blend in numpy (one matrix-vector product per layer with
  the segment's four sets side by side), about half onnxruntime's time; its cost does not
  depend on how the direction moves (playback and bake, whose direction sweeps).
- ``CachedBlend``: PFNN's "constant" mode, filled lazily. The direction is quantised into
  ``bins`` evenly spaced edges theta_i = 2 pi i / bins; each edge's Catmull-Rom blend of the
  sets is computed when first needed and kept in an LRU cache bounded by ``capacity``
  bytes. A row between edges i and i + 1 (fraction s) runs each layer as

      z = (1 - s) (x W_i + b_i) + s (x W_{i+1} + b_{i+1})

  (two matrix-vector products per layer; the two edges, 4.6 MB for hidden 512, stay in the
  CPU cache while the direction stays near): the network with its weights interpolated
  linearly between the two edges' blends. The error is second order in the edge spacing: measured with
  ``max_relative_deviation`` (max abs error / std of the exact output, per output
  column), trained K = 8 models give about 1e-2 at 128 bins, 3.5e-3 at 256 and 2e-4 to
  3.5e-4 at 1024; independent random sets (the bench model, the worst case) 5.7e-4 at 1024.
  Hence 1024 bins by default (64 MB hold 27 edges of a hidden-512 network). The results
  do not depend on what the cache holds (scrubbing stays deterministic).

The MLP architecture has one weight set: both run the plain network. The interface is the
model's (``layout``, ``meta``, ``arch``, ``sets``, ``hidden``, ``path``, ``fits``,
``predict``), so the controller, the live drive and the bake take any of them. Evaluation
keeps the exact model.
"""


import math
from collections import OrderedDict

import numpy as np

from .errors import SwordBlockError
from .network import LAYERS, _elu, catmull_rom, segments

DEFAULT_BINS = 1024                 # see the module docstring
DEFAULT_CAPACITY = 64 * 2 ** 20     # bytes of blended weights kept
TWO_PI = 2.0 * math.pi
_TWO_PI32 = np.float32(TWO_PI)


def catmull_rom_scalar(t):
    """network.catmull_rom for one float32 ``t``: (1, 4) float32, bit for bit the same
    (tests/test_cached.py checks it), written on numpy scalars because the array call costs
    about six times as much at batch 1 (14 against 94 us here, a third of a step)."""
    t2 = t * t
    t3 = t2 * t
    h, one = np.float32(0.5), np.float32(1.0)
    return np.array([[-h * t + t2 - h * t3, one - np.float32(2.5) * t2 + np.float32(1.5) * t3,
                      h * t + np.float32(2.0) * t2 - np.float32(1.5) * t3, -h * t2 + h * t3]],
                    np.float32)


def _elu_new(z):
    """ELU of ``z`` (network._elu, the trainer's) into a new array."""
    return _elu(z, np.empty_like(z))


class NumpyBlend:
    """The network of ``model`` (a core.model.Model) run in numpy, exactly: each row blends
    its four sets (one matrix-vector product per layer with the four sets side by side, as
    core/network.py trains). Same interface as the model; about half of onnxruntime's time
    at batch 1, and the cost does not depend on how the direction moves (the bake's case).
    ``weights_from``: a NumpyBlend (or CachedBlend) of the same model whose arrays to share.
    ``x_mean`` / ``x_std``: the training input statistics (float32, (in_dim,)), as the
    model's, for the controller's range check.
    """

    def __init__(self, model, *, weights_from=None):
        self.model = model
        self.layout, self.meta, self.path = model.layout, model.meta, model.path
        self.arch, self.sets, self.hidden = model.arch, model.sets, model.hidden
        if weights_from is not None:         # another NumpyBlend of the same model: share
            if weights_from.model is not model:
                raise ValueError("weights_from must be a NumpyBlend of the same model")
            for name in ("x_mean", "x_std", "_y_std", "_y_mean", "mlp", "_plain", "_sets"):
                setattr(self, name, getattr(weights_from, name))
            return
        init = model.initializers()        # the arrays Model.load read: no second parse
        try:
            self.x_mean = init["x_mean"].astype(np.float32)
            self.x_std = init["x_std"].astype(np.float32)
            self._y_std = init["y_std"].astype(np.float32)
            self._y_mean = init["y_mean"].astype(np.float32)
            W = [init[f"W{l}"] for l in range(LAYERS)]
            b = [init[f"b{l}"] for l in range(LAYERS)]
        except KeyError as err:
            raise SwordBlockError(f"model {self.path} lacks weight {err} of a SwordBlock "
                                  "network") from None
        self.mlp = self.arch == "mlp" or self.sets <= 1
        if self.mlp:
            self._plain = [(np.ascontiguousarray(w, np.float32).reshape(-1, bb.shape[-1]),
                            np.ascontiguousarray(bb, np.float32).reshape(-1)) for w, bb in zip(W, b)]
            self._sets = None
        else:
            K = self.sets
            self._plain = None
            # K + 3 stored sets (K-1, 0 .. K-1, 0, 1): every segment's four sets are one block
            wrap = np.r_[K - 1, np.arange(K), 0, 1]
            self._sets = []
            for w, bb in zip(W, b):
                din, dout = w.shape[0] // K, w.shape[1]
                ws = np.ascontiguousarray(w.reshape(K, din * dout)[wrap])
                self._sets.append((ws, np.asarray(bb, np.float32)[wrap], din, dout))

    def fits(self, layout):
        """As Model.fits: None, or SwordBlockError naming what differs."""
        return self.model.fits(layout)

    def _forward_plain(self, xn):
        h = xn
        for l, (W, b) in enumerate(self._plain):
            z = h @ W
            z += b
            h = _elu_new(z) if l < LAYERS - 1 else z
        return h

    def _forward_exact(self, xn, k, coef):
        """Normalised output rows for rows ``xn`` (n, din) of segment ``k``, coefficients
        ``coef`` (n, 4)."""
        h = xn
        for l, (ws, bb, din, dout) in enumerate(self._sets):
            xs = (coef[:, :, None] * h[:, None, :]).reshape(len(h), 4 * din)
            z = xs @ ws[k:k + 4].reshape(4 * din, dout)
            z += coef @ bb[k:k + 4]
            h = _elu_new(z) if l < LAYERS - 1 else z
        return h

    def _forward(self, xn, d):
        if len(xn) == 1:                 # network.segments' float32 arithmetic, on scalars
            theta = d[0]
            wrapped = theta - _TWO_PI32 * np.floor(theta / _TWO_PI32)
            p = wrapped * np.float32(self.sets / TWO_PI)
            k = np.floor(p)
            coef = catmull_rom_scalar(p - k)
            return self._forward_exact(xn, int(k) % self.sets if np.isfinite(k) else 0, coef)
        k, coef = segments(d, self.sets)
        y = np.empty((len(xn), self.layout.out_dim), np.float32)
        for seg in np.unique(k):
            rows = np.flatnonzero(k == seg)
            y[rows] = self._forward_exact(xn[rows], int(seg), coef[rows])
        return y

    def predict(self, x, direction):
        """Raw prediction (N, out_dim) float32 for features (N, in_dim) and directions (N,),
        as Model.predict."""
        x = np.asarray(x, dtype=np.float32).reshape(-1, self.layout.in_dim)
        d = np.asarray(direction, dtype=np.float32).reshape(-1)
        if len(x) != len(d):
            raise ValueError(f"predict: {len(x)} feature rows but {len(d)} directions")
        xn = (x - self.x_mean) / self.x_std
        if self.mlp:
            d = d[:, None]
            y = self._forward_plain(np.concatenate([xn, np.cos(d), np.sin(d)], axis=1))
        else:
            y = self._forward(xn, d)
        y *= self._y_std
        y += self._y_mean
        return y


class CachedBlend(NumpyBlend):
    """The network of ``model`` (a core.model.Model) with blended weights cached per
    direction bin (see the module docstring; for the MLP, the plain network).

    Args:
        model: the exact model; its file's initializers give the weights.
        bins: direction edges around the circle (a multiple of the model's K is best).
        capacity: bytes of blended weights kept (least recently used edges go first; at
            least two edges are always kept).
        weights_from: a NumpyBlend of the same model whose arrays to share.
    """

    def __init__(self, model, bins=DEFAULT_BINS, capacity=DEFAULT_CAPACITY, *,
                 weights_from=None):
        super().__init__(model, weights_from=weights_from)
        bins = int(bins)
        if bins < 2:
            raise ValueError(f"CachedBlend needs at least 2 direction bins, not {bins}")
        self.bins = bins
        entry = sum(ws.shape[1] * 4 + bb.shape[1] * 4 for ws, bb, _, _ in self._sets or [])
        self.capacity = int(capacity)
        self.max_entries = max(2, self.capacity // max(entry, 1))
        self._cache = OrderedDict()
        self.fills = 0

    # ------------------------------------------------------------------ the cache

    def _edge(self, i):
        """The blended layers [(W (din, dout), b (dout,)), ...] at edge ``i`` (cached)."""
        cache = self._cache
        layers = cache.get(i)
        if layers is not None:
            cache.move_to_end(i)
            return layers
        K = self.sets
        p = i * K / self.bins                    # spline position of the edge
        k = math.floor(p)
        t = p - k
        k %= K
        layers = []
        if t == 0.0:                             # the set's own direction: the set itself
            for ws, bb, din, dout in self._sets:
                layers.append((ws[k + 1].reshape(din, dout), bb[k + 1]))
        else:
            c = catmull_rom(np.float64(t)).astype(np.float32)
            for ws, bb, din, dout in self._sets:
                layers.append(((c @ ws[k:k + 4]).reshape(din, dout), c @ bb[k:k + 4]))
        self.fills += 1
        cache[i] = layers
        while len(cache) > self.max_entries:
            cache.popitem(last=False)
        return layers

    def _bin(self, direction):
        """(edge index (N,), fraction s (N,)) of directions in radians (any real value)."""
        if len(direction) == 1:
            u = (float(direction[0]) % TWO_PI) * (self.bins / TWO_PI)
            if not math.isfinite(u):
                return (0,), np.array([np.nan], np.float32)     # NaN out, as the model's
            i = math.floor(u)
            return (i % self.bins,), np.array([u - i], np.float32)
        d = np.asarray(direction, dtype=np.float64).reshape(-1)
        u = np.mod(d, TWO_PI) * (self.bins / TWO_PI)
        i = np.floor(u)
        return i.astype(np.int64) % self.bins, (u - i).astype(np.float32)

    # ------------------------------------------------------------------ prediction

    def _forward_pair(self, xn, i, s):
        """Normalised output rows for normalised rows ``xn`` (n, din) between edges i, i+1."""
        lo, hi = self._edge(i), self._edge((i + 1) % self.bins)
        h = xn
        for l in range(LAYERS):
            (W0, b0), (W1, b1) = lo[l], hi[l]
            z = h @ W0
            z += b0
            z1 = h @ W1
            z1 += b1
            z1 -= z
            z1 *= s
            z += z1
            h = _elu_new(z) if l < LAYERS - 1 else z
        return h

    def _forward(self, xn, d):
        i, s = self._bin(d)
        if len(xn) == 1:
            return self._forward_pair(xn, int(i[0]), s[:, None])
        y = np.empty((len(xn), self.layout.out_dim), np.float32)
        for edge in np.unique(i):
            rows = np.flatnonzero(i == edge)
            y[rows] = self._forward_pair(xn[rows], int(edge), s[rows, None])
        return y


def max_relative_deviation(exact, cached, rows=2048, seed=0):
    """The largest deviation of ``cached`` from ``exact`` over random inputs and directions,
    relative to the scale of the exact output: max over output columns of
    max |y_cached - y_exact| / std(y_exact) (std over the rows, per column).

    Inputs are drawn around the model's training statistics (mean + std * N(0, 1));
    directions are uniform on [0, 2 pi) plus the seam (0, just below 2 pi, 2 pi, -1e-6) and
    every set's own direction.
    """
    rng = np.random.default_rng(seed)
    x = (cached.x_mean + cached.x_std * rng.standard_normal(
        (rows, exact.layout.in_dim))).astype(np.float32)
    K = max(int(cached.sets), 1)
    special = np.r_[0.0, np.nextafter(np.float32(TWO_PI), np.float32(0)), TWO_PI, -1e-6,
                    np.arange(K) * TWO_PI / K]
    d = np.r_[special, rng.uniform(0.0, TWO_PI, rows - len(special))].astype(np.float32)
    y = np.asarray(exact.predict(x, d), np.float64)
    yc = np.asarray(cached.predict(x, d), np.float64)
    std = y.std(axis=0)
    std = np.maximum(std, 1e-9 * max(float(std.max()), 1e-30))
    return float((np.abs(yc - y).max(axis=0) / std).max())
