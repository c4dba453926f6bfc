"""``demo --quick`` end to end (a subprocess, about half a minute), its outputs opened and
checked, the Evaluate operator on them, and the evaluate command line."""

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _run(*argv, timeout=600):
    return subprocess.run([sys.executable, "-m", "swordblock_addon", *argv], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    done = _run("demo", "--out", str(out), "--quick")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    progress, results = done.stderr.splitlines(), done.stdout.splitlines()
    # every line is the demo's own: no render lines, temporary file names or EGL warnings
    for line in progress + results:
        assert line.startswith("demo: "), line
    assert any("train direction: epoch 1/" in line and "s left in the demo" in line
               for line in progress)
    assert any("train mlp: done" in line for line in progress)
    assert any(line.startswith("demo: block rate") for line in results)
    assert any(line.startswith("demo: test sequence:") for line in results)
    assert results[-1].startswith("demo: wrote demo.blend") and str(out) in results[-1]
    return out


def test_demo_writes_every_output(demo_dir):
    names = {p.name for p in demo_dir.iterdir()}
    for name in ("demo.blend", "model.onnx", "model.report.json", "model.loss.png",
                 "model_mlp.onnx", "model_mlp.report.json", "dataset.npz", "evaluation.json",
                 "evaluation_directions.png", "contact_sheet.png"):
        assert name in names, name
    assert not [n for n in names if n.startswith(".")], "temporary files left behind"
    for png in ("contact_sheet.png", "evaluation_directions.png", "model.loss.png"):
        assert (demo_dir / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_evaluation_report(demo_dir):
    from swordblock_addon.core.evaluation import evaluate as ev
    from swordblock_addon.core.model.file import Model

    report = json.loads((demo_dir / "evaluation.json").read_text())
    assert report["comparison"]["models"] == ["direction", "mlp"]
    for arch in ("direction", "mlp"):
        fig = report["comparison"]["figures"][arch]
        assert fig["arch"] == arch
        assert fig["rollout_joint_pos_cm"] > 0 and np.isfinite(fig["rollout_joint_pos_cm"])
    assert Model.load(demo_dir / "model_mlp.onnx").arch == "mlp"
    test = report["test_sequence"]
    sequence = ev.demo_strikes()
    assert len(sequence) == 20                         # 2 rounds of 8 cuts and 2 stabs
    assert test["strikes"] == 20 and test["stabs"] == 4
    assert test["strikes_by_direction"] == [2] * 8      # two cuts from each direction
    assert len(test["moments"]) == 20
    core = report["test_sequence_core"]
    assert core["strikes"] == 20 and core["strikes_by_direction"] == [2] * 8
    assert 0.0 <= test["block_rate"] <= 1.0
    robust = report["robustness"]
    assert robust["finite"] and robust["max_bone_stretch_m"] < 1e-4
    assert robust["steps"] == 900                      # 0.5 minutes at 30 fps


def test_demo_blend_opens_with_baked_action_and_attacker_keys(demo_dir, scene):
    import bpy

    bpy.ops.wm.open_mainfile(filepath=str(demo_dir / "demo.blend"))
    scene = bpy.context.scene
    s = scene.swordblock
    arm, sword, attacker = s.armature, s.sword.object, s.attacker.object
    assert arm is not None and arm.type == 'ARMATURE' and sword is not None
    action = arm.animation_data.action
    # the bake, named for the character and its attacker; the session's motion kept aside
    assert action.name == f"{arm.name} blocks {attacker.name}" == \
        "SwordBlock blocks SwordBlock attacker sword"
    assert [(t.name, [st.action.name for st in t.strips], t.mute)
            for t in arm.animation_data.nla_tracks] == [
        ("SwordBlock: previous", ["session_0 motion"], True)]
    bag = action.layers[0].strips[0].channelbag(arm.animation_data.action_slot)
    keyed = {fc.data_path for fc in bag.fcurves}
    assert any("rotation_quaternion" in p for p in keyed)
    last = max(fc.keyframe_points[-1].co[0] for fc in bag.fcurves)
    assert last == scene.frame_end
    # the attacker: its path after the blades met (the contact response) plays, as sparse
    # keys; its strike keys kept in a muted track
    anim = attacker.animation_data
    assert anim.action.name == f"{attacker.name} meets {arm.name}"
    assert [(t.name, [st.action.name for st in t.strips], t.mute)
            for t in anim.nla_tracks] == [
        ("SwordBlock: previous", [f"{attacker.name} strikes"], True)]
    a_bag = anim.action.layers[0].strips[0].channelbag(anim.action_slot)
    loc = [fc for fc in a_bag.fcurves if fc.data_path == "location"]
    assert len(loc) == 3 and 0 < len(loc[0].keyframe_points) < scene.frame_end / 3   # sparse
    assert scene.camera is not None


def test_demo_strikes_are_sparse_keys_within_the_tolerance_of_the_path(demo_dir, scene):
    """The attacker's keys, read back by Blender's own evaluation at sub-frames, against
    core's exact path of the demo's strikes (README: sparse Bezier keys within 1.5 cm)."""
    import bpy
    from mathutils import Quaternion

    from swordblock_addon.blender.demo import GUARD_ROWS, QUICK
    from swordblock_addon.core.evaluation import evaluate as ev
    from swordblock_addon.core.generate import strikes
    from swordblock_addon.core.generate.sparring import generate_session
    from swordblock_addon.core.motion.features import root_frames

    bpy.ops.wm.open_mainfile(filepath=str(demo_dir / "demo.blend"))
    scene = bpy.context.scene
    attacker, blade = scene.swordblock.attacker.object, scene.swordblock.attacker.length
    strip = attacker.animation_data.nla_tracks["SwordBlock: previous"].strips[0]
    assert strip.action.name == f"{attacker.name} strikes"        # the keyed strikes, kept
    bag = strip.action.layers[0].strips[0].channelbag(strip.action_slot)
    assert {(fc.data_path, fc.array_index) for fc in bag.fcurves} == \
        {("location", i) for i in range(3)} | {("rotation_quaternion", i) for i in range(4)}
    loc = [bag.fcurves.find("location", index=i) for i in range(3)]
    rot = [bag.fcurves.find("rotation_quaternion", index=i) for i in range(4)]
    # the exact path: the demo's strikes for the guard it starts from (seed 0)
    take, _ = generate_session(QUICK.minutes, 0)
    guard = take.slice(0, GUARD_ROWS)
    root = root_frames(guard)[0]
    centre = guard.joints[0, guard.roles["centre"], :3, 3]
    sequence = ev.demo_strikes()
    fps = scene.render.fps / scene.render.fps_base
    last = strikes.last_offset(sequence, fps)
    first = scene.frame_start
    assert scene.frame_end == first + last
    sample = strikes.world_sampler(sequence, root, centre, fps, blade=blade, unwind=True)

    def exact(offsets):
        hilt, r = sample(np.asarray(offsets, dtype=np.float64))
        return hilt + blade * r[:, :, 1]

    x = np.arange(0.0, last + 1e-9, 0.125)               # every eighth of a frame
    tips = []
    for f in first + x:
        m = Quaternion([fc.evaluate(f) for fc in rot]).normalized().to_matrix()
        tips.append(np.array([fc.evaluate(f) for fc in loc]) + blade * np.array(m.col[1]))
    dev = np.linalg.norm(np.array(tips) - exact(x), axis=1)
    assert dev.max() < strikes.TOLERANCE + 1e-4, dev.max()
    assert np.linalg.norm(np.diff(exact(x), axis=0), axis=1).max() > 0.05   # real strikes
    # and the object's own evaluation (matrix_world) at sub-frames across the sequence, with
    # the strikes playing instead of the contact response
    anim = attacker.animation_data
    anim.action, anim.action_slot = strip.action, strip.action_slot
    for offset in np.linspace(0.0, last, 97):
        whole = int(np.floor(offset))
        scene.frame_set(first + whole, subframe=float(offset - whole))
        mw = np.array(attacker.matrix_world)
        tip = mw[:3, 3] + blade * mw[:3, 1] / np.linalg.norm(mw[:3, 1])
        assert np.linalg.norm(tip - exact([offset])[0]) < strikes.TOLERANCE + 1e-4
    # a few keys per strike (<= 12 per channel: wind-up, swing, recovery), none elsewhere
    for fc in loc + rot:
        frames = np.array([k.co[0] for k in fc.keyframe_points]) - first
        assert all(k.interpolation == 'BEZIER' for k in fc.keyframe_points)
        counts = []
        for start, spec in sequence:
            a, b = start * fps, (start + spec.total) * fps
            counts.append(int(np.sum((frames >= a - 0.5) & (frames <= b + 0.5))))
            assert 5 <= counts[-1] <= 12, counts         # the five phases and a few more
        inside = np.zeros(len(frames), dtype=bool)
        for start, spec in sequence:
            inside |= (frames >= start * fps - 0.5) & (frames <= (start + spec.total) * fps + 0.5)
        assert np.all(inside[1:-1]) and frames[0] == 0 and frames[-1] == last
        assert len(frames) <= 12 * len(sequence) + 2


def test_evaluate_operator_shows_the_summary(demo_dir, scene):
    import bpy

    panel = bpy.types.SWORDBLOCK_PT_evaluate
    assert panel.bl_parent_id == "SWORDBLOCK_PT_main" and panel.bl_category == "SwordBlock"
    props = scene.swordblock_evaluate
    assert not bpy.ops.swordblock.evaluate.poll()
    scene.swordblock.model_path = str(demo_dir / "model.onnx")
    scene.swordblock.dataset_path = str(demo_dir / "dataset.npz")
    assert bpy.ops.swordblock.evaluate() == {'FINISHED'}
    report = json.loads((demo_dir / "evaluation.json").read_text())
    expected = report["comparison"]["figures"]["direction"]["block_rate"]
    assert props.block_rate == pytest.approx(-1.0 if expected is None else expected, abs=1e-6)
    assert "block rate" in props.summary and "rollout joint position" in props.summary
    scene.swordblock.model_path = str(demo_dir / "missing.onnx")
    with pytest.raises(RuntimeError, match="does not exist"):
        bpy.ops.swordblock.evaluate()
    assert "block rate" in props.summary                  # the last good result stays


def test_evaluate_command_json_and_report(demo_dir, tmp_path):
    done = _run("evaluate", str(demo_dir / "model.onnx"), str(demo_dir / "dataset.npz"),
                "--json", "--report", str(tmp_path / "report"))
    assert done.returncode == 0, done.stderr[-2000:]
    fig = json.loads(done.stdout)
    assert "block_rate" in fig and fig["format"] == "swordblock-evaluation"
    saved = json.loads((tmp_path / "report" / "evaluation.json").read_text())
    assert saved["one_step_joint_pos_cm"] == fig["one_step_joint_pos_cm"]
    assert (tmp_path / "report" / "evaluation_directions.png").is_file()
    bad = _run("evaluate", str(demo_dir / "dataset.npz"), str(demo_dir / "dataset.npz"))
    assert bad.returncode == 1 and bad.stderr.count("\n") == 1 and "error" in bad.stderr


def test_demo_refuses_a_file_as_out_folder(tmp_path):
    target = tmp_path / "file.txt"
    target.write_text("x")
    done = _run("demo", "--out", str(target), "--quick")
    assert done.returncode == 1 and "is a file" in done.stderr and done.stderr.count("\n") == 1
    assert target.read_text() == "x"
