"""Skeleton maths against mathutils (a second implementation) and hand-worked cases."""

import numpy as np
import pytest

from swordblock_addon.core import skeleton as sk


def _random_rotations(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quaternion_matrix_round_trip_matches_mathutils():
    pytest.importorskip("bpy")
    import mathutils
    q = _random_rotations(50)
    m = sk.quaternion_to_matrix(q)
    for i in range(50):
        np.testing.assert_allclose(m[i], np.array(mathutils.Quaternion(q[i]).to_matrix()), atol=1e-6)  # mathutils is float32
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
