"""The canonical skeleton that models are defined on, the mapping of a character's bones
onto it, and the retarget maths both ways (no Blender).

The canonical skeleton is the humanoid's 24 joints (core/motion/humanoid.py), which the
generated sessions are recorded on: the bundled model is trained on it, so any mapped rig
uses it without retraining.

Retarget in (a character's world pose -> canonical world pose) is a similarity of the world
and one rotation offset per mapped bone:

    p' = c + s (p - c)                 every point (joint heads, both swords), s = canonical
                                       height / the character's height, c a fixed centre
    C_j = W_b @ O_b                    rotation of canonical joint j from its bone b

``O_b = (Q_b R_b)^T F^T R_j`` is computed once from two poses of one moment: ``R_b``, ``R_j``
the rotations, ``F`` the turn between the two facings (right and up), ``Q_b`` the swing that
turns the bone's direction (towards its next mapped joint down the chain) onto the canonical
one, so a T-pose and an A-pose give the same canonical pose for the same world directions,
and bone rolls cancel. The poses are the two rests, or (the drive, the export) the rig's
first frame against the canonical rest or the generated guard, whichever is nearer: a mocap
rest can be no human pose at all (CMU's folds the legs up, Bandai's turns the chest from the
hips), and only a pose shows which way a bone is rolled. The sword hand's offset is taken
from the grip instead: the canonical hand holds the sword as the generated character does
(``humanoid.GRIP_ROTATION``, on the flat's side nearer the hand's own bone), and the
canonical hand's head is moved along its own axes so that the hilt sits at the generated
grip point (``humanoid.GRIP``; a rig whose hand bone runs from the hilt, as the Reallusion
fighter's, holds it at the wrist), so the model sees the hand-sword relation it learned.

Canonical joints without a bone are virtual: between two mapped joints of a chain (spine
joints, a missing neck or clavicle) they take the blend of their neighbours' rotations and
positions; at a chain's end (head top, toes) they move rigidly with their parent.

Retarget out is the exact inverse for the mapped bones: ``W_b = C_j @ O_b^T`` and the root
bone's head ``c + (p' - c) / s``; the other bones keep their own offsets, so bone lengths do
not change and a hilt fixed in the hand stays there.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import SwordBlockError
from . import features, humanoid, rig_names
from .skeleton import matrix_to_quaternion, normalized, orthonormal_frame, quaternion_to_matrix

JOINT_NAMES = humanoid.JOINT_NAMES
PARENTS = humanoid.PARENTS
ROLES = humanoid.ROLES

# The joints a mapping must give (the others can be virtual).
REQUIRED = ("Hips", "Spine3", "Head", "LeftArm", "LeftForeArm", "LeftHand", "RightArm",
            "RightForeArm", "RightHand", "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg",
            "RightLeg", "RightFoot")
# Each joint's chain on: the joints whose first mapped one sets the bone's direction.
_CHAIN = {"Hips": ("Spine", "Spine1", "Spine2", "Spine3", "Neck", "Head"),
          "Spine": ("Spine1", "Spine2", "Spine3", "Neck", "Head"),
          "Spine1": ("Spine2", "Spine3", "Neck", "Head"), "Spine2": ("Spine3", "Neck", "Head"),
          "Spine3": ("Neck", "Head"), "Neck": ("Head",),
          **{f"{s}Shoulder": (f"{s}Arm", f"{s}ForeArm") for s in ("Left", "Right")},
          **{f"{s}Arm": (f"{s}ForeArm", f"{s}Hand") for s in ("Left", "Right")},
          **{f"{s}ForeArm": (f"{s}Hand",) for s in ("Left", "Right")},
          **{f"{s}UpLeg": (f"{s}Leg", f"{s}Foot") for s in ("Left", "Right")},
          **{f"{s}Leg": (f"{s}Foot",) for s in ("Left", "Right")},
          **{f"{s}Foot": (f"{s}ToeBase",) for s in ("Left", "Right")}}
_TOE_HELPER = frozenset(("share", "helper", "twist", "roll", "end", "nub", "corrective"))
_LIMB_PARTS = {"clavicle": "Shoulder", "upperarm": "Arm", "forearm": "ForeArm", "hand": "Hand",
               "thigh": "UpLeg", "shin": "Leg", "foot": "Foot"}


def rig():
    """(joint_names, parents, rest (J, 4, 4), lengths (J,)) of the canonical skeleton."""
    return humanoid.rig()


def _height(heads, index):
    """A rig's size that does not depend on its rest pose (some mocap rests fold the legs
    up): hips to head plus the mean leg (thigh to knee to ankle), from joint heads (J, 3)
    and ``index`` {canonical joint: row}."""
    d = lambda a, b: float(np.linalg.norm(heads[index[a]] - heads[index[b]]))   # noqa: E731
    legs = [d(f"{s}UpLeg", f"{s}Leg") + d(f"{s}Leg", f"{s}Foot") for s in ("Left", "Right")]
    return d("Hips", "Head") + 0.5 * sum(legs)


CANONICAL_HEIGHT = _height(rig()[2][:, :3, 3], humanoid.JOINT_INDEX)


def guard_centre(mapping, heads, guard, unit=1.0):
    """Where the centre (chest) of the canonical ``guard`` (J, 4, 4; the generated
    session's, core/generate/sparring.guard) is in a mapped rig's root frame (3,), metres,
    at the rig's size: a retargeted drive steps from the guard, so strikes aim there.
    ``heads`` {bone: rest head}, armature units of ``unit`` metres."""
    index = {j: k for k, j in enumerate(n for n in JOINT_NAMES if mapping.get(n))}
    rows = np.array([heads[mapping[n]] for n in index], dtype=np.float64)
    joints = np.asarray(guard, dtype=np.float64)
    r = humanoid.role_indices()
    root = features.root_frame(*(joints[r[k], :3, 3] for k in (
        "left_foot", "right_foot", "left_hip", "right_hip")))
    local = (joints[r["centre"], :3, 3] - root[:3, 3]) @ root[:3, :3]
    return local * _height(rows, index) * unit / CANONICAL_HEIGHT


# ---------------------------------------------------------------------- the mapping guess

def guess_mapping(names, parents, *, heads=None, deform=None):
    """{canonical joint: bone name or None} guessed from bone names and the hierarchy (the
    families ``rig_names`` knows): limbs by part and side, the hips where the spine and the
    legs meet, the spine bones between it and the chest spread over Spine..Spine3 (the
    chest is Spine3), the first neck bone, the head, a toe and a head-top end if named."""
    guess = rig_names.guess(names, parents, heads=heads, deform=deform, max_joints=10 ** 6)
    names = list(names)
    par = rig_names.parent_indices(names, parents)
    index = {n: i for i, n in enumerate(names)}
    info = {n: rig_names.classify(n) for n in guess.joints}
    out = {j: None for j in JOINT_NAMES}
    for n, bn in info.items():
        if bn.part in _LIMB_PARTS and bn.side:
            key = ("Left" if bn.side == "L" else "Right") + _LIMB_PARTS[bn.part]
            if out[key] is None:
                out[key] = n

    def up(name):
        i, chain = index[name], []
        while par[i] >= 0:
            i = par[i]
            chain.append(names[i])
        return chain

    chest = guess.centre
    thigh = out["LeftUpLeg"] or out["RightUpLeg"]
    if chest is not None and thigh is not None:
        above_chest = [chest] + up(chest)
        hips = next((a for a in up(thigh) if a in above_chest), None)
        out["Hips"] = hips
        if hips is not None:
            spine = list(reversed(above_chest[:above_chest.index(hips)]))   # hips -> chest
            k = len(spine)
            slots = [3] if k == 1 else [int(round(i * 3 / (k - 1))) for i in range(k)]
            for bone, slot in zip(spine, slots):
                if out[("Spine", "Spine1", "Spine2", "Spine3")[slot]] is None:
                    out[("Spine", "Spine1", "Spine2", "Spine3")[slot]] = bone
            if k > 4:                                  # evenly spaced, chest last
                for slot, at in enumerate(np.round(np.linspace(0, k - 1, 4)).astype(int)):
                    out[("Spine", "Spine1", "Spine2", "Spine3")[slot]] = spine[at]
    heads_found = [n for n, bn in info.items() if bn.part == "head"]
    if not heads_found and chest is not None:   # a spine that runs on into neck and head
        above = [chest]                         # (Rigify's metarig: spine.004 to .006)
        while True:
            kids = [n for n in names if par[index[n]] == index[above[-1]]
                    and rig_names.classify(n).part == "spine"]
            if len(kids) != 1:
                break
            above.append(kids[0])
        heads_found = above[-1:] if len(above) > 1 else []
    if heads_found and chest is not None:
        head = heads_found[0]
        out["Head"] = head
        between = [a for a in up(head)]
        neck = [a for a in reversed(between[:between.index(chest)])] if chest in between else []
        if neck:
            out["Neck"] = neck[0]
        children = [n for n in names if par[index[n]] == index[head]]
        top = [n for n in children if {"end", "top", "headtop", "nub"} & set(rig_names.words(n))]
        if top:
            out["HeadTop_End"] = top[0]
    for side in ("Left", "Right"):
        foot = out[f"{side}Foot"]
        if foot is not None:
            kids = [n for n in names if par[index[n]] == index[foot]
                    and {"toe", "toes", "toebase", "ball"} & set(rig_names.words(n))]
            if kids:        # the real toe before a helper beside it (CC's ToeBaseShareBone)
                kids.sort(key=lambda n: bool(_TOE_HELPER & set(rig_names.words(n))))
                out[f"{side}ToeBase"] = kids[0]
    return out


def mapping_problem(mapping, bones=None):
    """One message naming what keeps ``mapping`` from driving the canonical skeleton (the
    required joints without a bone, bones not in ``bones``, a bone mapped twice), or None."""
    missing = [j for j in REQUIRED if not mapping.get(j)]
    if missing:
        return ("The bone mapping misses joints the model needs: " + ", ".join(missing)
                + " (SwordBlock > Roles > Mapping)")
    used = [b for b in mapping.values() if b]
    if bones is not None:
        unknown = [b for b in used if b not in bones]
        if unknown:
            return f"The bone mapping names bones the armature lacks: {', '.join(unknown)}"
    twice = sorted({b for b in used if used.count(b) > 1})
    if twice:
        return f"The bone mapping uses bone {twice[0]} for more than one joint"
    return None


def humanoid_problem(names, parents):
    """Why an armature is not a humanoid SwordBlock can map (a sentence), or None."""
    mapping = guess_mapping(names, parents)
    found = [j for j in REQUIRED if mapping.get(j)]
    if len(found) < len(REQUIRED) // 2:
        return (f"it does not look like a humanoid: of the {len(REQUIRED)} main body joints "
                f"(hips, spine, head, arms, legs) its bone names give {len(found)}")
    return None


# ---------------------------------------------------------------------- the retarget

def _rotations(m):
    """Pure rotations (..., 3, 3) of matrices (..., 4, 4) or (..., 3, 3) (scale removed)."""
    m = np.asarray(m, dtype=np.float64)[..., :3, :3]
    return orthonormal_frame(m[..., :, 0], m[..., :, 1])


def _swing(a, b):
    """The smallest rotation (3, 3) taking direction ``a`` onto ``b``."""
    a, b = normalized(a), normalized(b)
    v, c = np.cross(a, b), float(np.dot(a, b))
    if c < -1.0 + 1e-9:                                # opposite: half a turn about any normal
        n = normalized(np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0]))
        return 2.0 * np.outer(n, n) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


def _facing(heads, index):
    """A rig's facing (3, 3) from joint heads and ``index`` {canonical joint: row}: columns
    right x up (its back), up (hips to head) and their cross product; right = left to right
    thigh. Two facings give the turn between two rigs."""
    h = lambda j: heads[index[j]]                                          # noqa: E731
    up = normalized(h("Head") - h("Hips"))
    right = h("RightUpLeg") - h("LeftUpLeg")
    return orthonormal_frame(np.cross(right, up), up)


def _offsets(pose, cpose, mapped, where):
    """The offsets O_b (M, 3, 3) that make the canonical pose ``cpose`` (J, 4, 4) of the
    mapped joints ``mapped`` out of the rig's ``pose`` (M, 4, 4) of the same moment (both in
    their own armature space; turned onto one facing), and the mean swing (radians) they
    needed: each bone's direction is taken as the rig's, its roll as the canonical's."""
    names = JOINT_NAMES
    heads, chead = pose[:, :3, 3], cpose[:, :3, 3]
    F = _facing(chead, humanoid.JOINT_INDEX) @ _facing(heads, where).T
    R = _rotations(pose)
    offsets = np.empty((len(mapped), 3, 3))
    swings, angles = {}, []
    for k, j in enumerate(mapped):
        name = names[j]
        nxt = next((n for n in _CHAIN.get(name, ()) if n in where), None)
        if nxt is not None:
            a, b = heads[where[nxt]] - heads[k], F.T @ (chead[humanoid.JOINT_INDEX[nxt]] - chead[j])
            Q = _swing(a, b)
            angles.append(np.arccos(np.clip(np.dot(normalized(a), normalized(b)), -1, 1)))
        else:                       # a chain's end: its parent's swing
            p, Q = PARENTS[j], np.eye(3)
            while p >= 0:
                if names[p] in swings:
                    Q = swings[names[p]]
                    break
                p = PARENTS[p]
        swings[name] = Q
        offsets[k] = (Q @ R[k]).T @ F.T @ cpose[j, :3, :3]
    return offsets, float(np.mean(angles))


@dataclass
class Retarget:
    """A character's mapped bones <-> the canonical skeleton (see the module docstring).

    ``bones``: the mapped bone names, parents first (the order of the character's arrays);
    ``slots`` (M,): the canonical joint of each; ``offsets`` (M, 3, 3) the O_b; ``scale`` s;
    ``centre`` c (3,), world; ``virtual``: (joint, a, b, t) for a virtual joint between
    canonical joints a and b (b = -1: rigid with parent a) at fraction t; ``hand`` the sword
    hand's row, ``hand_shift`` (3,) the canonical hand head's move in its own frame
    (canonical metres) that puts the hilt at the generated grip.
    """

    bones: tuple
    slots: np.ndarray
    offsets: np.ndarray
    scale: float
    centre: np.ndarray
    virtual: tuple
    rest: np.ndarray            # canonical rest (J, 4, 4)
    hand: int
    hand_shift: np.ndarray

    @classmethod
    def build(cls, mapping, bone_rest, order, armature_world, *, grip=None, posed=None,
              guard=None):
        """From ``mapping`` {canonical joint: bone or None}, the bones' armature-space rest
        matrices ``bone_rest`` {bone: (4, 4)}, ``order`` (bone names parents first), the
        armature's world matrix (its scale sets the height in metres) and, for the sword
        hand, ``grip`` = (hand world (4, 4), sword world rotation (3, 3), hilt world (3,))
        at one frame (None: the hand's offset from the rests like any bone, its head kept).
        ``posed`` {bone: (4, 4)} armature space: the bones at one moment (the drive's
        start), whose roll the offsets then take from the canonical rest or ``guard``
        (J, 4, 4; the generated session's guard), whichever that pose is nearer; without it
        from the rests (a mocap rest can be no human pose: limbs folded along the body, the
        chest turned from the hips, so only a pose shows the rolls). SwordBlockError for an
        incomplete mapping."""
        problem = mapping_problem(mapping, set(bone_rest))
        if problem:
            raise SwordBlockError(problem)
        names, _, crest, _ = rig()
        rank = {b: i for i, b in enumerate(order)}
        mapped = sorted((j for j, n in enumerate(names) if mapping.get(n)),
                        key=lambda j: rank[mapping[names[j]]])
        bones = tuple(mapping[names[j]] for j in mapped)
        where = {names[j]: k for k, j in enumerate(mapped)}
        arm = np.asarray(armature_world, dtype=np.float64)
        unit = float(np.cbrt(abs(np.linalg.det(arm[:3, :3]))))
        rest = np.array([bone_rest[b] for b in bones], dtype=np.float64)
        heads = rest[:, :3, 3]
        height = _height(heads, where) * unit
        if not height > 1e-6:
            raise SwordBlockError("the mapped hips, head and legs have no length at rest")
        if posed is None:
            offsets, _ = _offsets(rest, crest, mapped, where)
        else:                       # a moment's pose, against the canonical rest or guard
            pose = np.array([posed[b] for b in bones], dtype=np.float64)
            poses = (crest,) if guard is None else (crest, np.asarray(guard, np.float64))
            offsets, _ = min((_offsets(pose, c, mapped, where) for c in poses),
                             key=lambda o: o[1])
        k = where[ROLES["hand"]]
        shift = np.zeros(3)
        if grip is not None:
            hand_world, sword_rot, hilt = (np.asarray(g, dtype=np.float64) for g in grip)
            turn = _rotations(hand_world).T @ _rotations(sword_rot)
            # the flat's two sides are alike: the one that keeps the hand nearer its bone
            grips = [turn @ flip @ humanoid.GRIP_ROTATION.T for flip in (
                np.eye(3), np.diag([-1.0, 1.0, -1.0]))]
            offsets[k] = max(grips, key=lambda g: np.trace(offsets[k].T @ g))
            hand_rot = _rotations(hand_world) @ offsets[k]          # the canonical hand's
            held = hand_rot.T @ (hilt - hand_world[:3, 3]) * CANONICAL_HEIGHT / height
            shift = held - humanoid.GRIP
        chead = crest[:, :3, 3]
        virtual = []
        for j, name in enumerate(names):
            if name in where:
                continue
            a = PARENTS[j]
            b = next((humanoid.JOINT_INDEX[n] for n in _CHAIN.get(name, ()) if n in where), -1)
            t = 0.0
            if b >= 0:
                span = np.linalg.norm(chead[b] - chead[a])
                t = float(np.linalg.norm(chead[j] - chead[a]) / max(span, 1e-9))
            virtual.append((j, a, b, t))
        return cls(bones, np.array(mapped), offsets, CANONICAL_HEIGHT / height,
                   arm[:3, 3].copy(), tuple(virtual), crest, k, shift)

    # -------------------------------------------------------------- in

    def points_in(self, points):
        """World points (..., 3) -> canonical world."""
        return self.centre + self.scale * (np.asarray(points, dtype=np.float64) - self.centre)

    def points_out(self, points):
        """Canonical world points (..., 3) -> the character's world."""
        return self.centre + (np.asarray(points, dtype=np.float64) - self.centre) / self.scale

    def joints_in(self, world):
        """World matrices of the mapped bones (..., M, 4, 4) -> the canonical joints'
        (..., J, 4, 4), pure rotations."""
        world = np.asarray(world, dtype=np.float64)
        lead = world.shape[:-3]
        out = np.zeros(lead + (len(JOINT_NAMES), 4, 4))
        out[..., 3, 3] = 1.0
        mapped = np.zeros(world.shape)
        mapped[..., :3, :3] = _rotations(world) @ self.offsets
        mapped[..., :3, 3] = self.points_in(world[..., :3, 3])
        mapped[..., self.hand, :3, 3] += mapped[..., self.hand, :3, :3] @ self.hand_shift
        mapped[..., 3, 3] = 1.0
        out[..., self.slots, :, :] = mapped
        crest = self.rest
        for j, a, b, t in self.virtual:           # parents first: a is set before j
            if b < 0:
                local = np.linalg.inv(crest[a]) @ crest[j]
                out[..., j, :, :] = out[..., a, :, :] @ local
                out[..., j, :3, :3] = _rotations(out[..., j, :, :])
                continue
            qa = matrix_to_quaternion(out[..., a, :3, :3] @ crest[a, :3, :3].T)
            qb = matrix_to_quaternion(out[..., b, :3, :3] @ crest[b, :3, :3].T)
            qb = np.where((np.sum(qa * qb, axis=-1) < 0)[..., None], -qb, qb)
            q = (1.0 - t) * qa + t * qb
            q = q / np.linalg.norm(q, axis=-1, keepdims=True)
            out[..., j, :3, :3] = quaternion_to_matrix(q) @ crest[j, :3, :3]
            out[..., j, :3, 3] = (1.0 - t) * out[..., a, :3, 3] + t * out[..., b, :3, 3]
        return out

    def take_in(self, take, bones_world=None):
        """A canonical Take (core.take.Take) of a Take of the mapped bones (its
        ``joint_names`` are ``self.bones``): joints retargeted, swords moved by the world
        similarity, the canonical names, parents, rest and roles."""
        from .take import Take
        if tuple(take.joint_names) != self.bones:
            raise SwordBlockError("the take's joints are not the mapped bones")
        names, parents, rest, lengths = rig()
        return Take(
            name=take.name, fps=take.fps, joint_names=names, parents=np.array(parents),
            rest=rest, lengths=lengths, roles=humanoid.role_indices(),
            joints=self.joints_in(take.joints), armature=take.armature,
            sword=self.points_in(take.sword), sword_normal=take.sword_normal,
            attacker=self.points_in(take.attacker), frames=take.frames,
            source=dict(take.source, retarget={"scale": self.scale, "bones": list(self.bones)}))

    # -------------------------------------------------------------- out

    def out_factors(self, frame=None, space=None, scale=None):
        """``(left (4, 4), right (M, 4, 4))`` with ``joints_out(m) = left @ m[..., slots, :,
        :] @ right``: on the left the world similarity's inverse (``points_out``), on the
        right each bone's offset times ``s`` (which the similarity's ``1 / s`` takes off the
        rotations again) and the sword hand's shift. Folded in once for a caller that poses
        every step: ``frame`` (4, 4), the frame the input matrices are in (a drive's root
        frame); ``space`` (4, 4), the space the results are wanted in (the armature's);
        ``scale`` (M, 3), each result's axes scaled (a rig's bone scale)."""
        left = np.eye(4)
        left[:3, :3] /= self.scale
        left[:3, 3] = self.points_out(np.zeros(3))          # where the origin goes
        right = np.zeros((len(self.slots), 4, 4))
        right[:, :3, :3] = self.scale * np.swapaxes(self.offsets, -1, -2)
        right[self.hand, :3, 3] = -self.hand_shift
        right[:, 3, 3] = 1.0
        if frame is not None:
            left = left @ frame
        if space is not None:
            left = space @ left
        if scale is not None:
            right[:, :, :3] *= np.asarray(scale, dtype=np.float64)[:, None, :]
        return left, right

    def joints_out(self, canonical, factors=None):
        """Canonical world matrices (..., J, 4, 4) -> world rotations and heads of the
        mapped bones (..., M, 4, 4) (pure rotations; a non-root bone's head is where the
        canonical joint's is, which the pose writer replaces by the bone's own offset).
        ``factors``: ``out_factors``'s, for matrices in another frame or bones scaled."""
        left, right = self.out_factors() if factors is None else factors
        return left @ np.asarray(canonical, dtype=np.float64)[..., self.slots, :, :] @ right
