"""The runtime controller: steps the character one model frame at a time from the attacker
sword, autoregressively, with no Blender.

State, in the root frame fixed when the drive started (the character does not step): the
feature joints' matrices at t, their heads at t-1, the character sword (hilt, tip, blade
frame) and the last 7 tips of both swords. ``step`` moves the attacker sword into that
frame, builds the input (``features.step_input``), predicts t+1 (in the same frame), and
rebuilds a rigid pose from it (the PoseResult gives it in world space too):

- every joint's rotation from its predicted X/Y axes (``skeleton.orthonormal_frame``);
- feature roots take the predicted position; every other joint sits at its fixed offset in
  its parent's frame (position = parent matrix @ offset, offsets read from the starting
  pose, so bone lengths never change and the pose writer reproduces it exactly);
- the character sword's hilt is put back in the sword hand's grip point; its direction and
  normal come from the prediction (or, for a sword rigidly parented to the hand, from the
  hand).

Speeds come from the training data (``speed_limits``, stored in the model file): a step
that moves a joint or the sword tip farther in one frame than the data does, times a margin,
is slowed down to that limit (the prediction moved back towards the current pose:
``Controller.slowed_count``), so the sword never whips. A step whose input or output is
non-finite, whose features lie far outside the training range, or that moves a joint
farther than the body's height in one frame (``EXPLODED``) is refused: the last good pose
is held and the result says why (``held``, ``message``; ``Controller.held_count``). Models without data speeds
take a rule of body heights per second for the joints and no sword tip limit.

The predictor is any object with ``.layout`` (features.Layout) and
``.predict(X (N, Din) float32, direction (N,) float32, thrust (N,) float32) -> (N, Dout)``:
the model file (core/model/file.Model) at run time, the numpy network while training.
"""

import math

import numpy as np

from ..errors import SwordBlockError
from ..motion import features
from ..motion.skeleton import chains, normalized, orthonormal_frame
from .contact import Contact

TIP_FRAMES = features.HISTORY[-1] + 1   # frames of sword tips kept: t .. t-6
MAX_HEIGHTS_PER_S = 12.0  # without data limits: joints slowed to this (body heights per second)
EXPLODED = 1.0            # a joint moving farther than this many body heights in one frame:
                          # the prediction explodes (held; slower moves are only slowed)
SPEED_MARGIN = 1.5        # a joint may move this many times its fastest move in the data ...
SPEED_SLACK = 0.02        # ... plus this (metres per frame)
TIP_MARGIN = 1.1          # the sword tip: this many times its fastest move in the data
# Off by default: the stds are averaged inside each feature group, so one joint's fast but
# legitimate move lies tens of them out, and refusing it would freeze the character.
MAX_FEATURE_Z = None


class PoseResult:
    """One controller step: the character at the new frame.

    ``joints`` (J, 4, 4) world matrices of the feature joints; ``sword`` (2, 3) hilt and tip;
    ``sword_normal`` (3,) unit flat normal; ``held``: the prediction was refused and the
    previous pose kept, ``message`` says why ('' otherwise); ``frame``: steps taken so far.
    The pose is kept in the frame ``root`` (4, 4), as ``local`` (J, 4, 4) (joints = root @
    local), ``sword_local`` (2, 3) and ``sword_frame`` (3, 3), the blade's frame (columns:
    the flat normal, the blade, their cross product); the world values are computed when
    read (``world_joints`` and ``world_swords`` compute many at once), or given as
    ``world`` (joints, sword, sword_normal) where they are known exactly (a start pose).
    The arrays are the controller's (a held result shares them with the one before): read
    them, do not write."""

    __slots__ = ("root", "local", "sword_local", "sword_frame", "held", "message", "frame",
                 "_world")

    def __init__(self, root, local, sword_local, sword_frame, held=False, message="", frame=0,
                 world=None):
        self.root, self.local = root, local
        self.sword_local, self.sword_frame = sword_local, sword_frame
        self.held, self.message, self.frame = held, message, frame
        self._world = world

    @property
    def joints(self):
        return world_joints([self])[0]

    @property
    def sword(self):
        return world_swords([self])[0][0]

    @property
    def sword_normal(self):
        return world_swords([self])[1][0]


def world_joints(results):
    """World matrices (N, J, 4, 4) of the feature joints of PoseResults (at least one), in
    one product (a result given its world pose keeps it)."""
    out = np.array([r.root for r in results])[:, None] @ np.array([r.local for r in results])
    for i, r in enumerate(results):
        if r._world is not None:
            out[i] = r._world[0]
    return out


def world_swords(results):
    """World hilt and tip (N, 2, 3) and unit flat normal (N, 3) of the character sword of
    PoseResults (at least one), in one product each (a result given its world pose keeps
    it)."""
    root = np.array([r.root for r in results])
    R = root[:, :3, :3]
    sword = np.array([r.sword_local for r in results]) @ np.swapaxes(R, 1, 2) \
        + root[:, None, :3, 3]
    normal = (R @ np.array([r.sword_frame[:, :1] for r in results]))[:, :, 0]
    for i, r in enumerate(results):
        if r._world is not None:
            sword[i], normal[i] = r._world[1:]
    return sword, normal


def _columns_read(layout, root_of):
    """Where a step reads the prediction, as output columns: the X and Y axes of the joints
    and of the blade (X its normal) (J + 1, 2, 3), and each joint's root's position (J, 3)
    (``root_of``: each joint's root, from ``skeleton.chains``)."""
    out = {name: np.arange(a, b) for name, a, b in layout.outputs}
    J = layout.num_joints
    axes = np.concatenate([out["joint_rot"], out["sword_normal"], out["sword_dir"]])
    return axes.reshape(J + 1, 2, 3), out["joint_pos"].reshape(J, 3)[root_of]


def speed_limits(takes):
    """How far the joints and the sword tip of recorded ``takes`` (of one rig, at one fps)
    move in one frame, in metres per frame: {"unit": "m/frame", "fps", "joint_p50_m",
    "joint_p99_m", "joint_max_m" (J,) per joint, "sword_tip_p99_m", "sword_tip_max_m"}
    (the controller's safety limits and the evaluation's whip threshold)."""
    joints = [np.linalg.norm(np.diff(t.joints[:, :, :3, 3], axis=0), axis=-1) for t in takes]
    tips = [np.linalg.norm(np.diff(t.sword[:, 1], axis=0), axis=-1) for t in takes]
    joints, tips = np.concatenate(joints), np.concatenate(tips)

    def per_joint(q):
        return [round(float(v), 5) for v in np.percentile(joints, q, axis=0)]
    return {"unit": "m/frame", "fps": float(takes[0].fps), "joint_p50_m": per_joint(50),
            "joint_p99_m": per_joint(99), "joint_max_m": per_joint(100),
            "sword_tip_p99_m": float(np.percentile(tips, 99)),
            "sword_tip_max_m": float(tips.max())}


def model_speeds(model):
    """The ``speed_limits`` a model file was trained with (its training metadata), or None
    (older files, the trainer's own network)."""
    meta = getattr(model, "meta", None) or {}
    return (meta.get("training") or {}).get("speeds")


def _history(tips, fallback, what):
    if tips is None:
        return np.repeat(np.asarray(fallback, dtype=np.float64)[None], TIP_FRAMES, axis=0)
    tips = np.array(tips, dtype=np.float64)
    if tips.shape != (TIP_FRAMES, 3):
        raise ValueError(f"{what} history must be ({TIP_FRAMES}, 3) tips t-6..t, not {tips.shape}")
    return tips


class Controller:
    """Drives the feature joints from the attacker sword, one model frame per ``step``.

    Args:
        model: the predictor (``.layout``, ``.predict``).
        joints: (J, 4, 4) world matrices of the feature joints at the start (frame t).
        root_frame: (4, 4) world matrix of the root frame, kept for the whole drive.
        sword: (2, 3) the character sword's hilt and tip at t (its grip in the hand and its
            length are taken from here).
        sword_normal: (3,) its flat normal at t.
        prev_joints: (J, 4, 4) at t-1 (default: ``joints``, the character at rest).
        sword_history, attacker_history: (7, 3) tips at t-6..t (default: the current tip
            repeated; the attacker's last entry is replaced by each ``step``'s tip).
        attacker: (2, 3) attacker hilt and tip at t, for the default attacker history.
        rigid_sword: the sword is parented to the hand and turns with it (its direction is
            not taken from the prediction).
        speeds: ``speed_limits`` of the training data (default: the model's, from its
            training metadata); each joint's limit is ``SPEED_MARGIN`` times its fastest
            move plus ``SPEED_SLACK`` m/frame.
        max_heights_per_s: the joints' limit without ``speeds``, in body heights per
            second.
        max_feature_z: refuse inputs this many training standard deviations from the mean
            (when the model has ``x_mean``/``x_std``); None (the default) checks only that
            they are finite.
    """

    def __init__(self, model, joints, root_frame, sword, sword_normal, *, prev_joints=None,
                 sword_history=None, attacker_history=None, attacker=None, rigid_sword=False,
                 speeds=None, max_heights_per_s=MAX_HEIGHTS_PER_S,
                 max_feature_z=MAX_FEATURE_Z):
        self.model = model
        self.layout = layout = model.layout
        J = layout.num_joints
        joints = np.array(joints, dtype=np.float64)
        if joints.shape != (J, 4, 4):
            raise SwordBlockError(
                f"the model has {J} joints, the character pose has {joints.shape[0]}")
        self.root = np.array(root_frame, dtype=np.float64)
        self.parents = np.array(layout.parents, dtype=int)
        self.hand = layout.roles["hand"]
        self.centre = layout.roles["centre"]
        self.rigid_sword = bool(rigid_sword)
        self.max_feature_z = max_feature_z
        self._x_mean = getattr(model, "x_mean", None)
        self._x_std = getattr(model, "x_std", None)

        # rigid structure, from the starting pose
        self.scale = np.linalg.norm(joints[:, :3, :3], axis=-2)         # (J, 3) column norms
        self.offsets = np.zeros((J, 4))
        for j, p in enumerate(self.parents):
            if p >= 0:
                self.offsets[j] = np.linalg.solve(joints[p], np.append(joints[j, :3, 3], 1.0))
        self._root_of, self._ancestry = chains(self.parents)
        heads = joints[:, :3, 3]
        self.height = max(float(np.ptp(heads, axis=0).max()), 1e-6)
        speeds = model_speeds(model) if speeds is None else speeds
        if speeds and len(speeds.get("joint_max_m", ())) == J \
                and float(speeds.get("fps", 0)) == float(layout.fps):
            self.max_step = SPEED_MARGIN * np.asarray(speeds["joint_max_m"], np.float64) \
                + SPEED_SLACK
        else:
            self.max_step = np.full(J, max_heights_per_s * self.height / layout.fps)
        self._max_step_sq = self.max_step ** 2
        self.max_jump = EXPLODED * self.height          # metres in one frame: held beyond
        self.max_tip_step = TIP_MARGIN * float(speeds["sword_tip_max_m"]) if speeds \
            and float(speeds.get("fps", 0)) == float(layout.fps) else math.inf

        sword = np.array(sword, dtype=np.float64)
        hand_inv = np.linalg.inv(joints[self.hand])
        self.sword_length = float(np.linalg.norm(sword[1] - sword[0]))
        self.grip = hand_inv @ np.append(sword[0], 1.0)                 # hilt in the hand
        blade0 = orthonormal_frame(sword_normal, sword[1] - sword[0])  # X normal, Y blade
        self.grip_dir = hand_inv[:3, :3] @ blade0[:, 1]                  # for a rigid sword
        self.grip_normal = hand_inv[:3, :3] @ blade0[:, 0]

        self.frame = 0
        self.held_count = 0
        self.slowed_count = 0
        # the state, in the root frame
        R, o = self.root[:3, :3], self.root[:3, 3]
        self._local = np.zeros((J, 4, 4))
        self._local[:, 3, 3] = 1.0
        self._local[:, :3, :3] = R.T @ joints[:, :3, :3]
        self._local[:, :3, 3] = (heads - o) @ R
        self._heads = self._local[:, :3, 3]         # as after every step: a view of the pose
        prev = heads if prev_joints is None else np.array(prev_joints, np.float64)[:, :3, 3]
        self._prev = (prev - o) @ R
        self._axes = normalized(np.swapaxes(joints[:, :3, :2], 1, 2) @ R)  # (J, 2, 3) X, Y
        self._sword = (sword - o) @ R
        normal = normalized(np.array(sword_normal, dtype=np.float64))
        self._sword_frame = orthonormal_frame(normal @ R, self._sword[1] - self._sword[0])
        self._start = (joints, sword, normal)
        att_tip = sword[1] if attacker is None else np.asarray(attacker, dtype=np.float64)[1]
        tips = np.stack([_history(sword_history, sword[1], "sword"),
                         _history(attacker_history, att_tip, "attacker")], axis=1)
        self._tips = (tips - o) @ R                  # (7, 2, 3): t-6 .. t, sword and attacker
        self._precompute()

    def _precompute(self):
        """What every step reuses: the root frame's parts, output indices, constants."""
        layout, J = self.layout, len(self.parents)
        self._R = np.ascontiguousarray(self.root[:3, :3])
        self._o = self.root[:3, 3].copy()
        self._pick = TIP_FRAMES - 1 - np.array(features.HISTORY)      # rows t, t-3, t-6
        # the prediction's X and Y axes (J + 1, 2, 3), each joint's root's position (J, 3)
        self._axes_index, self._root_head = _columns_read(layout, self._root_of)
        self._parent_index = np.maximum(self.parents, 0)
        self._offsets3 = np.ascontiguousarray(self.offsets[:, :3, None])
        self._scale3 = self.scale[:, None, :]
        self._grip3 = self.grip[:3].copy()
        # a rigid sword's frame in the hand's predicted frame (a rotation): the grip's axes
        # with the hand's scale, made orthonormal once (turning both axes by the hand's
        # rotation turns their orthonormal frame the same way)
        hand_scale = self.scale[self.hand]
        self._grip_frame = orthonormal_frame(hand_scale * self.grip_normal,
                                             hand_scale * self.grip_dir)
        self._tip_scale = np.array([[0.0], [self.sword_length]])     # hilt, tip on the blade
        self._blank = np.zeros((J, 4, 4))           # each new pose starts as a copy
        self._blank[:, 3, 3] = 1.0

    @classmethod
    def from_take(cls, model, take, row, **kwargs):
        """A controller that starts at row ``row`` (>= 6) of ``take``, with its recorded
        history, root frame and sword grip (for replaying held-out takes)."""
        if not features.HISTORY[-1] <= row < take.num_frames:
            raise SwordBlockError(f"take '{take.name}' has no row {row} with 6 rows of history")
        root = features.root_frames(take.slice(row, row + 1))[0]
        hist = slice(row - TIP_FRAMES + 1, row + 1)
        return cls(model, take.joints[row], root, take.sword[row], take.sword_normal[row],
                   prev_joints=take.joints[row - 1], sword_history=take.sword[hist, 1],
                   attacker_history=take.attacker[hist, 1], **kwargs)

    # ------------------------------------------------------------------ stepping

    def _check_input(self, x):
        if not math.isfinite(x.sum(dtype=np.float64)):   # (no float32 value overflows it)
            return "the input features are not finite"
        if self.max_feature_z is not None and self._x_mean is not None:
            z = np.abs(x - self._x_mean) / np.maximum(self._x_std, 1e-12)
            worst = int(np.argmax(z))
            if z[worst] > self.max_feature_z:
                name = next(g for g, a, b in self.layout.inputs if a <= worst < b)
                return (f"input '{name}' is {z[worst]:.0f} standard deviations outside the "
                        "training data (is the attacker sword far away?)")
        return ""

    def _pose(self, y):
        """The rigid pose of a raw prediction float64, in the root
        frame: the joints' matrices (J, 4, 4), the frames of the joints' and the blade's
        predicted axes (J + 1, 3, 3), the sword's hilt and tip (2, 3) and its frame (3, 3):
        the predicted blade's, or for a rigid sword the hand's grip turned with the hand (its
        normal made perpendicular to the blade)."""
        # one orthonormalisation for the joints and the predicted blade frame (X normal, Y blade)
        axes = y.take(self._axes_index)
        frames = orthonormal_frame(axes[:, 0], axes[:, 1])
        local = self._blank.copy()                  # rotations and heads computed into it
        rot, heads = local[:, :3, :3], local[:, :3, 3]
        np.multiply(frames[:-1], self._scale3, out=rot)
        turned = (rot.take(self._parent_index, 0) @ self._offsets3)[:, :, 0]
        np.add(y.take(self._root_head), self._ancestry @ turned, out=heads)
        hand = rot[self.hand]
        hilt = hand @ self._grip3 + heads[self.hand]      # the grip point, in the hand
        if self.rigid_sword:                    # the blade's frame turns with the hand
            sword_frame = frames[self.hand] @ self._grip_frame
        else:
            sword_frame = frames[-1]
        return local, frames, hilt + self._tip_scale * sword_frame[:, 1], sword_frame

    def _speed(self, heads, tip):
        """How far a new pose moves past the speed limits: ``(ratio, jump)``, the largest
        move of a joint head or the sword tip over its limit (over 1 breaks a limit) and
        the farthest any joint moved (metres); infinite when the pose is not finite."""
        step = np.add.reduce((heads - self._heads) ** 2, axis=1)
        ratio = math.sqrt(float((step / self._max_step_sq).max()))
        jump = math.sqrt(float(step.max()))
        tip = tip - self._sword[1]
        tip_move = math.sqrt(float(tip @ tip))
        if not math.isfinite(ratio + tip_move + jump):
            return math.inf, math.inf
        return max(ratio, tip_move / self.max_tip_step), jump

    def _towards(self, y, a):
        """The raw prediction ``y`` moved back towards the current pose: the read axes and
        root positions a share ``a`` of the way from the current ones (a slower step)."""
        y = y.copy()
        axes = np.concatenate([self._axes, self._sword_frame[:, :2].T[None]])
        y[self._axes_index] = axes + a * (y[self._axes_index] - axes)
        roots = self._heads[self._root_of]
        y[self._root_head] = roots + a * (y[self._root_head] - roots)
        return y

    def step(self, attacker_hilt, attacker_tip):
        """Advance one model frame. ``attacker_hilt``/``attacker_tip`` (3,) world: the
        attacker sword at the current frame t. Returns the PoseResult of frame t+1."""
        x, theta, thrust, message = self.prepare(attacker_hilt, attacker_tip)
        y = None
        if not message:
            y = self.model.predict(x[None], np.array([theta], dtype=np.float32),
                                   np.array([thrust], dtype=np.float32))[0]
        return self.finish(y, message)

    def prepare(self, attacker_hilt, attacker_tip):
        """The first half of ``step``: ``(input x, direction, thrust, message)``, the message
        non-empty when the input is refused (then ``finish`` without a prediction).
        ``step_together`` predicts many controllers' inputs in one batch."""
        attacker = (np.array((attacker_hilt, attacker_tip), dtype=np.float64) - self._o) @ self._R
        tips = self._tips
        tips[-1, 1] = attacker[1]
        history = tips.take(self._pick, 0)                  # (3, 2, 3): t, t-3, t-6
        heads = self._heads
        x, theta, thrust = features.step_input(self.layout, heads, self._prev, self._axes,
                                               history[:, 0], history[:, 1], self._sword,
                                               attacker, heads[self.centre])
        return x, theta, thrust, self._check_input(x)

    def finish(self, y, message=""):
        """The second half of ``step``: the new pose from the raw prediction ``y``, checked,
        or the last good pose held when ``message`` says why."""
        if not message:
            y = np.asarray(y, dtype=np.float64)
            if not math.isfinite(y.sum()):             # (no float32 value overflows it)
                message = "the model predicted NaN or infinite values"
        if not message:
            local, frames, sword, sword_frame = self._pose(y)
            ratio, jump = self._speed(local[:, :3, 3], sword[1])
            if not math.isfinite(ratio):
                message = "the predicted pose is not finite"
            elif jump > self.max_jump:
                message = (f"a joint moved {jump:.2f} m in one frame (a joint moving over "
                           f"{self.max_jump:.2f} m/frame is exploding; the data's limits "
                           f"are {self.max_step.min():.2f}-{self.max_step.max():.2f} m/frame)")
            elif ratio > 1.0:
                # a fast but sane move: slowed down to the data's speed
                self.slowed_count += 1
                for _ in range(4):
                    y = self._towards(y, 1.0 / ratio)
                    local, frames, sword, sword_frame = self._pose(y)
                    ratio = self._speed(local[:, :3, 3], sword[1])[0]
                    if ratio <= 1.0 + 1e-3:
                        break
            heads = local[:, :3, 3]
        held = bool(message)
        if held:
            self.held_count += 1
            self._prev = self._heads                # the held pose stands still
        else:
            self._prev, self._heads, self._local = self._heads, heads, local
            self._axes = frames[:-1, :, :2].swapaxes(1, 2)
            self._sword, self._sword_frame = sword, sword_frame
            self._start = None                      # (the given start pose is left behind)
        tips = self._tips
        tips[:-1] = tips[1:]                        # (the attacker's tip at t stays last)
        tips[-1, 0] = self._sword[1]
        self.frame += 1
        return self.current(held, message and f"frame {self.frame}: {message}; holding the "
                            "last good pose")

    def current(self, held=False, message=""):
        """The current pose as a PoseResult (until a step's prediction is taken: the start
        pose, exactly as given)."""
        return PoseResult(self.root, self._local, self._sword, self._sword_frame, held,
                          message, self.frame, self._start)

    def run(self, attacker, *, contact=False):
        """Step through attacker segments (N, 2, 3) (frames t..t+N-1); returns a dict of
        stacked results: joints (N, J, 4, 4), sword (N, 2, 3), sword_normal (N, 3), held (N,)
        bool, messages (list of the non-empty messages), attacker (N, 2, 3) the segments
        stepped with and contacts (frames where a contact began). ``contact``: the keyed
        segments meet the character's blade with core/runtime/contact's response."""
        attacker = np.asarray(attacker, dtype=np.float64)
        out = []
        if contact:
            response = Contact(attacker, self.layout.fps, self.current().joints[self.centre, :3, 3])
            prev = now = self.current().sword
            for k in range(len(attacker)):
                seg = response.at(k, prev, now)
                out.append(self.step(seg[0], seg[1]))
                prev, now = now, out[-1].sword
            used, contacts = np.array(response.path).reshape(-1, 2, 3), response.contacts
        else:
            out = [self.step(a[0], a[1]) for a in attacker]
            used, contacts = attacker, []
        if out:
            joints, (sword, normal) = world_joints(out), world_swords(out)
        else:
            joints, sword, normal = (np.empty((0, len(self.parents), 4, 4)),
                                     np.empty((0, 2, 3)), np.empty((0, 3)))
        return {"joints": joints, "sword": sword, "sword_normal": normal,
                "held": np.array([r.held for r in out], dtype=bool),
                "messages": [r.message for r in out if r.message],
                "attacker": used, "contacts": contacts}


def step_together(model, controllers, attackers):
    """One ``step`` of each controller with one batched ``model.predict`` of all their
    inputs (the trainer's self-rollouts): ``attackers`` [(hilt, tip)] per controller.
    Returns [(PoseResult, input x or None when refused, direction, thrust)]."""
    prepared = [c.prepare(h, t) for c, (h, t) in zip(controllers, attackers)]
    ok = [i for i, p in enumerate(prepared) if not p[3]]
    y = {}
    if ok:
        X = np.array([prepared[i][0] for i in ok], np.float32)
        d = np.array([prepared[i][1] for i in ok], np.float32)
        s = np.array([prepared[i][2] for i in ok], np.float32)
        y = dict(zip(ok, model.predict(X, d, s)))
    return [(c.finish(y.get(i), message), None if message else x, theta, thrust)
            for i, (c, (x, theta, thrust, message)) in enumerate(zip(controllers, prepared))]
