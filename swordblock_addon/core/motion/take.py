"""A Take: one clip of a character and two swords as plain numpy arrays, no Blender.

Everything is in world space, metres, one row per sampled frame (at ``fps``). Feature joints
are ordered parents before children; ``parents`` index into that same list (-1: no feature
ancestor). A joint's matrix is its pose bone's world matrix (Blender bone axes: Y along the
bone), so ``joints[t, j, :3, 3]`` is the bone head.
"""

from dataclasses import dataclass, field

import numpy as np

from ..errors import SwordBlockError

# The joints every feature set must contain, by role. The hips are the upper-leg bones.
ROLE_NAMES = ("left_foot", "right_foot", "left_hip", "right_hip", "centre", "hand")

MIN_FRAMES = 8  # t-6 history and a t+1 target leave at least one example


@dataclass
class Take:
    """One sampled clip: feature joints, the character's sword and the attacker's sword.

    Attributes:
        name: the clip's name (action or file stem).
        fps: the sampling rate of the rows.
        joint_names: J feature joint (bone) names, parents first.
        parents: (J,) int, index of each joint's nearest feature ancestor, -1 for none.
        rest: (J, 4, 4) rest matrices in armature space (``bone.matrix_local``).
        lengths: (J,) rest bone lengths in metres (armature space).
        roles: role name -> joint index, for every name in ``ROLE_NAMES``.
        joints: (T, J, 4, 4) world matrices of the feature joints' pose bones.
        armature: (T, 4, 4) world matrix of the armature object.
        sword: (T, 2, 3) character sword hilt and tip.
        sword_normal: (T, 3) unit normal of the character blade's flat side.
        attacker: (T, 2, 3) attacker sword hilt and tip.
        frames: (T,) the source scene frame of each row (may be fractional).
        source: provenance dict (file, scene, armature, Blender version, ...).
    """

    name: str
    fps: float
    joint_names: tuple
    parents: np.ndarray
    rest: np.ndarray
    lengths: np.ndarray
    roles: dict
    joints: np.ndarray
    armature: np.ndarray
    sword: np.ndarray
    sword_normal: np.ndarray
    attacker: np.ndarray
    frames: np.ndarray
    source: dict = field(default_factory=dict)

    @property
    def num_frames(self):
        """T, the number of sampled rows."""
        return int(self.joints.shape[0])

    @property
    def num_joints(self):
        """J, the number of feature joints."""
        return len(self.joint_names)

    def validate(self):
        """Raise SwordBlockError if shapes, roles or values are inconsistent; return self."""
        T, J = self.num_frames, self.num_joints
        expect = {
            "parents": (self.parents, (J,)),
            "rest": (self.rest, (J, 4, 4)),
            "lengths": (self.lengths, (J,)),
            "joints": (self.joints, (T, J, 4, 4)),
            "armature": (self.armature, (T, 4, 4)),
            "sword": (self.sword, (T, 2, 3)),
            "sword_normal": (self.sword_normal, (T, 3)),
            "attacker": (self.attacker, (T, 2, 3)),
            "frames": (self.frames, (T,)),
        }
        for key, (arr, shape) in expect.items():
            if np.shape(arr) != shape:
                raise SwordBlockError(
                    f"Take '{self.name}': {key} has shape {np.shape(arr)}, expected {shape}")
            if not np.all(np.isfinite(arr)):
                raise SwordBlockError(f"Take '{self.name}': {key} contains NaN or infinite values")
        if T < MIN_FRAMES:
            raise SwordBlockError(
                f"Take '{self.name}' has {T} frames at {self.fps:g} fps; at least {MIN_FRAMES} "
                "are needed (6 frames of history and one to predict)")
        missing = [r for r in ROLE_NAMES if r not in self.roles]
        if missing:
            raise SwordBlockError(f"Take '{self.name}': roles missing: {', '.join(missing)}")
        for role, j in self.roles.items():
            if not 0 <= int(j) < J:
                raise SwordBlockError(f"Take '{self.name}': role {role} has no feature joint")
        for j, p in enumerate(self.parents):
            if not -1 <= p < j:
                raise SwordBlockError(
                    f"Take '{self.name}': joint {self.joint_names[j]} is listed before its parent")
        return self

    def slice(self, start, stop):
        """The rows start..stop-1 as a new Take (arrays are views)."""
        rows = slice(start, stop)
        return Take(
            name=self.name, fps=self.fps, joint_names=self.joint_names, parents=self.parents,
            rest=self.rest, lengths=self.lengths, roles=dict(self.roles),
            joints=self.joints[rows], armature=self.armature[rows], sword=self.sword[rows],
            sword_normal=self.sword_normal[rows], attacker=self.attacker[rows],
            frames=self.frames[rows], source=dict(self.source))
