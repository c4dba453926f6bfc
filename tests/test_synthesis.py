"""Attack synthesis from recorded blocks: detection, and strikes that meet the blade."""

import math

import numpy as np
import pytest

from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.generate import synthesis
from swordblock_addon.core.generate.sparring import generate_session
from swordblock_addon.core.motion.features import closest_points


def _moving_blade(fps=30.0):
    """A blade that rests, makes two minimum-jerk moves of 0.8 m (0.3 s each) and rests."""
    t = np.arange(0, 4.0, 1 / fps)
    moves = [(1.0, 0.3), (2.5, 0.3)]
    x = np.zeros_like(t)
    for k, (t0, dur) in enumerate(moves):
        s = np.clip((t - t0) / dur, 0, 1)
        x += 0.8 * (10 * s**3 - 15 * s**4 + 6 * s**5) * (1 if k == 0 else -1)
    hilt = np.stack([x, np.zeros_like(t), np.full_like(t, 1.0)], 1)
    return np.stack([hilt, hilt + [0.0, 0.0, 0.9]], 1), moves


def test_detects_a_fast_move_that_settles():
    sword, moves = _moving_blade()
    rows = synthesis.detect_blocks(sword, 30.0)
    assert len(rows) == 2
    # hand-worked: the profile's speed 30 s^2 (1-s)^2 / dur peaks at s = 1/2 (1.875 / dur);
    # it falls below SETTLE of the peak where 30 s^2 (1-s)^2 = SETTLE * 1.875, past the peak
    s = np.linspace(0.5, 1, 100001)
    settle = s[np.argmax(30 * s**2 * (1 - s) ** 2 < synthesis.SETTLE * 1.875)]
    for row, (t0, dur) in zip(rows, moves):
        assert abs(row - (t0 + settle * dur) * 30.0) <= 2


def test_markers_take_precedence():
    sword, _ = _moving_blade()
    assert synthesis.detect_blocks(sword, 30.0, markers=[50, 10, 10, 999]) == [10, 50]
    still = np.repeat(sword[:1], 60, axis=0)
    assert synthesis.detect_blocks(still, 30.0) == []


def test_synthesised_strikes_meet_the_blade():
    take, _ = generate_session(0.3, 4)
    rows = [40, 100, 110, 200, 400]   # 110 is closer than MIN_STRIKE_GAP to 100
    hilt, rot, used = synthesis.synthesize(take, rows)
    assert used == [40, 100, 200, 400]
    tip = hilt + synthesis.BLADE * rot[:, :, 1]
    dist, _, _ = closest_points(take.sword[:, 0], take.sword[:, 1], hilt, tip)
    for r in used:
        assert dist[r] < 0.02
        # it came from outside: a tenth of a second earlier the blades were apart
        assert dist[r - 3] > 0.05
    assert np.isfinite(hilt).all() and np.allclose(np.linalg.det(rot), 1.0)
    with pytest.raises(SwordBlockError, match="no blocks"):
        synthesis.synthesize(take, [])


def _bandai_scene(scene, path):
    from swordblock_addon.blender.setup.mocap_import import import_mocap
    from swordblock_addon.blender.setup.roles import add_sword_to_hand
    import_mocap(scene, [path], report=lambda *a: None)
    scene.swordblock.hand = "Hand_R"
    add_sword_to_hand(scene, hand_bone="Hand_R", report=lambda *a: None)


def _paired(scene):
    from swordblock_addon.blender.scene.take import read_take
    from swordblock_addon.blender.setup.roles import read_roles
    fps = scene.render.fps / scene.render.fps_base
    take = read_take(scene, read_roles(scene), fps=fps, report=lambda *a: None)
    dist, _, _ = closest_points(take.sword[:, 0], take.sword[:, 1], take.attacker[:, 0],
                                take.attacker[:, 1])
    return take, dist


def test_bandai_slash_has_no_blocks(scene, bandai_bvh):
    """An attack swing (Bandai's slash, a sword on either hand) is not a block."""
    from swordblock_addon.blender.strikes import synthesize_attacker
    for hand in ("Hand_R", "Hand_L"):
        scene.swordblock.armature = None
        _bandai_scene(scene, bandai_bvh)
        scene.swordblock.hand = hand
        from swordblock_addon.blender.setup.roles import add_sword_to_hand
        add_sword_to_hand(scene, hand_bone=hand, report=lambda *a: None)
        with pytest.raises(SwordBlockError, match="No blocks found"):
            synthesize_attacker(scene, report=lambda *a: None)
        assert scene.swordblock.attacker.object is None


def test_bandai_markers(scene, bandai_bvh):
    from swordblock_addon.blender.strikes import synthesize_attacker
    _bandai_scene(scene, bandai_bvh)
    for frame in (60, 150, 300):
        scene.timeline_markers.new("block", frame=frame)
    scene.timeline_markers.new("other", frame=200)
    synthesize_attacker(scene, report=lambda *a: None)
    take, dist = _paired(scene)
    for frame in (60, 150, 300):
        assert dist[int(np.argmin(np.abs(take.frames - frame)))] < 0.02
    # synthesis re-keys the attacker: a record of strikes keyed before no longer holds
    from swordblock_addon.blender.strikes import RECORD, keyed_strikes
    obj = scene.swordblock.attacker.object
    obj[RECORD] = '[{"start": 1, "stop": 30, "theta": 0, "stab": false}]'
    assert len(keyed_strikes(obj)) == 1
    synthesize_attacker(scene, report=lambda *a: None)
    assert RECORD not in obj and keyed_strikes(obj) == []


def test_no_blocks_leaves_the_scene_as_it_was(scene):
    import bpy

    from swordblock_addon.blender.data.sparring import build_session
    from swordblock_addon.blender.strikes import synthesize_attacker
    take, info = generate_session(0.05, 1)   # too short for a strike: the sword only sways
    build_session(take, scene, info=info, report=lambda *a: None)
    old = scene.swordblock.attacker.object
    scene.swordblock.attacker.object = None
    names = set(bpy.data.objects.keys())
    with pytest.raises(SwordBlockError, match="No blocks found"):
        synthesize_attacker(scene, report=lambda *a: None)
    assert set(bpy.data.objects.keys()) == names
    assert scene.swordblock.attacker.object is None
    assert old is not None and math.isfinite(old.location.x)


def test_operator_synthesizes_attacks_like_the_function(scene, bandai_bvh):
    import bpy
    _bandai_scene(scene, bandai_bvh)
    for frame in (60, 150):
        scene.timeline_markers.new("block", frame=frame)
    assert bpy.ops.swordblock.synthesize_attacks() == {'FINISHED'}
    take, dist = _paired(scene)
    rows = [int(np.argmin(np.abs(take.frames - f))) for f in (60, 150)]
    assert all(dist[r] < 0.02 for r in rows)
