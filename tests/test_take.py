"""Reading scenes into Takes (blender/take.py): sampling, the numpy fast path against
frame_set, and values against pose.bones matrices read with mathutils."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
from mathutils import Matrix, Vector  # noqa: E402

from swordblock_addon import bench
from swordblock_addon.blender.scene import animation, take
from swordblock_addon.blender.setup import mocap_import, roles
from swordblock_addon.core.errors import SwordBlockError

KEY_FRAMES = np.array([1, 4, 9, 13, 20, 26, 33], dtype=np.float64)
SPEC = (  # name, parent, head, tail, rotation mode
    ("hips", None, (0, 0, 1.0), (0, 0, 1.1), 'QUATERNION'),
    ("spine", "hips", (0, 0, 1.1), (0, 0, 1.3), 'XYZ'),
    ("chest", "spine", (0, 0, 1.3), (0, 0, 1.5), 'ZXY'),
    ("arm.R", "chest", (0.2, 0, 1.45), (0.45, 0.05, 1.3), 'AXIS_ANGLE'),
    ("hand.R", "arm.R", (0.45, 0.05, 1.3), (0.55, 0.1, 1.25), 'YZX'),
    ("blade", "hand.R", (0.55, 0.1, 1.25), (0.6, 0.9, 1.3), 'QUATERNION'),
    ("thigh.L", "hips", (-0.1, 0, 0.95), (-0.1, 0.02, 0.5), 'XZY'),
    ("foot.L", "thigh.L", (-0.1, 0.02, 0.5), (-0.1, 0.1, 0.05), 'ZYX'),
    ("thigh.R", "hips", (0.1, 0, 0.95), (0.1, 0.02, 0.5), 'QUATERNION'),
    ("foot.R", "thigh.R", (0.1, 0.02, 0.5), (0.1, 0.1, 0.05), 'XYZ'),
)
JOINTS = tuple(s[0] for s in SPEC if s[0] != "blade")


def _key(bag, path, index, frames, values, interpolation=None):
    fc = animation.new_fcurve(bag, path, index)
    fc.keyframe_points.add(len(frames))
    fc.keyframe_points.foreach_set("co", np.column_stack([frames, values]).ravel())
    if interpolation is not None:
        fc.keyframe_points.foreach_set("interpolation", np.full(len(frames), interpolation))
    fc.update()


def _bag(obj, name):
    action = bpy.data.actions.new(name)
    obj.animation_data_create().action = action
    obj.animation_data.action_slot = action.slots.new(id_type='OBJECT', name=obj.name)
    return animation.slot_channelbag(action, obj.animation_data.action_slot)


def _synthetic_rig(scene, connect=False):
    """An armature keyed with every rotation mode, Bezier / constant / linear keys at
    irregular frames, scaled bones, an animated object transform, and (``connect``)
    connected bones that carry location keys (which Blender ignores)."""
    arm = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
    scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode='EDIT')
    for name, parent, head, tail, _ in SPEC:
        eb = arm.data.edit_bones.new(name)
        eb.head, eb.tail, eb.roll = head, tail, 0.3 * len(name)
        if parent:
            eb.parent = arm.data.edit_bones[parent]
            eb.use_connect = connect and name in ("hand.R", "foot.L")
    bpy.ops.object.mode_set(mode='OBJECT')
    bag = _bag(arm, "synthetic")
    rng = np.random.default_rng(3)
    n = len(KEY_FRAMES)
    for i, (name, _, _, _, mode) in enumerate(SPEC):
        arm.pose.bones[name].rotation_mode = mode
        path = f'pose.bones["{name}"]'
        interp = (None, 0, 1)[i % 3]  # Bezier (default), constant, linear
        channel, size, centre = {'QUATERNION': ("rotation_quaternion", 4, 0.0),
                                 'AXIS_ANGLE': ("rotation_axis_angle", 4, 0.5)}.get(
            mode, ("rotation_euler", 3, 0.0))
        for k in range(size):
            base = 1.0 if channel == "rotation_quaternion" and k == 0 else centre
            _key(bag, f"{path}.{channel}", k, KEY_FRAMES, base + rng.normal(0, 0.4, n), interp)
        for k in range(3):
            _key(bag, f"{path}.location", k, KEY_FRAMES, rng.normal(0, 0.05, n), interp)
            if name in ("spine", "hand.R"):
                _key(bag, f"{path}.scale", k, KEY_FRAMES, rng.normal(1, 0.1, n), interp)
    for k in range(3):
        _key(bag, "location", k, KEY_FRAMES, rng.normal(0, 0.3, n))
    _key(bag, "rotation_euler", 2, KEY_FRAMES, rng.normal(0, 0.5, n))
    scene.frame_start, scene.frame_end = 1, 33
    return arm


def _attacker(scene):
    """An attacker empty with quaternion keys, parented to a scaled, rotated empty."""
    pivot = bpy.data.objects.new("Pivot", None)
    scene.collection.objects.link(pivot)
    pivot.location, pivot.rotation_euler = (0.1, 0.2, 0.3), (0.1, 0.2, 0.3)
    pivot.scale = (1.2, 1.2, 1.2)
    obj = bpy.data.objects.new("Attacker", None)
    scene.collection.objects.link(obj)
    obj.rotation_mode = 'QUATERNION'
    obj.parent = pivot
    obj.matrix_parent_inverse = Matrix.Translation((0.05, 0.0, 0.0))
    bag = _bag(obj, "attack")
    frames = np.array([1.0, 10.0, 22.0, 33.0])
    for k, base in enumerate((0.3, 0.9, 1.3)):
        _key(bag, "location", k, frames, base + 0.2 * np.sin(frames + k))
    for k in range(4):
        _key(bag, "rotation_quaternion", k, frames,
             (1.0, 0.9, 0.7, 0.8)[k] * np.cos(frames * (k + 1) * 0.1))
    return obj


def _synthetic_roles(arm, attacker):
    return roles.RoleParams(
        armature=arm.name, joints=JOINTS, parents=(-1, 0, 1, 2, 3, 0, 5, 0, 7),
        roles={"left_foot": 6, "right_foot": 8, "left_hip": 5, "right_hip": 7, "centre": 2,
               "hand": 4},
        sword=roles.SwordParams('BONE', arm.name, "blade", arm.data.bones["blade"].length),
        attacker=roles.SwordParams('OBJECT', attacker.name, "", 0.8), fps=30.0)


def _assert_same(a, b, tol=1e-5):
    for key in ("joints", "armature", "sword", "sword_normal", "attacker", "frames"):
        np.testing.assert_allclose(getattr(a, key), getattr(b, key), atol=tol, rtol=0, err_msg=key)


@pytest.mark.parametrize("scene_fps, connect", [(24, False), (30, True), (120, False)])
def test_fast_path_equals_frame_set_on_synthetic_rig(scene, scene_fps, connect):
    scene.render.fps = scene_fps
    arm = _synthetic_rig(scene, connect)
    if scene_fps == 120:
        scene.frame_end = 120
    params = _synthetic_roles(arm, _attacker(scene))
    scene.frame_set(5)
    fast = take.read_take(scene, params, method="fast")
    slow = take.read_take(scene, params, method="frame_set")
    assert fast.source["sampling"] == "fast" and slow.source["sampling"] == "frame_set"
    assert scene.frame_current == 5 and scene.frame_subframe == 0.0
    step = scene_fps / 30
    np.testing.assert_allclose(fast.frames, 1 + step * np.arange(len(fast.frames)))
    assert fast.frames[-1] <= scene.frame_end < fast.frames[-1] + step
    _assert_same(fast, slow)
    # the default picks the fast path here
    assert take.read_take(scene, params).source["sampling"] == "fast"


def test_values_match_pose_bones_read_with_mathutils(scene):
    scene.render.fps = 24  # 30 fps samples need subframes
    arm = _synthetic_rig(scene)
    attacker = _attacker(scene)
    params = _synthetic_roles(arm, attacker)
    result = take.read_take(scene, params)
    for row in (0, 7, 20, len(result.frames) - 1):
        frame = 1 + 0.8 * row
        scene.frame_set(int(frame), subframe=frame - int(frame))
        for j, name in enumerate(JOINTS):
            world = arm.matrix_world @ arm.pose.bones[name].matrix
            np.testing.assert_allclose(result.joints[row, j], np.array(world), atol=1e-5)
        blade = arm.matrix_world @ arm.pose.bones["blade"].matrix
        tip = blade.translation + blade.col[1].xyz.normalized() * params.sword.length
        np.testing.assert_allclose(result.sword[row, 1], tip, atol=1e-5)
        np.testing.assert_allclose(result.sword_normal[row], blade.col[0].xyz.normalized(),
                                   atol=1e-5)
        att = attacker.matrix_world
        np.testing.assert_allclose(result.attacker[row, 0], att.translation, atol=1e-5)
        np.testing.assert_allclose(result.attacker[row, 1],
                                   att.translation + 0.8 * att.col[1].xyz.normalized(), atol=1e-5)
    assert result.rest.shape == (9, 4, 4)
    np.testing.assert_allclose(result.rest[3], np.array(arm.data.bones["arm.R"].matrix_local))
    np.testing.assert_allclose(result.lengths[4], arm.data.bones["hand.R"].length)


@pytest.mark.parametrize("what", ["constraints", "drivers"])
def test_constraints_and_drivers_fall_back_to_frame_set(scene, what):
    scene.render.fps = 30
    arm = _synthetic_rig(scene)
    params = _synthetic_roles(arm, _attacker(scene))
    if what == "constraints":
        copy = arm.pose.bones["chest"].constraints.new('COPY_ROTATION')
        copy.target = bpy.data.objects["Pivot"]
        copy.influence = 0.5
    else:
        arm.pose.bones["chest"].rotation_mode = 'XYZ'
        driver = arm.pose.bones["chest"].driver_add("rotation_euler", 1).driver
        driver.type = 'SCRIPTED'
        driver.expression = "frame * 0.05"
    messages = []
    result = take.read_take(scene, params, report=lambda kind, text: messages.append(text))
    assert result.source["sampling"] == "frame_set"
    assert any(what in m for m in messages)
    with pytest.raises(SwordBlockError, match="fast path does not apply"):
        take.read_take(scene, params, method="fast")
    scene.frame_set(9)
    chest = arm.matrix_world @ arm.pose.bones["chest"].matrix
    np.testing.assert_allclose(result.joints[8, 2], np.array(chest), atol=1e-5)


def test_read_track_reads_the_attacker_as_read_take_does(scene):
    """The drive's attacker track alone: the same values as the take's attacker, on the
    fast path and, with a constraint on the attacker, by frame_set; the frame is kept."""
    scene.render.fps = 24
    arm = _synthetic_rig(scene)
    attacker = _attacker(scene)
    params = _synthetic_roles(arm, attacker)
    scene.frame_set(4)
    full = take.read_take(scene, params)
    track = take.read_track(scene, params.attacker, full.frames, method="fast")
    np.testing.assert_array_equal(track, full.attacker)
    np.testing.assert_allclose(take.read_track(scene, params.attacker, full.frames,
                                               method="frame_set"), track, atol=1e-6)
    copy = attacker.constraints.new('COPY_LOCATION')
    copy.target = bpy.data.objects["Pivot"]
    copy.influence = 0.3
    messages = []
    track = take.read_track(scene, params.attacker, full.frames,
                            report=lambda kind, text: messages.append(text))
    assert any("constraints" in m for m in messages)
    np.testing.assert_allclose(track, take.read_take(scene, params).attacker, atol=1e-6)
    assert np.abs(track - full.attacker).max() > 1e-3          # the constraint moved it
    assert scene.frame_current == 4 and scene.frame_subframe == 0.0
    with pytest.raises(SwordBlockError, match="fast path does not apply"):
        take.read_track(scene, params.attacker, full.frames, method="fast")


def test_sample_frames_rates(scene):
    scene.frame_start, scene.frame_end = 1, 25
    for fps, base, step in ((60, 1.0, 2.0), (120, 1.0, 4.0), (24, 1.0, 0.8), (25, 1.0, 25 / 30),
                            (60, 60 / 59.9988, 2.0)):
        scene.render.fps, scene.render.fps_base = fps, base
        frames = take.sample_frames(scene, 30.0)
        np.testing.assert_allclose(frames, 1 + step * np.arange(int(24 / step + 1e-9) + 1))
    np.testing.assert_allclose(take.sample_frames(scene, 15.0, 5, 12), [5, 9])


def test_too_few_frames_is_a_clear_error(scene):
    arm = _synthetic_rig(scene)
    params = _synthetic_roles(arm, _attacker(scene))
    scene.render.fps = 60
    scene.frame_end = 14
    scene.frame_set(3)
    with pytest.raises(SwordBlockError, match=r"give 7 samples at 30 fps; at least 8"):
        take.read_take(scene, params)
    assert scene.frame_current == 3


def test_cmu_fast_path_equals_frame_set(scene, cmu_bvh):
    arm = mocap_import.import_mocap(scene, [cmu_bvh], report=lambda *a: None)[0]
    assert scene.swordblock.armature == arm and len(arm.pose.bones) == 100
    roles.add_sword_to_hand(scene, report=lambda *a: None)
    attacker = bench.key_attacker(scene, scene.frame_start, scene.frame_end)
    scene.swordblock.attacker.object = attacker
    scene.swordblock.attacker.length = 0.9
    params = roles.read_roles(scene)
    scene.frame_set(40)
    fast = take.read_take(scene, params)
    slow = take.read_take(scene, params, method="frame_set")
    assert fast.source["sampling"] == "fast" and scene.frame_current == 40
    assert fast.fps == 30 and scene.render.fps == 60
    np.testing.assert_allclose(fast.frames, scene.frame_start + 2 * np.arange(fast.num_frames))
    _assert_same(fast, slow)
    sword = bpy.data.objects[params.sword.object]
    for row in (0, 100, fast.num_frames - 1):
        scene.frame_set(int(fast.frames[row]))
        hand = arm.matrix_world @ arm.pose.bones[params.joints[params.roles["hand"]]].matrix
        np.testing.assert_allclose(fast.joints[row, params.roles["hand"]], np.array(hand),
                                   atol=1e-5)
        world = sword.matrix_world
        tip = world.translation + world.col[1].xyz.normalized() * params.sword.length
        np.testing.assert_allclose(fast.sword[row, 1], tip, atol=1e-5)
        flat = world.to_3x3() @ Vector((1.0, 0.0, 0.0))
        np.testing.assert_allclose(fast.sword_normal[row], flat.normalized(), atol=1e-5)


def test_fbx_rig_fast_path_equals_frame_set(scene, bandai_bvh, tmp_path):
    """An FBX round trip of the Bandai clip (quaternion keys, the FBX importer's bone axes)."""
    mocap_import.import_mocap(scene, [bandai_bvh], report=lambda *a: None)
    fbx = tmp_path / "bandai.fbx"
    bpy.ops.export_scene.fbx(filepath=str(fbx), bake_anim=True, add_leaf_bones=False)
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    mocap_import.import_mocap(scene, [fbx], report=lambda *a: None)
    roles.add_sword_to_hand(scene, report=lambda *a: None)
    attacker = bench.key_attacker(scene, scene.frame_start, scene.frame_end)
    scene.swordblock.attacker.object = attacker
    scene.swordblock.attacker.length = 0.9
    params = roles.read_roles(scene)
    fast = take.read_take(scene, params)
    assert fast.source["sampling"] == "fast" and fast.num_frames == 402
    _assert_same(fast, take.read_take(scene, params, method="frame_set"))
