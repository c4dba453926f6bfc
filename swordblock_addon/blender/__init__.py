"""The Blender side: properties, operators, panels and handlers; converts and calls core.

Each module lists its classes in ``CLASSES``; a module that needs more (scene properties,
handlers) has ``register()`` / ``unregister()``, called after its classes are registered and
before they are unregistered.
"""

import atexit

import bpy

from . import demo, evaluate, panel, strikes, training
from .data import export, sparring
from .drive import bake, handlers, operators
from .drive import panel as drive_panel
from .scene import pose, take
from .setup import mocap_import, props, roles

# Order matters: the main panel before the sections, which show in this order.
MODULES = (props, panel, roles, mocap_import, take, export, strikes, sparring, training, pose,
           handlers, operators, drive_panel, bake, evaluate, demo)

_cli = []


def register():
    for module in MODULES:
        for cls in module.CLASSES:
            bpy.utils.register_class(cls)
        if hasattr(module, "register"):
            module.register()
    from .. import cli
    _cli.append(bpy.utils.register_cli_command("swordblock", cli.main))


def ensure_registered():
    """Register the add-on when running on the bare ``bpy`` module (``python -m``); inside
    Blender (``blender --command swordblock``) it is registered already. What it registers
    is unregistered at exit: a Blender 4.5 process that exits with its CLI command still
    registered ends in a segmentation fault."""
    if not hasattr(bpy.types.Scene, "swordblock"):
        from .. import register as register_addon
        from .. import unregister as unregister_addon
        register_addon()
        atexit.register(unregister_addon)


def unregister():
    while _cli:
        bpy.utils.unregister_cli_command(_cli.pop())
    for module in reversed(MODULES):
        if hasattr(module, "unregister"):
            module.unregister()
        for cls in reversed(module.CLASSES):
            bpy.utils.unregister_class(cls)
