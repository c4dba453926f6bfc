"""Attacker strike trajectories: minimum-jerk tracks of the attacker sword's hilt and
orientation, in the character's root frame (x right, y forward, z up; metres, seconds).

A cut swings the blade in the plane spanned by the strike's radial direction
u = (cos theta, 0, sin theta) (theta = 0: from the character's right, pi/2: overhead) and the
forward axis: the blade direction is cos(phi) * (-y) + sin(phi) * u, so phi falls from the
wind-up (raised, pointing away) through the contact angle towards zero (pointing at the
character). A stab drives the blade straight at the centre. Every strike has four parts:
idle -> wind-up -> swing -> recovery to idle, each a minimum-jerk segment; a blocked strike's
swing is cut short at contact (at ``CONTACT_FRACTION`` of its time, still fast) and bounces
back. For authoring, ``strike_keys`` turns a sequence into a few editable keys per phase whose
Bezier curves (cubic Hermite: handles a third of the way to the neighbouring key, along the
path's own slope) keep the blade tip within a tolerance of the path. No bpy.
"""

import math
from dataclasses import dataclass, replace

import numpy as np

from ..errors import SwordBlockError
from ..motion.skeleton import (
    euler_pair,
    matrix_to_quaternion,
    normalized,
    orthonormal_frame,
    quaternion_multiply,
    quaternion_to_matrix,
    rotation_exp,
    rotation_log,
)
from ..motion.skeleton import rotation_channels as skeleton_rotation_channels

BLADE = 0.9               # default blade length, metres
CONTACT_FRACTION = 0.6    # a blocked swing meets the blade at this fraction of its time
KINDS = ("cut", "stab")
TOLERANCE = 0.015         # metres: sparse keys keep the blade tip this close to the path
REACH = 1.5               # metres from the centre: a start pose nearer is within reach
EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")

_Y = np.array([0.0, 1.0, 0.0])


def minimum_jerk(s):
    """The minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 of s clipped to [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


@dataclass(frozen=True)
class Segment:
    """One minimum-jerk move from (p0, r0) to (p1, r1) over ``duration`` seconds starting at
    ``t0``; ``stop`` (<= duration) cuts it short there (the pose then holds). ``turn``: the
    rotation vector (in r0's frame) it turns by, when not the shortest way to r1."""

    t0: float
    duration: float
    p0: np.ndarray
    p1: np.ndarray
    r0: np.ndarray
    r1: np.ndarray
    stop: float = None
    turn: np.ndarray = None

    def rotation_vector(self):
        """The rotation vector (r0's frame) the segment turns by from r0 to r1."""
        if self.turn is not None:
            return np.asarray(self.turn, dtype=np.float64)
        return rotation_log(np.asarray(self.r0).T @ np.asarray(self.r1))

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
    for k, seg in enumerate(segments):
        if seg.turn is not None:
            rv[k] = seg.turn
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


STAB_MEET = 0.5   # a stab is parried this far (metres) in front of the centre


def block_point(theta, height, centre, kind="cut"):
    """Where a blocking blade meets the strike (root coordinates): in front of the body on the
    strike's side, further out overhead and below the chest; for a stab, on the thrust's own
    line (from its wind-up hilt to the chest) ``STAB_MEET`` in front of the centre, so that
    a parry there meets the unblocked thrust too."""
    centre = np.asarray(centre, dtype=np.float64)
    if kind == "stab":
        target = centre + np.array([0.0, 0.0, height])
        line = _stab_hilt(height, centre) - target
        return target + line * (STAB_MEET / line[1])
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


def _stab_hilt(height, centre):
    """The hilt at the end of a stab's wind-up (root coordinates)."""
    return np.asarray(centre, dtype=np.float64) + np.array([-0.08, 1.75, height - 0.1])


def windup_pose(spec, centre):
    """Hilt and rotation at the end of the wind-up."""
    centre = np.asarray(centre, dtype=np.float64)
    if spec.kind == "stab":
        hilt = _stab_hilt(spec.height, centre)
        blade = normalized(centre + np.array([0.0, 0.0, spec.height]) - hilt)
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
        a = normalized(target - w_hilt)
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


def strike_segments(spec, start, centre, *, point=None, blade=BLADE, rest=None,
                    recover_to=None, through=False):
    """Segments of one strike starting (wind-up) at ``start`` seconds, root coordinates.

    ``point``: where a blocking blade meets it; the swing then stops there and bounces back.
    Without it the strike is unblocked: its tip swings into the body at ``body_target``.
    ``through`` (with ``point``): the same swing goes on through ``point`` as if no blade
    met it (the path a blocked strike was on, for judging another blocker against it).
    ``rest``: (hilt, rotation) to start from and return to (default ``idle_pose``);
    ``recover_to``: (hilt, rotation) the recovery ends at instead (default ``rest``).
    Returns (segments, contact_time or None).
    """
    rest = idle_pose(centre) if rest is None else rest
    back = rest if recover_to is None else recover_to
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
    stop = CONTACT_FRACTION * spec.duration
    if point is None or through:
        segs.append(Segment(t_swing, spec.duration, w_hilt, e_hilt, w_rot, e_rot))
        segs.append(Segment(t_swing + spec.duration, spec.recovery, e_hilt, back[0], e_rot,
                            back[1]))
        return segs, None if point is None else t_swing + stop
    segs.append(Segment(t_swing, spec.duration, w_hilt, e_hilt, w_rot, e_rot, stop=stop))
    b_hilt, b_rot = bounce_pose(spec, c_hilt, c_rot)
    t_contact = t_swing + stop
    bounce = 0.18
    segs.append(Segment(t_contact, bounce, c_hilt, b_hilt, c_rot, b_rot))
    segs.append(Segment(t_contact + bounce, spec.recovery, b_hilt, back[0], b_rot, back[1]))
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


def clock_theta(hour):
    """Strike direction theta (radians in [0, 2 pi)) of a clock position 1-12 as the character
    sees it: 12 overhead, 3 its right, 6 from below, 9 its left."""
    if not 1 <= hour <= 12:
        raise SwordBlockError(f"a clock position is 1 to 12, not {hour}")
    return (math.pi / 2 - hour * math.pi / 6) % (2.0 * math.pi)


def _quaternion_exp(v):
    angle = np.linalg.norm(v)
    axis = v / max(angle, 1e-12)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def unwound(segments, *, full_turn=False):
    """``segments`` of one strike turned so that its rotations add up to no full turn (or to
    one, ``full_turn``): a strike's shortest-way turns (wind-up, swing, recovery) can add up
    to one full turn of the sword, which then spins once per strike and ends its keys a turn
    (a quaternion sign) away from where they began. The segment that turns nearest half a
    turn goes the other way round instead (the cheapest change)."""
    q0 = matrix_to_quaternion(segments[0].r0)
    q = q0
    for seg in segments:
        q = quaternion_multiply(q, _quaternion_exp(seg.rotation_vector()))
    q_end = matrix_to_quaternion(segments[-1].r1)
    if np.dot(q_end, q0) < 0:          # the end nearest the start, the short way between
        q_end = -q_end
    if (np.dot(q, q_end) >= 0) != full_turn:
        return list(segments)
    turns = [np.linalg.norm(seg.rotation_vector()) for seg in segments]
    k = int(np.argmax(turns))
    rv = segments[k].rotation_vector()
    other = rv - 2.0 * math.pi * rv / max(turns[k], 1e-12)
    out = list(segments)
    out[k] = replace(segments[k], turn=other)
    return out


def _sequence_segments(sequence, centre, blade, start, end, unwind=False, end_turn=False):
    idle = idle_pose(centre)
    segs = []
    for k, (t, spec) in enumerate(sequence):
        last = k == len(sequence) - 1
        rest = start if k == 0 and start is not None else idle
        back = end if last and end is not None else idle
        one = strike_segments(spec, t, centre, blade=blade, rest=rest, recover_to=back)[0]
        segs.extend(unwound(one, full_turn=last and end_turn) if unwind else one)
    return segs


def sequence_path(sequence, centre, times, *, blade=BLADE, start=None, end=None,
                  unwind=False, end_turn=False):
    """Unblocked attacker hilt (N, 3) and rotation (N, 3, 3) of a strike sequence at
    ``times`` (seconds), root coordinates. ``start``: (hilt, rotation) the first wind-up
    starts from, ``end``: the pose the last recovery ends at (default ``idle_pose``);
    ``unwind``: each strike ``unwound``, the last with one full turn if ``end_turn``."""
    return evaluate(_sequence_segments(sequence, centre, blade, start, end, unwind,
                                       end_turn), times)


def _check(sequence):
    if not sequence:
        raise SwordBlockError("no strikes to key")
    for _, spec in sequence:
        if spec.kind not in KINDS:
            raise SwordBlockError(
                f"strike kind must be one of {', '.join(KINDS)}, not '{spec.kind}'")
        if min(spec.duration, spec.windup, spec.recovery) <= 0:
            raise SwordBlockError("strike duration, wind-up and recovery must be positive")


def last_offset(sequence, fps):
    """Frames from a sequence's start to the end of its last recovery (rounded up)."""
    _check(sequence)
    return int(math.ceil(max(start + spec.total for start, spec in sequence) * fps))


def world_sampler(sequence, root, centre, fps, *, blade=BLADE, start=None, end=None,
                  unwind=False, end_turn=False):
    """``sample(offsets) -> (hilt (N, 3), rotation (N, 3, 3))``, world, of the unblocked
    attacker path of ``sequence`` at (fractional) frame offsets from its start, for a
    character whose root frame is ``root`` (4, 4 world) and centre bone head ``centre``
    (3, world). ``start``/``end``: world (hilt, rotation) poses, and ``unwind``/``end_turn``,
    as in ``sequence_path``."""
    _check(sequence)
    root = np.asarray(root, dtype=np.float64)
    rot, origin = root[:3, :3], root[:3, 3]
    c = rot.T @ (np.asarray(centre, dtype=np.float64) - origin)

    def local(pose):
        if pose is None:
            return None
        return rot.T @ (np.asarray(pose[0], dtype=np.float64) - origin), rot.T @ pose[1]

    segs = _sequence_segments(sequence, c, blade, local(start), local(end), unwind, end_turn)

    def sample(offsets):
        hilt, r = evaluate(segs, np.asarray(offsets, dtype=np.float64) / float(fps))
        return hilt @ rot.T + origin, rot @ r
    return sample


def world_path(sequence, root, centre, fps, *, blade=BLADE, start=None, end=None,
               unwind=False):
    """Per-frame attacker keys of a strike sequence for a character whose root frame is
    ``root`` (4, 4 world) and centre bone head ``centre`` (3, world): ``(offsets (N,) frames
    from the sequence start, hilt (N, 3) world, rotation (N, 3, 3) world)``, covering the
    sequence to the end of its last recovery. ``start``/``end``/``unwind``: see
    ``world_sampler``."""
    offsets = np.arange(last_offset(sequence, fps) + 1)
    sample = world_sampler(sequence, root, centre, fps, blade=blade, start=start, end=end,
                           unwind=unwind)
    return (offsets, *sample(offsets))


def pose_problem(hilt, rot, root, centre, *, blade=BLADE):
    """Why a world attacker pose (hilt (3,), rotation (3, 3)) is no place to start a strike
    from (a message), or None when it is: hilt and tip in front of the character, out of its
    reach (``REACH`` from the centre) and within 4 m."""
    root = np.asarray(root, dtype=np.float64)
    rot_r, origin = root[:3, :3], root[:3, 3]
    c = rot_r.T @ (np.asarray(centre, dtype=np.float64) - origin)
    r = rot_r.T @ np.asarray(rot, dtype=np.float64)
    if not np.all(np.isfinite(r)) or abs(np.linalg.det(r) - 1.0) > 1e-3:
        return "its rotation is not a plain rotation"
    h = rot_r.T @ (np.asarray(hilt, dtype=np.float64) - origin) - c
    tip = h + blade * r[:, 1]
    for name, p in (("hilt", h), ("tip", tip)):
        dist = float(np.linalg.norm(p))
        if p[1] <= 0.0:
            return f"its {name} is not in front of the character"
        if dist < REACH:
            return f"its {name} is within the character's reach ({dist:.2f} m from the centre)"
        if dist > 4.0:
            return f"its {name} is {dist:.1f} m from the character"
    return None


# ------------------------------------------------------------------ sparse keys

def _check_mode(mode):
    if mode != "QUATERNION" and mode not in EULER_ORDERS:
        raise SwordBlockError(f"rotation mode must be QUATERNION or an Euler order, not {mode}")


def _wrap_near(e, ref):
    """``e`` shifted by whole turns per angle to lie within pi of ``ref``."""
    return ref + (e - ref - 2.0 * math.pi * np.round((e - ref) / (2.0 * math.pi)))


def _nearest_euler(m, order, ref):
    """Euler angles of rotations m (N, 3, 3) nearest to ``ref`` (N, 3), turns included."""
    a, b = (_wrap_near(e, ref) for e in euler_pair(m, order))
    pick = np.abs(a - ref).sum(-1) <= np.abs(b - ref).sum(-1)
    return np.where(pick[:, None], a, b)


def rotation_channels(rot, mode, compat=None):
    """Continuous F-curve channels of rotations (N, 3, 3) for ``mode``: quaternions (N, 4)
    (w, x, y, z) on one hemisphere for 'QUATERNION', else Euler angles (N, 3) of that order
    ('XYZ', ...), each sample nearest its predecessor (as ``to_euler(order, compat)``). The
    first sample is nearest ``compat`` (channel values) when given
    (``skeleton.rotation_channels``)."""
    _check_mode(mode)
    return skeleton_rotation_channels(np.asarray(rot, dtype=np.float64), mode, compat)[1]


def _euler_apply(angles, mode, m):
    """``R @ m`` for Euler rotations R (``angles`` (N, 3) of order ``mode``), m (N, 3, K)."""
    m = np.array(m, dtype=np.float64)
    for letter in mode:                               # the first letter turns first
        axis = "XYZ".index(letter)
        j, k = (axis + 1) % 3, (axis + 2) % 3
        c, s = np.cos(angles[:, axis])[:, None], np.sin(angles[:, axis])[:, None]
        mj, mk = m[:, j].copy(), m[:, k].copy()
        m[:, j], m[:, k] = c * mj - s * mk, s * mj + c * mk
    return m


def channel_rotation(channels, mode, columns=(0, 1, 2)):
    """Rotation matrices (N, 3, 3) of rotation channels (N, 4 or 3), the inverse of
    ``rotation_channels`` (quaternions normalised first, as Blender does); ``columns``: only
    those columns (N, 3, len(columns))."""
    _check_mode(mode)
    ch = np.asarray(channels, dtype=np.float64)
    if mode == "QUATERNION":
        r = quaternion_to_matrix(ch / np.linalg.norm(ch, axis=-1, keepdims=True))
        return r[:, :, list(columns)]
    return _euler_apply(ch, mode, np.broadcast_to(np.eye(3)[:, list(columns)],
                                                  (len(ch), 3, len(columns))))


def hermite(frames, values, slopes, x):
    """The cubic Hermite curve through keys (``frames`` (K,) increasing, ``values`` and
    ``slopes`` per frame (K, C)) at ``x`` (N,): what a Bezier F-curve evaluates to when each
    key's handles lie a third of the way to its neighbours along its slope."""
    frames = np.asarray(frames, dtype=np.float64)
    k = np.clip(np.searchsorted(frames, x, side="right") - 1, 0, max(len(frames) - 2, 0))
    if len(frames) == 1:
        return np.repeat(values[:1], len(x), axis=0)
    h = (frames[k + 1] - frames[k])[:, None]
    s = ((np.asarray(x, dtype=np.float64) - frames[k]) / h[:, 0])[:, None]
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * values[k] + (s3 - 2 * s2 + s) * h * slopes[k]
            + (3 * s2 - 2 * s3) * values[k + 1] + (s3 - s2) * h * slopes[k + 1])


@dataclass(frozen=True)
class Keys:
    """Sparse keys of an object's transform: ``frames`` (K,) frame offsets; ``location``
    (K, 3) and ``rotation`` (K, 4 or 3) channel values in the parent's space, with their
    slopes per frame ``location_slope``, ``rotation_slope``; ``mode`` the rotation channels'
    mode; ``error``: the largest distance (m) of the keyed blade tip from the path."""

    frames: np.ndarray
    location: np.ndarray
    location_slope: np.ndarray
    rotation: np.ndarray
    rotation_slope: np.ndarray
    mode: str
    error: float


class _Channels:
    """An object's transform channels in its parent's space (``parent``: the parent's world
    matrix (4, 4)) and the blade tip they put in the world."""

    def __init__(self, parent, mode, compat, blade):
        self.p = np.eye(4) if parent is None else np.asarray(parent, dtype=np.float64)
        self.p_inv = np.linalg.inv(self.p)
        self.mode, self.compat, self.blade = mode, compat, blade

    def of(self, hilt, rot, ref=None):
        """(N, 3 + R) location and rotation channels of world hilts and rotations, the
        rotations continuous with ``ref`` (N, R) when given."""
        loc = hilt @ self.p_inv[:3, :3].T + self.p_inv[:3, 3]
        r = self.p_inv[:3, :3] @ rot
        r = r / np.linalg.norm(r, axis=1, keepdims=True)
        if ref is None:
            return np.concatenate([loc, rotation_channels(r, self.mode, self.compat)], axis=1)
        if self.mode == "QUATERNION":
            q = matrix_to_quaternion(r)
            rot_ch = q * np.where(np.sum(q * ref, -1) < 0, -1.0, 1.0)[:, None]
        else:
            rot_ch = _nearest_euler(r, self.mode, ref)
        return np.concatenate([loc, rot_ch], axis=1)

    def tip(self, chan):
        """World blade tips (N, 3) of channel rows (N, 3 + R)."""
        p = self.p
        y = channel_rotation(chan[:, 3:], self.mode, columns=(1,))[:, :, 0] @ p[:3, :3].T
        return chan[:, :3] @ p[:3, :3].T + p[:3, 3] + self.blade * y / np.linalg.norm(
            y, axis=1, keepdims=True)


def fit_keys(sample, last, required=(), *, mode="QUATERNION", compat=None, parent=None,
             blade=BLADE, tolerance=TOLERANCE, substeps=2):
    """Sparse keys on whole frames in [0, last] for an object following ``sample(offsets) ->
    (hilt (N, 3), rotation (N, 3, 3))`` (world). Keys start at frames 0 and ``last`` and
    ``required`` (the phases); between those, the fewest keys (a shortest path over frames)
    such that the interpolated blade tip (``hermite`` with the path's slopes, read back
    through ``parent``, the parent's world matrix (4, 4)) stays within ``tolerance`` m of
    the path at every frame and sub-frame (``substeps`` per frame), where whole-frame keys
    can. ``mode``/``compat``: see ``rotation_channels``."""
    if tolerance <= 0:
        raise SwordBlockError("the key tolerance must be positive")
    channels = _Channels(parent, mode, compat, blade)
    last = int(last)
    x = np.arange(last * substeps + 1) / float(substeps)
    hilt_x, rot_x = sample(x)
    target = hilt_x + blade * rot_x[:, :, 1]
    on_frame = channels.of(hilt_x, rot_x)[::substeps]
    eps = 1e-3                          # the slopes: central differences of the path
    frames = np.arange(last + 1, dtype=np.float64)
    exact = (channels.of(*sample(frames + eps), ref=on_frame[:, 3:])
             - channels.of(*sample(frames - eps), ref=on_frame[:, 3:])) / (2 * eps)
    fixed = np.unique(np.clip(np.round(np.concatenate([[0, last], np.asarray(
        required, dtype=np.float64)])), 0, last)).astype(int)
    span = int(np.diff(fixed).max()) if len(fixed) > 1 else 1
    ok = _spans_within(channels, on_frame, exact, target, fixed, span, substeps, tolerance)
    keys = _fewest_keys(fixed, ok, span)
    fit = hermite(keys, on_frame[keys], exact[keys], x)
    err = np.linalg.norm(channels.tip(fit) - target, axis=1)
    return Keys(keys, on_frame[keys, :3], exact[keys, :3], on_frame[keys, 3:],
                exact[keys, 3:], mode, float(err.max()))


def _spans_within(channels, on_frame, exact, target, fixed, span, substeps, tolerance):
    """ok (F, span + 1): keys at frames i and i + n alone keep the tip within ``tolerance``
    of ``target`` between them (neighbouring frames always do: nothing finer exists on
    whole frames); a span is tried only where the span one frame shorter passed, and never
    across a fixed key."""
    last = len(on_frame) - 1
    ok = np.zeros((last + 1, span + 1), dtype=bool)
    ok[:, 1] = True
    part = np.searchsorted(fixed, np.arange(last + 1), side="right") - 1
    for n in range(2, span + 1):
        i = np.nonzero(ok[:last - n + 1, n - 1])[0]
        i = i[part[i] == part[i + n - 1]]
        m = np.arange(n * substeps + 1)
        u = (m / float(n * substeps))[None, :, None]
        basis = (2 * u ** 3 - 3 * u ** 2 + 1, (u ** 3 - 2 * u ** 2 + u) * n,
                 3 * u ** 2 - 2 * u ** 3, (u ** 3 - u ** 2) * n)
        step = max(1, 200000 // len(m))
        for c in range(0, len(i), step):
            ii = i[c:c + step]
            fit = sum(w * v[:, None] for w, v in zip(
                basis, (on_frame[ii], exact[ii], on_frame[ii + n], exact[ii + n])))
            err = np.linalg.norm(channels.tip(fit.reshape(-1, fit.shape[-1])).reshape(
                len(ii), len(m), 3) - target[ii[:, None] * substeps + m], axis=-1)
            ok[ii, n] = err.max(axis=1) <= tolerance
    return ok


def _fewest_keys(fixed, ok, span):
    """Key frames (K,): the fixed ones, and between each pair of them the fewest keys whose
    every span ``ok`` allows (a shortest path over frames)."""
    keys = [0]
    for a, b in zip(fixed[:-1], fixed[1:]):
        count, back = np.full(b - a + 1, np.inf), np.zeros(b - a + 1, dtype=int)
        count[0] = 0
        for j in range(1, b - a + 1):
            n = np.arange(1, min(j, span) + 1)
            cand = count[j - n] + np.where(ok[a + j - n, n], 1.0, np.inf)
            best = int(np.argmin(cand))
            count[j], back[j] = cand[best], j - n[best]
        path, j = [], b - a
        while j > 0:
            path.append(a + j)
            j = back[j]
        keys += path[::-1]
    return np.array(keys)


def phase_offsets(sequence, fps):
    """Frame offsets of each strike's phases: wind-up start and end, contact (where a block
    would meet it), the end of the swing (the follow-through) and of the recovery."""
    out = []
    for start, spec in sequence:
        swing = start + spec.windup
        out += [start, swing, swing + CONTACT_FRACTION * spec.duration,
                swing + spec.duration, start + spec.total]
    return np.array(out) * float(fps)


def channel_quaternion(channels, mode):
    """Quaternions (N, 4) of rotation channels that keep their turns: for Euler angles the
    product of each axis's half-angle quaternion, so a channel a full turn away gives the
    opposite sign (which a matrix would not tell)."""
    _check_mode(mode)
    ch = np.asarray(channels, dtype=np.float64)
    if mode == "QUATERNION":
        return ch / np.linalg.norm(ch, axis=-1, keepdims=True)
    out = np.zeros((len(ch), 4))
    out[:, 0] = 1.0
    for letter in mode:
        axis = "XYZ".index(letter)
        step = np.zeros((len(ch), 4))
        step[:, 0], step[:, 1 + axis] = np.cos(ch[:, axis] / 2), np.sin(ch[:, axis] / 2)
        w1, v1, w2, v2 = step[:, 0], step[:, 1:], out[:, 0], out[:, 1:]
        out = np.concatenate([(w1 * w2 - np.sum(v1 * v2, -1))[:, None],
                              w1[:, None] * v2 + w2[:, None] * v1 + np.cross(v1, v2)], -1)
    return out


def strike_keys(sequence, root, centre, fps, *, blade=BLADE, start=None, end=None,
                mode="QUATERNION", compat=None, end_compat=None, parent=None,
                tolerance=TOLERANCE, unwind=True):
    """Sparse keys (``Keys``, frame offsets from the sequence start) of the attacker path of
    ``world_path`` (its strikes ``unwound`` by default): keys at each strike's phases and
    where the path needs them to keep the blade tip within ``tolerance`` m of it.
    ``end_compat``: rotation channel values that the last key should be near (the keys
    kept after the range): when the path would end a full turn away from them, its last
    strike turns once more (``end_turn``) so that no spin follows into those keys."""
    def fit(end_turn):
        sample = world_sampler(sequence, root, centre, fps, blade=blade, start=start,
                               end=end, unwind=unwind, end_turn=end_turn)
        return fit_keys(sample, last_offset(sequence, fps), phase_offsets(sequence, fps),
                        mode=mode, compat=compat, parent=parent, blade=blade,
                        tolerance=tolerance)
    keys = fit(False)
    if end_compat is not None and unwind:
        lifted = channel_quaternion(np.array([keys.rotation[-1], end_compat]), mode)
        if np.dot(lifted[0], lifted[1]) < 0:
            keys = fit(True)
    return keys
