"""The one command line, shared by ``python -m swordblock_addon`` and
``blender --command swordblock``.

Each subcommand names the function that runs it as "module:function" (relative to this
package), imported only when that subcommand runs, so that ``train`` and ``evaluate`` work
without bpy (in Blender's own Python, as the trainer subprocess does). A handler takes the
parsed arguments and returns an exit code; a SwordBlockError becomes one line on stderr and
exit code 1.
"""

import argparse
import importlib
import sys

from .core.errors import SwordBlockError


def _frames(text):
    """'A-B' -> (A, B)."""
    try:
        a, b = text.split("-", 1)
        start, end = int(a), int(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"frames must look like 1-250, not '{text}'") from None
    if end < start:
        raise argparse.ArgumentTypeError(f"frame range {text} ends before it starts")
    return start, end


def _add_export(sub):
    p = sub.add_parser("export", help="write a training dataset (.npz) from scenes or mocap files")
    p.add_argument("inputs", nargs="+", help=".blend files with roles set, or .bvh/.fbx mocap")
    p.add_argument("--out", required=True, help="dataset file to write (.npz)")
    p.add_argument("--append", action="store_true", help="add the takes to an existing dataset")
    p.add_argument("--fps", type=float,
                   help="model frame rate (default: the scene's model fps, 30 for mocap)")
    p.add_argument("--hand", help="sword hand bone for mocap without a sword (default: auto)")
    p.set_defaults(run="blender.export:cli_export")


def _add_sample(sub):
    p = sub.add_parser("sample", help="generate a synthetic sparring session")
    p.add_argument("--minutes", type=float, default=15.0, help="length in minutes (default 15)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--out", help="write the session as a .blend")
    p.add_argument("--dataset", help="write its training features (.npz)")
    p.set_defaults(run="blender.session:cli_sample")


def _add_strikes(sub):
    p = sub.add_parser("strikes", help="key a random strike sequence on a blend's attacker sword")
    p.add_argument("blend", help="scene with roles set")
    p.add_argument("--count", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--start", type=int, help="first frame (default: scene start)")
    p.add_argument("--tolerance", type=float, default=0.015,
                   help="how far the keyed blade tip may stray from the exact path, metres")
    p.add_argument("--out", required=True, help=".blend to write")
    p.set_defaults(run="blender.strikes:cli_strikes")


def _add_train(sub):
    p = sub.add_parser("train", help="train a model on a dataset and export it as .onnx")
    p.add_argument("dataset", help="dataset file (.npz)")
    p.add_argument("--out", required=True, help="model file to write (.onnx)")
    p.add_argument("--arch", choices=("direction", "mlp"), default="direction")
    p.add_argument("--epochs", type=int)
    p.add_argument("--hidden", type=int,
                   help="hidden width (default 512; for mlp: the width matching the default "
                        "direction network's parameter count)")
    p.add_argument("--sets", type=int, help="weight sets K of the direction network (default 8)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    p.add_argument("--stdin-cancel", action="store_true",
                   help="stop cleanly when standard input closes (the Blender training job)")
    p.set_defaults(run="core.train:cli_train")


def _add_bake(sub):
    p = sub.add_parser("bake", help="simulate the character's blocks and bake them to an action")
    p.add_argument("blend", help="scene with roles set and an animated attacker sword")
    p.add_argument("--model", required=True, help="model file (.onnx)")
    p.add_argument("--frames", type=_frames, help="A-B (default: the scene's range)")
    p.add_argument("--out", required=True, help=".blend to write")
    p.add_argument("--nla", action="store_true", help="push the baked action to an NLA strip")
    p.set_defaults(run="blender.bake:cli_bake")


def _add_evaluate(sub):
    p = sub.add_parser("evaluate", help="measure how well a model blocks on a dataset's takes")
    p.add_argument("model", help="model file (.onnx)")
    p.add_argument("dataset", help="dataset file (.npz) whose held-out takes are replayed")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--report", help="folder for the evaluation report (JSON and pictures)")
    p.set_defaults(run="core.evaluate:cli_evaluate")


def _add_demo(sub):
    p = sub.add_parser("demo", help="the whole pipeline on the bundled generated session")
    p.add_argument("--out", required=True, help="folder for demo.blend, model and reports")
    p.add_argument("--quick", action="store_true", help="a small, fast version (for tests)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(run="blender.demo:cli_demo")


BENCHES = {
    "export": "blender.export:bench",
    "sample": "blender.session:bench",
    "train": "core.train:bench",
    "live": "blender.bake:bench",
}


def _add_bench(sub):
    p = sub.add_parser("bench", help="print speed figures (medians)")
    p.add_argument("what", choices=sorted(BENCHES))
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--repeat", type=int, default=5, help="repetitions (median is reported)")
    p.set_defaults(run=None)


def build_parser():
    """The argparse parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="swordblock", description="SwordBlock: a character that blocks sword strikes.")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_export, _add_sample, _add_strikes, _add_train, _add_bake, _add_evaluate,
                _add_demo, _add_bench):
        add(sub)
    return parser


def _handler(target):
    module, func = target.split(":")
    if module.startswith("blender."):
        importlib.import_module(f"{__package__}.blender").ensure_registered()
    return getattr(importlib.import_module(f"{__package__}.{module}"), func)


def main(argv=None):
    """Run one subcommand; returns the exit code."""
    args = build_parser().parse_args(argv)
    target = BENCHES[args.what] if args.command == "bench" else args.run
    try:
        return int(_handler(target)(args) or 0)
    except SwordBlockError as err:
        print(f"swordblock {args.command}: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"swordblock {args.command}: cancelled", file=sys.stderr)
        return 130
