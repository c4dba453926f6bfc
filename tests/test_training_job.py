"""The training job: the trainer as a subprocess, driven headless, and the Train operator."""

import glob
import os
import time
import warnings

import pytest

from swordblock_addon.core.model.file import Model
from swordblock_addon.core.model.train import checkpoint_path
from swordblock_addon.core.motion.dataset import Dataset

training = pytest.importorskip("swordblock_addon.blender.training")


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory):
    """A one-minute generated session as a dataset file."""
    from swordblock_addon.core.generate.sparring import generate_session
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
    # a network unlike the bundled one: the small data trains from scratch, and says so
    start = next(r for r in job.records if "start" in r)
    assert start["init"] is None and "from scratch" in start["start"]
    status = type("Status", (), {})()
    training._update_status(status, job)
    assert status.start == start["start"] and "5 minutes" in status.warning


def test_from_scratch_asks_for_no_init(tmp_path):
    job = training.TrainingJob(tmp_path / "d.npz", tmp_path / "m.onnx", from_scratch=True,
                               augment=True)
    assert job.args[-3:] == ["--init", "none", "--augment"]
    assert "--init" not in training.TrainingJob(tmp_path / "d.npz", tmp_path / "m.onnx").args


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
    paths = scene.swordblock
    paths.dataset_path = str(dataset_file)
    paths.model_path = str(tmp_path / "op.onnx")
    s.epochs, s.hidden, s.sets = 1, 24, 4
    assert bpy.ops.swordblock.train() == {'FINISHED'}
    status = bpy.context.window_manager.swordblock_training
    assert status.epoch == 1 and not status.running and status.message.startswith("Done")
    assert Model.load(tmp_path / "op.onnx").hidden == 24
    assert paths.model_path == str(tmp_path / "op.onnx")
    paths.dataset_path = str(tmp_path / "none.npz")
    with pytest.raises(RuntimeError, match="not found"):
        bpy.ops.swordblock.train()


def test_model_path_needs_a_saved_blend(scene, dataset_file, tmp_path):
    import bpy

    from swordblock_addon.core.errors import SwordBlockError
    paths = scene.swordblock
    paths.dataset_path = str(dataset_file)
    assert not bpy.data.filepath
    for text in ("", "//model.onnx"):          # empty: the default, beside the .blend
        with warnings.catch_warnings():         # Blender warns of "//" in an unsaved file
            warnings.simplefilter("ignore")
            paths.model_path = text
        with pytest.raises(SwordBlockError, match="Save the .blend first or choose a model path"):
            training.job_from_settings(scene)
        with pytest.raises(RuntimeError, match="Save the .blend first"):
            bpy.ops.swordblock.train()
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend"))
    paths.model_path = ""
    job = training.job_from_settings(scene)
    assert job.out == str(tmp_path / "model.onnx") and job.state == "READY"
    paths.model_path = str(tmp_path / "m.txt")
    with pytest.raises(SwordBlockError, match="must end in .onnx"):
        training.job_from_settings(scene)


class _Timers:
    """A stand-in window manager: records removed timers, holds a training status."""

    def __init__(self, status):
        self.removed, self.swordblock_training = [], status


def test_abandon_cancels_and_forgets_the_job(addon, dataset_file, tmp_path):
    """What the operator's cancel() does when Blender ends it (file load, window close)."""
    import bpy
    status = bpy.context.window_manager.swordblock_training
    status.running = True
    out = tmp_path / "a.onnx"
    job = training.TrainingJob(dataset_file, out, epochs=500, hidden=32, sets=4).start()
    training._running.append(job)
    assert not bpy.ops.swordblock.train.poll()               # greyed out while it runs
    wm = _Timers(status)
    wm.event_timer_remove = wm.removed.append
    training.abandon(job, wm, timer="the timer")
    assert job not in training._running and wm.removed == ["the timer"]
    assert job.state in ("CANCELLING", "CANCELLED") and not status.running
    end = time.monotonic() + 60                              # a thread sees it out
    while job.running and time.monotonic() < end:
        time.sleep(0.05)
    assert job.state == "CANCELLED" and job._proc.poll() is not None
    training.abandon(None, wm)                               # nothing to cancel: no error


def test_train_operator_has_cancel():
    assert callable(getattr(training.SWORDBLOCK_OT_train, "cancel", None))
