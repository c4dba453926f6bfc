"""Bake: simulate a frame range with the model and keep it as a new action.

The new action (Blender 5.0 slotted: one slot for the armature, one for a free character
sword) holds, per model frame, every feature bone's rotation in its own rotation mode (so
the user's rotation modes are kept; quaternions made continuous, Euler angles unwrapped),
the feature roots' locations, and one key for each bone between feature bones (their pose
at the start frame, which the baked rotations assume). Keys go in with
``keyframe_points.add`` + ``foreach_set``.

What a bake leaves in the file (``bake``'s docstring has the rule): a new action named for
the character and what drove it, '<armature> blocks <attacker>' (then ' 2', ' 3', ...);
the action assigned before it kept, muted, in an NLA track: the user's own in "SwordBlock:
previous", an earlier bake in a track named after it. Nothing of the user's is modified.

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
from ...core.errors import SwordBlockError
from ...core.generate import strikes as core_strikes
from ...core.model.file import Model
from ...core.motion.skeleton import (
    interpolate_matrices,
    normalized,
    orthonormal_frame,
    rotation_channels,
    turn_between,
)
from .. import strikes
from ..reporting import run_reported
from ..scene.animation import add_slot, key_columns
from ..scene.blendfile import save_blend
from ..scene.take import read_matrices
from .handlers import stop_interactive, stop_playback
from .live import LiveDrive, load_model, scene_model_path

PREVIOUS_TRACK = "SwordBlock: previous"   # the user's own action, moved aside by a bake
BAKE_KEY = "swordblock_bake"      # a bake's custom property: what drove it; marks it a bake
NAME_BYTES = 63                   # names SwordBlock gives fit Blender 4.5's IDs and NLA tracks


def _pure_rotation(m):
    m = np.asarray(m, dtype=np.float64)[..., :3, :3]
    return orthonormal_frame(m[..., :, 0], m[..., :, 1])


def _bone_path(name, prop):
    return f'pose.bones["{bpy.utils.escape_identifier(name)}"].{prop}'


def _key_armature(action, drive, poses, frames):
    arm, writer = drive.arm, drive.writer
    slot, bag = add_slot(action, arm)
    bases = writer.bases(drive.armature_matrices(np.array([r.local for r in poses]),
                                                 np.array([r.frame for r in poses])))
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


def _clip(text, size=NAME_BYTES):
    """``text`` cut to at most ``size`` bytes of UTF-8 (on a character boundary)."""
    data = text.encode("utf-8")
    return text if len(data) <= size else data[:size].decode("utf-8", "ignore").rstrip()


def bake_name(armature, attacker, objects=()):
    """The name of a new bake of ``armature`` driven by ``attacker`` (names): '<armature>
    blocks <attacker>' (``free_name``)."""
    return free_name(f"{armature} blocks {attacker}", objects)


def free_name(base, objects=()):
    """``base``, else its first free take '<base> 2', '<base> 3', ...: free among the file's
    actions and the NLA tracks of ``objects``, so that Blender neither renames it ('.001')
    nor finds it taken; at most NAME_BYTES bytes (the base is cut, not the take)."""
    taken = {a.name for a in bpy.data.actions}
    for obj in objects:
        if obj.animation_data is not None:
            taken.update(t.name for t in obj.animation_data.nla_tracks)
    take = 1
    while True:
        suffix = f" {take}" if take > 1 else ""
        name = _clip(base, NAME_BYTES - len(suffix)) + suffix
        if name not in taken:
            return name
        take += 1


def _keep(anim, action, slot):
    """Move ``action`` (with ``slot``) aside into a muted NLA track of its own (the rule in
    ``bake``), unless one of ``anim``'s tracks already holds it."""
    if any(strip.action == action and (slot is None or strip.action_slot == slot)
           for track in anim.nla_tracks for strip in track.strips):
        return
    if BAKE_KEY in action:
        name = action.name
    elif PREVIOUS_TRACK in anim.nla_tracks:
        name = f"{PREVIOUS_TRACK}: {action.name}"
    else:
        name = PREVIOUS_TRACK
    track = anim.nla_tracks.new()
    track.name = _clip(name)
    strip = track.strips.new(action.name, int(action.frame_range[0]), action)
    if slot is not None:
        strip.action_slot = slot
    track.mute = True


def _key_attacker(drive, frames, report):
    """The attacker sword object's responded path (the contact response) as a new action of
    sparse keys (``strikes.fit_keys``, within the Strikes panel's tolerance of the path at
    every model frame),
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
    keyed, path = drive.attacker, drive.to_world(path)
    world = read_matrices(drive.scene, role, frames, report=report)
    world[:, :3, :3] = turn_between(normalized(keyed[:, 1] - keyed[:, 0]),
                                    normalized(path[:, 1] - path[:, 0])) @ world[:, :3, :3]
    world[:, :3, 3] = path[:, 0]
    mode = strikes.rotation_mode(obj)
    # the responded path is known at the model frames only: the fit holds it there
    keys = core_strikes.fit_keys(_frame_sampler(frames - frames[0], world),
                                 int(round(frames[-1] - frames[0])), mode=mode,
                                 parent=strikes.parent_matrix(obj), substeps=1,
                                 blade=float(np.linalg.norm(path[0, 1] - path[0, 0])))
    action = bpy.data.actions.new(free_name(f"{obj.name} meets {drive.arm.name}", [obj]))
    slot, _ = add_slot(action, obj)
    _assign(obj, action, slot, frames[0], False)
    strikes.key_channels(obj, frames[0] + keys.frames, keys)
    return action


def _frame_sampler(offsets, world):
    """``sample(x) -> (hilt (N, 3), rotation (N, 3, 3))`` of world matrices (K, 4, 4) given
    at frame ``offsets`` (K,), between them interpolated (``skeleton.interpolate_matrices``):
    the path ``fit_keys`` fits."""
    def sample(x):
        rows = np.interp(np.asarray(x, dtype=np.float64), offsets, np.arange(len(offsets)))
        i0 = np.minimum(np.floor(rows).astype(int), len(offsets) - 1)
        m = interpolate_matrices(world, i0, rows - i0)
        return m[:, :3, 3], m[:, :3, :3]
    return sample

def _assign(obj, action, slot, frame_start, nla):
    """Make the bake the object's animation; the previous action goes to a muted track."""
    anim = obj.animation_data_create()
    previous, previous_slot = anim.action, anim.action_slot
    if previous is not None:
        _keep(anim, previous, previous_slot)
        anim.action = None
    if nla:
        track = anim.nla_tracks.new()
        track.name = action.name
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
    fit the character.

    The rule: nothing of the user's is overwritten, and every action is kept once.

    - The action is new, named for the character and what drove it: '<armature> blocks
      <attacker>' (the attacker sword's object or bone), the next take '<...> 2', '<...> 3'
      when that name is taken (``bake_name``). Its custom property ``swordblock_bake``
      says what drove it (attacker, model file, frames) and marks it a bake.
    - The action each object played before moves, muted and with its slot, into an NLA
      track of its own, where it keeps a user and can be brought back: the user's own
      action into "SwordBlock: previous" (a second one of the user's, assigned later, into
      "SwordBlock: previous: <its name>"), an earlier bake into a track named after it. An
      action that one of the object's tracks already holds is not added again.
    - ``nla``: the bake goes into a track named after it, and plays from there.

    So three bakes in a row of a character that played 'Walk' leave 'Walk' in "SwordBlock:
    previous", the first two bakes in muted tracks of their names, and the third playing;
    every track name is distinct. The operator is one undo step."""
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
    role = drive.roles.attacker
    objects = [drive.arm] + ([drive.sword_obj] if drive.sword_obj else [])
    action = bpy.data.actions.new(bake_name(drive.arm.name, role.bone or role.object,
                                            objects))
    action[BAKE_KEY] = {"attacker": role.bone or role.object,
                        "model": os.path.basename(getattr(model, "path", None) or ""),
                        "frames": [float(frames[0]), float(frames[-1])]}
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
        return run_reported(self, lambda: bake(scene, load_model(scene_model_path(scene)), start,
                                               end, nla=self.nla, report=self.report))


CLASSES = (SWORDBLOCK_OT_bake,)


def bake_file(blend, model_path, out, *, frames=None, nla=False, contact=True):
    """Bake the scene file ``blend`` with the model file ``model_path`` over ``frames``
    (start, end; default the scene's range, and inside it) and save it as ``out`` (the
    command line's ``bake``): the bake's summary on stdout, its report on stderr."""
    from ...core.files import check_writable
    from ..scene.blendfile import open_blend
    check_writable(out, "--out")
    if not out.lower().endswith(".blend"):
        raise SwordBlockError(f"--out must be a .blend file, not '{out}'")
    if not os.path.isfile(blend):
        raise SwordBlockError(f"scene file {blend} does not exist")
    model = Model.load(model_path)
    open_blend(blend, "scene file")
    scene = bpy.context.scene
    start, end = frames if frames else (scene.frame_start, scene.frame_end)
    if start < scene.frame_start or end > scene.frame_end:
        raise SwordBlockError(
            f"--frames {start}-{end} is outside the scene's frame range "
            f"{scene.frame_start}-{scene.frame_end} ({os.path.basename(blend)})")
    action = bake(scene, model, start, end, nla=nla, contact=contact, report=console.report)
    save_blend(out)
    print(f"SwordBlock: baked frames {start}-{end} into action '{action.name}'; wrote {out}",
          flush=True)
