"""Strike authoring: trajectories (core) and keys on the attacker sword (Blender)."""

import math

import numpy as np
import pytest

from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.evaluation.body import Body, inside_body
from swordblock_addon.core.generate import strikes
from swordblock_addon.core.generate.sparring import generate_session
from swordblock_addon.core.motion import skeleton
from swordblock_addon.core.motion.features import root_frames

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


# ------------------------------------------------------------------ sparse keys (core)

def test_clock_positions():
    assert strikes.clock_theta(12) == pytest.approx(math.pi / 2)
    assert strikes.clock_theta(3) == pytest.approx(0.0)
    assert strikes.clock_theta(9) == pytest.approx(math.pi)
    assert strikes.clock_theta(6) == pytest.approx(3 * math.pi / 2)
    assert strikes.clock_theta(1) == pytest.approx(math.radians(60.0))
    with pytest.raises(SwordBlockError):
        strikes.clock_theta(13)


def test_hermite_is_the_cubic_through_keys_with_slopes():
    # y = x^3 on [0, 2] from keys at 0 and 2 with exact slopes is exact (a cubic)
    y = strikes.hermite([0.0, 2.0], np.array([[0.0], [8.0]]), np.array([[0.0], [12.0]]),
                        np.array([0.5, 1.0, 1.5]))
    assert np.allclose(y[:, 0], [0.125, 1.0, 3.375])


def test_rotation_channels_round_trip_and_stay_continuous():
    rng = np.random.default_rng(0)
    turn = skeleton.rotation_exp(np.outer(np.linspace(0, 3 * math.pi, 200), [0.3, 0.8, 0.5]))
    for mode in strikes.EULER_ORDERS + ("QUATERNION",):
        ch = strikes.rotation_channels(turn, mode)
        assert np.abs(strikes.channel_rotation(ch, mode) - turn).max() < 1e-9
        assert np.abs(np.diff(ch, axis=0)).max() < 0.5        # no wrap or sign jump
    r = skeleton.rotation_exp(rng.normal(size=(1, 3)))
    e = strikes.rotation_channels(r, "XYZ")[0]
    near = strikes.rotation_channels(r, "XYZ", compat=e + 2 * math.pi)[0]
    assert np.allclose(near, e + 2 * math.pi)


def _sparse(character, sequence, mode="QUATERNION", tolerance=strikes.TOLERANCE):
    root = root_frames(character)[0]
    centre = character.joints[0, character.roles["centre"], :3, 3]
    keys = strikes.strike_keys(sequence, root, centre, 30.0, mode=mode, tolerance=tolerance)
    sample = strikes.world_sampler(sequence, root, centre, 30.0, unwind=True)
    return keys, sample


@pytest.mark.parametrize("mode", ["QUATERNION", "XYZ"])
def test_sparse_keys_are_few_and_follow_the_path(character, mode):
    for hour in (12, 2, 4, 6, 9):
        seq = [(0.0, strikes.StrikeSpec(theta=strikes.clock_theta(hour)))]
        keys, sample = _sparse(character, seq, mode)
        last = strikes.last_offset(seq, 30.0)
        assert keys.frames[0] == 0 and keys.frames[-1] == last
        # few keys per channel for a 51-frame strike: <= 12 on quaternions, 15 on Euler
        assert len(keys.frames) <= (12 if mode == "QUATERNION" else 15)
        x = np.linspace(0.0, last, 8 * last + 1)
        loc = strikes.hermite(keys.frames, keys.location, keys.location_slope, x)
        rot = strikes.channel_rotation(
            strikes.hermite(keys.frames, keys.rotation, keys.rotation_slope, x), mode)
        hilt, r = sample(x)
        dev = np.linalg.norm(loc + strikes.BLADE * rot[:, :, 1]
                             - hilt - strikes.BLADE * r[:, :, 1], axis=1)
        assert keys.error <= strikes.TOLERANCE
        assert dev.max() < 1.5 * strikes.TOLERANCE
        if mode == "QUATERNION":                # unwound: no full turn, keys end as they began
            assert np.allclose(keys.rotation[-1], keys.rotation[0], atol=1e-9)
    # the phases are keyed: wind-up start and end, contact, follow-through, recovery end
    assert set(np.round(strikes.phase_offsets(seq, 30.0)).astype(int)) <= set(keys.frames)


def test_unwound_strike_turns_back_instead_of_spinning(character):
    root = root_frames(character)[0]
    centre = character.joints[0, character.roles["centre"], :3, 3]
    c = root[:3, :3].T @ (centre - root[:3, 3])
    segs, _ = strikes.strike_segments(strikes.StrikeSpec(theta=1.0), 0.0, c)

    def total_turn(segments):       # the chained quaternion, start to end (w = cos(angle/2))
        q = strikes.matrix_to_quaternion(segments[0].r0)
        for seg in segments:
            v = seg.rotation_vector()
            a = np.linalg.norm(v)
            w2, v2 = math.cos(a / 2), math.sin(a / 2) * v / a
            q = np.concatenate([[q[0] * w2 - q[1:] @ v2],
                                q[0] * v2 + w2 * q[1:] + np.cross(q[1:], v2)])
        return q @ strikes.matrix_to_quaternion(segments[0].r0)
    assert total_turn(segs) == pytest.approx(-1.0, abs=1e-6)     # the sword spins once
    out = strikes.unwound(segs)
    assert total_turn(out) == pytest.approx(1.0, abs=1e-6)       # no more
    changed = [k for k, (a, b) in enumerate(zip(segs, out)) if a is not b]
    assert len(changed) == 1 and np.linalg.norm(out[changed[0]].turn) > math.pi
    # the same poses are met, only one turn goes the other way round
    times = np.array([s.t0 for s in segs] + [segs[-1].t1])
    for a, b in zip(strikes.evaluate(segs, times), strikes.evaluate(out, times)):
        assert np.allclose(a, b, atol=1e-9)


def test_pose_problem(character):
    root = root_frames(character)[0]
    centre = character.joints[0, character.roles["centre"], :3, 3]
    c = root[:3, :3].T @ (centre - root[:3, 3])
    hilt, rot = strikes.idle_pose(c)
    world = (root[:3, :3] @ hilt + root[:3, 3], root[:3, :3] @ rot)
    assert strikes.pose_problem(*world, root, centre) is None
    near = (centre + root[:3, :3] @ np.array([0.2, 0.5, 0.0]), world[1])
    assert "reach" in strikes.pose_problem(*near, root, centre)
    behind = (centre - 2.0 * root[:3, 1], world[1])
    assert "front" in strikes.pose_problem(*behind, root, centre)


# ------------------------------------------------------------------ Blender

@pytest.fixture
def session_scene(scene):
    from swordblock_addon.blender.data.sparring import build_session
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


def _curve_tip(obj, frames, blade):
    """Blade tip (N, 3) world of ``obj`` at ``frames`` from Blender's own F-curve evaluation
    (mathutils builds the rotation: a second implementation of channel_rotation)."""
    from mathutils import Euler, Quaternion
    bag = _curves(obj)
    quat = obj.rotation_mode == 'QUATERNION'
    path = "rotation_quaternion" if quat else "rotation_euler"
    loc = [bag.find("location", index=i) for i in range(3)]
    rot = [bag.find(path, index=i) for i in range(4 if quat else 3)]
    out = []
    for f in frames:
        ch = [fc.evaluate(f) for fc in rot]
        m = (Quaternion(ch).normalized() if quat else Euler(ch, obj.rotation_mode)).to_matrix()
        out.append(np.array([fc.evaluate(f) for fc in loc]) + blade * np.array(m.col[1]))
    return np.array(out)


def _core_tip(sample, offsets, blade):
    hilt, rot = sample(np.asarray(offsets, dtype=np.float64))
    return hilt + blade * rot[:, :, 1]


def _point_state(fc):
    out = {}
    for attr in ("co", "handle_left", "handle_right"):
        buf = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get(attr, buf)
        out[attr] = buf.reshape(-1, 2)
    out["types"] = [(p.interpolation, p.handle_left_type, p.handle_right_type)
                    for p in fc.keyframe_points]
    return out


def test_add_strike_keys_sparse_editable_curves_and_keeps_keys_outside(session_scene):
    from swordblock_addon.blender import strikes as bl_strikes
    scene = session_scene
    obj = scene.swordblock.attacker.object
    before = {(fc.data_path, fc.array_index): _point_state(fc) for fc in _curves(obj)}
    spec = strikes.StrikeSpec(kind="cut", theta=strikes.clock_theta(2))
    first, last = bl_strikes.add_strike(scene, spec, 100, report=lambda *a: None,
                                        from_pose=False)
    assert first == 100 and last == 100 + math.ceil(spec.total * 30)
    after = {(fc.data_path, fc.array_index): _point_state(fc) for fc in _curves(obj)}
    assert set(after) == set(before)
    for key, old in before.items():
        new = after[key]
        outside = (old["co"][:, 0] < first) | (old["co"][:, 0] > last)
        new_out = (new["co"][:, 0] < first) | (new["co"][:, 0] > last)
        assert np.array_equal(new["co"][new_out], old["co"][outside])
        kept_types = [t for t, o in zip(new["types"], new_out) if o]
        assert kept_types == [t for t, o in zip(old["types"], outside) if o]
        # handles of kept keys away from the new range stay too (these are auto handles
        # with 'CONT_ACCEL' smoothing: Blender recomputes them, changes fade with distance)
        far_old = (old["co"][:, 0] < first - 3) | (old["co"][:, 0] > last + 3)
        far_new = (new["co"][:, 0] < first - 3) | (new["co"][:, 0] > last + 3)
        for attr in ("handle_left", "handle_right"):
            assert np.abs(new[attr][far_new] - old[attr][far_old]).max() < 1e-4
        inside = new["co"][~new_out][:, 0]
        # sparse: <= 12 keys per channel for this 51-frame strike, not 51
        assert inside[0] == first and inside[-1] == last and len(inside) <= 12
        assert all(t == ('BEZIER', 'ALIGNED', 'ALIGNED')
                   for t, o in zip(new["types"], new_out) if not o)
    # Blender's evaluated curves stay within the tolerance of core's path
    roles = bl_strikes.read_roles(scene)
    blade = roles.attacker.length
    root, centre = bl_strikes.character_frame(scene, roles, 100)
    sample = strikes.world_sampler([(0.0, spec)], root, centre, 30.0, blade=blade,
                                   unwind=True)
    x = np.arange(0.0, last - first + 1e-9, 0.25)
    dev = np.linalg.norm(_curve_tip(obj, first + x, blade) - _core_tip(sample, x, blade),
                         axis=1)
    on_grid = (x * 2) % 1 == 0                   # frames and half frames: the fit's bound
    assert dev[on_grid].max() < strikes.TOLERANCE + 1e-4
    assert dev.max() < 1.5 * strikes.TOLERANCE
    # and through the object's own evaluation (matrix_world)
    for k in (0, 14, 20, 35):
        scene.frame_set(first + k)
        mw = np.array(obj.matrix_world)
        tip = mw[:3, 3] + blade * mw[:3, 1] / np.linalg.norm(mw[:3, 1])
        assert np.linalg.norm(tip - _core_tip(sample, [k], blade)[0]) < strikes.TOLERANCE + 1e-4
    # no velocity jump: at every key the evaluated tip's velocity is the same on both sides
    d = 0.01
    for f in inside:
        v_in = (_curve_tip(obj, [f], blade) - _curve_tip(obj, [f - d], blade)) / d
        v_out = (_curve_tip(obj, [f + d], blade) - _curve_tip(obj, [f], blade)) / d
        if first < f < last:
            assert np.abs(v_in - v_out).max() < 0.01         # m/frame; peak is ~0.2
    v = np.diff(_curve_tip(obj, first + x, blade), axis=0) / 0.25
    assert np.abs(np.diff(v, axis=0)).max() < 0.03 and np.linalg.norm(v, axis=1).max() > 0.1
    # plain F-curve keys: editing one changes the motion
    fc = next(fc for fc in _curves(obj) if fc.data_path == "location" and fc.array_index == 2)
    point = next(p for p in fc.keyframe_points if p.co.x == inside[2])
    value = fc.evaluate(inside[2])
    point.co.y += 0.5
    point.handle_left.y += 0.5
    point.handle_right.y += 0.5
    assert fc.evaluate(inside[2]) == pytest.approx(value + 0.5, abs=1e-4)


def test_dense_keys_stay_available(session_scene):
    from swordblock_addon.blender import strikes as bl_strikes
    scene = session_scene
    obj = scene.swordblock.attacker.object
    spec = strikes.StrikeSpec(kind="stab")
    first, last = bl_strikes.key_sequence(scene, [(0.0, spec)], 100, report=lambda *a: None)
    fc = _curves(obj).find("location", index=0)
    frames = _keys(fc)[:, 0]
    assert np.array_equal(frames[(frames >= first) & (frames <= last)],
                          np.arange(first, last + 1))
    roles = bl_strikes.read_roles(scene)
    root, centre = bl_strikes.character_frame(scene, roles, 100)
    _, hilt, rot = strikes.world_path([(0.0, spec)], root, centre, 30.0,
                                      blade=roles.attacker.length)
    for k in (0, 20, 35):
        scene.frame_set(first + k)
        mw = np.array(obj.matrix_world)
        assert np.abs(mw[:3, 3] - hilt[k]).max() < 1e-4
        assert np.abs(mw[:3, :3] - rot[k]).max() < 1e-4


def test_strike_sequence_on_an_unanimated_euler_sword(scene):
    import bpy

    from swordblock_addon.blender import strikes as bl_strikes
    from swordblock_addon.blender.data.sparring import build_session
    take, info = generate_session(0.1, 2)
    build_session(take, scene, info=info, report=lambda *a: None)
    old = scene.swordblock.attacker.object
    sword = bpy.data.objects.new("plain sword", old.data)
    scene.collection.objects.link(sword)
    sword.rotation_mode = 'XZY'
    sword.rotation_euler = (0.0, 0.0, 4 * math.pi)    # continuity starts from these turns
    scene.swordblock.attacker.object = sword
    said = []
    first, last = bl_strikes.strike_sequence(scene, 3, 9, 1, report=lambda *a: said.append(a))
    # the sword sits at the character's feet: within reach, so the idle pose is used
    assert any("reach" in a[1] and "idle" in a[1] for a in said)
    assert {fc.data_path for fc in _curves(sword)} == {"location", "rotation_euler"}
    roles = bl_strikes.read_roles(scene)
    blade = roles.attacker.length
    root, centre = bl_strikes.character_frame(scene, roles, 1)
    seq = strikes.random_sequence(3, 9)
    assert last - first == strikes.last_offset(seq, 30.0)
    sample = strikes.world_sampler(seq, root, centre, 30.0, blade=blade, unwind=True)
    x = np.arange(0.0, last - first + 1e-9, 0.5)
    dev = np.linalg.norm(_curve_tip(sword, first + x, blade) - _core_tip(sample, x, blade),
                         axis=1)
    assert dev.max() < strikes.TOLERANCE + 1e-4
    euler = _curves(sword).find("rotation_euler", index=0)
    keys = _keys(euler)
    assert len(keys) <= 15 * 3                             # <= 15 per strike on Euler
    assert abs(keys[0, 1] - 0.0) < math.pi                 # near the sword's own X angle
    for i in range(3):
        ch = _keys(_curves(sword).find("rotation_euler", index=i))[:, 1]
        assert np.abs(np.diff(ch)).max() < math.pi       # continuous, no wrap jumps
    z = _keys(_curves(sword).find("rotation_euler", index=2))[:, 1]
    assert abs(z[0] - 4 * math.pi) < math.pi


def test_add_strike_winds_up_from_the_current_pose(session_scene):
    import bpy

    from swordblock_addon.blender import strikes as bl_strikes
    scene = session_scene
    roles = bl_strikes.read_roles(scene)
    root, centre = bl_strikes.character_frame(scene, roles, 1)
    sword = bpy.data.objects.new("held sword", scene.swordblock.attacker.object.data)
    scene.collection.objects.link(sword)
    sword.rotation_mode = 'QUATERNION'
    scene.swordblock.attacker.object = sword
    # out of reach, ahead and to the character's left, blade up: a reasonable start
    hilt = centre + root[:3, :3] @ np.array([-0.6, 2.0, 0.1])
    from mathutils import Matrix
    rot = root[:3, :3] @ skeleton.rotation_exp(np.array([0.4, 0.0, 0.3]))
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot, hilt
    sword.matrix_world = Matrix(m.tolist())
    spec = strikes.StrikeSpec(theta=strikes.clock_theta(10))
    said = []
    first, last = bl_strikes.add_strike(scene, spec, 1, report=lambda *a: said.append(a))
    assert not any("idle" in a[1] for a in said)
    for f in (first, last):
        scene.frame_set(f)
        mw = np.array(sword.matrix_world)
        assert np.abs(mw[:3, 3] - hilt).max() < 1e-4
        assert np.abs(mw[:3, :3] - rot).max() < 1e-4
    # the core path from that pose, as keyed
    sample = strikes.world_sampler([(0.0, spec)], root, centre, 30.0,
                                   blade=roles.attacker.length, start=(hilt, rot),
                                   end=(hilt, rot), unwind=True)
    x = np.arange(0.0, last - first + 1e-9, 0.5)
    blade = roles.attacker.length
    dev = np.linalg.norm(_curve_tip(sword, first + x, blade) - _core_tip(sample, x, blade),
                         axis=1)
    assert dev.max() < strikes.TOLERANCE + 1e-4


def test_strike_from_the_animated_pose_joins_the_keys_around_it(session_scene):
    from swordblock_addon.blender import strikes as bl_strikes
    scene = session_scene
    obj = scene.swordblock.attacker.object
    roles = bl_strikes.read_roles(scene)
    blade = roles.attacker.length
    spec = strikes.StrikeSpec(theta=strikes.clock_theta(8), windup=1.0, recovery=2.5)
    n = strikes.last_offset([(0.0, spec)], 30.0)
    root, centre = bl_strikes.character_frame(scene, roles, 1)
    quat = [_curves(obj).find("rotation_quaternion", index=i) for i in range(4)]

    def q(f):
        return np.array([fc.evaluate(f) for fc in quat])

    def pose(f):
        scene.frame_set(f)
        mw = np.array(obj.matrix_world)
        return mw[:3, 3].copy(), mw[:3, :3] / np.linalg.norm(mw[:3, :3], axis=0)

    # a frame where the session's attacker rests out of reach there and n frames later,
    # with a session strike in between that leaves its quaternion keys on the other sign
    first = next(f for f in range(20, scene.frame_end - n - 5, 3)
                 if strikes.pose_problem(*pose(f), root, centre, blade=blade) is None
                 and strikes.pose_problem(*pose(f + n), root, centre, blade=blade) is None
                 and q(f) @ q(f + n) < 0)
    start, end = pose(first), pose(first + n)
    said = []
    a, b = bl_strikes.add_strike(scene, spec, first, report=lambda *m: said.append(m))
    assert (a, b) == (first, first + n) and not any("idle" in m[1] for m in said)
    for f, (hilt, rot) in ((a, start), (b, end)):
        got = pose(f)
        assert np.abs(got[0] - hilt).max() < 1e-4 and np.abs(got[1] - rot).max() < 1e-4
    # no sign flip (a spin between frames) into the kept keys on either side
    for f0, f1 in ((a - 1, a), (b, b + 1)):
        assert q(f0) @ q(f1) > 0.9
        tips = _curve_tip(obj, np.linspace(f0, f1, 9), blade)
        assert np.linalg.norm(np.diff(tips, axis=0), axis=1).max() < 0.05


def test_euler_channels_match_mathutils():
    import bpy  # noqa: F401  (bpy provides mathutils)
    from mathutils import Matrix
    turn = skeleton.rotation_exp(np.outer(np.linspace(0, 3 * math.pi, 90), [0.3, 0.8, 0.5]))
    for mode in strikes.EULER_ORDERS:
        ours = strikes.rotation_channels(turn, mode, compat=(0.1, 0.0, 2 * math.pi))
        prev = Matrix().to_euler(mode)
        prev[:] = (0.1, 0.0, 2 * math.pi)
        for k, m in enumerate(turn):
            prev = Matrix(m.tolist()).to_euler(mode, prev)
            assert np.abs(np.array(prev) - ours[k]).max() < 1e-4
            assert np.abs(np.array(prev.to_matrix())
                          - strikes.channel_rotation(ours[k:k + 1], mode)[0]).max() < 1e-5


def test_bad_tolerance_changes_nothing(session_scene):
    from swordblock_addon.blender import strikes as bl_strikes
    obj = session_scene.swordblock.attacker.object
    before = {(fc.data_path, fc.array_index): _keys(fc) for fc in _curves(obj)}
    with pytest.raises(SwordBlockError, match="tolerance"):
        bl_strikes.add_strike(session_scene, strikes.StrikeSpec(), 100, tolerance=0.0,
                              report=lambda *a: None)
    after = {(fc.data_path, fc.array_index): _keys(fc) for fc in _curves(obj)}
    assert all(np.array_equal(before[k], after[k]) for k in before)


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
    # a cut from 3 o'clock (the panel's default control): the character's right
    from swordblock_addon.blender.strikes import _params
    p.kind, p.aim, p.clock = 'cut', 'CLOCK', '3'
    assert _params(scene).theta == pytest.approx(0.0)
    p.aim, p.direction = 'ANGLE', 1.0
    assert _params(scene).theta == pytest.approx(1.0)
    scene.frame_set(120)
    p.aim = 'CLOCK'
    assert bpy.ops.swordblock.add_strike() == {'FINISHED'}
    frames = _keys(fc)[:, 0]
    assert 120 in frames and ((frames > 120) & (frames < 170)).sum() < 20
    scene.frame_set(200)
    assert bpy.ops.swordblock.strike_sequence() == {'FINISHED'}
    assert _keys(fc)[:, 0].max() > 200


def test_keyed_strikes_are_recorded_and_exported(session_scene, tmp_path):
    from swordblock_addon.blender import strikes as blender_strikes
    from swordblock_addon.blender.data.export import scene_take
    from swordblock_addon.core.evaluation import metrics
    scene = session_scene
    fps = scene.render.fps / scene.render.fps_base
    sequence = strikes.random_sequence(3, 5)
    blender_strikes.strike_sequence(scene, 3, 5, 20, report=lambda *a: None)
    want = [{"start": 20 + t * fps, "stop": 20 + (t + s.total) * fps, "theta": s.theta,
             "stab": s.kind == "stab"} for t, s in sequence]
    obj = scene.swordblock.attacker.object
    got = blender_strikes.keyed_strikes(obj)
    assert [g["stab"] for g in got] == [w["stab"] for w in want]
    for g, w in zip(got, want):
        for key in ("start", "stop", "theta"):
            assert g[key] == pytest.approx(w[key])
    # one more strike over the second one's frames replaces it, the others stay
    one = strikes.StrikeSpec(kind="cut", theta=1.0)
    at = int(want[1]["start"]) + 2
    blender_strikes.add_strike(scene, one, at, report=lambda *a: None)
    got = blender_strikes.keyed_strikes(obj)
    end = at + one.total * fps
    kept = [w["start"] for w in want if w["stop"] < at or w["start"] > end]
    assert len(kept) < len(want)
    assert [g["start"] for g in got] == pytest.approx(sorted(kept + [at]))
    take = scene_take(scene, report=lambda *a: None)
    assert take.source["strikes"] == got
    rows = metrics.take_strikes(take)
    assert len(rows) == len(got)
    for r, g in zip(rows, got):
        assert take.frames[r["start"]] <= g["start"] < take.frames[r["start"] + 1]
    obj[blender_strikes.RECORD] = "not json"
    with pytest.raises(SwordBlockError, match="damaged"):
        blender_strikes.keyed_strikes(obj)
    # keying over a damaged record is refused before any key changes
    from swordblock_addon.blender.scene.animation import assigned_channelbag
    before = {fc.data_path + str(fc.array_index): _keys(fc).copy()
              for fc in assigned_channelbag(obj).fcurves}
    with pytest.raises(SwordBlockError, match="damaged"):
        blender_strikes.add_strike(scene, one, at + 200, report=lambda *a: None)
    after = {fc.data_path + str(fc.array_index): _keys(fc)
             for fc in assigned_channelbag(obj).fcurves}
    assert before.keys() == after.keys()
    for k in before:
        np.testing.assert_array_equal(before[k], after[k])


@pytest.mark.parametrize("height", [-0.12, 0.0, 0.1])
def test_a_stab_is_parried_on_its_own_line(height):
    # the block point of a stab lies on the path of the unblocked thrust's tip (sampled
    # finely), STAB_MEET in front of the centre: a parry trained there meets keyed stabs too
    centre = np.array([0.0, 0.0, 1.2])
    spec = strikes.StrikeSpec(kind="stab", height=height)
    point = strikes.block_point(spec.theta, height, centre, "stab")
    assert point[1] - centre[1] == pytest.approx(strikes.STAB_MEET)
    times = np.linspace(0.0, spec.total, 4000)
    hilt, rot = strikes.sequence_path([(0.0, spec)], centre, times)
    tips = hilt + strikes.BLADE * rot[:, :, 1]
    assert np.linalg.norm(tips - point, axis=1).min() < 0.003
