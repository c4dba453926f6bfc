"""core/metrics against hand-worked cases (no bpy)."""

import json
import math

import numpy as np
import pytest

from swordblock_addon.core.evaluation import metrics


def rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_axis(axis, angle):
    """Rodrigues' formula, written out independently of the code under test."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def test_equal_motion_has_zero_errors():
    rng = np.random.default_rng(1)
    joints = np.tile(np.eye(4), (5, 3, 1, 1))
    joints[..., :3, 3] = rng.normal(size=(5, 3, 3))
    sword = rng.normal(size=(5, 2, 3))
    errors = metrics.pose_errors(joints, sword, joints.copy(), sword.copy())
    figures = metrics.error_figures([errors], "rollout")
    assert figures["rollout_joint_pos_cm"] == 0.0
    assert figures["rollout_joint_angle_deg"] == pytest.approx(0.0, abs=1e-6)
    assert figures["rollout_sword_tip_cm"] == 0.0


def test_known_offset_gives_that_error_in_cm():
    joints = np.tile(np.eye(4), (4, 2, 1, 1))
    moved = joints.copy()
    moved[..., :3, 3] += [0.03, 0.0, 0.04]                 # 5 cm (3-4-5)
    sword = np.zeros((4, 2, 3))
    sword[:, 1] = [0.0, 1.0, 0.0]
    sword_moved = sword.copy()
    sword_moved[:, 1, 2] += 0.02                           # tip 2 cm up
    figures = metrics.error_figures([metrics.pose_errors(moved, sword_moved, joints, sword)], "x")
    assert figures["x_joint_pos_cm"] == pytest.approx(5.0)
    assert figures["x_joint_pos_cm_p95"] == pytest.approx(5.0)
    assert figures["x_sword_tip_cm"] == pytest.approx(2.0)
    assert figures["x_joint_angle_deg"] == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("degrees", [0.001, 1.0, 30.0, 90.0, 179.0])
def test_angle_of_known_rotation(degrees):
    base = rot_axis([0.3, -0.5, 0.8], 1.1)
    turned = base @ rot_axis([1.0, 2.0, -0.5], math.radians(degrees))
    got = math.degrees(float(metrics.rotation_angles(turned, base)))
    assert got == pytest.approx(degrees, rel=1e-6, abs=1e-7)
    # the same from the X and Y axes, with the matrices scaled as a scaled armature's are
    got_axes = math.degrees(float(metrics.axes_angles(
        2.0 * turned[:, 0], 2.0 * turned[:, 1], base[:, 0], base[:, 1])))
    assert got_axes == pytest.approx(degrees, rel=1e-6, abs=1e-6)


def test_jitter_of_constant_acceleration():
    fps = 30.0
    t = np.arange(20) / fps
    a = np.array([0.0, 3.0, 4.0])                          # |a| = 5 m/s^2
    pos = 0.5 * a * t[:, None] ** 2 + [1.0, 2.0, 3.0]
    motion = np.stack([pos, pos + 0.1], axis=1)            # two joints, same acceleration
    assert metrics.jitter(motion, fps) == pytest.approx(5.0)
    assert metrics.jitter(np.zeros((10, 2, 3)), fps) == 0.0
    assert metrics.jitter(motion[:2], fps) is None


def test_direction_bins_are_centred_on_multiples_of_45_degrees():
    deg = np.array([0.0, 22.4, 22.6, 90.0, 180.0, 337.4, 337.6, 359.9])
    got = metrics.direction_bins(np.radians(deg))
    assert got.tolist() == [0, 0, 1, 2, 4, 7, 0, 0]


def test_block_rates_overall_and_by_direction():
    theta = np.radians([0, 5, 90, 90, 90, 180, 270])
    blocked = [True, False, True, True, False, True, True]
    rates = metrics.block_rates(theta, blocked)
    assert rates["block_rate"] == pytest.approx(5 / 7)
    assert rates["strikes"] == 7
    assert rates["block_rate_by_direction"] == [0.5, None, pytest.approx(2 / 3), None, 1.0,
                                                None, 1.0, None]
    assert rates["strikes_by_direction"] == [2, 0, 3, 0, 1, 0, 1, 0]
    json.dumps(rates)
    empty = metrics.block_rates([], [])
    assert empty["block_rate"] is None and empty["strikes"] == 0


def test_sword_in_hand_error_in_metres():
    hand = np.eye(4)
    hand[:3, :3] = rot_z(math.pi / 2)
    hand[:3, 3] = [1.0, 0.0, 1.0]
    joints = np.stack([np.stack([np.eye(4), hand])] * 3)   # (3 frames, 2 joints)
    grip = hand[:3, :3] @ [0.0, 0.1, 0.0] + hand[:3, 3]    # 10 cm along the hand's Y
    sword = np.zeros((3, 2, 3))
    sword[:, 0] = grip
    sword[1, 0] += [0.0, 0.0, 0.002]                       # 2 mm off in frame 1
    offset = metrics.grip_offset(joints[0], sword[0], 1)
    np.testing.assert_allclose(offset, [0.0, 0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(metrics.sword_in_hand(joints, sword, 1, offset), [0, 0.002, 0],
                               atol=1e-12)


def test_polar_plot_writes_a_png(tmp_path):
    path = tmp_path / "polar.png"
    metrics.polar_plot({"direction": [1, 0.9, None, 0.5, 1, 1, 1, 0.2],
                        "mlp": [0.8] * 8}, path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["polar.png"]


def test_grip_offset_full_and_rigid():
    """The full matrix's local offset (sword_in_hand applies it) and the rigid one (a
    prediction's orthonormal axes apply it) agree for an unscaled hand, and differ by the
    scale for a scaled one."""
    rng = np.random.default_rng(5)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    hand = np.eye(4)
    hand[:3, :3], hand[:3, 3] = q, (0.3, 0.2, 1.1)
    joints = np.stack([np.eye(4), hand])
    sword = np.array([[0.35, 0.25, 1.0], [0.9, 0.3, 1.4]])
    full = metrics.grip_offset(joints, sword, 1)
    rigid = metrics.grip_offset(joints, sword, 1, rigid=True)
    np.testing.assert_allclose(rigid, full, atol=1e-12)
    np.testing.assert_allclose(q @ rigid + hand[:3, 3], sword[0], atol=1e-12)
    joints[1, :3, :3] *= 0.01                                   # a centimetre rig
    np.testing.assert_allclose(metrics.grip_offset(joints, sword, 1), full * 100, rtol=1e-9)
    np.testing.assert_allclose(metrics.grip_offset(joints, sword, 1, rigid=True), rigid,
                               atol=1e-12)
    assert not hasattr(metrics, "_max")


def test_polar_figure_counts_no_strikes_and_layout():
    """Each bar is labelled with blocked/strikes outside the bars; a bin with no strikes is a
    hatched wedge (with its legend entry), unlike a bin whose strikes were all missed; the
    character's right is at 0 degrees and its left at 180; the legend stays off the disc."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = metrics.polar_figure({"direction": [1.0, 0.5, None, 0.0, 1.0, 1.0, 1.0, 0.5],
                                "mlp": [1.0, 0.75, 0.5, 0.2, 1.0, 1.0, 1.0, 0.5]},
                               counts={"direction": [3, 4, 0, 5, 1, 1, 1, 2],
                                       "mlp": [3, 4, 2, 5, 1, 1, 1, 2]})
    ax = fig.axes[0]
    labels = [t for t in ax.texts if t.get_gid() == "count"]
    assert [t.get_text() for t in labels] == ["3/3", "2/4", "none", "0/5", "1/1", "1/1", "1/1",
                                              "1/2", "3/3", "3/4", "1/2", "1/5", "1/1", "1/1",
                                              "1/1", "1/2"]
    assert all(t.get_position()[1] > 1.0 for t in labels)            # outside every bar
    bars = [p for p in ax.patches if p.get_gid() in ("strikes", "blocked", "no-strikes")]
    assert max(p.get_height() for p in bars) <= 1.0
    empty = [p for p in bars if p.get_gid() == "no-strikes"]
    assert len(empty) == 1 and empty[0].get_hatch()                   # direction's bin 2 only
    assert abs(empty[0].get_x() + empty[0].get_width() / 2 - math.pi / 2) < math.pi / 8
    missed = [p for p in bars if p.get_gid() == "strikes"
              and abs(p.get_x() + p.get_width() / 2 - 3 * math.pi / 4) < math.pi / 8]
    assert missed and not any(p.get_hatch() for p in missed)          # 0/5: pale, not hatched
    names = [t.get_text() for t in ax.get_xticklabels()]
    assert names[0] == "character's\nright" and names[4] == "character's\nleft"
    assert names[2] == "overhead"
    legend = fig.legends[0]
    assert [t.get_text() for t in legend.get_texts()] == ["direction", "mlp", "no strikes"]
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    disc = ax.get_tightbbox(renderer)                                  # with the tick labels
    assert legend.get_window_extent(renderer).y1 < disc.y0
    assert fig.texts and all(t.get_window_extent(renderer).y0 > disc.y1 for t in fig.texts)


def test_polar_figure_without_counts_labels_rates():
    fig = metrics.polar_figure([1.0, None, 0.5, 0.0, 1.0, 1.0, 1.0, 0.25])
    labels = [t.get_text() for t in fig.axes[0].texts if t.get_gid() == "count"]
    assert labels == ["100%", "none", "50%", "0%", "100%", "100%", "100%", "25%"]
