"""The running drives and Blender's handlers around them.

Every running drive, playback and interactive, is in one registry (``_LIVE``): a
``frame_change_pre`` handler shows the playback drive's pose of each frame (cached,
simulated on from the start frame, so scrubbing back and forth gives the same poses; a
change of the attacker's keys re-reads its track), a ``frame_change_post`` handler the
attacker's contact response (over its keyed pose); the save handlers put each character's
actions back for the save (a detached action has no user and would be lost); a failing
drive is restored before it is dropped.
"""

import bpy
from bpy.app.handlers import persistent

from ...core import console
from ...core.errors import SwordBlockError
from .live import LiveDrive, forget_models

# Every running drive, playback and interactive: (kind, scene name) -> LiveDrive. A drive
# detaches the character's actions (they have no user then), so the save handlers walk
# this one registry to put them back for the save.
_LIVE = {}


def _end(key):
    """Unregister the drive under ``key`` and restore its character (if still there)."""
    drive = _LIVE.pop(key, None)
    if drive is not None:
        try:
            drive.restore()
            if drive.attacker_moved:    # back on its keys
                scene = drive.scene
                scene.frame_set(scene.frame_current, subframe=scene.frame_subframe)
        except ReferenceError:          # its objects are gone
            pass
    return drive


def playback_drive(scene):
    """The scene's running playback drive, or None."""
    return _LIVE.get(("playback", scene.name))


def start_playback(scene, model, report=console.report):
    """Drive the character from the attacker's animation while the timeline plays."""
    stop_playback(scene)
    drive = LiveDrive(scene, model, report=report)
    _LIVE[("playback", scene.name)] = drive
    drive.frame(scene.frame_current)
    return drive


def stop_playback(scene):
    """End the playback drive and restore the character."""
    _end(("playback", scene.name))


def interactive_drive(scene):
    """The scene's running interactive drive, or None."""
    return _LIVE.get(("interactive", scene.name))


def start_interactive(scene, model, report=console.report):
    """A drive at the current frame for the interactive preview (registered, so that saving
    keeps the character's actions); ``step()`` it, end it with ``stop_interactive``."""
    stop_playback(scene)
    stop_interactive(scene)
    drive = LiveDrive(scene, model, frame_start=scene.frame_current,
                      frame_end=scene.frame_current, report=report)
    _LIVE[("interactive", scene.name)] = drive
    return drive


def stop_interactive(scene):
    """End the interactive drive and restore the character; returns the drive or None."""
    return _end(("interactive", scene.name))


@persistent
def _on_frame_change(scene, _depsgraph=None):
    key = ("playback", scene.name)
    drive = _LIVE.get(key)
    if drive is None:
        return
    try:
        drive.frame(scene.frame_current + scene.frame_subframe)
    except (SwordBlockError, ReferenceError) as err:
        _end(key)
        print(f"SwordBlock preview stopped: {err}")


@persistent
def _on_frame_change_post(scene, _depsgraph=None):
    # the contact response's attacker pose, once the animation has put it on its keys
    drive = _LIVE.get(("playback", scene.name))
    if drive is not None:
        try:
            drive.show_attacker()
        except (SwordBlockError, ReferenceError) as err:
            _end(("playback", scene.name))
            print(f"SwordBlock preview stopped: {err}")


@persistent
def _on_save_pre(*_args):
    # a detached action has no user and would not be saved: put everything back for the save
    for key, drive in list(_LIVE.items()):
        try:
            drive.restore()
        except ReferenceError:
            _LIVE.pop(key, None)


@persistent
def _on_save_post(*_args):
    for key, drive in list(_LIVE.items()):
        try:
            drive.detach()
            if key[0] == "playback":
                drive.frame(drive.scene.frame_current)
            elif drive.last is not None:
                drive.show(drive.last)
        except (SwordBlockError, ReferenceError):
            _end(key)


@persistent
def _on_load_pre(*_args):
    _LIVE.clear()           # the objects are about to go away
    forget_models()



CLASSES = ()


def register():
    bpy.app.handlers.frame_change_pre.append(_on_frame_change)
    bpy.app.handlers.frame_change_post.append(_on_frame_change_post)
    bpy.app.handlers.load_pre.append(_on_load_pre)
    bpy.app.handlers.save_pre.append(_on_save_pre)
    bpy.app.handlers.save_post.append(_on_save_post)


def unregister():
    for key in list(_LIVE):
        _end(key)
    for handlers, func in ((bpy.app.handlers.frame_change_pre, _on_frame_change),
                           (bpy.app.handlers.frame_change_post, _on_frame_change_post),
                           (bpy.app.handlers.load_pre, _on_load_pre),
                           (bpy.app.handlers.save_pre, _on_save_pre),
                           (bpy.app.handlers.save_post, _on_save_post)):
        if func in handlers:
            handlers.remove(func)
