"""The trainer: time-block split, learning, repeatability, checkpoints, resume, cancel, report."""

import dataclasses
import glob
import json
import os

import numpy as np
import pytest

from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.model.file import Model
from swordblock_addon.core.model.network import mlp_hidden_for
from swordblock_addon.core.model.train import (
    TrainConfig,
    Trainer,
    checkpoint_path,
    time_block_split,
)
from swordblock_addon.core.motion.dataset import Dataset


def small_dataset(minutes=1.5):
    """A Dataset of a short generated sparring session."""
    from swordblock_addon.core.generate.sparring import generate_session
    take, _ = generate_session(minutes, 0, 30.0)
    return Dataset.from_takes([take], report=lambda *a: None)


SMALL = TrainConfig(hidden=48, sets=4, epochs=6, batch=64, block=100, lr=2e-3, dropout=0.1,
                    rollouts=6, rollout_steps=8, min_steps=1)


@pytest.fixture(scope="module")
def ds():
    return small_dataset()


def test_time_block_split_keeps_blocks_whole_with_gaps():
    take = np.repeat([0, 1], 1000)
    row = np.concatenate([np.arange(6, 1006), np.arange(6, 1006)])
    train, val = time_block_split(take, row, block=100, every=7, gap=8)
    assert len(np.intersect1d(train, val)) == 0
    # Validation is whole blocks of 100 rows, counted over both takes: blocks 3, 10 and 17 are
    # take 0's block 3 and take 1's blocks 0 and 7.
    blocks = [(300, 400), (1000, 1100), (1700, 1800)]
    np.testing.assert_array_equal(np.sort(val), np.concatenate([np.arange(*b) for b in blocks]))
    # Training keeps 8 rows clear on both sides of each validation block (within its take).
    for lo, hi in blocks:
        assert not np.any((train >= lo - 8) & (train < hi + 8) & (take[train] == take[lo]))
    assert len(train) == 2000 - 300 - 5 * 8


def test_training_beats_predicting_the_mean(ds, tmp_path):
    out = tmp_path / "m.onnx"
    final = Trainer(ds, out, SMALL).run()
    assert final["best_val_loss"] < 0.25 * final["mean_predictor_val_loss"]
    model = Model.load(out)
    assert model.arch == "direction" and model.sets == 4
    # The exported best model reproduces the reported validation loss.
    tr = Trainer(ds, tmp_path / "probe.onnx", SMALL)
    idx = tr.val_idx
    pred = model.predict(ds.X[idx], ds.direction[idx], ds.thrust[idx])
    loss = np.mean(((pred - ds.Y[idx]) / ds.y_std) ** 2)
    assert loss == pytest.approx(final["best_val_loss"], rel=1e-3)
    report = json.loads((tmp_path / "m.report.json").read_text())
    groups = report["figures"]["val_groups"]
    assert set(groups) == {g[0] for g in ds.layout.outputs}
    assert (tmp_path / "m.loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not os.path.exists(checkpoint_path(out))
    assert not glob.glob(str(tmp_path / ".*tmp*"))


def test_self_rollouts_start_at_recorded_rows(ds, tmp_path):
    tr = Trainer(ds, tmp_path / "m.onnx", dataclasses.replace(SMALL, rollouts=5, rollout_steps=6))
    assert tr._self_rollouts() is None               # epoch 1 trains on the recordings only
    tr.step()
    Xn, Yn, seg, coef = tr._self_rollouts()
    assert 5 <= len(Xn) <= 30 and Yn.shape == (len(Xn), ds.Y.shape[1])
    assert seg.shape == (len(Xn),) and coef.shape == (len(Xn), 4 * tr.net.T)
    # each rollout's first input is a recorded training row (the controller starts on the
    # recorded pose) and its target that row's own target; later inputs are the network's
    # own states, never validation rows
    def dist(a, b):
        return np.abs(a[:, None] - b[None]).max(axis=2)

    d_train = dist(Xn, tr.Xn[tr.train_idx])
    first = d_train.min(axis=1) < 1e-4
    assert first.sum() >= 5 and not first.all()
    match = tr.train_idx[d_train[first].argmin(axis=1)]
    np.testing.assert_allclose(Yn[first], tr.Yn[match], atol=1e-5)
    assert dist(Xn, tr.Xn[tr.val_idx]).min() > 1e-3


def test_targets_in_a_fixed_root():
    from swordblock_addon.core.generate.sparring import generate_session
    from swordblock_addon.core.motion import features
    take, _ = generate_session(0.2, 0, 30.0)
    X, Y, _, _, rows = features.take_features(take)
    layout = features.Layout.for_take(take)
    roots = features.root_frames(take)
    pick = np.array([0, 40, len(rows) - 1])
    got = np.array([features.output_vectors(take, rows[i:i + 1], roots[rows[i]])[0]
                    for i in pick])
    np.testing.assert_allclose(got, Y[pick], atol=1e-6)     # root(t): the dataset's targets
    # a root 0.3 m further along its own x axis: positions shift by -0.3 in x, nothing else
    moved = roots[rows[40]].copy()
    moved[:3, 3] += 0.3 * moved[:3, 0]
    y = features.output_vectors(take, rows[40:41], moved)[0]
    shift = np.zeros(layout.out_dim)
    for name in ("joint_pos", "sword_tip"):
        part = layout.group("output", name)
        shift[part] = np.tile([-0.3, 0.0, 0.0], (part.stop - part.start) // 3)
    np.testing.assert_allclose(y, Y[40] + shift, atol=1e-5)


def test_mlp_trains_through_the_same_trainer(ds, tmp_path):
    # The baseline of the small direction network: the width that matches its parameters.
    width = mlp_hidden_for(ds.layout.in_dim, ds.layout.out_dim, SMALL.hidden, SMALL.sets)
    tr = Trainer(ds, tmp_path / "mlp.onnx", dataclasses.replace(SMALL, arch="mlp", hidden=width))
    direction_net = Trainer(ds, tmp_path / "d.onnx", SMALL).net
    assert abs(tr.net.num_parameters() / direction_net.num_parameters() - 1) < 0.01
    final = tr.run()
    assert final["best_val_loss"] < 0.5 * final["mean_predictor_val_loss"]
    assert Model.load(tmp_path / "mlp.onnx").arch == "mlp"


def test_same_seed_same_run(ds, tmp_path):
    cfg = dataclasses.replace(SMALL, epochs=2)
    a = Trainer(ds, tmp_path / "a.onnx", cfg)
    a.run()
    b = Trainer(ds, tmp_path / "b.onnx", cfg)
    b.run()
    assert [h["val_loss"] for h in a.history] == [h["val_loss"] for h in b.history]
    c = Trainer(ds, tmp_path / "c.onnx", dataclasses.replace(cfg, seed=1, epochs=1))
    c.run()
    assert c.history[0]["val_loss"] != a.history[0]["val_loss"]


def test_resume_continues_exactly(ds, tmp_path):
    cfg = dataclasses.replace(SMALL, epochs=3, patience=10)
    straight = Trainer(ds, tmp_path / "s.onnx", cfg)
    straight.run()
    broken = Trainer(ds, tmp_path / "r.onnx", cfg)
    broken.step()
    broken.step()                     # then "crash": the trainer is dropped mid-run
    assert os.path.exists(checkpoint_path(tmp_path / "r.onnx"))
    del broken
    resumed = Trainer(ds, tmp_path / "r.onnx", cfg, resume=True)
    resumed.run()
    assert [h["val_loss"] for h in resumed.history] == [h["val_loss"] for h in straight.history]
    with pytest.raises(SwordBlockError, match="no checkpoint"):
        Trainer(ds, tmp_path / "r.onnx", cfg, resume=True)
    broken = Trainer(ds, tmp_path / "x.onnx", cfg)
    broken.step()
    with pytest.raises(SwordBlockError, match="another network"):
        Trainer(ds, tmp_path / "x.onnx", dataclasses.replace(cfg, hidden=32), resume=True)
    # a checkpoint of the direction-only network (version 1) has no thrust levels: refused
    path = checkpoint_path(tmp_path / "x.onnx")
    with np.load(path) as npz:
        arrays = dict(npz)
    arrays["version"] = np.array(1)
    np.savez(path, **arrays)
    with pytest.raises(SwordBlockError, match="checkpoint version 1.*resumes version 2"):
        Trainer(ds, tmp_path / "x.onnx", cfg, resume=True)


def test_cancel_keeps_the_best_model(ds, tmp_path):
    out = tmp_path / "c.onnx"
    records = []
    tr = Trainer(ds, out, dataclasses.replace(SMALL, epochs=50), emit=records.append)
    first = tr.step()
    tr.cancel()
    assert tr.step() is None and tr.cancelled
    model = Model.load(out)
    assert model.meta["training"]["epoch"] == 1
    assert model.meta["training"]["val_loss"] == pytest.approx(first["val_loss"])
    assert records[-1]["done"] and records[-1]["cancelled"]
    assert os.path.exists(checkpoint_path(out))          # kept for --resume
    assert not glob.glob(str(tmp_path / ".*tmp*"))


def test_progress_records(ds, tmp_path):
    records = []
    Trainer(ds, tmp_path / "p.onnx", dataclasses.replace(SMALL, epochs=2), emit=records.append).run()
    first = records[0]
    assert set(first) >= {"epoch", "train_loss", "val_loss", "samples_per_s", "eta_s"}
    assert first["epoch"] == 1 and first["eta_s"] > 0 and records[1]["eta_s"] == 0
    json.dumps(records)
    assert records[-1]["done"] is True and not records[-1]["cancelled"]


def test_refuses_a_non_onnx_name(ds, tmp_path):
    with pytest.raises(SwordBlockError, match=r"\.onnx"):
        Trainer(ds, tmp_path / "m.bin", SMALL)
