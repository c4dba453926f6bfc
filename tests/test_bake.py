"""Bake: a new action whose keys replay the simulation, the user's actions untouched, the
sword in the hand, refusal of a model that does not fit (real bpy)."""

import dataclasses

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.motion import features
from swordblock_addon.core.motion.skeleton import quaternion_to_matrix

FRAMES = 40


class Wobble:
    """A hand-made predictor: keeps the joint positions and turns every joint's axes a little
    about the vertical, by an angle that depends on the joint and the attacker tip; the
    blade points from the hand along the hand's Y axis."""

    def __init__(self, layout):
        self.layout = layout

    def fits(self, layout):
        problem = self.layout.mismatch(layout, mine="the model", theirs="the character")
        if problem:
            raise SwordBlockError(f"model does not fit: {problem}")

    def predict(self, x, direction, thrust):
        L, J = self.layout, self.layout.num_joints
        x = np.asarray(x, dtype=np.float64)[0]
        y = np.zeros(L.out_dim)
        pos = x[L.group("inputs", "joint_pos")].reshape(J, 3)
        rot = x[L.group("inputs", "joint_rot")].reshape(J, 2, 3)
        tip = x[L.group("inputs", "attacker_tips")][:3]
        angle = 0.02 * np.sin(np.arange(J) + 3 * tip[0] + direction[0])
        c, s = np.cos(angle), np.sin(angle)
        turn = np.zeros((J, 3, 3))
        turn[:, 0, 0], turn[:, 0, 1], turn[:, 1, 0], turn[:, 1, 1] = c, -s, s, c
        turn[:, 2, 2] = 1
        rot = np.einsum("jab,jkb->jka", turn, rot)
        y[L.group("outputs", "joint_pos")] = pos.ravel()
        y[L.group("outputs", "joint_rot")] = rot.ravel()
        hand = L.roles["hand"]
        y[L.group("outputs", "sword_dir")] = rot[hand, 1]
        y[L.group("outputs", "sword_normal")] = rot[hand, 0]
        return y[None].astype(np.float32)


class NaNModel(Wobble):
    def predict(self, x, direction, thrust):
        return np.full((1, self.layout.out_dim), np.nan, np.float32)


def make_scene(scene, *, parented_sword=False, user_action=True):
    """The bench character (24 joints, keyed attacker) with a user action on the armature
    and bones in several rotation modes."""
    from swordblock_addon.bench import build_bench_scene
    from swordblock_addon.blender.scene.take import read_take
    from swordblock_addon.blender.setup.roles import read_roles
    ob = build_bench_scene(scene, frames=FRAMES)
    for name, mode in (("spine", 'XYZ'), ("upperarm.r", 'ZXY'), ("forearm.r", 'AXIS_ANGLE'),
                       ("hand.r", 'YZX'), ("thigh.l", 'ZYX')):
        ob.pose.bones[name].rotation_mode = mode
    if user_action:
        ob.pose.bones["spine1"].rotation_quaternion = (0.98, 0.2, 0.0, 0.0)
        ob.pose.bones["spine1"].keyframe_insert("rotation_quaternion", frame=1)
        ob.pose.bones["spine1"].rotation_quaternion = (0.98, -0.2, 0.0, 0.0)
        ob.pose.bones["spine1"].keyframe_insert("rotation_quaternion", frame=FRAMES)
        ob.pose.bones["upperarm.r"].rotation_euler = (0.3, 0.2, -0.4)
        ob.pose.bones["upperarm.r"].keyframe_insert("rotation_euler", frame=1)
        ob.animation_data.action.name = "UserAction"
    sword = scene.swordblock.sword.object
    if parented_sword:
        world = sword.matrix_world.copy()
        sword.parent, sword.parent_type, sword.parent_bone = ob, 'BONE', "hand.r"
        sword.matrix_world = world
    scene.frame_set(1)
    take = read_take(scene, read_roles(scene), frame_start=1, frame_end=FRAMES,
                     report=lambda *_: None)
    return ob, features.Layout.for_take(take)


def keys_of(action):
    out = {}
    for layer in action.layers:
        for strip in layer.strips:
            for bag in strip.channelbags:
                for fc in bag.fcurves:
                    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
                    fc.keyframe_points.foreach_get("co", co)
                    out[(fc.data_path, fc.array_index)] = co
    return out


def feature_world(ob, names):
    mw = np.array(ob.matrix_world)
    return np.array([mw @ np.array(ob.pose.bones[n].matrix) for n in names])


def test_baked_keys_replay_the_simulation(scene):
    from swordblock_addon.blender.drive.bake import PREVIOUS_TRACK, bake
    from swordblock_addon.blender.drive.live import LiveDrive
    ob, layout = make_scene(scene)
    user = ob.animation_data.action
    user_keys = keys_of(user)
    model = Wobble(layout)
    drive = LiveDrive(scene, model, frame_start=1, frame_end=FRAMES)
    expected = drive.simulate()
    drive.restore()
    assert ob.animation_data.action == user
    assert not drive.messages
    # the start state, from Blender, for the grip check below
    scene.frame_set(1)
    hand0 = feature_world(ob, ["hand.r"])[0]
    sword = scene.swordblock.sword.object
    grip = np.linalg.solve(hand0, np.append(np.array(sword.matrix_world)[:3, 3], 1.0))

    action = bake(scene, model, 1, FRAMES, report=lambda *_: None)
    assert action != user and action.name == "Bench blocks Attacker"
    assert ob.animation_data.action == action
    track = ob.animation_data.nla_tracks[PREVIOUS_TRACK]
    assert track.mute and track.strips[0].action == user
    turned = 0.0
    for k, frame in enumerate(range(1, FRAMES + 1)):
        scene.frame_set(frame)
        got = feature_world(ob, layout.joint_names)
        np.testing.assert_allclose(got, expected[k].joints, atol=1e-4)
        hilt = np.array(sword.matrix_world)[:3, 3]
        np.testing.assert_allclose(hilt, expected[k].sword[0], atol=1e-4)
        hand = got[layout.joint_names.index("hand.r")]
        assert np.linalg.norm(hilt - (hand @ grip)[:3]) < 1e-3
        blade = np.array(sword.matrix_world)[:3, 1]
        d = expected[k].sword[1] - expected[k].sword[0]
        assert np.dot(blade / np.linalg.norm(blade), d / np.linalg.norm(d)) > 1 - 1e-6
        turned = max(turned, np.abs(got[:, :3, :3] - expected[0].joints[:, :3, :3]).max())
    assert turned > 0.05                                  # the character did move
    assert set(keys_of(user)) == set(user_keys)
    for key, co in keys_of(user).items():
        np.testing.assert_array_equal(co, user_keys[key])
    # the bone rotation modes are the user's
    assert ob.pose.bones["forearm.r"].rotation_mode == 'AXIS_ANGLE'
    assert ob.pose.bones["hand.r"].rotation_mode == 'YZX'


def test_parented_sword_stays_in_the_hand(scene):
    from swordblock_addon.blender.drive.bake import bake
    ob, layout = make_scene(scene, parented_sword=True, user_action=False)
    sword = scene.swordblock.sword.object
    hand0 = feature_world(ob, ["hand.r"])[0]
    grip = np.linalg.solve(hand0, np.append(np.array(sword.matrix_world)[:3, 3], 1.0))
    action = bake(scene, Wobble(layout), 1, FRAMES, nla=True, report=lambda *_: None)
    assert [s.target_id_type for s in action.slots] == ['OBJECT']     # no sword slot
    assert ob.animation_data.action is None
    assert ob.animation_data.nla_tracks[action.name].strips[0].action == action
    for frame in range(1, FRAMES + 1, 3):
        scene.frame_set(frame)
        hand = feature_world(ob, ["hand.r"])[0]
        assert np.linalg.norm(np.array(sword.matrix_world)[:3, 3] - (hand @ grip)[:3]) < 1e-3


def snapshot(scene, ob):
    bases = np.empty(len(ob.pose.bones) * 16, dtype=np.float32)
    ob.pose.bones.foreach_get("matrix_basis", bases)
    return (len(bpy.data.actions), ob.animation_data.action, len(ob.animation_data.nla_tracks),
            scene.frame_current, bases.tobytes())


def test_model_that_does_not_fit_is_refused(scene, tmp_path):
    from swordblock_addon.bench import bench_model
    from swordblock_addon.blender.drive.bake import bake
    ob, layout = make_scene(scene)
    real = bench_model(scene, tmp_path / "m.onnx", hidden=16, sets=2)
    scene.frame_set(7)
    before = snapshot(scene, ob)
    other_fps = Wobble(dataclasses.replace(layout, fps=24.0))
    with pytest.raises(SwordBlockError, match="fps"):
        bake(scene, other_fps, 1, FRAMES)
    assert snapshot(scene, ob) == before
    joints = scene.swordblock.joints
    joints.remove([j.name for j in joints].index("toe.l"))
    with pytest.raises(SwordBlockError, match="does not fit.*joint"):
        bake(scene, real, 1, FRAMES)
    assert snapshot(scene, ob) == before


def test_nan_model_is_caught(scene):
    from swordblock_addon.blender.drive.bake import bake
    ob, layout = make_scene(scene, user_action=False)
    start = feature_world(ob, layout.joint_names)
    messages = []
    bake(scene, NaNModel(layout), 1, 10, report=lambda kinds, text: messages.append(text))
    assert "9 unsafe predictions were held" in messages[-1] and "NaN" in messages[-1]
    scene.frame_set(10)
    np.testing.assert_allclose(feature_world(ob, layout.joint_names), start, atol=1e-5)


def test_euler_and_axis_angle_match_mathutils():
    from mathutils import Euler, Matrix

    from swordblock_addon.blender.drive.bake import rotation_channels
    rng = np.random.default_rng(4)
    rot = quaternion_to_matrix(rng.normal(size=(50, 4)))
    for mode in ('XYZ', 'XZY', 'YXZ', 'YZX', 'ZXY', 'ZYX'):
        _, eul = rotation_channels(rot, mode)
        for r, e in zip(rot, eul):
            np.testing.assert_allclose(np.array(Euler(e, mode).to_matrix()), r, atol=1e-5)
    _, aa = rotation_channels(rot, 'AXIS_ANGLE')
    for r, (angle, *axis) in zip(rot, aa):
        np.testing.assert_allclose(np.array(Matrix.Rotation(angle, 3, axis)), r, atol=1e-5)


def saved_scene(scene, tmp_path):
    """The bench scene saved as ``scene.blend`` beside a small model ``m.onnx``: (blend,
    model) paths for the ``bake`` command."""
    from swordblock_addon.bench import bench_model
    make_scene(scene)
    bench_model(scene, tmp_path / "m.onnx", hidden=16, sets=2)
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    return blend, tmp_path / "m.onnx"


def test_cli_bake(scene, tmp_path):
    from swordblock_addon import cli
    blend, model = saved_scene(scene, tmp_path)
    out = tmp_path / "out.blend"
    assert cli.main(["bake", str(blend), "--model", str(model), "--frames", "1-12",
                     "--out", str(out)]) == 0
    with bpy.data.libraries.load(str(out)) as (src, _):
        names = list(src.actions)
    assert "Bench blocks Attacker" in names and "UserAction" in names
    assert cli.main(["bake", str(blend), "--model", str(tmp_path / "none.onnx"),
                     "--out", str(tmp_path / "x.blend")]) == 1
    assert not (tmp_path / "x.blend").exists()


def test_scene_at_twice_the_model_rate(scene):
    from swordblock_addon.blender.drive.bake import bake
    from swordblock_addon.blender.drive.live import LiveDrive
    ob, layout = make_scene(scene, user_action=False)
    scene.render.fps = 60                                  # the model runs at 30: every 2nd frame
    model = Wobble(layout)
    drive = LiveDrive(scene, model, frame_start=1, frame_end=FRAMES)
    expected = drive.simulate()
    drive.restore()
    assert len(expected) == FRAMES // 2 and drive.index(7) == 3
    bake(scene, model, 1, FRAMES, report=lambda *_: None)
    fc = ob.animation_data.action.layers[0].strips[0].channelbags[0].fcurves[0]
    assert [k.co[0] for k in fc.keyframe_points][:3] == [1.0, 3.0, 5.0]
    for k in (0, 5, len(expected) - 1):
        scene.frame_set(1 + 2 * k)
        np.testing.assert_allclose(feature_world(ob, layout.joint_names), expected[k].joints,
                                   atol=1e-4)


def test_bake_of_a_model_file_keys_the_drive_of_that_file(scene, tmp_path):
    from swordblock_addon.bench import bench_model
    from swordblock_addon.blender.drive.bake import bake
    from swordblock_addon.blender.drive.live import LiveDrive
    ob, layout = make_scene(scene, user_action=False)
    model = bench_model(scene, tmp_path / "m.onnx", hidden=32, sets=4)
    drive = LiveDrive(scene, model, frame_start=1, frame_end=FRAMES)
    assert drive.model is model                 # the model file's own graph, as it is
    run = np.array([r.joints for r in drive.simulate()])
    drive.restore()
    assert np.abs(run[-1] - run[0]).max() > 1e-4       # it moved
    bake(scene, model, 1, FRAMES, report=lambda *_: None)
    for k in (0, 17, FRAMES - 1):
        scene.frame_set(k + 1)
        np.testing.assert_allclose(feature_world(ob, layout.joint_names), run[k], atol=1e-4)


def test_bake_operator_end_to_end(scene, tmp_path):
    from swordblock_addon.bench import bench_model
    ob, _ = make_scene(scene)
    bench_model(scene, tmp_path / "m.onnx", hidden=16, sets=2)
    scene.swordblock.model_path = str(tmp_path / "m.onnx")
    user_keys = keys_of(ob.animation_data.action)
    sword = np.array(scene.swordblock.sword.object.matrix_world)
    bpy.ops.ed.undo_push(message="before the bake")
    # called as the panel's button is: with an undo step (bpy.ops pushes none by default)
    assert bpy.ops.swordblock.bake('EXEC_DEFAULT', True, frame_start=1, frame_end=12) == \
        {'FINISHED'}
    action = ob.animation_data.action
    assert action.name == "Bench blocks Attacker" and action.users >= 1
    frames = keys_of(action)[('pose.bones["hips"].location', 0)][::2]
    assert frames[0] == 1.0 and frames[-1] == 12.0
    assert ob.animation_data.nla_tracks["SwordBlock: previous"].strips[0].action.name == \
        "UserAction"
    # one undo puts the scene back as it was (undo reloads the data: look everything up again)
    bpy.ops.ed.undo()
    ob = bpy.data.objects["Bench"]
    assert ob.animation_data.action.name == "UserAction"
    assert "Bench blocks Attacker" not in bpy.data.actions and not ob.animation_data.nla_tracks
    after = keys_of(ob.animation_data.action)
    assert after.keys() == user_keys.keys()
    for key, co in user_keys.items():
        np.testing.assert_array_equal(after[key], co)
    sword_obj = bpy.context.scene.swordblock.sword.object
    assert sword_obj.animation_data is None or sword_obj.animation_data.action is None
    np.testing.assert_array_equal(np.array(sword_obj.matrix_world), sword)


def test_cli_bake_leaves_no_stray_files(scene, tmp_path):
    from swordblock_addon import cli
    blend, model = saved_scene(scene, tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    assert cli.main(["bake", str(blend), "--model", str(model), "--frames", "1-8",
                     "--out", str(out / "baked.blend")]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["baked.blend"]


def test_animation_keys_in_bulk_and_reads_the_assigned_bag(scene):
    from swordblock_addon.blender.scene.animation import (
        assigned_channelbag,
        ensure_channelbag,
        key_columns,
        new_action,
    )
    obj = bpy.data.objects.new("Keyed", None)
    scene.collection.objects.link(obj)
    assert assigned_channelbag(obj) is None
    action, bag = new_action(obj, "KeyedAction")
    assert obj.animation_data.action == action and assigned_channelbag(obj) == bag
    assert ensure_channelbag(obj, "unused") == bag and "unused" not in bpy.data.actions
    values = np.array([[0.0, 1.0, 2.0], [1.0, 2.0, 4.0], [3.0, 0.0, 1.0]])
    curves = key_columns(bag, "location", [1, 5, 9], values, group="Object Transforms",
                         interpolation='LINEAR')
    assert [fc.array_index for fc in curves] == [0, 1, 2]
    assert all(k.interpolation == 'LINEAR' for fc in curves for k in fc.keyframe_points)
    assert bag.groups["Object Transforms"].channels[0] == curves[0]
    scene.frame_set(3)
    np.testing.assert_allclose(obj.location, values[:2].mean(0), atol=1e-6)
    other = bpy.data.objects.new("Other", None)
    bag2 = ensure_channelbag(other, "OtherAction")
    assert other.animation_data.action.name == "OtherAction" and bag2 is not None


@pytest.mark.parametrize("route", ["as installed", "layer/strip route"])
def test_slot_channelbag_and_grouped_fcurves(scene, monkeypatch, route):
    """The 4.5 / 5.0 compatibility point: a slot's channel bag (5.0's anim_utils function, or
    the layer/strip route 4.5 takes, forced here on 5.0 too) and F-curves made in groups."""
    from bpy_extras import anim_utils

    from swordblock_addon.blender.scene.animation import new_fcurve, slot_channelbag
    if route != "as installed":
        monkeypatch.delattr(anim_utils, "action_ensure_channelbag_for_slot", raising=False)
    action = bpy.data.actions.new("Compat")
    slot = action.slots.new(id_type='OBJECT', name="A")
    bag = slot_channelbag(action, slot)
    assert slot_channelbag(action, slot) == bag
    assert anim_utils.action_get_channelbag_for_slot(action, slot) == bag
    other = action.slots.new(id_type='OBJECT', name="B")
    assert slot_channelbag(action, other) not in (None, bag)
    assert len(action.layers) == 1 and len(action.layers[0].strips) == 1
    for path, index, group in (("location", 0, "G1"), ("rotation_euler", 0, None),
                               ("location", 1, "G2"), ("location", 2, "G1"),
                               ("scale", 0, "G2"), ("scale", 1, None)):
        fc = new_fcurve(bag, path, index, group)
        assert (fc.data_path, fc.array_index) == (path, index)
        assert (fc.group.name if fc.group else None) == group
    assert [(fc.data_path, fc.array_index) for fc in bag.fcurves] == [
        ("location", 0), ("location", 2), ("location", 1), ("scale", 0),
        ("rotation_euler", 0), ("scale", 1)]
    assert [(g.name, [(c.data_path, c.array_index) for c in g.channels]) for g in bag.groups] == [
        ("G1", [("location", 0), ("location", 2)]), ("G2", [("location", 1), ("scale", 0)])]


def test_bench_live_prints_its_figures(scene, capsys):
    """``bench live --json``: every figure the README quotes, for the bench network and the
    bundled model on the generated character (one repetition: a smoke test, not a timing)."""
    import json
    import os

    from swordblock_addon import cli
    from swordblock_addon.core.model.file import bundled_model_path
    capsys.readouterr()
    assert cli.main(["bench", "live", "--json", "--repeat", "1"]) == 0
    figures = json.loads(capsys.readouterr().out)
    keys = ["live_step_ms_p50", "live_step_moving_ms_p50", "bake_frames_per_s"]
    if os.path.isfile(bundled_model_path()):
        keys += ["bundled_" + k for k in keys]
    assert all(figures[k] > 0 for k in keys), figures
    assert (figures["joints"], figures["hidden"], figures["sets"], figures["levels"]) == (
        24, 512, 4, 2)


def tracks(ob):
    """(name, action name, muted) of each of ``ob``'s NLA tracks, bottom to top."""
    return [(t.name, [s.action.name for s in t.strips], t.mute)
            for t in ob.animation_data.nla_tracks]


def test_bakes_in_a_row_keep_each_action_once(scene):
    from swordblock_addon.blender.drive.bake import BAKE_KEY, PREVIOUS_TRACK, bake
    ob, layout = make_scene(scene)
    sword = scene.swordblock.sword.object                 # a free sword: its own slot
    user = ob.animation_data.action
    user_keys = keys_of(user)
    mine = bpy.data.actions.new("Bench blocks Attacker")   # the user's, by that very name
    mine.use_fake_user = True
    model = Wobble(layout)
    bakes = [bake(scene, model, 1, FRAMES, report=lambda *_: None) for _ in range(3)]
    # named for the character and the attacker; takes numbered, the user's name left alone
    assert [a.name for a in bakes] == ["Bench blocks Attacker 2", "Bench blocks Attacker 3",
                                       "Bench blocks Attacker 4"]
    assert mine.name == "Bench blocks Attacker" and BAKE_KEY not in mine
    assert bakes[0][BAKE_KEY].to_dict() == {"attacker": "Attacker", "model": "",
                                            "frames": [1.0, float(FRAMES)]}
    assert not [a.name for a in bpy.data.actions if "." in a.name]       # no .001
    # the user's action once, in "SwordBlock: previous"; earlier bakes in their own tracks
    assert tracks(ob) == [(PREVIOUS_TRACK, ["UserAction"], True),
                          ("Bench blocks Attacker 2", ["Bench blocks Attacker 2"], True),
                          ("Bench blocks Attacker 3", ["Bench blocks Attacker 3"], True)]
    assert ob.animation_data.action == bakes[2]
    assert tracks(sword) == [(a.name, [a.name], True) for a in bakes[:2]]
    assert sword.animation_data.action == bakes[2]
    for t in sword.animation_data.nla_tracks:               # the sword's slot, not the armature's
        assert t.strips[0].action_slot.target_id_type == 'OBJECT'
        assert t.strips[0].action_slot.name_display == sword.name
    for t in ob.animation_data.nla_tracks[1:]:
        assert t.strips[0].action_slot.name_display == ob.name
    after = keys_of(user)
    assert after.keys() == user_keys.keys()
    for key, co in user_keys.items():
        np.testing.assert_array_equal(after[key], co)
    # every kept bake still replays its own keys
    for a in bakes:
        assert keys_of(a).keys() == keys_of(bakes[2]).keys() and a.users >= 1
    # the user plays their own action again and bakes: it is not kept twice
    ob.animation_data.action = user
    fourth = bake(scene, model, 1, FRAMES, report=lambda *_: None)
    assert fourth.name == "Bench blocks Attacker 5" and ob.animation_data.action == fourth
    names = [t.name for t in ob.animation_data.nla_tracks]
    assert names.count(PREVIOUS_TRACK) == 1 and len(set(names)) == len(names) == 3
    # another action of the user's goes beside it, named for it
    other = bpy.data.actions.new("Other")
    other.slots.new(id_type='OBJECT', name=ob.name)
    ob.animation_data.action = other
    bake(scene, model, 1, FRAMES, report=lambda *_: None)
    assert tracks(ob)[-1] == (f"{PREVIOUS_TRACK}: Other", ["Other"], True)


def test_nla_bakes_in_a_row_get_their_own_tracks(scene):
    from swordblock_addon.blender.drive.bake import PREVIOUS_TRACK, bake
    ob, layout = make_scene(scene)
    first = bake(scene, Wobble(layout), 1, FRAMES, nla=True, report=lambda *_: None)
    second = bake(scene, Wobble(layout), 1, FRAMES, nla=True, report=lambda *_: None)
    assert ob.animation_data.action is None
    assert tracks(ob) == [(PREVIOUS_TRACK, ["UserAction"], True),
                          (first.name, [first.name], False), (second.name, [second.name], False)]
    assert (first.name, second.name) == ("Bench blocks Attacker", "Bench blocks Attacker 2")


def test_bake_names_fit_and_stay_distinct(scene):
    from swordblock_addon.blender.drive.bake import NAME_BYTES, bake_name
    arm = "Ärmature " * 8                                   # 80 bytes of UTF-8
    names = []
    for _ in range(12):
        names.append(bake_name(arm.strip(), "Attacker"))
        bpy.data.actions.new(names[-1])
    assert len(set(names)) == 12 and [bpy.data.actions[n].name for n in names] == names
    assert all(len(n.encode("utf-8")) <= NAME_BYTES for n in names)
    assert names[0].startswith("Ärmature Ärmature") and names[11].endswith(" 12")


def test_three_bakes_undo_one_at_a_time(scene, tmp_path):
    from swordblock_addon.bench import bench_model
    from swordblock_addon.blender.drive.bake import PREVIOUS_TRACK
    ob, _ = make_scene(scene)
    bench_model(scene, tmp_path / "m.onnx", hidden=16, sets=2)
    scene.swordblock.model_path = str(tmp_path / "m.onnx")
    user_keys = keys_of(ob.animation_data.action)
    bpy.ops.ed.undo_push(message="before the bakes")
    states = []
    for _ in range(3):
        assert bpy.ops.swordblock.bake('EXEC_DEFAULT', True, frame_start=1, frame_end=12) == \
            {'FINISHED'}
        ob = bpy.data.objects["Bench"]
        states.append((ob.animation_data.action.name, tracks(ob)))
    assert states[2] == ("Bench blocks Attacker 3", [
        (PREVIOUS_TRACK, ["UserAction"], True),
        ("Bench blocks Attacker", ["Bench blocks Attacker"], True),
        ("Bench blocks Attacker 2", ["Bench blocks Attacker 2"], True)])
    for k in (1, 0):                               # each undo takes one bake back
        bpy.ops.ed.undo()
        ob = bpy.data.objects["Bench"]
        assert (ob.animation_data.action.name, tracks(ob)) == states[k]
        assert f"Bench blocks Attacker {k + 2}" not in bpy.data.actions
    bpy.ops.ed.undo()
    ob = bpy.data.objects["Bench"]
    assert ob.animation_data.action.name == "UserAction" and not ob.animation_data.nla_tracks
    assert not [a for a in bpy.data.actions if a.name.startswith("Bench blocks")]
    after = keys_of(ob.animation_data.action)
    assert after.keys() == user_keys.keys()
    for key, co in user_keys.items():
        np.testing.assert_array_equal(after[key], co)


class Deaf(Wobble):
    """Wobble that does not look at the attacker (the character moves the same whatever the
    attacker does)."""

    def predict(self, x, direction, thrust):
        x = np.array(x, dtype=np.float64)
        x[0, self.layout.group("inputs", "attacker_tips")] = 0.0
        return super().predict(x, np.zeros_like(direction), np.zeros_like(thrust))


def _key_crossing_attacker(scene, layout):
    """Keys the attacker sword (a new user action 'AttackerKeys', linear) to sweep straight
    across the middle of the character's blade where ``Deaf`` has it at the middle frame;
    returns the sweep direction and the blade's middle (world)."""
    from mathutils import Matrix

    from swordblock_addon.blender.drive.live import LiveDrive
    drive = LiveDrive(scene, Deaf(layout), frame_start=1, frame_end=FRAMES, contact=False)
    hilt, tip = drive.simulate()[FRAMES // 2].sword
    drive.restore()
    d = (tip - hilt) / np.linalg.norm(tip - hilt)
    middle = 0.5 * (hilt + tip)
    e = np.cross(d, [0.0, 0.0, 1.0])
    e /= np.linalg.norm(e)
    w = np.cross(d, e)
    att = scene.swordblock.attacker.object
    att.animation_data_clear()
    rot = np.stack([np.cross(e, w), e, w], axis=1)            # local Y along e
    for frame, side in ((1, -0.6), (2 * (FRAMES // 2) + 1, 0.6)):
        world = np.eye(4)
        world[:3, :3], world[:3, 3] = rot, middle - 0.45 * e + side * w
        att.matrix_world = Matrix(world.tolist())
        att.keyframe_insert("location", frame=frame)
        att.keyframe_insert("rotation_euler", frame=frame)
    att.animation_data.action.name = "AttackerKeys"
    for layer in att.animation_data.action.layers:
        for strip in layer.strips:
            for bag in strip.channelbags:
                for fc in bag.fcurves:
                    for key in fc.keyframe_points:
                        key.interpolation = 'LINEAR'
    return w, middle


def test_bake_keys_the_attackers_contact_response_and_keeps_its_action(scene):
    from swordblock_addon.blender.drive.bake import PREVIOUS_TRACK, bake
    from swordblock_addon.blender.drive.live import LiveDrive
    from swordblock_addon.core.generate.strikes import TOLERANCE
    ob, layout = make_scene(scene, user_action=False)
    w, middle = _key_crossing_attacker(scene, layout)
    att = scene.swordblock.attacker.object
    user = att.animation_data.action
    user_keys = keys_of(user)
    keyed = []
    for frame in range(1, FRAMES + 1):
        scene.frame_set(frame)
        keyed.append(np.array(att.matrix_world))
    keyed = np.array(keyed)
    drive = LiveDrive(scene, Deaf(layout), frame_start=1, frame_end=FRAMES)
    drive.simulate()
    path = drive.attacker_path()                    # the responded path the drive stepped
    drive.restore()
    bake(scene, Deaf(layout), 1, FRAMES, report=lambda *_: None)
    action = att.animation_data.action
    assert action not in (None, user) and action.name == "Attacker meets Bench"
    track = att.animation_data.nla_tracks[PREVIOUS_TRACK]
    assert track.mute and track.strips[0].action == user
    for key, co in keys_of(user).items():
        np.testing.assert_array_equal(co, user_keys[key])
    got = []
    for frame in range(1, FRAMES + 1):
        scene.frame_set(frame)
        got.append(np.array(att.matrix_world))
    got = np.array(got)
    blade = np.linalg.norm(path[0, 1] - path[0, 0])
    tips = got[:, :3, 3] + blade * got[:, :3, 1] / np.linalg.norm(got[:, :3, 1], axis=1)[:, None]
    assert np.linalg.norm(tips - path[:, 1], axis=1).max() <= TOLERANCE + 1e-4   # sparse fit
    assert max(len(co) // 2 for co in keys_of(action).values()) < FRAMES / 2     # sparse keys
    side = (got[:, :3, 3] - middle) @ w                       # across the character's blade
    keyed_side = (keyed[:, :3, 3] - middle) @ w
    assert keyed_side.max() > 0.5 and side.max() < 0.02 + TOLERANCE   # it never goes through
    moved = np.abs(path[:, 0] - keyed[:, :3, 3]).max(axis=1) > 1e-4
    first = int(np.argmax(moved))
    assert 0 < first < FRAMES - 5
    path_side = (path[:, 0] - middle) @ w
    assert np.all(np.diff(path_side[first:first + 4]) < 0)              # it rebounds


def test_bake_without_contact_leaves_the_attacker_alone(scene):
    from swordblock_addon.blender.drive.bake import bake
    ob, layout = make_scene(scene, user_action=False)
    _key_crossing_attacker(scene, layout)
    att = scene.swordblock.attacker.object
    user = att.animation_data.action
    scene.swordblock.contact = False
    bake(scene, Deaf(layout), 1, FRAMES, report=lambda *_: None)
    assert att.animation_data.action == user and not att.animation_data.nla_tracks
