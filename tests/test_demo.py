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
    assert action.name.endswith("SwordBlock")             # the bake, not the session's
    bag = action.layers[0].strips[0].channelbag(arm.animation_data.action_slot)
    keyed = {fc.data_path for fc in bag.fcurves}
    assert any("rotation_quaternion" in p for p in keyed)
    last = max(fc.keyframe_points[-1].co[0] for fc in bag.fcurves)
    assert last == scene.frame_end
    a_bag = attacker.animation_data.action.layers[0].strips[0].channelbag(
        attacker.animation_data.action_slot)
    loc = [fc for fc in a_bag.fcurves if fc.data_path == "location"]
    assert len(loc) == 3 and len(loc[0].keyframe_points) == scene.frame_end - scene.frame_start + 1
    assert scene.camera is not None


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
