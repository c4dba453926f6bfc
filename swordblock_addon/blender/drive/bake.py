"""Bake: simulate a frame range with the model and keep it as a new action.

The new action (Blender 5.0 slotted: one slot for the armature, one for a free character
sword) holds, per model frame, every feature bone's rotation in its own rotation mode (so
the user's rotation modes are kept; quaternions made continuous, Euler angles unwrapped),
the feature roots' locations, and one key for each bone between feature bones (their pose
at the start frame, which the baked rotations assume). Keys go in with
``keyframe_points.add`` + ``foreach_set``. The user's actions are never modified: the
armature's previous action moves to a muted NLA track named "SwordBlock: previous" (where
it keeps a user and can be brought back), and the bake gets a new name.

With the blades' contact response on (the drive's ``contact``), an attacker sword object
whose path the response changed gets the path it was stepped with as a new action too
(keyed at every model frame of the range, its rotation turned with the blade), its own
action kept in a muted NLA track the same way; an attacker bone keeps its keys.
"""

import os

import bpy
import numpy as np
from bpy.props import BoolProperty, IntProperty

from ...core import console
from ...core.motion import features
from ...core.errors import SwordBlockError
from ...core.model.file import Model
from ...core.motion.skeleton import normalized, orthonormal_frame, rotation_channels
from ..scene.animation import add_slot, key_columns, new_action
from ..scene.blendfile import save_blend
from ..scene.take import read_matrices
from .handlers import stop_interactive, stop_playback
from .live import LiveDrive, load_model, scene_model_path

PREVIOUS_TRACK = "SwordBlock: previous"
BAKE_TRACK = "SwordBlock bake"

def _pure_rotation(m):
    m = np.asarray(m, dtype=np.float64)[..., :3, :3]
    return orthonormal_frame(m[..., :, 0], m[..., :, 1])


def _bone_path(name, prop):
    return f'pose.bones["{bpy.utils.escape_identifier(name)}"].{prop}'


def _key_armature(action, drive, poses, frames):
    arm, writer = drive.arm, drive.writer
    slot, bag = add_slot(action, arm)
    bases = writer.bases(np.array([r.local for r in poses]), drive.arm_root)   # (N, J, 4, 4)
    pbones = arm.pose.bones
    feature = [pbones[int(b)] for b in writer.feature]
    rotations = _pure_rotation(bases)
    channels = {}                     # feature slot -> (property, values): one call a mode
    for mode in {pb.rotation_mode for pb in feature}:
        slots = [j for j, pb in enumerate(feature) if pb.rotation_mode == mode]
        prop, values = rotation_channels(rotations[:, slots], mode)
        channels.update((j, (prop, values[:, i])) for i, j in enumerate(slots))
    for j, pb in enumerate(feature):
        if writer.feature_parents[j] < 0:
            key_columns(bag, _bone_path(pb.name, "location"), frames, bases[:, j, :3, 3],
                        group=pb.name)
        prop, values = channels[j]
        key_columns(bag, _bone_path(pb.name, prop), frames, values, group=pb.name)
    # the bones between feature bones: their start pose, which the baked rotations assume
    between = set()
    for b in writer.feature:
        a = writer.parents[b]
        while a >= 0 and a not in set(writer.feature):
            between.add(int(a))
            a = writer.parents[a]
    for b in sorted(between):
        pb = pbones[b]
        basis = writer.basis[b][None]
        key_columns(bag, _bone_path(pb.name, "location"), frames[:1], basis[:, :3, 3],
                    group=pb.name)
        prop, values = rotation_channels(_pure_rotation(basis), pb.rotation_mode)
        key_columns(bag, _bone_path(pb.name, prop), frames[:1], values, group=pb.name)
    return slot


def _key_sword(action, drive, poses, frames):
    obj = drive.sword_obj
    slot, bag = add_slot(action, obj)
    world = drive.sword_matrices(poses)
    if obj.parent is not None:
        parent = np.array(obj.parent.matrix_world) @ np.array(obj.matrix_parent_inverse)
        world = np.linalg.inv(parent) @ world
    key_columns(bag, "location", frames, world[:, :3, 3], group="Object Transforms")
    prop, values = rotation_channels(_pure_rotation(world), obj.rotation_mode)
    key_columns(bag, prop, frames, values, group="Object Transforms")
    return slot


def _turn(a, b):
    """Rotations (N, 3, 3) turning unit vectors ``a`` onto ``b`` (N, 3) the shortest way."""
    v, c = np.cross(a, b), np.sum(a * b, axis=-1)
    K = np.zeros(a.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    return np.eye(3) + K + (K @ K) / np.maximum(1.0 + c, 1e-9)[..., None, None]


def _key_attacker(drive, frames, report):
    """The attacker sword object's responded path as a new action (the contact response),
    assigned to it; None when no contact changed its path or it is a bone."""
    if drive.response is None:
        return None
    path = drive.attacker_path()
    if not drive.response.contacts:
        return None
    role = drive.roles.attacker
    if role.kind == 'BONE':
        report({'WARNING'}, "SwordBlock: the attacker sword is a bone: its keys are left as "
               "they are (the character met the contact response)")
        return None
    obj = drive.scene.objects[role.object]
    keyed = drive.attacker
    world = read_matrices(drive.scene, role, frames, report=report)
    turn = _turn(normalized(keyed[:, 1] - keyed[:, 0]), normalized(path[:, 1] - path[:, 0]))
    world[:, :3, :3] = turn @ world[:, :3, :3]
    world[:, :3, 3] = path[:, 0]
    if obj.parent is not None:
        parent = np.array(obj.parent.matrix_world) @ np.array(obj.matrix_parent_inverse)
        world = np.linalg.inv(parent) @ world
    action = bpy.data.actions.new(f"{obj.name}_SwordBlock_contact")
    slot, bag = add_slot(action, obj)
    key_columns(bag, "location", frames, world[:, :3, 3], group="Object Transforms")
    prop, values = rotation_channels(_pure_rotation(world), obj.rotation_mode)
    key_columns(bag, prop, frames, values, group="Object Transforms")
    _assign(obj, action, slot, frames[0], False)
    return action


def _assign(obj, action, slot, frame_start, nla):
    """Make the bake the object's animation; the previous action goes to a muted track."""
    anim = obj.animation_data_create()
    previous, previous_slot = anim.action, anim.action_slot
    if previous is not None:
        track = anim.nla_tracks.new()
        track.name = PREVIOUS_TRACK
        strip = track.strips.new(previous.name, int(previous.frame_range[0]), previous)
        if previous_slot is not None:
            strip.action_slot = previous_slot
        track.mute = True
        anim.action = None
    if nla:
        track = anim.nla_tracks.new()
        track.name = BAKE_TRACK
        strip = track.strips.new(action.name, int(frame_start), action)
        strip.action_slot = slot
    else:
        anim.action = action
        anim.action_slot = slot


def bake(scene, model, frame_start=None, frame_end=None, *, nla=False, contact=None,
         report=console.report):
    """Simulate ``frame_start``..``frame_end`` (default the scene range) with ``model`` and
    write the result into a new action assigned to the character (and a free character
    sword); ``nla``: put it in an NLA strip instead; ``contact``: the blades' contact
    response (default: the scene's setting; the attacker's responded path becomes its
    action, see the module's docstring). Returns the action. Raises
    SwordBlockError, changing nothing, when the roles are incomplete or the model does not
    fit the character."""
    current, sub = scene.frame_current, scene.frame_subframe
    stop_playback(scene)
    stop_interactive(scene)
    drive = LiveDrive(scene, model, frame_start=frame_start, frame_end=frame_end,
                      contact=contact, report=report)
    try:
        poses = drive.simulate()
    finally:
        drive.restore()
    frames = drive.frames
    action = bpy.data.actions.new(f"{drive.arm.name}_SwordBlock")
    try:
        arm_slot = _key_armature(action, drive, poses, frames)
        sword_slot = _key_sword(action, drive, poses, frames) if drive.sword_obj else None
    except Exception:
        bpy.data.actions.remove(action)         # nothing half-written
        raise
    _assign(drive.arm, action, arm_slot, frames[0], nla)
    if sword_slot is not None:
        _assign(drive.sword_obj, action, sword_slot, frames[0], nla)
    _key_attacker(drive, frames, report)
    scene.frame_set(current, subframe=sub)
    held = len(drive.messages)
    report({'WARNING'} if held else {'INFO'},
           f"SwordBlock: baked {len(frames)} frames ({frames[0]:g}-{frames[-1]:g}) into action "
           f"'{action.name}'" + (f"; {held} unsafe predictions were held, first: "
                                 f"{drive.messages[0]}" if held else "")
           + (f"; the attacker met the blade {len(drive.response.contacts)} times"
              if drive.response is not None else ""))
    return action


class SWORDBLOCK_OT_bake(bpy.types.Operator):
    """Simulate the character's blocks over the frame range and bake them into a new action
    (your own actions are kept, in a muted NLA track)"""

    bl_idname = "swordblock.bake"
    bl_label = "Bake Blocks"
    bl_options = {'REGISTER', 'UNDO'}

    frame_start: IntProperty(name="Start",
                             description="First frame (End not after Start: the scene range)")
    frame_end: IntProperty(name="End", description="Last frame")
    nla: BoolProperty(name="To NLA strip", description="Put the bake in an NLA strip")

    @classmethod
    def poll(cls, context):
        if context.scene.swordblock.armature is None:
            cls.poll_message_set("Set the character armature first (Roles)")
            return False
        return True

    def execute(self, context):
        scene = context.scene
        start, end = (self.frame_start, self.frame_end) if self.frame_end > self.frame_start \
            else (scene.frame_start, scene.frame_end)
        try:
            model = load_model(scene_model_path(scene))
            bake(scene, model, start, end, nla=self.nla, report=self.report)
        except SwordBlockError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        return {'FINISHED'}


CLASSES = (SWORDBLOCK_OT_bake,)


def bake_file(blend, model_path, out, *, frames=None, nla=False, contact=True):
    """Bake the scene file ``blend`` with the model file ``model_path`` over ``frames``
    (start, end; default the scene's range) and save it as ``out`` (the command line's
    ``bake``)."""
    if not os.path.isfile(blend):
        raise SwordBlockError(f"scene file {blend} does not exist")
    model = Model.load(model_path)
    bpy.ops.wm.open_mainfile(filepath=os.path.abspath(blend))
    scene = bpy.context.scene
    start, end = frames if frames else (scene.frame_start, scene.frame_end)
    bake(scene, model, start, end, nla=nla, contact=contact, report=console.report)
    save_blend(out)
    print(f"SwordBlock: wrote {out}")
