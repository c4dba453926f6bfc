"""The training job: the trainer as a subprocess, driven headless, and the Train operator."""

import glob
import os
import time

import pytest

from swordblock_addon.core.dataset import Dataset
from swordblock_addon.core.model import Model
from swordblock_addon.core.train import checkpoint_path

training = pytest.importorskip("swordblock_addon.blender.training")


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory):
    """A one-minute generated session as a dataset file."""
    from swordblock_addon.core.session import generate_session
    take, _ = generate_session(1.0, 0, 30.0)
    path = tmp_path_factory.mktemp("data") / "session.npz"
    Dataset.from_takes([take], report=lambda *a: None).save(path)
    return path


def _no_temp_files(folder):
    return not glob.glob(os.path.join(str(folder), ".*tmp*"))


def test_job_trains_a_loadable_model(dataset_file, tmp_path):
    out = tmp_path / "m.onnx"
    job = training.TrainingJob(dataset_file, out, epochs=2, hidden=32, sets=4).start()
    assert job.wait(timeout=120) == "DONE", job.error
    epochs = [r["epoch"] for r in job.records if "epoch" in r and not r.get("done")]
    assert epochs == [1, 2]
    assert job.final["done"] and job.progress == 1.0
    model = Model.load(out)
    assert (model.arch, model.sets, model.hidden) == ("direction", 4, 32)
    assert (tmp_path / "m.report.json").exists() and (tmp_path / "m.loss.png").exists()
    assert not os.path.exists(checkpoint_path(out)) and _no_temp_files(tmp_path)


def test_cancel_midway_keeps_the_best_model(dataset_file, tmp_path):
    out = tmp_path / "c.onnx"
    job = training.TrainingJob(dataset_file, out, epochs=500, hidden=32, sets=4).start()
    end = time.monotonic() + 120
    while job.latest is None and time.monotonic() < end:
        job.poll()
        time.sleep(0.05)
    assert job.latest is not None, job.error or "no epoch finished"
    job.cancel()
    assert job.wait(timeout=60) == "CANCELLED"
    assert job.final and job.final["cancelled"]
    model = Model.load(out)
    assert model.meta["training"]["epoch"] >= 1
    assert os.path.exists(checkpoint_path(out))           # for resume
    assert _no_temp_files(tmp_path)


def test_job_reports_the_trainers_error(tmp_path):
    job = training.TrainingJob(tmp_path / "missing.npz", tmp_path / "m.onnx").start()
    assert job.wait(timeout=60) == "FAILED"
    assert "not found" in job.error
    assert not (tmp_path / "m.onnx").exists()


def test_train_operator_headless(scene, dataset_file, tmp_path):
    import bpy
    s = scene.swordblock_training
    s.dataset = str(dataset_file)
    s.model = str(tmp_path / "op.onnx")
    s.epochs, s.hidden, s.sets = 1, 24, 4
    assert bpy.ops.swordblock.train() == {'FINISHED'}
    status = bpy.context.window_manager.swordblock_training
    assert status.epoch == 1 and not status.running and status.message.startswith("Done")
    assert Model.load(tmp_path / "op.onnx").hidden == 24
    s.dataset = str(tmp_path / "none.npz")
    with pytest.raises(RuntimeError, match="not found"):
        bpy.ops.swordblock.train()
