"""The blades' contact response, the data's speed limits and whip counting, on hand-worked
cases (no bpy)."""

import types

import numpy as np
import pytest
from test_controller import Constant, _target, rig_take

from swordblock_addon.core.evaluation import metrics
from swordblock_addon.core.motion import features
from swordblock_addon.core.runtime import contact
from swordblock_addon.core.runtime.contact import Contact
from swordblock_addon.core.runtime.controller import Controller, speed_limits

FPS = 30.0
BLADE = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])     # the character's, upright at x = 0
CENTRE = np.array([0.0, 0.5, 0.5])


def _track(ys):
    """A horizontal attacker blade across x = -0.5 .. 0.5 at height 0.5, at each y."""
    ys = np.asarray(ys, dtype=np.float64)
    return np.stack([np.stack([-0.5 + 0 * ys, ys, 0.5 + 0 * ys], -1),
                     np.stack([0.5 + 0 * ys, ys, 0.5 + 0 * ys], -1)], axis=1)


def _drive(track):
    response = Contact(track, FPS, CENTRE)
    return np.array([response.at(k, BLADE, BLADE) for k in range(len(track))]), response


def test_a_crossing_blade_stops_at_the_contact_and_rebounds():
    # 10 cm a frame towards +y (3 m/s): between frames 5 (y = -0.055) and 6 (y = 0.045) it
    # crosses the upright blade; the samples at 0.1 of a frame are at y = -0.045, -0.035,
    # -0.025: the third is the first closer than 3 cm
    k = np.arange(12)
    path, response = _drive(_track(-0.555 + 0.1 * k))
    np.testing.assert_array_equal(path[:6], _track(-0.555 + 0.1 * k[:6]))
    assert response.contacts == [6]
    # frame 6 shows the touch: the contact pose moved onto the blade (half the contact
    # distance off it), the blade's height and x kept
    np.testing.assert_allclose(path[6], _track([-0.015])[0], atol=1e-12)
    # then it rebounds back the way it came (-y), by BOUNCE_M over BOUNCE_S, never nearer
    y = path[6:, 0, 1]
    assert np.all(np.diff(y[:6]) < 0)
    bounce_end = int(np.floor(6 + contact.BOUNCE_S * FPS))
    assert y[bounce_end - 6] == pytest.approx(-0.015 - contact.BOUNCE_M, abs=2e-3)
    np.testing.assert_allclose(path[6:, :, 0], _track(y)[:, :, 0])   # a straight rebound
    np.testing.assert_allclose(path[6:, :, 2], 0.5)


def test_the_response_returns_to_the_keyed_path_where_it_cleared():
    # the keyed path comes in, turns at frame 8 and goes back out: its tip is farther than
    # CLEAR from the centre and moving away from frame 15; the recovery lasts at least
    # RECOVER_S after the rebound, so from frame round(30 * (0.2 + 0.18 + 0.35)) = 22 the
    # keyed path holds again
    k = np.arange(40)
    ys = np.where(k <= 8, -0.555 + 0.1 * k, 0.245 - 0.1 * (k - 8))
    keyed = _track(ys)
    path, response = _drive(keyed)
    assert response.contacts == [6]
    np.testing.assert_array_equal(path[22:], keyed[22:])
    assert np.all(path[6:22, 0, 1] < -0.01)        # never back through the blade
    length = np.linalg.norm(path[:, 1] - path[:, 0], axis=1)
    np.testing.assert_allclose(length, 1.0)
    steps = np.linalg.norm(np.diff(path[:, 0], axis=0), axis=1)
    assert steps.max() < 0.2                       # a recovery, not a jump (keys: 0.1)


def test_a_path_that_misses_the_blade_is_kept():
    keyed = _track(-0.555 + 0.1 * np.arange(12))
    keyed[:, :, 2] += 2.0                         # 1.5 m above the blade's top
    path, response = _drive(keyed)
    np.testing.assert_array_equal(path, keyed)
    assert response.contacts == []


def test_first_contact_samples_both_blades_moving():
    att0, att1 = _track([-0.055])[0], _track([0.045])[0]
    f, att, sword = contact.first_contact(att0, att1, BLADE, BLADE)
    assert f == pytest.approx(0.3)
    np.testing.assert_allclose(att, _track([-0.025])[0])
    # the character's blade moving towards the attacker meets it sooner
    moved = BLADE + [0.0, -0.04, 0.0]
    f, _, _ = contact.first_contact(att0, att1, BLADE, moved)
    assert f == pytest.approx(0.2)
    assert contact.first_contact(att0, att0, BLADE + [0, 0.1, 0], BLADE + [0, 0.1, 0]) is None


def test_speed_limits_of_a_known_motion():
    T, J = 101, 2
    joints = np.tile(np.eye(4), (T, J, 1, 1))
    joints[:, 0, 0, 3] = 0.01 * np.arange(T)                  # 1 cm a frame
    steps = np.full(T - 1, 0.02)
    steps[40] = 0.05                                           # one fast frame
    joints[1:, 1, 1, 3] = np.cumsum(steps)
    sword = np.zeros((T, 2, 3))
    sword[:, 1, 2] = 0.1 * np.arange(T)                        # the tip: 10 cm a frame
    take = types.SimpleNamespace(joints=joints, sword=sword, fps=30.0)
    got = speed_limits([take])
    assert got["unit"] == "m/frame" and got["fps"] == 30.0
    np.testing.assert_allclose(got["joint_max_m"], [0.01, 0.05])
    np.testing.assert_allclose(got["joint_p50_m"], [0.01, 0.02])
    assert got["sword_tip_max_m"] == pytest.approx(0.1)


def test_the_controller_slows_a_fast_step_to_the_data_limit_and_holds_an_explosion():
    take = rig_take()
    layout = features.Layout.for_take(take)
    J = layout.num_joints
    speeds = {"fps": layout.fps, "joint_max_m": [0.02] * J, "sword_tip_max_m": 10.0}
    limit = 1.5 * 0.02 + 0.02                                   # margin and slack: 5 cm
    y = _target(take, 7).copy()
    y[layout.group("outputs", "joint_pos")][:3] += 0.08        # the root 8 cm off
    ctl = Controller.from_take(Constant(layout, y), take, 6, speeds=speeds)
    np.testing.assert_allclose(ctl.max_step, limit)
    start = ctl.current().joints[:, :3, 3]
    res = ctl.step(*take.attacker[6])
    moved = np.linalg.norm(res.joints[:, :3, 3] - start, axis=1)
    assert not res.held and ctl.slowed_count == 1
    assert moved.max() <= limit * 1.001 and moved.max() > 0.5 * limit
    y[layout.group("outputs", "joint_pos")][:3] += 5.0         # 5 m: an explosion
    ctl = Controller.from_take(Constant(layout, y), take, 6, speeds=speeds)
    res = ctl.step(*take.attacker[6])
    assert res.held and "exploding" in res.message and "limits are 0.05-0.05 m/frame" in res.message


def test_whips_on_a_hand_made_track():
    tips = np.zeros((6, 3))
    tips[:, 0] = np.cumsum([0.0, 0.1, 0.5, 0.1, 0.6, 0.1])     # steps .1 .5 .1 .6 .1
    assert metrics.whips(tips, 0.3) == 2
    assert metrics.whips(tips, 0.7) == 0
    # a window fails where a step inside it whips (steps into rows 2 and 4)
    np.testing.assert_array_equal(metrics.whipped(tips, 0.3, [(0, 2), (0, 3), (3, 6), (5, 6)]),
                                  [False, True, True, False])


def test_blades_judged_apart_never_come_within_contact():
    """The quick test that skips the sampling is sound: blades it calls apart stay farther
    than the contact distance at every one of 50 samples of the frame (random frames)."""
    from swordblock_addon.core.motion.features import closest_points
    from swordblock_addon.core.runtime.contact import _apart
    rng = np.random.default_rng(4)
    apart = 0
    for _ in range(400):
        s0 = rng.normal(size=(2, 3)) * 0.4
        a0 = rng.normal(size=(2, 3)) * 0.4 + rng.normal(size=3) * rng.uniform(0.2, 1.5)
        a1, s1 = a0 + rng.normal(size=(2, 3)) * 0.2, s0 + rng.normal(size=(2, 3)) * 0.2
        f = np.linspace(0.0, 1.0, 50)[:, None, None]
        att, sword = a0 + (a1 - a0) * f, s0 + (s1 - s0) * f
        dist = closest_points(sword[:, 0], sword[:, 1], att[:, 0], att[:, 1])[0]
        if _apart(a0, a1, s0, s1, 0.03):
            apart += 1
            assert dist.min() > 0.03
    assert 50 < apart < 400                       # both cases were drawn
