"""Small data fine-tunes the bundled model by default; augmented and generated rows train."""

import dataclasses
import json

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
    assert (cfg.lr, cfg.epochs, cfg.patience, cfg.mix_share, cfg.dropout, cfg.augment) == (
        5e-4, 12, 4, 1.0, 0.2, False)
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
    assert (model.hidden, model.sets, model.levels) == (256, 4, 2)
    assert model.meta["training"]["config"]["init"] == bundled_model_path()
    report = json.loads((tmp_path / "tuned.report.json").read_text())
    assert report["figures"]["init"] == "model.onnx"

