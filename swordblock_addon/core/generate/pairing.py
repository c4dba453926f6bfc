"""Recorded attackers: a recorded block paired with a recorded attack's blade path. No bpy.

An attack clip (a fighter swinging, its own sword recorded) gives real blade paths. Each of
its strikes (a tip speed peak, ``attack_hits``) can be placed against each block of a
defender's clip (``synthesis.detect_blocks``): the attacker is turned to face the defender
and moved so that, at the block row, the point ``synthesis.REACH`` of the way along its blade
lies on the defender's blade, ``CONTACT`` of the way from the hilt. The blade then holds
there for ``synthesis.BOUNCE`` (it is stopped by the block) and goes on along its recording.
``paired_takes`` makes several such takes of one defender clip, the pairings whose attacker
stands nearest ``DISTANCE`` from the defender.
"""

import dataclasses
import math

import numpy as np

from ..errors import SwordBlockError
from ..motion.features import root_frames
from .synthesis import BOUNCE, MIN_GAP, REACH, tip_speed

HIT_SPEED = 6.0       # m/s: an attack's tip speed peak above this is a strike
CONTACT = 0.6         # where along the defender's blade the attacker's meets it
DISTANCE = 1.3        # metres between the two fighters' roots that a pairing aims at
PLAUSIBLE = (0.6, 2.5)  # pairings whose fighters stand closer or farther are left out
BLEND_S = 0.2         # seconds of cross-fade between the strikes of consecutive blocks


@dataclasses.dataclass(frozen=True)
class Attack:
    """A recorded attack: the blade ``sword`` (T, 2, 3) world hilt and tip, the fighter's
    root frames ``root`` (T, 4, 4), ``fps``, strike rows ``hits`` and the clip's ``name``."""

    name: str
    sword: np.ndarray
    root: np.ndarray
    fps: float
    hits: tuple


def attack_hits(sword, fps):
    """Rows of an attack's strikes: tip speed peaks above ``HIT_SPEED``, ``MIN_GAP`` apart
    (the fastest first when two are closer)."""
    speed = tip_speed(sword, fps)
    window = max(1, int(round(0.1 * fps)))
    peaks = [t for t in range(len(speed)) if speed[t] >= HIT_SPEED
             and speed[t] >= speed[max(0, t - window):t + window + 1].max()]
    kept = []
    for t in sorted(peaks, key=lambda t: -speed[t]):
        if all(abs(t - k) >= MIN_GAP * fps for k in kept):
            kept.append(t)
    return tuple(sorted(kept))


def attack_of(take):
    """The Attack of an attack clip's Take (its own character sword is the attacker's)."""
    hits = attack_hits(take.sword, take.fps)
    if not hits:
        raise SwordBlockError(f"attacker clip '{take.name}' has no strike (no blade swing "
                              f"faster than {HIT_SPEED:g} m/s)")
    return Attack(take.name, np.asarray(take.sword, np.float64), root_frames(take),
                  float(take.fps), hits)


def _yaw(root):
    forward = root[:3, 1]
    return math.atan2(forward[1], forward[0])


def _rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def place(defender_root, defender_sword, attack, hit):
    """(rotation (3, 3), offset (3,)) that take ``attack``'s world coordinates to the
    defender's: facing the defender whose root is ``defender_root`` (4, 4), the attack's blade
    at row ``hit`` meeting ``defender_sword`` (2, 3) hilt and tip."""
    rot = _rot_z(_yaw(defender_root) + math.pi - _yaw(attack.root[hit]))
    hilt, tip = attack.sword[hit]
    meet_attack = hilt + REACH * (tip - hilt)
    meet = defender_sword[0] + CONTACT * (defender_sword[1] - defender_sword[0])
    return rot, meet - rot @ meet_attack


def strike_path(attack, hit, rot, offset, rows, row, fps):
    """The attacker's hilt and tip (len(rows), 2, 3) at defender ``rows`` (fps ``fps``)
    when ``attack``'s strike ``hit`` meets the block at ``row``: the recording timed so,
    held ``BOUNCE`` seconds at contact, clamped at the clip's ends."""
    dt = (np.asarray(rows, np.float64) - row) / fps
    dt = np.where(dt > BOUNCE, dt - BOUNCE, np.minimum(dt, 0.0))
    u = np.clip(hit + dt * attack.fps, 0.0, len(attack.sword) - 1.0)
    i = np.minimum(u.astype(int), len(attack.sword) - 2)
    f = (u - i)[:, None, None]
    path = attack.sword[i] * (1.0 - f) + attack.sword[i + 1] * f
    return path @ rot.T + offset


def pairings(take, rows, attacks, *, limit=3):
    """For each block row, up to ``limit`` pairings (attack, hit, rot, offset), those whose
    attacker root stands nearest ``DISTANCE`` from the defender's (within ``PLAUSIBLE``)."""
    roots = root_frames(take)
    out = []
    for r in rows:
        found = []
        for attack in attacks:
            for hit in attack.hits:
                rot, offset = place(roots[r], take.sword[r], attack, hit)
                where = rot @ attack.root[hit, :3, 3] + offset
                apart = float(np.hypot(*(where - roots[r, :3, 3])[:2]))
                if PLAUSIBLE[0] <= apart <= PLAUSIBLE[1]:
                    found.append(((abs(apart - DISTANCE), attack.name, hit), (attack, hit, rot, offset)))
        found.sort(key=lambda f: f[0])
        out.append([f[1] for f in found[:limit]])
    return out


def paired_takes(take, rows, attacks, *, per_block=3):
    """Up to ``per_block`` copies of ``take`` whose attacker sword is a recorded attack
    meeting each block at ``rows`` (copy k pairs block b with its k-th best pairing, or its
    last one where it has fewer); strikes of consecutive blocks cross-fade over ``BLEND_S``
    around the midpoint between them. [] when no block has a plausible pairing."""
    rows = sorted(int(r) for r in rows)
    options = [(r, p) for r, p in zip(rows, pairings(take, rows, attacks, limit=per_block)) if p]
    if not options:
        return []
    T, fps = take.num_frames, float(take.fps)
    frames = np.arange(T)
    blade = float(np.median(np.linalg.norm(attacks[0].sword[:, 1] - attacks[0].sword[:, 0],
                                           axis=-1)))
    cuts = [0.5 * (a + b) for (a, _), (b, _) in zip(options, options[1:])]
    half = max(BLEND_S * fps / 2, 1e-6)
    out = []
    for k in range(max(len(p) for _, p in options)):
        track = np.zeros((T, 2, 3))
        weight = np.zeros(T)
        for b, (r, p) in enumerate(options):
            attack, hit, rot, offset = p[min(k, len(p) - 1)]
            lo = np.clip((frames - (cuts[b - 1] - half)) / (2 * half), 0, 1) if b else 1.0
            hi = np.clip(((cuts[b] + half) - frames) / (2 * half), 0, 1) if b < len(cuts) else 1.0
            w = lo * hi * np.ones(T)
            track += w[:, None, None] * strike_path(attack, hit, rot, offset, frames, r, fps)
            weight += w
        track /= weight[:, None, None]
        d = track[:, 1] - track[:, 0]
        track[:, 1] = track[:, 0] + blade * d / np.linalg.norm(d, axis=-1, keepdims=True)
        names = "+".join(sorted({p[min(k, len(p) - 1)][0].name for _, p in options}))
        source = dict(take.source, attackers=names)
        out.append(dataclasses.replace(take, name=f"{take.name} vs {names} {k + 1}",
                                       attacker=track, source=source))
    return out
