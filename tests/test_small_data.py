"""Minutes of real mocap: block detection, recorded attackers, training on small data,
fingerprints and the evaluation of another dataset."""

import dataclasses
import math

import numpy as np
import pytest

from swordblock_addon import cli
from swordblock_addon.core.evaluation import evaluate as ev
from swordblock_addon.core.generate import pairing, synthesis
from swordblock_addon.core.generate.sparring import generate_session
from swordblock_addon.core.model import train
from swordblock_addon.core.motion.dataset import Dataset, fingerprint
from swordblock_addon.core.motion.features import closest_points

FPS = 30.0


def _track(path, ahead):
    """A blade (T, 2, 3) whose hilt follows ``path`` (T,) metres sideways at height 1.2 m,
    ``ahead`` (T,) metres in front (+y); the blade points up."""
    hilt = np.stack([path, ahead, np.full_like(path, 1.2)], axis=1)
    return np.stack([hilt, hilt + [0.0, 0.0, 0.9]], axis=1)


def _move(t, t0, dur, dist):
    s = np.clip((t - t0) / dur, 0, 1)
    return dist * (10 * s**3 - 15 * s**4 + 6 * s**5)


def test_a_parry_that_settles_is_a_block_a_swing_is_not():
    t = np.arange(0, 2.0, 1 / FPS)
    # parry: 0.8 m in 0.25 s (peak 6 m/s), then held, the hilt 15 cm in front
    parry = _track(_move(t, 0.5, 0.25, 0.8), np.full_like(t, 0.15))
    rows = synthesis.detect_blocks(parry, FPS, ahead=np.full_like(t, 0.15))
    settle = (0.5 + 0.25 * 0.79) * FPS     # 30 s^2 (1-s)^2 < 0.35 * 1.875 from s ~ 0.79
    assert len(rows) == 1 and abs(rows[0] - settle) <= 2
    # swing: as fast, but its follow-through keeps moving at 2.5 m/s: never held
    swing = _track(_move(t, 0.5, 0.25, 0.8) + 2.5 * np.clip(t - 0.75, 0, None),
                   np.full_like(t, 0.15))
    assert synthesis.detect_blocks(swing, FPS, ahead=np.full_like(t, 0.15)) == []
    # a swing that stops at arm's length (hilt 45 cm ahead) is not a block either
    reach = np.full_like(t, 0.45)
    assert synthesis.detect_blocks(_track(_move(t, 0.5, 0.25, 0.8), reach), FPS,
                                   ahead=reach) == []


def test_recorded_attack_meets_the_block():
    take, _ = generate_session(0.3, 4)
    rows = [60, 300]
    t = np.arange(120) / FPS
    # an attack clip: a fighter at the origin facing +y swings its blade down in 0.3 s
    angle = -_move(t, 1.5, 0.3, math.pi / 2) + math.pi / 2
    hilt = np.stack([np.zeros_like(t), np.full_like(t, 0.4), np.full_like(t, 1.2)], 1)
    tip = hilt + 0.9 * np.stack([np.zeros_like(t), np.cos(angle), np.sin(angle)], 1)
    root = np.repeat(np.eye(4)[None], len(t), 0)
    attack = pairing.Attack("swing", np.stack([hilt, tip], 1), root, FPS,
                            pairing.attack_hits(np.stack([hilt, tip], 1), FPS))
    assert len(attack.hits) == 1 and abs(attack.hits[0] - 1.65 * FPS) <= 1   # mid-swing
    paired = pairing.paired_takes(take, rows, [attack], per_block=2)
    assert len(paired) == 1 and paired[0].name.endswith("vs swing 1")
    a = paired[0].attacker
    dist, _, _ = closest_points(take.sword[:, 0], take.sword[:, 1], a[:, 0], a[:, 1])
    for r in rows:
        assert dist[r] < 1e-6                    # they meet at the block row ...
        assert dist[r - 6] > 0.05                # ... coming from elsewhere
    np.testing.assert_allclose(np.linalg.norm(a[:, 1] - a[:, 0], axis=1), 0.9, atol=1e-9)


def test_fingerprint_is_of_the_motion_and_examples():
    take, _ = generate_session(0.1, 2)
    ds = Dataset.from_takes([take], report=lambda *a: None)
    same = Dataset.from_takes([take], report=lambda *a: None)
    assert fingerprint(ds) == fingerprint(same) and len(fingerprint(ds)) == 32
    other = dataclasses.replace(take, attacker=take.attacker + [0.0, 0.0, 0.01])
    assert fingerprint(Dataset.from_takes([other], report=lambda *a: None)) != fingerprint(ds)
    # a change in the features' last bits (a newer version's arithmetic) keeps it
    ds.X = ds.X + np.float32(1e-7) * np.abs(ds.X)
    assert fingerprint(ds) == fingerprint(same)
    import hashlib
    h = hashlib.sha256()

    def add(key, a):
        h.update(f"{key}{a.dtype.str}{a.shape}".encode() + a.tobytes())
    add("fps", np.array([take.fps], np.float64))
    for key in ("joints", "sword", "sword_normal", "attacker"):
        add(key, np.rint(np.asarray(getattr(take, key), np.float64) * 1e6).astype(np.int64))
    add("take", ds.take)
    add("row", ds.row)
    assert fingerprint(ds) == h.hexdigest()[:32]


def test_batch_and_rollouts_from_the_data_size():
    assert train.batch_for(135) == 16 and train.batch_for(1200) == 64
    assert train.batch_for(30000) == 256
    take, _ = generate_session(0.2, 3)
    ds = Dataset.from_takes([take], report=lambda *a: None)
    cfg = train.TrainConfig(hidden=16, sets=4, epochs=1, rollout_steps=8, block=40)
    tr = train.Trainer(ds, "/tmp/never.onnx", cfg)
    n = len(tr.train_idx)
    assert tr.batch == train.batch_for(n)
    assert tr.passes == math.ceil(cfg.min_steps * tr.batch / n)
    tr.epoch = 1                                    # rollouts from epoch 2 on
    Xn, _, _, _ = tr._self_rollouts()
    assert len(Xn) <= cfg.rollout_share * n * tr.passes


def test_small_data_message_says_how_much_is_needed():
    text = train.small_data_message(1427, 30.0)
    assert "48 s" in text and "1427 frames" in text and "5 minutes" in text
    assert "9000 frames" in text and "--init" in text
    assert train.small_data_message(9000, 30.0) is None


def test_train_options_reach_the_trainer(monkeypatch):
    seen = {}
    monkeypatch.setattr(train, "train_file",
                        lambda path, out, config, **kw: seen.update(config=config) or 0)
    assert cli.main(["train", "d.npz", "--out", "m.onnx", "--batch", "32", "--patience", "3",
                     "--rollouts", "0", "--init", "base.onnx"]) == 0
    cfg = seen["config"]
    assert (cfg.batch, cfg.patience, cfg.rollouts, cfg.init) == (32, 3, 0, "base.onnx")
    assert cli.main(["train", "d.npz", "--out", "m.onnx"]) == 0
    assert seen["config"] == train.TrainConfig()


def test_init_starts_from_the_model_and_records_the_fingerprint(tmp_path):
    from swordblock_addon.core.model.file import Model
    take, _ = generate_session(0.2, 3)
    ds = Dataset.from_takes([take], report=lambda *a: None)
    cfg = train.TrainConfig(hidden=16, sets=4, epochs=1, rollouts=0, block=40, min_steps=1)
    train.Trainer(ds, tmp_path / "a.onnx", cfg).run()
    a = Model.load(tmp_path / "a.onnx")
    assert a.meta["training"]["dataset_fingerprint"] == fingerprint(ds)
    assert ev.trained_on(a, ds)
    tuned = train.Trainer(ds, tmp_path / "b.onnx", dataclasses.replace(cfg, init=str(
        tmp_path / "a.onnx")))
    start = tuned.net.state()
    for k in ("W0", "b2", "x_mean", "y_std"):
        np.testing.assert_allclose(start[k].reshape(-1), a.initializers()[k].reshape(-1))
    with pytest.raises(Exception, match="sets 4, levels 2, hidden 16"):
        train.Trainer(ds, tmp_path / "c.onnx", dataclasses.replace(
            cfg, hidden=32, init=str(tmp_path / "a.onnx")))
    # another dataset is evaluated whole, with a note when it has few strikes
    other, _ = generate_session(0.2, 5)
    ods = Dataset.from_takes([other], report=lambda *a: None)
    assert not ev.trained_on(a, ods)
    fig = ev.evaluate(a, ods, report=lambda *a: None)
    assert fig["part"] == "whole" and fig["frames"] == other.num_frames
    assert (fig["note"] is not None) == (fig["strikes"] < ev.FEW_STRIKES)
    assert ev.few_strikes_note({"strikes": 3}).startswith("only 3 strike(s)")
