"""The pose writer against Blender's own evaluation: write armature-space matrices, let the
depsgraph evaluate, read ``pose.bones[...].matrix`` back."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Matrix  # noqa: E402

from swordblock_addon.core.motion import skeleton

CMU_FEATURES = [f"CC_Base_{n}" for n in (
    "Hip", "Waist", "Spine01", "Spine02", "NeckTwist01", "Head",
    "L_Thigh", "L_Calf", "L_Foot", "L_ToeBase", "R_Thigh", "R_Calf", "R_Foot", "R_ToeBase",
    "L_Clavicle", "L_Upperarm", "L_Forearm", "L_Hand",
    "R_Clavicle", "R_Upperarm", "R_Forearm", "R_Hand")]


def random_rotations(rng, n):
    q = rng.normal(size=(n, 4))
    return skeleton.quaternion_to_matrix(q)


def matrices(collection, attr):
    flat = np.empty(len(collection) * 16, dtype=np.float32)
    collection.foreach_get(attr, flat)
    return flat.reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)


def target_pose(ob, feature_names, rng, root_shift):
    """Feature bones' armature matrices after random rotations of the feature bones (others
    keep their basis), by skeleton.forward_kinematics over all bones."""
    names = [b.name for b in ob.data.bones]
    parents = [names.index(b.parent.name) if b.parent else -1 for b in ob.data.bones]
    rest = matrices(ob.data.bones, "matrix_local")
    basis = matrices(ob.pose.bones, "matrix_basis")
    feat = [names.index(n) for n in feature_names]
    basis[feat, :3, :3] = random_rotations(rng, len(feat))
    basis[feat[0], :3, 3] += root_shift
    return skeleton.forward_kinematics(rest, parents, basis)[feat]


def check_round_trip(ob, feature_names, target, atol_pos):
    from swordblock_addon.blender.scene.pose import PoseWriter
    rest_lengths = np.array([b.length for b in ob.data.bones])
    PoseWriter(ob, feature_names).write(target)
    bpy.context.view_layer.update()
    got = np.array([np.array(ob.pose.bones[n].matrix) for n in feature_names])
    np.testing.assert_allclose(got[:, :3, :3], target[:, :3, :3], atol=1e-5)
    np.testing.assert_allclose(got[:, :3, 3], target[:, :3, 3], atol=atol_pos)
    lengths = np.array([(pb.tail - pb.head).length for pb in ob.pose.bones])
    np.testing.assert_allclose(lengths, rest_lengths, atol=atol_pos)
    # every bone stays at its rest distance from its parent's head
    for pb in ob.pose.bones:
        if pb.parent:
            rest = (pb.bone.head_local - pb.parent.bone.head_local).length
            assert abs((pb.head - pb.parent.head).length - rest) <= atol_pos


def test_round_trip_cmu(scene, cmu_bvh):
    bpy.ops.import_anim.bvh(filepath=str(cmu_bvh))
    ob = bpy.context.object
    scene.frame_set(40)                    # non-feature bones get a non-trivial basis
    ob.animation_data.action = None
    before = matrices(ob.pose.bones, "matrix_basis")
    target = target_pose(ob, CMU_FEATURES, np.random.default_rng(1), np.array([3.0, -2.0, 5.0]))
    check_round_trip(ob, CMU_FEATURES, target, atol_pos=2e-3)   # rig in centimetres, float32
    after = matrices(ob.pose.bones, "matrix_basis")
    names = [b.name for b in ob.data.bones]
    others = [i for i, n in enumerate(names) if n not in CMU_FEATURES]
    np.testing.assert_allclose(after[others], before[others], atol=1e-5)


def build_rig(scene):
    """A 6-bone chain with a branch; bones of mixed rotation modes."""
    arm = bpy.data.armatures.new("Rig")
    ob = bpy.data.objects.new("Rig", arm)
    scene.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode='EDIT')
    spec = [("root", None, (0, 0, 1), (0, 0, 1.2)),
            ("spine", "root", (0, 0, 1.2), (0.1, 0, 1.5)),
            ("chest", "spine", (0.1, 0, 1.5), (0, 0.1, 1.8)),
            ("neck", "chest", (0, 0.1, 1.8), (0, 0, 2.0)),
            ("arm", "chest", (0.1, 0.1, 1.8), (0.5, 0.0, 1.7)),
            ("hand", "arm", (0.5, 0.0, 1.7), (0.7, -0.1, 1.6))]
    for name, parent, head, tail in spec:
        eb = arm.edit_bones.new(name)
        eb.head, eb.tail = head, tail
        eb.roll = 0.3
        if parent:
            eb.parent = arm.edit_bones[parent]
    bpy.ops.object.mode_set(mode='OBJECT')
    modes = ['QUATERNION', 'XYZ', 'ZXY', 'AXIS_ANGLE', 'YZX', 'QUATERNION']
    for pb, mode in zip(ob.pose.bones, modes):
        pb.rotation_mode = mode
    ob.pose.bones["spine"].rotation_euler = (0.3, -0.2, 0.5)    # not a feature bone
    ob.matrix_world = Matrix(((0, 1, 0, 2), (-1, 0, 0, 1), (0, 0, 1, 0), (0, 0, 0, 1)))
    bpy.context.view_layer.update()
    return ob


def test_round_trip_small_rig(scene):
    ob = build_rig(scene)
    features = ["root", "chest", "arm", "hand"]          # spine and neck are not features
    target = target_pose(ob, features, np.random.default_rng(2), np.array([0.2, 0.1, -0.3]))
    check_round_trip(ob, features, target, atol_pos=1e-5)
    assert tuple(pb.rotation_mode for pb in ob.pose.bones) == (
        'QUATERNION', 'XYZ', 'ZXY', 'AXIS_ANGLE', 'YZX', 'QUATERNION')
    assert np.allclose(ob.pose.bones["spine"].rotation_euler, (0.3, -0.2, 0.5), atol=1e-6)


def test_write_world_and_missing_bone(scene):
    from swordblock_addon.blender.scene.pose import PoseWriter
    from swordblock_addon.core.errors import SwordBlockError
    ob = build_rig(scene)
    features = ["root", "chest", "hand"]
    target = target_pose(ob, features, np.random.default_rng(3), np.zeros(3))
    world = np.array(ob.matrix_world) @ target
    PoseWriter(ob, features).write_world(world)
    bpy.context.view_layer.update()
    got = np.array([np.array(ob.matrix_world @ ob.pose.bones[n].matrix) for n in features])
    np.testing.assert_allclose(got, world, atol=1e-5)
    with pytest.raises(SwordBlockError, match="no bone tail"):
        PoseWriter(ob, ["root", "tail"])
