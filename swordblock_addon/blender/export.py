"""Export training features: scenes (or mocap files) -> Takes -> one dataset file (.npz).

The operator, the ``export`` subcommand and the ``bench export`` figures all go through
``export_takes``.
"""

import contextlib
import math
import os
import pathlib
import statistics
import sys
import tempfile
import time

import bpy
import numpy as np
from bpy.props import BoolProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from ..core import dataset
from ..core.errors import SwordBlockError
from ..core.take import Take
from . import mocap_import, roles, strikes, take
from .animation import key_columns, new_action
from ..core import console

MOCAP_EXTENSIONS = (".bvh", ".fbx")


def scene_take(scene, *, fps=None, report=console.report, **options):
    """The Take of a scene with its roles set, with provenance in ``take.source``."""
    params = roles.read_roles(scene)
    result = take.read_take(scene, params, fps=fps, report=report, **options)
    result.source["file"] = bpy.data.filepath or None
    return result


def export_takes(sources, path, *, append=False, fps=None, report=console.report):
    """Write (or with ``append`` extend) the dataset at ``path`` from scenes and/or Takes.

    Scenes are read with their roles (``read_roles``) at ``fps`` (default: each scene's model
    fps). Appending to a file that does not exist yet creates it. Returns the Dataset.
    SwordBlockError (the file untouched) for bad roles, too few frames or a layout that does
    not match the dataset appended to.
    """
    path = os.fspath(path)
    if not path.lower().endswith(".npz"):
        raise SwordBlockError(f"dataset file {path} must end in .npz")
    takes = [s if isinstance(s, Take) else scene_take(s, fps=fps, report=report)
             for s in sources]
    if not takes:
        raise SwordBlockError("nothing to export: no scenes or takes given")
    if append and os.path.exists(path):
        return dataset.append_takes(path, takes, report=report)
    ds = dataset.Dataset.from_takes(takes, report=report)
    ds.save(path)
    return ds


# ---------------------------------------------------------------- operator


class SWORDBLOCK_OT_export_dataset(bpy.types.Operator, ExportHelper):
    """Write the training features of this scene's take (its roles, its frame range)"""

    bl_idname = "swordblock.export_dataset"
    bl_label = "Export Dataset"
    bl_options = {'REGISTER'}

    filename_ext = ".npz"
    filter_glob: StringProperty(default="*.npz", options={'HIDDEN'})
    append: BoolProperty(
        name="Append to existing dataset", default=False,
        description="Add this take to the dataset file instead of replacing it "
                    "(the rig and fps must match)")

    @classmethod
    def poll(cls, context):
        settings = getattr(context.scene, "swordblock", None)
        if settings is None or settings.armature is None:
            cls.poll_message_set("Set the character armature in Roles first")
            return False
        return True

    def execute(self, context):
        try:
            ds = export_takes([context.scene], self.filepath, append=self.append,
                              report=self.report)
        except SwordBlockError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Wrote {len(ds)} examples from {len(ds.takes)} take(s) to "
                              f"{bpy.path.basename(self.filepath)}")
        context.scene.swordblock.dataset_path = self.filepath
        return {'FINISHED'}


CLASSES = (SWORDBLOCK_OT_export_dataset,)


# ---------------------------------------------------------------- command line


def mocap_scene(path, *, hand=None, report=console.report):
    """A fresh scene holding the mocap file at ``path`` with roles auto-assigned, a sword on
    the hand (``hand``: the bone, default the auto-detected one) and an attacker sword
    synthesized from the character's blocks."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    armature = mocap_import.import_mocap(scene, [str(path)], report=report)[0]
    if scene.swordblock.armature != armature:
        roles.auto_assign(scene, armature, report=report)
    if hand:
        if hand not in armature.data.bones:
            raise SwordBlockError(f"--hand {hand}: no such bone in {pathlib.Path(path).name}")
        scene.swordblock.hand = hand
        if hand not in {j.name for j in scene.swordblock.joints}:
            scene.swordblock.joints.add().name = hand
    roles.add_sword_to_hand(scene, report=report)
    strikes.synthesize_attacker(scene, report=report)
    return scene


def _input_take(path, fps, hand, report):
    path = pathlib.Path(path)
    if not path.is_file():
        raise SwordBlockError(f"input {path} not found")
    ext = path.suffix.lower()
    if ext == ".blend":
        try:
            bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
        except RuntimeError as err:
            raise SwordBlockError(f"{path.name} could not be opened as a .blend "
                                  f"({str(err).strip().splitlines()[-1]})") from None
        scene = bpy.context.scene
    elif ext in MOCAP_EXTENSIONS:
        scene = mocap_scene(path, hand=hand, report=report)
    else:
        raise SwordBlockError(f"input {path.name}: expected a .blend, .bvh or .fbx file")
    result = scene_take(scene, fps=fps, report=report)
    result.source["file"] = str(path.resolve())
    return result


def cli_export(args):
    """``swordblock export INPUTS --out FILE [--append] [--fps N] [--hand BONE]``."""
    takes = []
    for i, path in enumerate(args.inputs, 1):
        t0 = time.perf_counter()
        result = _input_take(path, args.fps, args.hand, console.report)
        takes.append(result)
        print(f"[{i}/{len(args.inputs)}] {pathlib.Path(path).name}: {result.num_frames} frames "
              f"sampled at {result.fps:g} fps ({result.source['sampling']}, "
              f"{time.perf_counter() - t0:.1f} s)", flush=True)
    ds = export_takes(takes, args.out, append=args.append, report=console.report)
    print(f"wrote {args.out}: {len(ds)} examples from {len(ds.takes)} take(s), "
          f"{ds.layout.in_dim} inputs, {ds.layout.out_dim} outputs", flush=True)
    return 0


# ---------------------------------------------------------------- bench


MOCAP = pathlib.Path(__file__).resolve().parents[2].parent / "shared" / "mocap"
BENCH_CLIP = MOCAP / "cmu_02_07_swordplay.bvh"


def _quiet(*_args, **_kwargs):
    pass


def _bench_scene():
    """The CMU clip imported, roles assigned, a sword on the hand and a keyed attacker."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    mocap_import.import_mocap(scene, [str(BENCH_CLIP)], report=_quiet)
    roles.add_sword_to_hand(scene, report=_quiet)
    attacker = key_attacker(scene, scene.frame_start, scene.frame_end)
    scene.swordblock.attacker.kind = 'OBJECT'
    scene.swordblock.attacker.object = attacker
    scene.swordblock.attacker.length = 0.9
    return scene


def key_attacker(scene, start, end, *, name="Attacker sword"):
    """An empty keyed along a simple sweep in front of the origin (bulk keys), linked to
    the scene; for tests and the bench when no attacker sword is recorded."""
    obj = bpy.data.objects.new(name, None)
    scene.collection.objects.link(obj)
    frames = np.arange(start, end + 1, 5, dtype=np.float64)
    phase = (frames - start) / max(end - start, 1) * 2 * math.pi * 3
    values = {("location", 0): 0.6 * np.sin(phase), ("location", 1): 0.8 + 0.0 * phase,
              ("location", 2): 1.3 + 0.3 * np.cos(phase), ("rotation_euler", 0): 0.5 * phase,
              ("rotation_euler", 1): 0.2 * np.sin(phase)}
    _, bag = new_action(obj, f"{name} action")
    key_columns(bag, "location", frames, np.column_stack([values[("location", i)]
                                                          for i in range(3)]))
    key_columns(bag, "rotation_euler", frames, np.column_stack([values[("rotation_euler", i)]
                                                                for i in range(2)]))
    return obj


def bench(args):
    """``bench export``: CMU clip (100 bones, 60 fps sampled at 30) from the imported armature
    to the written dataset; medians of ``args.repeat`` runs."""
    if not BENCH_CLIP.is_file():
        print(f"bench export: skipped: {BENCH_CLIP.name} not found in {MOCAP} "
              "(a fresh clone has no ../shared)", file=sys.stderr)
        return 0
    with _stdout_to_stderr():
        figures = _bench_figures(max(1, int(args.repeat)))
    console.figures(figures, args.json)
    return 0


@contextlib.contextmanager
def _stdout_to_stderr():
    """Send everything written to stdout (the importers' chatter, C level too) to stderr."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _bench_figures(repeat):
    imports, exports, fast, slow, feats = [], [], [], [], []
    with tempfile.TemporaryDirectory() as folder:
        out = os.path.join(folder, "bench.npz")
        for _ in range(repeat):
            bpy.ops.wm.read_homefile(use_empty=True)
            t0 = time.perf_counter()
            mocap_import.import_mocap(bpy.context.scene, [str(BENCH_CLIP)], report=_quiet)
            imports.append(time.perf_counter() - t0)
        scene = _bench_scene()
        params = roles.read_roles(scene)
        bones = len(scene.objects[params.armature].pose.bones)
        for _ in range(repeat):
            t0 = time.perf_counter()
            result = take.read_take(scene, params, report=_quiet)
            t1 = time.perf_counter()
            ds = dataset.Dataset.from_takes([result], report=_quiet)
            t2 = time.perf_counter()
            ds.save(out)
            t3 = time.perf_counter()
            exports.append(t3 - t0)
            fast.append(t1 - t0)
            feats.append(t2 - t1)
        for _ in range(max(1, min(repeat, 3))):
            t0 = time.perf_counter()
            take.read_take(scene, params, method="frame_set", report=_quiet)
            slow.append(time.perf_counter() - t0)
    frames = result.num_frames
    figures = {
        "clip": BENCH_CLIP.name, "bones": bones, "joints": result.num_joints,
        "scene_fps": round(result.source["scene_fps"], 3), "fps": result.fps,
        "frames": frames, "sampling": result.source["sampling"], "repeat": repeat,
        "export_frames_per_s": frames / statistics.median(exports),
        "export_s": statistics.median(exports),
        "import_s": statistics.median(imports),
        "read_take_s": statistics.median(fast),
        "features_s": statistics.median(feats),
        "frame_set_read_take_s": statistics.median(slow),
        "fast_path_speedup": statistics.median(slow) / statistics.median(fast),
        "cpu_count": os.cpu_count(),
    }
    return figures
