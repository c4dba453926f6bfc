"""Reading a character through its bone mapping: the roles of its mapped bones and the
Retarget of a take of them onto the canonical skeleton (core/motion/canonical). The live
drive, the bake and the export read a character that is not the canonical rig this way, so
its takes, poses and datasets are the canonical skeleton's."""

import numpy as np

from ...core.errors import SwordBlockError
from ...core.generate import sparring
from ...core.motion import canonical, rig_names
from ...core.motion.skeleton import orthonormal_frame
from ..setup.roles import RoleParams


def is_canonical(arm):
    """Whether armature object ``arm`` is the canonical rig itself (its bones have the
    canonical joints' names): it needs no retarget."""
    bones = arm.data.bones
    return all(n in bones for n in canonical.JOINT_NAMES)


def mapped_roles(arm, roles):
    """RoleParams (``blender.setup.roles``) that read the mapped bones of ``arm`` (the
    ``roles``' mapping, else one guessed from the bone names), parents first, with the
    roles of the canonical joints; SwordBlockError naming what the mapping misses, or for
    a sword hand that is not the mapped right hand."""
    mapping = roles.mapping or {}
    names = [b.name for b in arm.data.bones]
    parents = [b.parent.name if b.parent else None for b in arm.data.bones]
    if not any(mapping.values()):
        mapping = canonical.guess_mapping(names, parents)
    problem = canonical.mapping_problem(mapping, set(names))
    if problem:
        raise SwordBlockError(problem)
    hand = roles.joints[roles.roles["hand"]] if roles.joints else None
    if hand and hand != mapping[canonical.ROLES["hand"]]:
        raise SwordBlockError(
            f"the sword hand '{hand}' is not the bone mapped as the canonical sword hand "
            f"{canonical.ROLES['hand']} ('{mapping[canonical.ROLES['hand']]}'): the canonical "
            "skeleton holds its sword in the right hand")
    order = [names[i] for i in rig_names.hierarchy_order(names, parents)]
    used = {b for b in mapping.values() if b}
    joints = tuple(n for n in order if n in used)
    index = {n: k for k, n in enumerate(joints)}
    bone_roles = {role: index[mapping[joint]] for role, joint in canonical.ROLES.items()}
    return RoleParams(roles.armature, joints, rig_names.feature_parents(names, parents, joints),
                      bone_roles, roles.sword, roles.attacker, roles.fps, mapping)


def build_retarget(arm, roles, take):
    """The Retarget of ``take`` (read with ``mapped_roles``' ``roles``) of ``arm``: the bone
    rolls from its first row's pose (against the canonical rest or the generated guard),
    the sword hand's offset and hilt from its grip there."""
    bones = arm.data.bones
    order = list(take.joint_names)
    hand = take.roles["hand"]
    grip = (take.joints[0, hand], orthonormal_frame(
        take.sword_normal[0], take.sword[0, 1] - take.sword[0, 0]), take.sword[0, 0])
    posed = np.linalg.inv(take.armature[0]) @ take.joints[0]
    return canonical.Retarget.build(
        roles.mapping, {n: np.array(bones[n].matrix_local, dtype=np.float64) for n in order},
        order, take.armature[0], grip=grip, posed=dict(zip(order, posed)),
        guard=sparring.guard()[0])
