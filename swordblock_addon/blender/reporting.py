"""How an operator turns the project's errors into Blender's report."""

from ..core.errors import SwordBlockError


def run_reported(operator, action):
    """Run ``action()`` for ``operator``: {'FINISHED'}, or {'CANCELLED'} with a SwordBlockError's
    message in the operator's report (the error's own code left nothing changed)."""
    try:
        action()
    except SwordBlockError as err:
        operator.report({'ERROR'}, str(err))
        return {'CANCELLED'}
    return {'FINISHED'}
