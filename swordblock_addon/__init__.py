"""SwordBlock: a character that blocks sword strikes by itself, learned from motion capture."""


def register():
    """Register the Blender side (imported here so that core/ runs without bpy)."""
    from . import blender
    blender.register()


def unregister():
    """Unregister the Blender side."""
    from . import blender
    blender.unregister()
