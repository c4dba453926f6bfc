"""The feature contract: root frames, the input and output vectors, and their layout.

Everything at row t is expressed in the root frame of row t: origin = midpoint of the heads
of the two foot joints, z = world up, x = left hip head to right hip head made horizontal
(the character's right), y = z cross x (forward). J feature joints give

    input  (12J + 27): joint_pos 3J, joint_vel 3J, joint_rot 6J (per joint X then Y axis),
                       sword_tips 9 (char tip at t, t-3, t-6), attacker_tips 9,
                       sword_gap 7 (distance, closest point on each blade), yaw_pitch 2
    output (12J + 9):  joint_pos 3J, joint_vel 3J (p(t+1) - p(t)), joint_rot 6J,
                       sword_tip 3, sword_dir 3 (unit, hilt to tip), sword_normal 3

the output describing frame t+1 in root(t). Maths is float64; feature matrices are float32.
"""

import json
from dataclasses import dataclass
from functools import cache

import numpy as np

from ..errors import SwordBlockError
from .skeleton import dot
from .take import ROLE_NAMES

LAYOUT_FORMAT = "swordblock-layout"
LAYOUT_VERSION = 1
HISTORY = (0, 3, 6)  # sword tip rows before t in the input
TWO_PI = 2.0 * np.pi
_TWO_PI32 = np.float32(TWO_PI)     # directions are float32 below it

_EPS = 1e-12
_TINY = 1e-300
_DOT_LEFT, _DOT_RIGHT = np.array([0, 1, 0, 0, 1]), np.array([0, 1, 1, 2, 2])


@cache
def _input_groups(J):
    sizes = (("joint_pos", 3 * J), ("joint_vel", 3 * J), ("joint_rot", 6 * J),
             ("sword_tips", 3 * len(HISTORY)), ("attacker_tips", 3 * len(HISTORY)),
             ("sword_gap", 7), ("yaw_pitch", 2))
    return _spans(sizes)


@cache
def _output_groups(J):
    sizes = (("joint_pos", 3 * J), ("joint_vel", 3 * J), ("joint_rot", 6 * J),
             ("sword_tip", 3), ("sword_dir", 3), ("sword_normal", 3))
    return _spans(sizes)


def _spans(sizes):
    out, start = [], 0
    for name, size in sizes:
        out.append((name, start, start + size))
        start += size
    return tuple(out)


# ---------------------------------------------------------------------------------------
# Geometry


def closest_points(p0, p1, q0, q1):
    """Closest points between segments p0-p1 and q0-q1, batched over leading axes (..., 3)
    (all four of one shape).

    Returns ``(dist, c_p, c_q)``: the distance (...,) and the closest point on each segment
    (..., 3). Handles parallel (then one of the equally close pairs), crossing and zero-length
    segments (Ericson, Real-Time Collision Detection, 5.1.9).
    """
    d = np.array([p1, q1, p0], np.float64) - np.array([p0, q0, q0], np.float64)
    d1, d2 = d[0], d[1]                                 # the segments, and d[2] = p0 - q0
    a, e, b, c, f = dot(d[_DOT_LEFT], d[_DOT_RIGHT])    # d1.d1, d2.d2, d1.d2, d1.r, d2.r
    denom = a * e - b * b
    # s on p's line nearest q's line (0 when parallel), the t nearest to that, clamped, then
    # the s nearest to that t, clamped: an optimal pair of the convex problem (Ericson); a
    # parallel pair or a zero-length segment takes 0 (its denominator kept off zero)
    s = _clip01((b * f - c * e) / np.maximum(denom, _TINY)) * (denom > 1e-12 * a * e)
    t = _clip01((b * s + f) / np.maximum(e, _TINY)) * (e > _EPS)
    s = _clip01((b * t - c) / np.maximum(a, _TINY)) * (a > _EPS)
    c_p = np.asarray(p0, np.float64) + d1 * s[..., None]
    c_q = np.asarray(q0, np.float64) + d2 * t[..., None]
    gap = c_p - c_q
    return np.sqrt(dot(gap, gap)), c_p, c_q


def _clip01(x):
    return np.minimum(np.maximum(x, 0.0), 1.0)


def yaw_pitch(v):
    """Yaw atan2(x, y) (0 ahead, positive to the right) and pitch atan2(z, hypot(x, y)) of
    vectors ``v`` (..., 3) in root coordinates."""
    v = np.asarray(v, dtype=np.float64)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.arctan2(x, y), np.arctan2(z, np.hypot(x, y))


def strike_direction(v):
    """Strike direction theta = atan2(z, x) in [0, 2 pi), float32 as the network takes it,
    of vectors ``v`` (..., 3) in root coordinates (0: the character's right, pi/2: overhead,
    pi: left)."""
    v = np.asarray(v, dtype=np.float64)
    theta = np.mod(np.arctan2(v[..., 2], v[..., 0]), TWO_PI).astype(np.float32)
    return theta * (theta < _TWO_PI32)          # (2 pi, rounded up to float32, is 0)


THRUST_FLOOR = 0.5  # blade-to-centre alignment (cosine) at and below which thrust is 0


def strike_thrust(hilt, tip, centre):
    """Thrust in [0, 1], float32 as the network takes it, of attacker blades (hilt, tip
    (..., 3)) about ``centre`` (..., 3), all in one frame: how straight the blade points at
    the centre, ``clip((cos a - THRUST_FLOOR) / (1 - THRUST_FLOOR), 0, 1)`` with ``a`` the
    angle between the blade (hilt to tip) and the line from the tip to the centre.

    A thrust points its blade at the character while it comes (1); a cut swings it across
    (0); a guard holds it partly towards the character (about 0 to 0.3). It depends on where
    the blade is, not on how it moves, so a still or stopped blade has a steady thrust, and
    it stays well defined where the direction's frontal offset vanishes.
    """
    blade = np.subtract(tip, hilt, dtype=np.float64)
    line = np.subtract(centre, tip, dtype=np.float64)
    norms = np.sqrt(dot(blade, blade) * dot(line, line))
    cos = dot(blade, line) / np.maximum(norms, _EPS)
    return _clip01((cos - THRUST_FLOOR) / (1.0 - THRUST_FLOOR)).astype(np.float32)


def root_frame(left_foot, right_foot, left_hip, right_hip):
    """World matrices (..., 4, 4) of root frames from the four role joints' heads (..., 3).

    If the hips are vertically aligned (no horizontal left-right axis) x falls back to world x.
    """
    left_foot, right_foot, left_hip, right_hip = (
        np.asarray(a, dtype=np.float64) for a in (left_foot, right_foot, left_hip, right_hip))
    side = right_hip - left_hip
    x = np.stack([side[..., 0], side[..., 1], np.zeros_like(side[..., 0])], axis=-1)
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    x = np.where(norm > 1e-9, x / np.maximum(norm, 1e-9), [1.0, 0.0, 0.0])
    z = np.broadcast_to([0.0, 0.0, 1.0], x.shape)
    y = np.cross(z, x)
    m = np.zeros(x.shape[:-1] + (4, 4))
    m[..., :3, 0], m[..., :3, 1], m[..., :3, 2] = x, y, z
    m[..., :3, 3] = 0.5 * (left_foot + right_foot)
    m[..., 3, 3] = 1.0
    return m


def root_frames(take):
    """(T, 4, 4) world matrices of the root frame of every row of ``take``."""
    heads = take.joints[:, :, :3, 3]
    r = take.roles
    return root_frame(heads[:, r["left_foot"]], heads[:, r["right_foot"]],
                      heads[:, r["left_hip"]], heads[:, r["right_hip"]])


def to_root(root, points):
    """Points (..., K, 3) in world space -> root coordinates; ``root`` (..., 4, 4) broadcasts
    over the K axis (one root per leading index)."""
    root = np.asarray(root, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    return (points - root[..., None, :3, 3]) @ root[..., :3, :3]


def to_root_dirs(root, vectors):
    """Direction vectors (..., K, 3) in world space -> root coordinates (rotation only)."""
    root = np.asarray(root, dtype=np.float64)
    return np.asarray(vectors, dtype=np.float64) @ root[..., :3, :3]


def _unit(v):
    return v / np.maximum(np.sqrt(dot(v, v))[..., None], _EPS)


# ---------------------------------------------------------------------------------------
# Layout


def _tuple_tree(a):
    if isinstance(a, (list, tuple, np.ndarray)):
        return tuple(_tuple_tree(x) for x in a)
    return float(a)


@dataclass(frozen=True)
class Layout:
    """Which slice of the input and output vectors is which feature group, for one rig.

    ``inputs`` / ``outputs`` are tuples of ``(group_name, start, stop)``; ``rest`` is the
    (J, 4, 4) armature-space rest matrices as nested tuples; ``roles`` maps role name to
    joint index. Build with ``Layout.for_take(take)`` or ``Layout.from_json(text)``.
    """

    version: int
    joint_names: tuple
    parents: tuple
    roles: dict
    fps: float
    rest: tuple
    lengths: tuple
    inputs: tuple
    outputs: tuple

    @classmethod
    def for_take(cls, take):
        """The layout of ``take``'s rig at its fps."""
        J = take.num_joints
        return cls(
            version=LAYOUT_VERSION, joint_names=tuple(str(n) for n in take.joint_names),
            parents=tuple(int(p) for p in take.parents),
            roles={k: int(take.roles[k]) for k in ROLE_NAMES}, fps=float(take.fps),
            rest=_tuple_tree(take.rest), lengths=_tuple_tree(take.lengths),
            inputs=_input_groups(J), outputs=_output_groups(J))

    def __hash__(self):
        return hash((self.version, self.joint_names, self.parents, self.fps))

    @property
    def num_joints(self):
        """J, the number of feature joints."""
        return len(self.joint_names)

    @property
    def in_dim(self):
        """Length of the input vector (12J + 27)."""
        return self.inputs[-1][2]

    @property
    def out_dim(self):
        """Length of the output vector (12J + 9)."""
        return self.outputs[-1][2]

    def group(self, kind, name):
        """The slice of group ``name`` in the ``kind`` ('inputs'/'input' or 'outputs'/'output')
        vector."""
        if kind in ("inputs", "input"):
            groups = self.inputs
        elif kind in ("outputs", "output"):
            groups = self.outputs
        else:
            raise KeyError(f"feature kind must be 'inputs' or 'outputs', not {kind!r}")
        for g, start, stop in groups:
            if g == name:
                return slice(start, stop)
        raise KeyError(f"no {kind} group {name!r}; there are {', '.join(g[0] for g in groups)}")

    def to_json(self):
        """The layout as a JSON string (stable key order)."""
        return json.dumps({
            "format": LAYOUT_FORMAT, "version": self.version,
            "joint_names": list(self.joint_names), "parents": list(self.parents),
            "roles": dict(self.roles), "fps": self.fps,
            "rest": [[list(row) for row in m] for m in self.rest], "lengths": list(self.lengths),
            "in_dim": self.in_dim, "out_dim": self.out_dim,
            "inputs": [list(g) for g in self.inputs], "outputs": [list(g) for g in self.outputs],
        }, indent=1)

    @classmethod
    def from_json(cls, text):
        """Parse ``to_json`` output (or its parsed dict); SwordBlockError on foreign, newer
        or inconsistent layouts."""
        try:
            d = text if isinstance(text, dict) else json.loads(text)
        except (TypeError, ValueError) as err:
            raise SwordBlockError(f"feature layout is not valid JSON ({err})") from None
        if not isinstance(d, dict) or d.get("format") != LAYOUT_FORMAT:
            raise SwordBlockError("feature layout is not a SwordBlock layout")
        version = d.get("version")
        if not isinstance(version, int) or version > LAYOUT_VERSION:
            raise SwordBlockError(
                f"feature layout version {version} is newer than this SwordBlock reads "
                f"({LAYOUT_VERSION}); update the extension")
        try:
            names = tuple(str(n) for n in d["joint_names"])
            J = len(names)
            layout = cls(
                version=version, joint_names=names, parents=tuple(int(p) for p in d["parents"]),
                roles={str(k): int(v) for k, v in d["roles"].items()}, fps=float(d["fps"]),
                rest=_tuple_tree(d["rest"]), lengths=_tuple_tree(d["lengths"]),
                inputs=_input_groups(J), outputs=_output_groups(J))
            stored_in = tuple(tuple(g) for g in d["inputs"])
            stored_out = tuple(tuple(g) for g in d["outputs"])
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise SwordBlockError(f"feature layout is incomplete ({err!r})") from None
        problems = []
        if (len(layout.parents), len(layout.lengths), np.shape(layout.rest)) != (J, J, (J, 4, 4)):
            problems.append("joint lists have different lengths")
        if stored_in != layout.inputs or stored_out != layout.outputs:
            problems.append("feature groups do not match the layout version")
        missing = [r for r in ROLE_NAMES if r not in layout.roles]
        if missing:
            problems.append(f"roles missing: {', '.join(missing)}")
        if problems:
            raise SwordBlockError(f"feature layout is inconsistent: {'; '.join(problems)}")
        return layout

    def mismatch(self, other, mine="this layout", theirs="the other"):
        """What makes ``other`` incompatible with this layout, as one sentence (``mine`` and
        ``theirs`` name the two sides), or None when they match."""
        if self.version != other.version:
            return (f"layout versions differ: {mine} has version {self.version}, "
                    f"{theirs} has {other.version}")
        if self.joint_names != other.joint_names:
            a, b = self.joint_names, other.joint_names
            if len(a) != len(b):
                return (f"joint names differ: {mine} has {len(a)} joints ({_names(a)}), "
                        f"{theirs} has {len(b)} ({_names(b)})")
            diff = [(x, y) for x, y in zip(a, b) if x != y]
            shown = ", ".join(f"{x} vs {y}" for x, y in diff[:4]) + (", ..." * (len(diff) > 4))
            return f"joint names differ between {mine} and {theirs}: {shown}"
        if self.parents != other.parents:
            bad = [self.joint_names[j] for j, (p, q) in enumerate(zip(self.parents, other.parents))
                   if p != q]
            return f"joint parents differ between {mine} and {theirs} for {_names(bad)}"
        if abs(self.fps - other.fps) > 1e-6:
            return f"fps differ: {mine} is at {self.fps:g} fps, {theirs} at {other.fps:g} fps"
        if self.roles != other.roles:
            name = self.joint_names
            bad = [f"{r} ({name[self.roles[r]]} vs {name[other.roles[r]]})" if r in other.roles
                   and r in self.roles else r
                   for r in sorted(set(self.roles) | set(other.roles))
                   if self.roles.get(r) != other.roles.get(r)]
            return f"roles differ between {mine} and {theirs}: {', '.join(bad)}"
        return None


def _names(names, limit=6):
    names = list(names)
    return ", ".join(names[:limit]) + (", ..." if len(names) > limit else "")


# ---------------------------------------------------------------------------------------
# Feature vectors


def example_rows(T):
    """Rows t that are training examples: t-6 history and a t+1 target exist (6 .. T-2)."""
    return np.arange(HISTORY[-1], max(int(T) - 1, HISTORY[-1]))


def _fill(groups, lead, parts):
    """One float32 array (..., D) from per-group values, in the order of ``groups``."""
    return np.concatenate([value.reshape(lead + (stop - start,))
                           for (_, start, stop), value in zip(groups, parts)], axis=-1,
                          dtype=np.float32)


def _inputs(pos, prev_pos, rot_xy, sword_hist, attacker_hist, sword_seg, attacker_seg, centre):
    """Input vectors (..., 12J + 27) float32, directions and thrusts (...,) float32 from
    root-frame arrays; leading axes batch (none: one frame, the controller's step). The
    attacker tip for yaw, pitch and direction is ``attacker_seg[..., 1, :]``; its blade,
    ``attacker_seg``, gives the thrust."""
    pos, prev_pos, rot_xy, sword_hist, attacker_hist, sword_seg, attacker_seg, centre = (
        np.ascontiguousarray(a, dtype=np.float64) for a in   # (ufuncs on views are slower)
        (pos, prev_pos, rot_xy, sword_hist, attacker_hist, sword_seg, attacker_seg, centre))
    lead = pos.shape[:-2]
    dist, c_sword, c_att = closest_points(sword_seg[..., 0, :], sword_seg[..., 1, :],
                                          attacker_seg[..., 0, :], attacker_seg[..., 1, :])
    to_tip = attacker_seg[..., 1, :] - centre
    yaw, pitch = yaw_pitch(to_tip)
    x = _fill(_input_groups(pos.shape[-2]), lead, (
        pos, pos - prev_pos, _unit(rot_xy), sword_hist, attacker_hist,
        np.concatenate([dist[..., None], c_sword, c_att], axis=-1),
        np.concatenate([yaw[..., None], pitch[..., None]], axis=-1)))
    return (x, strike_direction(to_tip),
            strike_thrust(attacker_seg[..., 0, :], attacker_seg[..., 1, :], centre))


def step_input(layout, pos, prev_pos, rot_xy, sword_hist, attacker_hist, sword_seg,
               attacker_seg, centre):
    """The input vector for one frame, from arrays already in the current root frame.

    pos, prev_pos (J, 3) joint heads at t and t-1; rot_xy (J, 2, 3) each joint's X and Y axes;
    sword_hist, attacker_hist (3, 3) tips at t, t-3, t-6; sword_seg, attacker_seg (2, 3)
    hilt and tip at t; centre (3,) the centre joint's head. Returns ``(x (Din,) float32,
    direction float32, thrust float32)``. Leading batch axes are allowed (then all gain them).
    """
    pos = np.asarray(pos, dtype=np.float64)
    J = layout.num_joints
    if pos.shape[-2:] != (J, 3) or np.shape(rot_xy)[-3:] != (J, 2, 3):
        raise ValueError(f"step_input: expected {J} joints, got positions {pos.shape} "
                         f"and axes {np.shape(rot_xy)}")
    return _inputs(pos, prev_pos, rot_xy, sword_hist, attacker_hist, sword_seg, attacker_seg,
                   centre)


def output_vectors(take, rows, root):
    """Output vectors (N, Dout) float32 of rows t of ``take``: frame t+1 expressed in
    ``root`` (N, 4, 4) or (4, 4): each row's root(t) for the training examples, one fixed
    frame for a controller that keeps its root (the trainer's self-rollouts)."""
    rows = np.asarray(rows)
    N, J = len(rows), take.num_joints
    joints = np.asarray(take.joints, dtype=np.float64)
    sword = np.asarray(take.sword, dtype=np.float64)
    root = np.broadcast_to(np.asarray(root, dtype=np.float64), (N, 4, 4))
    points = to_root(root, np.concatenate(
        [joints[rows, :, :3, 3], joints[rows + 1, :, :3, 3], sword[rows + 1, 1:]], axis=1))
    pos, next_pos, next_tip = points[:, :J], points[:, J:2 * J], points[:, 2 * J]
    axes = np.swapaxes(joints[rows + 1, :, :3, :2], -1, -2).reshape(N, 2 * J, 3)
    blade = sword[rows + 1, 1] - sword[rows + 1, 0]
    normal = np.asarray(take.sword_normal, dtype=np.float64)[rows + 1]
    dirs = _unit(to_root_dirs(root, np.concatenate([axes, blade[:, None], normal[:, None]],
                                                   axis=1)))
    return _fill(_output_groups(J), (N,), (next_pos, next_pos - pos, dirs[:, :2 * J], next_tip,
                                        dirs[:, 2 * J], dirs[:, 2 * J + 1]))


def take_features(take):
    """Training examples of ``take``: ``(X (N, Din) float32, Y (N, Dout) float32,
    direction (N,) float32, thrust (N,) float32, rows (N,) int)`` for the rows of
    ``example_rows``."""
    take.validate()
    T, J = take.num_frames, take.num_joints
    rows = example_rows(T)
    N, first = len(rows), int(rows[0])

    def at(k):                                   # rows t + k for every example row t
        return slice(first + k, first + k + N)

    joints = np.asarray(take.joints, dtype=np.float64)
    heads = joints[:, :, :3, 3]
    sword = np.asarray(take.sword, dtype=np.float64)
    attacker = np.asarray(take.attacker, dtype=np.float64)
    root = root_frames(take)[at(0)]
    # every point of row t in one transform: heads at t-1 and t, both tips at t, t-3, t-6,
    # both segments at t, the centre head
    centre = take.roles["centre"]
    points = to_root(root, np.concatenate(
        [heads[at(-1)], heads[at(0)]]
        + [sword[at(-k), 1:] for k in HISTORY] + [attacker[at(-k), 1:] for k in HISTORY]
        + [sword[at(0)], attacker[at(0)], heads[at(0), centre:centre + 1]], axis=1))
    prev_pos, pos, rest = points[:, :J], points[:, J:2 * J], points[:, 2 * J:]
    h = len(HISTORY)
    axes = np.swapaxes(joints[at(0), :, :3, :2], -1, -2)             # (N, J, 2, 3): X, Y
    x, theta, thrust = _inputs(pos, prev_pos, to_root_dirs(root, axes.reshape(N, 2 * J, 3)).reshape(
        N, J, 2, 3), rest[:, :h], rest[:, h:2 * h], rest[:, 2 * h:2 * h + 2],
        rest[:, 2 * h + 2:2 * h + 4], rest[:, 2 * h + 4])
    y = output_vectors(take, rows, root)
    return x, y, theta, thrust, rows


def decode_output(layout, y):
    """Split output vectors (Dout,) or (N, Dout) into arrays in root(t): pos, vel, x_axis,
    y_axis (J, 3) and sword_tip, sword_dir, sword_normal (3,) (with a leading N if batched)."""
    y = np.asarray(y)
    lead = y.shape[:-1]
    J = layout.num_joints

    def part(name, shape):
        return y[..., layout.group("outputs", name)].reshape(lead + shape)

    rot = part("joint_rot", (J, 2, 3))
    return {"pos": part("joint_pos", (J, 3)), "vel": part("joint_vel", (J, 3)),
            "x_axis": rot[..., 0, :], "y_axis": rot[..., 1, :],
            "sword_tip": part("sword_tip", (3,)), "sword_dir": part("sword_dir", (3,)),
            "sword_normal": part("sword_normal", (3,))}
