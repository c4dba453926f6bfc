"""The scene's SwordBlock settings (``scene.swordblock``): the roles, and the one dataset and
model path that export, training, evaluation and preview share; stored in the .blend, so
they survive save and reload."""

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)


def _is_armature(_self, obj):
    return obj.type == 'ARMATURE'


class SWORDBLOCK_PG_joint(bpy.types.PropertyGroup):
    """One feature joint: a bone name of the character armature (``name``)."""


class SWORDBLOCK_PG_map(bpy.types.PropertyGroup):
    """One row of the bone mapping: canonical joint ``name`` <- the character's ``bone``
    ('' for none: a virtual joint)."""

    bone: StringProperty(name="Bone", description="The character's bone for this canonical "
                                                  "joint (empty: interpolated or rigid)")


class SWORDBLOCK_PG_sword(bpy.types.PropertyGroup):
    """A sword: an object (origin = hilt, local +Y = blade) or a bone (head hilt, tail tip)."""

    kind: EnumProperty(
        name="Kind",
        items=(('OBJECT', "Object", "An object whose origin is the hilt and local +Y the blade"),
               ('BONE', "Bone", "A bone whose head is the hilt and tail the tip")),
        default='OBJECT')
    object: PointerProperty(
        name="Object", type=bpy.types.Object,
        description="The sword object, or for a bone sword the armature that holds the bone")
    bone: StringProperty(name="Bone", description="The sword bone (kind Bone)")
    length: FloatProperty(
        name="Length", default=0.0, min=0.0, soft_max=2.0, unit='LENGTH',
        description="Blade length from hilt to tip; 0: a bone's length, the stored blade "
                    "length of a sword SwordBlock added, else the object's Y dimension "
                    "(its whole extent, grip included)")


class SWORDBLOCK_PG_settings(bpy.types.PropertyGroup):
    """Roles of the scene (which armature is the character and where the swords are) and its
    dataset and model files."""

    armature: PointerProperty(
        name="Character", type=bpy.types.Object, poll=_is_armature,
        description="The character's armature")
    joints: CollectionProperty(type=SWORDBLOCK_PG_joint, name="Feature joints")
    joints_index: IntProperty(name="Active joint", default=0)
    mapping: CollectionProperty(
        type=SWORDBLOCK_PG_map, name="Bone mapping",
        description="The character's bones for the canonical skeleton's joints")
    mapping_index: IntProperty(name="Active mapping row", default=0)
    left_foot: StringProperty(name="Left foot", description="Left foot bone (root frame)")
    right_foot: StringProperty(name="Right foot", description="Right foot bone (root frame)")
    centre: StringProperty(
        name="Centre", description="Bone for yaw, pitch and strike direction (chest or spine)")
    hand: StringProperty(name="Sword hand", description="The hand that holds the sword")
    sword: PointerProperty(type=SWORDBLOCK_PG_sword, name="Character sword")
    attacker: PointerProperty(type=SWORDBLOCK_PG_sword, name="Attacker sword")
    fps: FloatProperty(
        name="Model fps", default=30.0, min=1.0, max=240.0,
        description="Frame rate of the model; clips at other rates are resampled")
    dataset_path: StringProperty(
        name="Dataset", subtype='FILE_PATH',
        description="Dataset file (.npz): Export Dataset writes it, Training and Evaluate read it")
    model_path: StringProperty(
        name="Model", subtype='FILE_PATH',
        description="Model file (.onnx). Training writes it (empty: model.onnx beside the "
                    ".blend); Evaluate reads it; Preview reads it (empty: the bundled model)")
    contact: BoolProperty(
        name="Blade contact", default=True,
        description="A keyed attacker sword stops where it meets the character's blade and "
                    "rebounds (playback and bake; the bake keys the rebound on the attacker, "
                    "its own action kept in a muted NLA track)")


CLASSES = (SWORDBLOCK_PG_joint, SWORDBLOCK_PG_map, SWORDBLOCK_PG_sword, SWORDBLOCK_PG_settings)


def register():
    bpy.types.Scene.swordblock = PointerProperty(type=SWORDBLOCK_PG_settings)


def unregister():
    del bpy.types.Scene.swordblock
