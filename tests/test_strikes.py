"""Strike authoring: trajectories (core) and keys on the attacker sword (Blender)."""

import math

import numpy as np
import pytest

from swordblock_addon.core import strikes
from swordblock_addon.core.body import Body, inside_body
from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.features import root_frames
from swordblock_addon.core.session import generate_session

DIRECTIONS = [k * math.pi / 4 for k in range(8)]


@pytest.fixture(scope="module")
def character():
    take, _ = generate_session(0.05, 0)
    return take.slice(0, 1)


def _path(character, spec, fps=240.0):
    root = root_frames(character)[0]
    centre = character.joints[0, character.roles["centre"], :3, 3]
    _, hilt, rot = strikes.world_path([(0.0, spec)], root, centre, fps)
    return hilt, hilt + strikes.BLADE * rot[:, :, 1], rot


@pytest.mark.parametrize("kind,theta", [("cut", t) for t in DIRECTIONS] + [("stab", 0.0)])
def test_strike_starts_out_of_reach_and_crosses_the_body(character, kind, theta):
    spec = strikes.StrikeSpec(kind=kind, theta=theta)
    hilt, tip, rot = _path(character, spec)
    names = character.joint_names
    j = {n: k for k, n in enumerate(names)}
    shoulder = character.joints[0, j["RightArm"], :3, 3]
    reach = sum(character.lengths[j[n]] for n in ("RightArm", "RightForeArm", "RightHand"))
    reach += strikes.BLADE
    assert np.linalg.norm(tip[0] - shoulder) > reach
    assert np.linalg.norm(hilt[0] - shoulder) > reach
    body = Body.for_take(character)
    segments = np.repeat(body.segments(character), len(tip), axis=0)
    assert inside_body(tip, segments, body).any()
    # it ends where it started, outside reach again
    assert np.allclose(hilt[-1], hilt[0]) and np.allclose(rot[-1], rot[0])


def test_strike_has_no_velocity_jump(character):
    spec = strikes.StrikeSpec(kind="cut", theta=2.0, duration=0.4)
    root = root_frames(character)[0]
    centre = character.joints[0, character.roles["centre"], :3, 3]
    segs, _ = strikes.strike_segments(spec, 0.0, root[:3, :3].T @ (centre - root[:3, 3]))
    eps = 1e-5

    def tip(t):
        h, r = strikes.evaluate(segs, np.atleast_1d(t))
        return h + strikes.BLADE * r[:, :, 1]

    for t in [s.t0 for s in segs[1:]] + [segs[-1].t1]:  # the joins between parts
        v_before = (tip(t) - tip(t - eps)) / eps
        v_after = (tip(t + eps) - tip(t)) / eps
        assert np.abs(v_before - v_after).max() < 1e-2
    # finite differences over the whole strike: bounded acceleration, no jump anywhere
    dt = 1e-3
    p = tip(np.arange(0.0, spec.total, dt))
    v = np.diff(p, axis=0) / dt
    assert np.abs(np.diff(v, axis=0)).max() < 0.3   # < 300 m/s^2: no step in velocity
    assert np.linalg.norm(v, axis=1).max() > 3.0    # and it is a real strike


def test_random_sequence_is_seeded_and_spaced():
    a = strikes.random_sequence(20, 4)
    assert a == strikes.random_sequence(20, 4)
    assert a != strikes.random_sequence(20, 5)
    for (s0, spec0), (s1, _) in zip(a, a[1:]):
        assert s1 > s0 + spec0.total
    with pytest.raises(SwordBlockError):
        strikes.random_sequence(0, 1)


# ------------------------------------------------------------------ Blender

@pytest.fixture
def session_scene(scene):
    from swordblock_addon.blender.session import build_session
    take, info = generate_session(0.2, 1)
    build_session(take, scene, info=info, report=lambda *a: None)
    return scene


def _curves(obj):
    from bpy_extras import anim_utils
    ad = obj.animation_data
    return anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot).fcurves


def _keys(fc):
    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co.reshape(-1, 2)


def test_add_strike_keys_editable_curves_and_keeps_keys_outside(session_scene):
    from swordblock_addon.blender import strikes as bl_strikes
    scene = session_scene
    obj = scene.swordblock.attacker.object
    before = {(fc.data_path, fc.array_index): _keys(fc) for fc in _curves(obj)}
    spec = strikes.StrikeSpec(kind="cut", theta=1.0)
    first, last = bl_strikes.add_strike(scene, spec, 100, report=lambda *a: None)
    assert first == 100 and last == 100 + math.ceil(spec.total * 30)
    after = {(fc.data_path, fc.array_index): _keys(fc) for fc in _curves(obj)}
    assert set(after) == set(before)
    for key, old in before.items():
        new = after[key]
        outside = (old[:, 0] < first) | (old[:, 0] > last)
        new_outside = (new[:, 0] < first) | (new[:, 0] > last)
        assert np.array_equal(new[new_outside], old[outside])
        assert np.array_equal(new[~new_outside][:, 0], np.arange(first, last + 1))
    # the keyed world path is core's (read back through Blender's own evaluation)
    root, centre = bl_strikes.character_frame(scene, bl_strikes.read_roles(scene), 100)
    _, hilt, rot = strikes.world_path([(0.0, spec)], root, centre, 30.0)
    for k in (0, 20, 35):
        scene.frame_set(first + k)
        mw = np.array(obj.matrix_world)
        assert np.abs(mw[:3, 3] - hilt[k]).max() < 1e-4
        assert np.abs(mw[:3, :3] - rot[k]).max() < 1e-4
    # plain F-curve keys: editing one changes the motion
    fc = next(fc for fc in _curves(obj) if fc.data_path == "location" and fc.array_index == 2)
    point = next(p for p in fc.keyframe_points if p.co.x == first + 20)
    point.co.y += 0.5
    point.handle_left.y += 0.5
    point.handle_right.y += 0.5
    assert fc.evaluate(first + 20) == pytest.approx(hilt[20, 2] + 0.5, abs=1e-4)


def test_strike_sequence_on_an_unanimated_euler_sword(scene):
    import bpy
    from swordblock_addon.blender import strikes as bl_strikes
    from swordblock_addon.blender.session import build_session
    take, info = generate_session(0.1, 2)
    build_session(take, scene, info=info, report=lambda *a: None)
    old = scene.swordblock.attacker.object
    sword = bpy.data.objects.new("plain sword", old.data)
    scene.collection.objects.link(sword)
    sword.rotation_mode = 'XZY'
    scene.swordblock.attacker.object = sword
    first, last = bl_strikes.strike_sequence(scene, 3, 9, 1, report=lambda *a: None)
    assert {fc.data_path for fc in _curves(sword)} == {"location", "rotation_euler"}
    roles = bl_strikes.read_roles(scene)
    root, centre = bl_strikes.character_frame(scene, roles, 1)
    _, hilt, rot = strikes.world_path(strikes.random_sequence(3, 9), root, centre, 30.0,
                                      blade=roles.attacker.length)
    assert last - first + 1 == len(hilt)
    for k in (0, len(hilt) // 3, len(hilt) // 2):
        scene.frame_set(first + k)
        mw = np.array(sword.matrix_world)
        assert np.abs(mw[:3, 3] - hilt[k]).max() < 1e-4
        assert np.abs(mw[:3, :3] - rot[k]).max() < 1e-4


def test_add_strike_operator_needs_roles(scene):
    import bpy
    assert not bpy.ops.swordblock.add_strike.poll()


def test_cli_strikes(session_scene, tmp_path):
    import bpy
    from swordblock_addon import cli
    src, out = tmp_path / "in.blend", tmp_path / "out.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src), copy=True)
    assert cli.main(["strikes", str(src), "--count", "4", "--seed", "3", "--start", "10",
                     "--out", str(out)]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    scene = bpy.context.scene
    fc = _curves(scene.swordblock.attacker.object)[0]
    frames = _keys(fc)[:, 0]
    assert frames[0] == 1 and scene.frame_end >= frames[-1]
    assert cli.main(["strikes", str(tmp_path / "missing.blend"), "--out", str(out)]) == 1


def test_operators_key_the_attacker(session_scene):
    import bpy
    scene = session_scene
    scene.frame_set(50)
    p = scene.swordblock_strikes
    p.kind, p.direction, p.count, p.seed = 'stab', 0.0, 2, 1
    assert bpy.ops.swordblock.add_strike() == {'FINISHED'}
    fc = _curves(scene.swordblock.attacker.object)[0]
    assert 50 in _keys(fc)[:, 0]
    scene.frame_set(200)
    assert bpy.ops.swordblock.strike_sequence() == {'FINISHED'}
    assert _keys(fc)[:, 0].max() > 200
