"""Role guessing from bone names (core.rig_names, no Blender): one hand-written skeleton per
naming convention, plus the two shared BVH skeletons read by a tiny parser."""


import pytest
from conftest import BANDAI, CMU, mocap_file

from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.motion import rig_names


def chain(spec):
    """'a>b>c, b>d' -> names and parent names (a tree written as parent>child chains)."""
    parent = {}
    order = []
    for path in spec.split(","):
        bones = [b.strip() for b in path.split(">") if b.strip()]
        for i, b in enumerate(bones):
            if b not in parent:
                order.append(b)
                parent[b] = bones[i - 1] if i else parent.get(b)
    return order, [parent[b] for b in order]




def check(names, parents, expect_joints, **roles):
    g = rig_names.guess(names, parents)
    assert set(g.joints) == set(expect_joints), (
        sorted(set(g.joints) - set(expect_joints)), sorted(set(expect_joints) - set(g.joints)))
    index = {n: i for i, n in enumerate(names)}
    par = rig_names.parent_indices(names, parents)
    pos = {n: k for k, n in enumerate(g.joints)}
    for n in g.joints:  # parents before children
        a = par[index[n]]
        while a >= 0:
            if names[a] in pos:
                assert pos[names[a]] < pos[n]
            a = par[a]
    for key, value in roles.items():
        assert getattr(g, key) == value, key
    return g


MIXAMO = ",".join([
    "mixamorig:Hips>mixamorig:Spine>mixamorig:Spine1>mixamorig:Spine2>mixamorig:Neck>"
    "mixamorig:Head>mixamorig:HeadTop_End",
    *(f"mixamorig:Spine2>mixamorig:{s}Shoulder>mixamorig:{s}Arm>mixamorig:{s}ForeArm>"
      f"mixamorig:{s}Hand>mixamorig:{s}HandIndex1>mixamorig:{s}HandIndex2>mixamorig:{s}HandIndex3"
      f">mixamorig:{s}HandIndex4" for s in ("Left", "Right")),
    *(f"mixamorig:{s}Hand>mixamorig:{s}HandThumb1>mixamorig:{s}HandThumb2"
      for s in ("Left", "Right")),
    *(f"mixamorig:Hips>mixamorig:{s}UpLeg>mixamorig:{s}Leg>mixamorig:{s}Foot>"
      f"mixamorig:{s}ToeBase>mixamorig:{s}Toe_End" for s in ("Left", "Right")),
])


def test_mixamo():
    names, parents = chain(MIXAMO)
    main = ["Hips", "Spine", "Spine1", "Spine2", "Neck", "Head"] + [
        f"{s}{p}" for s in ("Left", "Right")
        for p in ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot")]
    check(names, parents, ["mixamorig:" + n for n in main],
          left_foot="mixamorig:LeftFoot", right_foot="mixamorig:RightFoot",
          left_hip="mixamorig:LeftUpLeg", right_hip="mixamorig:RightUpLeg",
          centre="mixamorig:Spine2", hand="mixamorig:RightHand")


CC = ",".join([
    "CC_Base_BoneRoot>CC_Base_Hip>CC_Base_Pelvis",
    "CC_Base_Hip>CC_Base_Waist>CC_Base_Spine01>CC_Base_Spine02>CC_Base_NeckTwist01>"
    "CC_Base_NeckTwist02>CC_Base_Head>CC_Base_FacialBone>CC_Base_JawRoot>CC_Base_Tongue01",
    "CC_Base_FacialBone>CC_Base_R_Eye",
    *(f"CC_Base_Spine02>CC_Base_{s}_Clavicle>CC_Base_{s}_Upperarm>CC_Base_{s}_Forearm>"
      f"CC_Base_{s}_Hand>CC_Base_{s}_Mid1>CC_Base_{s}_Mid2" for s in "LR"),
    *(f"CC_Base_{s}_Upperarm>CC_Base_{s}_UpperarmTwist01>CC_Base_{s}_UpperarmTwist02,"
      f"CC_Base_{s}_Forearm>CC_Base_{s}_ForearmTwist01,"
      f"CC_Base_{s}_Forearm>CC_Base_{s}_ElbowShareBone,"
      f"CC_Base_{s}_Hand>CC_Base_{s}_Thumb1,CC_Base_{s}_Hand>CC_Base_{s}_Pinky1" for s in "LR"),
    *(f"CC_Base_Pelvis>CC_Base_{s}_Thigh>CC_Base_{s}_Calf>CC_Base_{s}_Foot>CC_Base_{s}_ToeBase>"
      f"CC_Base_{s}_BigToe1,CC_Base_{s}_Thigh>CC_Base_{s}_ThighTwist01,"
      f"CC_Base_{s}_Calf>CC_Base_{s}_CalfTwist01,CC_Base_{s}_Calf>CC_Base_{s}_KneeShareBone"
      for s in "LR"),
    "CC_Base_Spine02>CC_Base_R_RibsTwist>CC_Base_R_Breast",
])
CC_MAIN = ["CC_Base_Hip", "CC_Base_Pelvis", "CC_Base_Waist", "CC_Base_Spine01", "CC_Base_Spine02",
           "CC_Base_NeckTwist01", "CC_Base_NeckTwist02", "CC_Base_Head"] + [
    f"CC_Base_{s}_{p}" for s in "LR"
    for p in ("Clavicle", "Upperarm", "Forearm", "Hand", "Thigh", "Calf", "Foot")]


def test_reallusion_cc():
    names, parents = chain(CC)
    check(names, parents, CC_MAIN, left_foot="CC_Base_L_Foot", right_foot="CC_Base_R_Foot",
          left_hip="CC_Base_L_Thigh", right_hip="CC_Base_R_Thigh", centre="CC_Base_Spine02",
          hand="CC_Base_R_Hand")


BANDAI_SPEC = ",".join([
    "joint_Root>Hips>Spine>Chest>Neck>Head",
    *(f"Chest>Shoulder_{s}>UpperArm_{s}>LowerArm_{s}>Hand_{s}" for s in "LR"),
    *(f"Hips>UpperLeg_{s}>LowerLeg_{s}>Foot_{s}>Toes_{s}" for s in "LR"),
])
BANDAI_MAIN = ["Hips", "Spine", "Chest", "Neck", "Head"] + [
    f"{p}_{s}" for s in "LR"
    for p in ("Shoulder", "UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot")]


def test_bandai():
    names, parents = chain(BANDAI_SPEC)
    check(names, parents, BANDAI_MAIN, left_foot="Foot_L", right_foot="Foot_R",
          left_hip="UpperLeg_L", right_hip="UpperLeg_R", centre="Chest", hand="Hand_R")


def test_rigify_deform_bones_only():
    spec = ",".join([
        "root>DEF-spine>DEF-spine.001>DEF-spine.002>DEF-spine.003>DEF-spine.004>DEF-spine.005>"
        "DEF-spine.006>DEF-jaw",
        "DEF-spine.006>DEF-ear.L",
        *(f"DEF-spine.003>DEF-shoulder.{s}>DEF-upper_arm.{s}>DEF-upper_arm.{s}.001>"
          f"DEF-forearm.{s}>DEF-forearm.{s}.001>DEF-hand.{s}>DEF-palm.01.{s}>DEF-f_index.01.{s}"
          for s in "LR"),
        *(f"DEF-spine>DEF-thigh.{s}>DEF-thigh.{s}.001>DEF-shin.{s}>DEF-shin.{s}.001>"
          f"DEF-foot.{s}>DEF-toe.{s}" for s in "LR"),
        *(f"DEF-spine>DEF-pelvis.{s},DEF-spine.003>DEF-breast.{s}" for s in "LR"),
        # controls and mechanism bones, not deforming
        "root>torso>hips>ORG-spine>ORG-spine.001",
        "torso>chest>ORG-spine.003>ORG-shoulder.R>ORG-upper_arm.R>ORG-forearm.R>ORG-hand.R",
        "root>MCH-hand_ik.R>hand_ik.R,root>foot_ik.L,root>MCH-thigh_parent.L",
        "chest>neck>head",
    ])
    names, parents = chain(spec)
    main = [f"DEF-spine{x}" for x in ("", ".001", ".002", ".003", ".004", ".005", ".006")] + [
        f"DEF-{p}.{s}" for s in "LR"
        for p in ("shoulder", "upper_arm", "forearm", "hand", "thigh", "shin", "foot")]
    check(names, parents, main, left_foot="DEF-foot.L", right_foot="DEF-foot.R",
          left_hip="DEF-thigh.L", right_hip="DEF-thigh.R", centre="DEF-spine.003",
          hand="DEF-hand.R")
    # With Blender's deform flags the same set comes out.
    deform = [n.startswith("DEF-") for n in names]
    assert set(rig_names.guess(names, parents, deform=deform).joints) == set(main)


UE5 = ",".join([
    "root>pelvis>spine_01>spine_02>spine_03>spine_04>spine_05>neck_01>neck_02>head",
    *(f"spine_05>clavicle_{s}>upperarm_{s}>lowerarm_{s}>hand_{s}>index_metacarpal_{s}>"
      f"index_01_{s},upperarm_{s}>upperarm_twist_01_{s},lowerarm_{s}>lowerarm_twist_01_{s},"
      f"hand_{s}>thumb_01_{s}" for s in "lr"),
    *(f"pelvis>thigh_{s}>calf_{s}>foot_{s}>ball_{s},thigh_{s}>thigh_twist_01_{s},"
      f"calf_{s}>calf_twist_01_{s}" for s in "lr"),
    "root>ik_foot_root>ik_foot_l,root>ik_hand_root>ik_hand_gun>ik_hand_r",
])


def test_ue_mannequin():
    names, parents = chain(UE5)
    main = ["pelvis", "spine_01", "spine_02", "spine_03", "spine_04", "spine_05", "neck_01",
            "neck_02", "head"] + [f"{p}_{s}" for s in "lr"
                                  for p in ("clavicle", "upperarm", "lowerarm", "hand", "thigh",
                                            "calf", "foot")]
    check(names, parents, main, left_foot="foot_l", right_foot="foot_r", left_hip="thigh_l",
          right_hip="thigh_r", centre="spine_05", hand="hand_r")


@pytest.mark.parametrize("style", [
    lambda p, s: f"{'Left' if s == 'L' else 'Right'}{p}",
    lambda p, s: f"{p}.{s}",
    lambda p, s: f"{p.lower()}_{s}",
    lambda p, s: f"Bip01 {s} {p}",
])
def test_plain_names(style):
    parts = ("Shoulder", "UpperArm", "Forearm", "Hand")
    legs = ("Thigh", "Shin", "Foot")
    spec = ",".join(
        ["Hips>Spine>Chest>Neck>Head"]
        + [">".join(["Chest"] + [style(p, s) for p in parts + ("Finger",)]) for s in "LR"]
        + [">".join(["Hips"] + [style(p, s) for p in legs + ("Toe",)]) for s in "LR"])
    names, parents = chain(spec)
    main = ["Hips", "Spine", "Chest", "Neck", "Head"] + [
        style(p, s) for s in "LR" for p in parts + legs]
    check(names, parents, main, left_foot=style("Foot", "L"), right_foot=style("Foot", "R"),
          centre="Chest", hand=style("Hand", "R"))


def test_classify_words():
    assert rig_names.words("mixamorig:LeftUpLeg") == ["mixamorig", "left", "up", "leg"]
    assert rig_names.classify("CC_Base_R_ForearmTwist01").part == "helper"
    assert rig_names.classify("CC_Base_NeckTwist01") == rig_names.BoneName(None, "neck")
    assert rig_names.classify("upperarm_twist_01_l").part == "helper"
    assert rig_names.classify("DEF-hand.R") == rig_names.BoneName("R", "hand")
    assert rig_names.classify("MCH-hand_ik.R").part == "helper"
    assert rig_names.classify("rShldrBend") == rig_names.BoneName("R", "upperarm")
    assert rig_names.classify("joint_Root").part == "root"


def test_hips_is_child_of_lowest_common_ancestor():
    names, parents = chain("root>hip>pelvis>thigh_l>shin_l>foot_l,pelvis>thigh_r>shin_r>foot_r")
    assert rig_names.hips("foot_l", "foot_r", names, parents) == ("thigh_l", "thigh_r")
    with pytest.raises(SwordBlockError, match="one chain"):
        rig_names.hips("shin_l", "foot_l", names, parents)
    names2, parents2 = chain("a>b,c>d")
    with pytest.raises(SwordBlockError, match="separate bone trees"):
        rig_names.hips("b", "d", names2, parents2)


def test_unknown_names_give_nothing():
    names, parents = chain("Bone>Bone.001>Bone.002,Bone>Bone.003")
    g = rig_names.guess(names, parents)
    assert g.joints == () and g.hand is None and g.left_foot is None


def test_too_many_spine_bones_are_thinned():
    spine = ">".join(f"spine_{i:02d}" for i in range(1, 16))
    spec = ",".join([f"pelvis>{spine}>neck>head"]
                    + [f"spine_15>clavicle_{s}>upperarm_{s}>lowerarm_{s}>hand_{s}" for s in "lr"]
                    + [f"pelvis>thigh_{s}>calf_{s}>foot_{s}" for s in "lr"])
    names, parents = chain(spec)
    g = rig_names.guess(names, parents)
    assert len(g.joints) == 24
    assert {"pelvis", "spine_15", "head", "hand_r", "foot_l", "thigh_l"} <= set(g.joints)


def bvh_skeleton(path):
    """Joint names and parent names of a BVH file's HIERARCHY (End Sites left out)."""
    names, parents, stack, pending = [], [], [], None
    with open(path) as f:
        for line in f:
            tok = line.split()
            if not tok:
                continue
            if tok[0] in ("ROOT", "JOINT"):
                pending = tok[1]
            elif tok[0] == "End":
                pending = None
                stack.append(None)
                continue
            elif tok[0] == "{":
                if pending is not None:
                    names.append(pending)
                    parents.append(next((s for s in reversed(stack) if s), None))
                    stack.append(pending)
                    pending = None
            elif tok[0] == "}":
                stack.pop()
            elif tok[0] == "MOTION":
                break
    return names, parents


def test_shared_cmu_skeleton():
    names, parents = bvh_skeleton(mocap_file(CMU))
    assert len(names) == 100
    check(names, parents, CC_MAIN, left_foot="CC_Base_L_Foot", right_foot="CC_Base_R_Foot",
          left_hip="CC_Base_L_Thigh", right_hip="CC_Base_R_Thigh", centre="CC_Base_Spine02",
          hand="CC_Base_R_Hand")


def test_shared_bandai_skeleton():
    names, parents = bvh_skeleton(mocap_file(BANDAI))
    assert len(names) == 22
    check(names, parents, BANDAI_MAIN, left_foot="Foot_L", right_foot="Foot_R",
          left_hip="UpperLeg_L", right_hip="UpperLeg_R", centre="Chest", hand="Hand_R")


def test_feature_parents_skip_left_out_bones():
    names, parents = chain("hip>spine>twist>chest>head")
    assert rig_names.feature_parents(names, parents, ["hip", "chest", "head"]) == (-1, 0, 1)


def test_shared_cmu_mapping_takes_the_real_toes():
    from swordblock_addon.core.motion import canonical
    names, parents = bvh_skeleton(mocap_file(CMU))
    mapping = canonical.guess_mapping(names, parents)
    assert (mapping["LeftToeBase"], mapping["RightToeBase"]) == ("CC_Base_L_ToeBase",
                                                                 "CC_Base_R_ToeBase")
