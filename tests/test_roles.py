"""Roles (blender.roles, blender.panel): reading and checking the scene's roles, auto roles,
the sword in the hand on both shared BVH files, save and reload, operators and bad inputs."""

import re

import pytest
from conftest import BANDAI, CMU, mocap_file

from swordblock_addon.core.errors import SwordBlockError

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402

from swordblock_addon.blender.setup import mocap_import, roles

BANDAI_PARENTS = {  # written from the file's HIERARCHY, toes and joint_Root left out
    "Hips": None, "Spine": "Hips", "Chest": "Spine", "Neck": "Chest", "Head": "Neck",
    "Shoulder_L": "Chest", "UpperArm_L": "Shoulder_L", "LowerArm_L": "UpperArm_L",
    "Hand_L": "LowerArm_L", "Shoulder_R": "Chest", "UpperArm_R": "Shoulder_R",
    "LowerArm_R": "UpperArm_R", "Hand_R": "LowerArm_R", "UpperLeg_L": "Hips",
    "LowerLeg_L": "UpperLeg_L", "Foot_L": "LowerLeg_L", "UpperLeg_R": "Hips",
    "LowerLeg_R": "UpperLeg_R", "Foot_R": "LowerLeg_R"}


@pytest.fixture(scope="module")
def blends(addon, tmp_path_factory):
    """Each shared BVH imported once, roles guessed, saved as a .blend to open per test."""
    out = {}
    folder = tmp_path_factory.mktemp("roles")
    for key, path in (("cmu", CMU), ("bandai", BANDAI)):
        if path.is_file():
            bpy.ops.wm.read_homefile(use_empty=True)
            mocap_import.import_mocap(bpy.context.scene, [path], report=lambda *m: None)
            out[key] = folder / f"{key}.blend"
            bpy.ops.wm.save_as_mainfile(filepath=str(out[key]))
    bpy.ops.wm.read_homefile(use_empty=True)
    return out


def open_rig(blends, key, path):
    mocap_file(path)
    bpy.ops.wm.open_mainfile(filepath=str(blends[key]))
    scene = bpy.context.scene
    return scene, scene.swordblock.armature


def objects_and_actions():
    return (sorted(o.name for o in bpy.data.objects), sorted(a.name for a in bpy.data.actions),
            sorted(m.name for m in bpy.data.meshes))


def test_read_roles_bandai(scene, blends):
    scene, arm = open_rig(blends, "bandai", BANDAI)
    roles.add_sword_to_hand(scene, report=lambda *m: None)
    roles.add_attacker_sword(scene, length=1.0, report=lambda *m: None)
    p = roles.read_roles(scene)
    assert p.armature == arm.name and set(p.joints) == set(BANDAI_PARENTS)
    for name, parent in zip(p.joints, p.parents):
        expect = BANDAI_PARENTS[name]
        assert (p.joints[parent] if parent >= 0 else None) == expect
        if expect is not None:
            assert p.joints.index(expect) < p.joints.index(name)  # parents first
    assert {k: p.joints[v] for k, v in p.roles.items()} == {
        "left_foot": "Foot_L", "right_foot": "Foot_R", "left_hip": "UpperLeg_L",
        "right_hip": "UpperLeg_R", "centre": "Chest", "hand": "Hand_R"}
    assert p.sword == roles.SwordParams('OBJECT', "SwordBlock sword", "", pytest.approx(0.9))
    assert p.attacker.kind == 'OBJECT' and p.attacker.length == pytest.approx(1.0)
    attacker = bpy.data.objects[p.attacker.object]
    assert attacker.parent is None
    # In front of the character (forward = up x (right hip - left hip)), at chest height.
    bpy.context.view_layer.update()
    world = {n: arm.matrix_world @ arm.pose.bones[n].head
             for n in ("UpperLeg_L", "UpperLeg_R", "Foot_L", "Foot_R", "Chest")}
    right = world["UpperLeg_R"] - world["UpperLeg_L"]
    right.z = 0
    forward = Vector((0, 0, 1)).cross(right.normalized())
    offset = attacker.matrix_world.translation - (world["Foot_L"] + world["Foot_R"]) / 2
    assert offset.dot(forward) == pytest.approx(1.3, abs=1e-4)
    assert attacker.matrix_world.translation.z == pytest.approx(world["Chest"].z, abs=1e-4)
    assert p.fps == 30.0
    assert roles.problems(scene) == []


def test_roles_survive_save_and_reload(scene, blends, tmp_path):
    scene, arm = open_rig(blends, "bandai", BANDAI)
    roles.add_sword_to_hand(scene, report=lambda *m: None)
    roles.add_attacker_sword(scene, report=lambda *m: None)
    s = scene.swordblock
    s.attacker.kind = 'BONE'
    s.attacker.object = arm
    s.attacker.bone = "Hand_L"
    s.attacker.length = 0.0
    s.fps = 25.0
    before = roles.read_roles(scene)
    path = tmp_path / "saved.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.context.scene.swordblock.armature is None
    bpy.ops.wm.open_mainfile(filepath=str(path))  # replaces the scene
    after = roles.read_roles(bpy.context.scene)
    assert after == before
    length = bpy.data.objects[before.armature].data.bones["Hand_L"].length
    assert after.attacker == roles.SwordParams('BONE', before.armature, "Hand_L",
                                               pytest.approx(length))


@pytest.mark.parametrize("key,path", [("cmu", CMU), ("bandai", BANDAI)])
def test_sword_follows_the_hand(scene, blends, key, path):
    scene, arm = open_rig(blends, key, path)
    s = scene.swordblock
    sword = roles.add_sword_to_hand(scene, report=lambda *m: None)
    assert s.sword.object == sword and sword.parent == arm and sword.parent_bone == s.hand
    scene.frame_set(scene.frame_start)
    hand = arm.pose.bones[s.hand]
    grip = (arm.matrix_world @ hand.matrix).inverted() @ sword.matrix_world
    away = []
    for frame in range(scene.frame_start + 5, scene.frame_end, 20):
        scene.frame_set(frame)
        hand_world = arm.matrix_world @ hand.matrix
        m = sword.matrix_world
        # rigidly held: the same transform in the hand's frame (a second way to the pose)
        expect = hand_world @ grip
        assert max(abs(m[r][c] - expect[r][c]) for r in range(4) for c in range(4)) < 1e-4
        hilt = m.translation
        blade = (m.to_3x3() @ Vector((0, 1, 0))).normalized()
        assert (hilt - hand_world.translation).length < 0.1  # in the fist
        chest = arm.matrix_world @ arm.pose.bones[s.centre].head
        away.append((hilt + blade * 0.9 - chest).length - (hilt - chest).length)
        hand_axis = (hand_world.to_3x3() @ Vector((0, 1, 0))).normalized()
        assert abs(blade.dot(hand_axis)) < 1e-3  # out of the fist, across the hand
        edge = (m.to_3x3() @ Vector((0, 0, 1))).normalized()
        assert edge.dot(hand_axis) > 0.999  # edge toward the knuckles, flat normal = local X
    # The blade points away from the body: the tip never comes nearer the chest than the
    # hilt, and is at least 30 cm further out in most poses (the rest are overhead wind-ups).
    assert min(away) > -0.05 and sum(a > 0.3 for a in away) > 0.75 * len(away)
    if key == "cmu":  # blade on the thumb side of the fist
        thumb = arm.matrix_world @ arm.pose.bones["CC_Base_R_Thumb1"].head
        assert blade.dot(thumb - hand_world.translation) > 0


def test_operators(scene, blends):
    scene, arm = open_rig(blends, "bandai", BANDAI)
    s = scene.swordblock
    s.armature = None
    s.joints.clear()
    bpy.context.view_layer.objects.active = arm
    assert bpy.ops.swordblock.auto_roles() == {'FINISHED'}
    assert s.armature == arm and s.hand == "Hand_R" and len(s.joints) == 19
    assert bpy.ops.swordblock.add_sword_to_hand(length=1.1) == {'FINISHED'}
    assert s.sword.length == pytest.approx(1.1)
    assert bpy.ops.swordblock.add_attacker_sword() == {'FINISHED'}
    assert s.attacker.object is not None and s.attacker.object.parent is None
    arm.data.bones.active = arm.data.bones["Toes_R"]
    assert bpy.ops.swordblock.joint_add() == {'FINISHED'}
    assert s.joints[-1].name == "Toes_R" and s.joints_index == 19
    s.joints_index = 19
    assert bpy.ops.swordblock.joint_remove() == {'FINISHED'}
    assert "Toes_R" not in [j.name for j in s.joints]
    assert roles.problems(scene) == []


def test_panels_registered(addon):
    main = bpy.types.Panel.bl_rna_get_subclass_py("SWORDBLOCK_PT_main")
    assert main.bl_category == "SwordBlock" and main.bl_region_type == 'UI'
    for name in ("SWORDBLOCK_PT_roles", "SWORDBLOCK_PT_data"):
        assert bpy.types.Panel.bl_rna_get_subclass_py(name).bl_parent_id == "SWORDBLOCK_PT_main"


def test_auto_roles_polls_and_unknown_names(scene):
    assert not bpy.ops.swordblock.auto_roles.poll()
    assert not bpy.ops.swordblock.add_sword_to_hand.poll()
    arm = bpy.data.objects.new("Thing", bpy.data.armatures.new("Thing"))
    scene.collection.objects.link(arm)
    with pytest.raises(SwordBlockError, match="No bone of 'Thing' has a known name"):
        roles.auto_assign(scene, arm)
    assert scene.swordblock.armature is None


def bad(scene, message):
    before = objects_and_actions()
    with pytest.raises(SwordBlockError, match=message):
        roles.read_roles(scene)
    assert objects_and_actions() == before
    assert any(re.search(message, m) for m in roles.problems(scene))


def test_bad_roles(scene, blends):
    bad(scene, "No character armature is set")
    scene, arm = open_rig(blends, "bandai", BANDAI)
    s = scene.swordblock
    roles.add_sword_to_hand(scene, report=lambda *m: None)
    roles.add_attacker_sword(scene, report=lambda *m: None)
    roles.read_roles(scene)

    s.joints.add().name = "Tail_01"
    bad(scene, "Feature joint bone 'Tail_01' is not in armature")
    s.joints[-1].name = ""
    bad(scene, "Feature joint row 20 has no bone")
    s.joints[-1].name = "Hand_R"
    bad(scene, "Feature joint 'Hand_R' is listed twice")
    s.joints.remove(len(s.joints) - 1)

    s.hand = "Sword_R"
    bad(scene, "Sword hand bone 'Sword_R' is not in armature")
    s.hand = "Toes_R"
    bad(scene, "Sword hand bone 'Toes_R' is not a feature joint")
    s.hand = "Hand_R"

    names = [j.name for j in s.joints]
    s.joints.remove(names.index("UpperLeg_L"))
    bad(scene, "Hip bone 'UpperLeg_L'.*is not a feature joint")
    s.joints.add().name = "UpperLeg_L"

    arm.scale = (1.0, 1.0, 1.5)
    bad(scene, rf"Armature '{arm.name}' has a non-uniform scale \(1, 1, 1.5\)")
    arm.scale = (2.0, 2.0, 2.0)
    roles.read_roles(scene)  # uniform scale is fine
    arm.scale = (1.0, 1.0, 1.0)

    sword = s.sword.object
    s.sword.object = None
    bad(scene, "The character sword is not set")
    s.sword.object = sword
    s.attacker.kind = 'BONE'
    s.attacker.object = arm
    s.attacker.bone = "Blade"
    bad(scene, "attacker sword's bone 'Blade' is not in armature")
    s.attacker.object = sword
    bad(scene, "The attacker sword is a bone, but 'SwordBlock sword' is not an armature")
    s.attacker.kind = 'OBJECT'

    s.armature = None
    bad(scene, "No character armature is set")
    s.armature = arm
    keep = {"Foot_L", "Foot_R"}
    for i in reversed(range(len(s.joints))):
        if s.joints[i].name not in keep:
            s.joints.remove(i)
    bad(scene, "Only 2 feature joints; at least 3 are needed")


def test_mesh_as_character(scene):
    mesh = bpy.data.objects.new("Cube", bpy.data.meshes.new("Cube"))
    scene.collection.objects.link(mesh)
    try:
        scene.swordblock.armature = mesh
    except (TypeError, ValueError, RuntimeError):
        pytest.skip("the property's poll refuses non-armatures already")
    bad(scene, "'Cube' is not an armature")


def test_add_sword_bad_input(scene, blends):
    scene, arm = open_rig(blends, "bandai", BANDAI)
    before = objects_and_actions()
    with pytest.raises(SwordBlockError, match="Hand bone 'Paw' is not in armature"):
        roles.add_sword_to_hand(scene, arm, "Paw")
    with pytest.raises(SwordBlockError, match="length must be positive"):
        roles.add_sword_to_hand(scene, arm, "Hand_R", length=0)
    assert objects_and_actions() == before


def test_sword_length_is_the_blade_not_the_mesh(scene, blends):
    """SwordBlock's blade mesh reaches 19.5 cm below the hilt (grip and pommel): the role
    length is the blade's, hilt (origin) to tip, also when Length is reset to 0."""
    scene, _arm = open_rig(blends, "bandai", BANDAI)
    obj = roles.add_sword_to_hand(scene, length=0.8, report=lambda *m: None)
    attacker = roles.add_attacker_sword(scene, length=1.0, report=lambda *m: None)
    ys = [v.co.y for v in obj.data.vertices]
    blade = max(ys)                                       # the tip; the hilt is the origin
    assert blade == pytest.approx(0.8) and min(ys) == pytest.approx(-0.195)
    s = scene.swordblock
    assert s.sword.length == pytest.approx(blade)
    assert roles.read_roles(scene).sword.length == pytest.approx(blade)
    s.sword.length = 0.0
    bpy.context.view_layer.update()
    assert obj[roles.BLADE_LENGTH_KEY] == pytest.approx(0.8)
    assert roles.read_roles(scene).sword.length == pytest.approx(0.8, abs=1e-5)
    s.attacker.length = 0.0
    bpy.context.view_layer.update()
    assert attacker.dimensions.y == pytest.approx(1.195, abs=1e-5)
    assert roles.read_roles(scene).attacker.length == pytest.approx(1.0, abs=1e-5)
    other = bpy.data.objects.new("stick", roles.blade_mesh("stick", 0.5))   # not ours: Y extent
    scene.collection.objects.link(other)
    s.attacker.object = other
    bpy.context.view_layer.update()
    assert roles.read_roles(scene).attacker.length == pytest.approx(0.695, abs=1e-5)


class _Layout:
    """A stand-in UILayout that records the operators and labels a panel draws."""

    def __init__(self, calls=None):
        self.calls = [] if calls is None else calls

    def __getattr__(self, name):
        def call(*args, **kwargs):
            self.calls.append((name, args, kwargs))
            return _Layout(self.calls)
        return call


def draw(panel, context):
    from types import SimpleNamespace
    layout = _Layout()
    panel.draw(SimpleNamespace(layout=layout), context)
    return layout.calls


def test_roles_panel_draws_auto_roles_once_and_the_problems(scene, blends):
    from swordblock_addon.blender.panel import SWORDBLOCK_PT_roles
    scene, _arm = open_rig(blends, "bandai", BANDAI)
    calls = draw(SWORDBLOCK_PT_roles, bpy.context)
    ops = [a[0] for name, a, _ in calls if name == "operator"]
    assert ops.count("swordblock.auto_roles") == 1
    labels = [k.get("text") for name, _, k in calls if name == "label"]
    assert roles.problems(scene) and set(roles.problems(scene)) <= set(labels)
