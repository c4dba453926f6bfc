"""Attack synthesis: for defender-only mocap (a sword in the hand, no attacker), find the
blocks in the character sword's motion and make an attacker sword whose strikes meet the
blade there, so that the take pairs like a recorded one. No bpy.

A block is a fast move of the blade that settles against an incoming path (or a row the user
marked): the tip slows to a stop and holds there, the hilt kept in front of the body, not
reached out. An attack swing does neither: its follow-through keeps moving or ends at arm's
length. At a block row
the attacker's blade crosses the character's blade at right angles, ``REACH`` of the way along
its own length, coming from the open side (away from the character's centre) and from in
front, after a minimum-jerk wind-up and swing (``core.strikes``); it bounces off and
recovers to an idle pose in front of the character, out of reach.
"""

import math

import numpy as np

from ..errors import SwordBlockError
from ..motion.features import root_frames
from ..motion.skeleton import normalized, orthonormal_frame, rotation_exp, rotation_log
from .strikes import (
    BLADE,
    CONTACT_FRACTION,
    Segment,
    evaluate,
    idle_pose,
    minimum_jerk,
)

MIN_SPEED = 4.0      # m/s: a blade tip slower than this is not moving into a block
SETTLE = 0.35        # the move has settled when the tip is this much slower than its peak
SETTLE_TIME = 0.4    # seconds from the peak to the settle, at most
MIN_GAP = 0.6        # seconds between two blocks, at least
HOLD = 0.1           # seconds the settled blade stays slow (below SETTLE of the peak), at least
AHEAD = (0.0, 0.25)  # metres the hilt is ahead of the centre joint at a block: in front, not reached out
REACH = 0.65         # where along the attacker blade it meets the character's
SWING = 0.45         # seconds of the (full) swing
WINDUP = 0.4
RECOVERY = 0.6
BOUNCE = 0.18
MIN_STRIKE_GAP = 0.45  # seconds: the least time between two synthesised contacts


def tip_speed(sword, fps):
    """(T,) speed of the blade tip in m/s (central differences, lightly smoothed)."""
    tip = np.asarray(sword, dtype=np.float64)[:, 1]
    v = np.gradient(tip, axis=0) * float(fps)
    speed = np.linalg.norm(v, axis=1)
    return np.convolve(np.pad(speed, 1, mode="edge"), np.ones(3) / 3.0, "valid")


def hilt_ahead(take):
    """(T,) how far (m) the character's hilt is ahead of the centre joint, in the root frame."""
    root = root_frames(take)
    offset = np.asarray(take.sword[:, 0], np.float64) - take.joints[:, take.roles["centre"], :3, 3]
    return np.einsum("ti,ti->t", offset, root[:, :3, 1])


def detect_blocks(sword, fps, *, markers=None, ahead=None):
    """Rows where the character's blade arrives in a block: after a tip speed peak above
    ``MIN_SPEED``, the first row slower than ``SETTLE`` of the peak, at most ``SETTLE_TIME``
    later, from which the tip stays that slow for ``HOLD``; with ``ahead``
    (``hilt_ahead``), the hilt then within ``AHEAD`` ahead of the centre. Blocks at
    least ``MIN_GAP`` apart. ``markers`` (rows the user marked), when not empty, are taken
    instead."""
    T = len(sword)
    if markers:
        return sorted({int(r) for r in markers if 0 <= int(r) < T})
    speed = tip_speed(sword, fps)
    hold = max(1, int(round(HOLD * fps)))
    window = max(1, int(round(0.1 * fps)))
    rows, last = [], -np.inf
    for t in range(window, T - 1):
        lo, hi = max(0, t - window), min(T, t + window + 1)
        if speed[t] < MIN_SPEED or speed[t] < speed[lo:hi].max():
            continue
        after = speed[t:min(T, t + int(SETTLE_TIME * fps) + 1)]
        settle = np.flatnonzero(after < SETTLE * speed[t])
        if not settle.size:
            continue
        row = t + int(settle[0])
        if row + hold > T or np.any(speed[row:row + hold] >= SETTLE * speed[t]):
            continue
        if ahead is not None and not AHEAD[0] <= ahead[row] <= AHEAD[1]:
            continue
        if row - last >= MIN_GAP * fps:
            rows.append(row)
            last = row
    return rows


def _strike(hilt, tip, root, centre, rest, start_pose, windup, blade):
    """Segments (world, times from the wind-up start) of one strike whose blade crosses the
    character's blade hilt-tip (world) at contact."""
    rot, origin = root[:3, :3], root[:3, 3]
    h, p, c = ((x - origin) @ rot for x in (hilt, tip, centre))
    d = normalized(p - h)
    meet = h + 0.6 * (p - h)
    out = meet - c
    out[1] = 0.0
    out = out - np.dot(out, d) * d
    if np.linalg.norm(out) <= 1e-6:
        out = np.cross(d, [1.0, 0.0, 0.0])
    out = normalized(out)
    towards = np.array([0.0, -1.0, 0.0])
    towards = towards - np.dot(towards, d) * d - np.dot(towards, out) * out
    towards = normalized(towards) if np.linalg.norm(towards) > 1e-6 else np.cross(d, out)
    # at contact the blade points at the character and a little to the open side
    a = normalized(towards + math.tan(math.radians(25.0)) * out)
    c_rot = orthonormal_frame(d, a)
    c_hilt = meet - REACH * blade * a
    axis = normalized(np.cross(a, out))

    def turned(angle):
        """c_rot turned about the character's blade, the blade swung to the open side."""
        r = rotation_exp(axis * angle) @ c_rot
        return r if np.dot(r[:, 1], out) > np.dot(a, out) else rotation_exp(-axis * angle) @ c_rot

    w_hilt = c_hilt + np.array([0.0, 0.45, 0.0]) + 0.25 * out
    w_hilt[2] = max(w_hilt[2], 0.4)
    for degrees in (100.0, 80.0, 60.0, 40.0):  # a smaller wind-up where the floor is near
        w_rot = turned(math.radians(degrees))
        if w_hilt[2] + blade * w_rot[2, 1] > 0.05:
            break
    m = float(minimum_jerk(CONTACT_FRACTION))
    e_hilt = w_hilt + (c_hilt - w_hilt) / m
    e_rot = w_rot @ rotation_exp(rotation_log(w_rot.T @ c_rot) / m)
    b_hilt = c_hilt + np.array([0.0, 0.1, 0.0]) + 0.06 * out
    b_rot = turned(math.radians(20.0))

    def world(pos, r):
        return pos @ rot.T + origin, rot @ r

    (wh, wr), (eh, er), (ch, cr), (bh, br), rest_w = (world(*x) for x in (
        (w_hilt, w_rot), (e_hilt, e_rot), (c_hilt, c_rot), (b_hilt, b_rot), rest))
    start = rest_w if start_pose is None else start_pose
    stop = CONTACT_FRACTION * SWING
    return [Segment(0.0, windup, start[0], wh, start[1], wr),
            Segment(windup, SWING, wh, eh, wr, er, stop=stop),
            Segment(windup + stop, BOUNCE, ch, bh, cr, br),
            Segment(windup + stop + BOUNCE, RECOVERY, bh, rest_w[0], br, rest_w[1])]


def synthesize(take, rows, *, blade=BLADE):
    """World attacker hilt (T, 3) and rotation (T, 3, 3) whose strikes meet ``take``'s
    character blade at ``rows``, and the rows used (a row closer than ``MIN_STRIKE_GAP``
    seconds to the previous one is left out; a close strike gets a shorter wind-up)."""
    T, fps = take.num_frames, float(take.fps)
    rows = sorted({int(r) for r in rows if 0 <= int(r) < T})
    if not rows:
        raise SwordBlockError(f"Take '{take.name}': no blocks to synthesise strikes for")
    roots = root_frames(take)
    centres = take.joints[:, take.roles["centre"], :3, 3]
    stop = CONTACT_FRACTION * SWING
    segments, used, previous = [], [], -math.inf
    for r in rows:
        contact = r / fps
        if contact - previous < MIN_STRIKE_GAP:
            continue
        windup = float(np.clip(contact - stop - previous - BOUNCE, 0.15, WINDUP))
        start = contact - stop - windup
        start_pose = None
        if segments:  # begin where the attacker is then, cutting its recovery short
            segments = [s for s in segments if s.t0 < start]
            last = segments[-1]
            length = last.duration if last.stop is None else last.stop
            segments[-1] = Segment(last.t0, last.duration, last.p0, last.p1, last.r0, last.r1,
                                   min(start - last.t0, length))
            start_pose = segments[-1].end()
        root = roots[r]
        rest = idle_pose((centres[r] - root[:3, 3]) @ root[:3, :3])
        strike = _strike(take.sword[r, 0], take.sword[r, 1], root, centres[r], rest,
                         start_pose, windup, blade)
        segments.extend(Segment(s.t0 + start, s.duration, s.p0, s.p1, s.r0, s.r1, s.stop)
                        for s in strike)
        used.append(r)
        previous = contact
    hilt, rot = evaluate(segments, np.arange(T) / fps)
    return hilt, rot, used
