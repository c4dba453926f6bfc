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


def rest_offsets(rest, parents):
    """(B, 4, 4) each bone's rest matrix relative to its parent's (its own rest for roots)."""
    rest = np.asarray(rest, dtype=np.float64)
    out = rest.copy()
    for b, p in enumerate(parents):
        if p >= 0:
            out[b] = np.linalg.inv(rest[p]) @ rest[b]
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
    offsets = rest_offsets(rest, parents)
    pose = np.asarray(pose, dtype=np.float64)
    basis = np.empty_like(pose)
    for b, p in enumerate(parents):
        ref = offsets[b] if p < 0 else pose[..., p, :, :] @ offsets[b]
        basis[..., b, :, :] = np.linalg.inv(ref) @ pose[..., b, :, :]
    return basis


def orthonormal_frame(x_axis, y_axis):
    """(..., 3, 3) rotation whose columns are X, Y, Z from two rough axes.

    Y (the bone's own axis) is kept in direction; X is made perpendicular to it; Z = X x Y.
    Degenerate input (zero or parallel axes) falls back to any X perpendicular to Y.
    """
    y = np.asarray(y_axis, dtype=np.float64)
    x = np.asarray(x_axis, dtype=np.float64)
    y = y / np.maximum(np.sqrt(_dot(y, y)), 1e-12)[..., None]
    x = x - _dot(x, y)[..., None] * y
    norm = np.sqrt(_dot(x, x))
    bad = norm < 1e-8
    if bad.any():
        helper = np.where(np.abs(y[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
        alt = helper - _dot(helper, y)[..., None] * y
        x = np.where(bad[..., None], alt, x)
        norm = np.sqrt(_dot(x, x))
    x = x / norm[..., None]
    out = np.empty(x.shape + (3,))
    out[..., :, 0], out[..., :, 1] = x, y
    x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
    y0, y1, y2 = y[..., 0], y[..., 1], y[..., 2]
    out[..., 0, 2] = x1 * y2 - x2 * y1            # Z = X x Y, written out (np.cross is slow
    out[..., 1, 2] = x2 * y0 - x0 * y2            # on small arrays)
    out[..., 2, 2] = x0 * y1 - x1 * y0
    return out


def _dot(u, v):
    return np.einsum("...i,...i->...", u, v)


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
