"""core/evaluate on a small hand-made take with stand-in predictors (no bpy), and the
Evaluate section of blender/evaluate (real bpy: its shared paths and block-rate headline)."""

import json
import math

import numpy as np
import pytest

from swordblock_addon.core import console
from swordblock_addon.core.evaluation import evaluate as ev
from swordblock_addon.core.motion import features, skeleton
from swordblock_addon.core.motion.dataset import Dataset
from swordblock_addon.core.motion.take import Take

# (name, parent, head at rest); rest axes are world axes, so basis rotations are world turns.
RIG = (("pelvis", -1, (0.0, 0.0, 1.0)), ("thigh_l", 0, (-0.1, 0.0, 0.95)),
       ("foot_l", 1, (-0.1, 0.0, 0.1)), ("thigh_r", 0, (0.1, 0.0, 0.95)),
       ("foot_r", 3, (0.1, 0.0, 0.1)), ("chest", 0, (0.0, 0.0, 1.35)),
       ("hand_r", 5, (0.3, 0.3, 1.2)))
ROLES = {"left_foot": 2, "right_foot": 4, "left_hip": 1, "right_hip": 3, "centre": 5, "hand": 6}


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def small_take(T=120, fps=30.0, name="small"):
    """The chest sways and the hand swings its sword (rigidly held: hilt 5 cm along the
    hand's Y axis, blade along its X axis), the feet and hips still, so the root frame is
    fixed; an attacker tip circles in front."""
    names = tuple(n for n, _, _ in RIG)
    parents = np.array([p for _, p, _ in RIG])
    J = len(names)
    rest = np.tile(np.eye(4), (J, 1, 1))
    rest[:, :3, 3] = [h for _, _, h in RIG]
    t = np.arange(T) / fps
    basis = np.tile(np.eye(4), (T, J, 1, 1))
    for i in range(T):
        basis[i, 5, :3, :3] = rot_x(0.2 * math.sin(2.0 * t[i]))
        basis[i, 6, :3, :3] = rot_x(0.8 * math.sin(3.0 * t[i] + 0.5))
    joints = skeleton.forward_kinematics(rest, parents, basis)
    hand = joints[:, 6]
    hilt = (hand @ [0.0, 0.05, 0.0, 1.0])[:, :3]
    sword = np.stack([hilt, hilt + 0.9 * hand[:, :3, 0]], axis=1)
    angle = 1.5 * t
    tip = np.stack([0.6 * np.cos(angle), np.full(T, 0.8), 1.3 + 0.6 * np.sin(angle)], -1)
    attacker = np.stack([tip + [0.0, 0.9, 0.0], tip], axis=1)
    lengths = np.full(J, 0.2)
    return Take(name=name, fps=fps, joint_names=names, parents=parents, rest=rest,
                lengths=lengths, roles=dict(ROLES), joints=joints, armature=np.tile(np.eye(4), (T, 1, 1)),
                sword=sword, sword_normal=hand[:, :3, 2].copy(), attacker=attacker,
                frames=np.arange(T, dtype=float), source={}).validate()


class Oracle:
    """Answers each input with the recorded output of its nearest recorded input (so, on
    the recorded motion, the truth), optionally with every joint position moved."""

    def __init__(self, take, shift=(0.0, 0.0, 0.0)):
        self.layout = features.Layout.for_take(take)
        X, Y, *_ = features.take_features(take)
        self.X, self.Y = X.astype(np.float64), Y.copy()
        pos = self.layout.group("outputs", "joint_pos")
        self.Y[:, pos] += np.tile(np.asarray(shift, np.float32), self.layout.num_joints)
        self.scale = np.maximum(self.X.std(axis=0), 1e-3)

    def predict(self, X, direction, thrust):
        d = (((np.asarray(X, np.float64)[:, None] - self.X[None]) / self.scale) ** 2).sum(-1)
        return self.Y[np.argmin(d, axis=1)]


def test_oracle_has_zero_one_step_and_rollout_errors():
    take = small_take()
    fig = ev.evaluate(Oracle(take), None, takes=[take], window_s=1.0, report=console.quiet)
    json.dumps(fig)
    for key in ("one_step_joint_pos_cm", "rollout_joint_pos_cm", "one_step_sword_tip_cm",
                "rollout_sword_tip_cm", "rollout_hand_cm"):
        assert fig[key] == pytest.approx(0.0, abs=1e-3), key
    for key in ("one_step_joint_angle_deg", "rollout_joint_angle_deg"):
        assert fig[key] == pytest.approx(0.0, abs=0.01), key
    assert fig["sword_in_hand_mm_max"] == pytest.approx(0.0, abs=1e-3)
    assert fig["one_step_sword_in_hand_mm_max"] == pytest.approx(0.0, abs=1e-2)
    assert fig["jitter_ratio"] == pytest.approx(1.0, abs=1e-3)
    assert fig["held_frames"] == 0


def test_shifted_prediction_gives_that_one_step_error():
    take = small_take()
    fig = ev.evaluate(Oracle(take, shift=(0.0, 0.03, 0.04)), None, takes=[take],
                      report=console.quiet)
    assert fig["one_step_joint_pos_cm"] == pytest.approx(5.0, abs=1e-3)
    assert fig["one_step_hand_cm"] == pytest.approx(5.0, abs=1e-3)
    # the hand moved 5 cm, the predicted sword did not: its hilt is 50 mm off the grip
    assert fig["one_step_sword_in_hand_mm_mean"] == pytest.approx(50.0, abs=0.05)


def test_held_out_segments_follow_the_mask():
    take = small_take(T=120)
    ds = Dataset.from_takes([take], report=lambda *a: None)
    mask = (ds.row >= 40) & (ds.row < 70) | (ds.row >= 100)
    segments = ev.held_out_segments(ds, mask)
    assert [(s.frames[0], s.frames[-1]) for s in segments] == [(34, 70), (94, 119)]
    np.testing.assert_array_equal(segments[0].joints, take.joints[34:71])


def still_take(T=60, tip_from=(0.0, 2.4, 1.35), tip_to=(0.0, -0.6, 1.35), sword=None):
    """The character standing still (row 0 of ``small_take``), the attacker blade moving in
    a straight line with its tip from ``tip_from`` to ``tip_to`` (world = root: the
    character's right is +x, forward +y), pointing along its motion; ``sword``: the
    character's blade (hilt, tip) held fixed, if given."""
    base = small_take(T=8)
    tip = np.linspace(tip_from, tip_to, T)
    along = np.subtract(tip_to, tip_from) / np.linalg.norm(np.subtract(tip_to, tip_from))
    attacker = np.stack([tip - 0.9 * along, tip], axis=1)
    blade = np.tile(base.sword[0], (T, 1, 1)) if sword is None else np.tile(sword, (T, 1, 1))
    return Take(name="still", fps=30.0, joint_names=base.joint_names, parents=base.parents,
                rest=base.rest, lengths=base.lengths, roles=dict(ROLES),
                joints=np.repeat(base.joints[:1], T, axis=0), armature=base.armature[:1].repeat(T, 0),
                sword=blade, sword_normal=np.tile([1.0, 0.0, 0.0], (T, 1)), attacker=attacker,
                frames=np.arange(T, dtype=float)).validate()


def test_detect_strikes_direction_and_stab():
    from swordblock_addon.core.evaluation import metrics
    centre = np.array([0.0, 0.0, 1.35])
    right = still_take(tip_from=centre + [2.0, 0.6, 0.0], tip_to=centre + [-0.3, 0.0, 0.0])
    over = still_take(tip_from=centre + [0.0, 0.6, 2.0], tip_to=centre + [0.0, 0.0, -0.3])
    stab = still_take()
    for take, degrees, is_stab in ((right, 0.0, False), (over, 90.0, False), (stab, None, True)):
        found = metrics.detect_strikes(take)
        assert len(found) == 1
        assert found[0]["stab"] is is_stab
        # core/body's window: from 0.8 s (24 rows) before the tip comes within 1 m of the
        # centre to the end (it stays within 1 m)
        d = np.linalg.norm(take.attacker[:, 1] - centre, axis=1)
        assert found[0]["start"] == max(np.flatnonzero(d < 1.0)[0] - 24, 0)
        assert found[0]["stop"] == take.num_frames
        if degrees is not None:
            assert math.degrees(found[0]["theta"]) == pytest.approx(degrees, abs=3.0)


def test_strike_blocked_in_front_and_not_behind_or_aside():
    from swordblock_addon.core.evaluation import metrics
    # a blade across the stab's path 60 cm in front of the chest: met long before the body
    front = still_take(sword=[[-0.4, 0.6, 1.35], [0.4, 0.6, 1.35]])
    # the same blade 30 cm behind the chest: the tip is in the body first
    behind = still_take(sword=[[-0.4, -0.3, 1.35], [0.4, -0.3, 1.35]])
    # held out to the side: never met
    aside = still_take(sword=[[1.5, 0.0, 1.0], [1.5, 0.0, 1.9]])
    got = [bool(metrics.strike_outcomes_for(t, t.joints, t.sword)[0]) for t in (front, behind, aside)]
    assert got == [True, False, False]
    fig = ev.evaluate(Oracle(front), None, takes=[front], report=console.quiet)
    assert fig["strikes"] == 1 and fig["stabs"] == 1 and fig["block_rate"] == 1.0


def test_robustness_short_run():
    take = still_take()
    fig = ev.robustness(Oracle(take), take, minutes=0.25, seed=3, report=console.quiet)
    json.dumps(fig)
    assert fig["ok"] and fig["problems"] == []
    assert fig["finite"] and fig["max_bone_stretch_m"] < 1e-9
    assert fig["guard_distance_cm"] == pytest.approx(0.0, abs=1e-3)
    assert fig["strikes"] >= 3 and fig["steps"] == 450
    # a character that stands 10 cm off its guard is not back in guard
    off = ev.robustness(Oracle(take, shift=(0.0, 0.1, 0.0)), take, minutes=0.25, seed=3,
                        report=console.quiet)
    assert not off["ok"] and "from guard" in off["problems"][0]
    assert off["guard_distance_cm"] == pytest.approx(10.0, abs=1e-3)
    assert off["max_bone_stretch_m"] < 1e-9


def test_model_that_does_not_fit_is_refused():
    from swordblock_addon.core.errors import SwordBlockError
    model = Oracle(small_take())
    with pytest.raises(SwordBlockError, match="fps differ"):
        ev.evaluate(model, None, takes=[small_take(fps=60.0)], report=console.quiet)
    with pytest.raises(SwordBlockError, match="give a dataset or takes"):
        ev.evaluate(model, None, report=console.quiet)


def test_sequence_block_rate_of_stabs_against_a_blade_in_front_or_aside():
    from swordblock_addon.core.generate.strikes import StrikeSpec
    stabs = [(0.5, StrikeSpec(kind="stab", duration=0.5, reach=0.8)),
             (3.0, StrikeSpec(kind="stab", height=-0.1, duration=0.4, reach=0.8))]
    # the character never moves (the still oracle); its blade is across the front or aside
    front = still_take(T=20, sword=[[0.0, 0.45, 1.0], [0.0, 0.45, 1.6]])
    aside = still_take(T=20, sword=[[1.5, 0.0, 1.0], [1.5, 0.0, 1.9]])
    got_front = ev.sequence_block_rate(Oracle(front), front, stabs)
    got_aside = ev.sequence_block_rate(Oracle(aside), aside, stabs)
    assert got_front["stabs"] == got_front["strikes"] == 2
    assert got_front["block_rate"] == 1.0 and got_aside["block_rate"] == 0.0


@pytest.fixture(scope="module")
def bundled_rates():
    """The bundled model on the demo's test strikes (8 directions twice, 4 stabs)."""
    import os

    from swordblock_addon.core.generate.sparring import generate_session
    from swordblock_addon.core.model.file import Model, bundled_model_path
    if not os.path.isfile(bundled_model_path()):
        pytest.skip("no bundled model (swordblock_addon/assets/model.onnx)")
    guard, _ = generate_session(0.2, 0)
    rates = ev.sequence_block_rate(Model.load(bundled_model_path()), guard, ev.demo_strikes())
    assert rates["strikes"] == 20
    return rates


def test_bundled_model_blocks_cuts_from_every_direction(bundled_rates):
    """Issue 6's bar per direction: at least 85% in every direction bin."""
    assert min(bundled_rates["block_rate_by_direction"]) >= 0.85, bundled_rates


def test_bundled_model_blocks_95_percent_of_the_demo_strikes(bundled_rates):
    """Issue 6's bar overall (the 4 stabs included: the session parries them upright)."""
    assert bundled_rates["block_rate"] >= 0.95, bundled_rates


def test_fast_strike_met_between_frames_counts_as_blocked():
    from swordblock_addon.core.evaluation import body, metrics
    # 27 cm a frame: the tip is 4 cm short of the blade at frame 7 and in the body at frame 8
    take = still_take(T=12, sword=[[0.0, 0.45, 1.0], [0.0, 0.45, 1.6]])
    tip_y = take.attacker[:, 1, 1]
    assert tip_y[7] - 0.45 > body.CONTACT and tip_y[8] < 0.45
    per_frame = body.strike_outcomes(take, [(0, 12)])[0]
    assert per_frame[0] is False and per_frame[1] == per_frame[2] == 8
    blocked, contact, hit = metrics.strike_results(take, [(0, 12)])[0]
    # the tip comes within CONTACT of the blade at y = 0.48: row (2.4 - 0.48) / (3.0 / 11)
    assert blocked and contact == pytest.approx((2.4 - 0.45 - body.CONTACT) / (3.0 / 11), abs=0.1)
    assert hit > contact


def test_compare_side_by_side(tmp_path):
    take = small_take()
    table = ev.compare({"exact": Oracle(take), "off": Oracle(take, shift=(0.02, 0.0, 0.0))},
                       None, takes=[take], report=console.quiet)
    json.dumps(table)
    assert table["models"] == ["exact", "off"]
    row = table["table"]["one_step_joint_pos_cm"]
    assert row["exact"] == pytest.approx(0.0, abs=1e-3) and row["off"] == pytest.approx(2.0, abs=1e-3)
    assert table["better"]["one_step_joint_pos_cm"] == "exact"
    lines = ev.format_table(table)
    assert "exact" in lines[0] and any(line.startswith("one-step joint position") for line in lines)
    paths = ev.write_evaluation_report(table, tmp_path, name="cmp")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cmp.json", "cmp_directions.png"]
    assert json.loads(open(paths[0]).read())["better"]["one_step_joint_pos_cm"] == "exact"


def test_evaluate_section_uses_the_shared_paths_and_shows_the_block_rate(scene):
    """blender/evaluate (real bpy): the paths are scene.swordblock's, and the panel shows
    the block rate as its headline."""
    from types import SimpleNamespace

    import bpy

    from swordblock_addon.blender import evaluate as bl_evaluate

    props = scene.swordblock_evaluate
    assert not bpy.ops.swordblock.evaluate.poll()
    scene.swordblock.model_path = "/tmp/m.onnx"
    scene.swordblock.dataset_path = "/tmp/d.npz"
    assert bpy.ops.swordblock.evaluate.poll()
    assert bl_evaluate._params(scene) == ("/tmp/m.onnx", "/tmp/d.npz")

    calls = []

    class Layout:
        def __getattr__(self, name):
            return lambda *a, **k: calls.append((name, a, k)) or Layout()

    def labels():
        calls.clear()
        bl_evaluate.SWORDBLOCK_PT_evaluate.draw(SimpleNamespace(layout=Layout()), bpy.context)
        return [k.get("text") for name, _, k in calls if name == "label"]

    assert labels() == []                                    # nothing evaluated yet
    props.block_rate, props.summary = 0.96, "first line\nsecond line"
    assert labels() == ["Blocks 96% of strikes", "first line", "second line"]
    props.block_rate = -1.0
    assert labels()[0] == "No strikes to block in the held-out takes"
    drawn = [(a[0], a[1]) for name, a, _ in calls if name == "prop"]
    assert drawn == [(scene.swordblock, "model_path"), (scene.swordblock, "dataset_path")]


def test_strike_track_uses_the_blade_length_given():
    sequence = ev.random_strikes(4.0, 1)
    times = np.arange(0, 4.0, 1 / 30)
    centre = np.array([0.0, 0.0, 1.3])
    for blade in (0.9, 0.7):
        track = ev.strike_track(sequence, centre, times, blade=blade)
        np.testing.assert_allclose(np.linalg.norm(track[:, 1] - track[:, 0], axis=-1), blade,
                                   rtol=1e-9)
    np.testing.assert_array_equal(ev.strike_track(sequence, centre, times),
                                  ev.strike_track(sequence, centre, times, blade=0.9))


def test_recorded_strikes_are_the_keyed_record_in_rows():
    from swordblock_addon.core.evaluation import metrics
    take = still_take(T=40)
    # rows at scene frames 10, 11.5, 13, ... (a 45 fps scene sampled at 30 fps)
    take.frames = 10.0 + 1.5 * np.arange(40)
    assert metrics.recorded_strikes(take) is None            # no record: detection
    assert metrics.take_strikes(take) == metrics.detect_strikes(take)
    take.source = {"strikes": [
        {"start": 8.0, "stop": 20.0, "theta": 1.0, "stab": False},     # starts before row 0
        {"start": 14.0, "stop": 25.0, "theta": 2.0, "stab": True},
        {"start": 30.0, "stop": 69.5, "theta": 3.0, "stab": False},    # ends past the last
        {"start": 60.0, "stop": 75.0, "theta": 4.0, "stab": False}]}   # ... by more than a row
    # 14.0 lies between rows 2 (13.0) and 3 (14.5): start row 2; 25.0 is row 10: stop 11
    # 30.0 is between rows 13 (29.5) and 14: start 13; 69.5 is a frame past the last row
    # (39, at 68.5), less than a row: stop at the end
    assert metrics.take_strikes(take) == [
        {"start": 2, "stop": 11, "theta": 2.0, "stab": True},
        {"start": 13, "stop": 40, "theta": 3.0, "stab": False}]


def test_jitter_of_held_rows_is_left_out():
    from swordblock_addon.core.evaluation import metrics
    # one joint: x = t^2 / 2 at 10 fps for 5 rows (acceleration 1 m/s^2 everywhere), then
    # the last pose held for 5 rows
    t = np.arange(5) / 10.0
    x = np.concatenate([t ** 2 / 2, np.full(5, t[-1] ** 2 / 2)])
    p = np.zeros((10, 1, 3))
    p[:, 0, 0] = x
    held = metrics.held_rows(p)
    np.testing.assert_array_equal(held, [False] * 4 + [True] * 6)
    assert metrics.jitter(p, 10.0, skip=held) == pytest.approx(1.0)    # rows 1, 2
    # all rows: 1, 1, 1 (rows 1-3), then row 4 turns the velocity of 0.35 m/s to 0:
    # -0.35 m/s over 0.1 s = 3.5 m/s^2 (row 4: x3 - 2 x4 + x4 = x3 - x4), then zeros
    assert metrics.jitter(p, 10.0) == pytest.approx((3 * 1.0 + 3.5) / 8)
    assert metrics.jitter(p[4:], 10.0, skip=metrics.held_rows(p[4:])) is None


def test_strike_paths_of_a_generated_session_go_through():
    """A slice of a generated session is judged on the session's through path over its rows
    (regenerated from its source); one whose attacker the generator does not give back (made
    by another version) and a take of no session on their recorded attacker."""
    import dataclasses

    from swordblock_addon.core.generate.sparring import generate_session
    take, info = generate_session(0.3, 3)
    part = take.slice(100, 300)
    np.testing.assert_array_equal(ev.strike_paths(part), info.attacker_through[100:300])
    assert not np.allclose(info.attacker_through[100:300], part.attacker)
    other = dataclasses.replace(part, attacker=part.attacker + 1e-3)
    np.testing.assert_array_equal(ev.strike_paths(other), other.attacker)
    plain = small_take()
    np.testing.assert_array_equal(ev.strike_paths(plain), plain.attacker)
