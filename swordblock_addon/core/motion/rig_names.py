"""Guess a character's roles from its bone names and hierarchy (no Blender).

Recognises the common conventions: Mixamo (``mixamorig:RightHand``), Reallusion CC / the CMU
conversions (``CC_Base_R_Hand``), Bandai Namco (``Hand_R``), Rigify (``DEF-hand.R``, with its
``ORG-``/``MCH-`` helpers), the UE mannequin (``hand_r``), 3ds Max Biped (``Bip01 R Hand``),
DAZ (``rHand``) and plain names (``RightHand``, ``Hand.R``, ``hand_R``).

A name is split into lower-case words (``CC_Base_R_ForearmTwist01`` -> cc, base, r, forearm,
twist, 01); a side word (l, left, r, right) gives the side, helper words (twist, ik, end,
finger and toe names, face parts, ...) mark a bone that is never a feature joint, and the rest
names the body part. Feature joints are the main bones of the body: pelvis, spine chain, neck,
head, clavicles, upper arms, forearms, hands, thighs, shins and feet.
"""

import re
from dataclasses import dataclass

from ..errors import SwordBlockError

# Words that carry no meaning about the body part (rig prefixes).
_PREFIX_WORDS = frozenset((
    "mixamorig", "cc", "base", "def", "joint", "jnt", "bip", "bn", "j", "b", "sk", "bone",
    "armature", "rig", "skeleton", "character", "rl"))

# Any of these words makes a bone a helper, a finger, a toe or part of the face.
_HELPER_WORDS = frozenset((
    "twist", "roll", "share", "helper", "corrective", "correct", "ik", "fk", "pole", "target",
    "end", "nub", "tip", "site", "tweak", "mch", "org", "ctrl", "ctl", "con", "wgt", "vis",
    "jiggle", "breast", "ribs", "facial", "face", "jaw", "eye", "eyes", "eyelid", "tongue",
    "teeth", "lip", "lips", "brow", "ear", "nose", "cheek", "toe", "toes", "toebase", "ball",
    "thumb", "index", "middle", "mid", "ring", "pinky", "little", "finger", "fingers",
    "metacarpal", "palm", "carpal", "weapon", "prop", "attach", "socket", "dummy", "marker",
    "null", "driver", "mechanism", "lattice", "hair", "skirt", "cloth", "cape", "tail", "wing",
    "heel", "elbow", "parent", "offset"))

# The remaining words, joined, name the part.
_PART_WORDS = {
    "hips": ("hip", "hips", "pelvis"),
    "root": ("root", "reference", "master", "origin"),
    "spine": ("spine", "waist", "abdomen", "abdomenlower", "abdomenupper", "torso", "back",
              "lowerback", "upperback", "belly", "stomach", "chest", "upperchest", "chestupper",
              "chestlower", "thorax", "ribcage", "spinelower", "spineupper"),
    "neck": ("neck", "necklower", "neckupper", "necktwist"),
    "head": ("head",),
    "clavicle": ("shoulder", "clavicle", "collar", "collarbone"),
    "upperarm": ("upperarm", "arm", "uparm", "humerus", "shldr", "shldrbend", "upper_arm"),
    "forearm": ("forearm", "lowerarm", "loarm", "radius", "forearmbend"),
    "hand": ("hand", "wrist"),
    "thigh": ("thigh", "upleg", "upperleg", "thighbend", "femur"),
    "shin": ("leg", "lowerleg", "loleg", "calf", "shin", "knee", "shinbend", "tibia"),
    "foot": ("foot", "ankle"),
}
_PART_OF = {word: part for part, words in _PART_WORDS.items() for word in words}
_LIMBS = ("clavicle", "upperarm", "forearm", "hand", "thigh", "shin", "foot")
_AXIAL = ("hips", "spine", "neck", "head")

_WORD = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")


@dataclass(frozen=True)
class BoneName:
    """What a bone's name says: ``side`` 'L', 'R' or None; ``part`` one of hips, root, spine,
    neck, head, clavicle, upperarm, forearm, hand, thigh, shin, foot, 'helper' or None
    (unknown)."""

    side: object
    part: object


@dataclass(frozen=True)
class RigGuess:
    """Roles guessed for a rig: bone names, or None where nothing fits.

    ``joints``: the default feature joints, parents before children; the role bones are
    among them whenever they were found.
    """

    joints: tuple
    left_foot: object
    right_foot: object
    left_hip: object
    right_hip: object
    centre: object
    hand: object


def words(name):
    """The lower-case words of a bone name: 'mixamorig:LeftUpLeg' -> ['mixamorig', 'left',
    'up', 'leg']."""
    out = []
    for chunk in re.split(r"[^A-Za-z0-9]+", name):
        out.extend(w.lower() for w in _WORD.findall(chunk))
    return out


def classify(name):
    """Side and body part of one bone name (see ``BoneName``)."""
    ws = words(name)
    # Blender's duplicate suffix (.001) and Rigify's segment suffix are numbers: ignore them.
    sides = {"l": "L", "left": "L", "r": "R", "right": "R"}
    side = None
    rest = []
    for w in ws:
        if w in sides and side is None:
            side = sides[w]
        elif not w.isdigit() and w not in _PREFIX_WORDS:
            rest.append(w)
    if "neck" in rest:  # CC names its neck bones NeckTwist01/02: they are the neck
        return BoneName(side, "neck" if side is None else "helper")
    if not rest:
        return BoneName(side, None)
    if any(w in _HELPER_WORDS for w in rest):
        return BoneName(side, "helper")
    part = _PART_OF.get("".join(rest))
    if part is None and len(rest) > 1:
        part = _PART_OF.get("_".join(rest))
    if part in _AXIAL + ("root",) and side is not None:
        return BoneName(side, "helper")  # e.g. Rigify's DEF-pelvis.L
    if part in _LIMBS and side is None:
        return BoneName(side, None)
    return BoneName(side, part)


def parent_indices(names, parents):
    """Parents as indices into ``names`` (-1: none) from indices or parent names (None/'')."""
    index = {n: i for i, n in enumerate(names)}
    out = []
    for i, p in enumerate(parents):
        if p is None or p == "" or (isinstance(p, int) and p < 0):
            out.append(-1)
        elif isinstance(p, str):
            if p not in index:
                raise SwordBlockError(f"Bone '{names[i]}' has parent '{p}', which is not a bone")
            out.append(index[p])
        else:
            out.append(int(p))
    return out


def hierarchy_order(names, parents):
    """Indices of all bones, parents before children (depth first, children in input
    order)."""
    par = parent_indices(names, parents)
    children = [[] for _ in names]
    roots = []
    for i, p in enumerate(par):
        (children[p] if p >= 0 else roots).append(i)
    order = []
    stack = list(reversed(roots))
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(children[i]))
    if len(order) != len(names):
        raise SwordBlockError("The bone hierarchy has a cycle")
    return order


def _ancestors(i, par):
    out = []
    while par[i] >= 0:
        i = par[i]
        out.append(i)
    return out


def feature_parents(names, parents, joints):
    """For each joint name in ``joints``, the index in ``joints`` of its nearest ancestor that
    is also in ``joints`` (-1: none)."""
    par = parent_indices(names, parents)
    index = {n: i for i, n in enumerate(names)}
    where = {n: k for k, n in enumerate(joints)}
    out = []
    for name in joints:
        p = next((where[names[a]] for a in _ancestors(index[name], par) if names[a] in where),
                 -1)
        out.append(p)
    return tuple(out)


def hips(foot_l, foot_r, names, parents):
    """The hip bones of the root frame: on each foot's chain, the child of the lowest common
    ancestor of the two feet (usually the upper-leg bones). Returns (left_hip, right_hip)."""
    par = parent_indices(names, parents)
    index = {n: i for i, n in enumerate(names)}
    for foot in (foot_l, foot_r):
        if foot not in index:
            raise SwordBlockError(f"Foot bone '{foot}' is not in the armature")
    chain_l = [index[foot_l]] + _ancestors(index[foot_l], par)
    chain_r = [index[foot_r]] + _ancestors(index[foot_r], par)
    common = set(chain_l) & set(chain_r)
    if not common:
        raise SwordBlockError(
            f"The feet '{foot_l}' and '{foot_r}' are in separate bone trees; they need a "
            "common ancestor (the pelvis)")
    lca = next(i for i in chain_l if i in common)
    if lca in (index[foot_l], index[foot_r]):
        raise SwordBlockError(
            f"The feet '{foot_l}' and '{foot_r}' are on one chain; pick one bone per leg")
    hip_l = chain_l[chain_l.index(lca) - 1]
    hip_r = chain_r[chain_r.index(lca) - 1]
    return names[hip_l], names[hip_r]


def guess(names, parents, *, heads=None, deform=None, max_joints=24):
    """Guess feature joints and roles for a rig.

    Args:
        names: bone names.
        parents: parent of each bone, as an index (-1 none) or a name (None/'' none).
        heads: optional rest head positions (x, y, z), z up: between two equally deep
            candidates for one part, the lower wins.
        deform: optional per-bone deform flags; when any bone deforms, only deform bones
            are candidates.
        max_joints: the most feature joints; extra spine and neck bones are dropped from
            the middle of their chains.

    Returns:
        RigGuess. Limbs keep their topmost bone of each part (Rigify's ``.001`` segments and
        the like are left out), the axial chain keeps every bone.
    """
    rig = _Rig.of(names, parents, heads, deform)
    picked = _limbs(rig)
    limb_bones = {i for i in picked.values() if i is not None}
    axial = _axial(rig, limb_bones)
    if not axial and not limb_bones:
        return RigGuess((), None, None, None, None, None, None)
    joints = limb_bones | set(axial)
    foot_l, foot_r = picked[("foot", "L")], picked[("foot", "R")]
    hip_l, hip_r = _hip_pair(rig, foot_l, foot_r)
    if hip_l is not None:
        joints.update((hip_l, hip_r, rig.par[hip_l]))
    centre = _centre(rig, picked, joints)
    hand = picked[("hand", "R")] if picked[("hand", "R")] is not None else picked[("hand", "L")]
    keep = {i for i in (foot_l, foot_r, hand, centre, hip_l, hip_r) if i is not None}
    if hip_l is not None:
        keep.add(rig.par[hip_l])
    ordered = _trimmed(rig, [i for i in rig.order if i in joints], keep, max_joints)

    def name(i):
        return None if i is None else rig.names[i]

    return RigGuess(tuple(rig.names[i] for i in ordered), name(foot_l), name(foot_r),
                    name(hip_l), name(hip_r), name(centre), name(hand))


@dataclass
class _Rig:
    """A rig as ``guess`` reads it: names, parent indices, bones parents first, depths, each
    name's classification and whether a bone may be a feature joint, rest heads (or None)."""

    names: list
    par: list
    order: list
    depth: dict
    info: list
    allowed: list
    heads: object

    @classmethod
    def of(cls, names, parents, heads, deform):
        names = list(names)
        par = parent_indices(names, parents)
        order = hierarchy_order(names, par)
        depth = {}
        for i in order:
            depth[i] = 0 if par[i] < 0 else depth[par[i]] + 1
        if deform is not None and any(deform):
            allowed = [bool(d) for d in deform]
        elif any(n.startswith("DEF-") for n in names):  # Rigify: only its deform bones
            allowed = [n.startswith("DEF-") for n in names]
        else:
            allowed = [True] * len(names)
        return cls(names, par, order, depth, [classify(n) for n in names], allowed, heads)

    def candidate(self, i):
        return self.allowed[i] and self.info[i].part not in (None, "helper")

    def of_part(self, part, side, among):
        return [i for i in among if self.candidate(i) and self.info[i].part == part
                and self.info[i].side == side]


def _limbs(rig):
    """{(part, side): bone index or None} of every limb part: the shallowest (then lowest)
    candidate, and above a hand or foot only bones on its chain, the topmost bone of each
    part (Rigify splits limbs into .001 segments; twist bones hang beside the chain)."""
    def pick(part, side):
        found = rig.of_part(part, side, rig.order)
        if rig.heads is None:
            return min(found, key=lambda i: rig.depth[i], default=None)
        return min(found, key=lambda i: (rig.depth[i], rig.heads[i][2]), default=None)

    picked = {(part, side): pick(part, side) for side in "LR" for part in _LIMBS}
    for side in "LR":
        for end, chain in (("hand", ("forearm", "upperarm", "clavicle")),
                           ("foot", ("shin", "thigh"))):
            e = picked[(end, side)]
            if e is None:
                continue
            up = _ancestors(e, rig.par)
            for part in chain:
                found = rig.of_part(part, side, up)
                picked[(part, side)] = found[-1] if found else None  # topmost on the chain
    return picked


def _axial(rig, limb_bones):
    """The axial bones kept: ancestors of a limb bone or of the head bone (drops stray
    spine-named props and extra heads), and the axial chain going on above them (Rigify's
    neck and head are spine.004-6)."""
    axial = [i for i in rig.order if rig.candidate(i) and rig.info[i].part in _AXIAL]
    head_bones = [i for i in axial if rig.info[i].part == "head"]
    above = set()
    for e in sorted(limb_bones) + head_bones[:1]:
        above.update(_ancestors(e, rig.par))
    keep = []
    for i in axial:
        if i in above or i in head_bones[:1] or rig.par[i] in keep:
            keep.append(i)
    return keep


def _hip_pair(rig, foot_l, foot_r):
    """The hips (indices, or None, None): on each foot's chain, the child of the feet's lowest
    common ancestor (the pelvis, whatever it is called)."""
    if foot_l is None or foot_r is None:
        return None, None
    try:
        return tuple(rig.names.index(h) for h in
                     hips(rig.names[foot_l], rig.names[foot_r], rig.names, rig.par))
    except SwordBlockError:
        return None, None


def _centre(rig, picked, joints):
    """The chest: where the arms branch off the spine (on the parent chain of a clavicle or
    upper arm), else the last spine bone."""
    for side in ("R", "L"):
        top = next((picked[(p, side)] for p in ("clavicle", "upperarm")
                    if picked[(p, side)] is not None), None)
        if top is not None:
            centre = next((a for a in _ancestors(top, rig.par) if a in joints), None)
            if centre is not None:
                return centre
    spine = [i for i in rig.order if i in joints and rig.info[i].part == "spine"]
    return spine[-1] if spine else None


def _trimmed(rig, ordered, keep, max_joints):
    """``ordered`` less spine and neck bones from the middle of their chains (never those in
    ``keep``, nor a root) until at most ``max_joints`` remain."""
    ordered = list(ordered)
    while len(ordered) > max_joints:
        droppable = [i for i in ordered if rig.info[i].part in ("spine", "neck")
                     and i not in keep and rig.par[i] >= 0]
        if not droppable:
            break
        ordered.remove(droppable[len(droppable) // 2])
    return ordered
