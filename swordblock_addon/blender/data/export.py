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

from ...core.motion import dataset
from ...core.errors import SwordBlockError
from ...core.motion.bvh import MOCAP_EXTENSIONS
from ...core.motion.take import Take
from ..setup import mocap_import, roles
from .. import strikes
from ..scene import mapped, take
from ..scene.animation import key_columns, new_action
from ...core import console


def scene_take(scene, *, fps=None, report=console.report, **options):
    """The Take of a scene with its roles set, on the canonical skeleton (a character that
    is not the canonical rig is read through its bone mapping and retargeted, so that
    datasets of any rigs append into one), with provenance in ``take.source``."""
    params = roles.read_roles(scene)
    arm = scene.objects.get(params.armature)
    retarget = arm is not None and not mapped.is_canonical(arm)
    if retarget:
        params = mapped.mapped_roles(arm, params)
    result = take.read_take(scene, params, fps=fps, report=report, **options)
    if retarget:
        result = mapped.build_retarget(arm, params, result).take_in(result)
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


def export_files(inputs, out, *, append=False, fps=None, hand=None, report=console.report):
    """Export .blend scenes (roles set) or mocap files into the dataset ``out`` (the command
    line's ``export``): a progress line per input, the dataset's size at the end."""
    takes = []
    for i, path in enumerate(inputs, 1):
        t0 = time.perf_counter()
        result = _input_take(path, fps, hand, report)
        takes.append(result)
        print(f"[{i}/{len(inputs)}] {pathlib.Path(path).name}: {result.num_frames} frames "
              f"sampled at {result.fps:g} fps ({result.source['sampling']}, "
              f"{time.perf_counter() - t0:.1f} s)", flush=True)
    ds = export_takes(takes, out, append=append, report=report)
    print(f"wrote {out}: {len(ds)} examples from {len(ds.takes)} take(s), "
          f"{ds.layout.in_dim} inputs, {ds.layout.out_dim} outputs", flush=True)
    return ds


# ---------------------------------------------------------------- bench
