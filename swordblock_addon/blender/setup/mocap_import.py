"""Import mocap (BVH, FBX; several files at once) through Blender's own importers, with
SwordBlock's defaults: metres, the source frame rate, the frame range of the action, and the
roles guessed when the scene has none. A failed import leaves the scene as it was."""

import math
import os
import re
from dataclasses import dataclass

import bpy
from bpy.props import CollectionProperty, StringProperty
from bpy_extras.io_utils import ImportHelper, axis_conversion
from mathutils import Vector

from ...core.errors import SwordBlockError
from . import roles
from ...core import console

EXTENSIONS = (".bvh", ".fbx")
CHANNELS = {f"{axis}{kind}" for axis in "xyz" for kind in ("position", "rotation")}
_DATA = ("objects", "armatures", "actions", "meshes", "materials", "images", "collections",
         "cameras", "lights", "curves", "node_groups", "textures")


@dataclass(frozen=True)
class BvhHeader:
    """What SwordBlock needs from a BVH file before importing it: joint names, the rest
    skeleton's largest extent along an axis (file units), the frame count and frame time,
    the root's OFFSET and its first-frame position channels (None without them)."""

    joints: tuple
    extent: float
    frames: int
    frame_time: float
    root_offset: tuple = (0.0, 0.0, 0.0)
    root_start: object = None

    @property
    def root_relative(self):
        """True when the root's position channels are offsets from its OFFSET rather than
        positions (some converters, e.g. the CMU/iClone files: OFFSET 105 cm, positions near
        0); Blender's importer reads them as positions, so the rig lands below the floor."""
        if self.root_start is None:
            return False
        offset = math.dist(self.root_offset, (0.0, 0.0, 0.0))
        return offset > 0.1 * self.extent and \
            math.dist(self.root_start, self.root_offset) > 0.5 * offset

    @property
    def scale(self):
        """Import scale to metres, from the skeleton's size: up to 3 units it is in metres,
        up to 300 in centimetres (CMU, Bandai: about 170 and 140), above that millimetres."""
        if self.extent <= 3.0:
            return 1.0
        return 0.01 if self.extent <= 300.0 else 0.001


def read_bvh_header(path):
    """Check a BVH file's structure and read its header; SwordBlockError naming the problem
    (not a BVH, unbalanced braces, a bad OFFSET/CHANNELS line, no MOTION, frame lines with
    the wrong number of values)."""
    name = os.path.basename(path)
    try:
        with open(path, encoding="utf-8", errors="strict") as f:
            lines = f.read().splitlines()
    except UnicodeDecodeError:
        raise SwordBlockError(f"'{name}' is not a BVH file (not text)") from None
    except OSError as err:
        raise SwordBlockError(f"Cannot read '{name}': {err.strerror}") from None

    def bad(lineno, what):
        return SwordBlockError(f"Malformed BVH '{name}', line {lineno + 1}: {what}")

    tokens = [(k, line.split()) for k, line in enumerate(lines) if line.strip()]
    if not tokens or tokens[0][1][0].upper() != "HIERARCHY":
        raise SwordBlockError(f"'{name}' is not a BVH file (it does not start with HIERARCHY)")
    joints, points, stack, channels = [], [], [], 0  # stack: positions of open joints
    root_channels = None
    pending, motion = None, None
    expect = []      # the lines that must come next: Blender's importer reads them by position
    for n, (k, tok) in enumerate(tokens[1:], start=1):
        key = tok[0].upper()
        if expect:
            if key != expect[0]:
                line = " ".join(tok)
                raise bad(k, f"expected {expect[0]} here, not '{line[:40]}'")
            expect.pop(0)
        if key in ("ROOT", "JOINT"):
            if len(tok) < 2:
                raise bad(k, f"{tok[0]} without a name")
            if key == "JOINT" and not stack:
                raise bad(k, "JOINT outside ROOT")
            pending = " ".join(tok[1:])
            expect = ["{", "OFFSET", "CHANNELS"]
        elif key == "END":
            if len(tok) < 2 or tok[1].lower() != "site":
                raise bad(k, "'End' without 'Site'")
            pending = ""
            expect = ["{", "OFFSET"]
        elif key == "{":
            if pending is None:
                raise bad(k, "'{' without ROOT, JOINT or End Site")
            if pending:
                joints.append(pending)
            stack.append(None)
            pending = None
        elif key == "}":
            if not stack:
                raise bad(k, "unbalanced '}'")
            stack.pop()
        elif key == "OFFSET":
            try:
                offset = [float(v) for v in tok[1:4]]
            except ValueError:
                raise bad(k, "OFFSET needs three numbers") from None
            if len(offset) != 3 or not stack:
                raise bad(k, "OFFSET needs three numbers inside a joint")
            base = stack[-2] if len(stack) > 1 and stack[-2] is not None else (0.0, 0.0, 0.0)
            stack[-1] = tuple(b + o for b, o in zip(base, offset))
            points.append(stack[-1])
        elif key == "CHANNELS":
            try:
                count = int(tok[1])
            except (IndexError, ValueError):
                raise bad(k, "CHANNELS needs a count") from None
            if len(tok) != count + 2:
                raise bad(k, f"CHANNELS {count} lists {len(tok) - 2} channels")
            names = [c.lower() for c in tok[2:]]
            unknown = [c for c, low in zip(tok[2:], names) if low not in CHANNELS]
            if unknown:
                raise bad(k, f"unknown channel '{unknown[0]}'")
            if len(set(names)) != len(names):
                raise bad(k, "a channel is listed twice")
            rotations = sum(low.endswith("rotation") for low in names)
            if rotations not in (0, 3):
                raise bad(k, f"{rotations} rotation channels (a joint has all three or none)")
            if root_channels is None:
                root_channels = [c.lower() for c in tok[2:]]
            channels += count
        elif key == "MOTION":
            motion = n
            break
        else:
            raise bad(k, f"unexpected '{tok[0]}'")
    if stack:
        raise SwordBlockError(f"Malformed BVH '{name}': a joint is not closed with '}}'")
    if not joints:
        raise SwordBlockError(f"Malformed BVH '{name}': no joints")
    if motion is None:
        raise SwordBlockError(f"Malformed BVH '{name}': no MOTION section")
    rest = tokens[motion + 1:]
    try:
        assert rest[0][1][0].lower() == "frames:"
        frames = int(rest[0][1][1])
        assert [t.lower() for t in rest[1][1][:2]] == ["frame", "time:"]
        frame_time = float(rest[1][1][2])
    except (AssertionError, IndexError, ValueError):
        raise SwordBlockError(
            f"Malformed BVH '{name}': MOTION needs 'Frames: N' and 'Frame Time: T'") from None
    data = rest[2:]
    if frames < 1 or len(data) < frames:
        raise SwordBlockError(
            f"Malformed BVH '{name}': it says {frames} frames but has {len(data)} frame lines")
    for k, tok in data[:frames]:
        if len(tok) != channels:
            raise bad(k, f"{len(tok)} values for {channels} channels")
    if not frame_time > 0 or not math.isfinite(frame_time):
        raise SwordBlockError(f"Malformed BVH '{name}': frame time {frame_time:g}")
    extent = max(max(p[a] for p in points) - min(p[a] for p in points) for a in range(3))
    root_start = None
    axes = ("xposition", "yposition", "zposition")
    if root_channels and all(a in root_channels for a in axes):
        values = data[0][1]
        try:
            root_start = tuple(float(values[root_channels.index(a)]) for a in axes)
        except ValueError:
            raise bad(data[0][0], "a value is not a number") from None
    return BvhHeader(tuple(joints), float(extent), frames, frame_time, points[0], root_start)


def _snapshot():
    return {attr: set(getattr(bpy.data, attr)) for attr in _DATA}


def _remove_new(before):
    new = [idb for attr in _DATA for idb in getattr(bpy.data, attr) if idb not in before[attr]]
    if new:
        bpy.data.batch_remove(new)


def _set_fps(scene, fps):
    rounded = round(fps)
    if abs(fps - rounded) < 1e-3 * fps:  # 0.016667 s is 60 fps, not 59.9988
        scene.render.fps, scene.render.fps_base = int(rounded), 1.0
    else:
        scene.render.fps = max(1, int(math.ceil(fps)))
        scene.render.fps_base = scene.render.fps / fps


def _import_one(context, path, first, report):
    scene = context.scene
    ext = os.path.splitext(path)[1].lower()
    before = set(bpy.data.objects)
    if ext == ".bvh":
        header = read_bvh_header(path)
        if first:
            _set_fps(scene, 1.0 / header.frame_time)
        with console.silenced():
            bpy.ops.import_anim.bvh(
                filepath=path, target='ARMATURE', global_scale=header.scale, frame_start=1,
                use_fps_scale=not first, update_scene_fps=False, update_scene_duration=False,
                rotate_mode='NATIVE', axis_forward='-Z', axis_up='Y')
        units = {1.0: "m", 0.01: "cm", 0.001: "mm"}[header.scale]
        note = f"{units} (scale {header.scale:g}), {1.0 / header.frame_time:.6g} fps in the file"
        if header.root_relative:
            shift = axis_conversion(from_forward='-Z', from_up='Y').to_4x4() @ Vector(
                header.root_offset) * header.scale
            for arm in (o for o in bpy.data.objects if o not in before and o.type == 'ARMATURE'):
                arm.location += shift
            note += ", root positions relative to its OFFSET"
    else:
        fps = (scene.render.fps, scene.render.fps_base)
        with console.silenced():
            bpy.ops.import_scene.fbx(
                filepath=path, use_anim=True, automatic_bone_orientation=False,
                ignore_leaf_bones=False, global_scale=1.0, use_custom_props=True)
        if not first and (scene.render.fps, scene.render.fps_base) != fps:
            report({'WARNING'}, f"'{os.path.basename(path)}' has another frame rate than the "
                                "scene; its keys keep their frame numbers")
            scene.render.fps, scene.render.fps_base = fps
        note = f"{scene.render.fps / scene.render.fps_base:g} fps"
    new = [o for o in bpy.data.objects if o not in before and o.type == 'ARMATURE']
    if not new:
        raise SwordBlockError(f"'{os.path.basename(path)}' holds no armature")
    for arm in new:
        action = arm.animation_data.action if arm.animation_data else None
        if action is None:
            continue
        start, end = (int(math.floor(action.frame_range[0])),
                      int(math.ceil(action.frame_range[1])))
        if first:
            scene.frame_start, scene.frame_end = start, end
            first = False
        else:
            scene.frame_start = min(scene.frame_start, start)
            scene.frame_end = max(scene.frame_end, end)
    report({'INFO'}, f"Imported '{os.path.basename(path)}': {', '.join(a.name for a in new)}, "
                     f"{note}")
    return new


def _importer_error(err):
    """The cause in a failed Blender operator's error (its last line that is not the
    operator's "Location: .../bpy/ops.py" and without the exception's type name)."""
    lines = [line.strip() for line in str(err).strip().splitlines()
             if line.strip() and not line.strip().startswith("Location:")]
    text = lines[-1] if lines else type(err).__name__
    return re.sub(r"^(Error: )?(Python: )?(\w+(Error|Exception): )?", "", text) or text


def _context_for(context_or_scene):
    if isinstance(context_or_scene, bpy.types.Scene):
        scene = context_or_scene
        return bpy.context.temp_override(scene=scene, view_layer=scene.view_layers[0],
                                         collection=scene.collection)
    return context_or_scene.temp_override()


def import_mocap(context_or_scene, paths, report=console.report):
    """Import mocap files (.bvh, .fbx) into a scene; returns the new armature objects.

    BVH: units from the skeleton's size (``BvhHeader.scale``), Y up converted to Z up, Euler
    rotations as in the file. The first import into a scene without armatures sets the
    scene's frame rate to the file's and its frame range to the action's; later ones are
    rescaled to the scene's rate and extend the range. FBX: Blender's importer with animation,
    the file's own bone axes. With no character set, the roles are guessed on the first new
    armature. Every file is checked first; on any error nothing stays imported and the
    scene settings are restored (SwordBlockError naming the file).
    """
    paths = [os.fspath(p) for p in paths]
    if not paths:
        raise SwordBlockError("No mocap file given")
    for path in paths:
        name = os.path.basename(path)
        ext = os.path.splitext(path)[1].lower()
        if ext not in EXTENSIONS:
            raise SwordBlockError(f"'{name}' is not a mocap file SwordBlock imports (.bvh, .fbx)")
        if not os.path.isfile(path):
            raise SwordBlockError(f"Mocap file not found: {path}")
        if ext == ".bvh":
            read_bvh_header(path)
    with _context_for(context_or_scene):
        context = bpy.context
        scene = context.scene
        settings = (scene.render.fps, scene.render.fps_base, scene.frame_start, scene.frame_end,
                    scene.frame_current)
        active = context.view_layer.objects.active
        first = not any(o.type == 'ARMATURE' for o in scene.objects)
        before = _snapshot()
        armatures = []
        try:
            for path in paths:
                armatures += _import_one(context, path, first and not armatures, report)
        except Exception as err:
            if context.mode != 'OBJECT':
                bpy.ops.object.mode_set(mode='OBJECT')
            _remove_new(before)
            (scene.render.fps, scene.render.fps_base, scene.frame_start, scene.frame_end,
             current) = settings
            scene.frame_set(current)
            context.view_layer.objects.active = active
            if isinstance(err, SwordBlockError):
                raise
            raise SwordBlockError(
                f"Could not import '{os.path.basename(path)}': {_importer_error(err)}"
            ) from err
        if scene.swordblock.armature is None and armatures:
            try:
                roles.auto_assign(scene, armatures[0], report=report)
            except SwordBlockError as err:
                report({'WARNING'}, str(err))
    return armatures


class SWORDBLOCK_OT_import_mocap(bpy.types.Operator, ImportHelper):
    """Import BVH or FBX motion capture (several files at once) in metres at the file's frame
    rate, and guess the roles"""

    bl_idname = "swordblock.import_mocap"
    bl_label = "Import Mocap"
    bl_options = {'REGISTER', 'UNDO'}

    filter_glob: StringProperty(default="*.bvh;*.fbx", options={'HIDDEN'})
    files: CollectionProperty(type=bpy.types.OperatorFileListElement,
                              options={'HIDDEN', 'SKIP_SAVE'})
    directory: StringProperty(subtype='DIR_PATH', options={'HIDDEN', 'SKIP_SAVE'})

    def execute(self, context):
        names = [f.name for f in self.files if f.name]
        paths = [os.path.join(self.directory, n) for n in names] if names else [self.filepath]
        try:
            armatures = import_mocap(context, paths, report=self.report)
        except SwordBlockError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Imported {len(armatures)} armature(s)")
        return {'FINISHED'}


CLASSES = (SWORDBLOCK_OT_import_mocap,)
