"""Opening and saving .blend files: atomic saves, and errors about the user's file."""

import os

import bpy

from ...core.console import silenced
from ...core.errors import SwordBlockError
from ...core.files import atomic_path


def open_blend(path, option="input"):
    """Open the .blend file at ``path`` (its UI left out). SwordBlockError naming ``option``
    (the argument that gave it) when it does not exist or is not a .blend file; Blender's own
    lines ("Read blend: ...") stay out of the output."""
    path = os.path.abspath(os.fspath(path))
    name = os.path.basename(path)
    if not os.path.isfile(path):
        raise SwordBlockError(f"{option} {path} not found")
    try:
        with silenced():
            bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
    except RuntimeError as err:
        text = str(err).strip().splitlines()
        why = text[-1].removeprefix("Error: ") if text else "unreadable"
        raise SwordBlockError(f"{option} {name} could not be opened as a .blend ({why})") \
            from None


def save_blend(path):
    """Save the open file as a copy at ``path`` atomically (no .blend1 backup left behind).
    Blender's line naming the temporary file stays out of the output."""
    with atomic_path(path) as tmp:
        os.remove(tmp)  # Blender would back the empty temporary file up as .blend1
        with silenced():
            bpy.ops.wm.save_as_mainfile(filepath=tmp, copy=True)
