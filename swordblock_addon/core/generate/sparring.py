"""A generated sparring session: a 24-joint humanoid with a sword in its right hand blocks an
attacker's strikes from all around the frontal circle. Synthetic (no third-party data): it
exists so that the bundled model and the demo are reproducible. Deterministic from a seed.

The rig stands in Blender's convention: Z up, facing -Y (its right at -X), armature at the
world origin, bone Y axes along the bones. Its feet stay planted; the root frame (features)
is then x = -X, y = -Y. Everything is planned in that root frame:

1. strikes are scheduled (kind, direction, height, speeds, gaps);
2. for each, the character's block pose is chosen from the strike (where the blade crosses
   the strike path) and reached by a minimum-jerk move that starts a reaction delay after the
   wind-up begins, held past contact and released back to guard;
3. the body is posed: hips sway over planted feet (two-bone leg IK), the spine turns and
   leans, the sword arm reaches the hilt by two-bone IK, the free hand rests at the waist;
4. each attacker strike is fitted to the character's actual blade: its swing crosses the
   blade at the contact row and bounces off it;
5. the head follows the attacker's tip.
"""

import math
from dataclasses import dataclass, field, replace
from functools import cache

import numpy as np

from ..errors import SwordBlockError
from ..motion.humanoid import GRIP, GRIP_ROTATION, rig, role_indices
from ..motion.humanoid import JOINT_INDEX as _J
from ..motion.skeleton import normalized, orthonormal_frame, rest_offsets
from ..motion.take import MIN_FRAMES, Take
from .strikes import (
    BLADE,
    CONTACT_FRACTION,
    Segment,
    block_point,
    cut_axes,
    evaluate,
    idle_pose,
    random_spec,
    strike_segments,
)

# root frame (planned) -> world: x = -X, y = -Y, origin between the planted ankles
_M = np.diag([-1.0, -1.0, 1.0])
_ORIGIN = np.array([0.0, 0.0, 0.09])
_FEET = {"LeftFoot": ((0.13, 0.12, 0.09), math.radians(25.0)),
         "RightFoot": ((-0.13, -0.12, 0.09), math.radians(-5.0))}
_HIPS = np.array([0.0, 0.0, 0.91])
_CENTRE = np.array([0.0, 0.0, 1.20])        # chest, root coordinates, in the stance
_COMFORT = np.array([0.15, 0.33, 1.0])      # where the sword hand likes to be (root)
_GUARD_BLADE = np.array([-0.2, 0.6, 0.75])
# A stab is parried with the blade nearly upright in front of the chest: it crosses the
# thrust's line whatever the thrust's height (a diagonal blade must be placed to the
# centimetre, and the height shows only in the thrust's last frames).
_STAB_BLADE = np.array([-0.15, 0.2, 0.95])
STAB_SHARE = 0.25          # of the strikes (they need the most precision)


@cache
def guard():
    """The guard every session starts from: world joints (J, 4, 4), sword hilt and tip
    (2, 3) and flat normal (3,), in the rig's own coordinates (a drive of another rig starts
    from it: it is the pose the bundled model was trained from). Computed once (read-only
    arrays): every retargeted drive and bake starts from it."""
    take, _ = generate_session(0.05, 0)
    out = tuple(np.array(a) for a in (take.joints[0], take.sword[0], take.sword_normal[0]))
    for a in out:
        a.setflags(write=False)
    return out


# ------------------------------------------------------------------ small maths

def _rot(axis, angle):
    """(N, 3, 3) rotations by ``angle`` (N,) about a coordinate axis 0, 1 or 2."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(np.shape(angle) + (3, 3))
    i, k = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i], out[..., k, k] = c, c
    out[..., i, k], out[..., k, i] = -s, s
    return out


def _noise(rng, times, dims, amp, freq=(0.08, 0.5), parts=3):
    """(N, dims) smooth random wobble: sums of slow sines of total amplitude ~``amp``."""
    out = np.zeros((len(times), dims))
    for d in range(dims):
        for _ in range(parts):
            f, ph = rng.uniform(*freq), rng.uniform(0, 2 * math.pi)
            out[:, d] += (amp / parts) * np.sin(2 * math.pi * f * times + ph)
    return out


def _two_bone(root, target, l1, l2, pole, soft=0.92):
    """Two-bone IK: (mid joint, reached end, bend axis) for chains from ``root`` towards
    ``target`` (N, 3); beyond ``soft`` of the reach the reach is softly limited just short
    of straight (so the elbow never snaps)."""
    v = target - root
    dist = np.linalg.norm(v, axis=-1, keepdims=True)
    n = v / np.maximum(dist, 1e-9)
    top = 0.998 * (l1 + l2)
    knee = soft * top
    d = np.where(dist > knee, knee + (top - knee) * np.tanh((dist - knee) / (top - knee)), dist)
    d = np.maximum(d, abs(l1 - l2) + 1e-3)
    b = normalized(pole - np.sum(pole * n, axis=-1, keepdims=True) * n)
    cos_a = np.clip((l1 * l1 + d * d - l2 * l2) / (2 * l1 * d), -1.0, 1.0)
    mid = root + l1 * (cos_a * n + np.sqrt(1 - cos_a * cos_a) * b)
    end = mid + l2 * normalized(root + d * n - mid)
    return mid, end, normalized(np.cross(b, n))


def _to_world(p):
    return p @ _M + _ORIGIN


def _to_root(p):
    return (p - _ORIGIN) @ _M


# ------------------------------------------------------------------ the session

@dataclass(frozen=True)
class StrikeEvent:
    """One strike of a session, in rows of the take (start = wind-up begins)."""

    start_row: int
    contact_row: int
    stop_row: int
    theta: float
    kind: str
    duration: float
    height: float


@dataclass
class SessionInfo:
    """What was generated: the strikes, the seed, the attacker sword's world rotation per
    row (T, 3, 3; columns X, Y = blade, Z), which a Take's hilt and tip leave out, and
    ``attacker_through`` (T, 2, 3): the attacker's world hilt and tip as if no blade had
    stopped its swings (each goes on through its contact point), the path a blocker other
    than the recorded one is judged against (core/evaluate)."""

    seed: int
    minutes: float
    fps: float
    strikes: list = field(default_factory=list)
    attacker_rotation: np.ndarray = None
    attacker_through: np.ndarray = None

    def windows(self):
        """[(start_row, stop_row)] of every strike, for ``body.strike_outcomes``."""
        return [(s.start_row, s.stop_row) for s in self.strikes]


@dataclass(frozen=True)
class _Block:
    """A planned block: the sword's hilt, rotation and spine settings, and how far along the
    blade the strike is met."""

    hilt: np.ndarray
    rot: np.ndarray
    spine: np.ndarray      # yaw right, pitch forward, lean right, hip drop
    meet: float


def _sword_rotation(blade, edge):
    """Sword rotation (columns X = flat normal, Y = blade, Z) with the edge (-Z) along ``edge``."""
    y = normalized(blade)
    z = -normalized(edge - np.dot(edge, y) * y)
    return np.stack([np.cross(y, z), y, z], axis=-1)


def _guard():
    rot = _sword_rotation(_GUARD_BLADE, np.array([0.0, 0.4, -1.0]))
    return _Block(_COMFORT.copy(), rot, np.zeros(4), 0.0)


def _plan_block(spec, rng):
    """Where the character puts its sword to meet ``spec``: across the strike path on its
    side, the hilt as near to the comfortable hand position as the blade allows."""
    point = block_point(spec.theta, spec.height, _CENTRE, spec.kind) + rng.normal(0, 0.02, 3)
    if spec.kind == "stab":
        blade = normalized(_STAB_BLADE + rng.normal(0, 0.08, 3))
        edge = np.array([0.0, 1.0, 0.0])
        spine = np.array([0.0, -0.03, 0.0, 0.0])
    else:
        u, t = cut_axes(spec.theta)
        blade = normalized(t + np.array([0.0, 0.25, 0.0]) + rng.normal(0, 0.08, 3))
        edge = u
        up, down = max(math.sin(spec.theta), 0.0), max(-math.sin(spec.theta), 0.0)
        c = math.cos(spec.theta)
        spine = np.array([0.35 * c, 0.24 * down - 0.06 * up, -0.08 * c, 0.05 * down])
    meet = float(np.clip(np.dot(point - _COMFORT, blade), 0.15, 0.6))
    return _Block(point - meet * blade, _sword_rotation(blade, edge), spine, meet)


def _schedule(T, fps, rng):
    """Strikes, their blocks and timings until the take ends."""
    plan, t, end = [], 1.0 + rng.uniform(0, 0.5), (T - 1) / fps - 0.3
    while True:
        spec = random_spec(rng, stab_share=STAB_SHARE)
        react = t + rng.uniform(0.15, 0.25)
        contact_row = int(math.ceil((t + spec.windup + CONTACT_FRACTION * spec.duration) * fps))
        t_contact = contact_row / fps
        duration = (t_contact - t - spec.windup) / CONTACT_FRACTION
        spec = replace(spec, duration=duration)
        arrive = t_contact - rng.uniform(0.06, 0.12)
        release = t_contact + rng.uniform(0.12, 0.25)
        back = release + rng.uniform(0.45, 0.7)
        att_end = t_contact + 0.18 + spec.recovery
        if max(back, att_end) > end:
            return plan
        plan.append(dict(spec=spec, start=t, react=react, arrive=arrive, contact=contact_row,
                         release=release, back=back, stop=max(back, att_end),
                         block=_plan_block(spec, rng)))
        t = max(att_end, back - 0.15) + rng.uniform(0.25, 1.1)


def _pose_body(times, char_p, char_r, rng):
    """World pose matrices (N, J, 4, 4) and the hand/sword from planned sword and spine tracks
    (root coordinates)."""
    N = len(times)
    names, parents, rest, lengths = rig()
    offsets = rest_offsets(rest, parents)
    pose = np.zeros((N, len(names), 4, 4))
    pose[:, :, 3, 3] = 1.0

    def ref(b):
        return pose[:, parents[b]] @ offsets[b]

    def place(b, rot):
        pose[:, b, :3, :3] = rot
        pose[:, b, :3, 3] = ref(b)[:, :3, 3]

    def place_basis(b, basis):
        r = ref(b)
        pose[:, b, :3, :3] = r[:, :3, :3] @ basis
        pose[:, b, :3, 3] = r[:, :3, 3]

    hilt = char_p[:, :3] + _noise(rng, times, 3, 0.012)
    yaw, pitch, lean, drop = (char_p[:, 3 + k] for k in range(4))
    yaw = yaw + _noise(rng, times, 1, 0.03)[:, 0]
    pitch = pitch + 0.012 * np.sin(2 * math.pi * rng.uniform(0.2, 0.3) * times)  # breathing
    # hips: sway over the planted feet, a share of the turn, dropping for low blocks
    hips = _HIPS + _noise(rng, times, 3, 0.012) * [1.0, 1.0, 0.3]
    hips[:, 2] -= drop
    pose[:, 0, :3, :3] = _rot(2, -0.3 * yaw) @ rest[0, :3, :3]
    pose[:, 0, :3, 3] = hips
    for b, share in zip(range(1, 5), (0.3, 0.3, 0.2, 0.2)):
        place_basis(b, _rot(1, -0.175 * yaw) @ _rot(0, share * pitch) @ _rot(2, 0.25 * lean))
    # legs: planted feet, knees forward
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        up, leg, foot, toe = (_J[side + n] for n in ("UpLeg", "Leg", "Foot", "ToeBase"))
        head, turn = _FEET[side + "Foot"]
        hip = ref(up)[:, :3, 3]
        knee, _, bend = _two_bone(hip, np.broadcast_to(head, hip.shape), lengths[up], lengths[leg],
                                  np.array([0.15 * sign, -1.0, 0.0]), soft=0.995)
        place(up, orthonormal_frame(bend, knee - hip))
        place(leg, orthonormal_frame(bend, np.asarray(head) - knee))
        place(foot, np.broadcast_to(_rot(2, turn) @ rest[foot, :3, :3], (N, 3, 3)))
        place_basis(toe, np.eye(3))
    # sword arm: the hand holds the sword whose hilt and rotation were planned
    sword_w = _M @ char_r
    hand_rot = sword_w @ GRIP_ROTATION.T
    wrist_goal = _to_world(hilt) - hand_rot @ GRIP
    poles = {"Right": np.array([-0.5, 0.5, -1.0]), "Left": np.array([0.5, 0.4, -1.0])}
    for side, pole in poles.items():
        sh, arm, fore, hand = (_J[side + n] for n in ("Shoulder", "Arm", "ForeArm", "Hand"))
        place_basis(sh, np.eye(3))
        root = ref(arm)[:, :3, 3]
        if side == "Left":
            chest = pose[:, _J["Spine3"]] @ np.linalg.inv(rest[_J["Spine3"]])
            goal = (chest[:, :3, :3] @ np.array([0.20, -0.22, 1.0]) + chest[:, :3, 3]
                    + _noise(rng, times, 3, 0.02))
        else:
            goal = wrist_goal
        elbow, wrist, bend = _two_bone(root, goal, lengths[arm], lengths[fore], pole)
        place(arm, orthonormal_frame(bend, elbow - root))
        if side == "Left":
            place(fore, orthonormal_frame(bend, wrist - elbow))
            place_basis(hand, np.eye(3))
        else:
            place(fore, orthonormal_frame(hand_rot[:, :, 0], wrist - elbow))
            place(hand, hand_rot)
    hand = pose[:, _J["RightHand"]]
    s_hilt = hand[:, :3, 3] + hand[:, :3, :3] @ GRIP
    sword = np.stack([s_hilt, s_hilt + BLADE * sword_w[:, :, 1]], axis=1)
    return pose, sword, sword_w[:, :, 0]


def _pose_head(pose, target, rng):
    """Neck and head turn towards ``target`` (N, 3 world), lagging a little."""
    _, parents, rest, _ = rig()
    offsets = rest_offsets(rest, parents)
    lag = np.concatenate([np.repeat(target[:1], 4, axis=0), target[:-4]])
    kernel = np.ones(7) / 7.0
    lag = np.stack([np.convolve(np.pad(lag[:, k], 3, mode="edge"), kernel, "valid")
                    for k in range(3)], axis=1)
    spine = pose[:, _J["Spine3"]]
    v = _to_root(lag) - _to_root(spine[:, :3, 3])
    # the chest's own facing, so that the neck adds only the rest
    fwd = spine[:, :3, 2] @ _M
    yaw = np.arctan2(v[:, 0], v[:, 1]) - np.arctan2(fwd[:, 0], fwd[:, 1])
    pitch = np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1]))
    yaw = np.clip((yaw + math.pi) % (2 * math.pi) - math.pi, -1.0, 1.0) * 0.8
    nod = np.clip(-pitch, -0.5, 0.5) * 0.6
    for b in (_J["Neck"], _J["Head"]):
        r = pose[:, parents[b]] @ offsets[b]
        pose[:, b, :3, :3] = r[:, :3, :3] @ _rot(1, -0.5 * yaw) @ _rot(0, 0.5 * nod)
        pose[:, b, :3, 3] = r[:, :3, 3]
    b = _J["HeadTop_End"]
    pose[:, b] = pose[:, parents[b]] @ offsets[b]


@cache
def median_swing(minutes=15.0, seed=0, fps=30.0):
    """The median swing time (s) of the strikes ``generate_session(minutes, seed, fps)``
    makes (the bundled model's session by default): random_spec's swings, each stretched so
    that its contact falls on a whole row. The test strikes' speeds are relative to it."""
    T = int(round(minutes * 60.0 * fps))
    plan = _schedule(T, float(fps), np.random.default_rng(seed))
    return float(np.median([p["spec"].duration for p in plan]))


def generate_session(minutes, seed, fps=30.0):
    """The generated sparring session as ``(Take, SessionInfo)``, deterministic from ``seed``.

    ``minutes`` of motion at ``fps``: strikes from all around the frontal circle (and stabs)
    with idle gaps, each blocked by the character's sword before the attacker's tip reaches
    its body."""
    fps = float(fps)
    if not (minutes > 0 and fps > 0):
        raise SwordBlockError("a session needs a positive length in minutes and a positive fps")
    T = int(round(minutes * 60.0 * fps))
    if T < MIN_FRAMES:
        raise SwordBlockError(
            f"{minutes:g} minutes at {fps:g} fps is fewer than {MIN_FRAMES} frames")
    rng = np.random.default_rng(seed)
    times = np.arange(T) / fps
    plan = _schedule(T, fps, rng)
    guard = _guard()

    def vec(block):
        return np.concatenate([block.hilt, block.spine])

    segs = [Segment(0.0, 1e-3, vec(guard), vec(guard), guard.rot, guard.rot)]
    for p in plan:
        b = p["block"]
        segs.append(Segment(p["react"], p["arrive"] - p["react"], vec(guard), vec(b),
                            guard.rot, b.rot))
        segs.append(Segment(p["release"], p["back"] - p["release"], vec(b), vec(guard),
                            b.rot, guard.rot))
    char_p, char_r = evaluate(segs, times)
    pose, sword, normal = _pose_body(times, char_p, char_r, rng)

    # the attacker: each swing is fitted to cross the character's actual blade at contact
    att, through = [], []
    events = []
    for p in plan:
        row = p["contact"]
        h, tip = _to_root(sword[row])
        point = h + p["block"].meet * normalized(tip - h)
        s, _ = strike_segments(p["spec"], p["start"], _CENTRE, point=point)
        att.extend(s)
        through.extend(strike_segments(p["spec"], p["start"], _CENTRE, point=point,
                                       through=True)[0])
        spec = p["spec"]
        events.append(StrikeEvent(
            start_row=int(math.floor(p["start"] * fps)), contact_row=row,
            stop_row=min(int(math.ceil(p["stop"] * fps)) + 1, T), theta=float(spec.theta),
            kind=spec.kind, duration=float(spec.duration), height=float(spec.height)))
    def world_sword(segments):
        if segments:
            hilt, rot = evaluate(segments, times)
        else:
            hilt, rot = (np.broadcast_to(x, (T,) + x.shape) for x in idle_pose(_CENTRE))
        hilt, rot = _to_world(hilt), _M @ rot
        return np.stack([hilt, hilt + BLADE * rot[:, :, 1]], axis=1), rot

    attacker, a_rot = world_sword(att)
    _pose_head(pose, attacker[:, 1], rng)

    names, parents, rest, lengths = rig()
    take = Take(
        name=f"session_{seed}", fps=fps, joint_names=names, parents=parents, rest=rest,
        lengths=lengths, roles=role_indices(), joints=pose,
        armature=np.broadcast_to(np.eye(4), (T, 4, 4)).copy(), sword=sword,
        sword_normal=normal, attacker=attacker, frames=np.arange(1, T + 1, dtype=np.float64),
        source={"generator": "swordblock session", "seed": int(seed), "minutes": float(minutes),
                "synthetic": True, "strikes": [strike_record(e) for e in events]})
    return take.validate(), SessionInfo(int(seed), float(minutes), fps, events, a_rot,
                                        world_sword(through)[0])


def strike_record(event):
    """A StrikeEvent as a take's strike record (``metrics.recorded_strikes``: scene frames,
    frame = row + 1, from the wind-up to the end of the recovery, direction and kind), so
    that a session is judged on the strikes it made, not on what its attacker's motion
    looks like."""
    return {"start": float(event.start_row + 1), "stop": float(event.stop_row),
            "theta": float(event.theta), "stab": event.kind == "stab"}
