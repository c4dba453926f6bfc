"""Export training features: scenes (or mocap files) -> Takes -> one dataset file (.npz).

The operator, the ``export`` subcommand and the ``bench export`` figures all go through
``export_takes``.
"""

import dataclasses
import os
import pathlib
import sys
import time

import bpy
from bpy.props import BoolProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from ...core import console
from ...core.errors import SwordBlockError
from ...core.files import check_writable
from ...core.motion import dataset
from ...core.motion.bvh import MOCAP_EXTENSIONS
from ...core.motion.take import Take
from .. import strikes
from ..scene import mapped, take
from ..scene.blendfile import open_blend
from ..setup import mocap_import, roles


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
    keyed = strikes.scene_strikes(scene)
    if keyed:
        result.source["strikes"] = keyed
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


def recorded_sword(scene):
    """Make the sword hand bone itself the character sword (kind 'BONE': head hilt, tail tip)
    when the mocap recorded the blade as a joint named ``sword`` under that hand (Blender's
    BVH importer then runs the hand bone from the grip to the tip, as in the Reallusion
    fighter); returns whether it did."""
    s = scene.swordblock
    bone = s.armature.data.bones.get(s.hand) if s.armature and s.hand else None
    if bone is None or not any(c.name.lower() == "sword" for c in bone.children):
        return False
    s.sword.kind, s.sword.object, s.sword.bone, s.sword.length = 'BONE', s.armature, s.hand, 0.0
    return True


def mocap_scene(path, *, hand=None, attack=None, report=console.report):
    """A fresh scene holding the mocap file at ``path`` with roles auto-assigned, the
    recorded sword (``recorded_sword``) or a sword added to the hand (``hand``: the bone,
    default the auto-detected one) and an attacker sword synthesized from the character's
    blocks (``attack`` False: none, for an attacker clip)."""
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
    if recorded_sword(scene):
        report({'INFO'}, f"Using the recorded sword: bone '{scene.swordblock.hand}' (hilt to tip)")
    else:
        roles.add_sword_to_hand(scene, report=report)
    if attack is False:
        roles.add_attacker_sword(scene, report=console.quiet)
        return scene
    try:
        strikes.synthesize_attacker(scene, report=report)
    except SwordBlockError as err:
        if scene.swordblock.attacker.object is not None:
            raise
        roles.add_attacker_sword(scene, report=console.quiet)
        report({'WARNING'}, f"{err}; the attacker sword stands idle in front of the character")
    return scene


def _input_take(path, fps, hand, report, attack=None):
    path = pathlib.Path(path)
    if not path.is_file():
        raise SwordBlockError(f"input {path} not found")
    ext = path.suffix.lower()
    if ext == ".blend":
        open_blend(path)
        scene = bpy.context.scene
    elif ext in MOCAP_EXTENSIONS:
        scene = mocap_scene(path, hand=hand, attack=attack, report=report)
    else:
        raise SwordBlockError(f"input {path.name}: expected a .blend, .bvh or .fbx file")
    result = scene_take(scene, fps=fps, report=report)
    result.source["file"] = str(path.resolve())
    return result


def recorded_attacks(paths, fps=None, report=console.report):
    """The core Attacks (``core.generate.pairing``) of attacker clips: each fighter's own
    recorded sword is the attacker's blade."""
    from ...core.generate.pairing import attack_of
    return [attack_of(_input_take(p, fps, None, report, attack=False)) for p in paths]


def paired_with(result, attacks, *, per_block=3, report=console.report):
    """Copies of the Take ``result`` whose attacker is a recorded attack meeting each block
    (``core.generate.pairing.paired_takes``), or ``[result]`` as it is where none pairs."""
    from ...core.generate import pairing, synthesis
    rows = synthesis.detect_blocks(result.sword, result.fps, ahead=synthesis.hilt_ahead(result))
    # a recorded attacker replaces the scene's: its record of keyed strikes no longer holds
    alone = dataclasses.replace(result, source={k: v for k, v in result.source.items()
                                                if k != "strikes"})
    paired = pairing.paired_takes(alone, rows, attacks, per_block=per_block)
    if not paired:
        report({'WARNING'}, f"'{result.name}': no block to pair a recorded attack with; kept "
                            "with its own attacker sword")
    return paired or [result]


def export_files(inputs, out, *, append=False, fps=None, hand=None, attackers=(),
                 report=console.report):
    """Export .blend scenes (roles set) or mocap files into the dataset ``out`` (the command
    line's ``export``): a progress line per input on stderr, the dataset's size on stdout.
    ``attackers``: attack clips whose recorded blade paths meet each block (``paired_with``)
    instead of synthesised strikes."""
    check_writable(out, "--out")
    if not os.fspath(out).lower().endswith(".npz"):
        raise SwordBlockError(f"dataset file {out} must end in .npz")
    attacks = recorded_attacks(attackers, fps, report) if attackers else []
    takes = []
    for i, path in enumerate(inputs, 1):
        t0 = time.perf_counter()
        result = _input_take(path, fps, hand, report)
        found = paired_with(result, attacks, report=report) if attacks else [result]
        takes.extend(found)
        paired = f", {len(found)} pairings with recorded attacks" if attacks else ""
        print(f"[{i}/{len(inputs)}] {pathlib.Path(path).name}: {result.num_frames} frames "
              f"sampled at {result.fps:g} fps ({result.source['sampling']}{paired}, "
              f"{time.perf_counter() - t0:.1f} s)", file=sys.stderr, flush=True)
    ds = export_takes(takes, out, append=append, report=report)
    print(f"wrote {out}: {len(ds)} examples from {len(ds.takes)} take(s), "
          f"{ds.layout.in_dim} inputs, {ds.layout.out_dim} outputs", flush=True)
    return ds


# ---------------------------------------------------------------- bench
