"""The Evaluate section: a model and a dataset in, the evaluation summary (block rate,
rollout errors) shown in the panel. The work is core/evaluate's."""

import bpy
from bpy.props import FloatProperty, PointerProperty, StringProperty

from ..core import console
from ..core.errors import SwordBlockError
from .panel import Section


class SWORDBLOCK_PG_evaluate(bpy.types.PropertyGroup):
    """The last result of the Evaluate section (``scene.swordblock_evaluate``). Its inputs
    are ``scene.swordblock.model_path`` and ``dataset_path``, shared with Training."""

    block_rate: FloatProperty(name="Block rate", default=-1.0, subtype='FACTOR',
                              description="Block rate of the last evaluation (-1: none yet)")
    summary: StringProperty(name="Summary", description="The last evaluation, one line per figure")


def _params(scene):
    """Frozen inputs read from the scene: (model path, dataset path), absolute."""
    props = scene.swordblock
    return bpy.path.abspath(props.model_path), bpy.path.abspath(props.dataset_path)


def block_rate_text(rate):
    """The panel's headline for a block rate (0 .. 1; negative: no strike was evaluated)."""
    if rate < 0:
        return "No strikes to block in the held-out takes"
    return f"Blocks {rate:.0%} of strikes"


def run_evaluation(model_path, dataset_path, *, report=console.report):
    """Load both files and evaluate; returns (figures dict, summary lines)."""
    from ..core.evaluation.evaluate import evaluate, format_summary
    from ..core.model.file import Model
    from ..core.motion.dataset import Dataset

    fig = evaluate(Model.load(model_path), Dataset.load(dataset_path), report=report)
    return fig, format_summary(fig)


class SWORDBLOCK_OT_evaluate(bpy.types.Operator):
    """Replay the dataset's held-out takes against the model and show how well it blocks"""

    bl_idname = "swordblock.evaluate"
    bl_label = "Evaluate"
    bl_options = {'REGISTER'}

    @classmethod
    def poll(cls, context):
        props = getattr(context.scene, "swordblock", None)
        if props is None or not props.model_path:
            cls.poll_message_set("Choose a model file (.onnx)")
            return False
        if not props.dataset_path:
            cls.poll_message_set("Choose a dataset file (.npz)")
            return False
        return True

    def execute(self, context):
        model_path, dataset_path = _params(context.scene)
        try:
            fig, lines = run_evaluation(model_path, dataset_path,
                                        report=self.report)
        except SwordBlockError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        props = context.scene.swordblock_evaluate
        props.block_rate = -1.0 if fig["block_rate"] is None else fig["block_rate"]
        props.summary = "\n".join(lines)
        self.report({'INFO'}, lines[1])
        return {'FINISHED'}


class SWORDBLOCK_PT_evaluate(Section, bpy.types.Panel):
    """How well a model blocks: block rate and rollout errors on a dataset's held-out takes"""

    bl_label = "Evaluate"
    bl_idname = "SWORDBLOCK_PT_evaluate"

    def draw(self, context):
        layout = self.layout
        props = context.scene.swordblock_evaluate
        layout.prop(context.scene.swordblock, "model_path")
        layout.prop(context.scene.swordblock, "dataset_path")
        layout.operator(SWORDBLOCK_OT_evaluate.bl_idname, icon='CHECKMARK')
        headline = block_rate_text(props.block_rate) if props.summary else ""
        if headline:
            row = layout.row()
            row.scale_y = 1.5
            row.label(text=headline, icon='MOD_SIMPLIFY')
        if props.summary:
            col = layout.column(align=True)
            for line in props.summary.split("\n"):
                col.label(text=line)


CLASSES = (SWORDBLOCK_PG_evaluate, SWORDBLOCK_OT_evaluate, SWORDBLOCK_PT_evaluate)


def register():
    bpy.types.Scene.swordblock_evaluate = PointerProperty(type=SWORDBLOCK_PG_evaluate)


def unregister():
    del bpy.types.Scene.swordblock_evaluate
