"""Read a scene into a core Take: world matrices of the feature joints and both swords per
sampled frame.

Two ways give the same numbers (to 1e-5, tested):

- the fast path evaluates the F-curves in numpy (keys read once with ``foreach_get``) and runs
  ``core.skeleton.forward_kinematics`` for all frames at once. It applies when nothing but the
  active actions moves the armature and the swords: no constraints, drivers, NLA strips,
  delta transforms, non-default bone inherit flags or unusual parent types;
- otherwise ``scene.frame_set`` per sampled frame (with a subframe where the model rate does
  not divide the scene rate) and one ``pose.bones.foreach_get("matrix")`` per frame.

The scene's current frame is left as it was.
"""

import math
from dataclasses import dataclass

import bpy
import numpy as np

from ...core import console
from ...core.errors import SwordBlockError
from ...core.motion.skeleton import (
    forward_kinematics,
    normalized,
    quaternion_multiply,
    quaternion_to_matrix,
)
from ...core.motion.take import MIN_FRAMES, Take
from .animation import TRANSFORM_CHANNELS, assigned_channelbag

CLASSES = ()

_SNAP = 1e-3     # a frame step within 0.1 % of a whole number is taken as that number
_KEY_EPS = 1e-4  # Blender's F-curve evaluation takes a key's own value this close to it
_BEZIER_STEPS = 52


class _NeedFrameSet(Exception):
    """Something the numpy path does not model: use frame_set instead."""


# ---------------------------------------------------------------- sampling


def sample_frames(scene, fps, frame_start=None, frame_end=None):
    """The scene frames (float64, maybe fractional) sampled at ``fps`` over the frame range.

    The step is the scene rate over ``fps``; a step within 0.1 % of a whole number (a 60 fps
    BVH whose frame time is 0.016667 s) is snapped to it, so that samples land on keys.
    """
    start = scene.frame_start if frame_start is None else frame_start
    end = scene.frame_end if frame_end is None else frame_end
    if fps is None or fps <= 0:
        raise SwordBlockError(f"the model frame rate must be positive, not {fps}")
    source = scene.render.fps / scene.render.fps_base
    step = source / fps
    if abs(step - round(step)) < _SNAP * step:
        step = float(round(step))
    count = int(math.floor((end - start) / step + 1e-9)) + 1 if end >= start else 0
    return start + step * np.arange(max(count, 0), dtype=np.float64)


# ---------------------------------------------------------------- F-curves in numpy


def _channelbag(id_data):
    """The F-curves that drive ``id_data`` from its active action (None if it has none)."""
    return assigned_channelbag(id_data)


def _check_animation(obj):
    """Raise _NeedFrameSet where more than the active action moves ``obj``."""
    if obj.constraints:
        raise _NeedFrameSet(f"{obj.name} has constraints")
    for id_data in (obj, obj.data):
        anim = getattr(id_data, "animation_data", None)
        if anim is None:
            continue
        if anim.drivers:
            raise _NeedFrameSet(f"{id_data.name} has drivers")
        if any(not t.mute and t.strips for t in anim.nla_tracks) or anim.use_tweak_mode:
            raise _NeedFrameSet(f"{id_data.name} has NLA strips")
        if anim.action is not None and id_data is obj:
            if (anim.action_influence != 1.0 or anim.action_blend_type != 'REPLACE'
                    or anim.action.use_frame_range):
                raise _NeedFrameSet(f"{obj.name}'s action is blended or ranged")
        elif anim.action is not None:
            raise _NeedFrameSet(f"{id_data.name} (object data) is animated")


def _evaluate_fcurves(fcurves, frames):
    """(C, S) values of F-curves at the frames, as Blender evaluates them.

    Constant, linear and Bezier keys with constant extrapolation are evaluated in numpy, all
    curves at once; other curves (modifiers, easing modes, linear extrapolation) go through
    ``FCurve.evaluate``. Interpolation modes and handles are read only for curves with a
    sample between two keys (reading keys is the slow part).
    """
    frames = np.asarray(frames, dtype=np.float64)
    out = np.empty((len(fcurves), len(frames)))
    lo, hi = frames.min(), frames.max()
    fast, cos = [], []
    for c, fc in enumerate(fcurves):
        n = len(fc.keyframe_points)
        co = np.empty(2 * n, dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        co = co.reshape(n, 2).astype(np.float64)
        if n and not fc.modifiers and (fc.extrapolation == 'CONSTANT'
                                       or co[0, 0] <= lo <= hi <= co[-1, 0]):
            fast.append(c)
            cos.append(co)
        else:
            out[c] = [fc.evaluate(f) for f in frames]
    if not fast:
        return out
    keys = _Keys(frames, cos)
    interp = np.zeros(len(keys.x), dtype=np.int32)
    left, right = keys.co.copy(), keys.co.copy()
    between = keys.between.any(axis=1)
    for k in np.flatnonzero(between):
        fc, span = fcurves[fast[k]], slice(keys.first[k], keys.last[k] + 1)
        n = len(cos[k])
        ip = np.empty(n, dtype=np.int32)
        fc.keyframe_points.foreach_get("interpolation", ip)
        interp[span] = ip
        if np.any(ip[:-1] > 2):                     # easing modes: Blender evaluates these
            interp[span] = 0
            out[fast[k]] = [fc.evaluate(f) for f in frames]
            keys.between[k] = False
        elif np.any(ip[:-1] == 2):
            for name, dest in (("handle_left", left), ("handle_right", right)):
                buf = np.empty(2 * n, dtype=np.float32)
                fc.keyframe_points.foreach_get(name, buf)
                dest[span] = buf.reshape(n, 2)
    simple = [k for k in range(len(fast)) if not (between[k] and not keys.between[k].any())]
    values = keys.values(interp, left, right)
    out[[fast[k] for k in simple]] = values[simple]
    return out


class _Keys:
    """C key lists (``cos``: (n_c, 2) frame/value) located against S sample frames at once:
    for each curve and sample, the key at or before it (``i``) and the one after (``j``)."""

    def __init__(self, frames, cos):
        counts = np.array([len(co) for co in cos])
        self.first = np.concatenate([[0], np.cumsum(counts)[:-1]])
        self.last = self.first + counts - 1
        self.co = np.concatenate(cos)
        span = self.co[:, 0].max() - self.co[:, 0].min() + np.ptp(frames) + 10.0
        self.shift = np.repeat(np.arange(len(cos)) * span, counts)
        self.x = self.co[:, 0] + self.shift         # one sorted axis for all curves
        self.query = frames[None, :] + (np.arange(len(cos)) * span)[:, None]
        i = np.searchsorted(self.x, self.query, side='right') - 1
        self.i = np.clip(i, self.first[:, None], self.last[:, None])
        self.j = np.minimum(self.i + 1, self.last[:, None])
        self.between = ((self.query > self.x[self.i] + _KEY_EPS)
                        & (self.query < self.x[self.j] - _KEY_EPS) & (self.j > self.i))

    def values(self, interp, left, right):
        """(C, S) values for per-key interpolation codes (0 constant, 1 linear, 2 Bezier)
        and handles."""
        i, j, query = self.i, self.j, self.query
        x0, x1 = self.x[i], self.x[j]
        y0, y1 = self.co[i, 1], self.co[j, 1]
        value = y0.copy()                           # before the first key, on a key, constant
        on_next = np.abs(query - x1) < _KEY_EPS
        value[on_next] = y1[on_next]
        linear = self.between & (interp[i] == 1)
        t = (query[linear] - x0[linear]) / (x1[linear] - x0[linear])
        value[linear] = y0[linear] + t * (y1[linear] - y0[linear])
        bez = self.between & (interp[i] == 2)
        if np.any(bez):
            ib, jb = i[bez], j[bez]
            value[bez] = _bezier(query[bez] - self.shift[ib], self.co[ib], right[ib],
                                 left[jb], self.co[jb])
        return value


def _bezier(x, v1, v2, v3, v4):
    """Blender's Bezier segment value at time x (v1 key, v2 its right handle, v3 the next
    key's left handle, v4 the next key), handles corrected as BKE_fcurve_correct_bezpart."""
    v2, v3 = v2.copy(), v3.copy()
    h1, h2 = v1 - v2, v4 - v3
    length = v4[:, 0] - v1[:, 0]
    len12 = np.abs(h1[:, 0]) + np.abs(h2[:, 0])
    over = len12 > length
    fac = np.where(over, length / np.where(len12 > 0, len12, 1.0), 1.0)[:, None]
    v2 = np.where(over[:, None], v1 - fac * h1, v2)
    v3 = np.where(over[:, None], v4 - fac * h2, v3)

    def cubic(p0, p1, p2, p3, t):
        s = 1.0 - t
        return s * s * s * p0 + 3 * s * s * t * p1 + 3 * s * t * t * p2 + t * t * t * p3

    lo, hi = np.zeros_like(x), np.ones_like(x)
    for _ in range(_BEZIER_STEPS):                  # x(t) rises monotonically on [0, 1]
        mid = 0.5 * (lo + hi)
        below = cubic(v1[:, 0], v2[:, 0], v3[:, 0], v4[:, 0], mid) < x
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    return cubic(v1[:, 1], v2[:, 1], v3[:, 1], v4[:, 1], 0.5 * (lo + hi))


def _parse_path(path):
    """'pose.bones["B"].location' -> ('B', 'location'); 'location' -> (None, 'location')."""
    if path.startswith('pose.bones["'):
        end = path.find('"]', 12)
        while end > 0 and path[end - 1] == "\\":
            end = path.find('"]', end + 1)
        if end < 0 or not path.startswith('"].', end):
            return "", path
        return bpy.utils.unescape_identifier(path[12:end]), path[end + 3:]
    return None, path


def _rotation(mode, quat, euler, axis_angle):
    """(..., N, 3, 3) rotation matrices from channel arrays (..., N, k), each of the N
    elements in its own rotation mode (``mode``: a list of N Blender mode names)."""
    q = np.array(quat, dtype=np.float64)
    modes = np.asarray(mode)
    for m in set(mode):
        if m == 'QUATERNION':
            continue
        sel = modes == m
        if m == 'AXIS_ANGLE':
            aa = axis_angle[..., sel, :]
            norm = np.linalg.norm(aa[..., 1:], axis=-1, keepdims=True)
            ok = norm > 1e-12
            half = 0.5 * aa[..., :1] * ok
            axis = np.where(ok, aa[..., 1:] / np.where(ok, norm, 1.0), 0.0)
            q[..., sel, :] = np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)
        else:                                       # 'XYZ': X first, so q = qz * qy * qx
            e = euler[..., sel, :]
            out = None
            for axis in m:
                k = "XYZ".index(axis)
                half = 0.5 * e[..., k]
                step = np.zeros(half.shape + (4,))
                step[..., 0], step[..., 1 + k] = np.cos(half), np.sin(half)
                out = step if out is None else quaternion_multiply(step, out)
            q[..., sel, :] = out
    return quaternion_to_matrix(q)


def _basis(channels, modes):
    """(S, N, 4, 4) T @ R @ S matrices from channel arrays (S, N, k)."""
    rot = _rotation(modes, channels["rotation_quaternion"], channels["rotation_euler"],
                    channels["rotation_axis_angle"])
    out = np.zeros(rot.shape[:-2] + (4, 4))
    out[..., :3, :3] = rot * channels["scale"][..., None, :]
    out[..., :3, 3] = channels["location"]
    out[..., 3, 3] = 1.0
    return out


class _FastEvaluator:
    """World matrices of objects and pose bones at the sample frames, in numpy.

    ``needs`` maps an armature's name to the bones wanted from it; only those and their
    ancestors are evaluated.
    """

    def __init__(self, frames, needs):
        self.frames = frames
        self.needs = needs
        self._world = {}
        self._pose = {}
        self._curves = {}

    def curves(self, obj):
        """{(bone or None, channel): [(index, values (S,))]} of obj's active action, for the
        object's own transform and the wanted bones."""
        if obj.name in self._curves:
            return self._curves[obj.name]
        bag = _channelbag(obj)
        found = {}
        self._curves[obj.name] = found
        if bag is None:
            return found
        wanted_bones = self._wanted(obj) if obj.type == 'ARMATURE' else set()
        wanted, where = [], []
        for fc in bag.fcurves:
            if fc.mute:
                continue
            bone, channel = _parse_path(fc.data_path)
            if bone is None and channel.startswith("delta_"):
                raise _NeedFrameSet(f"{obj.name} animates {channel}")
            if channel in TRANSFORM_CHANNELS and (bone is None or bone in wanted_bones):
                wanted.append(fc)
                where.append((bone, channel, fc.array_index))
        values = _evaluate_fcurves(wanted, self.frames) if wanted else []
        for (bone, channel, index), vals in zip(where, values):
            found.setdefault((bone, channel), []).append((index, vals))
        return found

    def _wanted(self, arm):
        """The wanted bones of an armature with all their ancestors."""
        bones = arm.pose.bones
        out = set()
        for name in self.needs.get(arm.name, ()):
            pb = bones[name]
            out.add(pb.name)
            out.update(p.name for p in pb.parent_recursive)
        return out

    def pose(self, arm, name):
        """(S, 4, 4) armature-space matrix of pose bone ``name`` (a wanted bone)."""
        if arm.name not in self._pose:
            self._pose[arm.name] = self._evaluate_pose(arm)
        index, pose = self._pose[arm.name]
        return pose[:, index[name]]

    def _evaluate_pose(self, arm):
        _check_animation(arm)
        wanted = self._wanted(arm)
        bones = sorted((pb for pb in arm.pose.bones if pb.name in wanted),
                       key=lambda pb: len(pb.parent_recursive))
        for pb in bones:
            b = pb.bone
            if (pb.constraints or not b.use_inherit_rotation or b.inherit_scale != 'FULL'
                    or not b.use_local_location or b.use_relative_parent):
                raise _NeedFrameSet(f"bone {pb.name} has constraints or non-default flags")
        index = {pb.name: i for i, pb in enumerate(bones)}
        S, count = len(self.frames), len(bones)
        channels = {name: np.empty((S, count, k)) for name, k in TRANSFORM_CHANNELS.items()}
        for name, k in TRANSFORM_CHANNELS.items():
            channels[name][:] = np.array([getattr(pb, name) for pb in bones]).reshape(count, k)
        for (bone, channel), comps in self.curves(arm).items():
            if bone in index:
                for comp, vals in comps:
                    if comp < TRANSFORM_CHANNELS[channel]:
                        channels[channel][:, index[bone], comp] = vals
        connected = [i for i, pb in enumerate(bones) if pb.bone.use_connect]
        channels["location"][:, connected] = 0.0     # Blender ignores a connected bone's location
        basis = _basis(channels, [pb.rotation_mode for pb in bones])
        rest = np.array([pb.bone.matrix_local for pb in bones], dtype=np.float64)
        parents = [index[pb.parent.name] if pb.parent else -1 for pb in bones]
        return index, forward_kinematics(rest, parents, basis)

    def world(self, obj):
        """(S, 4, 4) world matrices of an object."""
        if obj.name in self._world:
            return self._world[obj.name]
        _check_animation(obj)
        if (any(obj.delta_location) or any(obj.delta_rotation_euler)
                or tuple(obj.delta_rotation_quaternion) != (1.0, 0.0, 0.0, 0.0)
                or tuple(obj.delta_scale) != (1.0, 1.0, 1.0)):
            raise _NeedFrameSet(f"{obj.name} has delta transforms")
        S = len(self.frames)
        channels = {name: np.repeat(np.array([getattr(obj, name)], dtype=np.float64)[None],
                                    S, axis=0) for name in TRANSFORM_CHANNELS}
        for (bone, channel), comps in self.curves(obj).items():
            if bone is None:
                for comp, vals in comps:
                    channels[channel][:, 0, comp] = vals
        local = _basis(channels, [obj.rotation_mode])[:, 0]
        parent = obj.parent
        if parent is None:
            world = local
        else:
            mpi = np.array(obj.matrix_parent_inverse, dtype=np.float64)
            if obj.parent_type == 'OBJECT':
                world = self.world(parent) @ mpi @ local
            elif obj.parent_type == 'BONE' and parent.type == 'ARMATURE':
                pb = parent.pose.bones.get(obj.parent_bone)
                if pb is None or pb.bone.use_relative_parent:
                    raise _NeedFrameSet(f"{obj.name}'s parent bone")
                bone = self.pose(parent, pb.name).copy()
                bone[:, :3, 3] += bone[:, :3, 1] * pb.bone.length   # bone children sit at the tail
                world = self.world(parent) @ bone @ mpi @ local
            else:
                raise _NeedFrameSet(f"{obj.name} has parent type {obj.parent_type}")
        self._world[obj.name] = world
        return world


# ---------------------------------------------------------------- what to read


@dataclass(frozen=True)
class _Sword:
    """Where a sword comes from: an object, or a bone of an armature object."""

    obj: object
    bone: str       # '' for an object sword
    length: float   # hilt to tip

    def segment(self, world):
        """(S, 2, 3) hilt/tip and (S, 3) unit flat normal (local X) from its (S, 4, 4) world
        matrices: hilt at the origin (bone head), tip ``length`` along local +Y."""
        hilt = world[:, :3, 3]
        tip = hilt + self.length * normalized(world[:, :3, 1])
        return np.stack([hilt, tip], axis=1), normalized(world[:, :3, 0])


    def current(self):
        """Hilt and tip (mathutils Vectors) now, from its current world matrix."""
        world = self.obj.matrix_world       # mathutils: cheaper than numpy for one matrix
        if self.bone:
            world = world @ self.obj.pose.bones[self.bone].matrix
        hilt = world.translation.copy()         # (a view of the object's matrix)
        return hilt, hilt + self.length * world.col[1].xyz.normalized()


def sword_reader(scene, params, what):
    """The sword of a ``roles.SwordParams`` (``what``: 'character' or 'attacker', for
    messages), checked against the scene: ``segment(world)`` and ``current()``."""
    return _sword(scene, params, what)


def _sword(scene, params, what):
    """The _Sword of a ``roles.SwordParams``, checked against the scene."""
    obj = scene.objects.get(params.object)
    if obj is None:
        raise SwordBlockError(f"the {what} sword '{params.object}' is not in scene '{scene.name}'")
    if params.kind == 'BONE' and (obj.type != 'ARMATURE' or params.bone not in obj.pose.bones):
        raise SwordBlockError(f"the {what} sword bone '{params.bone}' is not in '{obj.name}'")
    if params.length <= 0:
        raise SwordBlockError(f"the {what} sword '{obj.name}' has no length")
    return _Sword(obj, params.bone if params.kind == 'BONE' else "", float(params.length))


# ---------------------------------------------------------------- the two paths


def _read_fast(frames, arm, names, swords):
    """(joints, armature world, sword worlds) at ``frames`` from the F-curves; ``arm`` None
    reads the swords alone (joints and armature world None)."""
    needs = {} if arm is None else {arm.name: set(names)}
    for sword in swords:
        if sword.bone:
            needs.setdefault(sword.obj.name, set()).add(sword.bone)
        obj = sword.obj
        while obj.parent is not None:
            if obj.parent_type == 'BONE' and obj.parent.type == 'ARMATURE':
                if obj.parent_bone not in obj.parent.pose.bones:
                    raise _NeedFrameSet(f"{obj.name}'s parent bone is missing")
                needs.setdefault(obj.parent.name, set()).add(obj.parent_bone)
            obj = obj.parent
    ev = _FastEvaluator(frames, needs)
    joints = arm_world = None
    if arm is not None:
        arm_world = ev.world(arm)
        joints = arm_world[:, None] @ np.stack([ev.pose(arm, n) for n in names], axis=1)
    worlds = []
    for sword in swords:
        world = ev.world(sword.obj)
        worlds.append(world @ ev.pose(sword.obj, sword.bone) if sword.bone else world)
    return joints, arm_world, worlds


def _read_frame_set(scene, frames, arm, names, swords):
    """As _read_fast, by setting each frame (the caller restores the current frame)."""
    S = len(frames)
    if arm is not None:
        pose = np.empty((S, len(arm.pose.bones) * 16), dtype=np.float32)
        arm_world = np.empty((S, 4, 4))
    worlds = [np.empty((S, 4, 4)) for _ in swords]
    for s, f in enumerate(frames):
        whole = math.floor(f)
        scene.frame_set(int(whole), subframe=float(f - whole))
        if arm is not None:
            arm.pose.bones.foreach_get("matrix", pose[s])
            arm_world[s] = arm.matrix_world
        for k, sword in enumerate(swords):
            world = np.array(sword.obj.matrix_world)
            if sword.bone:
                world = world @ np.array(sword.obj.pose.bones[sword.bone].matrix)
            worlds[k][s] = world
    if arm is None:
        return None, None, worlds
    pick = [arm.pose.bones.find(n) for n in names]
    pose = pose.reshape(S, -1, 4, 4)[:, pick].transpose(0, 1, 3, 2).astype(np.float64)
    return arm_world[:, None] @ pose, arm_world, worlds


def _read(scene, frames, arm, names, swords, method, report):
    """(joints, armature world, sword worlds, path): _read_fast where it applies and
    ``method`` allows, else _read_frame_set (the current frame kept); see read_take."""
    if method != "frame_set":
        try:
            return (*_read_fast(frames, arm, names, swords), "fast")
        except _NeedFrameSet as why:
            if method == "fast":
                raise SwordBlockError(f"the numpy fast path does not apply: {why}") from None
            report({'INFO'}, f"sampling with frame_set ({why})")
    current, sub = scene.frame_current, scene.frame_subframe
    try:
        return (*_read_frame_set(scene, frames, arm, names, swords), "frame_set")
    finally:
        scene.frame_set(current, subframe=sub)


def read_track(scene, params, frames, what="attacker", *, method="auto",
               report=console.report):
    """Hilt and tip (N, 2, 3), world, of the sword of ``params`` (a roles.SwordParams) at
    scene ``frames`` (N,), read as read_take reads it (``method`` as there; the current
    frame is kept): a drive's attacker track, without the character."""
    sword = _sword(scene, params, what)
    worlds = _read(scene, frames, None, (), [sword], method, report)[2]
    segment = sword.segment(worlds[0])[0]
    if not np.isfinite(segment).all():
        raise SwordBlockError(f"the {what} sword '{params.object}' has no finite position at "
                              f"some of frames {frames[0]:g}-{frames[-1]:g}")
    return segment


def read_matrices(scene, params, frames, what="attacker", *, report=console.report):
    """World matrices (N, 4, 4) of the sword of ``params`` (a roles.SwordParams) at scene
    ``frames`` (N,), read as ``read_track`` reads them (the current frame is kept)."""
    return _read(scene, frames, None, (), [_sword(scene, params, what)], "auto", report)[2][0]


def read_take(scene, roles, *, frame_start=None, frame_end=None, fps=None, method="auto",
              report=console.report):
    """Sample the scene into a validated Take at the model rate (``roles.fps`` unless ``fps``).

    ``roles`` is a ``blender.roles.RoleParams``; the frame range defaults to the scene's.
    ``method``: "auto" (the numpy fast path where it applies), "frame_set", or "fast"
    (SwordBlockError where it does not apply). The current frame is kept. SwordBlockError for
    fewer than MIN_FRAMES samples or missing objects and bones.
    """
    fps = float(fps or roles.fps or 30.0)
    arm = scene.objects.get(roles.armature)
    if arm is None or arm.type != 'ARMATURE':
        raise SwordBlockError(f"the character armature '{roles.armature}' is not in scene "
                              f"'{scene.name}'")
    frames = sample_frames(scene, fps, frame_start, frame_end)
    if len(frames) < MIN_FRAMES:
        first = scene.frame_start if frame_start is None else frame_start
        last = scene.frame_end if frame_end is None else frame_end
        raise SwordBlockError(
            f"frames {first}-{last} of scene '{scene.name}' give {len(frames)} samples at "
            f"{fps:g} fps; at least {MIN_FRAMES} are needed (6 of history and 1 to predict)")
    swords = (_sword(scene, roles.sword, "character"), _sword(scene, roles.attacker, "attacker"))
    names = tuple(roles.joints)
    missing = [n for n in names if n not in arm.pose.bones]
    if missing:
        raise SwordBlockError(f"feature joints not in armature '{arm.name}': {', '.join(missing)}")

    joints, arm_world, worlds, path = _read(scene, frames, arm, names, swords, method, report)

    sword, normal = swords[0].segment(worlds[0])
    attacker, _ = swords[1].segment(worlds[1])
    bones = arm.data.bones
    anim = arm.animation_data
    name = anim.action.name if anim is not None and anim.action is not None else arm.name
    take = Take(
        name=name, fps=fps, joint_names=names, parents=np.array(roles.parents, dtype=np.int64),
        rest=np.array([bones[n].matrix_local for n in names], dtype=np.float64),
        lengths=np.array([bones[n].length for n in names], dtype=np.float64),
        roles=dict(roles.roles), joints=joints, armature=arm_world, sword=sword,
        sword_normal=normal, attacker=attacker, frames=frames,
        source={"scene": scene.name, "armature": arm.name, "action": name,
                "blender_version": bpy.app.version_string,
                "frame_range": [float(frames[0]), float(frames[-1])], "fps": fps,
                "scene_fps": scene.render.fps / scene.render.fps_base, "sampling": path})
    return take.validate()
