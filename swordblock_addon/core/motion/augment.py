"""More training takes from few: time scaling and variations of each attack (no Blender).

Minutes of real blocks hold few strikes; these transforms make more of them without
inventing motion the recording does not support:

- ``time_scaled``: the whole take resampled at 0.8 to 1.25 times its speed (positions
  linearly, rotations by normalised quaternion interpolation, blades kept at their length);
- ``attack_variations``: the attacker's path around each meeting with the character's blade
  turned by a small rotation about the meeting point and slid along the blade, so the strike
  comes from a slightly different direction and still meets the recorded block.

Left-right mirroring is left out on purpose: the mirror of a right-handed fighter holds the
sword in the left hand, and the canonical layout (and so every model) fixes the sword hand
to ``RightHand``; the controller puts the hilt back into that hand each frame. A mirrored
take would teach the right hand to block without a sword and the left hand to carry one the
runtime never gives it, so it is no valid example for the model.
"""

import dataclasses
import math

import numpy as np

from .features import closest_points
from .skeleton import interpolate_matrices, normalized, rotation_exp

SPEEDS = (0.8, 1.25)
CONTACT = 0.03      # blades closer than this (metres) meet (core/evaluation/body's CONTACT)
RAMP_S = 0.4        # a variation eases in and out over this many seconds at its window's edges
MAX_TURN = math.radians(12.0)   # the largest turn of an attack variation (radians)


def _lerp(a, i0, f):
    """Rows of ``a`` at fractional positions ``i0 + f`` (i0 int, f in [0, 1))."""
    f = f.reshape((-1,) + (1,) * (a.ndim - 1))
    return a[i0] * (1.0 - f) + a[np.minimum(i0 + 1, len(a) - 1)] * f


def _lerp_blade(seg, i0, f):
    """Blades (T', 2, 3) between rows of ``seg`` (T, 2, 3): the hilt linearly, the tip at
    the interpolated length along the interpolated direction."""
    hilt = _lerp(seg[:, 0], i0, f)
    length = _lerp(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1), i0, f)
    way = normalized(_lerp(seg[:, 1] - seg[:, 0], i0, f))
    return np.stack([hilt, hilt + length[:, None] * way], axis=1)


def time_scaled(take, speed):
    """``take`` played ``speed`` times as fast (0.8 .. 1.25 are the useful ones), at the same
    fps: row i is the original at row ``i * speed``; the last row is the last one reached."""
    T = take.num_frames
    t = np.arange(0.0, T - 1 + 1e-9, float(speed))
    i0 = np.minimum(np.floor(t).astype(int), T - 1)
    f = t - i0
    sword = _lerp_blade(np.asarray(take.sword, np.float64), i0, f)
    way = normalized(sword[:, 1] - sword[:, 0])
    normal = _lerp(np.asarray(take.sword_normal, np.float64), i0, f)
    normal = normalized(normal - np.sum(normal * way, axis=1, keepdims=True) * way)
    return dataclasses.replace(
        take, name=f"{take.name} x{speed:g}", joints=interpolate_matrices(take.joints, i0, f),
        armature=interpolate_matrices(take.armature, i0, f), sword=sword, sword_normal=normal,
        attacker=_lerp_blade(np.asarray(take.attacker, np.float64), i0, f),
        frames=_lerp(np.asarray(take.frames, np.float64), i0, f),
        roles=dict(take.roles), source={**take.source, "augment": f"speed {speed:g}"})


def meetings(take, contact=CONTACT):
    """Rows where the attacker's blade meets the character's (closer than ``contact``; the
    closest row of each run) and the meeting points on the character's blade (n, 3)."""
    s, a = np.asarray(take.sword, np.float64), np.asarray(take.attacker, np.float64)
    dist, on_sword, _ = closest_points(s[:, 0], s[:, 1], a[:, 0], a[:, 1])
    near = np.concatenate([[False], dist < contact, [False]])
    edges = np.flatnonzero(np.diff(near.astype(int)))
    rows = np.array([lo + int(np.argmin(dist[lo:hi])) for lo, hi in zip(edges[::2], edges[1::2])],
                    int)
    return rows, on_sword[rows]


def attack_variations(take, count, *, seed=0, angle=MAX_TURN, slide=0.06):
    """``count`` copies of ``take`` whose attacker blade, around each meeting, is turned by a
    random rotation of up to ``angle`` radians about the meeting point and slid up to
    ``slide`` metres along the character's blade (the meeting stays on it); the character's
    motion is unchanged. Each meeting's window runs to the midpoints between meetings, and
    the variation eases in and out over ``RAMP_S`` at the window's edges, so the attacker's
    path stays continuous. A take without meetings gives no copies."""
    rows, points = meetings(take)
    if not len(rows) or count <= 0:
        return []
    rng = np.random.default_rng(seed)
    T, fps = take.num_frames, float(take.fps)
    cuts = np.concatenate([[0], (rows[:-1] + rows[1:]) // 2, [T]])
    t = np.arange(T)
    sword = np.asarray(take.sword, np.float64)
    blade = sword[rows, 1] - sword[rows, 0]
    length = np.linalg.norm(blade, axis=1)
    along = np.sum((points - sword[rows, 0]) * blade, axis=1) / length ** 2
    out = []
    for k in range(count):
        axis = normalized(rng.normal(size=(len(rows), 3)))
        turn = rng.uniform(-angle, angle, len(rows))
        shift = rng.uniform(-slide, slide, len(rows)) / length
        shift = np.clip(along + shift, 0.15, 0.95) - along          # stay on the blade
        attacker = np.array(take.attacker, np.float64)
        for i, (lo, hi) in enumerate(zip(cuts[:-1], cuts[1:])):
            ramp = max(1.0, min(RAMP_S * fps, (hi - lo) / 2.0))
            w = np.clip(np.minimum(t[lo:hi] - lo, hi - 1 - t[lo:hi]) / ramp, 0.0, 1.0)
            w = w * w * (3.0 - 2.0 * w)                              # smoothstep
            R = rotation_exp(axis[i] * (w * turn[i])[:, None])
            move = (w * shift[i])[:, None] * blade[i]
            rel = attacker[lo:hi] - points[i]
            attacker[lo:hi] = points[i] + np.einsum("tij,tkj->tki", R, rel) + move[:, None]
        out.append(dataclasses.replace(
            take, name=f"{take.name} v{k + 1}", attacker=attacker, roles=dict(take.roles),
            source={**take.source, "augment": f"attack variation {k + 1}"}))
    return out


def augmented(take, *, variations=2, speeds=SPEEDS, seed=0):
    """The extra takes of ``take``: its attack variations, then the take at each of
    ``speeds``."""
    return attack_variations(take, variations, seed=seed) + [time_scaled(take, s) for s in speeds]
