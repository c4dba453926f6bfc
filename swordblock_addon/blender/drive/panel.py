"""The Preview section of the SwordBlock tab: the model, the previews and the bake."""

import os

import bpy

from ...core.model.file import bundled_model_path
from ..panel import Section
from .handlers import playback_drive
from .operators import (
    SWORDBLOCK_OT_preview_interactive,
    SWORDBLOCK_OT_preview_playback,
    SWORDBLOCK_OT_use_bundled_model,
)


class SWORDBLOCK_PT_preview(Section, bpy.types.Panel):
    """Drive the character from the attacker sword, and bake it"""

    bl_label = "Preview"
    bl_idname = "SWORDBLOCK_PT_preview"

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        row = layout.row(align=True)
        row.prop(scene.swordblock, "model_path", text="Model")
        if os.path.isfile(bundled_model_path()):
            row.operator(SWORDBLOCK_OT_use_bundled_model.bl_idname, text="", icon='PACKAGE')
        drive = playback_drive(scene)
        running = drive is not None
        layout.operator(SWORDBLOCK_OT_preview_playback.bl_idname, depress=running,
                        text="Stop Playback Preview" if running else "Playback Preview",
                        icon='PAUSE' if running else 'PLAY')
        if running and drive.messages:
            layout.label(text=f"{len(drive.messages)} unsafe predictions held", icon='ERROR')
        layout.prop(scene.swordblock, "contact")
        layout.operator(SWORDBLOCK_OT_preview_interactive.bl_idname, icon='HAND')
        layout.operator("swordblock.bake", icon='ACTION')


CLASSES = (SWORDBLOCK_PT_preview,)
