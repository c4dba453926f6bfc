"""The humanoid that every model is defined on (the canonical skeleton, core/motion/canonical)
and that the generated sessions are recorded on (core/generate/sparring): 24 joints, its
rest pose, its roles and how its right hand holds the sword. No Blender.

It stands in Blender's convention: Z up, facing -Y (its right at -X), armature at the world
origin, bone Y axes along the bones.
"""

import numpy as np

from .skeleton import orthonormal_frame

# name, parent, head, tail (armature space, metres), X axis hint (the bone roll)
_BONES = (
    ("Hips", None, (0, 0, 0.95), (0, 0, 1.03), (1, 0, 0)),
    ("Spine", "Hips", (0, 0, 1.03), (0, 0, 1.13), (1, 0, 0)),
    ("Spine1", "Spine", (0, 0, 1.13), (0, 0, 1.23), (1, 0, 0)),
    ("Spine2", "Spine1", (0, 0, 1.23), (0, 0, 1.33), (1, 0, 0)),
    ("Spine3", "Spine2", (0, 0, 1.33), (0, 0, 1.45), (1, 0, 0)),
    ("Neck", "Spine3", (0, 0, 1.45), (0, 0, 1.55), (1, 0, 0)),
    ("Head", "Neck", (0, 0, 1.55), (0, 0, 1.70), (1, 0, 0)),
    ("HeadTop_End", "Head", (0, 0, 1.70), (0, 0, 1.75), (1, 0, 0)),
    ("LeftShoulder", "Spine3", (0.03, 0, 1.41), (0.17, 0, 1.43), (0, -1, 0)),
    ("LeftArm", "LeftShoulder", (0.17, 0, 1.43), (0.46, 0, 1.43), (0, -1, 0)),
    ("LeftForeArm", "LeftArm", (0.46, 0, 1.43), (0.73, 0, 1.43), (0, -1, 0)),
    ("LeftHand", "LeftForeArm", (0.73, 0, 1.43), (0.82, 0, 1.43), (0, -1, 0)),
    ("RightShoulder", "Spine3", (-0.03, 0, 1.41), (-0.17, 0, 1.43), (0, 1, 0)),
    ("RightArm", "RightShoulder", (-0.17, 0, 1.43), (-0.46, 0, 1.43), (0, 1, 0)),
    ("RightForeArm", "RightArm", (-0.46, 0, 1.43), (-0.73, 0, 1.43), (0, 1, 0)),
    ("RightHand", "RightForeArm", (-0.73, 0, 1.43), (-0.82, 0, 1.43), (0, 1, 0)),
    ("LeftUpLeg", "Hips", (0.09, 0, 0.93), (0.09, 0, 0.50), (1, 0, 0)),
    ("LeftLeg", "LeftUpLeg", (0.09, 0, 0.50), (0.09, 0, 0.09), (1, 0, 0)),
    ("LeftFoot", "LeftLeg", (0.09, 0, 0.09), (0.09, -0.12, 0.02), (1, 0, 0)),
    ("LeftToeBase", "LeftFoot", (0.09, -0.12, 0.02), (0.09, -0.19, 0.02), (1, 0, 0)),
    ("RightUpLeg", "Hips", (-0.09, 0, 0.93), (-0.09, 0, 0.50), (1, 0, 0)),
    ("RightLeg", "RightUpLeg", (-0.09, 0, 0.50), (-0.09, 0, 0.09), (1, 0, 0)),
    ("RightFoot", "RightLeg", (-0.09, 0, 0.09), (-0.09, -0.12, 0.02), (1, 0, 0)),
    ("RightToeBase", "RightFoot", (-0.09, -0.12, 0.02), (-0.09, -0.19, 0.02), (1, 0, 0)),
)
JOINT_NAMES = tuple(b[0] for b in _BONES)
PARENTS = tuple(-1 if b[1] is None else JOINT_NAMES.index(b[1]) for b in _BONES)
ROLES = {"left_foot": "LeftFoot", "right_foot": "RightFoot", "left_hip": "LeftUpLeg",
         "right_hip": "RightUpLeg", "centre": "Spine3", "hand": "RightHand"}
JOINT_INDEX = {name: j for j, name in enumerate(JOINT_NAMES)}  # name -> joint

# The sword in the right hand: hilt (crossguard) just past the fist on the thumb side, blade
# along the thumb (-X of the hand at rest), flat normal = the sword's X axis (the hand's Z),
# edge towards the knuckles.
GRIP = np.array([-0.05, 0.06, -0.025])
GRIP_ROTATION = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def rig():
    """(joint_names, parents (J,), rest (J, 4, 4) armature-space matrices, lengths (J,))."""
    heads, tails, x_hints = (np.array([b[k] for b in _BONES], float) for k in (2, 3, 4))
    rest = np.zeros((len(_BONES), 4, 4))
    rest[:, :3, :3] = orthonormal_frame(x_hints, tails - heads)
    rest[:, :3, 3] = heads
    rest[:, 3, 3] = 1.0
    return JOINT_NAMES, np.array(PARENTS), rest, np.linalg.norm(tails - heads, axis=-1)


def role_indices():
    """Role name -> joint index of the humanoid."""
    return {role: JOINT_INDEX[name] for role, name in ROLES.items()}
