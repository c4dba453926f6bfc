"""The ONNX model: onnxruntime equals the numpy network; the loader refuses bad files."""

import dataclasses
import math
import os
import pathlib

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.model.file import Model, bundled_model_path
from swordblock_addon.core.model.network import Network
from swordblock_addon.core.model.onnx_export import FORMAT_VERSION, build_model, export_onnx
from swordblock_addon.core.motion import features


@pytest.fixture(scope="module")
def layout():
    from swordblock_addon.core.generate.sparring import generate_session
    return features.Layout.for_take(generate_session(0.1, 0, 30.0)[0])


def random_net(arch, layout, seed=0, hidden=None):
    """A network with independent random sets (trained sets start equal) of ``layout``."""
    rng = np.random.default_rng(seed)
    din, dout = layout.in_dim, layout.out_dim
    hidden = hidden or (40 if arch == "direction" else 90)
    net = Network(arch, din, dout, hidden=hidden, sets=4, levels=2,
                  x_mean=rng.normal(size=din), x_std=rng.uniform(0.2, 3, din),
                  y_mean=rng.normal(size=dout), y_std=rng.uniform(0.2, 3, dout))
    for l in range(3):
        W, b = net.sets(l)
        W[...] = rng.normal(scale=1.5 / math.sqrt(W.shape[1]), size=W.shape)
        b[...] = rng.normal(scale=0.3, size=b.shape)
    net.sync()
    return net


def _directions(rng, n):
    eps = np.float32(1e-6)
    special = np.array([0, eps, -eps, 2 * math.pi, 2 * math.pi - 1e-4,
                        np.nextafter(np.float32(2 * math.pi), 0), -math.pi, -20.5, 40.0,
                        2 * math.pi * 3 / 8, 1e3], np.float32)
    return np.concatenate([special, rng.uniform(-4 * math.pi, 4 * math.pi, n - len(special))]
                          ).astype(np.float32)


@pytest.mark.parametrize("arch", ["direction", "mlp"])
def test_onnxruntime_equals_numpy(arch, layout, tmp_path):
    net = random_net(arch, layout)
    path = tmp_path / "m.onnx"
    export_onnx(net, layout, path, {"val_loss": 0.5})
    onnx.checker.check_model(onnx.load(str(path)))
    model = Model.load(path)
    rng = np.random.default_rng(1)
    n = 1100          # more than one onnxruntime chunk (model.PREDICT_CHUNK)
    x = (rng.normal(size=(n, layout.in_dim)) * net.x_std + net.x_mean).astype(np.float32)
    d = _directions(rng, n)
    s = rng.uniform(-0.3, 1.3, n).astype(np.float32)    # clamped to [0, 1] in both
    s[:4] = [0.0, 1.0, 0.5, 1e-7]
    expect = net.predict(x, d, s)
    got = model.predict(x, d, s)
    scale = np.abs(expect).max()
    assert np.abs(got - expect).max() <= 1e-5 * scale
    # The thrust matters (the grid's two levels differ) ...
    if arch == "direction":
        other = model.predict(x[:50], d[:50], 1.0 - np.clip(s[:50], 0, 1))
        assert np.abs(other - expect[:50]).max() > 1e-2 * scale
    # ... and batch 1 (the controller's case) gives the same rows.
    for i in (0, 3, 5, 17):
        one = model.predict(x[i:i + 1], d[i:i + 1], s[i:i + 1])
        assert np.abs(one[0] - expect[i]).max() <= 1e-5 * scale


def test_metadata_describes_the_model(layout, tmp_path):
    net = random_net("direction", layout)
    export_onnx(net, layout, tmp_path / "m.onnx", {"val_loss": 0.25, "epoch": 3})
    model = Model.load(tmp_path / "m.onnx")
    assert model.layout == layout
    assert (model.arch, model.sets, model.levels, model.hidden) == ("direction", 4, 2, 40)
    assert model.meta["training"] == {"val_loss": 0.25, "epoch": 3}
    assert float(model.meta["fps"]) == 30.0
    proto = onnx.load(str(tmp_path / "m.onnx"))
    assert proto.opset_import[0].version >= 17
    assert [i.name for i in proto.graph.input] == ["features", "direction", "thrust"]
    assert [o.name for o in proto.graph.output] == ["prediction"]


def test_missing_and_corrupt_files(layout, tmp_path):
    with pytest.raises(SwordBlockError, match="does not exist"):
        Model.load(tmp_path / "none.onnx")
    text = tmp_path / "text.onnx"
    text.write_text("hello, not a model")
    with pytest.raises(SwordBlockError, match="not an ONNX file or is damaged"):
        Model.load(text)
    export_onnx(random_net("direction", layout), layout, tmp_path / "good.onnx")
    data = (tmp_path / "good.onnx").read_bytes()
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(SwordBlockError, match="damaged"):
        Model.load(cut)


def test_foreign_onnx_is_refused(tmp_path):
    graph = helper.make_graph(
        [helper.make_node("Relu", ["x"], ["y"])], "other",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3])])
    path = tmp_path / "foreign.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    with pytest.raises(SwordBlockError, match="not a SwordBlock model"):
        Model.load(path)


def test_newer_format_is_refused(layout, tmp_path):
    proto = build_model(random_net("mlp", layout), layout.to_json())
    for p in proto.metadata_props:
        if p.key == "format_version":
            p.value = str(FORMAT_VERSION + 1)
    path = tmp_path / "new.onnx"
    onnx.save(proto, str(path))
    with pytest.raises(SwordBlockError, match="newer than this SwordBlock reads"):
        Model.load(path)


def test_older_format_is_refused_naming_both_versions(layout, tmp_path):
    # a format 1 model (direction only, no thrust input) is refused before it runs
    proto = build_model(random_net("direction", layout), layout.to_json())
    for p in proto.metadata_props:
        if p.key == "format_version":
            p.value = "1"
    path = tmp_path / "old.onnx"
    onnx.save(proto, str(path))
    with pytest.raises(SwordBlockError, match=f"format version 1, older than this SwordBlock "
                                              rf"reads \({FORMAT_VERSION}: a thrust input"):
        Model.load(path)


def test_fits_names_what_differs(layout, tmp_path):
    export_onnx(random_net("direction", layout), layout, tmp_path / "m.onnx")
    model = Model.load(tmp_path / "m.onnx")
    assert model.fits(layout) is None
    last = layout.joint_names[-1]
    renamed = dataclasses.replace(layout, joint_names=layout.joint_names[:-1] + ("sword_hand",))
    with pytest.raises(SwordBlockError, match=f"{last} vs sword_hand"):
        model.fits(renamed)
    with pytest.raises(SwordBlockError, match="fps"):
        model.fits(dataclasses.replace(layout, fps=60.0))


def test_bundled_model_lives_in_the_checkouts_assets():
    path = bundled_model_path()
    top = pathlib.Path(features.__file__).resolve().parents[3]
    assert path == str(top / "assets" / "model.onnx")
    if os.path.exists(path):
        Model.load(path)
