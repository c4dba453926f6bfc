"""Feature maths against hand-worked cases, and the layout snapshot (core only, no bpy)."""

import json
import pathlib

import numpy as np
import pytest

from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.motion import features as ft
from swordblock_addon.core.motion import skeleton as sk
from swordblock_addon.core.motion.take import Take

SNAPSHOT = pathlib.Path(__file__).parent / "__snapshots__" / "layout.json"

# A plausible 24-joint humanoid: (name, parent, head in armature space at rest), metres.
RIG24 = (
    ("Hips", None, (0.0, 0.0, 1.0)),
    ("Spine", "Hips", (0.0, 0.0, 1.1)),
    ("Spine1", "Spine", (0.0, 0.0, 1.2)),
    ("Spine2", "Spine1", (0.0, 0.0, 1.3)),
    ("Neck", "Spine2", (0.0, 0.0, 1.5)),
    ("Neck1", "Neck", (0.0, 0.0, 1.55)),
    ("Head", "Neck1", (0.0, 0.0, 1.6)),
    ("HeadTop", "Head", (0.0, 0.0, 1.8)),
    ("LeftShoulder", "Spine2", (-0.05, 0.0, 1.45)),
    ("LeftArm", "LeftShoulder", (-0.2, 0.0, 1.45)),
    ("LeftForeArm", "LeftArm", (-0.45, 0.0, 1.45)),
    ("LeftHand", "LeftForeArm", (-0.7, 0.0, 1.45)),
    ("RightShoulder", "Spine2", (0.05, 0.0, 1.45)),
    ("RightArm", "RightShoulder", (0.2, 0.0, 1.45)),
    ("RightForeArm", "RightArm", (0.45, 0.0, 1.45)),
    ("RightHand", "RightForeArm", (0.7, 0.0, 1.45)),
    ("LeftUpLeg", "Hips", (-0.1, 0.0, 0.95)),
    ("LeftLeg", "LeftUpLeg", (-0.1, 0.0, 0.5)),
    ("LeftFoot", "LeftLeg", (-0.1, 0.0, 0.1)),
    ("LeftToeBase", "LeftFoot", (-0.1, -0.12, 0.02)),
    ("RightUpLeg", "Hips", (0.1, 0.0, 0.95)),
    ("RightLeg", "RightUpLeg", (0.1, 0.0, 0.5)),
    ("RightFoot", "RightLeg", (0.1, 0.0, 0.1)),
    ("RightToeBase", "RightFoot", (0.1, -0.12, 0.02)),
)


def _rig(spec):
    names = tuple(n for n, _, _ in spec)
    parents = np.array([-1 if p is None else names.index(p) for _, p, _ in spec])
    heads = np.array([h for _, _, h in spec], dtype=np.float64)
    children = {j: [k for k in range(len(names)) if parents[k] == j] for j in range(len(names))}
    rest = np.tile(np.eye(4), (len(names), 1, 1))
    lengths = np.empty(len(names))
    for j in range(len(names)):
        tail = heads[children[j][0]] if children[j] else heads[j] + [0.0, 0.0, 0.1]
        axis = tail - heads[j]
        lengths[j] = np.linalg.norm(axis)
        hint = [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 * lengths[j] else [0.0, 0.0, 1.0]
        rest[j, :3, :3] = sk.orthonormal_frame(hint, axis)
        rest[j, :3, 3] = heads[j]
    return names, parents, rest, lengths


def _roles(names):
    return {"left_foot": names.index("LeftFoot"), "right_foot": names.index("RightFoot"),
            "left_hip": names.index("LeftUpLeg"), "right_hip": names.index("RightUpLeg"),
            "centre": names.index("Spine2"), "hand": names.index("RightHand")}


def make_take(T=40, seed=0, name="synthetic", scale=1.5, yaw=0.7, fps=30.0):
    """A 24-joint take: FK of random smooth bone rotations under a scaled, turned armature,
    a sword in the right hand and an attacker tip circling in front of the character."""
    names, parents, rest, lengths = _rig(RIG24)
    J = len(names)
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None] / fps
    freq, phase = rng.uniform(0.5, 2.0, (1, J, 3)), rng.uniform(0, 6.3, (1, J, 3))
    angles = 0.3 * np.sin(2 * np.pi * freq * t[..., None] + phase)          # (T, J, 3)
    theta = np.linalg.norm(angles, axis=-1, keepdims=True)       # rotation vectors
    q = np.concatenate([np.cos(theta / 2), np.sin(theta / 2) * angles / np.maximum(theta, 1e-12)], -1)
    basis = np.tile(np.eye(4), (T, J, 1, 1))
    basis[..., :3, :3] = sk.quaternion_to_matrix(q)
    basis[:, 0, :3, 3] = 0.05 * np.sin(t * 3.0)
    pose = sk.forward_kinematics(rest, parents, basis)
    arm = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    arm[:3, :3] = scale * np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    arm[:3, 3] = [0.4, -1.2, 0.1]
    armature = np.tile(arm, (T, 1, 1))
    joints = armature[:, None] @ pose
    hand = names.index("RightHand")
    hilt = joints[:, hand, :3, 3]
    blade_dir = joints[:, hand, :3, 1] / np.linalg.norm(joints[:, hand, :3, 1], axis=-1, keepdims=True)
    sword = np.stack([hilt, hilt + 0.9 * blade_dir], axis=1)
    normal = joints[:, hand, :3, 0] / np.linalg.norm(joints[:, hand, :3, 0], axis=-1, keepdims=True)
    ang = 2 * np.pi * 0.5 * t[:, 0]
    fwd, right = arm[:3, 1] / scale, arm[:3, 0] / scale
    centre = arm[:3, 3] + 1.3 * scale * np.array([0, 0, 1.0])
    circle = np.cos(ang)[:, None] * right + np.sin(ang)[:, None] * [0, 0, 1]
    a_tip = (centre + 0.8 * fwd)[None] + 0.6 * circle
    attacker = np.stack([a_tip + 1.0 * fwd, a_tip], axis=1)
    return Take(name=name, fps=fps, joint_names=names, parents=parents, rest=rest,
                lengths=lengths, roles=_roles(names), joints=joints, armature=armature,
                sword=sword, sword_normal=normal, attacker=attacker,
                frames=np.arange(T, dtype=np.float64) * 2 + 1,
                source={"file": f"{name}.bvh", "blender_version": "5.0.1"}).validate()


# --- closest points -------------------------------------------------------------------------

def _seg_check(p0, p1, q0, q1, dist, cp=None, cq=None):
    d, c_p, c_q = ft.closest_points(p0, p1, q0, q1)
    assert d == pytest.approx(dist, abs=1e-12)
    if cp is not None:
        np.testing.assert_allclose(c_p, cp, atol=1e-12)
    if cq is not None:
        np.testing.assert_allclose(c_q, cq, atol=1e-12)
    return c_p, c_q


def test_closest_points_general_skew():
    # p along x at z=0 from (-1,0,0) to (3,0,0); q along y at x=1, z=2: nearest (1,0,0)-(1,0,2)
    _seg_check([-1, 0, 0], [3, 0, 0], [1, -1, 2], [1, 4, 2], 2.0, [1, 0, 0], [1, 0, 2])


def test_closest_points_clamped_to_end():
    # q's line passes x=5, beyond p's end at x=3: nearest p point is the end (3,0,0)
    _seg_check([-1, 0, 0], [3, 0, 0], [5, -1, 1], [5, 1, 1], np.sqrt(4 + 1), [3, 0, 0], [5, 0, 1])


def test_closest_points_crossing():
    _seg_check([-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], 0.0, [0, 0, 0], [0, 0, 0])


def test_closest_points_parallel_overlapping():
    # two parallel segments 0.5 apart overlapping on x in [1, 2]: any pair across the overlap
    c_p, c_q = _seg_check([0, 0, 0], [2, 0, 0], [1, 0.5, 0], [3, 0.5, 0], 0.5)
    assert 1 - 1e-12 <= c_p[0] <= 2 + 1e-12 and c_p[1] == 0
    np.testing.assert_allclose(c_q - c_p, [0, 0.5, 0], atol=1e-12)


def test_closest_points_parallel_disjoint_and_antiparallel():
    # collinear gap of 1 between x=2 and x=3
    _seg_check([0, 0, 0], [2, 0, 0], [3, 0, 0], [5, 0, 0], 1.0, [2, 0, 0], [3, 0, 0])
    # antiparallel, offset: q runs backwards from x=6 to x=4, z=1; nearest ends (2,0,0)-(4,0,1)
    _seg_check([0, 0, 0], [2, 0, 0], [6, 0, 1], [4, 0, 1], np.sqrt(5), [2, 0, 0], [4, 0, 1])


def test_closest_points_degenerate():
    # point vs segment: projection inside, then beyond the end
    _seg_check([1, 1, 0], [1, 1, 0], [0, 0, 0], [2, 0, 0], 1.0, [1, 1, 0], [1, 0, 0])
    _seg_check([0, 0, 0], [2, 0, 0], [3, 1, 0], [3, 1, 0], np.sqrt(2), [2, 0, 0], [3, 1, 0])
    # point vs point
    _seg_check([1, 2, 3], [1, 2, 3], [1, 2, 5], [1, 2, 5], 2.0, [1, 2, 3], [1, 2, 5])


def test_closest_points_batched_matches_single_and_brute_force():
    rng = np.random.default_rng(5)
    p0, p1, q0, q1 = rng.normal(size=(4, 40, 3))
    # the last ten pairs nearly parallel (a 1e-7 radian tilt) and offset along their length
    q0[30:] = p0[30:] + rng.normal(size=(10, 3)) * 0.3
    q1[30:] = q0[30:] + (p1[30:] - p0[30:]) * rng.uniform(0.5, 2, (10, 1)) + 1e-7
    d, c_p, c_q = ft.closest_points(p0, p1, q0, q1)
    s = np.linspace(0, 1, 401)[:, None]
    for i in range(40):
        a = p0[i] + s * (p1[i] - p0[i])
        b = q0[i] + s * (q1[i] - q0[i])
        brute = np.min(np.linalg.norm(a[:, None] - b[None], axis=-1))
        assert d[i] <= brute + 1e-6 and d[i] == pytest.approx(brute, abs=5e-3)  # 1e-6: tilt 1e-7
        one = ft.closest_points(p0[i], p1[i], q0[i], q1[i])
        assert one[0] == pytest.approx(d[i], abs=1e-15)
    # swapping the segments swaps the points
    back = ft.closest_points(q0, q1, p0, p1)
    np.testing.assert_allclose(back[0], d, atol=1e-12)
    # the points lie on their segments and their gap is the distance
    np.testing.assert_allclose(np.linalg.norm(c_p - c_q, axis=-1), d, atol=1e-12)
    for c, x0, x1 in ((c_p, p0, p1), (c_q, q0, q1)):
        u = np.sum((c - x0) * (x1 - x0), -1) / np.sum((x1 - x0) ** 2, -1)
        assert np.all((u > -1e-12) & (u < 1 + 1e-12))
        np.testing.assert_allclose(x0 + u[:, None] * (x1 - x0), c, atol=1e-12)


# --- angles ---------------------------------------------------------------------------------

def test_yaw_pitch_at_known_positions():
    yaw, pitch = ft.yaw_pitch([[0, 2, 0], [3, 0, 0], [-1, 0, 0], [0, 0, 4], [1, 1, np.sqrt(2)]])
    np.testing.assert_allclose(yaw[:3], [0, np.pi / 2, -np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(pitch, [0, 0, 0, np.pi / 2, np.pi / 4], atol=1e-12)
    assert yaw[4] == pytest.approx(np.pi / 4)


def test_strike_direction():
    theta = ft.strike_direction([[1, 0, 0], [0, 0.3, 2], [-1, 5, 0], [0, 0, -1], [1, 0, -1e-300]])
    np.testing.assert_allclose(theta[:4], [0, np.pi / 2, np.pi, 1.5 * np.pi], atol=1e-12)
    assert 0 <= theta[4] < 2 * np.pi


def test_strike_thrust_by_hand():
    # centre at (0, 0, 1); tips 0.8 in front of it. A blade pointing straight at the centre:
    # cos 1 -> thrust 1. Across it: cos 0 -> 0. Pointing away: 0. At 41.41 degrees
    # (cos 0.75): (0.75 - 0.5) / 0.5 = 0.5. At 60 degrees (cos 0.5, the floor): 0.
    centre = np.array([0.0, 0.0, 1.0])
    tip = np.array([0.0, 0.8, 1.0])
    at = np.array([0.0, -1.0, 0.0])                      # from the tip towards the centre
    side = np.array([1.0, 0.0, 0.0])

    def blade(cos):                                      # a blade at angle acos(cos) to it
        return cos * at + np.sqrt(1 - cos * cos) * side

    hilts = np.array([tip - 0.9 * blade(c) for c in (1.0, 0.0, -1.0, 0.75, 0.5)])
    thrust = ft.strike_thrust(hilts, np.broadcast_to(tip, hilts.shape), centre)
    assert thrust.dtype == np.float32
    np.testing.assert_allclose(thrust, [1, 0, 0, 0.5, 0], atol=1e-6)
    # off the axis: a tip to the side whose blade points at the centre is a full thrust
    # wherever it is; turned a right angle about the vertical, a cut
    tip2 = np.array([0.6, 0.8, 1.0])
    towards = (centre - tip2) / np.linalg.norm(centre - tip2)
    across = np.array([-towards[1], towards[0], 0.0])
    assert ft.strike_thrust(tip2 - 0.9 * towards, tip2, centre) == pytest.approx(1.0)
    assert ft.strike_thrust(tip2 - 0.9 * across, tip2, centre) == pytest.approx(0.0)
    # the blade's length and where it is along the line do not matter; only its direction
    assert ft.strike_thrust(tip - 0.1 * at, tip, centre) == pytest.approx(1.0)


# --- root frame -------------------------------------------------------------------------------

def _feet_and_hips(turn, shift):
    """Feet at (-0.1,0,0),(0.1,0,0), hips at x=-+0.1, z=0.9, turned about z and shifted."""
    c, s = np.cos(turn), np.sin(turn)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    pts = np.array([[-0.1, 0, 0], [0.1, 0, 0], [-0.1, 0.05, 0.9], [0.1, -0.05, 0.95]])
    return pts @ rot.T + shift


def test_root_frame_identity_and_turned_90_degrees():
    m = ft.root_frame(*_feet_and_hips(0.0, [0, 0, 0]))
    x = np.array([0.2, -0.1, 0]) / np.hypot(0.2, 0.1)
    np.testing.assert_allclose(m[:3, 0], x, atol=1e-12)
    np.testing.assert_allclose(m[:3, 2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(m[:3, 1], np.cross([0, 0, 1], x), atol=1e-12)
    m = ft.root_frame(*_feet_and_hips(np.pi / 2, [3.0, -2.0, 0.5]))
    # turned 90 degrees about z: the character's right (old x) is world y, forward is -x
    np.testing.assert_allclose(m[:3, 0], [0.1, 0.2, 0] / np.hypot(0.2, 0.1), atol=1e-12)
    np.testing.assert_allclose(m[:3, 1], [-0.2, 0.1, 0] / np.hypot(0.2, 0.1), atol=1e-12)
    np.testing.assert_allclose(m[:3, 3], [3.0, -2.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(m[3], [0, 0, 0, 1])


def test_root_frame_straight_hips_exact_axes():
    c = ft.root_frame(*(np.array([[0, -0.1, 0], [0, 0.1, 0], [0, -0.1, 1], [0, 0.1, 1.2]]) + [1, 1, 0]))
    # left to right along world +y: x = y_world, forward y = z cross x = -x_world
    np.testing.assert_allclose(c[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(c[:3, 3], [1, 1, 0], atol=1e-12)
    p = ft.to_root(c, [[1, 1, 0], [1, 2, 0], [0, 1, 3]])
    np.testing.assert_allclose(p, [[0, 0, 0], [1, 0, 0], [0, 1, 3]], atol=1e-12)
    np.testing.assert_allclose(ft.to_root_dirs(c, [[0, 1, 0]]), [[1, 0, 0]], atol=1e-12)


# --- tiny hand-made take ----------------------------------------------------------------------

def _tiny_take(T=10):
    """Three joints: 0 left foot, 1 right foot (also the hips), 2 body (centre and hand).
    The character is turned 90 degrees (right = world +y, forward = world -x) and walks
    forward 0.1 per frame. Every joint's X axis is world +y and its Y axis world +z, both
    scaled by 2 (an armature scale of 2)."""
    step = np.array([-0.1, 0.0, 0.0])
    base = np.array([[5.0, -0.15, 0.0], [5.0, 0.15, 0.0], [5.0, 0.0, 1.2]])
    heads = base[None] + np.arange(T)[:, None, None] * step
    joints = np.tile(np.eye(4), (T, 3, 1, 1))
    joints[..., :3, 0] = [0, 2, 0]
    joints[..., :3, 1] = [0, 0, 2]
    joints[..., :3, 2] = [2, 0, 0]
    joints[..., :3, 3] = heads
    hilt = heads[:, 2] + [0, 0.3, 0]
    sword = np.stack([hilt, hilt + [-0.5, 0, 0.5]], axis=1)
    # attacker: hilt 1 m ahead of the body, tip 0.4 m to the character's right of the body
    a_tip = heads[:, 2] + [0, 0.4, 0]
    attacker = np.stack([heads[:, 2] + [-1.0, 0.4, 0], a_tip], axis=1)
    return Take(name="tiny", fps=30.0, joint_names=("LFoot", "RFoot", "Body"),
                parents=np.array([-1, -1, -1]), rest=np.tile(np.eye(4), (3, 1, 1)),
                lengths=np.full(3, 0.1),
                roles={"left_foot": 0, "right_foot": 1, "left_hip": 0, "right_hip": 1,
                       "centre": 2, "hand": 2},
                joints=joints, armature=np.tile(np.eye(4) * [2, 2, 2, 1], (T, 1, 1)),
                sword=sword, sword_normal=np.tile([0.0, 0.0, 3.0], (T, 1)), attacker=attacker,
                frames=np.arange(T, dtype=np.float64)).validate()


def test_tiny_take_features_by_hand():
    take = _tiny_take(10)
    X, Y, direction, thrust, rows = ft.take_features(take)
    layout = ft.Layout.for_take(take)
    assert X.shape == (3, 12 * 3 + 27) and Y.shape == (3, 12 * 3 + 9)
    np.testing.assert_array_equal(rows, [6, 7, 8])
    def g(kind, name, r=0):
        return (X if kind == "inputs" else Y)[r, layout.group(kind, name)]

    # root: origin between the feet, right = world +y, forward = world -x; in root coords a
    # world point (wx, wy, wz) relative to the origin is (wy, -wx, wz)
    np.testing.assert_allclose(g("inputs", "joint_pos"), [-0.15, 0, 0, 0.15, 0, 0, 0, 0, 1.2], atol=1e-6)
    # walking forward 0.1 per frame
    np.testing.assert_allclose(g("inputs", "joint_vel"), [0, 0.1, 0] * 3, atol=1e-6)
    # X axis world +y = root +x; Y axis world +z = root +z (unit after the scale of 2)
    np.testing.assert_allclose(g("inputs", "joint_rot"), [1, 0, 0, 0, 0, 1] * 3, atol=1e-6)
    # sword tip (body + (0, 0.3, 0) + (-0.5, 0, 0.5)) in root: (0.3, 0.5, 1.7); 3 and 6 rows
    # back it was 0.3 and 0.6 behind
    np.testing.assert_allclose(g("inputs", "sword_tips"), [0.3, 0.5, 1.7, 0.3, 0.2, 1.7, 0.3, -0.1, 1.7],
                               atol=1e-6)
    np.testing.assert_allclose(g("inputs", "attacker_tips"), [0.4, 0, 1.2, 0.4, -0.3, 1.2, 0.4, -0.6, 1.2],
                               atol=1e-6)
    # blades in root: char (0.3, 0, 1.2)-(0.3, 0.5, 1.7) in the plane x=0.3, attacker
    # (0.4, 1, 1.2)-(0.4, 0, 1.2) in the plane x=0.4. Seen along x they touch only at
    # (y, z) = (0, 1.2): the char hilt and the attacker tip, 0.1 apart
    gap = g("inputs", "sword_gap")
    np.testing.assert_allclose(gap, [0.1, 0.3, 0, 1.2, 0.4, 0, 1.2], atol=1e-6)
    # attacker tip relative to centre: (0.4, 0, 0): yaw pi/2, pitch 0, direction 0
    np.testing.assert_allclose(g("inputs", "yaw_pitch"), [np.pi / 2, 0], atol=1e-6)
    np.testing.assert_allclose(direction, 0, atol=1e-6)
    # the attacker blade points along -y, the line from its tip to the centre along -x: at
    # right angles, a cut (thrust 0)
    np.testing.assert_allclose(thrust, 0, atol=1e-6)
    # outputs: frame t+1 in root(t): one step forward
    np.testing.assert_allclose(g("outputs", "joint_pos"), [-0.15, 0.1, 0, 0.15, 0.1, 0, 0, 0.1, 1.2],
                               atol=1e-6)
    np.testing.assert_allclose(g("outputs", "joint_vel"), [0, 0.1, 0] * 3, atol=1e-6)
    np.testing.assert_allclose(g("outputs", "joint_rot"), [1, 0, 0, 0, 0, 1] * 3, atol=1e-6)
    np.testing.assert_allclose(g("outputs", "sword_tip"), [0.3, 0.6, 1.7], atol=1e-6)
    np.testing.assert_allclose(g("outputs", "sword_dir"), [0, 1 / np.sqrt(2), 1 / np.sqrt(2)], atol=1e-6)
    np.testing.assert_allclose(g("outputs", "sword_normal"), [0, 0, 1], atol=1e-6)
    out = ft.decode_output(layout, Y)
    np.testing.assert_allclose(out["pos"][0, 2], [0, 0.1, 1.2], atol=1e-6)
    np.testing.assert_allclose(out["y_axis"][1], [[0, 0, 1]] * 3, atol=1e-6)
    assert out["sword_tip"].shape == (3, 3)


def test_velocity_uses_root_of_t_for_both_positions():
    """A character spinning in place: p(t-1) must be moved with root(t), not root(t-1)."""
    take = _tiny_take(10)
    ang = 0.2 * np.arange(take.num_frames)
    spin = np.tile(np.eye(4), (take.num_frames, 1, 1))
    spin[:, :2, :2] = np.stack([np.cos(ang), -np.sin(ang), np.sin(ang), np.cos(ang)], -1).reshape(-1, 2, 2)
    centre = np.array([5.0, 0.0, 0.0])
    still = take.joints[[0] * take.num_frames].copy()       # no walking
    still[..., :3, 3] -= centre
    take.joints = spin[:, None] @ still
    take.joints[..., :3, 3] += centre
    X, _, _, _, rows = ft.take_features(take)
    layout = ft.Layout.for_take(take)
    vel = X[:, layout.group("inputs", "joint_vel")].reshape(len(rows), 3, 3)
    # the body joint sits 1.2 above the root origin on the spin axis: no velocity
    np.testing.assert_allclose(vel[:, 2], 0, atol=1e-6)
    # a foot 0.15 from the axis moves 0.15 * chord(0.2); seen from root(t) the previous foot
    # was rotated back by 0.2 about z: left foot (-0.15, 0, 0) came from (-0.15 cos, +0.15 sin)
    prev_left = np.array([-0.15 * np.cos(0.2), 0.15 * np.sin(0.2), 0])
    np.testing.assert_allclose(vel[:, 0], np.tile(np.array([-0.15, 0, 0]) - prev_left, (3, 1)), atol=1e-6)


# --- the 24-joint take ------------------------------------------------------------------------

def test_shapes_and_finite_for_24_joints():
    take = make_take(40)
    X, Y, direction, thrust, rows = ft.take_features(take)
    assert X.shape == (33, 315) and Y.shape == (33, 297)   # rows 6 .. T-2
    assert X.dtype == Y.dtype == direction.dtype == thrust.dtype == np.float32
    assert np.all((thrust >= 0) & (thrust <= 1))
    np.testing.assert_array_equal(rows, np.arange(6, 39))
    assert np.all(np.isfinite(X)) and np.all(np.isfinite(Y))
    assert np.all((direction >= 0) & (direction < 2 * np.pi))
    layout = ft.Layout.for_take(take)
    assert (layout.in_dim, layout.out_dim) == (315, 297)
    # unit axes despite the armature scale of 1.5
    rot = X[:, layout.group("inputs", "joint_rot")].reshape(-1, 24, 2, 3)
    np.testing.assert_allclose(np.linalg.norm(rot, axis=-1), 1, atol=1e-6)


def test_features_do_not_depend_on_where_the_character_stands():
    a = make_take(20, yaw=0.0)
    b = make_take(20, yaw=2.0)
    move = np.eye(4)
    move[:3, 3] = [7, -3, 0.4]
    b.joints = move @ b.joints
    b.sword = b.sword + move[:3, 3]
    b.attacker = b.attacker + move[:3, 3]
    xa, ya, da, sa, _ = ft.take_features(a)
    xb, yb, db, sb, _ = ft.take_features(b)
    np.testing.assert_allclose(xa, xb, atol=2e-5)
    np.testing.assert_allclose(ya, yb, atol=2e-5)
    np.testing.assert_allclose(da, db, atol=2e-5)
    np.testing.assert_allclose(sa, sb, atol=2e-5)


def test_step_input_equals_take_features_row():
    take = make_take(30, seed=3)
    X, _, direction, thrust, rows = ft.take_features(take)
    layout = ft.Layout.for_take(take)
    root = ft.root_frames(take)
    heads = take.joints[:, :, :3, 3]
    for i in (0, 11, len(rows) - 1):
        t = rows[i]
        r = root[t]
        inv = np.linalg.inv(r)                      # a second way to go to root coordinates

        def to(p, inv=inv):
            return (np.c_[p, np.ones(len(p))] @ inv.T)[:, :3]

        axes = np.stack([take.joints[t, :, :3, 0], take.joints[t, :, :3, 1]], axis=1)
        rot_xy = (axes.reshape(-1, 3) @ inv[:3, :3].T).reshape(-1, 2, 3)
        x, theta, s = ft.step_input(
            layout, to(heads[t]), to(heads[t - 1]), rot_xy,
            to(take.sword[[t, t - 3, t - 6], 1]), to(take.attacker[[t, t - 3, t - 6], 1]),
            to(take.sword[t]), to(take.attacker[t]), to(heads[t, take.roles["centre"]][None])[0])
        assert x.shape == (315,) and x.dtype == np.float32
        np.testing.assert_allclose(x, X[i], atol=1e-5)
        assert theta == pytest.approx(float(direction[i]), abs=1e-5)
        assert s == pytest.approx(float(thrust[i]), abs=1e-5)
    with pytest.raises(ValueError):
        ft.step_input(layout, np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 2, 3)), np.zeros((3, 3)),
                      np.zeros((3, 3)), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(3))


def test_outputs_against_a_row_by_row_reference():
    take = make_take(16, seed=6)
    _, Y, _, _, rows = ft.take_features(take)
    root = ft.root_frames(take)
    for i, t in enumerate(rows):
        inv = np.linalg.inv(root[t])
        m = inv[None] @ take.joints[t + 1]                       # joints at t+1 seen from root(t)
        pos = m[:, :3, 3]
        prev = (inv[None] @ take.joints[t])[:, :3, 3]
        ax = m[:, :3, :2] / np.linalg.norm(m[:, :3, :2], axis=1, keepdims=True)
        hilt, tip = (inv @ np.r_[take.sword[t + 1, 0], 1])[:3], (inv @ np.r_[take.sword[t + 1, 1], 1])[:3]
        normal = inv[:3, :3] @ take.sword_normal[t + 1]
        expect = np.concatenate([pos.ravel(), (pos - prev).ravel(), np.swapaxes(ax, 1, 2).ravel(), tip,
                                 (tip - hilt) / np.linalg.norm(tip - hilt), normal / np.linalg.norm(normal)])
        np.testing.assert_allclose(Y[i], expect, atol=1e-5)


def test_outputs_of_row_t_are_next_rows_frame_seen_from_t():
    take = make_take(20, seed=4)
    X, Y, _, _, rows = ft.take_features(take)
    lay = ft.Layout.for_take(take)
    # when the root does not move between t and t+1 (it does here only through the hips'
    # motion), output pos of row i equals input pos of row i+1 moved by root(t)^-1 root(t+1)
    root = ft.root_frames(take)
    i = 3
    rel = np.linalg.inv(root[rows[i]]) @ root[rows[i] + 1]
    nxt = X[i + 1, lay.group("inputs", "joint_pos")].reshape(-1, 3)
    np.testing.assert_allclose(Y[i, lay.group("outputs", "joint_pos")].reshape(-1, 3),
                               nxt @ rel[:3, :3].T + rel[:3, 3], atol=1e-5)
    vel = Y[i, lay.group("outputs", "joint_vel")] - (Y[i, lay.group("outputs", "joint_pos")]
                                                     - X[i, lay.group("inputs", "joint_pos")])
    np.testing.assert_allclose(vel, 0, atol=1e-5)
    tip = Y[i, lay.group("outputs", "sword_tip")]
    next_tip = X[i + 1, lay.group("inputs", "sword_tips")][:3]
    np.testing.assert_allclose(tip, next_tip @ rel[:3, :3].T + rel[:3, 3], atol=1e-5)


def test_take_features_refuses_short_take():
    take = make_take(8)
    assert ft.take_features(take)[0].shape == (1, 315)
    with pytest.raises(SwordBlockError, match="at least 8"):
        ft.take_features(take.slice(0, 7))
    assert len(ft.example_rows(7)) == 0 and list(ft.example_rows(9)) == [6, 7]


# --- layout -----------------------------------------------------------------------------------

def _rounded(obj):
    """JSON data with floats rounded to 1e-9 (the rest matrices' last bits may vary)."""
    if isinstance(obj, dict):
        return {k: _rounded(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_rounded(v) for v in obj]
    return round(obj, 9) + 0.0 if isinstance(obj, float) else obj


def test_layout_groups_json_and_snapshot():
    layout = ft.Layout.for_take(make_take(10))
    assert layout.group("inputs", "joint_pos") == slice(0, 72)
    assert layout.group("inputs", "joint_rot") == slice(144, 288)
    assert layout.group("inputs", "sword_tips") == slice(288, 297)
    assert layout.group("inputs", "sword_gap") == slice(306, 313)
    assert layout.group("inputs", "yaw_pitch") == slice(313, 315)
    assert layout.group("outputs", "sword_normal") == slice(294, 297)
    with pytest.raises(KeyError):
        layout.group("inputs", "sword_tip")
    back = ft.Layout.from_json(layout.to_json())
    assert back == layout and back.mismatch(layout) is None and hash(back) == hash(layout)
    assert ft.Layout.from_json(json.loads(layout.to_json())) == layout
    assert _rounded(json.loads(SNAPSHOT.read_text())) == _rounded(json.loads(layout.to_json())), (
        "the feature layout changed: bump LAYOUT_VERSION if on purpose and rewrite "
        f"{SNAPSHOT} from Layout.for_take(make_take(10)).to_json()")


def test_layout_from_json_refuses_bad_text():
    text = ft.Layout.for_take(make_take(10)).to_json()
    with pytest.raises(SwordBlockError, match="not valid JSON"):
        ft.Layout.from_json(text[:50])
    with pytest.raises(SwordBlockError, match="not a SwordBlock layout"):
        ft.Layout.from_json(json.dumps({"format": "other"}))
    d = json.loads(text)
    d["version"] = ft.LAYOUT_VERSION + 1
    with pytest.raises(SwordBlockError, match="newer"):
        ft.Layout.from_json(json.dumps(d))
    d = json.loads(text)
    d["inputs"][0][2] = 70
    with pytest.raises(SwordBlockError, match="groups"):
        ft.Layout.from_json(json.dumps(d))
    d = json.loads(text)
    del d["roles"]
    with pytest.raises(SwordBlockError, match="incomplete"):
        ft.Layout.from_json(json.dumps(d))


def test_layout_mismatch_names_the_difference():
    a = make_take(10)
    lay = ft.Layout.for_take(a)
    fewer = ft.Layout.for_take(_tiny_take())
    msg = lay.mismatch(fewer, "dataset", "take 'tiny'")
    assert msg.startswith("joint names differ: dataset has 24 joints (Hips,") and "take 'tiny' has 3" in msg
    b = make_take(10, fps=60.0)
    assert "fps" in lay.mismatch(ft.Layout.for_take(b))
    c = make_take(10)
    c.joint_names = ("Pelvis",) + a.joint_names[1:]
    assert "Hips vs Pelvis" in lay.mismatch(ft.Layout.for_take(c))
    d = make_take(10)
    d.roles = dict(d.roles, centre=2)
    assert "centre (Spine2 vs Spine1)" in lay.mismatch(ft.Layout.for_take(d))
    e = make_take(10)
    e.parents = e.parents.copy()
    e.parents[7] = 5
    msg = lay.mismatch(ft.Layout.for_take(e))
    assert msg.startswith("joint parents differ") and "HeadTop" in msg
