"""Attacker strike trajectories: minimum-jerk tracks of the attacker sword's hilt and
orientation, in the character's root frame (x right, y forward, z up; metres, seconds).

A cut swings the blade in the plane spanned by the strike's radial direction
u = (cos theta, 0, sin theta) (theta = 0: from the character's right, pi/2: overhead) and the
forward axis: the blade direction is cos(phi) * (-y) + sin(phi) * u, so phi falls from the
wind-up (raised, pointing away) through the contact angle towards zero (pointing at the
character). A stab drives the blade straight at the centre. Every strike has four parts:
idle -> wind-up -> swing -> recovery to idle, each a minimum-jerk segment; a blocked strike's
swing is cut short at contact (at ``CONTACT_FRACTION`` of its time, still fast) and bounces
back. No bpy.
"""

import math
from dataclasses import dataclass

import numpy as np

from .errors import SwordBlockError
from .skeleton import matrix_to_quaternion, orthonormal_frame

BLADE = 0.9               # default blade length, metres
CONTACT_FRACTION = 0.6    # a blocked swing meets the blade at this fraction of its time
KINDS = ("cut", "stab")

_Y = np.array([0.0, 1.0, 0.0])


def minimum_jerk(s):
    """The minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 of s clipped to [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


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
    angle = np.linalg.norm(v, axis=-1)
    k = v / np.maximum(angle, 1e-12)[..., None]
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    K = np.stack([np.stack([zero, -kz, ky], -1), np.stack([kz, zero, -kx], -1),
                  np.stack([-ky, kx, zero], -1)], -2)
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


@dataclass(frozen=True)
class Segment:
    """One minimum-jerk move from (p0, r0) to (p1, r1) over ``duration`` seconds starting at
    ``t0``; ``stop`` (<= duration) cuts it short there (the pose then holds)."""

    t0: float
    duration: float
    p0: np.ndarray
    p1: np.ndarray
    r0: np.ndarray
    r1: np.ndarray
    stop: float = None

    def at(self, s_time):
        """Position and rotation at ``s_time`` seconds after t0 (a scalar)."""
        p, r = evaluate([self], np.array([self.t0 + s_time]))
        return p[0], r[0]

    def end(self):
        """The pose where the segment ends (or is cut short)."""
        return self.at(self.duration if self.stop is None else self.stop)

    @property
    def t1(self):
        return self.t0 + (self.duration if self.stop is None else self.stop)


def evaluate(segments, times):
    """Positions (N, D) and rotations (N, 3, 3) of a track of time-ordered ``segments`` at
    ``times`` (N,) seconds; before the first segment its start holds, between segments the
    previous one's end holds."""
    times = np.asarray(times, dtype=np.float64)
    t0 = np.array([s.t0 for s in segments])
    dur = np.array([max(s.duration, 1e-9) for s in segments])
    stop = np.array([s.duration if s.stop is None else s.stop for s in segments])
    p0 = np.array([s.p0 for s in segments], dtype=np.float64)
    dp = np.array([s.p1 for s in segments], dtype=np.float64) - p0
    r0 = np.array([s.r0 for s in segments], dtype=np.float64)
    rv = rotation_log(np.swapaxes(r0, -1, -2) @ np.array([s.r1 for s in segments]))
    idx = np.clip(np.searchsorted(t0, times, side="right") - 1, 0, len(segments) - 1)
    s = np.clip(times - t0[idx], 0.0, stop[idx]) / dur[idx]
    m = minimum_jerk(s)[:, None]
    return p0[idx] + dp[idx] * m, r0[idx] @ rotation_exp(rv[idx] * m)


@dataclass(frozen=True)
class StrikeSpec:
    """One strike. ``theta``: direction (radians, 0 = from the character's right, pi/2 =
    overhead); ``height``: target height offset from the centre (m); ``duration``: the swing's
    time (s); ``windup`` and ``recovery`` (s); ``phi0``/``phi_c``: blade angle at the wind-up
    and at contact (radians); ``reach``: where along the attacker blade it meets the
    character's (fraction from the hilt)."""

    kind: str = "cut"
    theta: float = math.pi / 2
    height: float = 0.0
    duration: float = 0.5
    windup: float = 0.45
    recovery: float = 0.7
    phi0: float = math.radians(125.0)
    phi_c: float = math.radians(28.0)
    reach: float = 0.62

    @property
    def total(self):
        """Seconds from the start of the wind-up to the end of the recovery (unblocked)."""
        return self.windup + self.duration + self.recovery


def cut_axes(theta):
    """Radial u and tangent t (root coordinates) of direction theta in the frontal plane."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([c, 0.0, s]), np.array([-s, 0.0, c])


def cut_blade(theta, phi):
    """Attacker sword rotation (columns X = tangent, Y = blade, Z) of a cut at angle phi."""
    u, t = cut_axes(theta)
    return orthonormal_frame(t, math.cos(phi) * -_Y + math.sin(phi) * u)


def block_point(theta, height, centre, kind="cut"):
    """Where a blocking blade meets the strike (root coordinates): in front of the body on the
    strike's side, further out overhead and below the chest."""
    centre = np.asarray(centre, dtype=np.float64)
    if kind == "stab":
        return centre + np.array([0.0, 0.5, height])
    u, _ = cut_axes(theta)
    up, down = max(math.sin(theta), 0.0), max(-math.sin(theta), 0.0)
    radius = 0.30 + 0.18 * up + 0.10 * down - 0.08 * max(-math.cos(theta), 0.0)
    return centre + np.array([0.0, 0.45 - 0.08 * up + 0.15 * down, height]) + radius * u


def body_target(theta, height, centre, kind="cut"):
    """Where an unblocked strike's tip goes into the body (root coordinates): the chest for a
    stab, else the head overhead, the shoulders at the sides, the thighs below."""
    centre = np.asarray(centre, dtype=np.float64)
    if kind == "stab":
        return centre + np.array([0.0, 0.0, height])
    u, _ = cut_axes(theta)
    radius = 0.35 * max(math.sin(theta), 0.0) ** 2 + 0.40 * max(-math.sin(theta), 0.0) ** 2
    return centre + np.array([0.0, 0.0, height]) + radius * u


def idle_pose(centre):
    """The attacker's rest between strikes: far ahead, blade raised towards the character."""
    centre = np.asarray(centre, dtype=np.float64)
    hilt = centre + np.array([-0.15, 2.3, -0.25])
    return hilt, orthonormal_frame(np.array([1.0, 0.0, 0.0]), np.array([0.0, -0.55, 0.85]))


def windup_pose(spec, centre):
    """Hilt and rotation at the end of the wind-up."""
    centre = np.asarray(centre, dtype=np.float64)
    if spec.kind == "stab":
        hilt = centre + np.array([-0.08, 1.75, spec.height - 0.1])
        blade = _unit(centre + np.array([0.0, 0.0, spec.height]) - hilt)
        return hilt, orthonormal_frame(np.array([1.0, 0.0, 0.0]), blade)
    u, _ = cut_axes(spec.theta)
    hilt = centre + np.array([0.0, 1.5, spec.height]) + 0.3 * u
    hilt[2] = max(hilt[2], 0.45)
    return hilt, cut_blade(spec.theta, spec.phi0)


def contact_pose(spec, point, centre, blade=BLADE, reach=None):
    """Hilt and rotation of the attacker sword when it crosses ``point`` (on the character's
    blade) at ``reach`` of its length (default ``spec.reach``)."""
    if spec.kind == "stab":
        w_hilt, _ = windup_pose(spec, centre)
        target = np.asarray(centre, dtype=np.float64) + np.array([0.0, 0.0, spec.height])
        a = _unit(target - w_hilt)
        rot = orthonormal_frame(np.array([1.0, 0.0, 0.0]), a)
    else:
        rot = cut_blade(spec.theta, spec.phi_c)
        a = rot[:, 1]
    reach = spec.reach if reach is None else reach
    return np.asarray(point, dtype=np.float64) - reach * blade * a, rot


def bounce_pose(spec, hilt, rot):
    """Where the attacker sword is knocked back to after meeting the blade."""
    if spec.kind == "stab":
        turn = rotation_exp(np.array([0.0, 0.0, math.radians(14.0)]))
        return hilt + np.array([0.06, 0.12, 0.02]), turn @ rot
    u, _ = cut_axes(spec.theta)
    return hilt + 0.10 * _Y + 0.06 * u, cut_blade(spec.theta, spec.phi_c + math.radians(22.0))


def strike_segments(spec, start, centre, *, point=None, blade=BLADE, rest=None):
    """Segments of one strike starting (wind-up) at ``start`` seconds, root coordinates.

    ``point``: where a blocking blade meets it; the swing then stops there and bounces back.
    Without it the strike is unblocked: its tip swings into the body at ``body_target``.
    ``rest``: (hilt, rotation) to start from and return to (default ``idle_pose``).
    Returns (segments, contact_time or None).
    """
    rest = idle_pose(centre) if rest is None else rest
    w_hilt, w_rot = windup_pose(spec, centre)
    if point is None:
        aim = body_target(spec.theta, spec.height, centre, spec.kind)
        c_hilt, c_rot = contact_pose(spec, aim, centre, blade, reach=1.0)
    else:
        c_hilt, c_rot = contact_pose(spec, point, centre, blade)
    m = float(minimum_jerk(CONTACT_FRACTION))
    rv = rotation_log(w_rot.T @ c_rot)
    e_hilt = w_hilt + (c_hilt - w_hilt) / m
    e_rot = w_rot @ rotation_exp(rv / m)
    segs = [Segment(start, spec.windup, rest[0], w_hilt, rest[1], w_rot)]
    t_swing = start + spec.windup
    if point is None:
        segs.append(Segment(t_swing, spec.duration, w_hilt, e_hilt, w_rot, e_rot))
        segs.append(Segment(t_swing + spec.duration, spec.recovery, e_hilt, rest[0], e_rot,
                            rest[1]))
        return segs, None
    stop = CONTACT_FRACTION * spec.duration
    segs.append(Segment(t_swing, spec.duration, w_hilt, e_hilt, w_rot, e_rot, stop=stop))
    b_hilt, b_rot = bounce_pose(spec, c_hilt, c_rot)
    t_contact = t_swing + stop
    bounce = 0.18
    segs.append(Segment(t_contact, bounce, c_hilt, b_hilt, c_rot, b_rot))
    segs.append(Segment(t_contact + bounce, spec.recovery, b_hilt, rest[0], b_rot, rest[1]))
    return segs, t_contact


def random_spec(rng, *, stab_share=0.15, speed=1.0):
    """A random strike: direction uniform around the frontal circle, or a stab (a share)."""
    stab = rng.random() < stab_share
    return StrikeSpec(
        kind="stab" if stab else "cut",
        theta=math.pi / 2 if stab else float(rng.uniform(0.0, 2.0 * math.pi)),
        height=float(rng.uniform(-0.12, 0.10)),
        duration=float(rng.uniform(0.42, 0.75)) / speed,
        windup=float(rng.uniform(0.35, 0.6)),
        recovery=float(rng.uniform(0.5, 0.8)),
        phi0=math.radians(float(rng.uniform(110.0, 140.0))),
        phi_c=math.radians(float(rng.uniform(20.0, 35.0))),
        reach=float(rng.uniform(0.78, 0.84) if stab else rng.uniform(0.6, 0.72)))


def random_sequence(count, seed, *, gap=(0.3, 1.2), stab_share=0.15):
    """``count`` random strikes from ``seed``: [(start seconds, StrikeSpec)], with idle gaps,
    the first after one gap."""
    if count < 1:
        raise SwordBlockError("a strike sequence needs at least one strike")
    rng = np.random.default_rng(seed)
    out, t = [], 0.0
    for _ in range(count):
        t += float(rng.uniform(*gap))
        spec = random_spec(rng, stab_share=stab_share)
        out.append((t, spec))
        t += spec.total
    return out


def sequence_path(sequence, centre, times, *, blade=BLADE):
    """Unblocked attacker hilt (N, 3) and rotation (N, 3, 3) of a strike sequence at
    ``times`` (seconds), root coordinates."""
    segs = []
    for start, spec in sequence:
        segs.extend(strike_segments(spec, start, centre, blade=blade)[0])
    return evaluate(segs, times)


def world_path(sequence, root, centre, fps, *, blade=BLADE):
    """Per-frame attacker keys of a strike sequence for a character whose root frame is
    ``root`` (4, 4 world) and centre bone head ``centre`` (3, world): ``(offsets (N,) frames
    from the sequence start, hilt (N, 3) world, rotation (N, 3, 3) world)``, covering the
    sequence to the end of its last recovery."""
    if not sequence:
        raise SwordBlockError("no strikes to key")
    for _, spec in sequence:
        if spec.kind not in KINDS:
            raise SwordBlockError(
                f"strike kind must be one of {', '.join(KINDS)}, not '{spec.kind}'")
        if min(spec.duration, spec.windup, spec.recovery) <= 0:
            raise SwordBlockError("strike duration, wind-up and recovery must be positive")
    root = np.asarray(root, dtype=np.float64)
    rot, origin = root[:3, :3], root[:3, 3]
    c = rot.T @ (np.asarray(centre, dtype=np.float64) - origin)
    end = max(start + spec.total for start, spec in sequence)
    offsets = np.arange(int(math.ceil(end * fps)) + 1)
    hilt, r = sequence_path(sequence, c, offsets / float(fps), blade=blade)
    return offsets, hilt @ rot.T + origin, rot @ r
