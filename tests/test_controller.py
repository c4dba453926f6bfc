"""The runtime controller on a hand-built rig, with hand-made predictors (no bpy)."""

import numpy as np
import pytest

from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.motion import features
from swordblock_addon.core.motion.skeleton import quaternion_to_matrix
from swordblock_addon.core.motion.take import Take
from swordblock_addon.core.runtime.controller import Controller

# joint: (name, parent, offset in the parent's frame)
RIG = (("hips", -1, (0.0, 0.0, 1.0)), ("l_thigh", 0, (-0.1, 0.0, 0.0)),
       ("l_foot", 1, (0.0, 0.0, -0.9)), ("r_thigh", 0, (0.1, 0.0, 0.0)),
       ("r_foot", 3, (0.0, 0.0, -0.9)), ("chest", 0, (0.0, 0.0, 0.3)),
       ("arm", 5, (0.2, 0.0, 0.2)), ("hand", 6, (0.3, 0.0, 0.0)))
ROLES = {"left_foot": 2, "right_foot": 4, "left_hip": 1, "right_hip": 3, "centre": 5, "hand": 7}
GRIP = np.array([0.05, 0.02, 0.0])       # hilt in the hand's frame
BLADE = np.array([0.0, 0.0, 1.0])        # blade direction in the hand's frame
FLAT = np.array([1.0, 0.0, 0.0])         # blade normal in the hand's frame
LENGTH = 0.9


def rig_take(T=40, seed=0):
    """A rigid take: hips and legs still (so the root frame is fixed), chest, arm and hand
    turning smoothly, a sword rigid in the hand and an attacker sword sweeping."""
    rng = np.random.default_rng(seed)
    J = len(RIG)
    t = np.arange(T)[:, None]
    local = np.tile(np.eye(4), (T, J, 1, 1))
    for j, (_, _, off) in enumerate(RIG):
        local[:, j, :3, 3] = off
    for j in (5, 6, 7):
        w = rng.normal(size=4) * 0.3
        q = np.concatenate([np.ones((T, 1)), np.sin(0.1 * t * (1 + j) + w[1:]) * w[1:]], axis=1)
        local[:, j, :3, :3] = quaternion_to_matrix(q)
    world = np.empty_like(local)
    for j, (_, p, _) in enumerate(RIG):
        world[:, j] = local[:, j] if p < 0 else world[:, p] @ local[:, j]
    hand = world[:, 7]
    hilt = (hand @ np.append(GRIP, 1.0))[:, :3]
    blade = hand[:, :3, :3] @ BLADE
    sword = np.stack([hilt, hilt + LENGTH * blade], axis=1)
    phase = 0.15 * t[:, 0]
    att_hilt = np.stack([0.2 * np.cos(phase), 1.2 + 0 * phase, 1.3 + 0.2 * np.sin(phase)], 1)
    att_tip = att_hilt + np.stack([-0.8 + 0 * phase, -0.3 * np.ones(T), 0.4 * np.cos(phase)], 1)
    rest = np.tile(np.eye(4), (J, 1, 1))
    for j, (_, p, off) in enumerate(RIG):
        rest[j, :3, 3] = off if p < 0 else rest[p, :3, 3] + off
    return Take(
        name="rig", fps=30.0, joint_names=tuple(n for n, _, _ in RIG),
        parents=np.array([p for _, p, _ in RIG]), rest=rest, lengths=np.full(J, 0.1),
        roles=dict(ROLES), joints=world, armature=np.tile(np.eye(4), (T, 1, 1)), sword=sword,
        sword_normal=hand[:, :3, :3] @ FLAT, attacker=np.stack([att_hilt, att_tip], axis=1),
        frames=np.arange(T, dtype=float)).validate()


class Oracle:
    """Looks the input up among a take's training rows and answers that row's target."""

    def __init__(self, take):
        self.layout = features.Layout.for_take(take)
        self.X, self.Y, self.direction, self.thrust, self.rows = features.take_features(take)
        self.errors = []

    def predict(self, x, direction, thrust):
        i = int(np.argmin(np.abs(self.X - x).max(axis=1)))
        self.errors.append((np.abs(self.X[i] - x[0]).max(), abs(self.direction[i] - direction[0]),
                            abs(self.thrust[i] - thrust[0])))
        return self.Y[i][None]


class Constant:
    """Always predicts the same output vector."""

    def __init__(self, layout, y):
        self.layout, self.y = layout, np.asarray(y, dtype=np.float32)

    def predict(self, x, direction, thrust):
        return np.tile(self.y, (len(x), 1))


def test_oracle_rollout_reproduces_the_take():
    take = rig_take()
    oracle = Oracle(take)
    ctl = Controller.from_take(oracle, take, 6)
    out = ctl.run(take.attacker[6:30])
    # every input the controller built equals the training features of the same row
    assert max(e for e, _, _ in oracle.errors) < 1e-5
    assert max(d for _, d, _ in oracle.errors) < 1e-5
    assert max(s for _, _, s in oracle.errors) < 1e-5
    np.testing.assert_allclose(out["joints"], take.joints[7:31], atol=1e-5)
    np.testing.assert_allclose(out["sword"], take.sword[7:31], atol=1e-5)
    np.testing.assert_allclose(out["sword_normal"], take.sword_normal[7:31], atol=1e-5)
    assert not out["held"].any() and ctl.held_count == 0


def _target(take, row):
    """Output vector that predicts row ``row`` of the take in the frame of the fixed root."""
    _, Y, _, _, rows = features.take_features(take)
    return Y[list(rows).index(row - 1)]


def test_constant_pose_is_rebuilt_rigidly():
    take = rig_take()
    layout = features.Layout.for_take(take)
    y = _target(take, 20).copy()
    J = layout.num_joints
    # distort the predicted axes (not unit, not orthogonal) and non-root positions
    rot = layout.group("outputs", "joint_rot")
    y[rot] = y[rot] * 1.7 + 0.05
    pos = layout.group("outputs", "joint_pos")
    y[pos.start] += 0.1                         # root: 10 cm to the character's right
    y[pos.start + 3:pos.stop] += 0.3
    ctl = Controller.from_take(Constant(layout, y), take, 6)
    res = ctl.step(*take.attacker[6])
    R = res.joints[:, :3, :3]
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.tile(np.eye(3), (J, 1, 1)), atol=1e-9)
    # the root takes the predicted position; every bone keeps its length
    np.testing.assert_allclose(res.joints[0, :3, 3], take.joints[20, 0, :3, 3] + [0.1, 0, 0],
                               atol=1e-6)
    for j, (_, p, off) in enumerate(RIG):
        if p >= 0:
            assert np.linalg.norm(res.joints[j, :3, 3] - res.joints[p, :3, 3]) == \
                pytest.approx(np.linalg.norm(off), abs=1e-9)
    # the hilt sits in the grip, the blade keeps its length
    hand = res.joints[7]
    np.testing.assert_allclose(res.sword[0], (hand @ np.append(GRIP, 1))[:3], atol=1e-9)
    assert np.linalg.norm(res.sword[1] - res.sword[0]) == pytest.approx(LENGTH, abs=1e-9)
    assert abs(res.sword_normal @ (res.sword[1] - res.sword[0])) < 1e-9
    assert not res.held


def test_rigid_sword_follows_the_hand():
    take = rig_take()
    layout = features.Layout.for_take(take)
    y = _target(take, 25).copy()
    y[layout.group("outputs", "sword_dir")] = (1.0, 0.0, 0.0)      # ignored when rigid
    ctl = Controller.from_take(Constant(layout, y), take, 6, rigid_sword=True)
    res = ctl.step(*take.attacker[6])
    np.testing.assert_allclose(res.sword, take.sword[25], atol=1e-5)
    np.testing.assert_allclose(res.sword_normal, take.sword_normal[25], atol=1e-5)


def test_nan_is_caught_and_the_pose_held():
    take = rig_take()
    layout = features.Layout.for_take(take)
    good = Controller.from_take(Constant(layout, _target(take, 8)), take, 6)
    first = good.step(*take.attacker[6])
    ctl = Controller.from_take(Constant(layout, np.full(layout.out_dim, np.nan)), take, 6)
    res = ctl.step(*take.attacker[6])
    assert res.held and "NaN" in res.message and ctl.held_count == 1
    np.testing.assert_array_equal(res.joints, take.joints[6])
    np.testing.assert_array_equal(res.sword, take.sword[6])
    # the held controller keeps going with the same pose
    ctl.model = good.model
    nxt = ctl.step(*take.attacker[7])
    assert not nxt.held and np.all(np.isfinite(nxt.joints))
    assert first.frame == 1 and nxt.frame == 2


def test_exploding_pose_is_refused():
    take = rig_take()
    layout = features.Layout.for_take(take)
    y = _target(take, 8).copy()
    y[layout.group("outputs", "joint_pos")][:3] += 50.0     # the root flies 50 m
    ctl = Controller.from_take(Constant(layout, y), take, 6)
    res = ctl.step(*take.attacker[6])
    assert res.held and "exploding" in res.message and "m/frame" in res.message
    np.testing.assert_array_equal(res.joints, take.joints[6])


def test_features_far_outside_training_are_refused():
    take = rig_take()
    oracle = Oracle(take)
    oracle.x_mean = oracle.X.mean(axis=0)
    oracle.x_std = oracle.X.std(axis=0) + 1e-3
    ctl = Controller.from_take(oracle, take, 6, max_feature_z=60.0)
    far = take.attacker[6] + np.array([500.0, 0.0, 0.0])
    res = ctl.step(*far)
    assert res.held and "standard deviations" in res.message and not oracle.errors


def test_wrong_joint_count_is_refused():
    take = rig_take()
    layout = features.Layout.for_take(take)
    with pytest.raises(SwordBlockError, match="8 joints"):
        Controller(Constant(layout, np.zeros(layout.out_dim)), take.joints[6, :5],
                   np.eye(4), take.sword[6], take.sword_normal[6])


class RowWise:
    """The Oracle answering each row of a batch on its own; counts the batches."""

    def __init__(self, take):
        self.oracle = Oracle(take)
        self.layout = self.oracle.layout
        self.x_mean = self.oracle.X.mean(0)
        self.x_std = self.oracle.X.std(0) + 1e-6
        self.batches = []

    def predict(self, x, direction, thrust):
        self.batches.append(len(x))
        return np.concatenate([self.oracle.predict(x[i:i + 1], direction[i:i + 1],
                                                   thrust[i:i + 1])
                               for i in range(len(x))])


def test_controllers_stepped_together_equal_each_stepped_alone():
    from swordblock_addon.core.runtime.controller import step_together
    take = rig_take()
    rows = (6, 9, 14)
    model = RowWise(take)
    together = [Controller.from_take(model, take, r) for r in rows]
    # a controller whose every input is refused (outside 1e-9 stds) holds, and gives no input
    refused = Controller.from_take(model, take, 6, max_feature_z=1e-9)
    alone = [Controller.from_take(Oracle(take), take, r) for r in rows]
    for k in range(10):
        out = step_together(model, together + [refused],
                            [take.attacker[r + k] for r in rows] + [take.attacker[6 + k]])
        for (res, x, theta, thrust), ctl, r in zip(out, alone, rows):
            want = ctl.step(*take.attacker[r + k])
            np.testing.assert_array_equal(res.joints, want.joints)
            np.testing.assert_array_equal(res.sword, want.sword)
            assert not res.held and x.shape == (model.layout.in_dim,) and 0 <= theta < 2 * np.pi
            assert 0 <= thrust <= 1
        res, x, _, _ = out[-1]
        assert res.held and x is None and "standard deviations" in res.message
    assert model.batches == [3] * 10                       # one batch a frame, refused left out


def test_world_poses_of_many_results_equal_each_result_and_the_take():
    from swordblock_addon.core.runtime.controller import world_joints, world_swords
    take = rig_take()
    ctl = Controller.from_take(Oracle(take), take, 6)
    results = [ctl.current()] + [ctl.step(*take.attacker[6 + k]) for k in range(8)]
    joints, (sword, normal) = world_joints(results), world_swords(results)
    # the start pose exactly as given; then the replayed take, as each result gives it
    np.testing.assert_array_equal(joints[0], take.joints[6])
    np.testing.assert_array_equal(sword[0], take.sword[6])
    for i, r in enumerate(results):
        np.testing.assert_allclose(joints[i], r.joints, atol=1e-12)
        np.testing.assert_allclose(sword[i], r.sword, atol=1e-12)
        np.testing.assert_allclose(normal[i], r.sword_normal, atol=1e-12)
    np.testing.assert_allclose(joints, take.joints[6:15], atol=1e-5)
    np.testing.assert_allclose(sword, take.sword[6:15], atol=1e-5)
    np.testing.assert_allclose(normal, take.sword_normal[6:15], atol=1e-5)
    # the blade's frame: the normal, the blade and their cross product, orthonormal
    for r in results:
        f = r.root[:3, :3] @ r.sword_frame
        np.testing.assert_allclose(f.T @ f, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(f[:, 1] * np.linalg.norm(r.sword[1] - r.sword[0]),
                                   r.sword[1] - r.sword[0], atol=1e-12)
    # no steps: empty stacks of the right shapes
    empty = Controller.from_take(Oracle(take), take, 6).run(np.zeros((0, 2, 3)))
    assert empty["joints"].shape == (0, len(RIG), 4, 4) and empty["sword"].shape == (0, 2, 3)
    assert empty["sword_normal"].shape == (0, 3) and empty["held"].shape == (0,)
