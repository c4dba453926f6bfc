"""The blades' contact response: a keyed attacker sword that meets the character's blade
stops there and rebounds instead of going on through the blade and the body (an input no
recording holds, which makes the character's sword whip). No bpy.

``Contact`` steps beside the controller, one model frame at a time. Until a contact it
passes the keyed attacker segment (hilt, tip) through. Each frame it samples the blades'
closest approach ``SUBSTEPS`` times between the last and the current frame (both blades
moving linearly, as core/evaluation judges a block); at the first sample closer than
``CONTACT`` metres the attacker stops at that pose (moved onto the character's blade of
the current frame, so the frame itself shows the touch), then:

1. rebounds for ``BOUNCE_S``: a minimum-jerk move of ``BOUNCE_M`` along the character
   blade's normal back towards where it came from, plus a damped share (``GLANCE``) of its
   speed along that blade (a glance);
2. recovers: a minimum-jerk move from there to the keyed pose where the keyed path has
   cleared the character (its tip past its closest approach and farther than ``CLEAR``
   metres from the centre, and at least ``RECOVER_S`` later), the blade direction turned
   the short way; after that the keyed path again.

A contact during the recovery starts a new response. Deterministic: the same keys and the
same character give the same path.
"""

import numpy as np

from ..evaluation.body import CONTACT
from ..motion.features import closest_points
from ..motion.skeleton import normalized

SUBSTEPS = 10       # closest-approach samples a frame
BOUNCE_S = 0.18     # seconds of the rebound
BOUNCE_M = 0.12     # metres it rebounds by
GLANCE = 0.25       # share of the speed along the character's blade kept over the rebound
RECOVER_S = 0.35    # the recovery lasts at least this long
CLEAR = 1.0         # metres from the centre at which the keyed path has cleared the character


def _ease(s):
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def _apart(att0, att1, sword0, sword1, contact):
    """Whether the two blades stay farther than ``contact`` apart over the frame for sure:
    each sweeps inside a ball about its midpoint at the frame's start of radius half its
    longest length plus the farthest its ends move (in the L1 norm, which is no shorter),
    and the balls are farther apart than that."""
    ends = np.array((att0, att1, sword0, sword1))              # (4, 2, 3)
    length = np.sqrt(np.add.reduce((ends[:, 1] - ends[:, 0]) ** 2, axis=-1))
    move = np.abs(ends[1::2] - ends[::2]).sum(axis=-1).max(axis=-1)
    reach = 0.5 * (max(length[0], length[1]) + max(length[2], length[3])) + move.sum()
    gap = 0.5 * (ends[0, 0] + ends[0, 1] - ends[2, 0] - ends[2, 1])
    return float(np.sqrt(gap @ gap)) > reach + contact


def first_contact(att0, att1, sword0, sword1, *, contact=CONTACT, substeps=SUBSTEPS):
    """The first of ``substeps`` samples (fractions 1/substeps .. 1 of the frame) at which the
    attacker segment moving linearly from ``att0`` to ``att1`` (2, 3) comes closer than
    ``contact`` metres to the character's blade moving from ``sword0`` to ``sword1``:
    ``(fraction, attacker segment, character segment)`` there, or None."""
    if _apart(att0, att1, sword0, sword1, contact):
        return None
    f = np.arange(1, substeps + 1)[:, None, None] / float(substeps)
    att = att0 + (att1 - att0) * f
    sword = sword0 + (sword1 - sword0) * f
    dist, _, _ = closest_points(sword[:, 0], sword[:, 1], att[:, 0], att[:, 1])
    hit = np.flatnonzero(dist < contact)
    if not hit.size:
        return None
    i = int(hit[0])
    return float(f[i, 0, 0]), att[i], sword[i]


class Contact:
    """The responded attacker path of a keyed ``track`` (N, 2, 3) world hilt and tip, one per
    model frame at ``fps``; ``centre`` (3,) world: the character's centre joint (where the
    keyed path is judged to have cleared it). Call ``at(k, sword_prev, sword_now)`` for k =
    0, 1, ... in order, with the character's blade (2, 3) at frames k-1 and k; it returns the
    attacker segment to use at frame k. ``path`` holds the segments given so far and
    ``contacts`` the frames at which a contact began."""

    def __init__(self, track, fps, centre, *, contact=CONTACT, substeps=SUBSTEPS):
        self.track = np.asarray(track, dtype=np.float64)
        self.fps = float(fps)
        self.contact, self.substeps = float(contact), int(substeps)
        tips = self.track[:, 1] - np.asarray(centre, dtype=np.float64)
        self._reach = np.linalg.norm(tips, axis=1)     # keyed tip distance from the centre
        self.path = []
        self.contacts = []
        self._response = None

    def at(self, k, sword_prev, sword_now):
        """The attacker segment (2, 3) at frame ``k`` (the next one in order)."""
        if k != len(self.path):
            raise ValueError(f"Contact.at: frame {k} asked, {len(self.path)} expected")
        keyed = self.track[min(k, len(self.track) - 1)]
        seg = keyed
        if self._response is not None:
            seg, phase = self._respond(k)
            if phase == "done":
                self._response, seg = None, keyed
        if k > 0 and (self._response is None or phase == "recover"):
            met = first_contact(self.path[-1], seg, np.asarray(sword_prev, np.float64),
                                np.asarray(sword_now, np.float64), contact=self.contact,
                                substeps=self.substeps)
            if met is not None:
                seg = self._begin(k, met, seg, np.asarray(sword_now, np.float64))
        self.path.append(np.array(seg, dtype=np.float64))
        return self.path[-1]

    def _begin(self, k, met, seg, sword):
        """Start a response at frame ``k`` from the contact ``met`` (first_contact's)."""
        f, att, _ = met
        prev = self.path[-1]
        # onto the character's blade as it is at frame k: the frame shows the touch
        dist, c_sword, c_att = closest_points(sword[0], sword[1], att[0], att[1])
        gap = c_att - c_sword
        touch = 0.5 * self.contact
        if dist > touch:
            att = att - gap * (1.0 - touch / dist)
        # the rebound: back along the blade's normal, a damped glance along it
        blade = normalized(sword[1] - sword[0])
        s = np.linalg.norm(c_att - att[0]) / max(np.linalg.norm(att[1] - att[0]), 1e-9)
        v = ((seg[0] - prev[0]) * (1.0 - s) + (seg[1] - prev[1]) * s) * self.fps
        along = np.dot(v, blade) * blade
        back = -(v - along)
        if np.linalg.norm(back) < 1e-6:
            back = gap - np.dot(gap, blade) * blade
        normal = normalized(back) if np.linalg.norm(back) > 1e-9 else np.zeros(3)
        shift = BOUNCE_M * normal + GLANCE * BOUNCE_S * along
        # where the keyed path has cleared the character
        n = len(self.track)
        ahead = np.arange(k + 1, n)
        away = ahead[(self._reach[ahead] > max(CLEAR, self._reach[min(k, n - 1)]))
                     & (self._reach[ahead] > self._reach[ahead - 1])]
        clear = int(away[0]) if away.size else n - 1
        t0 = k / self.fps
        t_bounce = t0 + BOUNCE_S
        t_end = max(clear / self.fps, t_bounce + RECOVER_S)
        self._response = {"start": t0, "pose": att, "shift": shift, "bounce": t_bounce,
                          "end": t_end}
        self.contacts.append(int(k))
        return att

    def _respond(self, k):
        """The response's segment at frame ``k`` and its phase ('bounce', 'recover' or
        'done')."""
        r, t = self._response, k / self.fps
        if t <= r["bounce"]:
            m = _ease((t - r["start"]) / BOUNCE_S)
            return r["pose"] + m * r["shift"], "bounce"
        end_k = min(int(round(r["end"] * self.fps)), len(self.track) - 1)
        if t >= r["end"] or k >= end_k:
            return self.track[min(k, len(self.track) - 1)], "done"
        a = r["pose"] + r["shift"]
        b = self.track[end_k]
        m = _ease((t - r["bounce"]) / (r["end"] - r["bounce"]))
        hilt = a[0] + (b[0] - a[0]) * m
        length = np.linalg.norm(a[1] - a[0])
        direction = normalized(normalized(a[1] - a[0]) * (1.0 - m)
                               + normalized(b[1] - b[0]) * m)
        return np.stack([hilt, hilt + length * direction]), "recover"

