"""Dataset export (blender/export.py): round trips on the shared BVH clips checked against
pose.bones read with mathutils, operator vs API vs command line, appending, bad inputs."""

import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
from mathutils import Matrix, Vector  # noqa: E402

from swordblock_addon import bench, cli
from swordblock_addon.blender.data import export
from swordblock_addon.blender.scene import mapped, take
from swordblock_addon.blender.setup import mocap_import, roles
from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.generate import sparring
from swordblock_addon.core.motion import canonical
from swordblock_addon.core.motion.dataset import Dataset


def _quiet(*_args):
    pass


def _mocap_scene(scene, path):
    """Import, roles by auto-detection, a sword on the hand, a keyed attacker sword."""
    mocap_import.import_mocap(scene, [path], report=_quiet)
    roles.add_sword_to_hand(scene, report=_quiet)
    attacker = bench.key_attacker(scene, scene.frame_start, scene.frame_end)
    scene.swordblock.attacker.kind = 'OBJECT'
    scene.swordblock.attacker.object = attacker
    scene.swordblock.attacker.length = 0.9
    return _mapped(scene)


def _state(scene):
    """What an export must leave as it was."""
    return (sorted(o.name for o in bpy.data.objects), sorted(a.name for a in bpy.data.actions),
            scene.frame_current, [tuple(o.matrix_world.col[3]) for o in scene.objects])


def _root(arm, params):
    """Root frame of the current frame, by hand: feet midpoint, world up, hips made level."""
    def head(role):
        bone = arm.pose.bones[params.joints[params.roles[role]]]
        return (arm.matrix_world @ bone.matrix).translation
    origin = (head("left_foot") + head("right_foot")) / 2
    x = head("right_hip") - head("left_hip")
    x.z = 0.0
    x.normalize()
    z = Vector((0.0, 0.0, 1.0))
    rot = Matrix((x, z.cross(x), z)).transposed()  # columns x, y, z
    return lambda p: rot.transposed() @ (p - origin), rot


def _mapped(scene):
    """The roles of the mapped bones (the export reads a mocap rig through its mapping)."""
    return mapped.mapped_roles(scene.swordblock.armature, roles.read_roles(scene))


def _canonical_hand(sword, local, root_rot, size, axes):
    """The canonical hand's head and its X and Y axes (6,) in a root frame (``local``,
    ``root_rot``) at the retarget's ``size``: it holds the sword object as the generated
    character does, its hilt at the grip point (``GRIP``); of the flat's two sides the one
    nearer ``axes`` (X along the blade either way)."""
    world = sword.matrix_world
    blade = np.array(world.to_3x3().normalized())
    grips = [np.array(root_rot.transposed()) @ blade @ f @ sparring.GRIP_ROTATION.T
             for f in (np.eye(3), np.diag([-1.0, 1.0, -1.0]))]
    grip = min(grips, key=lambda g: np.abs(g[:, :2].T.ravel() - axes).max())
    return size * np.array(local(world.translation)) - grip @ sparring.GRIP, grip[:, :2].T.ravel()


def _check_against_pose_bones(scene, params, ds, step):
    """Dataset rows against an independent computation from pose.bones at a few frames:
    the canonical take is the rig's world scaled by the retarget's size (about a fixed
    centre, so root-frame coordinates scale), the canonical hand holds the sword as the
    generated character does (``GRIP_ROTATION``, either side of the flat, its hilt at
    ``GRIP``)."""
    arm = scene.objects[params.armature]
    sword = scene.objects[params.sword.object]
    layout = ds.layout
    hand = ds.takes[0].roles["hand"]                    # the canonical index
    size = ds.takes[0].source["retarget"]["scale"]
    assert ds.takes[0].joint_names == canonical.JOINT_NAMES
    pos = layout.group("inputs", "joint_pos")
    rot = layout.group("inputs", "joint_rot")
    tips = layout.group("inputs", "sword_tips")
    out_pos = layout.group("outputs", "joint_pos")
    for i in (0, len(ds) // 2, len(ds) - 1):
        t = int(ds.row[i])
        frame = scene.frame_start + step * t
        assert ds.takes[0].frames[t] == frame
        scene.frame_set(frame)
        local, root_rot = _root(arm, params)

        axes = ds.X[i, rot][6 * hand:6 * hand + 6]
        head, got = _canonical_hand(sword, local, root_rot, size, axes)
        assert np.abs(got - axes).max() < 2e-5
        np.testing.assert_allclose(ds.X[i, pos][3 * hand:3 * hand + 3], head, atol=2e-5)
        world = sword.matrix_world
        tip = world.translation + world.col[1].xyz.normalized() * params.sword.length
        np.testing.assert_allclose(ds.X[i, tips][:3], size * np.array(local(tip)), atol=2e-5)
        scene.frame_set(frame + step)  # the output is frame t+1 in the root of frame t
        axes = ds.Y[i, layout.group("outputs", "joint_rot")][6 * hand:6 * hand + 6]
        head, _ = _canonical_hand(sword, local, root_rot, size, axes)
        np.testing.assert_allclose(ds.Y[i, out_pos][3 * hand:3 * hand + 3], head, atol=2e-5)


def test_cmu_round_trip(scene, cmu_bvh, tmp_path):
    params = _mocap_scene(scene, cmu_bvh)
    assert scene.render.fps == 60
    path = tmp_path / "cmu.npz"
    export.export_takes([scene], path, report=_quiet)
    ds = Dataset.load(path)
    assert (ds.X.shape[1], ds.Y.shape[1]) == (315, 297)        # the canonical 24 joints
    T = ds.takes[0].num_frames
    assert T == (scene.frame_end - scene.frame_start) // 2 + 1  # 60 fps sampled at 30
    assert len(ds) == T - 7 and np.all(np.isfinite(ds.X)) and np.all(np.isfinite(ds.Y))
    source = ds.meta["takes"][0]["source"]
    assert source["armature"] == params.armature and source["fps"] == 30.0
    assert source["blender_version"] == bpy.app.version_string and source["scene_fps"] == 60
    _check_against_pose_bones(scene, params, ds, step=2)


def test_bandai_round_trip_operator_cli_and_append(scene, bandai_bvh, tmp_path):
    params = _mocap_scene(scene, bandai_bvh)
    assert scene.render.fps == 30
    api = tmp_path / "api.npz"
    ds = export.export_takes([scene], api, append=True, report=_quiet)  # a new file: created
    assert ds.X.shape == (ds.takes[0].num_frames - 7, 315)
    assert ds.Y.shape[1] == 297 and np.all(np.isfinite(ds.X))
    _check_against_pose_bones(scene, params, ds, step=1)

    # the operator writes the same examples
    op = tmp_path / "op.npz"
    assert bpy.ops.swordblock.export_dataset(filepath=str(op)) == {'FINISHED'}
    np.testing.assert_array_equal(Dataset.load(op).X, ds.X)

    # so does the command line on the saved .blend
    blend = tmp_path / "bandai.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    out = tmp_path / "cli.npz"
    assert cli.main(["export", str(blend), "--out", str(out)]) == 0
    from_cli = Dataset.load(out)
    np.testing.assert_array_equal(from_cli.X, ds.X)
    assert from_cli.meta["takes"][0]["source"]["file"] == str(blend.resolve())

    # appending the take again doubles the examples and keeps the first ones
    assert cli.main(["export", str(blend), "--out", str(out), "--append"]) == 0
    both = Dataset.load(out)
    assert len(both.takes) == 2 and len(both) == 2 * len(ds)
    np.testing.assert_array_equal(both.X[both.take == 0], ds.X)
    np.testing.assert_array_equal(both.X[both.take == 1], ds.X)


def test_a_cmu_take_appends_to_a_bandai_dataset(scene, bandai_bvh, cmu_bvh, tmp_path):
    """Two rigs of other names, sizes and rests export the one canonical layout."""
    path = tmp_path / "both.npz"
    _mocap_scene(scene, bandai_bvh)
    bandai = export.export_takes([scene], path, report=_quiet)
    bpy.ops.wm.read_homefile(use_empty=True)
    _mocap_scene(bpy.context.scene, cmu_bvh)
    both = export.export_takes([bpy.context.scene], path, append=True, report=_quiet)
    assert [t.joint_names for t in both.takes] == [canonical.JOINT_NAMES] * 2
    assert len(both) > len(bandai) and np.all(np.isfinite(both.X))
    np.testing.assert_array_equal(both.X[both.take == 0], bandai.X)


def test_append_with_another_layout_is_refused(scene, bandai_bvh, tmp_path):
    _mocap_scene(scene, bandai_bvh)
    path = tmp_path / "data.npz"
    own = take.read_take(scene, roles.read_roles(scene), report=_quiet)   # the rig's names
    export.export_takes([own], path, report=_quiet)
    before = path.read_bytes()
    state = _state(scene)
    with pytest.raises(SwordBlockError, match="joint names differ"):
        export.export_takes([scene], path, append=True, report=_quiet)
    assert path.read_bytes() == before and _state(scene) == state
    with pytest.raises(RuntimeError, match="joint names differ"):  # the operator's report
        bpy.ops.swordblock.export_dataset(filepath=str(path), append=True)
    assert path.read_bytes() == before


@pytest.mark.parametrize("problem, message", [
    ("few_frames", r"give 6 samples at 30 fps; at least 8"),
    ("scale", r"non-uniform scale"),
    ("no_roles", r"No character armature"),
    ("no_hand", r"Sword hand bone is not set"),
    ("unknown_bone", r"Centre bone 'Nope' is not in armature"),
])
def test_bad_scene_leaves_file_and_scene(scene, bandai_bvh, tmp_path, problem, message):
    _mocap_scene(scene, bandai_bvh)
    path = tmp_path / "data.npz"
    path.write_bytes(b"old contents")
    arm = scene.swordblock.armature
    if problem == "few_frames":
        scene.frame_end = scene.frame_start + 5
    elif problem == "scale":
        arm.scale = (1.0, 2.0, 1.0)
    elif problem == "no_roles":
        scene.swordblock.armature = None
    elif problem == "no_hand":
        scene.swordblock.hand = ""
    else:
        scene.swordblock.centre = "Nope"
    scene.frame_set(scene.frame_start + 3)
    state = _state(scene)
    with pytest.raises(SwordBlockError, match=message):
        export.export_takes([scene], path, report=_quiet)
    assert path.read_bytes() == b"old contents" and _state(scene) == state
    if problem != "no_roles":  # with no armature the operator is greyed out instead
        with pytest.raises(RuntimeError, match=message):  # the operator's error report
            bpy.ops.swordblock.export_dataset(filepath=str(path))
        assert path.read_bytes() == b"old contents" and _state(scene) == state


def test_operator_poll_says_what_is_missing(scene):
    assert not bpy.ops.swordblock.export_dataset.poll()


@pytest.mark.parametrize("name, content, message", [
    ("missing.bvh", None, "not found"),
    ("broken.bvh", "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n", "BVH"),
    ("notes.txt", "hello", "expected a .blend, .bvh or .fbx"),
    ("broken.blend", "not a blend file", "could not be opened"),
])
def test_cli_bad_input_is_one_line_and_exit_1(scene, tmp_path, capsys, name, content, message):
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    out = tmp_path / "data.npz"
    out.write_bytes(b"old contents")
    capsys.readouterr()
    assert cli.main(["export", str(path), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("swordblock export: error:") and message in err[0]
    assert out.read_bytes() == b"old contents"


def test_export_needs_npz_path(scene, tmp_path):
    with pytest.raises(SwordBlockError, match="must end in .npz"):
        export.export_takes([scene], tmp_path / "data.csv")
    assert not os.listdir(tmp_path)


def test_cli_on_mocap_synthesizes_the_attacker(scene, bandai_bvh, tmp_path, capsys):
    out = tmp_path / "bandai.npz"
    assert cli.main(["export", str(bandai_bvh), "--out", str(out), "--hand", "Hand_L"]) == 1
    assert "the canonical skeleton holds its sword in the right hand" in capsys.readouterr().err
    assert not out.exists()
    assert cli.main(["export", str(bandai_bvh), "--out", str(out), "--hand", "Hand_R"]) == 0
    printed = capsys.readouterr()
    assert "frames sampled at 30 fps" in printed.err          # progress
    assert printed.out.startswith(f"wrote {out}: ")           # the result
    ds = Dataset.load(out)
    assert ds.takes[0].joint_names[ds.takes[0].roles["hand"]] == "RightHand"
    assert "Hand_R" in ds.takes[0].source["retarget"]["bones"]
    assert ds.meta["takes"][0]["source"]["file"] == str(bandai_bvh.resolve())
    assert np.all(np.isfinite(ds.X)) and ds.X.shape[1] == 12 * ds.layout.num_joints + 27


def test_bench_export_prints_its_figures(scene, cmu_bvh, capsys):
    """``bench export --json``: the CMU clip's figures (a smoke test, not a timing)."""
    import json
    capsys.readouterr()
    assert cli.main(["bench", "export", "--json", "--repeat", "1"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["clip"] == cmu_bvh.name and figures["bones"] == 100
    assert figures["frames"] == 563 and figures["export_frames_per_s"] > 0
