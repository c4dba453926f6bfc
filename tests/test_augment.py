"""Augmentation of small data: time scaling and attack variations (core, no bpy)."""

import dataclasses

import numpy as np
import pytest

from swordblock_addon.core.generate.sparring import generate_session
from swordblock_addon.core.motion import augment
from swordblock_addon.core.motion.features import Layout, closest_points, take_features


@pytest.fixture(scope="module")
def session():
    return generate_session(0.5, 3)[0]


def _rot_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(np.shape(angle) + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def _drifting(take, v, omega):
    """``take``'s first pose carried at world velocity ``v`` (m a row), every joint turning
    about its own head at ``omega`` radians a row about world Z; swords carried along."""
    T = take.num_frames
    t = np.arange(T, dtype=float)
    joints = np.repeat(take.joints[:1], T, axis=0).copy()
    joints[:, :, :3, :3] = _rot_z(omega * t)[:, None] @ joints[:, :, :3, :3]
    joints[:, :, :3, 3] += t[:, None, None] * v
    move = t[:, None, None] * v
    return dataclasses.replace(take, joints=joints,
                               sword=np.repeat(take.sword[:1], T, 0) + move,
                               sword_normal=np.repeat(take.sword_normal[:1], T, 0),
                               attacker=np.repeat(take.attacker[:1], T, 0) + move)


@pytest.mark.parametrize("speed", [0.8, 1.25])
def test_time_scaling_scales_velocities_and_turns(session, speed):
    v, omega = np.array([0.01, -0.02, 0.0]), 0.01
    take = _drifting(session, v, omega)
    fast = augment.time_scaled(take, speed).validate()
    assert fast.num_frames == int(np.floor((take.num_frames - 1) / speed)) + 1
    # joint velocities in the root frame: x = left hip to right hip made horizontal, z up
    heads = take.joints[0, :, :3, 3]
    side = heads[take.roles["right_hip"]] - heads[take.roles["left_hip"]]
    x = np.array([side[0], side[1], 0.0]) / np.hypot(side[0], side[1])
    axes = np.stack([x, np.cross([0.0, 0.0, 1.0], x), [0.0, 0.0, 1.0]])
    layout = Layout.for_take(fast)
    X = take_features(fast)[0]
    vel = dict((n, (a, b)) for n, a, b in layout.inputs)["joint_vel"]
    np.testing.assert_allclose(X[:, slice(*vel)].reshape(len(X), -1, 3),
                               np.broadcast_to(speed * axes @ v, (len(X), fast.num_joints, 3)),
                               atol=2e-6)
    # each row turns every joint by speed * omega about Z
    x_axis = fast.joints[:, :, :3, 0]
    step = np.diff(np.unwrap(np.arctan2(x_axis[..., 1], x_axis[..., 0]), axis=0), axis=0)
    np.testing.assert_allclose(step, speed * omega, atol=1e-7)   # nlerp, not slerp
    np.testing.assert_allclose(np.linalg.norm(fast.sword[:, 1] - fast.sword[:, 0], axis=1),
                               np.linalg.norm(take.sword[0, 1] - take.sword[0, 0]))


def test_time_scaling_at_speed_one_is_the_take(session):
    same = augment.time_scaled(session, 1.0)
    for key in ("joints", "sword", "sword_normal", "attacker", "frames", "armature"):
        np.testing.assert_allclose(getattr(same, key), getattr(session, key), atol=1e-9)


def test_time_scaling_keeps_the_blades_length_and_normal(session):
    slow = augment.time_scaled(session, 0.8)
    for seg in (slow.sword, slow.attacker):
        np.testing.assert_allclose(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1),
                                   np.linalg.norm(session.sword[0, 1] - session.sword[0, 0])
                                   if seg is slow.sword else
                                   np.linalg.norm(session.attacker[0, 1] - session.attacker[0, 0]),
                                   rtol=1e-6)
    way = slow.sword[:, 1] - slow.sword[:, 0]
    np.testing.assert_allclose(np.sum(way * slow.sword_normal, axis=1), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(slow.sword_normal, axis=1), 1.0)


def test_attack_variations_turn_the_strike_about_the_meeting(session):
    rows, points = augment.meetings(session)
    assert len(rows) >= 5
    d0, _, _ = closest_points(session.sword[:, 0], session.sword[:, 1],
                              session.attacker[:, 0], session.attacker[:, 1])
    assert np.all(d0[rows] < augment.CONTACT)
    varied = augment.attack_variations(session, 2, seed=1)
    assert len(varied) == 2
    for v in varied:
        v.validate()
        for key in ("joints", "sword", "sword_normal"):       # the character is untouched
            np.testing.assert_array_equal(getattr(v, key), getattr(session, key))
        np.testing.assert_allclose(np.linalg.norm(v.attacker[:, 1] - v.attacker[:, 0], axis=1),
                                   np.linalg.norm(session.attacker[:, 1] - session.attacker[:, 0],
                                                  axis=1))
        d, _, _ = closest_points(v.sword[:, 0], v.sword[:, 1], v.attacker[:, 0], v.attacker[:, 1])
        assert np.all(d[rows] <= d0[rows] + 1e-9)                # still meets the block
        moved = np.abs(v.attacker[rows] - session.attacker[rows]).max(axis=(1, 2))
        assert np.all(moved > 1e-4)                              # ... from elsewhere
        cuts = (rows[:-1] + rows[1:]) // 2                       # windows' edges: unmoved
        np.testing.assert_allclose(v.attacker[cuts], session.attacker[cuts], atol=1e-12)
    a, b = (take_features(t)[2] for t in (session, varied[0]))
    assert np.any(np.abs(np.angle(np.exp(1j * (a - b)))) > np.radians(1.0))


def test_a_variation_without_slide_is_a_rotation_about_the_meeting(session):
    rows, points = augment.meetings(session)
    v = augment.attack_variations(session, 1, seed=2, slide=0.0)[0]
    for r, p in zip(rows, points):            # distances to the pivot are kept
        np.testing.assert_allclose(np.linalg.norm(v.attacker[r] - p, axis=1),
                                   np.linalg.norm(session.attacker[r] - p, axis=1), atol=1e-9)
    none = augment.attack_variations(session, 1, angle=0.0, slide=0.0)[0]
    np.testing.assert_allclose(none.attacker, session.attacker, atol=1e-12)


def test_augmented_is_variations_and_speeds(session):
    extra = augment.augmented(session, variations=2)
    assert [t.source["augment"] for t in extra] == [
        "attack variation 1", "attack variation 2", "speed 0.8", "speed 1.25"]
    idle = dataclasses.replace(session, attacker=session.attacker + [0.0, 3.0, 0.0])
    assert augment.attack_variations(idle, 2) == []
