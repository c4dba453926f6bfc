"""Saving .blend files atomically."""

import os

import bpy

from ...core.files import atomic_path

def save_blend(path):
    """Save the open file as a copy at ``path`` atomically (no .blend1 backup left behind)."""
    with atomic_path(path) as tmp:
        os.remove(tmp)  # Blender would back the empty temporary file up as .blend1
        bpy.ops.wm.save_as_mainfile(filepath=tmp, copy=True)
