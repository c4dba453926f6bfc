"""Export a trained network as one self-contained ONNX graph (opset 17).

Inputs ``features`` [N, in_dim] float32 (raw), ``direction`` [N] float32 (radians, any
real value; features.strike_direction) and ``thrust`` [N] float32 (0 a cut .. 1 a thrust,
clamped to [0, 1]; features.strike_thrust); output ``prediction`` [N, out_dim] float32
(raw). Everything is in the graph: z-scoring, the grid blend, the three layers and
de-normalisation, so a game engine needs nothing else. ``metadata_props`` carry the layout
JSON and the model's description (``sets`` K directions, ``levels`` T thrust levels).

The blend in the graph: wrapped = d - 2 pi floor(d / 2 pi), p = wrapped K / (2 pi),
k = floor(p), u = p - k; the Catmull-Rom coefficients are [1, u, u^2, u^3] @ M; a OneHot
spreads them over the K directions, giving a sparse (N, K) matrix (a segment index of K,
from float rounding just below 2 pi, wraps to 0 where u is 0: the same weights). The thrust
levels' coefficients are max(0, 1 - |clip(s, 0, 1) (T - 1) - t|) (N, T); their outer
product with the direction's, (N, K T), is the coefficient matrix C of the sets, set (k, t)
at k T + t (network.py's order).

Each layer then multiplies the coefficient-scaled input copies side by side, (N, K T din),
with all K T sets stacked, (K T din, dout): one MatMul, exact (the zero coefficients add
exact zeros), whatever N is, with only the operators every runtime has (no ``If``, no
per-row gather of weights, which would cost N copies of them). The add-on runs this graph
as it is for the live drive and the bake (core/model/file.Model), so a game engine running
the file gets the add-on's behaviour and speed.
"""

import json
import math

import numpy as np

from ..files import write_bytes
from .network import LAYERS

FORMAT = "swordblock-model"
FORMAT_VERSION = 2   # 2: the thrust input and the grid of direction x thrust sets
OPSET = 17
INPUT, DIRECTION, THRUST, OUTPUT = "features", "direction", "thrust", "prediction"

# Rows: powers 1, t, t^2, t^3; columns: sets k-1, k, k+1, k+2 (see network.catmull_rom).
SPLINE = np.array([[0.0, 1.0, 0.0, 0.0],
                   [-0.5, 0.0, 0.5, 0.0],
                   [1.0, -2.5, 2.0, -0.5],
                   [-0.5, 1.5, -1.5, 0.5]], np.float32)


class _Graph:
    """A small builder: nodes and initializers with generated names."""

    def __init__(self):
        from onnx import numpy_helper
        self._numpy_helper = numpy_helper
        self.nodes, self.inits = [], []

    def const(self, name, value):
        self.inits.append(self._numpy_helper.from_array(np.asarray(value), name))
        return name

    def axes(self, *axes):
        return self.const(f"axes_{len(self.inits)}", np.array(axes, np.int64))

    def op(self, op_type, *inputs, out=None, **attrs):
        from onnx import helper
        out = out or f"{op_type.lower()}_{len(self.nodes)}"
        self.nodes.append(helper.make_node(op_type, list(inputs), [out], **attrs))
        return out


def build_model(net, layout_json, meta=None):
    """The onnx.ModelProto of ``net`` (a network.Network) with its metadata."""
    import onnx
    from onnx import TensorProto, helper

    g = _Graph()
    x = g.op("Div", g.op("Sub", INPUT, g.const("x_mean", net.x_mean)), g.const("x_std", net.x_std))
    d = g.op("Unsqueeze", DIRECTION, g.axes(1))                                  # (N, 1)
    s = g.op("Clip", g.op("Unsqueeze", THRUST, g.axes(1)), g.const("zero", np.float32(0)),
             g.const("one", np.float32(1)))                                      # (N, 1)
    if net.arch == "mlp":
        x = g.op("Concat", x, g.op("Cos", d), g.op("Sin", d), s, axis=1)
    else:
        K, T = net.K, net.T
        two_pi = g.const("two_pi", np.float32(2.0 * math.pi))
        wrapped = g.op("Sub", d, g.op("Mul", two_pi, g.op("Floor", g.op("Div", d, two_pi))))
        p = g.op("Mul", wrapped, g.const("sets_per_radian", np.float32(K / (2.0 * math.pi))))
        k = g.op("Floor", p)
        t = g.op("Sub", p, k)
        t2 = g.op("Mul", t, t)
        t3 = g.op("Mul", t2, t)
        ones = g.op("Add", g.op("Mul", t, "zero"), "one")
        powers = g.op("Concat", ones, t, t2, t3, axis=1)                         # (N, 4)
        coef = g.op("MatMul", powers, g.const("spline", SPLINE))                 # (N, 4)
        taps = g.const("taps", np.array([K - 1, K, K + 1, K + 2], np.int64))     # k-1 .. k+2, >= 0
        idx = g.op("Mod", g.op("Add", g.op("Cast", k, to=TensorProto.INT64), taps),
                   g.const("sets", np.array(K, np.int64)))                       # (N, 4)
        onehot = g.op("OneHot", idx, g.const("depth", np.array(K, np.int64)),
                      g.const("onehot_values", np.array([0.0, 1.0], np.float32)), axis=-1)
        Cd = g.op("ReduceSum", g.op("Mul", onehot, g.op("Unsqueeze", coef, g.axes(2))),
                  g.axes(1), keepdims=0)                                         # (N, K)
        hat = g.op("Sub", g.op("Mul", s, g.const("levels_span", np.float32(T - 1))),
                   g.const("level_grid", np.arange(T, dtype=np.float32)))        # (N, T)
        Ct = g.op("Relu", g.op("Sub", "one", g.op("Abs", hat)))                  # (N, T)
        C = g.op("Reshape", g.op("Mul", g.op("Unsqueeze", Cd, g.axes(2)),
                                 g.op("Unsqueeze", Ct, g.axes(1))),
                 g.const("sets_shape", np.array([-1, K * T], np.int64)))         # (N, K T)
        C3 = g.op("Unsqueeze", C, g.axes(2))                                     # (N, K T, 1)
    h = x
    for l in range(LAYERS):
        W, b = net.sets(l)
        din, dout = W.shape[1:]
        if net.arch == "mlp":
            z = g.op("Add", g.op("MatMul", h, g.const(f"W{l}", W[0].astype(np.float32))),
                     g.const(f"b{l}", b[0].astype(np.float32)))
        else:
            xs = g.op("Mul", C3, g.op("Unsqueeze", h, g.axes(1)))              # (N, K T, din)
            xs = g.op("Reshape", xs, g.const(f"shape{l}", np.array([-1, K * T * din], np.int64)))
            stacked = np.ascontiguousarray(W.reshape(K * T * din, dout), np.float32)
            z = g.op("Add", g.op("MatMul", xs, g.const(f"W{l}", stacked)),
                     g.op("MatMul", C, g.const(f"b{l}", b.astype(np.float32))))
        h = g.op("Elu", z, alpha=1.0) if l < LAYERS - 1 else z
    g.op("Add", g.op("Mul", h, g.const("y_std", net.y_std)), g.const("y_mean", net.y_mean),
         out=OUTPUT)

    graph = helper.make_graph(
        g.nodes, "swordblock",
        [helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["N", net.in_dim]),
         helper.make_tensor_value_info(DIRECTION, TensorProto.FLOAT, ["N"]),
         helper.make_tensor_value_info(THRUST, TensorProto.FLOAT, ["N"])],
        [helper.make_tensor_value_info(OUTPUT, TensorProto.FLOAT, ["N", net.out_dim])],
        g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="swordblock", ir_version=8)
    props = {"format": FORMAT, "format_version": str(FORMAT_VERSION), "layout": layout_json,
             "arch": net.arch, "sets": str(net.K), "levels": str(net.T),
             "hidden": str(net.hidden),
             "in_dim": str(net.in_dim), "out_dim": str(net.out_dim),
             "fps": str(json.loads(layout_json).get("fps", "")),
             "training": json.dumps(meta or {}, sort_keys=True)}
    helper.set_model_props(model, props)
    onnx.checker.check_model(model)
    return model


def export_onnx(net, layout, path, meta=None):
    """Write ``net`` as a self-contained model file at ``path`` (atomically).

    ``layout``: a features.Layout (or its JSON); ``meta``: a JSON-able dict of training
    figures stored under the ``training`` metadata key.
    """
    layout_json = layout if isinstance(layout, str) else layout.to_json()
    model = build_model(net, layout_json, meta)
    write_bytes(path, model.SerializeToString())
    return path
