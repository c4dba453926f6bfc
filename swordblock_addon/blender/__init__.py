"""The Blender side: properties, operators, panels and handlers; converts and calls core.

Each module lists its classes in ``CLASSES``; a module that needs more (scene properties,
handlers) has ``register()`` / ``unregister()``, called after its classes are registered and
before they are unregistered.
"""

import bpy

from . import (bake, demo, evaluate, export, mocap_import, panel, pose, preview, props, roles,
               session, strikes, take, training)

# Order matters: the main panel before the sections, which show in this order.
MODULES = (props, panel, roles, mocap_import, take, export, strikes, session, training, pose,
           preview, bake, evaluate, demo)

_cli = []


def register():
    for module in MODULES:
        for cls in module.CLASSES:
            bpy.utils.register_class(cls)
        if hasattr(module, "register"):
            module.register()
    from .. import cli
    _cli.append(bpy.utils.register_cli_command("swordblock", cli.main))


def unregister():
    while _cli:
        bpy.utils.unregister_cli_command(_cli.pop())
    for module in reversed(MODULES):
        if hasattr(module, "unregister"):
            module.unregister()
        for cls in reversed(module.CLASSES):
            bpy.utils.unregister_class(cls)
