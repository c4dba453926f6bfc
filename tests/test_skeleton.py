"""Skeleton maths against mathutils (a second implementation) and hand-worked cases."""

import math

import numpy as np
import pytest

from swordblock_addon.core.motion import skeleton as sk


def _random_rotations(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quaternion_matrix_round_trip_matches_mathutils():
    pytest.importorskip("bpy")
    import mathutils
    q = _random_rotations(50)
    m = sk.quaternion_to_matrix(q)
    for i in range(50):
        np.testing.assert_allclose(m[i], np.array(mathutils.Quaternion(q[i]).to_matrix()),
                                   atol=1e-6)  # mathutils is float32
    back = sk.matrix_to_quaternion(m)
    np.testing.assert_allclose(back, q * np.sign(q[:, :1]), atol=1e-12)


def test_quarter_turn_about_z():
    m = sk.quaternion_to_matrix([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    np.testing.assert_allclose(m @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_continuous_quaternions_stay_on_one_hemisphere():
    q = _random_rotations(200, seed=1)
    c = sk.continuous_quaternions(q)
    assert np.all(np.sum(c[1:] * c[:-1], axis=-1) >= 0)
    np.testing.assert_allclose(np.abs(c), np.abs(q))


def test_forward_kinematics_inverse_round_trip():
    rng = np.random.default_rng(2)
    parents = np.array([-1, 0, 1, 1])
    rest = np.tile(np.eye(4), (4, 1, 1))
    rest[:, :3, :3] = sk.quaternion_to_matrix(_random_rotations(4, seed=3))
    rest[:, :3, 3] = rng.normal(size=(4, 3))
    basis = np.tile(np.eye(4), (7, 4, 1, 1))
    basis[..., :3, :3] = sk.quaternion_to_matrix(_random_rotations(28, seed=4)).reshape(7, 4, 3, 3)
    basis[..., :3, 3] = rng.normal(size=(7, 4, 3)) * 0.1
    pose = sk.forward_kinematics(rest, parents, basis)
    np.testing.assert_allclose(sk.local_basis(rest, parents, pose), basis, atol=1e-10)
    # identity basis gives the rest pose
    np.testing.assert_allclose(sk.forward_kinematics(rest, parents, np.eye(4)[None].repeat(4, 0)), rest,
                               atol=1e-12)


def test_orthonormal_frame_keeps_y_and_makes_x_perpendicular():
    f = sk.orthonormal_frame([[1.0, 0.2, 0.0]], [[0.0, 2.0, 0.0]])[0]
    np.testing.assert_allclose(f[:, 1], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(f[:, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(f @ f.T, np.eye(3), atol=1e-12)
    g = sk.orthonormal_frame([[0.0, 1.0, 0.0]], [[0.0, 1.0, 0.0]])[0]  # parallel: any perpendicular X
    np.testing.assert_allclose(g @ g.T, np.eye(3), atol=1e-12)


def test_quaternion_multiply_matches_mathutils():
    pytest.importorskip("bpy")
    from mathutils import Quaternion
    rng = np.random.default_rng(7)
    a, b = rng.normal(size=(20, 4)), rng.normal(size=(20, 4))
    ours = sk.quaternion_multiply(a, b)
    for qa, qb, q in zip(a, b, ours):
        np.testing.assert_allclose(np.array(Quaternion(qa) @ Quaternion(qb)), q, atol=1e-5)  # float32


def test_rotation_channels_match_mathutils():
    pytest.importorskip("bpy")
    from mathutils import Euler, Matrix, Quaternion
    rng = np.random.default_rng(8)
    rot = sk.quaternion_to_matrix(rng.normal(size=(40, 4)))
    turn = sk.quaternion_to_matrix(np.stack([np.cos(np.linspace(0, 6, 120)), 0.3 * np.sin(
        np.linspace(0, 6, 120)), 0.8 * np.sin(np.linspace(0, 6, 120)),
        0.5 * np.sin(np.linspace(0, 6, 120))], -1))
    for order in sk.EULER_AXES:
        prop, eul = sk.rotation_channels(rot, order)
        assert prop == "rotation_euler"
        for r, e in zip(rot, eul):
            np.testing.assert_allclose(np.array(Euler(e, order).to_matrix()), r, atol=1e-6)
        # continuity as to_euler(order, previous), from to_euler(order) or from compat
        for compat in (None, (0.1, 0.0, 2 * np.pi)):
            ours = sk.matrix_to_euler(turn, order, compat)
            prev = None if compat is None else Euler(compat, order)
            for m, e in zip(turn, ours):
                prev = Matrix(m.tolist()).to_euler(order, *([prev] if prev else []))
                np.testing.assert_allclose(np.array(prev), e, atol=1e-4)
        batched = sk.matrix_to_euler(np.stack([turn, rot[:1].repeat(120, 0)], 1), order)
        np.testing.assert_allclose(batched[:, 0], sk.matrix_to_euler(turn, order),
                                   atol=1e-12)
    prop, q = sk.rotation_channels(turn, 'QUATERNION', compat=(-1.0, 0, 0, 0))
    assert prop == "rotation_quaternion" and q[0, 0] < 0
    assert np.all(np.sum(q[1:] * q[:-1], -1) > 0)
    for r, qq in zip(turn, q):
        np.testing.assert_allclose(np.array(Quaternion(qq).to_matrix()), r, atol=1e-6)
    prop, aa = sk.rotation_channels(rot, 'AXIS_ANGLE')
    assert prop == "rotation_axis_angle"
    for r, (angle, *axis) in zip(rot, aa):
        np.testing.assert_allclose(np.array(Matrix.Rotation(angle, 3, axis)), r, atol=1e-6)
    with pytest.raises(ValueError):
        sk.rotation_channels(rot, 'XXY')


def test_a_nan_row_does_not_stop_the_fallback_of_another():
    f = sk.orthonormal_frame([[0.0, 1.0, 0.0], [np.nan, 0.0, 0.0]], [[0.0, 2.0, 0.0], [0, 1.0, 0]])
    np.testing.assert_allclose(f[0] @ f[0].T, np.eye(3), atol=1e-12)     # parallel: fallback
    np.testing.assert_allclose(f[0][:, 1], [0, 1, 0], atol=1e-12)
    assert np.isnan(f[1]).any()


def test_orthonormal_frame_of_one_pair_is_the_batched_one():
    rng = np.random.default_rng(9)
    x, y = rng.normal(size=(30, 3)), rng.normal(size=(30, 3))
    x[:3] = y[:3] * 2.0                                   # parallel: the fallback axis
    x[3], y[4] = 0.0, (0.95, 0.1, 0.0)
    x[4] = y[4]
    batched = sk.orthonormal_frame(x, y)
    for k in range(30):
        np.testing.assert_allclose(sk.orthonormal_frame(x[k], y[k]), batched[k], atol=1e-12)


def test_two_bone_reaches_the_target_and_keeps_the_lengths():
    from swordblock_addon.core.motion.skeleton import swings, two_bone
    rng = np.random.default_rng(3)
    s = rng.normal(size=(50, 3))
    e = s + rng.normal(size=(50, 3)) * 0.3
    h = e + rng.normal(size=(50, 3)) * 0.3
    t = s + (h - s) * rng.uniform(0.7, 1.0, (50, 1)) + rng.normal(size=(50, 3)) * 0.02
    q1, q2 = two_bone(s, e, h, t)
    e2 = s + np.einsum("nij,nj->ni", q1, e - s)
    h2 = e2 + np.einsum("nij,nj->ni", q2, h - e)
    l1, l2 = np.linalg.norm(e - s, axis=1), np.linalg.norm(h - e, axis=1)
    d = np.linalg.norm(t - s, axis=1)
    ok = (d < 0.999 * (l1 + l2)) & (d > np.abs(l1 - l2))          # within reach
    assert ok.sum() > 20
    np.testing.assert_allclose(h2[ok], t[ok], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(e2 - s, axis=1), np.linalg.norm(e - s, axis=1))
    assert np.allclose(np.linalg.det(q1), 1.0) and np.allclose(q1 @ np.swapaxes(q1, 1, 2), np.eye(3))
    np.testing.assert_allclose(swings([[0.0, 0.0, 1.0]], [[0.0, 0.0, -1.0]])[0] @ [0, 0, 1.0],
                               [0, 0, -1.0], atol=1e-12)


def test_turn_within_brings_a_point_just_within_reach_by_the_smallest_turn():
    from swordblock_addon.core.motion.skeleton import turn_within
    # hand-worked: a unit clavicle along +x, the target 2 along +y: the point (1, 0, 0) is
    # sqrt(5) from it; within reach 1.5 it must turn by the angle a with
    # 1 + 4 - 4 cos(90 deg - a) = 2.25, about z (towards the target)
    r = turn_within(np.zeros(3), [1.0, 0.0, 0.0], [0.0, 2.0, 0.0], 1.5)
    a = math.pi / 2 - math.acos((1 + 4 - 2.25) / 4)
    np.testing.assert_allclose(r, [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0],
                                   [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(r @ [1.0, 0, 0] - [0, 2.0, 0]), 1.5)
    # batched: already within reach stays; too far turns at most ``most``
    rng = np.random.default_rng(0)
    p, t = rng.normal(size=(40, 3)), rng.normal(size=(40, 3)) * 2
    c = rng.normal(size=(40, 3)) * 0.1
    reach = rng.uniform(0.5, 3.0, 40)
    r = turn_within(c, p, t, reach, most=math.pi)
    moved = c + np.einsum("nij,nj->ni", r, p - c)
    before = np.linalg.norm(p - t, axis=1)
    after = np.linalg.norm(moved - t, axis=1)
    near = before <= reach
    np.testing.assert_allclose(r[near], np.broadcast_to(np.eye(3), r[near].shape), atol=1e-12)
    can = ~near & (np.linalg.norm(t - c, axis=1) - np.linalg.norm(p - c, axis=1) < reach)
    assert can.sum() > 5
    np.testing.assert_allclose(after[can], reach[can], atol=1e-9)
    assert np.allclose(np.linalg.det(r), 1.0)


def test_affine_inverse_equals_numpys_for_pose_and_sheared_matrices():
    from swordblock_addon.core.motion.skeleton import affine_inverse, rotation_exp
    rng = np.random.default_rng(4)
    m = np.zeros((5, 7, 4, 4))
    m[..., 3, 3] = 1.0
    m[..., :3, :3] = rotation_exp(rng.normal(size=(5, 7, 3))) * rng.uniform(0.01, 2.0, (5, 7, 1, 3))
    m[..., :3, 3] = rng.normal(size=(5, 7, 3))
    np.testing.assert_allclose(affine_inverse(m), np.linalg.inv(m), atol=1e-12)
    sheared = m.copy()
    sheared[..., 0, 1] += 0.3                       # columns no longer orthogonal
    np.testing.assert_allclose(affine_inverse(sheared), np.linalg.inv(sheared), atol=1e-12)
    mixed = m.copy()                                # a few sheared among pose matrices
    mixed[1, 2], mixed[4, 0] = sheared[1, 2], sheared[4, 0]
    np.testing.assert_allclose(affine_inverse(mixed), np.linalg.inv(mixed), atol=1e-12)
    np.testing.assert_allclose(affine_inverse(m[0, 0]) @ m[0, 0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(affine_inverse(sheared[0, 0]) @ sheared[0, 0], np.eye(4),
                               atol=1e-12)
