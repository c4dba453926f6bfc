"""The character's body volume (capsules along its bones) and whether a strike was blocked.

The body is the trunk, head and legs: the bones on the path from the root joint to the centre
role, from the centre up to the highest joint (neck and head), a pelvis capsule between the
hips and each leg from the hip down to the foot and its children. Arms are left out: they hold
the sword, and a blade meeting them first is a block gone wrong, not a body hit. A bone's
capsule runs from its head to its tail (head + length along its Y axis). No bpy.
"""

from dataclasses import dataclass

import numpy as np

from ..motion.features import closest_points

CONTACT = 0.03  # blades closer than this (metres) touch

_RADIUS = {"trunk": 0.14, "neck": 0.06, "head": 0.10, "pelvis": 0.12, "thigh": 0.08,
           "shin": 0.06, "foot": 0.045}


@dataclass(frozen=True)
class Body:
    """Capsules of a rig: ``bones`` (K,) joint index of each capsule (or -1 for the pelvis,
    which runs between the two hip heads), ``radii`` (K,) metres, ``kinds`` names."""

    bones: tuple
    radii: tuple
    kinds: tuple

    @classmethod
    def for_take(cls, take):
        """The body of a take's rig, found from its parents, roles and joint heights."""
        parents = [int(p) for p in take.parents]
        roles = take.roles

        def chain(joint, stop=-1):
            out = []
            while joint != stop and joint >= 0:
                out.append(joint)
                joint = parents[joint]
            return out[::-1]

        centre = int(roles["centre"])
        trunk = chain(centre)
        children = {j: [c for c, p in enumerate(parents) if p == j] for j in range(len(parents))}
        descend = {centre}
        stack = [centre]
        while stack:
            j = stack.pop()
            descend.update(children[j])
            stack.extend(children[j])
        hand = int(roles["hand"])
        hand_side = set(chain(hand))
        # heights over the take, not at rest: a mocap rest can fold limbs anywhere (CMU's
        # raises the arms above the head)
        heads_z = np.asarray(take.joints)[:, :, 2, 3].mean(axis=0)
        candidates = [j for j in descend - hand_side if j != centre]
        bones, kinds = list(trunk), ["trunk"] * len(trunk)
        if candidates:
            top = max(candidates, key=lambda j: heads_z[j])
            for j in chain(top, stop=centre):  # the last 20 cm below the top are the head
                bones.append(j)
                kinds.append("head" if heads_z[j] > heads_z[top] - 0.2 else "neck")
        bones.append(-1)
        kinds.append("pelvis")
        for side in ("left", "right"):
            hip, foot = int(roles[f"{side}_hip"]), int(roles[f"{side}_foot"])
            leg = chain(foot, stop=parents[hip])
            below = [c for c in children[foot]]
            for k, j in enumerate(leg + below):
                bones.append(j)
                kinds.append("thigh" if k == 0 else "shin" if j not in (foot, *below) else "foot")
        return cls(tuple(bones), tuple(_RADIUS[k] for k in kinds), tuple(kinds))

    def segments(self, take_or_joints, lengths=None, roles=None):
        """(T, K, 2, 3) capsule end points per row from a Take (or joints (T, J, 4, 4) with
        ``lengths`` and ``roles``)."""
        if lengths is None:
            take = take_or_joints
            joints, lengths, roles = take.joints, take.lengths, take.roles
        else:
            joints = take_or_joints
        joints = np.asarray(joints, dtype=np.float64)
        lengths = np.asarray(lengths, dtype=np.float64)
        idx = np.array(self.bones)
        safe = np.where(idx < 0, 0, idx)
        bones = joints[:, safe]
        head = bones[:, :, :3, 3]
        tail = head + bones[:, :, :3, 1] * lengths[safe][None, :, None]
        pelvis = idx < 0
        if np.any(pelvis):
            head[:, pelvis] = joints[:, None, int(roles["left_hip"]), :3, 3]
            tail[:, pelvis] = joints[:, None, int(roles["right_hip"]), :3, 3]
        return np.stack([head, tail], axis=2)


def point_segment_distance(points, a, b):
    """(...,) distance of points (..., 3) from segments a-b (..., 3)."""
    ab = b - a
    t = np.sum((points - a) * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-12)
    closest = a + np.clip(t, 0.0, 1.0)[..., None] * ab
    return np.linalg.norm(points - closest, axis=-1)


def inside_body(points, segments, body):
    """(T,) bool: whether each row's point (T, 3) lies inside any capsule of ``body``, whose
    end points per row are ``segments`` (T, K, 2, 3) (``Body.segments``)."""
    points = np.asarray(points, dtype=np.float64)[:, None, :]
    dist = point_segment_distance(points, segments[:, :, 0], segments[:, :, 1])
    return np.any(dist < np.asarray(body.radii)[None, :], axis=1)


def blade_distance(take):
    """(T,) distance between the character's and the attacker's blade segments."""
    dist, _, _ = closest_points(take.sword[:, 0], take.sword[:, 1],
                                take.attacker[:, 0], take.attacker[:, 1])
    return dist


def strike_outcomes(take, strikes, *, contact=CONTACT, body=None):
    """For each strike window ``(start_row, stop_row)`` (stop exclusive): ``(blocked,
    contact_row, hit_row)``. ``contact_row`` is the first row whose blades are closer than
    ``contact`` metres, ``hit_row`` the first row whose attacker tip is inside the body (None
    when it never happens). Blocked: the blades met strictly before any hit."""
    body = Body.for_take(take) if body is None else body
    touching = blade_distance(take) < contact
    hit = inside_body(take.attacker[:, 1], body.segments(take), body)
    out = []
    for start, stop in strikes:
        start, stop = max(int(start), 0), min(int(stop), take.num_frames)
        c = np.flatnonzero(touching[start:stop])
        h = np.flatnonzero(hit[start:stop])
        c_row = int(start + c[0]) if c.size else None
        h_row = int(start + h[0]) if h.size else None
        blocked = c_row is not None and (h_row is None or c_row < h_row)
        out.append((bool(blocked), c_row, h_row))
    return out


def strike_windows(take, *, engage=1.0, pad=0.8, merge=0.3):
    """Strike windows ``[(start_row, stop_row)]`` of a take without strike events: runs of
    rows whose attacker tip is within ``engage`` metres of the centre bone head (runs less
    than ``merge`` seconds apart joined), widened by ``pad`` seconds before (the wind-up)
    but not into the previous window."""
    centre = take.joints[:, int(take.roles["centre"]), :3, 3]
    near = np.linalg.norm(take.attacker[:, 1] - centre, axis=1) < engage
    edges = np.diff(np.concatenate([[0], near.astype(np.int8), [0]]))
    runs = []
    for start, stop in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        if runs and start - runs[-1][1] < merge * take.fps:
            runs[-1][1] = int(stop)
        else:
            runs.append([int(start), int(stop)])
    widen = int(round(pad * take.fps))
    out = []
    for start, stop in runs:
        out.append((max(0, start - widen, out[-1][1] if out else 0), stop))
    return out
