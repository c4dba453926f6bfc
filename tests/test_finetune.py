"""Small data fine-tunes the bundled model by default; augmented and generated rows train."""

import dataclasses
import json
import math

import numpy as np
import pytest

from swordblock_addon import cli
from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.generate.sparring import generate_session
from swordblock_addon.core.model import finetune, train
from swordblock_addon.core.model.file import Model, bundled_model_path
from swordblock_addon.core.motion.dataset import Dataset

QUIET = lambda *a: None   # noqa: E731
TINY = train.TrainConfig(hidden=16, sets=4, epochs=1, rollouts=0, block=40, min_steps=2)


@pytest.fixture(scope="module")
def small():
    return Dataset.from_takes([generate_session(0.3, 3)[0]], report=QUIET)


def _renamed(ds):
    take = ds.takes[0]
    names = ("Pelvis",) + tuple(take.joint_names[1:])
    return Dataset.from_takes([dataclasses.replace(take, joint_names=names)], report=QUIET)


def test_small_canonical_data_fine_tunes_the_bundled_model(small, monkeypatch):
    cfg, note = finetune.start(small, train.TrainConfig())
    assert cfg.init == bundled_model_path() and "bundled model" in note and "--init none" in note
    assert (cfg.lr, cfg.epochs, cfg.patience, cfg.mix_share, cfg.augment) == (
        5e-4, 12, 4, 1.0, False)
    cfg, _ = finetune.start(small, train.TrainConfig(epochs=3))
    assert cfg.epochs == 3 and cfg.init                      # what is given stays
    cfg, note = finetune.start(small, train.TrainConfig(), auto=False)
    assert cfg.init is None and note == "training from scratch"
    cfg, note = finetune.start(small, train.TrainConfig(hidden=32))
    assert cfg.init is None and "hidden 256" in note
    cfg, note = finetune.start(_renamed(small), train.TrainConfig())
    assert cfg.init is None and "canonical skeleton" in note and "Pelvis" in note
    monkeypatch.setattr(train, "ENOUGH_FRAMES", 100)          # enough data: from scratch
    cfg, note = finetune.start(small, train.TrainConfig())
    assert cfg == train.TrainConfig() and note == "training from scratch"


def test_augmented_rows_train_and_validation_stays(small):
    plain = train.Trainer(small, "/tmp/never.onnx", TINY)
    aug = train.Trainer(small, "/tmp/never.onnx", dataclasses.replace(TINY, augment=True))
    np.testing.assert_array_equal(plain.val_idx, aug.val_idx)
    assert plain.augmented is None
    extra = len(aug.augmented[0])
    assert extra > 3 * len(aug.train_idx)           # two variations and two speeds
    assert aug.validation_loss() == pytest.approx(plain.validation_loss())
    Xn, _, _, _, pool = aug._epoch_rows()
    assert len(pool) == aug.passes * (len(aug.train_idx) + extra)
    assert pool.max() == len(Xn) - 1 and np.isfinite(Xn).all()


def test_generated_rows_are_mixed_in_at_the_share(small):
    tr = train.Trainer(small, "/tmp/never.onnx", dataclasses.replace(
        TINY, mix_share=0.5, mix_minutes=0.3))
    _, _, _, _, pool = tr._epoch_rows()
    recorded = tr.passes * len(tr.train_idx)
    assert len(pool) == recorded + round(0.5 * recorded)
    assert (pool >= len(tr.Xn)).sum() == round(0.5 * recorded)
    with pytest.raises(SwordBlockError, match="canonical skeleton"):
        train.Trainer(_renamed(small), "/tmp/never.onnx", dataclasses.replace(
            TINY, mix_share=0.5, mix_minutes=0.3))


def test_init_none_trains_from_scratch(monkeypatch):
    seen = {}
    monkeypatch.setattr(train, "train_file", lambda path, out, config, **kw: seen.update(
        config=config, **kw) or 0)
    assert cli.main(["train", "d.npz", "--out", "m.onnx", "--init", "none"]) == 0
    assert seen["config"].init is None and seen["auto_init"] is False
    assert cli.main(["train", "d.npz", "--out", "m.onnx"]) == 0
    assert seen["auto_init"] is True and not seen["config"].augment
    assert cli.main(["train", "d.npz", "--out", "m.onnx", "--augment"]) == 0
    assert seen["config"].augment


def test_train_says_it_fine_tunes_the_bundled_model(small, tmp_path, capsys):
    path = tmp_path / "small.npz"
    small.save(path)
    out = tmp_path / "tuned.onnx"
    config = train.TrainConfig(epochs=1, rollouts=0, min_steps=2, mix_minutes=0.3)
    assert train.train_file(path, out, config) == 0
    records = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert "warning" in records[0]
    assert records[1]["init"] == bundled_model_path() and "bundled" in records[1]["start"]
    model = Model.load(out)
    assert (model.hidden, model.sets) == (256, 8)
    assert model.meta["training"]["config"]["init"] == bundled_model_path()
    report = json.loads((tmp_path / "tuned.report.json").read_text())
    assert report["figures"]["init"] == "model.onnx"


def test_training_stats_weigh_each_part_by_its_share():
    from swordblock_addon.core.motion import features
    layout = features.Layout.for_take(generate_session(0.05, 0)[0])
    D, E = layout.in_dim, layout.out_dim
    # part A: rows 0 and 2 (weight 1 each), part B: one row 10 at weight 2; so the pooled
    # rows 0, 2, 10, 10: mean 5.5, mean of squares (0 + 4 + 100 + 100) / 4 = 51, std
    # sqrt(51 - 5.5^2) = sqrt(20.75) in every feature, so in every group
    a = np.array([[0.0], [2.0]])
    b = np.array([[10.0]])
    x_mean, x_std, y_mean, y_std = finetune.training_stats(
        [(np.repeat(a, D, 1), np.repeat(a, E, 1), 1.0),
         (np.repeat(b, D, 1), np.repeat(b, E, 1), 2.0)], layout)
    np.testing.assert_allclose(x_mean, 5.5)
    np.testing.assert_allclose(y_std, math.sqrt(20.75), rtol=1e-6)
    assert x_std.shape == (D,) and y_mean.shape == (E,)
    # equal weights: what dataset.group_stats gives on the rows themselves
    from swordblock_addon.core.motion.dataset import group_stats
    rng = np.random.default_rng(0)
    X1, X2 = rng.normal(size=(7, D)), rng.normal(2.0, 3.0, size=(5, D))
    Y1, Y2 = rng.normal(size=(7, E)), rng.normal(size=(5, E))
    got = finetune.training_stats([(X1, Y1, 1.0), (X2, Y2, 1.0)], layout)
    want = (group_stats(np.concatenate([X1, X2]), layout.inputs)
            + group_stats(np.concatenate([Y1, Y2]), layout.outputs))
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("arch", ["direction", "mlp"])
def test_rebase_keeps_the_function_of_the_raw_features(small, arch):
    from swordblock_addon.core.model.network import Network
    rng = np.random.default_rng(1)
    D, E = small.layout.in_dim, small.layout.out_dim
    net = Network(arch, D, E, hidden=24, sets=4, seed=2,
                  x_mean=rng.normal(size=D), x_std=rng.uniform(0.5, 2.0, D),
                  y_mean=rng.normal(size=E), y_std=rng.uniform(0.5, 2.0, E))
    for W, b in zip(net.W, net.b):            # sets that differ, biases that are not zero
        W += rng.normal(0.0, 0.1, W.shape).astype(np.float32)
        b += rng.normal(0.0, 0.1, b.shape).astype(np.float32)
    net.sync()
    X, d = small.X[:300], small.direction[:300]
    before = net.predict(X, d)
    new = (small.x_mean, small.x_std, small.y_mean, small.y_std)
    finetune.rebase(net, *new)
    for got, want in zip((net.x_mean, net.x_std, net.y_mean, net.y_std), new):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(net.predict(X, d), before, atol=2e-5 * np.abs(before).max())


def test_fine_tuning_starts_from_the_same_function_in_the_rows_statistics(small, tmp_path):
    cfg = dataclasses.replace(TINY, hidden=None, sets=None, init=bundled_model_path(),
                              mix_share=1.0, mix_minutes=0.3)
    tr = train.Trainer(small, tmp_path / "m.onnx", cfg)
    bundled = Model.load(bundled_model_path())
    X, d = small.X[:200], small.direction[:200]
    np.testing.assert_allclose(tr.net.predict(X, d), bundled.predict(X, d), atol=1e-3)
    # the statistics are those of the training rows and the generated ones, not the bundled
    # model's: the recorded training rows z-score to about mean 0 with the generated ones
    assert not np.allclose(tr.net.x_mean, bundled.initializers()["x_mean"].reshape(-1))
    both = np.concatenate([tr.Xn[tr.train_idx], tr.mix[0][:len(tr.train_idx)]])
    assert np.abs(both.mean(axis=0)).max() < 0.5
