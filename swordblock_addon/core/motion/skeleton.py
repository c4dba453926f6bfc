"""Skeleton maths on plain arrays: Blender's pose-bone forward kinematics and its inverse.

For a pose bone with the default flags (inherit rotation, full inherited scale, local
location) Blender computes its armature-space matrix as

    pose[b] = pose[p] @ inv(rest[p]) @ rest[b] @ basis[b]      (p = parent of b)
    pose[b] = rest[b] @ basis[b]                                (no parent)

with ``rest = bone.matrix_local`` and ``basis = pose_bone.matrix_basis``. Arrays are batched
over leading axes (frames); bone axis is -2 of (..., B, 4, 4) arrays. Bones are ordered
parents before children.
"""

import numpy as np

_EYE3, _EYE4 = np.eye(3), np.eye(4)


def rest_offsets(rest, parents):
    """(B, 4, 4) each bone's rest matrix relative to its parent's (its own rest for roots)."""
    rest = np.asarray(rest, dtype=np.float64)
    parents = np.asarray(parents)
    out = rest.copy()
    child = parents >= 0
    out[child] = np.linalg.inv(rest[parents[child]]) @ rest[child]
    return out


def forward_kinematics(rest, parents, basis):
    """Armature-space pose matrices (..., B, 4, 4) from local ``basis`` matrices."""
    offsets = rest_offsets(rest, parents)
    basis = np.asarray(basis, dtype=np.float64)
    pose = np.empty_like(basis)
    for b, p in enumerate(parents):
        local = offsets[b] @ basis[..., b, :, :]
        pose[..., b, :, :] = local if p < 0 else pose[..., p, :, :] @ local
    return pose


def local_basis(rest, parents, pose):
    """The ``matrix_basis`` (..., B, 4, 4) that gives armature-space ``pose``: the inverse of
    ``forward_kinematics``."""
    return basis_for(np.linalg.inv(rest_offsets(rest, parents)), parents, pose)


def chains(parents):
    """Each joint's root, and the (J, J) matrix whose row j marks the non-root joints from
    j up to its root: a joint's position is its root's plus the sum of the offsets along
    its chain, each turned by its parent's matrix (forward kinematics in one product)."""
    J = len(parents)
    root_of = np.arange(J)
    ancestry = np.zeros((J, J))
    for j, p in enumerate(parents):
        if p >= 0:
            root_of[j] = root_of[p]
            ancestry[j] = ancestry[p]
            ancestry[j, j] = 1.0
    return root_of, ancestry


def basis_for(inverse_offsets, parents, pose):
    """Bases (..., B, 4, 4) such that ``pose[b] = pose[p] @ offsets[b] @ basis[b]`` (p the
    parent, -1 for none: ``pose[b] = offsets[b] @ basis[b]``), all bones in one batched
    product, from the offsets' inverses (constant for a skeleton, so callers that pose it
    often invert them once): ``local_basis`` with the rest offsets, the pose writer with
    the chains between feature bones."""
    pose = np.asarray(pose, dtype=np.float64)
    parents = np.asarray(parents)
    parent_inv = affine_inverse(pose.take(np.maximum(parents, 0), axis=-3))
    parent_inv[..., parents < 0, :, :] = _EYE4
    return inverse_offsets @ parent_inv @ pose


def affine_inverse(m):
    """Inverses (..., 4, 4) of affine matrices (..., 4, 4). Pose matrices (a rotation with a
    scale per axis: orthogonal columns) invert by their transpose, each row divided by its
    column's squared length; any other (sheared) matrix by ``np.linalg.inv``, alone (a
    pose read from Blender in float32 is sheared by its rounding: the rest of a batch
    keeps the transpose)."""
    m = np.asarray(m, dtype=np.float64)
    a = np.ascontiguousarray(m[..., :3, :3])           # (ufuncs on a view are slower)
    at = a.swapaxes(-1, -2)
    squared = np.add.reduce(at * at, axis=-1)           # (..., 3) squared column lengths
    inv = at / np.maximum(squared, 1e-300)[..., :, None]
    # off the diagonal of inv @ a: the columns' dot products over their squared lengths,
    # zero for orthogonal columns (a zero column leaves a 0 on the diagonal)
    error = np.abs(inv @ a - _EYE3)
    out = np.zeros(m.shape)
    out[..., :3, :3] = inv
    out[..., :3, 3] = -(inv @ m[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    if not error.max(initial=0.0) <= 1e-12:            # (NaN included)
        sheared = ~(np.maximum.reduce(error, axis=(-2, -1)) <= 1e-12)
        out[sheared] = np.linalg.inv(m[sheared])
    return out


def normalized(v):
    """Unit vectors along the last axis (zero vectors stay zero), in ``v``'s float type."""
    v = np.asarray(v)
    v = v.astype(np.result_type(v.dtype, np.float32), copy=False)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


_NEXT, _AFTER = np.array([1, 2, 0]), np.array([2, 0, 1])     # the cross product's gathers


def orthonormal_frame(x_axis, y_axis):
    """(..., 3, 3) rotation whose columns are X, Y, Z from two rough axes.

    Y (the bone's own axis) is kept in direction; X is made perpendicular to it; Z = X x Y.
    Degenerate input (zero or parallel axes) falls back to any X perpendicular to Y.
    """
    y = np.ascontiguousarray(y_axis, dtype=np.float64)     # (ufuncs on views are slower)
    x = np.ascontiguousarray(x_axis, dtype=np.float64)
    y = y / np.maximum(np.sqrt(dot(y, y)), 1e-12)[..., None]
    x = x - dot(x, y)[..., None] * y
    norm = np.sqrt(dot(x, x))
    if norm.size and not norm.min() >= 1e-8:        # (a NaN row must not hide the others)
        bad = norm < 1e-8
        helper = np.where(np.abs(y[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
        alt = helper - dot(helper, y)[..., None] * y
        x = np.where(bad[..., None], alt, x)
        norm = np.sqrt(dot(x, x))
    x = x / norm[..., None]
    out = np.empty(x.shape + (3,))
    out[..., :, 0], out[..., :, 1] = x, y
    # Z = X x Y: (x1 y2 - x2 y1, x2 y0 - x0 y2, x0 y1 - x1 y0)
    np.subtract(x.take(_NEXT, -1) * y.take(_AFTER, -1), x.take(_AFTER, -1) * y.take(_NEXT, -1),
                out=out[..., :, 2])
    return out


def rotation_log(r):
    """(..., 3) rotation vectors of rotation matrices (..., 3, 3)."""
    q = matrix_to_quaternion(r)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    return v * np.where(s > 1e-12, angle / np.maximum(s, 1e-12), 2.0)[..., None]


def rotation_exp(v):
    """(..., 3, 3) rotation matrices of rotation vectors (..., 3) (Rodrigues)."""
    v = np.asarray(v, dtype=np.float64)
    angle = np.sqrt(dot(v, v))
    return rotation_about(v / np.maximum(angle, 1e-12)[..., None], angle)


def rotation_about(axis, angle):
    """(..., 3, 3) rotations by ``angle`` (...,) radians about unit ``axis`` (..., 3)
    (Rodrigues' formula)."""
    K = axis[..., _SKEW] * _SKEW_SIGN                                   # [k]x
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return _EYE3 + s * K + (1.0 - c) * (K @ K)


def interpolate_matrices(m, i0, f):
    """World matrices (N, ..., 4, 4) between rows of ``m`` (T, ..., 4, 4), at rows ``i0``
    (N,) int plus fractions ``f`` (N,) in [0, 1]: heads linearly, rotations by normalised
    quaternion interpolation (the short way), each axis's scale linearly."""
    m = np.asarray(m, np.float64)
    i1 = np.minimum(np.asarray(i0) + 1, len(m) - 1)
    f = np.asarray(f, np.float64)

    def lerp(a):
        w = f.reshape((-1,) + (1,) * (a.ndim - 1))
        return a[i0] * (1.0 - w) + a[i1] * w
    scale = np.linalg.norm(m[..., :3, :3], axis=-2)                      # (T, ..., 3)
    q = continuous_quaternions(matrix_to_quaternion(m[..., :3, :3] / scale[..., None, :]))
    out = np.zeros((len(f),) + m.shape[1:])
    out[..., :3, :3] = quaternion_to_matrix(lerp(q)) * lerp(scale)[..., None, :]
    out[..., :3, 3] = lerp(m[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def turn_between(a, b):
    """Rotations (..., 3, 3) turning unit vectors ``a`` onto ``b`` (..., 3) the shortest way
    (Rodrigues' formula; opposite vectors give no finite turn)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    v, c = np.cross(a, b), dot(a, b)
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    return np.eye(3) + K + (K @ K) / np.maximum(1.0 + c, 1e-9)[..., None, None]


def dot(u, v):
    """Dot products (...,) of vectors ``u`` and ``v`` (..., 3) along the last axis."""
    return np.add.reduce(u * v, axis=-1)


def matrix_to_quaternion(m):
    """(..., 4) unit quaternions (w, x, y, z) of the rotations (..., 3, 3) (Shepperd's method)."""
    m = np.asarray(m, dtype=np.float64)[..., :3, :3]
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    cand = np.stack([
        np.stack([1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                  m[..., 1, 0] - m[..., 0, 1]], -1),
        np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22,
                  m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
        np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                  1 - m00 + m11 - m22, m[..., 1, 2] + m[..., 2, 1]], -1),
        np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                  m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22], -1),
    ], axis=-2)
    pick = np.argmax(np.stack([trace, m00, m11, m22], -1), axis=-1)
    q = np.take_along_axis(cand, pick[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def quaternion_to_matrix(q):
    """(..., 3, 3) rotation matrices of quaternions (w, x, y, z); normalises them first."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=-2)


def continuous_quaternions(q, axis=0):
    """Flip signs along ``axis`` (time) so that neighbouring quaternions lie on one hemisphere,
    which keeps interpolated keys from spinning the long way round."""
    q = np.moveaxis(np.array(q, dtype=np.float64), axis, 0)
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    q[1:] *= flips[..., None]
    return np.moveaxis(q, 0, axis)


def quaternion_multiply(a, b):
    """Hamilton products a * b (..., 4) of quaternions (w, x, y, z) (broadcast)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


# Blender's Euler orders: (axis i, j, k) and parity (math_rotation.cc, rotOrders).
EULER_AXES = {"XYZ": ((0, 1, 2), False), "XZY": ((0, 2, 1), True), "YXZ": ((1, 0, 2), True),
              "YZX": ((1, 2, 0), False), "ZXY": ((2, 0, 1), False), "ZYX": ((2, 1, 0), True)}


def euler_pair(m, order):
    """Both Euler solutions ``(first, second)`` (..., 3) of rotation matrices (..., 3, 3) in
    Blender's ``order`` ('XYZ' .. 'ZYX'), as Blender's mat3_normalized_to_eulO2."""
    (i, j, k), parity = EULER_AXES[order]
    m = np.asarray(m, dtype=np.float64)

    def at(col, row):           # Blender's mat[col][row]
        return m[..., row, col]

    cy = np.hypot(at(i, i), at(i, j))
    ok = cy > 16 * np.finfo(np.float32).eps
    e1 = np.empty(m.shape[:-2] + (3,))
    e2 = np.empty_like(e1)
    e1[..., i] = np.where(ok, np.arctan2(at(j, k), at(k, k)), np.arctan2(-at(k, j), at(j, j)))
    e1[..., j] = np.arctan2(-at(i, k), cy)
    e1[..., k] = np.where(ok, np.arctan2(at(i, j), at(i, i)), 0.0)
    e2[..., i] = np.where(ok, np.arctan2(-at(j, k), -at(k, k)), e1[..., i])
    e2[..., j] = np.where(ok, np.arctan2(-at(i, k), -cy), e1[..., j])
    e2[..., k] = np.where(ok, np.arctan2(-at(i, j), -at(i, i)), e1[..., k])
    if parity:
        e1, e2 = -e1, -e2
    return e1, e2


def matrix_to_euler(rot, order, compat=None):
    """Euler angles (N, ..., 3) in ``order`` of rotations (N, ..., 3, 3) along time axis 0,
    continuous as mathutils' ``to_euler(order, previous)``: each frame the solution (of the
    two, each angle shifted by whole turns) nearest the previous frame's. The first frame is
    nearest ``compat`` (..., 3) when given, else the solution of smaller angles (as
    ``to_euler(order)``)."""
    e1, e2 = euler_pair(rot, order)
    two_pi = 2 * np.pi

    def near(e, ref):
        return e + two_pi * np.round((ref - e) / two_pi)

    def pick(a, b, ref):
        closer = np.sum(np.abs(a - ref), -1, keepdims=True) <= np.sum(np.abs(b - ref), -1,
                                                                      keepdims=True)
        return np.where(closer, a, b)

    if compat is None:
        first = pick(e1[0], e2[0], 0.0)
    else:
        ref = np.broadcast_to(np.asarray(compat, dtype=np.float64), e1[0].shape)
        first = pick(near(e1[0], ref), near(e2[0], ref), ref)
    if e1.ndim == 2:        # one rotation over time (a bone, an object): the loop on floats
        p0, p1, p2 = first.tolist()
        out = [(p0, p1, p2)]
        for (a0, a1, a2), (b0, b1, b2) in zip(e1[1:].tolist(), e2[1:].tolist()):
            a0 += two_pi * round((p0 - a0) / two_pi)
            a1 += two_pi * round((p1 - a1) / two_pi)
            a2 += two_pi * round((p2 - a2) / two_pi)
            b0 += two_pi * round((p0 - b0) / two_pi)
            b1 += two_pi * round((p1 - b1) / two_pi)
            b2 += two_pi * round((p2 - b2) / two_pi)
            if abs(a0 - p0) + abs(a1 - p1) + abs(a2 - p2) <= \
                    abs(b0 - p0) + abs(b1 - p1) + abs(b2 - p2):
                p0, p1, p2 = a0, a1, a2
            else:
                p0, p1, p2 = b0, b1, b2
            out.append((p0, p1, p2))
        return np.array(out).reshape(e1.shape)
    out = np.empty_like(e1)
    out[0] = first
    for t in range(1, len(out)):
        out[t] = pick(near(e1[t], out[t - 1]), near(e2[t], out[t - 1]), out[t - 1])
    return out


ROTATION_PROPERTY = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle",
                     **{order: "rotation_euler" for order in EULER_AXES}}


def rotation_channels(rot, mode, compat=None):
    """``(property, values (N, ..., k))``: the F-curve channels keying rotations
    (N, ..., 3, 3) over time (axis 0) in Blender rotation ``mode``: QUATERNION (w, x, y, z,
    on one hemisphere), AXIS_ANGLE (angle, x, y, z) or an Euler order (continuous, see
    ``matrix_to_euler``). ``compat``: channel values the first frame keeps near (the
    quaternion's hemisphere, the Euler angles' turns)."""
    if mode not in ROTATION_PROPERTY:
        raise ValueError(f"unknown rotation mode {mode!r}")
    if mode == 'QUATERNION' or mode == 'AXIS_ANGLE':
        q = matrix_to_quaternion(rot)
        if mode == 'QUATERNION' and compat is not None:
            flip = np.sum(q[0] * np.asarray(compat, dtype=np.float64), -1, keepdims=True) < 0
            q[0] = np.where(flip, -q[0], q[0])
        q = continuous_quaternions(q)
        if mode == 'QUATERNION':
            return "rotation_quaternion", q
        q = q * np.where(q[..., :1] < 0, -1.0, 1.0)
        s = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
        axis = np.where(s > 1e-12, q[..., 1:] / np.maximum(s, 1e-12), [0.0, 1.0, 0.0])
        angle = 2 * np.arctan2(s[..., 0], q[..., 0])
        return "rotation_axis_angle", np.concatenate([angle[..., None], axis], axis=-1)
    return "rotation_euler", matrix_to_euler(rot, mode, compat)


_SKEW = np.array([[0, 2, 1], [2, 0, 0], [1, 0, 0]])       # [v]x = v[_SKEW] * _SKEW_SIGN
_SKEW_SIGN = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])


def _cross(x, y):
    return x.take(_NEXT, -1) * y.take(_AFTER, -1) - x.take(_AFTER, -1) * y.take(_NEXT, -1)


def swings(a, b):
    """The smallest rotations (..., 3, 3) taking directions ``a`` onto ``b`` (..., 3, one
    shape) (opposite directions: half a turn about a perpendicular)."""
    ab = np.array([a, b], np.float64)
    ab /= np.maximum(np.sqrt(dot(ab, ab)), 1e-12)[..., None]
    a, b = ab
    w = a + b
    ww = dot(w, w)                                      # 2 (1 + cos)
    # the reflection across w's normal plane (a -> -b), then across b's (-b -> b):
    # (I - 2 b b^T)(I - 2 w w^T / |w|^2) = I + 2 (b a^T - w w^T / |w|^2)
    out = b[..., :, None] * a[..., None, :]
    out -= w[..., :, None] * (w / np.maximum(ww, 1e-9)[..., None])[..., None, :]
    out *= 2.0
    out += _EYE3
    if ww.min() < 2e-9:
        flip = ww < 2e-9
        n = orthonormal_frame(np.broadcast_to([1.0, 0.0, 0.0], a.shape), a)[..., :, 2][flip]
        out[flip] = 2.0 * n[..., :, None] * n[..., None, :] - np.eye(3)
    return out


def two_bone(shoulder, elbow, hand, target):
    """Two-bone reach: the swings (Q1, Q2) (..., 3, 3) of the upper and lower bone (world
    rotations, applied on the left) that bring ``hand`` (the lower bone's end) to
    ``target`` (as near as the bone lengths allow), the elbow kept on its side of the
    shoulder-target line. All points (..., 3)."""
    s, e = np.asarray(shoulder, np.float64), np.asarray(elbow, np.float64)
    bones = np.array([e, hand, target]) - np.array([s, e, s])   # upper, lower, reach
    l1, l2, d = np.sqrt(dot(bones, bones))
    upper = bones[0]
    u = bones[2] / np.maximum(d, 1e-12)[..., None]
    d = np.minimum(np.maximum(d, np.abs(l1 - l2) + 1e-6), 0.9999 * (l1 + l2))
    along = (l1 * l1 - l2 * l2 + d * d) / (2.0 * d)
    up = np.sqrt(np.maximum(l1 * l1 - along * along, 0.0))
    pole = upper - dot(upper, u)[..., None] * u
    new_elbow = along[..., None] * u + (up / np.maximum(np.sqrt(dot(pole, pole)), 1e-12)
                                        )[..., None] * pole   # from the shoulder
    q = swings(bones[:2], np.array([new_elbow, d[..., None] * u - new_elbow]))
    return q[0], q[1]


def turn_within(pivot, point, target, reach, most=np.pi / 3):
    """The smallest turns (..., 3, 3) about ``pivot`` that bring ``point`` within ``reach``
    (...,) of ``target`` (identity where it already is; at most ``most`` radians, the
    nearest it comes then): a clavicle shrugging the shoulder towards a hand target that an
    arm's two bones cannot reach. All points (..., 3)."""
    p = np.asarray(point, np.float64) - pivot
    q = np.asarray(target, np.float64) - pivot
    far = q - p
    reach2 = np.square(reach)
    if not (dot(far, far) > reach2).any():
        return np.broadcast_to(_EYE3, p.shape + (3,))
    pp, qq = dot(p, p), dot(q, q)
    axis = _cross(p, q)
    sin = np.sqrt(dot(axis, axis))
    now = np.arctan2(sin, dot(p, q))               # the angle between pivot-point and -target
    # the angle at which |point - target| = reach (law of cosines; 0 when none is near enough)
    cos = (pp + qq - reach2) / np.maximum(2.0 * np.sqrt(pp * qq), 1e-12)
    turn = np.minimum(np.maximum(now - np.arccos(np.minimum(np.maximum(cos, -1.0), 1.0)), 0.0),
                      most)
    return rotation_about(axis / np.maximum(sin, 1e-12)[..., None], turn)
