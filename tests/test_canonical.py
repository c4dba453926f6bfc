"""The canonical skeleton: the mapping guess, retarget in and out, and the bundled model
driving rigs of other names, sizes, facings and rests (CMU, Bandai, Reallusion, Mixamo
names built here)."""

import math

import numpy as np
import pytest
from conftest import BANDAI, CMU, MOCAP, mocap_file

from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.motion import canonical
from swordblock_addon.core.motion.skeleton import forward_kinematics, orthonormal_frame

REALLUSION = MOCAP / "reallusion" / "RL_Avatar_Idle_Ready_Motion.bvh"


def _rot(axis, angle):
    c, s = math.cos(angle), math.sin(angle)
    i, k = [(1, 2), (2, 0), (0, 1)][axis]
    m = np.eye(4)
    m[i, i] = m[k, k] = c
    m[i, k], m[k, i] = -s, s
    return m


def _other_rig(seed=0):
    """The canonical rig turned to face +X, 1.3 times as tall, every bone rolled by a
    random angle about its own axis: (names, parents, rest)."""
    names, parents, rest, _ = canonical.rig()
    turn = _rot(2, math.pi / 2)
    rng = np.random.default_rng(seed)
    out = turn @ rest
    out[:, :3, 3] *= 1.3
    out = out @ np.array([_rot(1, a) for a in rng.uniform(-math.pi, math.pi, len(names))])
    return [f"mixamorig:{n}" for n in names], parents, out


def test_mapping_guess_of_mixamo_and_reallusion_names():
    names, parents, rest = _other_rig()
    mapping = canonical.guess_mapping(names, [names[p] if p >= 0 else None for p in parents])
    assert mapping == {n: f"mixamorig:{n}" for n in canonical.JOINT_NAMES}
    fighter = ["pelvis", "torso", "head", "left_upper_arm", "left_lower_arm", "left_hand",
               "right_upper_arm", "right_lower_arm", "right_hand", "sword", "left_thigh",
               "left_shin", "left_foot", "right_thigh", "right_shin", "right_foot"]
    par = [None, "pelvis", "torso", "torso", "left_upper_arm", "left_lower_arm", "torso",
           "right_upper_arm", "right_lower_arm", "right_hand", "pelvis", "left_thigh",
           "left_shin", "pelvis", "right_thigh", "right_shin"]
    got = canonical.guess_mapping(fighter, par)
    assert got["Spine3"] == "torso" and got["Hips"] == "pelvis" and got["Neck"] is None
    assert got["RightHand"] == "right_hand" and canonical.mapping_problem(got) is None


def test_missing_joints_are_named_in_one_message():
    names, parents, rest = _other_rig()
    mapping = {n: f"mixamorig:{n}" for n in canonical.JOINT_NAMES}
    mapping["LeftForeArm"] = mapping["Head"] = None
    message = canonical.mapping_problem(mapping)
    assert "LeftForeArm" in message and "Head" in message
    with pytest.raises(SwordBlockError, match="LeftForeArm"):
        canonical.Retarget.build(mapping, dict(zip(names, rest)), names, np.eye(4))
    assert canonical.humanoid_problem(["a", "b", "c"], [None, "a", "b"]) is not None


def test_retarget_in_then_out_is_exact_and_faces_and_sizes_the_canonical_pose():
    cnames, cparents, crest, _ = canonical.rig()
    names, parents, rest = _other_rig()
    mapping = {n: f"mixamorig:{n}" for n in canonical.JOINT_NAMES}
    arm = np.diag([0.01, 0.01, 0.01, 1.0])          # a rig in centimetres: 1.3 m is 130
    arm[:3, 3] = (2.0, -1.0, 0.0)
    rest_cm = rest.copy()
    rest_cm[:, :3, 3] *= 100.0
    r = canonical.Retarget.build(mapping, dict(zip(names, rest_cm)), names, arm)
    assert r.scale == pytest.approx(1.0 / 1.3)
    rng = np.random.default_rng(1)
    basis = np.array([[_rot(a % 3, x) for a, x in enumerate(rng.uniform(-0.5, 0.5, len(names)))]
                      for _ in range(5)])
    world = arm @ forward_kinematics(rest_cm, parents, basis)              # (5, J, 4, 4)
    canon = r.joints_in(world)
    back = r.joints_out(canon)
    unit = np.linalg.norm(world[..., :3, :3], axis=-2)[..., None, :]
    np.testing.assert_allclose(back[..., :3, :3] * unit, world[..., :3, :3], atol=1e-6)
    np.testing.assert_allclose(back[..., :3, 3], world[..., :3, 3], atol=1e-6)
    # at rest: the canonical rest turned to the rig's facing, at the canonical size
    at_rest = r.joints_in(arm @ rest_cm)
    turn = _rot(2, math.pi / 2)[:3, :3]
    np.testing.assert_allclose(at_rest[:, :3, :3], turn @ crest[:, :3, :3], atol=1e-9)
    d = at_rest[:, :3, 3] - at_rest[0, :3, 3]
    np.testing.assert_allclose(d, (crest[:, :3, 3] - crest[0, :3, 3]) @ turn.T, atol=1e-9)


def test_retarget_out_with_a_frame_a_space_and_a_bone_scale_folded_in():
    """out_factors folds a drive's root frame, the armature's inverse and the bone scale
    into the two products of joints_out: the same as applying them one by one around the
    similarity, the offsets and the hand's shift written out."""
    names, parents, rest = _other_rig()
    mapping = {n: f"mixamorig:{n}" for n in canonical.JOINT_NAMES}
    hand = names.index("mixamorig:RightHand")
    blade = orthonormal_frame(rest[hand, :3, 0], rest[hand, :3, 1])
    arm = np.diag([0.01, 0.01, 0.01, 1.0])
    arm[:3, 3] = (2.0, -1.0, 0.5)
    r = canonical.Retarget.build(mapping, dict(zip(names, rest)), names, arm,
                                 grip=(arm @ rest[hand], blade, arm[:3, :3] @ rest[hand, :3, 3]
                                       + arm[:3, 3] + (0.01, 0.02, 0.0)))
    assert np.abs(r.hand_shift).max() > 0.01
    rng = np.random.default_rng(3)
    frame = _rot(2, 0.7) @ _rot(0, 0.2)
    frame[:3, 3] = (0.3, -0.4, 0.1)
    local = np.array([[_rot(a % 3, x) for a, x in enumerate(rng.uniform(-1, 1, 24))]
                      for _ in range(3)])
    local[..., :3, 3] = rng.normal(size=(3, 24, 3))
    scale = rng.uniform(0.5, 2.0, (len(r.slots), 3))
    space = np.linalg.inv(arm)
    got = r.joints_out(local, r.out_factors(frame, space, scale))
    c = (frame @ local)[:, r.slots]
    want = np.zeros(c.shape)
    want[..., :3, :3] = c[..., :3, :3] @ np.swapaxes(r.offsets, -1, -2) * scale[:, None, :]
    heads = c[..., :3, 3].copy()
    heads[:, r.hand] -= c[:, r.hand, :3, :3] @ r.hand_shift
    want[..., :3, 3] = r.centre + (heads - r.centre) / r.scale
    want[..., 3, 3] = 1.0
    np.testing.assert_allclose(got, space @ want, atol=1e-12)


def test_a_hilt_held_at_the_wrist_moves_the_canonical_hand_to_the_generated_grip():
    """A rig whose hand bone runs from the hilt (the Reallusion fighter's): in the canonical
    pose the hilt sits at the generated grip point in the hand's frame (sparring.GRIP, at
    the canonical size), and retargeting out gives the rig's own hand head back."""
    from swordblock_addon.core.generate import sparring
    names, parents, rest = _other_rig()
    mapping = {n: f"mixamorig:{n}" for n in canonical.JOINT_NAMES}
    hand = names.index("mixamorig:RightHand")
    blade = orthonormal_frame(rest[hand, :3, 0], rest[hand, :3, 1])     # along the hand
    hilt = rest[hand, :3, 3]                                            # at the wrist
    r = canonical.Retarget.build(mapping, dict(zip(names, rest)), names, np.eye(4),
                                 grip=(rest[hand], blade, hilt))
    canon = r.joints_in(rest)
    k = canonical.JOINT_NAMES.index("RightHand")
    held = canon[k, :3, :3].T @ (r.points_in(hilt) - canon[k, :3, 3])
    np.testing.assert_allclose(held, sparring.GRIP, atol=1e-9)
    np.testing.assert_allclose(r.joints_out(canon)[..., :3, 3], rest[:, :3, 3], atol=1e-9)
    # the hilt at the wrist: the head moves by the whole grip (canonical metres)
    assert np.linalg.norm(r.hand_shift) == pytest.approx(np.linalg.norm(sparring.GRIP))


def test_an_a_pose_rest_gives_the_same_canonical_directions():
    cnames, parents, crest, _ = canonical.rig()
    names = list(cnames)
    # an A-pose rest: each arm's chain turned 40 degrees down about the forward axis
    rest_basis = np.tile(np.eye(4), (len(names), 1, 1))
    for side, sign in (("Left", -1), ("Right", 1)):
        rest_basis[names.index(f"{side}Arm")] = np.linalg.inv(crest[names.index(f"{side}Arm")]) \
            @ _rot(1, sign * math.radians(40)) @ crest[names.index(f"{side}Arm")]
        rest_basis[names.index(f"{side}Arm"), :3, 3] = 0.0      # turned about its head
    apose = forward_kinematics(crest, parents, rest_basis)
    r = canonical.Retarget.build(dict(zip(names, names)), dict(zip(names, apose)), names,
                                 np.eye(4))
    # the A-pose rig posed back into the T-pose is the canonical T-pose
    tpose = forward_kinematics(apose, parents, np.linalg.inv(rest_basis))
    np.testing.assert_allclose(r.joints_in(tpose)[:, :3, :3], crest[:, :3, :3], atol=1e-9)


def test_virtual_joints_blend_between_their_neighbours():
    names, parents, rest, _ = canonical.rig()
    mapping = {n: n for n in names}
    for n in ("Spine", "Spine1", "Spine2", "Neck", "LeftShoulder", "LeftToeBase"):
        mapping[n] = None
    bones = [n for n in names if mapping[n]]
    r = canonical.Retarget.build(mapping, {n: rest[names.index(n)] for n in bones}, bones,
                                 np.eye(4))
    out = r.joints_in(np.array([rest[names.index(n)] for n in bones]))
    np.testing.assert_allclose(out[:, :3, :3], rest[:, :3, :3], atol=1e-9)
    assert np.all(np.isfinite(out))


def test_a_retargeted_take_of_a_turned_scaled_rolled_rig_has_the_canonical_features():
    """The generated session recorded on the canonical rig turned to face +X, 1.3 times as
    tall, every bone rolled: retargeted in (rolls from its first frame, the hand from its
    grip), its features are the session's own."""
    import dataclasses

    from swordblock_addon.core.generate import sparring
    from swordblock_addon.core.motion import features
    session, _ = sparring.generate_session(0.05, 0)
    names, parents, rest = _other_rig()
    k, turn = 1.3, _rot(2, math.pi / 2)
    roll = np.linalg.inv(turn @ canonical.rig()[2]) @ rest          # each bone's own roll
    roll[:, :3, 3] = 0.0
    world = turn @ session.joints @ roll
    world[..., :3, 3] *= k
    move = lambda p: k * p @ turn[:3, :3].T                              # noqa: E731
    rig_take = dataclasses.replace(
        session, joint_names=tuple(names), rest=rest, joints=world, sword=move(session.sword),
        sword_normal=session.sword_normal @ turn[:3, :3].T, attacker=move(session.attacker))
    hand = session.roles["hand"]
    grip = (world[0, hand], orthonormal_frame(rig_take.sword_normal[0],
                                              rig_take.sword[0, 1] - rig_take.sword[0, 0]),
            rig_take.sword[0, 0])
    r = canonical.Retarget.build(dict(zip(canonical.JOINT_NAMES, names)), dict(zip(names, rest)),
                                 names, np.eye(4), grip=grip, posed=dict(zip(names, world[0])),
                                 guard=sparring.guard()[0])
    assert r.scale == pytest.approx(1.0 / k)
    got, want = features.take_features(r.take_in(rig_take)), features.take_features(session)
    for a, b in zip(got[:4], want[:4]):
        np.testing.assert_allclose(a, b, atol=2e-4)


# ---------------------------------------------------------------- in Blender


def _hilt_in_hand_mm(scene, frames):
    """Largest change (mm) of the hilt's position in the hand's frame over ``frames``, from
    the world matrices Blender evaluates after the bake."""
    from swordblock_addon.blender.scene.take import sword_reader
    from swordblock_addon.blender.setup.roles import read_roles
    roles = read_roles(scene)
    arm = scene.objects[roles.armature]
    hand = scene.swordblock.mapping[canonical.JOINT_NAMES.index("RightHand")].bone
    sword = sword_reader(scene, roles.sword, "character")
    local = []
    for f in frames:
        scene.frame_set(int(f))
        hand_world = np.array(arm.matrix_world @ arm.pose.bones[hand].matrix)
        hilt, _ = sword.current()
        local.append(np.linalg.solve(hand_world, np.append(np.array(hilt), 1.0))[:3]
                     * np.linalg.norm(hand_world[:3, 0]))
    local = np.array(local)
    return float(np.abs(local - local[0]).max() * 1000.0)


STRIKES = 40        # keyed strikes (random_sequence(STRIKES, 0)) every rig is judged on
_GENERATED = {}


def _bake_block_rates(scene, count):
    """Key ``count`` strikes (seed 0) from the scene's start, bake the bundled model over
    them and judge the baked scene (demo.bake_block_rate): (rates, first, last frame)."""
    from swordblock_addon.blender.demo import bake_block_rate
    from swordblock_addon.blender.drive.bake import bake
    from swordblock_addon.blender.strikes import strike_sequence
    from swordblock_addon.core.generate import strikes as core_strikes
    from swordblock_addon.core.model.file import Model, bundled_model_path
    first, last = strike_sequence(scene, count, 0, scene.frame_start, report=lambda *_: None)
    scene.frame_end = last
    bake(scene, Model.load(bundled_model_path()), first, last, report=lambda *_: None)
    return bake_block_rate(scene, core_strikes.random_sequence(count, 0))[0], first, last


def _generated_block_rate():
    """The block rate of the generated character (the canonical rig itself) on the same
    STRIKES strikes: what every retargeted rig is held to. Computed once; leaves an empty
    scene (take ``bpy.context.scene`` after it)."""
    import bpy

    from swordblock_addon.blender.data.sparring import build_session
    from swordblock_addon.core.generate.sparring import generate_session
    if "rate" not in _GENERATED:
        bpy.ops.wm.read_homefile(use_empty=True)
        take, info = generate_session(10 / (30.0 * 60.0), 0, 30.0)
        build_session(take, bpy.context.scene, info=info, report=lambda *_: None)
        _GENERATED["rate"] = _bake_block_rates(bpy.context.scene, STRIKES)[0]["block_rate"]
    bpy.ops.wm.read_homefile(use_empty=True)
    return _GENERATED["rate"]


def _drive_and_check(scene, count=STRIKES):
    """Key ``count`` strikes, step the bundled model interactively, bake it, check keys and
    the hilt; returns the block figures, which must be those of the generated character
    on the same strikes, give or take two strikes."""
    from swordblock_addon.blender.drive.live import LiveDrive
    from swordblock_addon.blender.scene.animation import assigned_channelbag
    from swordblock_addon.core.model.file import Model, bundled_model_path
    drive = LiveDrive(scene, Model.load(bundled_model_path()), frame_start=scene.frame_start,
                      frame_end=scene.frame_start + 10, report=lambda *_: None)
    for _ in range(5):                                    # interactive steps
        assert np.all(np.isfinite(drive.step().joints))
    drive.restore()
    arm = scene.swordblock.armature
    rates, first, last = _bake_block_rates(scene, count)
    bag = assigned_channelbag(arm)
    keyed = {fc.data_path.split('"')[1] for fc in bag.fcurves if fc.data_path.startswith("pose")}
    mapped = {row.bone for row in scene.swordblock.mapping if row.bone}
    assert keyed and keyed <= set(arm.data.bones.keys()) and mapped <= keyed | set()
    assert _hilt_in_hand_mm(scene, range(first, last, 7)) < 1.0
    assert rates["strikes"] == count
    return rates


@pytest.mark.parametrize("clip", [CMU, BANDAI, REALLUSION], ids=["cmu", "bandai", "reallusion"])
def test_shared_rigs_are_mapped_and_driven_by_the_bundled_model(scene, clip, tmp_path):
    import os

    from swordblock_addon.blender.setup.mocap_import import import_scene
    from swordblock_addon.core.model.file import bundled_model_path
    if not os.path.isfile(bundled_model_path()):
        pytest.skip("no bundled model")
    path = mocap_file(clip)
    reference = _generated_block_rate()
    scene = import_scene([path], str(tmp_path / "scene.blend"), report=lambda *_: None)
    assert (tmp_path / "scene.blend").is_file()
    mapping = {row.name: row.bone for row in scene.swordblock.mapping}
    assert canonical.mapping_problem(mapping) is None
    assert _drive_and_check(scene)["block_rate"] >= reference - 2.0 / STRIKES


@pytest.mark.parametrize("clip", [CMU, BANDAI], ids=["cmu", "bandai"])
def test_mocap_rests_that_are_no_human_pose_retarget_with_the_right_rolls(scene, clip, tmp_path):
    """CMU's rest folds the legs up, Bandai's turns the chest from the hips: retargeted from
    the first frame, each leg's and the chest's canonical X axis still points to the
    character's left (as the canonical rig's do), and the drive starts from the guard."""
    import os

    from swordblock_addon.blender.drive.live import LiveDrive
    from swordblock_addon.blender.setup.mocap_import import import_scene
    from swordblock_addon.core.generate import sparring
    from swordblock_addon.core.model.file import Model, bundled_model_path
    from swordblock_addon.core.motion import features
    if not os.path.isfile(bundled_model_path()):
        pytest.skip("no bundled model")
    scene = import_scene([mocap_file(clip)], str(tmp_path / "s.blend"), report=lambda *_: None)
    drive = LiveDrive(scene, Model.load(bundled_model_path()), frame_start=scene.frame_start,
                      frame_end=scene.frame_start + 10, report=lambda *_: None)
    drive.restore()
    arm, names = drive.arm, canonical.JOINT_NAMES
    scene.frame_set(scene.frame_start)
    mapping = {row.name: row.bone for row in scene.swordblock.mapping}
    head = lambda j: np.array(arm.matrix_world @ arm.pose.bones[mapping[j]].head)  # noqa: E731
    left = head("LeftUpLeg") - head("RightUpLeg")
    world = np.array([np.array(arm.matrix_world @ arm.pose.bones[b].matrix)
                      for b in drive.retarget.bones])
    pose = drive.retarget.joints_in(world)
    for j in ("LeftUpLeg", "LeftLeg", "RightUpLeg", "RightLeg", "Hips", "Spine3"):
        x = pose[names.index(j), :3, 0]
        assert np.dot(x, left) / np.linalg.norm(left) > 0.7, j
    # the start: the guard's joint rotations, on the drive's root frame
    guard = sparring.guard()[0]
    r = sparring.role_indices()
    g_root = features.root_frame(*(guard[r[k], :3, 3] for k in (
        "left_foot", "right_foot", "left_hip", "right_hip")))
    start = drive.controller.current().local
    np.testing.assert_allclose(start[:, :3, :3], g_root[:3, :3].T @ guard[:, :3, :3], atol=1e-9)


def _mapped_world(scene, bones):
    """World matrices (M, 4, 4) of armature bones ``bones`` as Blender evaluates them now."""
    arm = scene.swordblock.armature
    return np.array([np.array(arm.matrix_world @ arm.pose.bones[b].matrix) for b in bones])


def test_a_retargeted_drive_blends_in_from_the_rigs_own_pose(scene, tmp_path):
    """CMU's first frame is far from the guard the drive steps from: the live drive and the
    bake show the rig's own pose at the start frame (as Blender evaluated it before the
    drive) and move each mapped bone's head and the sword tip no faster than the data's
    speed limits (the controller's, scaled to the rig) while they blend to the guard."""
    import os

    from swordblock_addon.blender.drive.bake import bake
    from swordblock_addon.blender.drive.live import BLEND_STEPS, LiveDrive
    from swordblock_addon.blender.scene.take import sword_reader
    from swordblock_addon.blender.setup.mocap_import import import_scene
    from swordblock_addon.blender.setup.roles import read_roles
    from swordblock_addon.core.model.file import Model, bundled_model_path
    if not os.path.isfile(bundled_model_path()):
        pytest.skip("no bundled model")
    scene = import_scene([mocap_file(CMU)], str(tmp_path / "s.blend"), report=lambda *_: None)
    model = Model.load(bundled_model_path())
    start = scene.frame_start
    scene.frame_set(start)
    mapping = {row.name: row.bone for row in scene.swordblock.mapping}
    sword = sword_reader(scene, read_roles(scene).sword, "character")
    drive = LiveDrive(scene, model, frame_start=start, frame_end=start + 200,
                      report=lambda *_: None)
    bones = drive.retarget.bones
    scene.frame_set(start)
    drive.restore()
    scene.frame_set(start)
    own = _mapped_world(scene, bones)
    drive.detach()
    assert drive.blend_steps >= BLEND_STEPS
    # the way from the own pose to the guard is long: a jump would break the limits
    limit = drive.controller.max_step[drive.retarget.slots] / drive.retarget.scale
    tip_limit = drive.controller.max_tip_step / drive.retarget.scale
    heads, tips = [], []
    for f in drive.frames[:drive.blend_steps + 3]:
        drive.frame(f)
        bpy_update(scene)
        world = _mapped_world(scene, bones)
        if f == start:
            np.testing.assert_allclose(world, own, atol=1e-4)
        heads.append(world[:, :3, 3])
        tips.append(np.array(sword.current()[1]))
    drive.restore()
    heads, tips = np.array(heads), np.array(tips)
    assert (np.linalg.norm(heads[-1] - heads[0], axis=-1) / limit).max() > 2
    assert (np.linalg.norm(np.diff(heads, axis=0), axis=-1) < limit).all()
    assert (np.linalg.norm(np.diff(tips, axis=0), axis=-1) < tip_limit).all()
    bake(scene, model, start, start + 60, report=lambda *_: None)
    scene.frame_set(start)
    np.testing.assert_allclose(_mapped_world(scene, bones), own, atol=1e-4)
    assert mapping["RightHand"] in bones


def bpy_update(scene):
    import bpy
    bpy.context.view_layer.update()


def test_reallusion_sword_is_its_own_hand_bone(scene, tmp_path):
    from swordblock_addon.blender.setup.mocap_import import import_scene
    scene = import_scene([mocap_file(REALLUSION)], str(tmp_path / "s.blend"),
                         report=lambda *_: None)
    s = scene.swordblock
    assert (s.sword.kind, s.sword.bone) == ('BONE', "right_hand")
    assert s.sword.object.data.bones["right_hand"].length == pytest.approx(0.74, abs=0.02)


def _build_mixamo(scene):
    """The canonical rig with Mixamo names, facing +X, in centimetres (armature scale
    0.01), a bone roll on every bone; roles guessed, a sword added, an attacker sword."""
    import bpy

    from swordblock_addon.blender.setup import roles
    names, parents, rest = _other_rig()
    arm = bpy.data.armatures.new("Mixamo")
    ob = bpy.data.objects.new("Mixamo", arm)
    scene.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode='EDIT')
    _, _, crest, lengths = canonical.rig()
    from mathutils import Matrix
    for j, name in enumerate(names):
        eb = arm.edit_bones.new(name)
        m = rest[j].copy()
        m[:3, 3] *= 100.0
        eb.head = (0, 0, 0)
        eb.tail = (0, lengths[j] * 130.0, 0)
        eb.matrix = Matrix(m.tolist())
        if parents[j] >= 0:
            eb.parent = arm.edit_bones[names[parents[j]]]
    bpy.ops.object.mode_set(mode='OBJECT')
    ob.scale = (0.01, 0.01, 0.01)
    scene.render.fps, scene.frame_start, scene.frame_end = 30, 1, 60
    bpy.context.view_layer.update()
    roles.auto_assign(scene, ob, report=lambda *_: None)
    roles.arm_swords(scene, report=lambda *_: None)
    return ob


def test_a_mixamo_rig_in_cm_facing_x_is_driven(scene):
    import os

    from swordblock_addon.core.model.file import bundled_model_path
    if not os.path.isfile(bundled_model_path()):
        pytest.skip("no bundled model")
    import bpy
    reference = _generated_block_rate()
    scene = bpy.context.scene
    _build_mixamo(scene)
    assert _drive_and_check(scene)["block_rate"] >= reference - 2.0 / STRIKES


def test_a_retargeted_rig_with_a_free_sword_bakes_it_blended_in(scene):
    """A sword object not parented to the hand: the bake keys it, from where it stood at the
    start frame (the blend-in) to the hand, where it stays once the blend is over."""
    import os

    from swordblock_addon.core.model.file import bundled_model_path
    if not os.path.isfile(bundled_model_path()):
        pytest.skip("no bundled model")
    import bpy
    from mathutils import Matrix

    from swordblock_addon.blender.drive.bake import bake
    from swordblock_addon.blender.drive.live import LiveDrive
    from swordblock_addon.core.model.file import Model
    scene = bpy.context.scene
    _build_mixamo(scene)
    sword = scene.swordblock.sword.object
    bpy.context.view_layer.update()
    start = np.array(sword.matrix_world)
    sword.parent = None
    sword.matrix_world = Matrix(start.tolist())
    model = Model.load(bundled_model_path())
    steps = LiveDrive(scene, model, frame_start=1, frame_end=60,
                      report=lambda *_: None).blend_steps
    assert steps < 50
    bake(scene, model, 1, 60, report=lambda *_: None)
    assert sword.animation_data is not None and sword.animation_data.action is not None
    scene.frame_set(1)
    np.testing.assert_allclose(np.array(sword.matrix_world), start, atol=1e-5)
    assert _hilt_in_hand_mm(scene, range(steps + 2, 61, 3)) < 1.0


def test_a_rigify_human_metarig_is_mapped_and_driven(scene):
    """Blender's own Rigify human metarig (its spine runs on into neck and head)."""
    import os

    import addon_utils
    import bpy

    from swordblock_addon.blender.setup import roles
    from swordblock_addon.core.model.file import bundled_model_path
    if not os.path.isfile(bundled_model_path()):
        pytest.skip("no bundled model")
    reference = _generated_block_rate()
    scene = bpy.context.scene
    addon_utils.enable("rigify", default_set=True)
    try:
        bpy.ops.object.armature_human_metarig_add()
        ob = bpy.context.object
        scene.render.fps, scene.frame_start, scene.frame_end = 30, 1, 60
        roles.auto_assign(scene, ob, report=lambda *_: None)
        roles.arm_swords(scene, report=lambda *_: None)
        mapping = {row.name: row.bone for row in scene.swordblock.mapping}
        assert (mapping["Hips"], mapping["Spine3"], mapping["Neck"], mapping["Head"]) == (
            "spine", "spine.003", "spine.004", "spine.006")
        assert (mapping["RightHand"], mapping["LeftFoot"]) == ("hand.R", "foot.L")
        assert _drive_and_check(scene)["block_rate"] >= reference - 2.0 / STRIKES
    finally:
        addon_utils.disable("rigify", default_set=True)


def test_bad_mapping_and_other_layout_versions_are_refused(scene):
    import dataclasses
    import os

    from swordblock_addon.blender.drive.live import LiveDrive
    from swordblock_addon.core.model.file import Model, bundled_model_path
    if not os.path.isfile(bundled_model_path()):
        pytest.skip("no bundled model")
    ob = _build_mixamo(scene)
    model = Model.load(bundled_model_path())
    row = scene.swordblock.mapping[canonical.JOINT_NAMES.index("LeftForeArm")]
    row.bone = ""
    before = np.array([list(pb.matrix_basis) for pb in ob.pose.bones])
    with pytest.raises(SwordBlockError, match="misses joints the model needs: LeftForeArm"):
        LiveDrive(scene, model, frame_start=1, frame_end=10)
    np.testing.assert_array_equal(np.array([list(pb.matrix_basis) for pb in ob.pose.bones]),
                                  before)
    row.bone = "mixamorig:LeftForeArm"
    model.layout = dataclasses.replace(model.layout, version=0)
    with pytest.raises(SwordBlockError, match="version 0.*version 1|versions differ"):
        LiveDrive(scene, model, frame_start=1, frame_end=10)


def test_a_non_humanoid_armature_is_refused(scene):
    import bpy

    from swordblock_addon.blender.setup import roles
    arm = bpy.data.armatures.new("Crane")
    ob = bpy.data.objects.new("Crane", arm)
    scene.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode='EDIT')
    for i, name in enumerate(("Hips", "Spine", "Head", "Boom")):
        eb = arm.edit_bones.new(name)
        eb.head, eb.tail = (0, 0, i), (0, 0, i + 1)
    bpy.ops.object.mode_set(mode='OBJECT')
    with pytest.raises(SwordBlockError, match="does not look like a humanoid"):
        roles.auto_assign(scene, ob)
    assert scene.swordblock.armature is None
