"""The one command line, shared by ``python -m swordblock_addon`` and
``blender --command swordblock``.

Each subcommand has a handler here that turns the parsed arguments into one call of the
function the panel's operator also uses. A handler imports what it runs when it runs, so
that ``train`` and ``evaluate`` work without bpy (in Blender's own Python, as the trainer
subprocess does); it returns an exit code, and a SwordBlockError becomes one line on stderr
and exit code 1.
"""

import argparse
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
    p.add_argument("--attackers", nargs="+", default=(), metavar="ATTACK",
                   help="attack clips (.bvh/.fbx) whose recorded blade paths meet each block "
                        "(instead of synthesised strikes)")
    p.set_defaults(run=_export)


def _add_import(sub):
    p = sub.add_parser("import", help="import mocap into a scene ready for strikes and bake")
    p.add_argument("inputs", nargs="+", help=".bvh, .fbx, .gltf or .glb files")
    p.add_argument("--out", required=True, help=".blend to write")
    p.set_defaults(run=_import)


def _import(args):
    _blender()
    from .blender.setup.mocap_import import import_scene
    import_scene(args.inputs, args.out)


def _add_sample(sub):
    p = sub.add_parser("sample", help="generate a synthetic sparring session")
    p.add_argument("--minutes", type=float, default=15.0, help="length in minutes (default 15)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--out", help="write the session as a .blend")
    p.add_argument("--dataset", help="write its training features (.npz)")
    p.set_defaults(run=_sample)


def _add_strikes(sub):
    p = sub.add_parser("strikes", help="key a random strike sequence on a blend's attacker sword")
    p.add_argument("blend", help="scene with roles set")
    p.add_argument("--count", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--start", type=int, help="first frame (default: scene start)")
    p.add_argument("--tolerance", type=float, default=0.015,
                   help="how far the keyed blade tip may stray from the exact path, metres")
    p.add_argument("--out", required=True, help=".blend to write")
    p.set_defaults(run=_strikes)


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
    p.add_argument("--batch", type=int, help="mini-batch size (default: from the data's size)")
    p.add_argument("--patience", type=int,
                   help="stop after this many epochs without improvement (default 6)")
    p.add_argument("--rollouts", type=int,
                   help="self-rollouts an epoch (default: up to half the recorded rows' worth; "
                        "0: none)")
    p.add_argument("--init", metavar="MODEL",
                   help="fine-tune this model file (.onnx, the same layout); none: train from "
                        "scratch (default: the bundled model when the dataset is small and on "
                        "the canonical skeleton, else from scratch)")
    p.add_argument("--augment", action="store_true",
                   help="add time-scaled (0.8, 1.25x) and attack-varied copies of the training "
                        "rows")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    p.add_argument("--stdin-cancel", action="store_true",
                   help="stop cleanly when standard input closes (the Blender training job)")
    p.set_defaults(run=_train)


def _add_bake(sub):
    p = sub.add_parser("bake", help="simulate the character's blocks and bake them to an action")
    p.add_argument("blend", help="scene with roles set and an animated attacker sword")
    p.add_argument("--model", required=True, help="model file (.onnx)")
    p.add_argument("--frames", type=_frames, help="A-B (default: the scene's range)")
    p.add_argument("--out", required=True, help=".blend to write")
    p.add_argument("--nla", action="store_true", help="push the baked action to an NLA strip")
    p.set_defaults(run=_bake)


def _add_evaluate(sub):
    p = sub.add_parser("evaluate", help="measure how well a model blocks on a dataset's takes")
    p.add_argument("model", help="model file (.onnx)")
    p.add_argument("dataset", help="dataset file (.npz) whose held-out takes are replayed")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--report", help="folder for the evaluation report (JSON and pictures)")
    p.set_defaults(run=_evaluate)


def _add_demo(sub):
    p = sub.add_parser("demo", help="the whole pipeline on the bundled generated session")
    p.add_argument("--out", required=True, help="folder for demo.blend, model and reports")
    p.add_argument("--quick", action="store_true", help="a small, fast version (for tests)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(run=_demo)


BENCHES = ("export", "live", "sample", "train")


def _add_bench(sub):
    p = sub.add_parser("bench", help="print speed figures (medians)")
    p.add_argument("what", choices=BENCHES)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--repeat", type=int, default=5, help="repetitions (median is reported)")
    p.set_defaults(run=_bench)


def build_parser():
    """The argparse parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="swordblock", description="SwordBlock: a character that blocks sword strikes.")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_export, _add_import, _add_sample, _add_strikes, _add_train, _add_bake, _add_evaluate,
                _add_demo, _add_bench):
        add(sub)
    return parser


def _blender():
    """Register the add-on on the bare ``bpy`` module (inside Blender it is registered)."""
    from .blender import ensure_registered
    ensure_registered()


def _export(args):
    _blender()
    from .blender.data.export import export_files
    export_files(args.inputs, args.out, append=args.append, fps=args.fps, hand=args.hand,
                 attackers=args.attackers)


def _sample(args):
    _blender()
    from .blender.data.sparring import sample_files
    sample_files(minutes=args.minutes, seed=args.seed, fps=args.fps, out=args.out,
                 dataset=args.dataset)


def _strikes(args):
    _blender()
    from .blender.strikes import strikes_file
    strikes_file(args.blend, args.out, count=args.count, seed=args.seed, start=args.start,
                 tolerance=args.tolerance)


def _train(args):
    from .core.model.train import TrainConfig, train_file
    from .core.model.finetune import SCRATCH
    scratch = args.init is not None and args.init.lower() == SCRATCH
    options = {k: getattr(args, k) for k in ("epochs", "hidden", "sets", "batch", "patience",
                                             "init") if getattr(args, k)}
    if args.rollouts is not None:
        options["rollouts"] = args.rollouts
    if args.augment:
        options["augment"] = True
    if scratch:
        del options["init"]
    config = TrainConfig(arch=args.arch, seed=args.seed, **options)
    return train_file(args.dataset, args.out, config, resume=args.resume,
                      stdin_cancel=args.stdin_cancel, auto_init=not scratch)


def _bake(args):
    _blender()
    from .blender.drive.bake import bake_file
    bake_file(args.blend, args.model, args.out, frames=args.frames, nla=args.nla)


def _evaluate(args):
    from .core.evaluation.evaluate import evaluate_files
    evaluate_files(args.model, args.dataset, as_json=args.json, report_dir=args.report)


def _demo(args):
    _blender()
    from .blender.demo import FULL, QUICK, run_demo
    return run_demo(args.out, QUICK if args.quick else FULL, seed=args.seed)


def _bench(args):
    _blender()
    from .bench import BENCHES as run
    run[args.what](max(1, args.repeat), args.json)


def main(argv=None):
    """Run one subcommand; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except SwordBlockError as err:
        print(f"swordblock {args.command}: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"swordblock {args.command}: cancelled", file=sys.stderr)
        return 130
