"""Import mocap (BVH, FBX; several files at once) through Blender's own importers, with
SwordBlock's defaults: metres, the source frame rate, the frame range of the action, and the
roles guessed when the scene has none. A failed import leaves the scene as it was."""

import math
import os
import re

import bpy
from bpy.props import CollectionProperty, StringProperty
from bpy_extras.io_utils import ImportHelper, axis_conversion
from mathutils import Vector

from ...core import console
from ...core.errors import SwordBlockError
from ...core.motion import canonical
from ...core.motion.bvh import MOCAP_EXTENSIONS, read_bvh_header
from . import roles

_DATA = ("objects", "armatures", "actions", "meshes", "materials", "images", "collections",
         "cameras", "lights", "curves", "node_groups", "textures")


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
    elif ext in (".gltf", ".glb"):
        bpy.ops.import_scene.gltf(filepath=path)
        note = f"{scene.render.fps / scene.render.fps_base:g} fps"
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


def import_mocap(context_or_scene, paths, report=console.report, swords=False):
    """Import mocap files (.bvh, .fbx) into a scene; returns the new armature objects.

    BVH: units from the skeleton's size (``BvhHeader.scale``), Y up converted to Z up, Euler
    rotations as in the file. The first import into a scene without armatures sets the
    scene's frame rate to the file's and its frame range to the action's; later ones are
    rescaled to the scene's rate and extend the range. FBX: Blender's importer with animation,
    the file's own bone axes. With no character set, the roles are guessed on the first new
    armature. Every file is checked first; on any error nothing stays imported and the
    scene settings are restored (SwordBlockError naming the file). With ``swords``, a rig
    whose roles were guessed gets its swords too (``roles.arm_swords``).
    """
    paths = [os.fspath(p) for p in paths]
    if not paths:
        raise SwordBlockError("No mocap file given")
    for path in paths:
        name = os.path.basename(path)
        ext = os.path.splitext(path)[1].lower()
        if ext not in MOCAP_EXTENSIONS:
            raise SwordBlockError(f"'{name}' is not a mocap file SwordBlock imports "
                                  "(.bvh, .fbx, .gltf, .glb)")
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
            else:
                if swords:
                    roles.arm_swords(scene, report=report)
    return armatures


def import_scene(paths, out, *, report=console.report):
    """The ``import`` command: a fresh scene, the mocap files imported (``import_mocap``,
    roles and the bone mapping guessed), the rig's own sword found or one added to the
    sword hand, an attacker sword added, saved as ``out``, ready for ``strikes`` and
    ``bake``. SwordBlockError (nothing written) when the first rig is not a humanoid."""
    from ...core.files import check_writable
    from ..scene.blendfile import save_blend
    check_writable(out, "--out")
    if not os.fspath(out).lower().endswith(".blend"):
        raise SwordBlockError(f"--out must be a .blend file, not '{out}'")
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    armatures = import_mocap(scene, paths, report=report, swords=True)
    if scene.swordblock.armature is None:
        names = [b.name for b in armatures[0].data.bones]
        parents = [b.parent.name if b.parent else None for b in armatures[0].data.bones]
        raise SwordBlockError(f"'{armatures[0].name}' is refused: "
                              f"{canonical.humanoid_problem(names, parents) or 'no roles'}")
    save_blend(out)
    report({'INFO'}, f"SwordBlock: wrote {out}")
    return scene


class SWORDBLOCK_OT_import_mocap(bpy.types.Operator, ImportHelper):
    """Import BVH or FBX motion capture (several files at once) in metres at the file's frame
    rate, and guess the roles"""

    bl_idname = "swordblock.import_mocap"
    bl_label = "Import Mocap"
    bl_options = {'REGISTER', 'UNDO'}

    filter_glob: StringProperty(default="*.bvh;*.fbx;*.gltf;*.glb", options={'HIDDEN'})
    files: CollectionProperty(type=bpy.types.OperatorFileListElement,
                              options={'HIDDEN', 'SKIP_SAVE'})
    directory: StringProperty(subtype='DIR_PATH', options={'HIDDEN', 'SKIP_SAVE'})

    def execute(self, context):
        names = [f.name for f in self.files if f.name]
        paths = [os.path.join(self.directory, n) for n in names] if names else [self.filepath]
        try:
            armatures = import_mocap(context, paths, report=self.report, swords=True)
        except SwordBlockError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Imported {len(armatures)} armature(s)")
        return {'FINISHED'}


CLASSES = (SWORDBLOCK_OT_import_mocap,)
