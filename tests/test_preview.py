"""Live preview: the playback handler (scrubbing is deterministic, key edits invalidate the
cache, stopping restores the character) and the interactive stepping class, headless."""

import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from test_bake import FRAMES, NaNModel, Wobble, feature_world, keys_of, make_scene  # noqa: E402


def bases(ob):
    out = np.empty(len(ob.pose.bones) * 16, dtype=np.float32)
    ob.pose.bones.foreach_get("matrix_basis", out)
    return out


def test_scrubbing_is_deterministic(scene):
    from swordblock_addon.blender.drive.handlers import (
        playback_drive,
        start_playback,
        stop_playback,
    )
    from swordblock_addon.blender.drive.live import LiveDrive
    ob, layout = make_scene(scene)
    scene.frame_end = 60
    reference = LiveDrive(scene, Wobble(layout), frame_start=1, frame_end=60)
    expected = reference.simulate()
    reference.restore()
    user, user_keys = ob.animation_data.action, keys_of(ob.animation_data.action)
    scene.frame_set(1)
    start_bases = bases(ob)
    start_playback(scene, Wobble(layout))
    assert ob.animation_data.action is None            # detached while driving
    scene.frame_set(50)
    first = feature_world(ob, layout.joint_names)
    drive = playback_drive(scene)
    assert len(drive.cache) == 50
    scene.frame_set(20)
    at_20 = feature_world(ob, layout.joint_names)
    assert len(drive.cache) == 50                       # scrubbing back kept the cache
    scene.frame_set(50)
    np.testing.assert_array_equal(feature_world(ob, layout.joint_names), first)
    # simulated again from the start frame, the poses are the same
    drive.reset()
    scene.frame_set(20)
    assert len(drive.cache) == 20
    np.testing.assert_array_equal(feature_world(ob, layout.joint_names), at_20)
    scene.frame_set(50)
    np.testing.assert_array_equal(feature_world(ob, layout.joint_names), first)
    np.testing.assert_allclose(first, expected[49].joints, atol=1e-4)
    np.testing.assert_allclose(at_20, expected[19].joints, atol=1e-4)
    assert np.abs(first - at_20).max() > 1e-3
    stop_playback(scene)
    assert playback_drive(scene) is None
    assert ob.animation_data.action == user
    np.testing.assert_array_equal(bases(ob), start_bases)
    for key, co in keys_of(user).items():
        np.testing.assert_array_equal(co, user_keys[key])


def test_editing_the_attacker_invalidates_the_cache(scene):
    from swordblock_addon.blender.drive.handlers import start_playback, stop_playback
    from swordblock_addon.blender.drive.live import LiveDrive
    ob, layout = make_scene(scene, user_action=False)
    start_playback(scene, Wobble(layout))
    scene.frame_set(30)
    before = feature_world(ob, layout.joint_names)
    attacker = scene.swordblock.attacker.object
    fc = attacker.animation_data.action.layers[0].strips[0].channelbags[0].fcurves.find(
        "location", index=0)
    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
    fc.keyframe_points.foreach_get("co", co)
    co[1::2] += 0.4                                     # the attacker strikes further right
    fc.keyframe_points.foreach_set("co", co)
    fc.update()
    scene.frame_set(30)
    after = feature_world(ob, layout.joint_names)
    stop_playback(scene)
    fresh = LiveDrive(scene, Wobble(layout), frame_start=1, frame_end=FRAMES)
    expected = fresh.pose_at(29).joints
    fresh.restore()
    assert np.abs(after - before).max() > 1e-3
    np.testing.assert_allclose(after, expected, atol=1e-4)


def test_interactive_steps_follow_the_attacker_and_restore(scene):
    from mathutils import Vector

    from swordblock_addon.blender.drive.live import LiveDrive
    ob, layout = make_scene(scene)
    scene.frame_set(5)
    before = bases(ob)
    drive = LiveDrive(scene, Wobble(layout), frame_start=5, frame_end=5)
    attacker = scene.swordblock.attacker.object
    attacker.animation_data.action = None               # the user holds it by hand now
    poses = []
    for k in range(6):
        attacker.location = Vector((0.4 - 0.15 * k, -1.0, 1.2))
        bpy.context.view_layer.update()
        hilt, tip = drive.read_attacker()
        np.testing.assert_allclose(hilt, attacker.location, atol=1e-6)
        assert np.linalg.norm(tip - hilt) == pytest.approx(0.9, abs=1e-6)
        poses.append(drive.step().joints)
    bpy.context.view_layer.update()
    np.testing.assert_allclose(feature_world(ob, layout.joint_names), poses[-1], atol=1e-4)
    assert np.abs(poses[-1] - poses[0]).max() > 1e-3
    drive.restore()
    bpy.context.view_layer.update()
    np.testing.assert_array_equal(bases(ob), before)
    assert ob.animation_data.action.name == "UserAction"


def test_nan_model_holds_the_pose(scene):
    from swordblock_addon.blender.drive.live import LiveDrive
    ob, layout = make_scene(scene, user_action=False)
    scene.frame_set(1)
    start = feature_world(ob, layout.joint_names)
    drive = LiveDrive(scene, NaNModel(layout), frame_start=1, frame_end=FRAMES)
    res = drive.frame(12)
    assert res.held and "NaN" in res.message and drive.controller.held_count == 11
    bpy.context.view_layer.update()
    np.testing.assert_allclose(feature_world(ob, layout.joint_names), start, atol=1e-5)
    drive.restore()


def test_saving_during_playback_keeps_the_user_action(scene, tmp_path):
    from swordblock_addon.blender.drive.handlers import start_playback, stop_playback
    ob, layout = make_scene(scene)
    start_playback(scene, Wobble(layout))
    scene.frame_set(15)
    shown = feature_world(ob, layout.joint_names)
    path = tmp_path / "saved.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    assert ob.animation_data.action is None                  # driving again after the save
    bpy.context.view_layer.update()
    np.testing.assert_allclose(feature_world(ob, layout.joint_names), shown, atol=1e-6)
    with bpy.data.libraries.load(str(path)) as (src, _):
        assert "UserAction" in list(src.actions)
    stop_playback(scene)


def test_bone_attacker_is_read_from_its_pose(scene):
    from swordblock_addon.blender.drive.live import LiveDrive
    ob, layout = make_scene(scene, user_action=False)
    foe = bpy.data.objects.new("Foe", bpy.data.armatures.new("Foe"))
    scene.collection.objects.link(foe)
    bpy.context.view_layer.objects.active = foe
    bpy.ops.object.mode_set(mode='EDIT')
    eb = foe.data.edit_bones.new("blade")
    eb.head, eb.tail = (0.3, -1.0, 1.2), (0.3, -1.0, 2.1)
    bpy.ops.object.mode_set(mode='OBJECT')
    s = scene.swordblock.attacker
    s.kind, s.object, s.bone, s.length = 'BONE', foe, "blade", 0.0
    foe.pose.bones["blade"].rotation_quaternion = (0.9, 0.3, 0.0, 0.1)
    bpy.context.view_layer.update()
    drive = LiveDrive(scene, Wobble(layout), frame_start=1, frame_end=1)
    pb = foe.pose.bones["blade"]
    hilt, tip = drive.read_attacker()
    np.testing.assert_allclose(hilt, foe.matrix_world @ pb.head, atol=1e-6)
    np.testing.assert_allclose(tip, foe.matrix_world @ pb.tail, atol=1e-6)
    assert not drive.step().held
    drive.restore()


def test_interactive_drive_of_a_model_file_is_deterministic(scene, tmp_path):
    """The same attacker moves give the same poses, bit for bit, whatever ran before."""
    from mathutils import Vector

    from swordblock_addon.bench import bench_model
    from swordblock_addon.blender.drive.live import LiveDrive
    make_scene(scene, user_action=False)
    model = bench_model(scene, tmp_path / "m.onnx", hidden=32, sets=4)
    attacker = scene.swordblock.attacker.object
    attacker.animation_data.action = None
    runs = []
    for moves in (8, 8):
        attacker.location = Vector((0.4, -1.0, 1.2))
        scene.frame_set(5)
        drive = LiveDrive(scene, model, frame_start=5, frame_end=5)
        assert drive.model is model
        poses = []
        for k in range(moves):
            attacker.location = Vector((0.4 - 0.1 * k, -1.0, 1.2 + 0.05 * k))
            bpy.context.view_layer.update()
            res = drive.step()
            poses.append(res.joints)
        # the sword object as the one-frame path drew it is the batched (bake) matrix
        np.testing.assert_allclose(np.array(scene.swordblock.sword.object.matrix_world),
                                   drive.sword_matrices([res])[0],
                                   atol=1e-6)
        drive.restore()
        runs.append(np.array(poses))
    assert np.abs(runs[0] - runs[0][0]).max() > 1e-4                      # it moved
    assert np.array_equal(runs[0], runs[1])


def test_saving_during_interactive_preview_keeps_the_user_action(scene, tmp_path):
    from mathutils import Vector

    from swordblock_addon.blender.drive.handlers import (
        interactive_drive,
        start_interactive,
        stop_interactive,
    )
    ob, layout = make_scene(scene)
    scene.frame_set(5)
    drive = start_interactive(scene, Wobble(layout))
    assert interactive_drive(scene) is drive and ob.animation_data.action is None
    attacker = scene.swordblock.attacker.object
    attacker.animation_data.action = None
    for k in range(3):
        attacker.location = Vector((0.4 - 0.15 * k, -1.0, 1.2))
        bpy.context.view_layer.update()
        drive.step()
    bpy.context.view_layer.update()
    shown = feature_world(ob, layout.joint_names)
    path = tmp_path / "saved.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    with bpy.data.libraries.load(str(path)) as (src, _):
        assert "UserAction" in list(src.actions)
    assert ob.animation_data.action is None                  # driving again after the save
    bpy.context.view_layer.update()
    np.testing.assert_allclose(feature_world(ob, layout.joint_names), shown, atol=1e-6)
    assert stop_interactive(scene) is drive and interactive_drive(scene) is None
    assert ob.animation_data.action.name == "UserAction"


def test_failing_playback_frame_restores_the_character(scene):
    from swordblock_addon.blender.drive.handlers import playback_drive, start_playback
    from swordblock_addon.core.errors import SwordBlockError
    ob, layout = make_scene(scene)
    scene.frame_set(1)
    before = bases(ob)
    drive = start_playback(scene, Wobble(layout))
    assert ob.animation_data.action is None

    def fail(_frame):
        raise SwordBlockError("the attacker went away")
    drive.frame = fail
    scene.frame_set(9)                                       # the handler fails
    assert playback_drive(scene) is None
    assert ob.animation_data.action.name == "UserAction"
    assert ob.animation_data.action.users >= 1
    scene.frame_set(1)
    np.testing.assert_array_equal(bases(ob), before)


def test_drive_that_cannot_start_leaves_the_frame(scene):
    from swordblock_addon.blender.drive.live import LiveDrive
    from swordblock_addon.core.errors import SwordBlockError
    ob, layout = make_scene(scene)
    ob.data.bones["forearm.r"].use_inherit_rotation = False
    scene.frame_set(7)
    with pytest.raises(SwordBlockError, match="inheritance"):
        LiveDrive(scene, Wobble(layout), frame_start=1, frame_end=FRAMES)
    assert scene.frame_current == 7
    assert ob.animation_data.action.name == "UserAction"


def test_preview_operators_say_what_is_missing(scene, tmp_path):
    from swordblock_addon.bench import bench_model
    from swordblock_addon.core.model.file import bundled_model_path
    assert not bpy.ops.swordblock.preview_playback.poll()
    assert not bpy.ops.swordblock.preview_interactive.poll()
    make_scene(scene, user_action=False)
    if not os.path.isfile(bundled_model_path()):
        assert not bpy.ops.swordblock.preview_playback.poll()
    bench_model(scene, tmp_path / "m.onnx", hidden=16, sets=2)
    scene.swordblock.model_path = str(tmp_path / "m.onnx")
    assert bpy.ops.swordblock.preview_playback.poll()
    assert bpy.ops.swordblock.preview_interactive.poll()
    from swordblock_addon.blender.drive.handlers import playback_drive
    assert bpy.ops.swordblock.preview_playback() == {'FINISHED'}       # starts
    assert playback_drive(scene) is not None
    assert bpy.ops.swordblock.preview_playback() == {'FINISHED'}       # stops
    assert playback_drive(scene) is None


def test_playback_shows_the_attackers_contact_response(scene):
    """With Blade contact the playback moves the keyed attacker to the response (it never
    goes through the character's blade); stopped, it is back on its keys."""
    from test_bake import FRAMES, Deaf, _key_crossing_attacker, make_scene

    from swordblock_addon.blender.drive.handlers import start_playback, stop_playback
    ob, layout = make_scene(scene, user_action=False)
    w, middle = _key_crossing_attacker(scene, layout)
    att = scene.swordblock.attacker.object

    def sides():
        out = []
        for frame in range(1, FRAMES + 1):
            scene.frame_set(frame)
            out.append((np.array(att.matrix_world)[:3, 3] - middle) @ w)
        return np.array(out)

    keyed = sides()
    start_playback(scene, Deaf(layout), report=lambda *_: None)
    try:
        shown = sides()
    finally:
        stop_playback(scene)
    again = sides()
    assert keyed.max() > 0.5 and shown.max() < 0.02
    np.testing.assert_allclose(again, keyed, atol=1e-6)
