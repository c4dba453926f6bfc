"""Strike authoring: key the attacker sword for one strike or a random sequence (the Strikes
section of the panel), the ``strikes`` command, and attack synthesis for defender-only
mocap. The trajectories are core's (``core.strikes``, ``core.synthesis``); this module reads
the character's frame from the scene and writes plain, editable F-curve keys: for authoring a
few Bezier keys per phase (core.strikes.strike_keys), for synthesis every frame."""

import json
import math
from dataclasses import dataclass

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty

from ..core import console
from ..core.errors import SwordBlockError
from ..core.generate import sparring
from ..core.generate import strikes as core_strikes
from ..core.motion import canonical
from ..core.motion.features import root_frame
from ..core.motion.skeleton import rotation_channels
from .panel import Section
from .reporting import run_reported
from .scene.animation import assigned_channelbag, ensure_channelbag, new_fcurve
from .scene.blendfile import save_blend
from .setup.roles import read_roles

GROUP = "Object Transforms"


# ---------------------------------------------------------------- reading the character

def scene_fps(scene):
    return scene.render.fps / scene.render.fps_base


def character_frame(scene, roles, frame):
    """World root frame (4, 4) and centre (3,) of the character at ``frame``: its centre
    bone's head, or for a character driven through its bone mapping (it starts from the
    canonical guard) the guard's centre on its root frame."""
    current = scene.frame_current
    scene.frame_set(int(frame))
    try:
        arm = bpy.data.objects[roles.armature]
        mw = np.array(arm.matrix_world)
        pbones = arm.pose.bones

        def head(role):
            return mw[:3, :3] @ np.array(pbones[roles.joints[roles.roles[role]]].head) + mw[:3, 3]

        root = root_frame(head("left_foot"), head("right_foot"), head("left_hip"),
                          head("right_hip"))
        bones = arm.data.bones
        if roles.mapping and not all(n in bones for n in canonical.JOINT_NAMES) \
                and canonical.mapping_problem(roles.mapping, set(bones.keys())) is None:
            heads = {b.name: tuple(b.head_local) for b in bones}
            local = canonical.guard_centre(roles.mapping, heads, sparring.guard()[0],
                                           np.cbrt(abs(np.linalg.det(mw[:3, :3]))))
            return root, root[:3, :3] @ local + root[:3, 3]
        return root, head("centre")
    finally:
        scene.frame_set(current)


# ---------------------------------------------------------------- writing keys

def _channelbag(obj):
    """The channel bag of ``obj``'s action slot, creating the action and slot if needed."""
    return ensure_channelbag(obj, f"{obj.name} strikes")


_POINT_ATTRS = (("co", 2, np.float32), ("handle_left", 2, np.float32),
                ("handle_right", 2, np.float32), ("interpolation", 1, np.int32),
                ("handle_left_type", 1, np.int32), ("handle_right_type", 1, np.int32))


def _point_arrays(points):
    out = {}
    for attr, width, dtype in _POINT_ATTRS:
        buf = np.empty(len(points) * width, dtype=dtype)
        points.foreach_get(attr, buf)
        out[attr] = buf.reshape(len(points), width) if width > 1 else buf
    return out


def _enum_value(prop, item):
    return bpy.types.Keyframe.bl_rna.properties[prop].enum_items[item].value


def replace_keys(fcurve, frames, values, *, slopes=None):
    """Key ``values`` at ``frames`` on ``fcurve``: keys inside [first, last] frame are
    replaced, keys outside it are kept as they were (values, handles, interpolation).
    ``slopes`` (per frame, one per key): Bezier keys with 'ALIGNED' handles a third of the
    way to each neighbouring key along that slope (the curve is then the cubic Hermite
    curve of core.strikes.hermite); without them, keys take the user's default handles."""
    points = fcurve.keyframe_points
    old = _point_arrays(points)
    keep = (old["co"][:, 0] < frames[0] - 0.5) | (old["co"][:, 0] > frames[-1] + 0.5)
    old = {k: v[keep] for k, v in old.items()}
    co = np.stack([frames, values], axis=1).astype(np.float32)
    points.clear()
    points.add(len(co) + int(keep.sum()))
    merged = _point_arrays(points)            # defaults (the user's key preferences)
    fresh = {"co": co, "handle_left": co, "handle_right": co}
    n = len(co)
    if slopes is not None:
        fresh["interpolation"] = np.full(n, _enum_value("interpolation", 'BEZIER'))
        fresh["handle_left_type"] = fresh["handle_right_type"] = np.full(
            n, _enum_value("handle_left_type", 'ALIGNED'))
    for attr in merged:
        merged[attr][:n] = fresh.get(attr, merged[attr][:n])
        merged[attr][n:] = old[attr]
    order = np.argsort(merged["co"][:, 0], kind="stable")
    if slopes is not None:
        x = merged["co"][order, 0].astype(np.float64)
        gap = np.diff(x)
        left = np.concatenate([gap[:1], gap]) / 3.0      # ends mirror their one neighbour
        right = np.concatenate([gap, gap[-1:]]) / 3.0
        at = np.argsort(order)[:n]                        # where the new keys landed
        d = np.asarray(slopes, dtype=np.float64)
        f, v = np.asarray(frames, dtype=np.float64), np.asarray(values, dtype=np.float64)
        merged["handle_left"][:n] = np.stack([f - left[at], v - d * left[at]], axis=1)
        merged["handle_right"][:n] = np.stack([f + right[at], v + d * right[at]], axis=1)
    for attr, values_ in merged.items():
        points.foreach_set(attr, np.ascontiguousarray(values_[order]).ravel())
    fcurve.update()


def rotation_mode(obj):
    """``obj``'s rotation mode for keys: axis-angle objects are switched to quaternions."""
    if obj.rotation_mode == 'AXIS_ANGLE':
        obj.rotation_mode = 'QUATERNION'
    return obj.rotation_mode


def parent_matrix(obj):
    """The world matrix (4, 4) that ``obj``'s location and rotation channels are in."""
    if obj.parent is None:
        return np.eye(4)
    return np.array(obj.parent.matrix_world) @ np.array(obj.matrix_parent_inverse)


def _fcurve(bag, prop, index):
    return bag.fcurves.find(prop, index=index) or new_fcurve(bag, prop, index, GROUP)


def key_channels(obj, frames, keys):
    """Write sparse keys (core.strikes.Keys) at ``frames`` onto ``obj``'s location and
    rotation F-curves, keeping keys outside the frame range."""
    path = "rotation_quaternion" if keys.mode == 'QUATERNION' else "rotation_euler"
    bag = _channelbag(obj)
    frames = np.asarray(frames, dtype=np.float64)
    for prop, data, slope in (("location", keys.location, keys.location_slope),
                              (path, keys.rotation, keys.rotation_slope)):
        for index in range(data.shape[1]):
            replace_keys(_fcurve(bag, prop, index), frames, data[:, index],
                         slopes=slope[:, index])


def key_object(obj, frames, world):
    """Key ``obj``'s location and rotation so that its world matrix follows ``world``
    (N, 4, 4) at ``frames``, keeping its scale and keys outside the frame range."""
    world = np.linalg.inv(parent_matrix(obj)) @ np.asarray(world, dtype=np.float64)
    loc = world[:, :3, 3]
    rot = world[:, :3, :3] / np.linalg.norm(world[:, :3, :3], axis=1, keepdims=True)
    path, values = rotation_channels(rot, rotation_mode(obj))
    bag = _channelbag(obj)
    frames = np.asarray(frames, dtype=np.float32)
    for prop, data in (("location", loc), (path, values)):
        for index in range(data.shape[1]):
            replace_keys(_fcurve(bag, prop, index), frames, data[:, index].astype(np.float32))


@dataclass(frozen=True)
class StrikeParams:
    """Settings of the Strikes section, frozen: one strike's shape, and the sequence's."""

    kind: str
    theta: float
    height: float
    duration: float
    windup: float
    recovery: float
    count: int
    seed: int
    tolerance: float = core_strikes.TOLERANCE
    from_pose: bool = True

    def spec(self):
        """The one strike as a core StrikeSpec."""
        return core_strikes.StrikeSpec(kind=self.kind, theta=self.theta, height=self.height,
                                       duration=self.duration, windup=self.windup,
                                       recovery=self.recovery)


def _attacker_object(roles):
    if roles.attacker.kind != 'OBJECT':
        raise SwordBlockError("Strikes key an attacker sword object; the attacker is a bone")
    return bpy.data.objects[roles.attacker.object]


def _pose_at(scene, obj, frame):
    """World (hilt, rotation) of ``obj`` at ``frame`` from its animation, and its rotation
    channel values there (None for axis-angle, which strikes key as quaternions)."""
    scene.frame_set(int(frame))
    mw = np.array(obj.matrix_world)
    rot = mw[:3, :3] / np.linalg.norm(mw[:3, :3], axis=0, keepdims=True)
    channels = {'QUATERNION': obj.rotation_quaternion, 'AXIS_ANGLE': None}.get(
        obj.rotation_mode, obj.rotation_euler)
    return (mw[:3, 3], rot), None if channels is None else np.array(channels)


def _keys_after(obj, path, frame):
    """Whether ``obj`` has keys on its ``path`` F-curves after ``frame``."""
    bag = assigned_channelbag(obj)
    for fc in bag.fcurves if bag is not None else ():
        if fc.data_path == path and len(fc.keyframe_points):
            co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
            fc.keyframe_points.foreach_get("co", co)
            if co[0::2].max() > frame + 0.5:
                return True
    return False


def key_sequence(scene, sequence, frame, *, report=console.report, tolerance=None, from_pose=False):
    """Key the attacker sword for ``sequence`` [(start seconds, StrikeSpec)] from ``frame``;
    the character's root frame is read at ``frame``. Returns (first, last) keyed frame.

    ``tolerance`` (m): a few editable Bezier keys per phase that keep the blade tip that
    close to the path; None keys every frame. ``from_pose``: the first wind-up starts from
    the sword's pose at ``frame`` (from its animation) and the last recovery ends at its
    pose at the last frame, when those are out of the character's reach (else the idle
    pose, and the report says why)."""
    roles = read_roles(scene)
    obj = _attacker_object(roles)
    earlier = keyed_strikes(obj)            # a damaged record is refused before any key
    root, centre = character_frame(scene, roles, frame)
    fps, blade = scene_fps(scene), roles.attacker.length
    last = core_strikes.last_offset(sequence, fps)
    mode = 'QUATERNION' if obj.rotation_mode == 'AXIS_ANGLE' else obj.rotation_mode
    current = scene.frame_current
    try:
        start, compat = _pose_at(scene, obj, frame)
        end, end_channels = _pose_at(scene, obj, frame + last)
    finally:
        scene.frame_set(current)
    poses = {}
    if from_pose:
        for name, at, pose in (("start", frame, start), ("end", frame + last, end)):
            problem = core_strikes.pose_problem(*pose, root, centre, blade=blade)
            if problem is None:
                poses[name] = pose
            else:
                report({'INFO'}, f"'{obj.name}' at frame {at}: {problem}; using the idle "
                                 f"pose for the {name} instead")
    frames = frame + np.arange(last + 1)
    if tolerance is None:
        _, hilt, rot = core_strikes.world_path(sequence, root, centre, fps, blade=blade,
                                               **poses)
        world = np.zeros((len(frames), 4, 4))
        scale = np.array(obj.matrix_world.to_scale())
        world[:, :3, :3], world[:, :3, 3], world[:, 3, 3] = rot * scale, hilt, 1.0
        key_object(obj, frames, world)
        count = "every frame"
    else:
        path = "rotation_quaternion" if mode == 'QUATERNION' else "rotation_euler"
        after = end_channels is not None and _keys_after(obj, path, frame + last)
        keys = core_strikes.strike_keys(sequence, root, centre, fps, blade=blade, mode=mode,
                                        compat=compat, end_compat=end_channels if after
                                        else None, parent=parent_matrix(obj),
                                        tolerance=tolerance, **poses)
        if after and "end" in poses and np.abs(keys.rotation[-1] - end_channels).max() > 1e-3:
            report({'WARNING'}, f"'{obj.name}': the strike's {mode} angles end on another "
                                f"branch than the keys after frame {frame + last}, which will "
                                "spin into them; a quaternion rotation mode avoids this")
        obj.rotation_mode = mode
        key_channels(obj, frame + keys.frames, keys)
        count = (f"{len(keys.frames)} keys per channel, tip within "
                 f"{keys.error * 100:.1f} cm of the path")
    first, last = int(frames[0]), int(frames[-1])
    record_strikes(obj, earlier, sequence, frame, fps)
    report({'INFO'}, f"Keyed {len(sequence)} strike(s) on '{obj.name}', frames {first}-{last} "
                     f"({count})")
    return first, last


RECORD = "swordblock_strikes"   # an attacker object's record of the strikes keyed on it


def record_strikes(obj, earlier, sequence, frame, fps):
    """Note in ``obj``'s record (custom property ``RECORD``, JSON) the strikes of
    ``sequence`` [(start s, StrikeSpec)] keyed from ``frame`` at ``fps``: each one's scene
    frames from its wind-up to the end of its recovery, its direction and whether it is a
    stab. Of the ``earlier`` record (``keyed_strikes``), strikes whose frames overlap the
    new ones are dropped (their keys were replaced). The evaluation judges a keyed scene by
    this record, since a character whose mocap moves away from where the strikes were aimed
    (a clip that steps, then holds its last pose) leaves the tip's distance no way to find
    them."""
    new = [{"start": frame + t * fps, "stop": frame + (t + spec.total) * fps,
            "theta": float(spec.theta), "stab": spec.kind == "stab"} for t, spec in sequence]
    first, last = min(s["start"] for s in new), max(s["stop"] for s in new)
    kept = [s for s in earlier if s["stop"] < first or s["start"] > last]
    obj[RECORD] = json.dumps(sorted(kept + new, key=lambda s: s["start"]))


def keyed_strikes(obj):
    """The strikes recorded on ``obj`` by ``record_strikes`` (a list of dicts, empty when
    none); SwordBlockError when the record is not one."""
    text = obj.get(RECORD) if obj is not None else None
    if text is None:
        return []
    try:
        record = json.loads(text)
        return [{"start": float(s["start"]), "stop": float(s["stop"]),
                 "theta": float(s["theta"]), "stab": bool(s["stab"])} for s in record]
    except (TypeError, ValueError, KeyError) as err:
        raise SwordBlockError(f"'{obj.name}': its record of keyed strikes ({RECORD}) is "
                              f"damaged ({err}); key the strikes again") from None


def scene_strikes(scene):
    """The strikes recorded on the scene's attacker sword object (``keyed_strikes``); empty
    for an attacker bone or none."""
    attacker = scene.swordblock.attacker
    return keyed_strikes(attacker.object) if attacker.kind == 'OBJECT' else []


def add_strike(scene, spec, frame=None, *, report=console.report, tolerance=core_strikes.TOLERANCE,
               from_pose=True):
    """Key one strike (StrikeSpec) on the attacker sword starting at ``frame`` (default the
    current frame), as sparse editable keys (see ``key_sequence``). Returns (first, last)
    keyed frame."""
    frame = scene.frame_current if frame is None else int(frame)
    return key_sequence(scene, [(0.0, spec)], frame, report=report, tolerance=tolerance,
                        from_pose=from_pose)


def strike_sequence(scene, count, seed, frame=None, *, report=console.report,
                    tolerance=core_strikes.TOLERANCE, from_pose=True):
    """Key ``count`` random strikes (with idle gaps, from ``seed``) from ``frame``, as sparse
    editable keys (see ``key_sequence``)."""
    frame = scene.frame_current if frame is None else int(frame)
    return key_sequence(scene, core_strikes.random_sequence(count, seed), frame,
                        report=report, tolerance=tolerance, from_pose=from_pose)


# ---------------------------------------------------------------- attack synthesis

def block_markers(scene):
    """Frames of the scene's timeline markers named 'block' (any case), sorted."""
    return sorted(m.frame for m in scene.timeline_markers if m.name.strip().lower() == "block")


def synthesize_attacker(scene, roles=None, report=console.report):
    """Key an attacker sword for defender-only mocap: its strikes meet the character's blade
    at each block (timeline markers named 'block' when there are any, else the blade's fast
    moves that settle). Creates and assigns an attacker sword object if none is set. Returns
    the attacker object; SwordBlockError when no block is found (nothing is changed then)."""
    from ..core.generate import synthesis
    from .scene.take import read_take
    from .setup.roles import add_attacker_sword

    created = None
    if scene.swordblock.attacker.object is None:
        created = add_attacker_sword(scene, report=console.quiet)
    try:
        roles = read_roles(scene) if roles is None or created is not None else roles
        obj = _attacker_object(roles)
        take = read_take(scene, roles, fps=scene_fps(scene), report=console.quiet)
        marks = [int(np.argmin(np.abs(take.frames - f))) for f in block_markers(scene)]
        rows = synthesis.detect_blocks(take.sword, take.fps, markers=marks,
                                         ahead=synthesis.hilt_ahead(take))
        if not rows:
            raise SwordBlockError(
                f"No blocks found in the character sword's motion of '{roles.armature}': add "
                "timeline markers named 'block' at the frames where the blade meets a strike")
        hilt, rot, used = synthesis.synthesize(take, rows, blade=roles.attacker.length)
    except Exception:
        if created is not None:
            scene.swordblock.attacker.object = None
            bpy.data.objects.remove(created)
        raise
    world = np.zeros((len(hilt), 4, 4))
    scale = np.array(obj.matrix_world.to_scale())
    world[:, :3, :3], world[:, :3, 3], world[:, 3, 3] = rot * scale, hilt, 1.0
    key_object(obj, take.frames, world)
    if RECORD in obj:           # keyed strikes over these frames are replaced
        del obj[RECORD]
    source = "markers" if marks else "the sword's motion"
    report({'INFO'}, f"Synthesised {len(used)} strike(s) on '{obj.name}' at blocks from {source}")
    return obj


# ---------------------------------------------------------------- UI

_CLOCK_HINTS = {12: "From overhead", 3: "From the character's right",
                6: "From below", 9: "From the character's left"}


class SWORDBLOCK_PG_strikes(bpy.types.PropertyGroup):
    """Settings of the Strikes section."""

    kind: EnumProperty(name="Kind", items=(
        ('cut', "Cut", "A swing in the plane of its direction"),
        ('stab', "Stab", "A thrust straight at the centre")), default='cut')
    aim: EnumProperty(name="Aim", items=(
        ('CLOCK', "Clock", "Direction as a clock position seen by the character"),
        ('ANGLE', "Angle", "Direction as an angle around the character's centre")),
        default='CLOCK')
    clock: EnumProperty(name="Clock", default='12', items=tuple(
        (str(h), f"{h} o'clock", _CLOCK_HINTS.get(h, f"From {h} o'clock, as the character "
                                                     "sees it"))
        for h in (12, *range(1, 12))),
        description="Where the cut comes from, as the character sees it: 12 overhead, "
                    "3 its right, 6 from below, 9 its left")
    direction: FloatProperty(
        name="Direction", subtype='ANGLE', default=math.pi / 2, min=0.0, max=2 * math.pi,
        description="Where the cut comes from, around the character's centre: 0 its right, "
                    "90 degrees overhead, 180 its left, 270 from below")
    height: FloatProperty(name="Height", default=0.0, min=-0.6, max=0.6, unit='LENGTH',
                          description="Target height above the centre bone")
    duration: FloatProperty(name="Swing", default=0.5, min=0.15, max=3.0, unit='TIME_ABSOLUTE',
                            description="Time of the swing (speed)")
    windup: FloatProperty(name="Wind-up", default=0.45, min=0.05, max=3.0, unit='TIME_ABSOLUTE')
    recovery: FloatProperty(name="Recovery", default=0.7, min=0.05, max=3.0,
                            unit='TIME_ABSOLUTE')
    count: IntProperty(name="Strikes", default=10, min=1, max=1000)
    seed: IntProperty(name="Seed", default=0, min=0)
    tolerance: FloatProperty(
        name="Key Tolerance", default=core_strikes.TOLERANCE, min=0.001, max=0.2,
        unit='LENGTH', description="How far the keyed blade tip may stray from the ideal "
                                   "path: larger means fewer keys")
    from_pose: BoolProperty(
        name="From Current Pose", default=True,
        description="Wind up from where the attacker sword is at the start frame (and "
                    "recover to where it is at the end), when that is out of reach")


def _params(scene):
    p = scene.swordblock_strikes
    theta = core_strikes.clock_theta(int(p.clock)) if p.aim == 'CLOCK' else p.direction
    return StrikeParams(p.kind, theta, p.height, p.duration, p.windup, p.recovery,
                        p.count, p.seed, p.tolerance, p.from_pose)


def _poll(cls, context):
    s = context.scene.swordblock
    if s.armature is None or s.attacker.object is None:
        cls.poll_message_set("Set the character and the attacker sword in Roles first")
        return False
    if s.attacker.kind != 'OBJECT':
        cls.poll_message_set("Strikes key an attacker sword object, not a bone")
        return False
    return True


class SWORDBLOCK_OT_add_strike(bpy.types.Operator):
    """Key one strike of the attacker sword at the current frame"""

    bl_idname = "swordblock.add_strike"
    bl_label = "Add Strike"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return _poll(cls, context)

    def execute(self, context):
        params = _params(context.scene)
        return run_reported(self, lambda: add_strike(
            context.scene, params.spec(), report=self.report, tolerance=params.tolerance,
            from_pose=params.from_pose))


class SWORDBLOCK_OT_strike_sequence(bpy.types.Operator):
    """Key a random sequence of strikes with idle gaps from the current frame"""

    bl_idname = "swordblock.strike_sequence"
    bl_label = "Strike Sequence"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return _poll(cls, context)

    def execute(self, context):
        params = _params(context.scene)
        return run_reported(self, lambda: strike_sequence(
            context.scene, params.count, params.seed, report=self.report,
            tolerance=params.tolerance, from_pose=params.from_pose))


class SWORDBLOCK_OT_synthesize_attacks(bpy.types.Operator):
    """Key an attacker sword that strikes the character's blade at each of its recorded blocks
    (timeline markers named 'block', or the blade's fast moves that settle)"""

    bl_idname = "swordblock.synthesize_attacks"
    bl_label = "Attacks from Blocks"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        s = context.scene.swordblock
        if s.armature is None or s.sword.object is None:
            cls.poll_message_set("Set the character and its sword in Roles first")
            return False
        if s.attacker.object is not None and s.attacker.kind != 'OBJECT':
            cls.poll_message_set("Attacks are keyed on an attacker sword object, not a bone")
            return False
        return True

    def execute(self, context):
        return run_reported(self, lambda: synthesize_attacker(context.scene, report=self.report))


class SWORDBLOCK_PT_strikes(Section, bpy.types.Panel):
    """Key attacker strikes to test the character's reactions"""

    bl_label = "Strikes"

    def draw(self, context):
        p = context.scene.swordblock_strikes
        col = self.layout.column()
        col.prop(p, "kind", expand=True)
        sub = col.column()
        sub.active = p.kind == 'cut'
        sub.row().prop(p, "aim", expand=True)
        sub.prop(p, "clock" if p.aim == 'CLOCK' else "direction")
        for prop in ("height", "duration", "windup", "recovery", "tolerance", "from_pose"):
            col.prop(p, prop)
        col.operator(SWORDBLOCK_OT_add_strike.bl_idname, icon='KEYFRAME')
        col.separator()
        row = col.row(align=True)
        row.prop(p, "count")
        row.prop(p, "seed")
        col.operator(SWORDBLOCK_OT_strike_sequence.bl_idname, icon='KEYFRAME_HLT')
        col.separator()
        col.label(text="Defender-only mocap:")
        col.operator(SWORDBLOCK_OT_synthesize_attacks.bl_idname, icon='MOD_PHYSICS')


CLASSES = (SWORDBLOCK_PG_strikes, SWORDBLOCK_OT_add_strike, SWORDBLOCK_OT_strike_sequence,
           SWORDBLOCK_OT_synthesize_attacks, SWORDBLOCK_PT_strikes)


def register():
    bpy.types.Scene.swordblock_strikes = PointerProperty(type=SWORDBLOCK_PG_strikes)


def unregister():
    del bpy.types.Scene.swordblock_strikes


# ---------------------------------------------------------------- command line

def strikes_file(blend, out, *, count, seed, start=None, tolerance):
    """Key ``count`` random strikes on the attacker sword of the scene file ``blend`` and save
    it as ``out`` (the command line's ``strikes``): the keys' summary on stdout."""
    from ..core.files import check_writable
    from .scene.blendfile import open_blend
    if count < 1:
        raise SwordBlockError("--count must be at least 1")
    check_writable(out, "--out")
    if not out.lower().endswith(".blend"):
        raise SwordBlockError(f"--out must be a .blend file, not '{out}'")
    open_blend(blend, "scene file")
    scene = bpy.context.scene
    start = scene.frame_start if start is None else start
    first, last = strike_sequence(scene, count, seed, start, tolerance=tolerance)
    if last > scene.frame_end:
        scene.frame_end = last
    save_blend(out)
    print(f"SwordBlock: keyed {count} strikes, frames {first}-{last}; wrote {out}", flush=True)
