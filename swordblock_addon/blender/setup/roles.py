"""Roles: read and check the scene's roles into frozen params, guess them from bone names,
and add sword objects (to the character's hand, and for the attacker).

A sword object has its origin at the hilt, local +Y along the blade and local X as the flat
side's normal (the blade is thin along X and wide along Z).
"""

from dataclasses import dataclass

import bpy
from bpy.props import FloatProperty
from mathutils import Matrix, Vector

from ...core import console
from ...core.errors import SwordBlockError
from ...core.generate import sparring
from ...core.motion import canonical, rig_names
from ..reporting import run_reported

SCALE_TOLERANCE = 1e-4
MIN_JOINTS = 3
BLADE_LENGTH_KEY = "swordblock_blade_length"   # custom property of the swords SwordBlock adds
_ROLE_LABELS = (("left_foot", "Left foot"), ("right_foot", "Right foot"), ("centre", "Centre"),
                ("hand", "Sword hand"))


@dataclass(frozen=True)
class SwordParams:
    """A sword: ``kind`` 'OBJECT' (origin hilt, local +Y blade, local X flat normal) or
    'BONE' (head hilt, tail tip); ``object`` the object's name (for a bone: its armature);
    ``bone`` the bone name ('' for objects); ``length`` the blade length, resolved (> 0)."""

    kind: str
    object: str
    bone: str
    length: float


@dataclass(frozen=True)
class RoleParams:
    """The scene's roles, checked.

    ``joints``: feature joint names, parents first; ``parents``: index of each joint's
    nearest feature ancestor (-1 none); ``roles``: role name (core.take.ROLE_NAMES) -> joint
    index; ``fps``: the model frame rate; ``mapping``: canonical joint -> bone name or
    None (the mapping rows, empty when none is set).
    """

    armature: str
    joints: tuple
    parents: tuple
    roles: dict
    sword: SwordParams
    attacker: SwordParams
    fps: float
    mapping: dict = None


def _bone_lists(armature):
    bones = armature.data.bones
    names = [b.name for b in bones]
    parents = [b.parent.name if b.parent else None for b in bones]
    return names, parents


def _sword_problems(label, sword):
    obj = sword.object
    if obj is None:
        return [f"The {label} is not set: pick an object or a bone"]
    if sword.kind == 'BONE':
        if obj.type != 'ARMATURE':
            return [f"The {label} is a bone, but '{obj.name}' is not an armature"]
        if not sword.bone:
            return [f"The {label}'s bone is not set (armature '{obj.name}')"]
        if sword.bone not in obj.data.bones:
            return [f"The {label}'s bone '{sword.bone}' is not in armature '{obj.name}'"]
    elif sword.length <= 0 and obj.dimensions.y <= 0:
        return [f"The {label} '{obj.name}' has no length: set Length or give it a Y extent"]
    return []


def problems(scene):
    """Everything that keeps the roles from being read, as user-facing messages ([] = ok)."""
    s = scene.swordblock
    arm = s.armature
    out = []
    if arm is None:
        out.append("No character armature is set (SwordBlock > Roles, or Auto roles)")
    elif arm.type != 'ARMATURE':
        out.append(f"'{arm.name}' is not an armature")
    else:
        # The object's own scale too: the world matrix lags behind until the next update.
        scales = (arm.matrix_world.to_scale(), arm.scale * arm.delta_scale)
        scale = next((v for v in scales if max(v) - min(v) > SCALE_TOLERANCE), None)
        if scale is not None:
            out.append(
                f"Armature '{arm.name}' has a non-uniform scale ({scale.x:g}, {scale.y:g}, "
                f"{scale.z:g}); apply the scale or make it the same on every axis")
        bones = arm.data.bones
        joints = [j.name for j in s.joints]
        if "" in joints:
            out.append(f"Feature joint row {joints.index('') + 1} has no bone: pick one or "
                       "remove the row")
        unknown = [n for n in joints if n and n not in bones]
        if unknown:
            out.append(f"Feature joint bone '{unknown[0]}' is not in armature '{arm.name}'"
                       + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else ""))
        twice = sorted({n for n in joints if joints.count(n) > 1})
        if twice:
            out.append(f"Feature joint '{twice[0]}' is listed twice")
        if len(set(joints)) < MIN_JOINTS:
            out.append(f"Only {len(set(joints))} feature joints; at least {MIN_JOINTS} are needed")
        for key, label in _ROLE_LABELS:
            name = getattr(s, key)
            if not name:
                out.append(f"{label} bone is not set")
            elif name not in bones:
                out.append(f"{label} bone '{name}' is not in armature '{arm.name}'")
            elif name not in joints:
                out.append(f"{label} bone '{name}' is not a feature joint: add it to the list")
        if s.left_foot in bones and s.right_foot in bones:
            try:
                for hip in rig_names.hips(s.left_foot, s.right_foot, *_bone_lists(arm)):
                    if hip not in joints:
                        out.append(f"Hip bone '{hip}' (the leg's top, for the root frame) is not "
                                   "a feature joint: add it to the list")
            except SwordBlockError as err:
                out.append(str(err))
    out += _sword_problems("character sword", s.sword)
    out += _sword_problems("attacker sword", s.attacker)
    return out


def _sword_params(sword):
    """The role's SwordParams. A Length of 0 falls back to: a bone's length; for a sword
    SwordBlock made, its stored blade length (``BLADE_LENGTH_KEY``, hilt to tip, in the
    mesh's units) times the object's world Y scale; for any other object its Y dimension,
    which is the whole bounding box along Y: right only when the origin is at the hilt and
    nothing (grip, pommel) reaches below it; set Length for other swords."""
    obj = sword.object
    if sword.kind == 'BONE':
        length = sword.length if sword.length > 0 else obj.data.bones[sword.bone].length
        return SwordParams('BONE', obj.name, sword.bone, float(length))
    if sword.length > 0:
        length = sword.length
    elif obj.get(BLADE_LENGTH_KEY, 0) > 0:
        length = obj[BLADE_LENGTH_KEY] * obj.matrix_world.col[1].xyz.length
    else:
        length = obj.dimensions.y
    return SwordParams('OBJECT', obj.name, "", float(length))


def read_roles(scene):
    """The scene's roles as RoleParams; SwordBlockError naming the first problem."""
    found = problems(scene)
    if found:
        raise SwordBlockError(found[0])
    s = scene.swordblock
    arm = s.armature
    names, parents = _bone_lists(arm)
    listed = {j.name for j in s.joints}
    joints = tuple(names[i] for i in rig_names.hierarchy_order(names, parents)
                   if names[i] in listed)
    hip_l, hip_r = rig_names.hips(s.left_foot, s.right_foot, names, parents)
    index = {n: k for k, n in enumerate(joints)}
    roles = {"left_foot": index[s.left_foot], "right_foot": index[s.right_foot],
             "left_hip": index[hip_l], "right_hip": index[hip_r],
             "centre": index[s.centre], "hand": index[s.hand]}
    return RoleParams(arm.name, joints, rig_names.feature_parents(names, parents, joints), roles,
                      _sword_params(s.sword), _sword_params(s.attacker), float(s.fps),
                      read_mapping(scene))


def read_mapping(scene):
    """The scene's bone mapping {canonical joint: bone or None} ({} when none is set)."""
    return {row.name: (row.bone or None) for row in scene.swordblock.mapping}


def set_mapping(scene, mapping):
    """Store ``mapping`` {canonical joint: bone or None} as the scene's mapping rows, in the
    canonical joint order."""
    rows = scene.swordblock.mapping
    rows.clear()
    for joint in canonical.JOINT_NAMES:
        row = rows.add()
        row.name, row.bone = joint, mapping.get(joint) or ""


def auto_assign(scene, armature, report=console.report):
    """Fill the scene's roles (armature, feature joints, feet, centre, hand) from the bone
    names of ``armature``; returns the ``rig_names.RigGuess``. Raises SwordBlockError (and
    changes nothing) when no bone name is recognised."""
    if armature is None or armature.type != 'ARMATURE':
        raise SwordBlockError("Auto roles needs an armature: select one or set Character")
    bones = armature.data.bones
    names, parents = _bone_lists(armature)
    guess = rig_names.guess(names, parents, heads=[tuple(b.head_local) for b in bones],
                            deform=[b.use_deform for b in bones])
    if not guess.joints:
        raise SwordBlockError(
            f"No bone of '{armature.name}' has a known name; pick the feature joints and roles "
            "by hand")
    not_humanoid = canonical.humanoid_problem(names, parents)
    if not_humanoid:
        raise SwordBlockError(f"Armature '{armature.name}' is refused: {not_humanoid}")
    mapping = canonical.guess_mapping(names, parents, heads=[tuple(b.head_local) for b in bones],
                                      deform=[b.use_deform for b in bones])
    s = scene.swordblock
    s.armature = armature
    s.joints.clear()
    for name in guess.joints:
        s.joints.add().name = name
    s.joints_index = 0
    set_mapping(scene, mapping)
    missing = []
    for key, label in _ROLE_LABELS:
        value = getattr(guess, key)
        setattr(s, key, value or "")
        if value is None:
            missing.append(label.lower())
    report({'INFO'}, f"'{armature.name}': {len(guess.joints)} feature joints, feet "
                     f"{guess.left_foot}/{guess.right_foot}, centre {guess.centre}, "
                     f"hand {guess.hand}; {sum(1 for b in mapping.values() if b)} of "
                     f"{len(mapping)} canonical joints mapped")
    problem = canonical.mapping_problem(mapping)
    if problem:
        report({'WARNING'}, problem)
    if missing:
        report({'WARNING'}, f"Not recognised, set by hand: {', '.join(missing)}")
    return guess


# --- sword objects --------------------------------------------------------------------------

def _box(verts, faces, x, y, z):
    """Append an axis-aligned box (x, y, z: (min, max) pairs)."""
    base = len(verts)
    verts += [(x[i & 1], y[(i >> 1) & 1], z[(i >> 2) & 1]) for i in range(8)]
    faces += [tuple(base + k for k in f) for f in
              ((0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5))]


def blade_mesh(name, length):
    """A sword mesh in metres: hilt (crossguard) at the origin, blade along +Y up to
    ``length``, thin along X (the flat's normal), wide along Z; grip and pommel along -Y
    (so its Y dimension is 19.5 cm more than the blade: see ``_new_sword``)."""
    verts, faces = [], []
    t, w, taper = 0.0035, 0.022, min(0.15, 0.25 * length)
    y0, y1 = 0.02, length - taper
    base = len(verts)
    verts += [(sx * t, y, sz * w) for y in (y0, y1) for sx, sz in ((-1, -1), (1, -1), (1, 1),
                                                                  (-1, 1))]
    verts.append((0.0, length, 0.0))
    tip = base + 8
    faces += [(base + a, base + b, base + 4 + b, base + 4 + a)
              for a, b in ((0, 1), (1, 2), (2, 3), (3, 0))]
    faces += [(base + 4 + a, base + 4 + b, tip) for a, b in ((0, 1), (1, 2), (2, 3), (3, 0))]
    faces.append((base + 3, base + 2, base + 1, base))
    _box(verts, faces, (-0.012, 0.012), (0.0, 0.025), (-0.11, 0.11))      # crossguard
    _box(verts, faces, (-0.013, 0.013), (-0.16, 0.0), (-0.014, 0.014))    # grip
    _box(verts, faces, (-0.022, 0.022), (-0.195, -0.16), (-0.022, 0.022))  # pommel
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    mesh.validate()
    mesh.update()
    return mesh


def _new_sword(name, length):
    """A sword object on a new blade mesh, its blade length (hilt to tip, mesh units) kept
    in the custom property ``BLADE_LENGTH_KEY``."""
    obj = bpy.data.objects.new(name, blade_mesh(name, length))
    obj[BLADE_LENGTH_KEY] = float(length)
    return obj


def _link(scene, obj, near=None):
    collection = near.users_collection[0] if near is not None and near.users_collection \
        else scene.collection
    collection.objects.link(obj)


def _pose_heads(armature):
    """Armature-space pose head of every bone, by name."""
    return {pb.name: Vector(pb.head) for pb in armature.pose.bones}


def _character_axes(scene, armature):
    """World (origin, right, forward) of the character from its feet and hips in the
    current pose; without feet roles, the armature's own -X as right and -Y as forward."""
    s = scene.swordblock
    mw = armature.matrix_world
    heads = _pose_heads(armature)
    up = Vector((0.0, 0.0, 1.0))
    right = mw.to_3x3() @ Vector((-1.0, 0.0, 0.0))
    origin = mw.translation.copy()
    if s.armature == armature and s.left_foot in heads and s.right_foot in heads:
        try:
            hip_l, hip_r = rig_names.hips(s.left_foot, s.right_foot, *_bone_lists(armature))
            right = mw @ heads[hip_r] - mw @ heads[hip_l]
            origin = (mw @ heads[s.left_foot] + mw @ heads[s.right_foot]) / 2
        except SwordBlockError:
            pass
    right = right - right.dot(up) * up
    if right.length < 1e-8:
        right = Vector((-1.0, 0.0, 0.0))
    right.normalize()
    return origin, right, up.cross(right)


def _blade_direction(scene, armature, bone):
    """Armature-space (rest) direction in which the blade leaves the fist: perpendicular to
    the hand bone, toward the thumb side (from the pinky knuckle to the index knuckle, or
    toward the thumb's root); for a hand without fingers, the character's forward direction
    in the current pose, carried into the hand's rest frame."""
    head, axis = bone.head_local, (bone.tail_local - bone.head_local).normalized()
    parts = {}
    for child in bone.children_recursive:
        for w in rig_names.words(child.name):
            key = {"little": "pinky"}.get(w, w)
            if key in ("index", "pinky", "thumb") and key not in parts:
                parts[key] = child.head_local
    if "index" in parts and "pinky" in parts:
        radial = parts["index"] - parts["pinky"]
    elif "thumb" in parts:
        radial = parts["thumb"] - head
    else:
        _origin, _right, forward = _character_axes(scene, armature)
        pose = armature.pose.bones[bone.name].matrix.to_3x3().normalized()
        local = pose.transposed() @ (armature.matrix_world.to_3x3().inverted() @ forward)
        radial = bone.matrix_local.to_3x3().normalized() @ local
    radial = radial - radial.dot(axis) * axis
    if radial.length < 1e-8:
        radial = bone.matrix_local.to_3x3() @ Vector((0.0, 0.0, 1.0))
    return radial.normalized()


def _sword_basis(y_axis, z_axis, origin, scale):
    y = y_axis.normalized()
    z = (z_axis - z_axis.dot(y) * y).normalized()
    x = y.cross(z)
    m = Matrix.Identity(4)
    for r in range(3):
        m[r][0], m[r][1], m[r][2], m[r][3] = x[r] * scale, y[r] * scale, z[r] * scale, origin[r]
    return m


def add_sword_to_hand(scene, armature=None, hand_bone=None, length=0.9, report=console.report):
    """Create a blade mesh held in ``hand_bone`` of ``armature`` (default: the scene's
    character and sword hand), parented to the bone, and make it the character sword.

    The hilt (object origin, at the crossguard) sits just outside the fist where the
    generated character holds its sword (the grip the bundled model knows,
    ``sparring.GRIP``): 6 cm along the hand bone (at most two thirds of it), 5 cm toward
    the thumb side, 2.5 cm toward the palm; the blade
    (+Y) leaves the fist on the thumb side, perpendicular to the hand bone; the edge faces
    along the hand bone (local Z), so local X, the flat's normal, is across the palm.
    Returns the new object.
    """
    s = scene.swordblock
    armature = armature or s.armature
    hand_bone = hand_bone or s.hand
    if armature is None or armature.type != 'ARMATURE':
        raise SwordBlockError("Add sword to hand needs the character armature")
    if not hand_bone:
        raise SwordBlockError("The sword hand bone is not set")
    if hand_bone not in armature.data.bones:
        raise SwordBlockError(f"Hand bone '{hand_bone}' is not in armature '{armature.name}'")
    if length <= 0:
        raise SwordBlockError("The sword length must be positive")
    bone = armature.data.bones[hand_bone]
    scale = armature.matrix_world.to_scale()
    unit = 1.0 / max(sum(scale) / 3, 1e-12)  # metres in armature units
    blade = _blade_direction(scene, armature, bone)
    axis = bone.tail_local - bone.head_local
    along, thumb, palm = (abs(v) * unit for v in sparring.GRIP[[1, 0, 2]])
    along = min(0.67 * axis.length, along)      # a fingertip tail is too far out
    hilt = bone.head_local + axis.normalized() * along + blade * thumb \
        + blade.cross(axis.normalized()) * palm
    rest = _sword_basis(blade, axis, hilt, unit)
    tail_frame = bone.matrix_local @ Matrix.Translation((0.0, bone.length, 0.0))

    obj = _new_sword("SwordBlock sword", length)
    _link(scene, obj, armature)
    obj.parent = armature
    obj.parent_type = 'BONE'
    obj.parent_bone = hand_bone
    obj.matrix_parent_inverse = Matrix.Identity(4)
    obj.matrix_basis = tail_frame.inverted() @ rest
    s.sword.kind = 'OBJECT'
    s.sword.object = obj
    s.sword.bone = ""
    s.sword.length = length
    report({'INFO'}, f"Added '{obj.name}' ({length:g} m) to hand bone '{hand_bone}'")
    return obj


def add_attacker_sword(scene, length=0.9, distance=1.3, report=console.report):
    """Create an unparented sword object for the attacker and assign it. With a character
    armature set, the hilt is ``distance`` metres in front of the character at the centre
    bone's height (else at 1.3 m height in front of the world origin, facing -Y), the blade
    raised over the character; animate it with keys or constraints. Returns the object."""
    if length <= 0:
        raise SwordBlockError("The sword length must be positive")
    s = scene.swordblock
    arm = s.armature if s.armature is not None and s.armature.type == 'ARMATURE' else None
    up = Vector((0.0, 0.0, 1.0))
    if arm is not None:
        origin, right, forward = _character_axes(scene, arm)
        heads = _pose_heads(arm)
        height = (arm.matrix_world @ heads[s.centre]).z if s.centre in heads else origin.z + 1.3
    else:
        origin, right, forward = Vector((0, 0, 0)), Vector((-1, 0, 0)), Vector((0, -1, 0))
        height = 1.3
    hilt = origin + forward * distance
    hilt.z = height
    blade = (up * 0.8 - forward * 0.6).normalized()
    obj = _new_sword("SwordBlock attacker sword", length)
    _link(scene, obj, arm)
    obj.matrix_world = _sword_basis(blade, right.cross(blade), hilt, 1.0)
    s.attacker.kind = 'OBJECT'
    s.attacker.object = obj
    s.attacker.bone = ""
    s.attacker.length = length
    report({'INFO'}, f"Added attacker sword '{obj.name}' ({length:g} m)")
    return obj


# --- finding the rig's own sword ------------------------------------------------------------

_WEAPON_WORDS = {"sword", "blade", "weapon", "katana", "prop"}


def _hand_bones(armature, hand):
    bone = armature.data.bones[hand]
    return {bone.name} | {b.name for b in bone.children_recursive}


def find_sword(armature, hand):
    """The sword the rig already has, as (kind, object, bone) or None: a bone named like a
    weapon under the hand (a tip joint at the end of its parent, as the Reallusion fighter's
    ``sword``, makes the parent the sword: head hilt, tail tip), else an object parented to
    a bone of the hand."""
    held = _hand_bones(armature, hand)
    for bone in armature.data.bones:
        if bone.name not in held or not _WEAPON_WORDS & set(rig_names.words(bone.name)):
            continue
        parent = bone.parent
        if parent is not None and not bone.children and \
                (parent.tail_local - bone.head_local).length < 1e-4 * max(parent.length, 1e-6):
            return 'BONE', armature, parent.name
        if bone.length > 0.2 / max(armature.matrix_world.to_scale()):
            return 'BONE', armature, bone.name
    for obj in armature.children:
        if obj.parent_type == 'BONE' and obj.parent_bone in held and obj.type in ('MESH', 'EMPTY'):
            return 'OBJECT', obj, ""
    return None


def arm_swords(scene, length=0.9, report=console.report):
    """The character's sword: the rig's own (``find_sword``), else one added to the sword
    hand; an attacker sword unless one is set."""
    s = scene.swordblock
    found = find_sword(s.armature, s.hand) if s.armature is not None and s.hand else None
    if found is not None:
        kind, obj, bone = found
        s.sword.kind, s.sword.object, s.sword.bone, s.sword.length = kind, obj, bone, 0.0
        report({'INFO'}, f"Using the rig's own sword: {obj.name}" + (f" bone '{bone}'" if bone
                                                                      else ""))
    elif s.armature is not None and s.hand:
        add_sword_to_hand(scene, length=length, report=report)
    if s.attacker.object is None:
        add_attacker_sword(scene, length=length, report=report)


# --- operators ------------------------------------------------------------------------------

class SWORDBLOCK_OT_auto_roles(bpy.types.Operator):
    """Guess feature joints, feet, centre and sword hand from the armature's bone names"""

    bl_idname = "swordblock.auto_roles"
    bl_label = "Auto Roles"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        if _target_armature(context) is None:
            cls.poll_message_set("Select an armature or set the character armature")
            return False
        return True

    def execute(self, context):
        return run_reported(self, lambda: auto_assign(context.scene, _target_armature(context),
                                                      report=self.report))


def _target_armature(context):
    obj = context.active_object
    if obj is not None and obj.type == 'ARMATURE':
        return obj
    arm = context.scene.swordblock.armature
    return arm if arm is not None and arm.type == 'ARMATURE' else None


class SWORDBLOCK_OT_add_sword_to_hand(bpy.types.Operator):
    """Add a sword mesh held in the sword hand and make it the character sword"""

    bl_idname = "swordblock.add_sword_to_hand"
    bl_label = "Add Sword to Hand"
    bl_options = {'REGISTER', 'UNDO'}

    length: FloatProperty(name="Length", default=0.9, min=0.05, soft_max=2.0, unit='LENGTH')

    @classmethod
    def poll(cls, context):
        s = context.scene.swordblock
        if s.armature is None or not s.hand:
            cls.poll_message_set("Set the character armature and the sword hand first")
            return False
        return True

    def execute(self, context):
        return run_reported(self, lambda: add_sword_to_hand(context.scene, length=self.length,
                                                            report=self.report))


class SWORDBLOCK_OT_add_attacker_sword(bpy.types.Operator):
    """Add a sword object in front of the character and make it the attacker sword"""

    bl_idname = "swordblock.add_attacker_sword"
    bl_label = "Add Attacker Sword"
    bl_options = {'REGISTER', 'UNDO'}

    length: FloatProperty(name="Length", default=0.9, min=0.05, soft_max=2.0, unit='LENGTH')

    def execute(self, context):
        return run_reported(self, lambda: add_attacker_sword(context.scene, length=self.length,
                                                             report=self.report))


class SWORDBLOCK_OT_joint_add(bpy.types.Operator):
    """Add a feature joint: the armature's active bone, or an empty row to pick a bone in"""

    bl_idname = "swordblock.joint_add"
    bl_label = "Add Feature Joint"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        arm = context.scene.swordblock.armature
        if arm is None or arm.type != 'ARMATURE':
            cls.poll_message_set("Set the character armature first")
            return False
        return True

    def execute(self, context):
        s = context.scene.swordblock
        active = s.armature.data.bones.active
        listed = {j.name for j in s.joints}
        name = active.name if active is not None and active.name not in listed else ""
        s.joints.add().name = name
        s.joints_index = len(s.joints) - 1
        self.report({'INFO'}, f"Added feature joint '{name}'" if name
                    else "Added an empty feature joint: pick its bone in the list")
        return {'FINISHED'}


class SWORDBLOCK_OT_joint_remove(bpy.types.Operator):
    """Remove the selected feature joint"""

    bl_idname = "swordblock.joint_remove"
    bl_label = "Remove Feature Joint"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        s = context.scene.swordblock
        if not 0 <= s.joints_index < len(s.joints):
            cls.poll_message_set("No feature joint selected")
            return False
        return True

    def execute(self, context):
        s = context.scene.swordblock
        name = s.joints[s.joints_index].name
        s.joints.remove(s.joints_index)
        s.joints_index = min(s.joints_index, len(s.joints) - 1)
        self.report({'INFO'}, f"Removed feature joint '{name}'")
        return {'FINISHED'}


CLASSES = (SWORDBLOCK_OT_auto_roles, SWORDBLOCK_OT_add_sword_to_hand,
           SWORDBLOCK_OT_add_attacker_sword, SWORDBLOCK_OT_joint_add, SWORDBLOCK_OT_joint_remove)
