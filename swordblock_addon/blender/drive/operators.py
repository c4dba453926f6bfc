"""The preview's operators: use the bundled model, playback preview, interactive preview."""

import os

import bpy

from ...core import console
from ...core.errors import SwordBlockError
from ...core.model.file import bundled_model_path
from ..reporting import run_reported
from .handlers import (
    interactive_drive,
    playback_drive,
    start_interactive,
    start_playback,
    stop_interactive,
    stop_playback,
)
from .live import load_model, scene_model_path


class SWORDBLOCK_OT_use_bundled_model(bpy.types.Operator):
    """Use the model that ships with SwordBlock"""

    bl_idname = "swordblock.use_bundled_model"
    bl_label = "Use Bundled Model"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        if not os.path.isfile(bundled_model_path()):
            cls.poll_message_set("This build of SwordBlock has no bundled model")
            return False
        return True

    def execute(self, context):
        context.scene.swordblock.model_path = bundled_model_path()
        return {'FINISHED'}


def _can_preview(cls, context):
    """poll() of the preview operators: the roles name both characters' swords and a model
    is set (or bundled)."""
    s = context.scene.swordblock
    if s.armature is None or s.attacker.object is None:
        cls.poll_message_set("Set the character and the attacker sword in Roles")
        return False
    if not context.scene.swordblock.model_path and not os.path.isfile(
            bundled_model_path()):
        cls.poll_message_set("Choose a model")
        return False
    return True


class SWORDBLOCK_OT_preview_playback(bpy.types.Operator):
    """Drive the character from the attacker sword's animation while the timeline plays or
    scrubs (click again to stop and restore the character)"""

    bl_idname = "swordblock.preview_playback"
    bl_label = "Playback Preview"

    @classmethod
    def poll(cls, context):
        return _can_preview(cls, context)

    def execute(self, context):
        scene = context.scene
        if playback_drive(scene) is not None:
            stop_playback(scene)
            self.report({'INFO'}, "Playback preview stopped; the character is restored")
            return {'FINISHED'}
        return run_reported(self, lambda: start_playback(
            scene, load_model(scene_model_path(scene)), report=console.report))


class SWORDBLOCK_OT_preview_interactive(bpy.types.Operator):
    """Step the character at the model's frame rate while you move the attacker sword
    (G, R); Esc ends and restores the character"""

    bl_idname = "swordblock.preview_interactive"
    bl_label = "Interactive Preview"

    _timer = None

    @classmethod
    def poll(cls, context):
        return _can_preview(cls, context)

    def invoke(self, context, event):
        scene = context.scene
        try:
            model = load_model(scene_model_path(scene))
            start_interactive(scene, model, report=self.report)
        except SwordBlockError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        wm = context.window_manager
        self._timer = wm.event_timer_add(1.0 / model.layout.fps, window=context.window)
        wm.modal_handler_add(self)
        self.report({'INFO'}, "Interactive preview: move the attacker sword; Esc ends")
        return {'RUNNING_MODAL'}

    def _finish(self, context):
        """Remove the timer, end the drive and restore the character; the drive or None."""
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        return stop_interactive(context.scene)

    def cancel(self, context):
        self._finish(context)

    def modal(self, context, event):
        drive = interactive_drive(context.scene)
        if drive is None:                   # ended elsewhere (a file load, unregister)
            self._finish(context)
            return {'CANCELLED'}
        if event.type == 'ESC':
            self._finish(context)
            held = len(drive.messages)
            self.report({'WARNING'} if held else {'INFO'},
                        f"Interactive preview ended; {held} unsafe predictions were held"
                        if held else "Interactive preview ended; the character is restored")
            return {'CANCELLED'}
        if event.type == 'TIMER':
            try:
                drive.step()
            except (SwordBlockError, ReferenceError) as err:
                self._finish(context)
                self.report({'ERROR'}, str(err))
                return {'CANCELLED'}
        return {'PASS_THROUGH'}


CLASSES = (SWORDBLOCK_OT_use_bundled_model, SWORDBLOCK_OT_preview_playback,
           SWORDBLOCK_OT_preview_interactive)
