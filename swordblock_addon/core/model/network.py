"""The network in numpy: the grid-functioned network and its MLP baseline, one code path.

Three dense layers, in -> H -> H -> out, ELU between them, dropout on each layer's input while
training, inputs and outputs z-scored with the dataset's group-averaged statistics.

Grid network (``arch='direction'``, a grid-functioned network after Dehesa et al., ICML
2021): each layer has K x T weight sets on a grid over the strike direction (K sets at
theta_k = 2 pi k / K, cyclic) and the thrust (T levels at s_t = t / (T - 1) of [0, 1]; see
features.strike_thrust). For a direction theta, p = theta K / (2 pi), segment k = floor(p),
u = p - k, and the direction weights are the cyclic Catmull-Rom blend of the sets k-1, k,
k+1, k+2 (PFNN, Holden et al. 2017):
``w = a1 + u(a2/2 - a0/2) + u^2(a0 - 5a1/2 + 2a2 - a3/2) + u^3(3a1/2 - 3a2/2 + a3/2 - a0/2)``;
along the thrust, non-cyclic, the levels are blended linearly (hat functions
max(0, 1 - |s (T - 1) - t|), clamped to [0, 1]; T = 1: no thrust axis). A set's coefficient
is the product of its direction and thrust coefficients, so the 4 T sets of a segment blend
with weights that sum to 1. The blend is linear in the weights, so a layer's output is the
same blend of the sets' outputs (exact). Training computes it that way: a mini-batch is
sorted by segment, and for each segment's rows one GEMM multiplies the 4 T coefficient-scaled
copies of the input, side by side (n, 4 T din), with the sets stacked (4 T din, dout). The
sets are stored direction-major, set (k, t) at index k T + t, with three wrap-around copies
of the direction axis ((K + 3) T sets: K-1, 0 .. K-1, 0, 1) so that every segment's sets are
one contiguous block and the GEMM needs no gather. The same block gives the segment's input
gradient in one more; weight gradients go set by set (the rows that use set i, scaled by its
coefficient, times their output gradients: one GEMM written in place). With K = 4 a segment
uses every direction set, the model file's form (onnx_export.py); larger K does a fraction
4 / K of its flops.

MLP baseline (``arch='mlp'``): one weight set, the same layers, code and trainer. One set
alone would not be a fair baseline (it would not know the blend parameters, and have a
K T-th of the capacity), so the MLP gets them as three extra inputs (cos theta, sin theta,
thrust) and, unless ``hidden`` is given, a hidden width chosen so that its parameter count
matches the grid network's (1,862 for K T = 8, H = 512, 315 in, 297 out: 4.61 M parameters
each). That is the comparison the paper makes: the same capacity, with the parameters either
selecting weights or fed as inputs. ``evaluate`` compares the two in closed loop.
"""

import math

import numpy as np

ARCHES = ("direction", "mlp")
DEFAULT_HIDDEN = 512
DEFAULT_SETS = 4      # directions
DEFAULT_LEVELS = 2    # thrust levels: K T = 8 weight sets
LAYERS = 3
MLP_EXTRA = 3         # the MLP's extra inputs: cos and sin of the direction, the thrust


def catmull_rom(t):
    """Coefficients (..., 4) of the sets k-1, k, k+1, k+2 for the spline parameter ``t``."""
    return np.stack(catmull_rom_terms(t), axis=-1)


def catmull_rom_terms(t):
    """The four coefficients of ``catmull_rom`` as a tuple, for a float or an array ``t``
    (a float costs no numpy call: the live step's case)."""
    t2 = t * t
    t3 = t2 * t
    return (-0.5 * t + t2 - 0.5 * t3,
            1.0 - 2.5 * t2 + 1.5 * t3,
            0.5 * t + 2.0 * t2 - 1.5 * t3,
            -0.5 * t2 + 0.5 * t3)


def segments(direction, sets, dtype=np.float32):
    """(segment (N,) int64 in [0, sets), coefficients (N, 4)) of the blend at ``direction``.

    Any real direction is accepted (wrapped to [0, 2 pi)); the arithmetic is float32 like
    the ONNX graph's, so both pick the same segment.
    """
    theta = np.asarray(direction, dtype=np.float32).reshape(-1)
    two_pi = np.float32(2.0 * math.pi)
    wrapped = theta - two_pi * np.floor(theta / two_pi)
    p = wrapped * np.float32(sets / (2.0 * math.pi))
    k = np.floor(p)
    t = p - k
    return k.astype(np.int64) % sets, catmull_rom(t).astype(dtype)


def levels_of(thrust, levels, dtype=np.float32):
    """Coefficients (N, levels) of the thrust levels at ``thrust`` (clamped to [0, 1]): linear
    hat functions, float32 like the ONNX graph's."""
    s = np.clip(np.asarray(thrust, dtype=np.float32).reshape(-1), 0.0, 1.0)
    grid = np.arange(levels, dtype=np.float32)
    c = np.maximum(np.float32(0), np.float32(1) - np.abs(s[:, None] * np.float32(levels - 1) - grid))
    return c.astype(dtype)


def grid_blend(direction, thrust, sets, levels, dtype=np.float32):
    """(segment (N,), coefficients (N, 4 levels)) of the grid blend: the direction's four
    Catmull-Rom coefficients times the thrust levels', direction-major (j levels + t)."""
    seg, cr = segments(direction, sets, dtype)
    lv = levels_of(thrust, levels, dtype)
    if len(lv) != len(seg):
        raise ValueError(f"{len(seg)} directions but {len(lv)} thrusts")
    return seg, (cr[:, :, None] * lv[:, None, :]).reshape(len(seg), 4 * levels)


def blend_sets(sets_array, direction, thrust):
    """The blended weights at one direction and thrust, by definition: ``sets_array`` (K, T,
    ...) of the grid's sets, the Catmull-Rom blend over k of the linear blend over t."""
    K, T = sets_array.shape[:2]
    k, c = segments([direction], K, sets_array.dtype)
    idx = (k[0] + np.arange(-1, 3)) % K
    by_direction = np.tensordot(c[0], sets_array[idx], axes=1)          # (T, ...)
    return np.tensordot(levels_of([thrust], T, sets_array.dtype)[0], by_direction, axes=1)


def parameter_count(weight_sets, net_in, hidden, out_dim):
    """Trainable parameters of ``weight_sets`` sets of the three layers net_in -> hidden ->
    hidden -> out_dim (weights and biases)."""
    return weight_sets * (net_in * hidden + hidden + hidden * hidden + hidden
                          + hidden * out_dim + out_dim)


def mlp_hidden_for(in_dim, out_dim, hidden=DEFAULT_HIDDEN, sets=DEFAULT_SETS,
                   levels=DEFAULT_LEVELS):
    """Hidden width of an MLP (with the 3 blend inputs) with the grid net's parameters."""
    target = parameter_count(sets * levels, in_dim, hidden, out_dim)
    # h^2 + (in + 3 + 1 + 1 + out) h + out = target
    b = in_dim + MLP_EXTRA + 2 + out_dim
    return int(round((-b + math.sqrt(b * b + 4 * (target - out_dim))) / 2))


def _elu(z, out):
    np.minimum(z, 0.0, out=out)
    np.expm1(out, out=out)
    np.copyto(out, z, where=z > 0)
    return out


class Network:
    """Weights, forward and backward of either architecture.

    ``W[l]`` has shape (S, din, dout) and ``b[l]`` (S, dout), S = (K + 3) T for the grid
    network (direction-major, wrap-around copies, see the module docstring), 1 for the MLP.
    ``sets(l)`` gives the K T canonical sets. Statistics: ``x_mean, x_std`` (in_dim,),
    ``y_mean, y_std`` (out_dim,).
    """

    def __init__(self, arch, in_dim, out_dim, *, hidden=None, sets=None, levels=None,
                 x_mean=None, x_std=None, y_mean=None, y_std=None, seed=0, dtype=np.float32):
        if arch not in ARCHES:
            raise ValueError(f"unknown architecture {arch!r}")
        self.arch = arch
        self.in_dim, self.out_dim = int(in_dim), int(out_dim)
        self.dtype = np.dtype(dtype)
        if arch == "direction":
            self.K = int(sets or DEFAULT_SETS)
            self.T = int(levels or DEFAULT_LEVELS)
            self.hidden = int(hidden or DEFAULT_HIDDEN)
            self.taps, self.offset = 4 * self.T, 1
        else:
            self.K = self.T = 1
            self.hidden = int(hidden or mlp_hidden_for(in_dim, out_dim))
            self.taps, self.offset = 1, 0
        if self.K < 1 or self.T < 1:
            raise ValueError(f"a network needs at least one set and level, not {self.K}, {self.T}")
        self.direction_taps = self.taps // self.T
        self.stored = (self.K + self.direction_taps - 1) * self.T
        self.x_mean = np.zeros(in_dim, np.float32) if x_mean is None else np.asarray(x_mean, np.float32)
        self.x_std = np.ones(in_dim, np.float32) if x_std is None else np.asarray(x_std, np.float32)
        self.y_mean = np.zeros(out_dim, np.float32) if y_mean is None else np.asarray(y_mean, np.float32)
        self.y_std = np.ones(out_dim, np.float32) if y_std is None else np.asarray(y_std, np.float32)
        rng = np.random.default_rng(seed)
        self.W, self.b = [], []
        for din, dout in self.dims:
            # The sets start equal (the network starts as one MLP) and specialise with data.
            bound = math.sqrt(6.0 / (din + dout))
            w = rng.uniform(-bound, bound, (din, dout)).astype(self.dtype)
            self.W.append(np.repeat(w[None], self.stored, axis=0))
            self.b.append(np.zeros((self.stored, dout), self.dtype))
        self.dW = [np.zeros_like(w) for w in self.W]
        self.db = [np.zeros_like(b) for b in self.b]
        self._cache = None

    @property
    def net_in(self):
        """Width of the first layer's input (the MLP adds cos, sin of the direction, thrust)."""
        return self.in_dim + (MLP_EXTRA if self.arch == "mlp" else 0)

    @property
    def dims(self):
        """((din, dout) per layer)."""
        H = self.hidden
        return ((self.net_in, H), (H, H), (H, self.out_dim))

    def num_parameters(self):
        """Trainable parameters (canonical sets only)."""
        return parameter_count(self.count, self.net_in, self.hidden, self.out_dim)

    @property
    def count(self):
        """Canonical weight sets, K T."""
        return self.K * self.T

    # ---- parameters ----
    def _canonical(self):
        return slice(self.offset * self.T, (self.offset + self.K) * self.T)

    def sets(self, layer):
        """(W (K T, din, dout), b (K T, dout)) canonical views of one layer, set (k, t) at
        k T + t."""
        c = self._canonical()
        return self.W[layer][c], self.b[layer][c]

    def parameters(self):
        """Canonical parameter views and their gradient views, for the optimiser."""
        out = []
        c = self._canonical()
        for l in range(LAYERS):
            out.append((self.W[l][c], self.dW[l][c]))
            out.append((self.b[l][c], self.db[l][c]))
        return out

    def _copies(self):
        """Pairs (stored index, canonical stored index) of the wrap-around copies."""
        o, K, T = self.offset, self.K, self.T
        return [(m * T + t, (o + (m - o) % K) * T + t)
                for m in range(self.stored // T) if not o <= m < o + K for t in range(T)]

    def sync(self):
        """Refresh the wrap-around copies from the canonical sets (after an update)."""
        for m, src in self._copies():
            for arrays in (self.W, self.b):
                for a in arrays:
                    a[m] = a[src]

    def state(self):
        """A dict of arrays: canonical sets, statistics and the shape description."""
        out = {"arch": np.array(self.arch), "in_dim": np.array(self.in_dim),
               "out_dim": np.array(self.out_dim), "hidden": np.array(self.hidden),
               "sets": np.array(self.K), "levels": np.array(self.T),
               "x_mean": self.x_mean, "x_std": self.x_std,
               "y_mean": self.y_mean, "y_std": self.y_std}
        for l in range(LAYERS):
            W, b = self.sets(l)
            out[f"W{l}"], out[f"b{l}"] = W.copy(), b.copy()
        return out

    @classmethod
    def from_state(cls, state, dtype=np.float32):
        """The network stored by ``state()``."""
        net = cls(str(state["arch"]), int(state["in_dim"]), int(state["out_dim"]),
                  hidden=int(state["hidden"]), sets=int(state["sets"]),
                  levels=int(state["levels"]),
                  x_mean=state["x_mean"], x_std=state["x_std"], y_mean=state["y_mean"],
                  y_std=state["y_std"], dtype=dtype)
        net.load_weights(state)
        return net

    def load_weights(self, state):
        """Copy the layers' sets from a ``state()`` dict."""
        for l in range(LAYERS):
            W, b = self.sets(l)
            W[...] = state[f"W{l}"]
            b[...] = state[f"b{l}"]
        self.sync()

    # ---- data preparation ----
    def normalise(self, x, direction, thrust):
        """Network input (N, net_in) from raw features, directions and thrusts."""
        xn = ((np.asarray(x, np.float32) - self.x_mean) / self.x_std).astype(self.dtype)
        if self.arch == "mlp":
            d = np.asarray(direction, np.float64).reshape(-1, 1)
            s = np.clip(np.asarray(thrust, np.float32).reshape(-1, 1), 0.0, 1.0)
            xn = np.concatenate([xn, np.cos(d).astype(self.dtype), np.sin(d).astype(self.dtype),
                                 s.astype(self.dtype)], axis=1)
        return xn

    def blend_of(self, direction, thrust):
        """(segment (N,), coefficients (N, taps)) of each sample."""
        if self.arch == "mlp":
            n = np.asarray(direction).reshape(-1).shape[0]
            return np.zeros(n, np.int64), np.ones((n, 1), self.dtype)
        return grid_blend(direction, thrust, self.K, self.T, self.dtype)

    # ---- forward / backward ----
    def forward(self, xn, seg, coef, *, dropout=0.0, rng=None, keep=False):
        """Normalised output (N, out) for rows sorted by ``seg`` (ascending).

        ``dropout``: the probability of zeroing each layer's input (inverted dropout, needs
        ``rng``); ``keep`` stores what ``backward`` needs.
        """
        N = xn.shape[0]
        bounds = np.searchsorted(seg, np.arange(self.K + 1))
        groups = [(k, bounds[k], bounds[k + 1]) for k in range(self.K) if bounds[k + 1] > bounds[k]]
        h = xn
        cache = []
        for l, (din, dout) in enumerate(self.dims):
            mask = None
            if dropout > 0:
                mask = (rng.random(h.shape, dtype=np.float32) >= dropout).astype(self.dtype)
                mask *= self.dtype.type(1.0 / (1.0 - dropout))
                h = h * mask
            if self.taps == 1:
                xs = h
            else:
                xs = (h[:, None, :] * coef[:, :, None]).reshape(N, self.taps * din)
            z = np.empty((N, dout), self.dtype)
            for k, s, e in groups:
                at = k * self.T
                block = self.W[l][at:at + self.taps].reshape(self.taps * din, dout)
                np.dot(xs[s:e], block, out=z[s:e])
                z[s:e] += coef[s:e] @ self.b[l][at:at + self.taps]
            if l < LAYERS - 1:
                a = _elu(z, np.empty_like(z))
            else:
                a = z
            if keep:
                cache.append((h, mask, z, a))
            h = a
        self._cache = (groups, seg, coef, cache) if keep else None
        return h

    def _set_coefficients(self, seg, coef):
        """Sparse (N, K T) matrix: the coefficient of each canonical set in each row's blend."""
        N, T = len(seg), self.T
        C = np.zeros((N, self.count), self.dtype)
        rows = np.arange(N)
        for j in range(self.direction_taps):
            k = (seg - self.offset + j) % self.K
            for t in range(T):
                np.add.at(C, (rows, k * T + t), coef[:, j * T + t])
        return C

    def backward(self, dy):
        """Gradients (into ``dW``, ``db``, canonical sets) of a loss with d loss / d y = dy.

        Weight gradients go set by set, dW_i = (C_i h)^T grad over the rows whose blend uses
        set i, written in place (no accumulation); input gradients go segment by segment.
        """
        groups, seg, coef, cache = self._cache
        C = self._set_coefficients(seg, coef) if self.taps > 1 else None
        users = [np.flatnonzero(C[:, i]) for i in range(self.count)] if C is not None else None
        o = self.offset * self.T
        grad = dy
        for l in reversed(range(LAYERS)):
            din, dout = self.dims[l]
            h, mask, z, a = cache[l]
            if l < LAYERS - 1:  # ELU': 1 where z > 0, else a + 1
                grad = grad * np.where(z > 0, self.dtype.type(1), a + 1)
            if C is None:
                np.dot(h.T, grad, out=self.dW[l][0])
                np.sum(grad, axis=0, out=self.db[l][0])
            else:
                for i, rows in enumerate(users):
                    if len(rows) == 0:
                        self.dW[l][o + i] = 0
                        self.db[l][o + i] = 0
                        continue
                    c = C[rows, i:i + 1]
                    g = grad[rows]
                    np.dot((h[rows] * c).T, g, out=self.dW[l][o + i])
                    np.dot(c[:, 0], g, out=self.db[l][o + i])
            if l == 0:
                break
            if C is None:
                grad = grad @ self.W[l][0].T
            else:
                dxs = np.empty((grad.shape[0], self.taps * din), self.dtype)
                for k, s, e in groups:
                    at = k * self.T
                    block = self.W[l][at:at + self.taps].reshape(self.taps * din, dout)
                    np.dot(grad[s:e], block.T, out=dxs[s:e])
                grad = np.einsum("nj,njd->nd", coef, dxs.reshape(-1, self.taps, din))
            if mask is not None:
                grad = grad * mask
        self._cache = None

    def predict_normalised(self, xn, direction, thrust):
        """Normalised output for normalised input rows in any order (no dropout)."""
        seg, coef = self.blend_of(direction, thrust)
        order = np.argsort(seg, kind="stable")
        y = self.forward(np.ascontiguousarray(xn[order]), seg[order], coef[order])
        out = np.empty_like(y)
        out[order] = y
        return out

    def predict(self, x, direction, thrust):
        """Raw output (N, out_dim) float32 for raw features (N, in_dim), directions and
        thrusts (N,)."""
        y = self.predict_normalised(self.normalise(x, direction, thrust), direction, thrust)
        return (y * self.y_std + self.y_mean).astype(np.float32)
