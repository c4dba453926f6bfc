"""The SwordBlock tab of the 3D viewport's sidebar: the main panel and its Roles and Data
sections (the other sections are drawn by their own modules, as sub-panels of the main one)."""

import bpy

from ..core.motion import canonical
from .scene.mapped import is_canonical
from .setup import roles


class Tab:
    """Where SwordBlock's panels live: the 3D viewport's sidebar, tab SwordBlock."""

    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "SwordBlock"


class Section(Tab):
    """A section of the main panel (closed at first); other modules' sections use it too."""

    bl_parent_id = "SWORDBLOCK_PT_main"
    bl_options = {'DEFAULT_CLOSED'}


class SWORDBLOCK_PT_main(Tab, bpy.types.Panel):
    """Sword-fighting mocap to a character that blocks by itself"""

    bl_idname = "SWORDBLOCK_PT_main"
    bl_label = "SwordBlock"

    def draw(self, context):
        s = context.scene.swordblock
        arm = s.armature
        self.layout.label(text=f"Character: {arm.name}" if arm else "No character yet",
                          icon='ARMATURE_DATA')


class SWORDBLOCK_UL_joints(bpy.types.UIList):
    """Feature joints: each row a bone of the character armature."""

    def draw_item(self, context, layout, _data, item, _icon, _active_data, _active_prop,
                  _index=0, _flt_flag=0):
        arm = context.scene.swordblock.armature
        if arm is not None and arm.type == 'ARMATURE':
            layout.prop_search(item, "name", arm.data, "bones", text="", icon='BONE_DATA')
        else:
            layout.prop(item, "name", text="", emboss=False, icon='BONE_DATA')


class SWORDBLOCK_UL_mapping(bpy.types.UIList):
    """The bone mapping: each row a canonical joint and the character's bone for it, red
    where a joint the model needs has none or the armature lacks the bone."""

    def draw_item(self, context, layout, _data, item, _icon, _active_data, _active_prop,
                  _index=0, _flt_flag=0):
        arm = context.scene.swordblock.armature
        bones = arm.data.bones if arm is not None and arm.type == 'ARMATURE' else None
        row = layout.row()
        row.alert = (item.name in canonical.REQUIRED and not item.bone) or bool(
            item.bone and bones is not None and item.bone not in bones)
        split = row.split(factor=0.42)
        split.label(text=item.name)
        if bones is not None:
            split.prop_search(item, "bone", arm.data, "bones", text="", icon='BONE_DATA')
        else:
            split.prop(item, "bone", text="")


def _draw_mapping(layout, scene):
    s = scene.swordblock
    if s.armature is None or s.armature.type != 'ARMATURE' or is_canonical(s.armature):
        return
    layout.label(text="Bone mapping (canonical joint: bone)")
    if not len(s.mapping):
        layout.label(text="No mapping yet: Auto Roles guesses one", icon='INFO')
        return
    layout.template_list("SWORDBLOCK_UL_mapping", "", s, "mapping", s, "mapping_index", rows=6)
    problem = canonical.mapping_problem(roles.read_mapping(scene),
                                        set(s.armature.data.bones.keys()))
    if problem:
        col = layout.column()
        col.alert = True
        col.label(text=problem, icon='ERROR')


def _bone_field(layout, s, prop):
    arm = s.armature
    if arm is not None and arm.type == 'ARMATURE':
        layout.prop_search(s, prop, arm.data, "bones")
    else:
        layout.prop(s, prop)


def _draw_sword(layout, sword, label):
    box = layout.box()
    box.label(text=label, icon='MOD_SIMPLIFY')
    box.prop(sword, "kind", expand=True)
    box.prop(sword, "object", text="Armature" if sword.kind == 'BONE' else "Object")
    if sword.kind == 'BONE':
        obj = sword.object
        if obj is not None and obj.type == 'ARMATURE':
            box.prop_search(sword, "bone", obj.data, "bones")
        else:
            box.prop(sword, "bone")
    box.prop(sword, "length")
    return box


class SWORDBLOCK_PT_roles(Section, bpy.types.Panel):
    """Which armature is the character, its feature joints and role bones, and the swords"""

    bl_label = "Roles"
    bl_options = set()

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        s = scene.swordblock
        row = layout.row(align=True)
        row.prop(s, "armature")
        row.operator("swordblock.auto_roles", text="", icon='AUTO')

        layout.label(text=f"Feature joints ({len(s.joints)})")
        row = layout.row()
        row.template_list("SWORDBLOCK_UL_joints", "", s, "joints", s, "joints_index", rows=5)
        col = row.column(align=True)
        col.operator("swordblock.joint_add", text="", icon='ADD')
        col.operator("swordblock.joint_remove", text="", icon='REMOVE')

        col = layout.column(align=True)
        for prop in ("left_foot", "right_foot", "centre", "hand"):
            _bone_field(col, s, prop)

        _draw_mapping(layout, scene)
        _draw_sword(layout, s.sword, "Character sword").operator("swordblock.add_sword_to_hand")
        _draw_sword(layout, s.attacker, "Attacker sword").operator(
            "swordblock.add_attacker_sword")

        missing = roles.problems(scene)
        if missing:
            col = layout.column(align=True)
            col.alert = True
            for text in missing:
                col.label(text=text, icon='ERROR')
        else:
            layout.label(text="Roles complete", icon='CHECKMARK')


class SWORDBLOCK_PT_data(Section, bpy.types.Panel):
    """Mocap in, training features out"""

    bl_label = "Data"
    bl_options = set()

    def draw(self, context):
        layout = self.layout
        s = context.scene.swordblock
        layout.operator("swordblock.import_mocap", icon='IMPORT')
        layout.prop(s, "fps")
        layout.operator("swordblock.export_dataset", icon='EXPORT')


CLASSES = (SWORDBLOCK_PT_main, SWORDBLOCK_UL_joints, SWORDBLOCK_UL_mapping, SWORDBLOCK_PT_roles,
           SWORDBLOCK_PT_data)
