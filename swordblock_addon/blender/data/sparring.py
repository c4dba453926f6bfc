"""The generated sparring session as Blender data: an armature with its action, the
character's sword in its right hand and the attacker's keyed sword, roles assigned. Also the
``sample`` command and ``bench sample``."""

import sys
import time

import bpy
import numpy as np
from mathutils import Matrix

from ...core import console
from ...core.errors import SwordBlockError
from ...core.generate import sparring
from ...core.motion.skeleton import (
    continuous_quaternions,
    local_basis,
    matrix_to_quaternion,
    orthonormal_frame,
)
from ..scene.animation import key_columns, new_action
from ..scene.blendfile import save_blend
from ..setup.roles import blade_mesh

CLASSES = ()


def _build_armature(take, scene, name):
    data = bpy.data.armatures.new(name)
    arm = bpy.data.objects.new(name, data)
    scene.collection.objects.link(arm)
    view_layer = scene.view_layers[0]
    with bpy.context.temp_override(scene=scene, view_layer=view_layer, active_object=arm,
                                   object=arm, selected_objects=[arm]):
        view_layer.objects.active = arm
        bpy.ops.object.mode_set(mode='EDIT')
        bones = []
        for j, bone_name in enumerate(take.joint_names):
            eb = data.edit_bones.new(bone_name)
            eb.head, eb.tail = (0.0, 0.0, 0.0), (0.0, float(take.lengths[j]), 0.0)
            eb.matrix = Matrix(take.rest[j].tolist())
            if take.parents[j] >= 0:
                eb.parent = bones[take.parents[j]]
            eb.use_connect = False
            bones.append(eb)
        bpy.ops.object.mode_set(mode='OBJECT')
    for pb in arm.pose.bones:
        pb.rotation_mode = 'QUATERNION'
    return arm


def _key_pose(arm, take):
    """Key the take's joints as the armature's action (root location, bone quaternions)."""
    basis = local_basis(take.rest, take.parents, take.joints)
    quats = continuous_quaternions(matrix_to_quaternion(basis[..., :3, :3]), axis=0)
    _, bag = new_action(arm, f"{take.name} motion")
    for j, bone_name in enumerate(take.joint_names):
        path = f'pose.bones["{bpy.utils.escape_identifier(bone_name)}"]'
        if take.parents[j] < 0:
            key_columns(bag, path + ".location", take.frames, basis[:, j, :3, 3],
                        group=bone_name)
        key_columns(bag, path + ".rotation_quaternion", take.frames, quats[:, j],
                    group=bone_name)


def _attacker_rotation(take, info):
    if info is not None and info.attacker_rotation is not None:
        return info.attacker_rotation
    blade = take.attacker[:, 1] - take.attacker[:, 0]
    return orthonormal_frame(np.broadcast_to([1.0, 0.0, 0.0], blade.shape), blade)


def build_session(take, scene, name="SwordBlock session", *, info=None, report=console.report):
    """Make ``take`` (a generated session) Blender data in ``scene``: an armature whose action
    plays the take back, the character sword parented to the hand bone, the attacker sword
    keyed from the take (its roll from ``info.attacker_rotation`` when given), the roles set,
    scene fps and frame range matching. Returns the armature object.

    Both actions have a key on every frame: they are the session's recorded motion (the
    training data, as mocap would be: the attacker's strikes as the generator played them,
    blocked, bounced back or through), not authored strikes; those (the Strikes panel, the
    demo's test strikes) are sparse keys (``blender.strikes.key_sequence``)."""
    if np.any(take.armature != np.eye(4)):
        raise SwordBlockError("build_session needs a take whose armature is at the origin")
    blade = float(np.linalg.norm(take.sword[0, 1] - take.sword[0, 0]))
    arm = _build_armature(take, scene, name)
    _key_pose(arm, take)

    hand = take.joint_names[take.roles["hand"]]
    sword = bpy.data.objects.new(f"{name} sword", blade_mesh(f"{name} sword", blade))
    scene.collection.objects.link(sword)
    sword.parent = arm
    sword.parent_type = 'BONE'
    sword.parent_bone = hand
    sword.matrix_parent_inverse = Matrix.Identity(4)
    grip = np.eye(4)
    grip[:3, :3], grip[:3, 3] = sparring.GRIP_ROTATION, sparring.GRIP
    to_head = np.eye(4)
    to_head[1, 3] = -float(take.lengths[take.roles["hand"]])
    sword.matrix_basis = Matrix((to_head @ grip).tolist())

    length = float(np.linalg.norm(take.attacker[0, 1] - take.attacker[0, 0]))
    attacker = bpy.data.objects.new(f"{name} attacker sword",
                                    blade_mesh(f"{name} attacker sword", length))
    scene.collection.objects.link(attacker)
    attacker.rotation_mode = 'QUATERNION'
    rot = _attacker_rotation(take, info)
    _, bag = new_action(attacker, f"{take.name} attacker")
    key_columns(bag, "location", take.frames, take.attacker[:, 0], group="Object Transforms")
    key_columns(bag, "rotation_quaternion", take.frames,
                continuous_quaternions(matrix_to_quaternion(rot), axis=0),
                group="Object Transforms")

    s = scene.swordblock
    s.armature = arm
    s.joints.clear()
    for bone_name in take.joint_names:
        s.joints.add().name = bone_name
    for role, j in take.roles.items():
        if role not in ("left_hip", "right_hip"):
            setattr(s, role, take.joint_names[j])
    for prop, obj, size in ((s.sword, sword, blade), (s.attacker, attacker, length)):
        prop.kind, prop.object, prop.bone, prop.length = 'OBJECT', obj, "", size
    s.fps = take.fps
    scene.render.fps, scene.render.fps_base = int(round(take.fps)), round(take.fps) / take.fps
    scene.frame_start, scene.frame_end = int(take.frames[0]), int(take.frames[-1])
    scene.frame_set(scene.frame_start)
    report({'INFO'}, f"Built '{name}': {take.num_frames} frames, {take.num_joints} joints")
    return arm


def _progress(message):
    print(f"SwordBlock: {message}", file=sys.stderr, flush=True)


def sample_files(*, minutes, seed, fps, out=None, dataset=None):
    """Generate a sparring session and write it as a .blend (``out``) and/or a dataset
    (``dataset``): the command line's ``sample``. Progress on stderr, what it wrote on
    stdout; both outputs are checked before anything is generated."""
    from ...core.files import check_writable
    if not out and not dataset:
        raise SwordBlockError("sample needs --out FILE.blend and/or --dataset FILE.npz")
    for option, path, ext in (("--out", out, ".blend"), ("--dataset", dataset, ".npz")):
        if path:
            check_writable(path, option)
            if not path.lower().endswith(ext):
                raise SwordBlockError(f"{option} must be a {ext} file, not '{path}'")
    start = time.perf_counter()
    take, info = sparring.generate_session(minutes, seed, fps)
    _progress(f"generated {take.num_frames} frames, {len(info.strikes)} strikes "
              f"in {time.perf_counter() - start:.1f} s")
    written = []
    if dataset:
        from ...core.motion.dataset import Dataset
        ds = Dataset.from_takes([take], report=console.quiet)
        ds.save(dataset)
        written.append(f"{dataset} ({len(ds)} examples)")
    if out:
        bpy.ops.wm.read_homefile(use_empty=True)
        build_session(take, bpy.context.scene, info=info, report=console.quiet)
        save_blend(out)
        written.append(out)
    print(f"SwordBlock: a {minutes:g}-minute session ({take.num_frames} frames at {fps:g} fps, "
          f"{len(info.strikes)} strikes, seed {seed}); wrote {' and '.join(written)}",
          flush=True)
