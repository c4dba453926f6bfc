"""Fast predictors for live use and the bake: the model file's network run from its
initializers (the graph of core/onnx_export.py: ``x_mean``, ``x_std``, ``W{l}`` (K din,
dout) the K sets stacked, ``b{l}`` (K, dout), ``y_std``, ``y_mean``; the scales folded
into the first and last layers) by small onnxruntime sessions on one thread whose weights
are inputs (``_session``), bound without a copy.

One thread, because numpy's OpenBLAS spreads a batch-1 product over threads that wait for
a free core: while two other processes kept this 2-core machine busy, an exact step took
24 ms and a cache fill 48 ms in numpy, against about 1 ms on one onnxruntime thread (the
work is bound by reading the weights, which one core does nearly as fast).

- ``ExactBlend``: the exact blend (one product per layer with the row's four sets side by
  side, then the four layer outputs blended), about 0.5 ms at batch 1 for hidden 512
  (reading 9.2 MB of weights, more than this CPU's 8 MB cache), 0.4 ms for the 153 of 297
  output columns a live step reads (8.0 MB), 0.2 ms for the bundled hidden 256; its cost
  does not depend on how the direction moves (playback and bake, whose direction sweeps).
- ``CachedBlend``: PFNN's "constant" mode, filled lazily. The direction is quantised into
  ``bins`` evenly spaced edges theta_i = 2 pi i / bins; each edge's Catmull-Rom blend of the
  sets is computed when first needed; the interval between edges i and i + 1 keeps both
  (an LRU cache bounded by ``capacity`` bytes; a neighbouring interval lends its edge). A
  row between edges i and i + 1 (fraction s) runs each layer as

      z = (1 - s) (x W_i + b_i) + s (x W_{i+1} + b_{i+1})

  (one product with the two edges side by side; 4.6 MB for hidden 512, 4.0 for the live
  columns, which stay in the CPU cache while the direction stays in the interval: about
  0.2 ms): the network with its weights interpolated linearly between the two edges'
  blends. The error is second order in the edge spacing: measured with ``max_relative_deviation`` (max abs error / std of the exact
  output, per output column), trained K = 8 models give about 1e-2 at 128 bins, 3.5e-3 at
  256 and 2e-4 to 3.5e-4 at 1024; independent random sets (the bench model, the worst case)
  5.7e-4 at 1024. Nearest-edge lookup without the interpolation is first order: 4.5e-2 at
  1024 bins for the bundled model, 5e-3 even at 8192. Hence 1024 interpolated bins (64 MB
  hold 13 intervals of a hidden-512 network). Several rows at once always interpolate,
  whatever the cache holds. A fill reads the four sets as an exact step does and more, so
  single-row steps (the interactive drive) fill an interval only once the direction has
  stayed in it for ``SETTLE`` steps, and run the exact blend until then: a sword held or moved
  slowly runs from the cache, one swung fast costs an exact step, never a fill per frame
  (in recorded strikes the direction leaves its 1024th of the circle in 60% of the
  frames). A direction held still (within ``POINT_TOL`` for ``SETTLE`` steps: the sword
  let go, the character at rest) runs one set blended exactly at it, half the pair's
  weights; at the tolerance's edge its deviation measured 2.3e-4 (the bundled model) and
  2.7e-4 (random sets). Single rows therefore
  depend on the steps before (within these deviations), which suits the interactive
  drive, not playback.

Single rows (a live step) run through an IOBinding over fixed buffers (``_RowRunner``).

The MLP architecture has one weight set: both run the plain network. The interface is the
model's (``layout``, ``meta``, ``arch``, ``sets``, ``hidden``, ``path``, ``fits``,
``predict``), so the controller, the live drive and the bake take any of them. Given
``outputs`` (column indices) they compute and return only those columns, which the
controller finds through ``.outputs``; the live drive and the bake ask for those the
controller reads (``controller.outputs_read``). Evaluation keeps the exact model.
"""


import math
from collections import OrderedDict

import numpy as np

from .errors import SwordBlockError
from .network import LAYERS, catmull_rom, catmull_rom_terms, segments

DEFAULT_BINS = 1024                 # see the module docstring
DEFAULT_CAPACITY = 64 * 2 ** 20     # bytes of blended weights kept
SETTLE = 3      # single-row steps in one uncached interval before it is filled
POINT_TOL = 1e-5  # rad: a direction held this still runs one set blended at it (see above)
TWO_PI = 2.0 * math.pi


def _options():
    import onnxruntime as ort
    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    return options


def _run_graph(nodes, inputs, outputs, consts=()):
    import onnx
    import onnxruntime as ort
    from onnx import helper
    graph = helper.make_graph(nodes, "swordblock_live", inputs, outputs, list(consts))
    proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.checker.check_model(proto)
    return ort.InferenceSession(proto.SerializeToString(), _options(),
                                providers=["CPUExecutionProvider"])


def _value(name, shape):
    from onnx import TensorProto, helper
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, shape)


def _session(sets, dims):
    """A one-thread onnxruntime session of the plain network whose weights are inputs:
    layer l turns rows h (N, din) into z = sum_j c_j (h W_lj + b_lj) for ``sets`` weight
    sets given side by side, ``W{l}`` (din, sets dout) and ``B{l}`` (sets, dout), with the
    coefficients ``c``: one product h W{l} (N, sets dout), then each row's blocks
    blended (the layer outputs: exact, the blend being linear in the weights); ELU
    between layers. One set takes no ``c``. Input ``x`` (N, 1, din) centred and ``c``
    (N, 1, sets), output (N, 1, dout) (the raw prediction less its mean where the first and
    last layers' weights hold the input and output scales, as ExactBlend's): with the
    middle axis the products broadcast and no layer needs a node to add or drop it (14
    nodes, not 17: 1.5% of a bake frame).

    Side by side rather than stacked (sets din, dout) because onnxruntime's one-row product
    streams a wide matrix at about 21 GB/s here and a tall one at 14 (the exact blend of
    every output at hidden 512: 0.55 against 0.8 ms)."""
    from onnx import helper, numpy_helper
    inputs = [_value("x", ["N", 1, dims[0][0]])]
    consts, nodes = [], []
    if sets > 1:
        inputs.append(_value("c", ["N", 1, sets]))
    h = "x"
    for l, (din, dout) in enumerate(dims):
        inputs += [_value(f"W{l}", [din, sets * dout]), _value(f"B{l}", [sets, dout])]
        if sets == 1:
            nodes += [helper.make_node("MatMul", [h, f"W{l}"], [f"zw{l}"]),
                      helper.make_node("Add", [f"zw{l}", f"B{l}"], [f"z{l}"])]
        else:
            consts.append(numpy_helper.from_array(np.array([0, sets, dout], np.int64),
                                                  f"blocks{l}"))
            nodes += [helper.make_node("MatMul", [h, f"W{l}"], [f"zw{l}"]),   # (N, 1, s dout)
                      helper.make_node("Reshape", [f"zw{l}", f"blocks{l}"], [f"zr{l}"]),
                      helper.make_node("Add", [f"zr{l}", f"B{l}"], [f"zs{l}"]),
                      helper.make_node("MatMul", ["c", f"zs{l}"], [f"z{l}"])]    # (N, 1, dout)
        h = f"z{l}"
        if l < len(dims) - 1:
            nodes.append(helper.make_node("Elu", [h], [f"h{l}"]))
            h = f"h{l}"
    return _run_graph(nodes, inputs, [_value(h, ["N", 1, dims[-1][1]])], consts)


class _RowRunner:
    """Single-row runs of a ``_session`` through an IOBinding over fixed buffers (``x``,
    ``c`` (sessions of several sets) and the output, numpy arrays the session reads and
    writes in place): a live step pays no input conversion. Weights are bound only when
    they change; the bound ones are kept alive here (the binding holds no reference to
    numpy memory)."""

    def __init__(self, session, din, sets):
        import onnxruntime as ort
        self.session = session
        out = session.get_outputs()[0]
        x, c, y = (np.zeros((1, 1, n), np.float32) for n in (din, sets, out.shape[2]))
        self.x, self.c, self.y = x[:, 0], c[:, 0], y[:, 0]      # (1, n) views
        self.io = session.io_binding()
        self.io.bind_ortvalue_input("x", ort.OrtValue.ortvalue_from_numpy(x))
        if sets > 1:
            self.io.bind_ortvalue_input("c", ort.OrtValue.ortvalue_from_numpy(c))
        self.io.bind_ortvalue_output(out.name, ort.OrtValue.ortvalue_from_numpy(y))
        self._bound = None

    def run(self, weights):
        """Run with ``weights`` (a ``_weights`` pair); returns the output buffer (1, dout)."""
        if weights is not self._bound:
            for name, value in weights[1].items():
                self.io.bind_ortvalue_input(name, value)
            self._bound = weights
        self.session.run_with_iobinding(self.io)
        return self.y


def _columns(outputs, out_dim):
    """``outputs`` as sorted unique column indices (int64), or None for all ``out_dim``."""
    if outputs is None:
        return None
    cols = np.asarray(outputs)
    if cols.ndim != 1 or not np.issubdtype(cols.dtype, np.integer) or not len(cols) \
            or np.any(np.diff(cols) <= 0) or cols[0] < 0 or cols[-1] >= out_dim:
        raise ValueError(f"outputs must be sorted unique column indices below {out_dim}")
    return None if len(cols) == out_dim else cols.astype(np.int64)


def _listed(cols):
    return None if cols is None else cols.tolist()


def _weights(feeds):
    """(feeds, OrtValues over the same memory): a session's weight inputs for both ways of
    running it (``run`` with the arrays, a _RowRunner with the values)."""
    import onnxruntime as ort
    return feeds, {name: ort.OrtValue.ortvalue_from_numpy(a) for name, a in feeds.items()}


class ExactBlend:
    """The network of ``model`` (a core.model.Model), exactly: each row blends its four
    sets (per layer one product with the four sets side by side, then the four outputs
    blended; see _session), on one onnxruntime thread. Same interface as the model; the cost
    does not depend on how the direction moves (the bake's case).
    ``outputs``: the output columns to compute (sorted indices; None: all), those ``predict``
    returns: the last layer's weights for the others are never read (a live step needs 153
    of 297 columns at 24 joints, ``controller.outputs_read``: 8.0 of 9.2 MB of weights at
    hidden 512).
    ``weights_from``: an ExactBlend (or CachedBlend) of the same model whose arrays (and
    outputs) to share.
    ``x_mean`` / ``x_std``: the training input statistics (float32, (in_dim,)), as the
    model's, for the controller's range check.
    """

    def __init__(self, model, *, outputs=None, weights_from=None):
        self.model = model
        self.layout, self.meta, self.path = model.layout, model.meta, model.path
        self.arch, self.sets, self.hidden = model.arch, model.sets, model.hidden
        self.outputs = _columns(outputs, self.layout.out_dim)
        if weights_from is not None and outputs is None:
            self.outputs = weights_from.outputs
        self.out_dim = self.layout.out_dim if self.outputs is None else len(self.outputs)
        if weights_from is not None:         # another blend of the same model: share
            if weights_from.model is not model:
                raise ValueError("weights_from must be a blend of the same model")
            if _listed(weights_from.outputs) != _listed(self.outputs):
                raise ValueError("weights_from computes other outputs")
            for name in ("x_mean", "x_std", "_y_mean", "mlp", "_sets", "_dims",
                         "_exact", "_segment_feeds"):
                setattr(self, name, getattr(weights_from, name))
            self._row = _RowRunner(self._exact, self._dims[0][0], 1 if self.mlp else 4)
            return
        init = model.initializers()        # the arrays Model.load read: no second parse
        try:
            self.x_mean = init["x_mean"].astype(np.float32)
            self.x_std = init["x_std"].astype(np.float32)
            y_std = init["y_std"].astype(np.float32)
            self._y_mean = init["y_mean"].astype(np.float32)
            W = [np.asarray(init[f"W{l}"], np.float32) for l in range(LAYERS)]
            b = [np.asarray(init[f"b{l}"], np.float32) for l in range(LAYERS)]
        except KeyError as err:
            raise SwordBlockError(f"model {self.path} lacks weight {err} of a SwordBlock "
                                  "network") from None
        if self.outputs is not None:            # the other columns are never computed
            cols = self.outputs
            y_std, self._y_mean = y_std[cols], self._y_mean[cols]
            W[-1], b[-1] = W[-1][:, cols], b[-1][..., cols]
        self.mlp = self.arch == "mlp" or self.sets <= 1      # one set: the plain network
        angles = 2 * (self.arch == "mlp")        # the MLP's inputs end with cos, sin of theta
        # the input's and the output's scales in the first and last layers' weights (an
        # array operation less each): a row is only centred before and its mean added after
        # (in float32 as the model's graph does; inside, where the blend sums four sets,
        # the mean would cost float32 rounding)
        din = len(self.x_std)
        W[0] = (W[0].reshape(-1, din + angles, W[0].shape[1]) / np.r_[
            self.x_std, np.ones(angles, np.float32)][:, None]).reshape(W[0].shape)
        W[-1], b[-1] = W[-1] * y_std, b[-1] * y_std
        if self.mlp:
            self._sets = None
            self._dims = [(w.shape[0], w.shape[1]) for w in W]
            feeds = {}
            for l, (w, bb) in enumerate(zip(W, b)):
                feeds[f"W{l}"] = np.ascontiguousarray(w)
                feeds[f"B{l}"] = np.ascontiguousarray(bb.reshape(1, -1))
            self._segment_feeds = [_weights(feeds)]
            self._exact = _session(1, self._dims)
            self._row = _RowRunner(self._exact, self._dims[0][0], 1)
            return
        K = self.sets
        # per segment k its four sets k-1 .. k+2 side by side, (din, 4 dout): four times
        # the weights (74 MB for hidden 512), for the product that streams fastest (_session)
        near = (np.arange(K)[:, None] + np.arange(-1, 3)) % K                    # (K, 4)
        self._sets, self._dims = [], []
        for w, bb in zip(W, b):
            din, dout = w.shape[0] // K, w.shape[1]
            sets, side = w.reshape(K, din, dout), np.empty((K, din, 4, dout), np.float32)
            for j in range(4):                  # one layer's K sets at a time in memory
                side[:, :, j] = sets[near[:, j]]
            self._sets.append((side.reshape(K, din, 4 * dout), np.ascontiguousarray(bb[near]),
                               din, dout))
            self._dims.append((din, dout))
        self._segment_feeds = []
        for k in range(K):
            feeds = {}
            for l, (side, bb, _, _) in enumerate(self._sets):
                feeds[f"W{l}"], feeds[f"B{l}"] = side[k], bb[k]
            self._segment_feeds.append(_weights(feeds))
        self._exact = _session(4, self._dims)
        self._row = _RowRunner(self._exact, self._dims[0][0], 4)

    def fits(self, layout):
        """As Model.fits: None, or SwordBlockError naming what differs."""
        return self.model.fits(layout)

    @staticmethod
    def _run(session, weights, xn, c=None):
        feeds = dict(weights[0], x=np.ascontiguousarray(xn, np.float32)[:, None])
        if c is not None:
            feeds["c"] = np.ascontiguousarray(c, np.float32)[:, None]
        return session.run(None, feeds)[0][:, 0]

    def _centre_into(self, runner, x, d):
        """The row's centred input in ``runner.x`` (with cos/sin of ``d`` for the MLP)."""
        din = len(self.x_mean)
        np.subtract(x, self.x_mean, out=runner.x[:, :din])
        if self.arch == "mlp":
            runner.x[0, din], runner.x[0, din + 1] = np.cos(d[0]), np.sin(d[0])

    def _forward_row(self, x, d):
        """Output less its mean (1, out_dim) of one raw row ``x`` (1, in_dim) (a buffer: copy
        before the next call)."""
        runner = self._row
        self._centre_into(runner, x, d)
        if self.mlp:
            return runner.run(self._segment_feeds[0])
        theta = float(d[0])
        if not math.isfinite(theta):
            runner.c[0] = math.nan                   # NaN out, as the model's
            return runner.run(self._segment_feeds[0])
        if not 0.0 <= theta < TWO_PI:                # wrapped in float32 as the model's graph
            k, coef = segments(d, self.sets)
            runner.c[:] = coef
            return runner.run(self._segment_feeds[int(k[0])])
        # a direction in [0, 2 pi), the controller's: network.segments on Python floats
        # (numpy scalars cost 16 us here, these 2); the spline is continuous across
        # segments, so where float64 rounding picks the neighbouring one the weights differ
        # by rounding only
        p = theta * (self.sets / TWO_PI)
        k = math.floor(p)
        runner.c[0] = catmull_rom_terms(p - k)
        return runner.run(self._segment_feeds[k % self.sets])

    def _forward(self, xn, d):
        """Output rows less their mean for centred rows ``xn`` and directions ``d``."""
        if self.mlp:
            if self.arch == "mlp":
                xn = np.concatenate([xn, np.cos(d)[:, None], np.sin(d)[:, None]], axis=1)
            return self._run(self._exact, self._segment_feeds[0], xn)
        k, coef = segments(d, self.sets)
        y = np.empty((len(xn), self.out_dim), np.float32)
        for seg in np.unique(k):
            rows = np.flatnonzero(k == seg)
            y[rows] = self._run(self._exact, self._segment_feeds[int(seg)], xn[rows], coef[rows])
        return y

    def predict(self, x, direction):
        """Raw prediction (N, out_dim) float32 for features (N, in_dim) and directions (N,),
        as Model.predict (of the columns ``outputs`` where given)."""
        x = np.asarray(x, dtype=np.float32).reshape(-1, self.layout.in_dim)
        d = np.asarray(direction, dtype=np.float32).reshape(-1)
        if len(x) != len(d):
            raise ValueError(f"predict: {len(x)} feature rows but {len(d)} directions")
        if len(x) == 1:
            return self._forward_row(x, d) + self._y_mean
        y = self._forward(x - self.x_mean, d)
        y += self._y_mean
        return y


class CachedBlend(ExactBlend):
    """The network of ``model`` (a core.model.Model) with blended weights cached per
    direction interval (see the module docstring; for the MLP, the plain network), on one
    onnxruntime thread.

    Args:
        model: the exact model; its file's initializers give the weights.
        bins: direction edges around the circle (a multiple of the model's K is best).
        capacity: bytes of blended weights kept (least recently used intervals go first;
            at least one interval, two edges, is always kept).
        outputs: the output columns to compute (None: all), as ExactBlend's.
        weights_from: an ExactBlend of the same model whose arrays (and outputs) to share.
    """

    def __init__(self, model, bins=DEFAULT_BINS, capacity=DEFAULT_CAPACITY, *,
                 outputs=None, weights_from=None):
        super().__init__(model, outputs=outputs, weights_from=weights_from)
        bins = int(bins)
        if bins < 2:
            raise ValueError(f"CachedBlend needs at least 2 direction bins, not {bins}")
        self.bins = bins
        self.capacity = int(capacity)
        interval = sum(2 * 4 * (din + 1) * dout for din, dout in self._dims)
        self.max_entries = max(1, self.capacity // interval)
        self._cache = OrderedDict()
        self.fills = self.exact_steps = 0
        self._last, self._streak = None, 0
        self._theta, self._still, self._point, self.point_steps = None, 1, None, 0
        if not self.mlp:
            self._pair = _session(2, self._dims)
            self._pair_row = _RowRunner(self._pair, self._dims[0][0], 2)
            self._single_row = _RowRunner(_session(1, self._dims), self._dims[0][0], 1)

    # ------------------------------------------------------------------ the cache

    def _edge(self, i):
        """The blended layers [(W (din, dout), b (dout,)), ...] at edge ``i``: taken from a
        cached neighbouring interval that holds it, else computed."""
        for k, half in (((i - 1) % self.bins, 1), (i, 0)):
            feeds = self._cache.get(k)
            if feeds is not None:
                feeds = feeds[0]
                return [(feeds[f"W{l}"][:, half * dout:(half + 1) * dout], feeds[f"B{l}"][half])
                        for l, (_, dout) in enumerate(self._dims)]
        return self._blend_at(i * self.sets / self.bins)      # the edge's spline position

    def _blend_at(self, p):
        """The blended layers [(W (din, dout), b (dout,)), ...] at spline position ``p``
        (direction * K / 2 pi)."""
        k = math.floor(p)
        t = p - k
        k %= self.sets
        self.fills += 1
        if t == 0.0:                             # the set's own direction: the set itself
            return [(side[k][:, dout:2 * dout], bb[k, 1]) for side, bb, _, dout in self._sets]
        c = catmull_rom(np.float64(t)).astype(np.float32)
        # einsum's own loop: one thread, unlike numpy's BLAS (see the module docstring)
        return [(np.einsum("j,ijk->ik", c, side[k].reshape(din, 4, dout)), c @ bb[k])
                for side, bb, din, dout in self._sets]

    def _point_weights(self, theta):
        """The single session's weight inputs blended exactly at ``theta`` (a ``_weights``
        pair)."""
        feeds = {}
        for l, (W, b) in enumerate(self._blend_at((theta % TWO_PI) * self.sets / TWO_PI)):
            feeds[f"W{l}"], feeds[f"B{l}"] = np.ascontiguousarray(W), b[None]
        return _weights(feeds)

    def _interval(self, i):
        """The pair session's weight inputs between edges i and i + 1 (cached, a
        ``_weights`` pair): per layer ``W{l}`` (din, 2 dout), the two edges' blends side by
        side, and ``B{l}`` (2, dout)."""
        cache = self._cache
        feeds = cache.get(i)
        if feeds is not None:
            cache.move_to_end(i)
            return feeds
        feeds = {}
        lo, hi = self._edge(i), self._edge((i + 1) % self.bins)
        for l, ((W0, b0), (W1, b1)) in enumerate(zip(lo, hi)):
            feeds[f"W{l}"] = np.concatenate([W0, W1], axis=1)
            feeds[f"B{l}"] = np.stack([b0, b1])
        cache[i] = weights = _weights(feeds)
        while len(cache) > self.max_entries:
            cache.popitem(last=False)
        return weights

    def _bin(self, direction):
        """(edge index (N,), fraction s (N,) float32) of directions in radians (any real
        value); of one direction, (index, s) as numbers."""
        if len(direction) == 1:
            u = (float(direction[0]) % TWO_PI) * (self.bins / TWO_PI)
            if not math.isfinite(u):
                return 0, math.nan                          # NaN out, as the model's
            i = math.floor(u)
            return i % self.bins, u - i
        d = np.asarray(direction, dtype=np.float64).reshape(-1)
        u = np.mod(d, TWO_PI) * (self.bins / TWO_PI)
        i = np.floor(u)
        return i.astype(np.int64) % self.bins, (u - i).astype(np.float32)

    # ------------------------------------------------------------------ prediction

    def _forward_row(self, x, d):
        if self.mlp:
            return super()._forward_row(x, d)
        theta = float(d[0])
        near = self._theta is not None and abs(theta - self._theta) <= POINT_TOL
        self._still = self._still + 1 if near else 1     # steps at this direction
        if not near:
            self._theta = theta
        if self._still >= SETTLE:                    # held: one set, blended at theta
            if self._point is None or abs(theta - self._point[0]) > POINT_TOL:
                self._point = (theta, self._point_weights(theta))
            self.point_steps += 1
            runner = self._single_row
            self._centre_into(runner, x, d)
            return runner.run(self._point[1])
        i, s = self._bin(d)
        if i not in self._cache:
            self._streak = self._streak + 1 if i == self._last else 1
            self._last = i
            if self._streak < SETTLE:                # moving: the exact blend, no fill
                self.exact_steps += 1
                return super()._forward_row(x, d)
        runner = self._pair_row
        self._centre_into(runner, x, d)
        s = np.float32(s)                       # as the batch's float32 fraction
        runner.c[0, 0], runner.c[0, 1] = 1.0 - s, s
        return runner.run(self._interval(i))

    def _forward(self, xn, d):
        if self.mlp:
            return super()._forward(xn, d)
        i, s = self._bin(d)
        c = np.empty((len(xn), 2), np.float32)
        c[:, 0] = 1.0 - s
        c[:, 1] = s
        y = np.empty((len(xn), self.out_dim), np.float32)
        for edge in np.unique(i):
            rows = np.flatnonzero(i == edge)
            y[rows] = self._run(self._pair, self._interval(int(edge)), xn[rows], c[rows])
        return y


def max_relative_deviation(exact, cached, rows=2048, seed=0):
    """The largest deviation of ``cached`` from ``exact`` over random inputs and directions,
    relative to the scale of the exact output: max over output columns of
    max |y_cached - y_exact| / std(y_exact) (std over the rows, per column).

    Inputs are drawn around the model's training statistics (mean + std * N(0, 1));
    directions are uniform on [0, 2 pi) plus the seam (0, just below 2 pi, 2 pi, -1e-6) and
    every set's own direction. Where ``cached`` computes only some ``outputs`` and ``exact``
    all (a Model), those columns of ``exact`` are compared.
    """
    rng = np.random.default_rng(seed)
    x = (cached.x_mean + cached.x_std * rng.standard_normal(
        (rows, exact.layout.in_dim))).astype(np.float32)
    K = max(int(cached.sets), 1)
    special = np.r_[0.0, np.nextafter(np.float32(TWO_PI), np.float32(0)), TWO_PI, -1e-6,
                    np.arange(K) * TWO_PI / K]
    d = np.r_[special, rng.uniform(0.0, TWO_PI, rows - len(special))].astype(np.float32)
    y = np.asarray(exact.predict(x, d), np.float64)
    if cached.outputs is not None and getattr(exact, "outputs", None) is None:
        y = y[:, cached.outputs]
    yc = np.asarray(cached.predict(x, d), np.float64)
    std = y.std(axis=0)
    std = np.maximum(std, 1e-9 * max(float(std.max()), 1e-30))
    return float((np.abs(yc - y).max(axis=0) / std).max())
