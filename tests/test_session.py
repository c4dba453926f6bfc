"""The generated sparring session: blocks, rig integrity, determinism, and its Blender build."""

import json
import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.evaluation.body import Body, inside_body, strike_outcomes
from swordblock_addon.core.generate import sparring as session


@pytest.fixture(scope="module")
def generated():
    return session.generate_session(1.0, 7)


def _segment_distance_dense(p0, p1, q0, q1, n=201):
    """Second method for the blade distance: sample both segments densely."""
    s = np.linspace(0.0, 1.0, n)
    a = p0 + s[:, None] * (p1 - p0)
    b = q0 + s[:, None] * (q1 - q0)
    return np.min(np.linalg.norm(a[:, None] - b[None], axis=-1))


def test_rig_is_a_24_joint_humanoid():
    names, parents, rest, lengths = session.rig()
    assert len(names) == 24 and len(set(names)) == 24
    assert all(-1 <= p < j for j, p in enumerate(parents))
    heads = rest[:, :3, 3]
    tails = heads + rest[:, :3, 1] * lengths[:, None]
    assert 1.7 < tails[:, 2].max() < 1.8 and tails[:, 2].min() == pytest.approx(0.02)
    for m in rest:  # proper rotations
        assert np.allclose(m[:3, :3].T @ m[:3, :3], np.eye(3), atol=1e-12)
        assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0)
    roles = session.role_indices()
    # facing -Y: the right hip is at -X, so the root frame's x (left -> right hip) is -X
    assert heads[roles["right_hip"], 0] < 0 < heads[roles["left_hip"], 0]
    assert names[roles["hand"]] == "RightHand"


def test_blocks_before_the_tip_reaches_the_body(generated):
    take, info = generated
    outcomes = strike_outcomes(take, info.windows())
    assert len(outcomes) >= 15
    blocked = [o[0] for o in outcomes]
    assert np.mean(blocked) >= 0.98
    # at each contact row the blades really touch (checked by dense sampling)
    for ev in info.strikes:
        (h, t), (ah, at) = take.sword[ev.contact_row], take.attacker[ev.contact_row]
        assert _segment_distance_dense(h, t, ah, at) < 0.01
    # strikes come from all around the circle, and some are stabs
    cuts = [ev.theta for ev in info.strikes if ev.kind == "cut"]
    quadrants = {int(th // (math.pi / 2)) for th in cuts}
    assert quadrants == {0, 1, 2, 3}


def test_unblocked_tip_would_hit(generated):
    """Without the character's sword the same strikes would land: the attacker tip, carried
    on along its swing, enters the body; so the blocks are what keeps it out."""
    take, info = generated
    body = Body.for_take(take)
    ev = info.strikes[0]
    seg = body.segments(take)[ev.contact_row:ev.contact_row + 1]
    centre = take.joints[ev.contact_row, take.roles["centre"], :3, 3]
    assert inside_body(centre[None], seg, body)[0]
    assert not inside_body((centre + [0.0, -1.0, 0.0])[None], seg, body)[0]


def test_no_bone_stretched_no_nan_feet_planted(generated):
    take, _ = generated
    assert all(np.isfinite(a).all() for a in (take.joints, take.sword, take.attacker))
    heads = take.joints[:, :, :3, 3]
    child = np.arange(1, take.num_joints)
    d = np.linalg.norm(heads[:, child] - heads[:, take.parents[child]], axis=-1)
    assert np.abs(d - d[0]).max() < 1e-6
    rot = take.joints[:, :, :3, :3]
    assert np.abs(np.swapaxes(rot, -1, -2) @ rot - np.eye(3)).max() < 1e-9
    for role in ("left_foot", "right_foot"):
        foot = heads[:, take.roles[role]]
        assert np.abs(foot - foot[0]).max() < 1e-6
    # the sword stays in the hand: hilt fixed in the hand's frame
    hand = take.joints[:, take.roles["hand"]]
    local = np.einsum("tji,tj->ti", hand[:, :3, :3], take.sword[:, 0] - hand[:, :3, 3])
    assert np.abs(local - local[0]).max() < 1e-9
    assert np.allclose(np.linalg.norm(take.sword[:, 1] - take.sword[:, 0], axis=1), 0.9)


def test_same_seed_same_data():
    a, ia = session.generate_session(0.3, 11)
    b, ib = session.generate_session(0.3, 11)
    c, _ = session.generate_session(0.3, 12)
    for key in ("joints", "sword", "sword_normal", "attacker"):
        assert np.array_equal(getattr(a, key), getattr(b, key))
    assert ia.strikes == ib.strikes
    assert not np.allclose(a.attacker, c.attacker)


def test_bad_length():
    with pytest.raises(SwordBlockError, match="positive"):
        session.generate_session(0.0, 1)


def test_build_reproduces_the_take(scene):
    from swordblock_addon.blender.data.sparring import build_session
    from swordblock_addon.blender.scene.take import read_take
    from swordblock_addon.blender.setup.roles import read_roles

    take, info = session.generate_session(0.25, 3)
    arm = build_session(take, scene, info=info, report=lambda *a: None)
    for j, bone in enumerate(arm.data.bones):
        assert np.abs(np.array(bone.matrix_local) - take.rest[j]).max() < 1e-5
    assert scene.render.fps == 30 and scene.frame_start == 1
    assert scene.frame_end == take.num_frames
    back = read_take(scene, read_roles(scene), method="frame_set")
    order = [back.joint_names.index(n) for n in take.joint_names]
    assert np.abs(back.joints[:, order] - take.joints).max() < 1e-4
    assert np.abs(back.sword - take.sword).max() < 1e-4
    assert np.abs(back.attacker - take.attacker).max() < 1e-4
    # the attacker keeps its generated roll too
    scene.frame_set(40)
    rot = np.array(scene.swordblock.attacker.object.matrix_world)[:3, :3]
    assert np.abs(rot - info.attacker_rotation[39]).max() < 1e-4


def test_cli_sample_and_bench(addon, tmp_path, capsys):
    import bpy

    from swordblock_addon import cli

    out, data = tmp_path / "s.blend", tmp_path / "s.npz"
    assert cli.main(["sample", "--minutes", "0.1", "--seed", "2", "--out", str(out),
                     "--dataset", str(data)]) == 0
    assert out.is_file() and data.is_file()
    bpy.ops.wm.open_mainfile(filepath=str(out))
    s = bpy.context.scene.swordblock
    assert s.armature is not None and s.hand == "RightHand" and len(s.joints) == 24
    capsys.readouterr()
    assert cli.main(["bench", "sample", "--json", "--repeat", "1"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["sample_frames_per_s"] > 0
    bpy.ops.wm.read_homefile(use_empty=True)


def test_python_m_sample_exits_cleanly(tmp_path):
    """``python -m swordblock_addon sample`` in a process of its own registers the add-on
    and exits 0 on every supported Blender: on 4.5 a process that exits with the add-on's
    CLI command still registered ends in a segmentation fault."""
    pytest.importorskip("bpy")
    out = tmp_path / "x.blend"
    done = subprocess.run([sys.executable, "-m", "swordblock_addon", "sample", "--minutes", "0.2",
                           "--out", str(out)], cwd=pathlib.Path(__file__).resolve().parents[1],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert out.is_file()


def test_strike_windows_found_from_the_motion(generated):
    from swordblock_addon.core.evaluation.body import strike_windows
    take, info = generated
    found = strike_windows(take)
    assert len(found) == len(info.strikes)
    for (start, stop), ev in zip(found, info.strikes):
        assert start <= ev.contact_row < stop
    blocked = [o[0] for o in strike_outcomes(take, found)]
    assert np.mean(blocked) >= 0.98


def test_through_path_goes_on_where_the_recorded_strike_bounces(generated):
    """``attacker_through`` is the recorded attacker up to each contact, then the same swing
    unstopped: two frames after contact its tip is nearer the chest than the bounced one."""
    take, info = generated
    through = info.attacker_through
    assert through.shape == take.attacker.shape
    for ev in info.strikes:
        c = ev.contact_row
        np.testing.assert_allclose(through[ev.start_row:c + 1], take.attacker[ev.start_row:c + 1],
                                   atol=1e-9)
        centre = take.joints[c, take.roles["centre"], :3, 3]
        assert (np.linalg.norm(through[c + 2, 1] - centre)
                < np.linalg.norm(take.attacker[c + 2, 1] - centre) - 0.05)


def test_strike_record_is_the_generated_strikes(generated):
    """The take's strike record gives back the generator's own strikes in rows (what
    evaluation judges), and a slice keeps those wholly inside it."""
    from swordblock_addon.core.evaluation import metrics
    take, info = generated
    mine = [{"start": e.start_row, "stop": e.stop_row, "theta": e.theta, "stab": e.kind == "stab"}
            for e in info.strikes]
    assert metrics.take_strikes(take) == mine
    a, b = info.strikes[2].start_row - 3, info.strikes[4].stop_row + 2
    inside = [dict(s, start=s["start"] - a, stop=s["stop"] - a) for s in mine[2:5]]
    assert metrics.take_strikes(take.slice(a, b)) == inside


def test_a_blocker_deeper_on_the_path_blocks_the_through_strikes(generated):
    """The recorded attacker bounces off the recorded blade, so a blade moved half a frame of
    the swing deeper along the strike's path is never reached: judged on it most strikes
    would be misses; on the through path (the swing unstopped) every one is met before the
    tip reaches the body, as is the recorded blade."""
    import dataclasses

    from swordblock_addon.core.evaluation import metrics
    take, info = generated
    through = info.attacker_through
    sword = take.sword.copy()
    for ev in info.strikes:
        c = ev.contact_row
        sword[ev.start_row:ev.stop_row] += 0.5 * (through[c + 1] - through[c]).mean(axis=0)
    deep = dataclasses.replace(take, sword=sword)
    windows = info.windows()

    def rate(t):
        return np.mean([o[0] for o in metrics.strike_results(t, windows)])

    assert rate(dataclasses.replace(take, attacker=through)) == 1.0
    assert rate(dataclasses.replace(deep, attacker=through)) == 1.0
    assert rate(deep) < 0.5


def test_median_swing_is_the_sessions_own(generated):
    """The test strikes' speeds are relative to the session's median swing: that of its
    strikes, each random_spec's swing (0.42-0.75 s, median 0.585) stretched so that its
    contact falls on a whole row, by less than a row over the contact fraction."""
    from swordblock_addon.core.evaluation import evaluate
    from swordblock_addon.core.generate.strikes import CONTACT_FRACTION
    take, info = generated
    assert session.median_swing(1.0, 7) == pytest.approx(
        np.median([e.duration for e in info.strikes]))
    m = session.median_swing()
    assert 0.585 < m < 0.585 + 1.0 / (30.0 * CONTACT_FRACTION)
    band = [spec for _, spec in evaluate.band_strikes(1.17)]
    assert [s.kind for s in band].count("cut") == 32 and [s.kind for s in band].count("stab") == 8
    assert all(s.duration == pytest.approx(m / 1.17) for s in band)
