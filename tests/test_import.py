"""Mocap import (blender.mocap_import) on the two shared BVH files, a small hand-written BVH
in metres and an FBX round trip: units, frame rate, frame range, auto roles, and bad files
that leave the scene as it was."""

import pytest
from conftest import BANDAI, CMU, mocap_file

from swordblock_addon.core.errors import SwordBlockError

bpy = pytest.importorskip("bpy")

from swordblock_addon.blender.setup import mocap_import
from swordblock_addon.core.motion import bvh

TINY = """HIERARCHY
ROOT hips
{
  OFFSET 0 0.9 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT spine
  {
    OFFSET 0 0.5 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 0.4 0
    }
  }
}
MOTION
Frames: 10
Frame Time: 0.0166667
""" + "".join(f"0 0.9 {0.01 * i} 0 0 0 0 {i} 0\n" for i in range(10))


def file_facts(path):
    """Frame count and frame rate written in a BVH file's MOTION header."""
    text = open(path).read().split("MOTION", 1)[1].split()
    return int(text[text.index("Frames:") + 1]), 1.0 / float(text[text.index("Time:") + 1])


def pose_height(arm, frame):
    bpy.context.scene.frame_set(frame)
    zs = [(arm.matrix_world @ v).z for pb in arm.pose.bones for v in (pb.head, pb.tail)]
    return min(zs), max(zs)


def state(scene):
    """What an import may change: objects, actions, armatures, meshes, fps, frame range."""
    return (sorted(o.name for o in bpy.data.objects), sorted(a.name for a in bpy.data.actions),
            sorted(a.name for a in bpy.data.armatures), sorted(m.name for m in bpy.data.meshes),
            scene.render.fps, scene.render.fps_base, scene.frame_start, scene.frame_end,
            scene.frame_current, scene.swordblock.armature)


@pytest.fixture(scope="module")
def imported(addon, tmp_path_factory):
    """Each shared BVH imported once into a fresh scene: facts read right after import."""
    out = {}
    for key, path in (("cmu", CMU), ("bandai", BANDAI)):
        if not path.is_file():
            continue
        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene
        messages = []
        arms = mocap_import.import_mocap(scene, [path], report=lambda *m, into=messages: into.append(m))
        arm = arms[0]
        s = scene.swordblock
        out[key] = dict(
            count=len(arms), name=arm.name, fps=scene.render.fps / scene.render.fps_base,
            fps_base=scene.render.fps_base, range=(scene.frame_start, scene.frame_end),
            action=tuple(arm.animation_data.action.frame_range), height=pose_height(arm, 1),
            armature=s.armature.name, joints=[j.name for j in s.joints],
            roles=(s.left_foot, s.right_foot, s.centre, s.hand), bones=len(arm.data.bones),
            messages=messages)
    bpy.ops.wm.read_homefile(use_empty=True)
    return out


def facts(imported, key, path):
    mocap_file(path)
    return imported[key]


def test_cmu_units_fps_range_roles(imported):
    f = facts(imported, "cmu", CMU)
    frames, fps = file_facts(CMU)
    assert f["count"] == 1 and f["bones"] == 100
    assert fps == pytest.approx(60, abs=0.01)
    assert f["fps"] == pytest.approx(60.0) and f["fps_base"] == 1.0
    assert f["range"] == (1, frames) and f["action"] == (1.0, float(frames))
    low, high = f["height"]
    assert high - low == pytest.approx(1.71, abs=0.06)  # metres, not centimetres
    assert -0.05 < low < 0.2  # standing on the floor (root positions relative to OFFSET)
    assert f["armature"] == f["name"]
    assert f["roles"] == ("CC_Base_L_Foot", "CC_Base_R_Foot", "CC_Base_Spine02", "CC_Base_R_Hand")
    expect = {"CC_Base_Hip", "CC_Base_Pelvis", "CC_Base_Waist", "CC_Base_Spine01",
              "CC_Base_Spine02", "CC_Base_NeckTwist01", "CC_Base_NeckTwist02", "CC_Base_Head"} | {
        f"CC_Base_{s}_{p}" for s in "LR"
        for p in ("Clavicle", "Upperarm", "Forearm", "Hand", "Thigh", "Calf", "Foot")}
    assert set(f["joints"]) == expect and 20 <= len(f["joints"]) <= 24
    for word in ("Twist0", "Toe", "Index", "Thumb", "Mid", "Pinky", "Ring", "Share", "Breast"):
        assert not [j for j in f["joints"] if word in j and "Neck" not in j]


def test_bandai_units_fps_range_roles(imported):
    f = facts(imported, "bandai", BANDAI)
    frames, fps = file_facts(BANDAI)
    assert f["fps"] == pytest.approx(30.0) and f["fps_base"] == 1.0
    assert f["range"] == (1, frames) and f["action"] == (1.0, float(frames))
    low, high = f["height"]
    assert high - low == pytest.approx(1.41, abs=0.05)
    assert -0.05 < low < 0.1
    assert f["roles"] == ("Foot_L", "Foot_R", "Chest", "Hand_R")
    expect = {"Hips", "Spine", "Chest", "Neck", "Head"} | {
        f"{p}_{s}" for s in "LR"
        for p in ("Shoulder", "UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot")}
    assert set(f["joints"]) == expect  # joint_Root (static, at the floor) and toes left out


def test_header_scale_and_root_convention():
    cmu = bvh.read_bvh_header(mocap_file(CMU))
    assert cmu.scale == 0.01 and cmu.root_relative and len(cmu.joints) == 100
    bandai = bvh.read_bvh_header(mocap_file(BANDAI))
    assert bandai.scale == 0.01 and not bandai.root_relative and len(bandai.joints) == 22


def test_operator_imports_several_files(scene, tmp_path):
    tiny = tmp_path / "tiny.bvh"
    tiny.write_text(TINY)
    bandai = mocap_file(BANDAI)
    result = bpy.ops.swordblock.import_mocap(
        directory=str(bandai.parent), files=[{"name": bandai.name}], filepath=str(bandai))
    assert result == {'FINISHED'}
    assert scene.render.fps == 30
    # A second import at 60 fps is rescaled to the scene's 30 fps; metres stay metres.
    arms = mocap_import.import_mocap(scene, [tiny], report=lambda *m: None)
    assert len(arms) == 1 and scene.render.fps == 30
    start, end = arms[0].animation_data.action.frame_range
    assert end - start == pytest.approx(9 * 30 / 60, abs=0.01)
    assert scene.frame_end == 402
    low, high = pose_height(arms[0], 1)
    assert high == pytest.approx(1.8, abs=1e-4) and low == pytest.approx(0.9, abs=1e-4)
    assert scene.swordblock.armature.name == "bandai_slash_normal_001"  # roles kept


def test_fbx_round_trip(scene, tmp_path):
    mocap_import.import_mocap(scene, [mocap_file(BANDAI)], report=lambda *m: None)
    fbx = tmp_path / "bandai.fbx"
    bpy.ops.export_scene.fbx(filepath=str(fbx), object_types={'ARMATURE'}, bake_anim=True,
                             add_leaf_bones=False)
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    arms = mocap_import.import_mocap(scene, [fbx], report=lambda *m: None)
    assert len(arms) == 1
    assert scene.render.fps / scene.render.fps_base == pytest.approx(30.0)
    assert scene.swordblock.hand == "Hand_R" and scene.swordblock.left_foot == "Foot_L"
    low, high = pose_height(arms[0], 1)
    assert high - low == pytest.approx(1.41, abs=0.05)


BROKEN = {
    "not a bvh": ("hello\n", "not a BVH file"),
    "no motion": (TINY.split("MOTION")[0], "no MOTION section"),
    "short line": (TINY.replace("0 0.9 0.05 0 0 0 0 5 0", "0 0.9 0.05 0 0"),
                   r"line 24: 5 values for 9 channels"),
    "few frames": (TINY.replace("Frames: 10", "Frames: 12"), "says 12 frames but has 10"),
    "unclosed": (TINY.replace("  }\n}\nMOTION", "  }\nMOTION"), "not closed"),
    "bad offset": (TINY.replace("OFFSET 0 0.5 0", "OFFSET 0 x 0"), "OFFSET needs 3 finite numbers"),
    "bad frame time": (TINY.replace("Frame Time: 0.0166667", "Frame Time: 0"), "frame time"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_malformed_bvh_changes_nothing(scene, tmp_path, case):
    text, message = BROKEN[case]
    path = tmp_path / "broken.bvh"
    path.write_text(text)
    before = state(scene)
    with pytest.raises(SwordBlockError, match=message):
        mocap_import.import_mocap(scene, [path])
    assert state(scene) == before


def test_importer_failure_removes_earlier_files(scene, tmp_path):
    good = tmp_path / "good.bvh"
    good.write_text(TINY)
    bad = tmp_path / "bad.fbx"  # no check of ours reads FBX: Blender's importer fails on it
    bad.write_bytes(b"Kaydara FBX Binary  \x00\x1a\x00" + b"\x00" * 40)
    scene.render.fps = 24
    before = state(scene)
    with pytest.raises(SwordBlockError, match="Could not import 'bad.fbx'"):
        mocap_import.import_mocap(scene, [good, bad])
    assert state(scene) == before


def test_missing_and_foreign_files(scene, tmp_path):
    before = state(scene)
    with pytest.raises(SwordBlockError, match="Mocap file not found"):
        mocap_import.import_mocap(scene, [tmp_path / "nope.bvh"])
    (tmp_path / "clip.txt").write_text("x")
    with pytest.raises(SwordBlockError, match=r"\.bvh, \.fbx"):
        mocap_import.import_mocap(scene, [tmp_path / "clip.txt"])
    (tmp_path / "binary.bvh").write_bytes(b"\xff\xfe\x00HIERARCHY")
    with pytest.raises(SwordBlockError, match="not text"):
        mocap_import.import_mocap(scene, [tmp_path / "binary.bvh"])
    with pytest.raises(RuntimeError, match="Mocap file not found"):
        bpy.ops.swordblock.import_mocap(filepath=str(tmp_path / "nope.bvh"))
    assert state(scene) == before
