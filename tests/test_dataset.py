"""Dataset file: round trips, append, refusals, atomic writes, group stats (core only)."""

import json
import os
import zipfile

import numpy as np
import pytest
from test_features import _tiny_take, make_take

from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.motion import dataset as dsm
from swordblock_addon.core.motion import features as ft

quiet = lambda *args: None  # noqa: E731  (report)


def _assert_takes_equal(a, b):
    assert (a.name, a.fps, tuple(a.joint_names), a.roles, a.source) == \
        (b.name, b.fps, tuple(b.joint_names), b.roles, b.source)
    for key in dsm.RAW_KEYS:
        x, y = np.asarray(getattr(a, key)), np.asarray(getattr(b, key))
        assert x.dtype == y.dtype and x.shape == y.shape, key
        np.testing.assert_array_equal(x, y, err_msg=key)


def test_group_stats_by_hand():
    M = np.array([[0.0, 0.0, 5.0, 1.0], [2.0, 4.0, 5.0, 1.0]])
    mean, std = dsm.group_stats(M, (("a", 0, 2), ("b", 2, 3), ("c", 3, 4)))
    np.testing.assert_allclose(mean, [1, 2, 5, 1])
    # per-feature stds 1 and 2 share their group's mean 1.5; constant groups get the floor
    np.testing.assert_allclose(std, [1.5, 1.5, dsm.STD_FLOOR, dsm.STD_FLOOR])
    assert mean.dtype == std.dtype == np.float32


def test_from_takes_save_load_round_trip(tmp_path):
    takes = [make_take(30, seed=1, name="a"), make_take(20, seed=2, name="b")]
    messages = []
    ds = dsm.Dataset.from_takes(takes, report=lambda kind, msg: messages.append(msg))
    assert len(messages) == 2 and "take 'a'" in messages[0]
    assert ds.X.shape == (23 + 13, 315) and ds.Y.shape == (36, 297)
    np.testing.assert_array_equal(ds.take, [0] * 23 + [1] * 13)
    np.testing.assert_array_equal(ds.row, list(range(6, 29)) + list(range(6, 19)))
    X1, Y1, d1, s1, _ = ft.take_features(takes[1])
    np.testing.assert_array_equal(ds.X[ds.take == 1], X1)
    # stats computed a second way: std of each feature, averaged over the group
    sl = ds.layout.group("inputs", "joint_pos")
    assert ds.x_std[sl][0] == pytest.approx(ds.X[:, sl].astype(np.float64).std(axis=0).mean(), rel=1e-5)
    np.testing.assert_allclose(ds.y_mean, ds.Y.mean(axis=0), rtol=1e-5, atol=1e-6)

    path = tmp_path / "data.npz"
    ds.save(path)
    assert sorted(os.listdir(tmp_path)) == ["data.npz"]          # no temporary left behind
    back = dsm.Dataset.load(path)
    np.testing.assert_array_equal(ds.thrust[ds.take == 1], s1)
    for key in ("X", "Y", "direction", "thrust", "take", "row", "x_mean", "x_std", "y_mean",
                "y_std"):
        np.testing.assert_array_equal(getattr(back, key), getattr(ds, key), err_msg=key)
    assert back.X.dtype == np.float32 and back.take.dtype == np.int32
    assert back.layout == ds.layout
    for a, b in zip(back.takes, takes):
        _assert_takes_equal(a, b)
    # the rebuilt takes give the very same features
    np.testing.assert_array_equal(ft.take_features(back.takes[0])[0], ds.X[ds.take == 0])
    meta = back.meta
    assert meta["format"] == "swordblock-dataset" and meta["version"] == 2
    assert meta["blender_version"] == "5.0.1" and meta["created"]
    assert meta["takes"][1] == {"name": "b", "fps": 30.0, "rows": 20, "frames": [1.0, 39.0],
                                "roles": takes[1].roles, "source": takes[1].source}
    with np.load(path) as npz:                                  # the stored layout, as JSON
        assert json.loads(str(npz["meta"]))["layout"] == json.loads(ds.layout.to_json())
        assert npz["take1/joints"].shape == (20, 24, 4, 4)


def test_append_takes(tmp_path):
    path = tmp_path / "data.npz"
    first = make_take(20, seed=1, name="a")
    dsm.Dataset.from_takes([first], report=quiet).save(path)
    created = dsm.Dataset.load(path).meta["created"]
    more = make_take(25, seed=2, name="b")
    ds = dsm.append_takes(path, [more], report=quiet)
    back = dsm.Dataset.load(path)
    assert [t.name for t in back.takes] == ["a", "b"] and len(back) == 13 + 18
    assert back.meta["created"] == created and "modified" in back.meta
    direct = dsm.Dataset.from_takes([first, more], report=quiet)
    np.testing.assert_array_equal(back.X, direct.X)
    np.testing.assert_array_equal(back.y_std, direct.y_std)
    np.testing.assert_array_equal(ds.take, direct.take)
    _assert_takes_equal(back.takes[1], more)


def test_append_refuses_layout_mismatch_and_keeps_file(tmp_path):
    path = tmp_path / "data.npz"
    dsm.Dataset.from_takes([make_take(20)], report=quiet).save(path)
    before = path.read_bytes()
    with pytest.raises(SwordBlockError, match=r"joint names differ: dataset has 24 joints \(Hips, .*"
                                              r"take 'tiny' has 3 \(LFoot, RFoot, Body\)"):
        dsm.append_takes(path, [_tiny_take()], report=quiet)
    with pytest.raises(SwordBlockError, match="fps differ: dataset is at 30 fps, take 'fast' at 60"):
        dsm.append_takes(path, [make_take(20, fps=60.0, name="fast")], report=quiet)
    assert path.read_bytes() == before
    with pytest.raises(SwordBlockError, match="take 'tiny' has 3"):
        dsm.Dataset.from_takes([make_take(20), _tiny_take()], report=quiet)


def test_load_refuses_bad_files(tmp_path):
    good = tmp_path / "good.npz"
    dsm.Dataset.from_takes([make_take(12)], report=quiet).save(good)
    with pytest.raises(SwordBlockError, match=r"missing\.npz not found"):
        dsm.Dataset.load(tmp_path / "missing.npz")
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    with pytest.raises(SwordBlockError, match=r"notes\.txt is not a \.npz file"):
        dsm.Dataset.load(text)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(SwordBlockError, match=r"cut\.npz is damaged"):
        dsm.Dataset.load(cut)
    plain = tmp_path / "plain.npz"
    np.savez(plain, X=np.zeros(3))
    with pytest.raises(SwordBlockError, match=r"plain\.npz is not a SwordBlock dataset"):
        dsm.Dataset.load(plain)

    def rewrite(name, change_meta=None, drop=None):
        out = tmp_path / name
        with np.load(good) as npz:
            arrays = {k: npz[k] for k in npz.files if k != drop}
        meta = json.loads(str(arrays["meta"]))
        if change_meta:
            change_meta(meta)
        arrays["meta"] = np.array(json.dumps(meta))
        np.savez(out, **arrays)
        return out

    with pytest.raises(SwordBlockError, match=r"foreign\.npz is not a SwordBlock dataset \(format 'other'\)"):
        dsm.Dataset.load(rewrite("foreign.npz", lambda m: m.update(format="other")))
    with pytest.raises(SwordBlockError, match=r"newer\.npz has version 3, newer"):
        dsm.Dataset.load(rewrite("newer.npz", lambda m: m.update(version=3)))
    # version 1 (no thrusts) is refused naming both versions
    with pytest.raises(SwordBlockError, match=r"older\.npz has version 1, older than this "
                                              r"SwordBlock reads \(2: with each example's thrust"):
        dsm.Dataset.load(rewrite("older.npz", lambda m: m.update(version=1), drop="thrust"))
    with pytest.raises(SwordBlockError, match=r"noX\.npz is damaged or incomplete"):
        dsm.Dataset.load(rewrite("noX.npz", drop="X"))
    with pytest.raises(SwordBlockError, match=r"noraw\.npz is damaged or incomplete"):
        dsm.Dataset.load(rewrite("noraw.npz", drop="take0/joints"))
    with pytest.raises(SwordBlockError, match=r"badlayout\.npz: feature layout"):
        dsm.Dataset.load(rewrite("badlayout.npz", lambda m: m["layout"].update(inputs=[])))
    def rewrite_array(name, key, value):
        out = tmp_path / name
        with np.load(good) as npz:
            arrays = {k: npz[k] for k in npz.files}
        arrays[key] = value
        np.savez(out, **arrays)
        return out

    with pytest.raises(SwordBlockError, match=r"shortY\.npz is damaged: arrays Y do not fit"):
        dsm.Dataset.load(rewrite_array("shortY.npz", "Y", np.zeros((4, 297), np.float32)))
    with pytest.raises(SwordBlockError, match=r"badrow\.npz is damaged: its examples name"):
        dsm.Dataset.load(rewrite_array("badrow.npz", "row", np.arange(5, dtype=np.int32) + 7))
    with pytest.raises(SwordBlockError, match=r"badtake\.npz is damaged: its examples name"):
        dsm.Dataset.load(rewrite_array("badtake.npz", "take", np.ones(5, np.int32)))
    with pytest.raises(SwordBlockError, match=r"badjson\.npz is damaged"):
        bad = tmp_path / "badjson.npz"
        with np.load(good) as npz:
            arrays = {k: npz[k] for k in npz.files}
        arrays["meta"] = np.array("{not json")
        np.savez(bad, **arrays)
        dsm.Dataset.load(bad)
    # a zip member whose bytes are garbled
    garbled = tmp_path / "garbled.npz"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(garbled, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            dst.writestr(item, data[:40] if item.filename == "Y.npy" else data)
    with pytest.raises(SwordBlockError, match=r"garbled\.npz is damaged"):
        dsm.Dataset.load(garbled)


def test_failed_save_leaves_old_file(tmp_path):
    path = tmp_path / "data.npz"
    dsm.Dataset.from_takes([make_take(12, name="old")], report=quiet).save(path)
    before = path.read_bytes()
    ds = dsm.Dataset.from_takes([make_take(14, name="new")], report=quiet)
    # an array that cannot be written makes numpy fail half way through the archive
    ds.takes[0].frames = np.array([lambda: 0], dtype=object)
    with pytest.raises((AttributeError, TypeError, ValueError), match="pickle"):
        ds.save(path)
    assert path.read_bytes() == before and sorted(os.listdir(tmp_path)) == ["data.npz"]
    assert dsm.Dataset.load(path).takes[0].name == "old"
    (tmp_path / "folder.npz").mkdir()
    with pytest.raises(SwordBlockError, match=r"could not write dataset .*folder\.npz"):
        dsm.Dataset.from_takes([make_take(12)], report=quiet).save(tmp_path / "folder.npz")
    with pytest.raises(SwordBlockError, match=r"must end in \.npz"):
        ds.save(tmp_path / "data.dataset")
