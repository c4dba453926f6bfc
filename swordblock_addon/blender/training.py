"""The Training section: train a model from a dataset file without freezing Blender.

The trainer runs as a subprocess of Blender's own Python (``sys.executable``; in the PyPI
``bpy`` venv, the venv's Python): ``python -m <package> train DATASET --out MODEL.onnx
--stdin-cancel ...``. The package's parent folder and this process's ``sys.path`` go on
PYTHONPATH, so the package (installed: the folder of ``bl_ext.<repo>.swordblock``) and the
extension's bundled wheels import there; core never imports bpy. ``TrainingJob`` is a
plain class (``start() / poll() / cancel()``) that tests drive headless; a modal operator
with a timer wraps it in the UI. Cancelling closes the trainer's standard input: it stops
after the current mini-batch, keeps the best model exported so far and its checkpoint
(resume continues from it), and writes its report. A job that does not stop in time is
terminated; the model file is only ever replaced atomically, so the last good one stays.
"""

import collections
import json
import os
import queue
import subprocess
import sys
import threading
import time

import bpy
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..core.errors import SwordBlockError
from ..core.model.network import DEFAULT_LEVELS, DEFAULT_SETS
from .panel import Section

PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CANCEL_GRACE_S = 20.0


class TrainingJob:
    """One trainer subprocess and its progress.

    ``state``: 'READY', 'RUNNING', 'CANCELLING', then 'DONE', 'CANCELLED' or 'FAILED';
    ``records`` the progress records (dicts) so far, ``latest`` the last epoch record,
    ``final`` the closing record, ``error`` the trainer's message when it failed.
    """

    def __init__(self, dataset, out, *, arch="direction", epochs=None, hidden=None, sets=None,
                 levels=None, seed=0, resume=False, from_scratch=False, augment=False,
                 python=None):
        self.dataset, self.out = os.path.abspath(dataset), os.path.abspath(out)
        self.args = ["train", self.dataset, "--out", self.out, "--arch", arch, "--seed", str(seed),
                     "--stdin-cancel"]
        for flag, value in (("--epochs", epochs), ("--hidden", hidden), ("--sets", sets),
                            ("--levels", levels)):
            if value:
                self.args += [flag, str(int(value))]
        if resume:
            self.args.append("--resume")
        if from_scratch:
            self.args += ["--init", "none"]
        if augment:
            self.args.append("--augment")
        self.python = python or sys.executable
        self.state = "READY"
        self.records, self.latest, self.final, self.error = [], None, None, ""
        self._proc = None
        self._lines = queue.Queue()
        self._stderr = collections.deque(maxlen=40)
        self._threads = []
        self._deadline = None

    def command(self):
        """The subprocess's argv and environment."""
        package = os.path.basename(PACKAGE_DIR)
        paths = [os.path.dirname(PACKAGE_DIR)] + [p for p in sys.path if p and os.path.isdir(p)]
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
        env["PYTHONUNBUFFERED"] = "1"
        env["PYTHONIOENCODING"] = "utf-8"
        threads = str(os.cpu_count() or 1)
        for key in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            env[key] = threads
        return [self.python, "-m", package] + self.args, env

    def start(self):
        """Start the trainer; returns self. SwordBlockError if it cannot start."""
        if self.state != "READY":
            raise SwordBlockError("this training job has already been started")
        argv, env = self.command()
        try:
            self._proc = subprocess.Popen(
                argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                env=env, text=True, encoding="utf-8", errors="replace", bufsize=1)
        except OSError as err:
            raise SwordBlockError(f"could not start the trainer ({err})") from None
        self.state = "RUNNING"
        for stream, sink in ((self._proc.stdout, self._lines.put),
                             (self._proc.stderr, self._stderr.append)):
            thread = threading.Thread(target=_pump, args=(stream, sink), daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    @property
    def running(self):
        return self.state in ("RUNNING", "CANCELLING")

    @property
    def progress(self):
        """Fraction of the epochs done (0 .. 1)."""
        if self.state == "DONE":
            return 1.0
        if not self.latest:
            return 0.0
        return min(1.0, self.latest["epoch"] / max(1, self.latest["epochs"]))

    def poll(self):
        """Take in what the trainer printed (never blocks); return the new records."""
        rc = None
        if self._proc is not None and self.running:
            if self._deadline is not None and time.monotonic() > self._deadline:
                if time.monotonic() > self._deadline + 5:
                    self._proc.kill()
                else:
                    self._proc.terminate()
            rc = self._proc.poll()
            if rc is not None and any(t.is_alive() for t in self._threads):
                rc = None           # output still being read: finish on a later poll
        new = []
        while True:
            try:
                line = self._lines.get_nowait()
            except queue.Empty:
                break
            try:
                record = json.loads(line)
            except ValueError:
                continue
            if not isinstance(record, dict):
                continue
            new.append(record)
            if record.get("done"):
                self.final = record
            elif "epoch" in record:
                self.latest = record
        self.records += new
        if rc is not None:
            self._finish(rc)
        return new

    def _finish(self, rc):
        for stream in (self._proc.stdin, self._proc.stdout, self._proc.stderr):
            try:
                stream.close()
            except OSError:
                pass
        if rc == 0:
            self.state = "DONE"
        elif self._deadline is not None:
            self.state = "CANCELLED"
        else:
            self.state = "FAILED"
            lines = [line.strip() for line in self._stderr if line.strip()]
            errors = [line for line in lines if ": error: " in line]
            self.error = (errors[-1].split(": error: ", 1)[1] if errors
                          else (lines[-1] if lines else f"the trainer exited with code {rc}"))

    def cancel(self):
        """Ask the trainer to stop (it keeps the best model so far); poll() until it has."""
        if not self.running or self._deadline is not None:
            return
        self.state = "CANCELLING"
        self._deadline = time.monotonic() + CANCEL_GRACE_S
        try:
            self._proc.stdin.write("cancel\n")
            self._proc.stdin.close()
        except (OSError, ValueError):
            pass

    def wait(self, timeout=None, interval=0.05):
        """Poll until the job ends (or ``timeout`` seconds pass); return its state."""
        end = None if timeout is None else time.monotonic() + timeout
        while self.running and (end is None or time.monotonic() < end):
            self.poll()
            time.sleep(interval)
        return self.state


def _pump(stream, sink):
    for line in iter(stream.readline, ""):
        sink(line)


# ---------------------------------------------------------------- properties

class SWORDBLOCK_PG_training(bpy.types.PropertyGroup):
    """Training settings of the scene (saved with the .blend); the dataset and model files
    are ``scene.swordblock.dataset_path`` and ``model_path``, shared with Evaluate."""

    arch: EnumProperty(name="Network", default='direction', items=(
        ('direction', "Direction", "The grid-functioned network (K directions x T thrust "
                                   "levels of weight sets)"),
        ('mlp', "MLP", "The plain network baseline of the same parameter count")))
    epochs: IntProperty(name="Epochs", default=30, min=1, max=1000,
                        description="Most epochs (training stops earlier when it stalls)")
    hidden: IntProperty(name="Hidden", default=0, min=0, max=4096,
                        description="Hidden width (0: the default)")
    sets: IntProperty(name="Sets", default=DEFAULT_SETS, min=1, max=64,
                      description="Strike directions K of the network's grid of weight sets")
    levels: IntProperty(name="Levels", default=DEFAULT_LEVELS, min=1, max=8,
                        description="Thrust levels T of the network's grid of weight sets")
    seed: IntProperty(name="Seed", default=0, min=0)
    from_scratch: BoolProperty(
        name="From Scratch", default=False,
        description="Train from random weights; otherwise a small dataset on the canonical "
                    "skeleton fine-tunes the bundled model, keeping its blocking")
    augment: BoolProperty(
        name="Augment", default=False,
        description="Add time-scaled (0.8, 1.25x) and attack-varied copies of the training "
                    "rows")
    resume: BoolProperty(name="Resume", default=False,
                         description="Continue the model's checkpoint (after a cancel)")


class SWORDBLOCK_PG_training_status(bpy.types.PropertyGroup):
    """Progress of the running training (window manager: not saved)."""

    running: BoolProperty(name="Running", default=False)
    progress: FloatProperty(name="Progress", default=0.0, min=0.0, max=1.0, subtype='FACTOR')
    epoch: IntProperty(name="Epoch")
    epochs: IntProperty(name="Epochs")
    train_loss: FloatProperty(name="Training loss")
    val_loss: FloatProperty(name="Validation loss")
    best_val_loss: FloatProperty(name="Best validation loss")
    eta_s: FloatProperty(name="Time left", unit='TIME_ABSOLUTE')
    message: StringProperty(name="Status")
    warning: StringProperty(name="Warning", description="What the trainer said of the data")
    start: StringProperty(name="Start", description="What the training started from")


def _update_status(status, job):
    status.running = job.running
    status.progress = job.progress
    status.warning = next((r["warning"] for r in job.records if "warning" in r), "")
    status.start = next((r["start"] for r in job.records if "start" in r), "")
    rec = job.latest
    if rec:
        status.epoch, status.epochs = rec["epoch"], rec["epochs"]
        status.train_loss, status.val_loss = rec["train_loss"], rec["val_loss"]
        status.best_val_loss, status.eta_s = rec["best_val_loss"], rec["eta_s"]
    if job.state == "RUNNING":
        status.message = (f"Epoch {status.epoch}/{status.epochs}" if rec else "Starting...")
    elif job.state == "CANCELLING":
        status.message = "Cancelling..."
    elif job.state == "DONE":
        status.message = f"Done: {os.path.basename(job.out)}"
    elif job.state == "CANCELLED":
        status.message = "Cancelled; the best model so far is kept"
    elif job.state == "FAILED":
        status.message = f"Failed: {job.error}"


DEFAULT_MODEL = "//model.onnx"   # an empty model path: beside the saved .blend


def model_setting(scene):
    """The model path to train into as the scene names it (empty: ``DEFAULT_MODEL``) and its
    absolute path; SwordBlockError for a path relative to an unsaved .blend."""
    text = scene.swordblock.model_path or DEFAULT_MODEL
    if text.startswith("//") and not bpy.data.filepath:
        raise SwordBlockError(f"the model path '{text}' is relative to the .blend, which is not "
                              "saved: Save the .blend first or choose a model path")
    model = bpy.path.abspath(text)
    if not model.lower().endswith(".onnx"):
        raise SwordBlockError(f"model file '{text}' must end in .onnx")
    return text, model


def job_from_settings(scene):
    """A TrainingJob from the scene's training settings and its dataset and model paths
    (``scene.swordblock``); SwordBlockError if they are unusable."""
    settings = scene.swordblock_training
    name = scene.swordblock.dataset_path
    if name.startswith("//") and not bpy.data.filepath:
        raise SwordBlockError(f"the dataset path '{name}' is relative to the .blend, which is "
                              "not saved: Save the .blend first or choose a dataset path")
    dataset = bpy.path.abspath(name) if name else ""
    if not dataset or not os.path.isfile(dataset):
        raise SwordBlockError(f"dataset '{name}' not found; export a dataset first")
    _text, model = model_setting(scene)
    return TrainingJob(dataset, model, arch=settings.arch, epochs=settings.epochs,
                       hidden=settings.hidden or None,
                       sets=settings.sets if settings.arch == 'direction' else None,
                       levels=settings.levels if settings.arch == 'direction' else None,
                       seed=settings.seed, resume=settings.resume,
                       from_scratch=settings.from_scratch, augment=settings.augment)


_running = []   # the UI's one job at a time


class SWORDBLOCK_OT_train(bpy.types.Operator):
    """Train a model on the dataset in the background (Esc cancels, keeping the best model)"""

    bl_idname = "swordblock.train"
    bl_label = "Train Model"
    bl_options = {'REGISTER'}

    _timer = None
    _job = None
    _scene = None
    _model_text = ""

    @classmethod
    def poll(cls, context):
        if _running:
            cls.poll_message_set("A training is running")
            return False
        if not context.scene.swordblock.dataset_path:
            cls.poll_message_set("Choose a dataset file first (or export one)")
            return False
        return True

    def _start(self, context):
        try:
            self._job = job_from_settings(context.scene).start()
        except SwordBlockError as err:
            self.report({'ERROR'}, str(err))
            return False
        self._scene = context.scene
        self._model_text = context.scene.swordblock.model_path or DEFAULT_MODEL
        _running.append(self._job)
        return True

    def _end(self, context):
        status = context.window_manager.swordblock_training
        _update_status(status, self._job)
        if self._job in _running:
            _running.remove(self._job)
        job = self._job
        if job.state == "DONE":
            try:                    # Evaluate and Preview now read the new model
                self._scene.swordblock.model_path = self._model_text
            except ReferenceError:  # the scene is gone (another file was loaded)
                pass
            final = job.final or {}
            self.report({'INFO'}, f"Trained {os.path.basename(job.out)}: best validation loss "
                                  f"{final.get('best_val_loss', float('nan')):.4g} at epoch "
                                  f"{final.get('best_epoch')}")
            return {'FINISHED'}
        if job.state == "CANCELLED":
            self.report({'WARNING'}, "Training cancelled; the best model so far is kept")
            return {'CANCELLED'}
        self.report({'ERROR'}, f"Training failed: {job.error}")
        return {'CANCELLED'}

    def execute(self, context):
        """Blocking (scripts, headless): train to the end."""
        if not self._start(context):
            return {'CANCELLED'}
        self._job.wait()
        return self._end(context)

    def invoke(self, context, _event):
        if not self._start(context):
            return {'CANCELLED'}
        self._timer = context.window_manager.event_timer_add(0.25, window=context.window)
        context.window_manager.modal_handler_add(self)
        _update_status(context.window_manager.swordblock_training, self._job)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        if event.type == 'ESC':
            self._job.cancel()
        if event.type in {'TIMER', 'ESC'}:
            self._job.poll()
            _update_status(context.window_manager.swordblock_training, self._job)
            for area in context.screen.areas if context.screen else ():
                if area.type == 'VIEW_3D':
                    area.tag_redraw()
            if not self._job.running:
                context.window_manager.event_timer_remove(self._timer)
                self._timer = None
                return self._end(context)
        return {'PASS_THROUGH'}

    def cancel(self, context):
        """Blender ends the modal operator (a file is loaded, the window closes): stop the
        trainer, forget the job and remove the timer, so that Train works again."""
        abandon(self._job, context.window_manager, self._timer)
        self._timer = None


def abandon(job, window_manager, timer=None):
    """Clean up a job whose operator Blender ended: cancel it (the trainer keeps the best
    model so far), remove it from the running jobs, remove ``timer`` and reset the status."""
    if job is not None:
        job.cancel()
        if job in _running:
            _running.remove(job)
        if job.running:   # nobody polls it any more: see it out (terminated if it hangs)
            threading.Thread(target=job.wait, args=(CANCEL_GRACE_S + 10,), daemon=True).start()
    if timer is not None:
        window_manager.event_timer_remove(timer)
    status = getattr(window_manager, "swordblock_training", None)
    if status is not None:
        status.running = False
        status.message = "Cancelled; the best model so far is kept"


class SWORDBLOCK_OT_train_cancel(bpy.types.Operator):
    """Stop the running training; the best model so far is kept"""

    bl_idname = "swordblock.train_cancel"
    bl_label = "Cancel Training"

    @classmethod
    def poll(cls, _context):
        if not _running:
            cls.poll_message_set("No training is running")
            return False
        return True

    def execute(self, context):
        for job in _running:
            job.cancel()
        context.window_manager.swordblock_training.message = "Cancelling..."
        return {'FINISHED'}


class SWORDBLOCK_PT_training(Section, bpy.types.Panel):
    """Train a model on a dataset in a separate process, with progress and cancel"""

    bl_label = "Training"

    def draw(self, context):
        layout = self.layout
        s = context.scene.swordblock_training
        status = context.window_manager.swordblock_training
        col = layout.column()
        col.enabled = not status.running
        col.prop(context.scene.swordblock, "dataset_path")
        col.prop(context.scene.swordblock, "model_path")
        col.prop(s, "arch")
        row = col.row(align=True)
        row.prop(s, "epochs")
        if s.arch == 'direction':
            row.prop(s, "sets")
            row.prop(s, "levels")
        row = col.row(align=True)
        row.prop(s, "hidden")
        row.prop(s, "seed")
        row = col.row(align=True)
        row.prop(s, "from_scratch")
        row.prop(s, "augment")
        row.prop(s, "resume")
        if status.warning:
            layout.label(text=status.warning, icon='ERROR')
        if status.start:
            layout.label(text=status.start, icon='INFO')
        if status.running:
            text = (f"Epoch {status.epoch}/{status.epochs}, {status.eta_s:.0f} s left"
                    if status.epoch else "Starting...")
            layout.progress(factor=status.progress, type='BAR', text=text)
            if status.epoch:
                layout.label(text=f"Loss: training {status.train_loss:.4f}, validation "
                                  f"{status.val_loss:.4f} (best {status.best_val_loss:.4f})")
            layout.operator(SWORDBLOCK_OT_train_cancel.bl_idname, icon='CANCEL')
        else:
            layout.operator(SWORDBLOCK_OT_train.bl_idname, icon='PLAY')
            if status.message:
                layout.label(text=status.message)


CLASSES = (SWORDBLOCK_PG_training, SWORDBLOCK_PG_training_status, SWORDBLOCK_OT_train,
           SWORDBLOCK_OT_train_cancel, SWORDBLOCK_PT_training)


def register():
    bpy.types.Scene.swordblock_training = PointerProperty(type=SWORDBLOCK_PG_training)
    bpy.types.WindowManager.swordblock_training = PointerProperty(
        type=SWORDBLOCK_PG_training_status)


def unregister():
    for job in list(_running):
        job.cancel()
    _running.clear()
    del bpy.types.WindowManager.swordblock_training
    del bpy.types.Scene.swordblock_training
