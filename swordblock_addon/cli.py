"""The one command line, shared by ``python -m swordblock_addon`` and
``blender --command swordblock``.

Each subcommand has a handler here that turns the parsed arguments into one call of the
function the panel's operator also uses. A handler imports what it runs when it runs, so
that ``train`` and ``evaluate`` work without bpy (in Blender's own Python, as the trainer
subprocess does); it returns an exit code.

Streams, the same for every command: standard output carries the command's results only
(what it wrote, with its figures; ``train``'s JSON lines, which the Blender training job
reads; ``evaluate``'s and ``bench``'s figures, one JSON object with ``--json``), so that it
can be piped; standard error carries progress, notes, warnings and errors, and Blender's own
lines (reading and saving files, rendering) are kept out of both.

Errors: a SwordBlockError, or a usage error (an option's value out of range, a missing
argument), is one line on stderr, ``<command>: error: <cause>``, and exit code 1; outputs are
checked before anything is read or written, so a failed command leaves every file as it was.
``--help`` exits 0, a cancel (Ctrl+C) 130. No option falls back to another value than the one
given.
"""

import argparse
import sys

from .core.errors import SwordBlockError

BLENDER_PROG = "blender --command swordblock"


class _UsageError(Exception):
    """A usage error, already worded as its one line (``prog: error: cause``)."""


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors as one line and exit code 1 (``main`` prints them)."""

    def error(self, message):
        raise _UsageError(f"{self.prog}: error: {message.removeprefix('argument ')}")


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the examples' lines as written."""


def _whole(low):
    """An argparse type: a whole number of at least ``low``."""
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, not '{text}'") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, not {value}")
        return value
    return parse


def _positive(text):
    """An argparse type: a number above 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, not '{text}'") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be above 0, not {text}")
    return value


def _frames(text):
    """'A-B' -> (A, B)."""
    try:
        a, b = text.split("-", 1)
        start, end = int(a), int(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"frames must look like 1-250, not '{text}'") from None
    if end < start:
        raise argparse.ArgumentTypeError(f"{text} ends before it starts")
    return start, end


COUNT, SEED = _whole(1), _whole(0)


def _command(sub, name, help, examples):
    """A subcommand's parser with its one-line help and examples (``%(prog)s`` is the
    command as typed)."""
    lines = "\n".join(f"  %(prog)s {e}" for e in examples)
    return sub.add_parser(name, help=help, description=help[0].upper() + help[1:] + ".",
                          epilog=f"examples:\n{lines}", formatter_class=_Formatter)


def _add_export(sub):
    p = _command(sub, "export", "write a training dataset (.npz) from scenes or mocap files", (
        "clip.bvh --out data.npz",
        "scene.blend take2.blend --out data.npz --append",
        "clip.bvh --out data.npz --hand RightHand --fps 30"))
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help=".blend files with roles set, or .bvh/.fbx mocap")
    p.add_argument("--out", required=True, help="dataset file to write (.npz)")
    p.add_argument("--append", action="store_true",
                   help="add the takes to an existing dataset (default: replace it)")
    p.add_argument("--fps", type=_positive,
                   help="model frame rate (default: the scene's model fps, 30 for mocap)")
    p.add_argument("--hand", help="sword hand bone for mocap without a sword "
                                  "(default: guessed from the bone names)")
    p.add_argument("--attackers", nargs="+", default=(), metavar="ATTACK",
                   help="attack clips (.bvh/.fbx) whose recorded blade paths meet each block "
                        "(default: none, strikes are synthesised)")
    p.set_defaults(run=_export)


def _add_import(sub):
    p = _command(sub, "import", "import mocap into a scene ready for strikes and bake", (
        "fighter.bvh --out scene.blend",
        "character.fbx --out scene.blend"))
    p.add_argument("inputs", nargs="+", metavar="INPUT", help=".bvh, .fbx, .gltf or .glb files")
    p.add_argument("--out", required=True, help=".blend to write")
    p.set_defaults(run=_import)


def _add_sample(sub):
    p = _command(sub, "sample", "generate a synthetic sparring session", (
        "--out session.blend --dataset data.npz",
        "--minutes 5 --seed 3 --dataset data.npz"))
    p.add_argument("--minutes", type=_positive, default=15.0,
                   help="length in minutes (default %(default)g)")
    p.add_argument("--seed", type=SEED, default=0, help="random seed (default %(default)s)")
    p.add_argument("--fps", type=_positive, default=30.0,
                   help="frame rate (default %(default)g)")
    p.add_argument("--out", help="write the session as a .blend")
    p.add_argument("--dataset", help="write its training features (.npz)")
    p.set_defaults(run=_sample)


def _add_strikes(sub):
    p = _command(sub, "strikes", "key a random strike sequence on a blend's attacker sword", (
        "scene.blend --out keyed.blend",
        "scene.blend --count 20 --seed 4 --start 100 --out keyed.blend"))
    p.add_argument("blend", help="scene with roles set")
    p.add_argument("--count", type=COUNT, default=10,
                   help="number of strikes (default %(default)s)")
    p.add_argument("--seed", type=SEED, default=0, help="random seed (default %(default)s)")
    p.add_argument("--start", type=int, help="first frame (default: the scene's start)")
    p.add_argument("--tolerance", type=_positive, default=0.015,
                   help="how far the keyed blade tip may stray from the exact path, in "
                        "metres (default %(default)g)")
    p.add_argument("--out", required=True, help=".blend to write")
    p.set_defaults(run=_strikes)


def _add_train(sub):
    from .core.model.network import DEFAULT_HIDDEN, DEFAULT_LEVELS, DEFAULT_SETS
    from .core.model.train import TrainConfig
    p = _command(sub, "train", "train a model on a dataset and export it as .onnx", (
        "data.npz --out model.onnx",
        "data.npz --out model_mlp.onnx --arch mlp --epochs 20",
        "data.npz --out model.onnx --resume"))
    p.add_argument("dataset", help="dataset file (.npz)")
    p.add_argument("--out", required=True, help="model file to write (.onnx); its report "
                   "and checkpoint go beside it")
    p.add_argument("--arch", choices=("direction", "mlp"), default=TrainConfig.arch,
                   help="the grid-functioned network (direction x thrust) or the MLP baseline "
                        "(default %(default)s)")
    p.add_argument("--epochs", type=COUNT, default=TrainConfig.epochs,
                   help="most epochs; training stops early when the validation loss stops "
                        "improving (default %(default)s)")
    p.add_argument("--hidden", type=COUNT,
                   help=f"hidden width (default {DEFAULT_HIDDEN}; for mlp: the width matching "
                        "the default direction network's parameter count)")
    p.add_argument("--sets", type=COUNT,
                   help=f"strike directions K of the direction network's grid of weight sets "
                        f"(default {DEFAULT_SETS})")
    p.add_argument("--levels", type=COUNT,
                   help=f"thrust levels T of the direction network's grid of weight sets "
                        f"(K T sets in all; default {DEFAULT_LEVELS})")
    p.add_argument("--seed", type=SEED, default=TrainConfig.seed,
                   help="random seed (default %(default)s)")
    p.add_argument("--batch", type=COUNT,
                   help="mini-batch size (default: from the data's size)")
    p.add_argument("--patience", type=COUNT, default=TrainConfig.patience,
                   help="stop after this many epochs without improvement (default %(default)s)")
    p.add_argument("--rollouts", type=SEED,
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
    # The Blender training job's: stop cleanly when standard input closes.
    p.add_argument("--stdin-cancel", action="store_true", help=argparse.SUPPRESS)
    p.set_defaults(run=_train)


def _add_bake(sub):
    p = _command(sub, "bake", "simulate the character's blocks and bake them to an action", (
        "keyed.blend --model model.onnx --out baked.blend",
        "keyed.blend --model model.onnx --frames 1-250 --out baked.blend --nla"))
    p.add_argument("blend", help="scene with roles set and an animated attacker sword")
    p.add_argument("--model", required=True, help="model file (.onnx)")
    p.add_argument("--frames", type=_frames,
                   help="A-B, inside the scene's range (default: the scene's range)")
    p.add_argument("--out", required=True, help=".blend to write")
    p.add_argument("--nla", action="store_true",
                   help="push the baked action to an NLA strip (default: assign it)")
    p.add_argument("--no-contact", dest="contact", action="store_false",
                   help="let the keyed attacker sword go on through the character's blade "
                        "(default: it stops and rebounds where the blades meet)")
    p.set_defaults(run=_bake)


def _add_evaluate(sub):
    p = _command(sub, "evaluate", "measure how well a model blocks on a dataset's takes", (
        "model.onnx data.npz",
        "model.onnx data.npz --json --report evaluation/"))
    p.add_argument("model", help="model file (.onnx)")
    p.add_argument("dataset", help="dataset file (.npz) whose held-out takes are replayed")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (default: a summary)")
    p.add_argument("--report", metavar="DIR",
                   help="folder for the evaluation report (JSON and pictures)")
    p.set_defaults(run=_evaluate)


def _add_demo(sub):
    p = _command(sub, "demo", "the whole pipeline on the bundled generated session", (
        "--out out/demo",
        "--out /tmp/quick --quick"))
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder for demo.blend, model and reports")
    p.add_argument("--quick", action="store_true",
                   help="a small, fast version, about a minute (for tests)")
    p.add_argument("--seed", type=SEED, default=0, help="random seed (default %(default)s)")
    p.set_defaults(run=_demo)


BENCHES = ("export", "live", "reallusion", "sample", "train")


def _add_bench(sub):
    p = _command(sub, "bench", "print speed figures (medians)", (
        "live", "train --json --repeat 3", "reallusion --json --repeat 1"))
    p.add_argument("what", choices=BENCHES, help="what to measure")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (default: a line a figure)")
    p.add_argument("--repeat", type=COUNT, default=5,
                   help="repetitions, of which the median is reported (default %(default)s; "
                        "reallusion: training seeds, two trainings of minutes each)")
    p.set_defaults(run=_bench)


def build_parser(prog="swordblock"):
    """The argparse parser of every subcommand; ``prog``: the command as it is typed."""
    parser = _Parser(prog=prog, formatter_class=_Formatter,
                     description="SwordBlock: a character that blocks sword strikes.",
                     epilog=f"'{prog} COMMAND --help' shows a command's options and examples.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (_add_export, _add_import, _add_sample, _add_strikes, _add_train, _add_bake,
                _add_evaluate, _add_demo, _add_bench):
        add(sub)
    return parser


def _blender():
    """Register the add-on on the bare ``bpy`` module (inside Blender it is registered)."""
    from .blender import ensure_registered
    ensure_registered()


def _import(args):
    _blender()
    from .blender.setup.mocap_import import import_scene
    import_scene(args.inputs, args.out)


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
    from .core.model.finetune import SCRATCH
    from .core.model.train import TrainConfig, train_file
    for flag in ("sets", "levels"):
        if getattr(args, flag) is not None and args.arch != "direction":
            raise SwordBlockError(f"--{flag} is for the direction network; --arch {args.arch} "
                                  "has one weight set")
    scratch = args.init is not None and args.init.lower() == SCRATCH
    options = {k: getattr(args, k) for k in ("hidden", "sets", "levels", "batch", "rollouts",
                                             "init")
               if getattr(args, k) is not None}
    if args.augment:
        options["augment"] = True
    if scratch:
        del options["init"]
    config = TrainConfig(arch=args.arch, seed=args.seed, epochs=args.epochs,
                         patience=args.patience, **options)
    return train_file(args.dataset, args.out, config, resume=args.resume,
                      stdin_cancel=args.stdin_cancel, auto_init=not scratch)


def _bake(args):
    _blender()
    from .blender.drive.bake import bake_file
    bake_file(args.blend, args.model, args.out, frames=args.frames, nla=args.nla,
              contact=args.contact)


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
    run[args.what](args.repeat, args.json)


def _typed_prog():
    """The command as typed: ``blender --command swordblock`` inside Blender (where ``bpy``
    knows its binary), else ``swordblock`` (a call of ``main`` from Python; ``__main__``
    passes ``python -m swordblock_addon``)."""
    bpy = sys.modules.get("bpy")
    return BLENDER_PROG if getattr(getattr(bpy, "app", None), "binary_path", "") \
        else "swordblock"


def main(argv=None, *, prog=None):
    """Run one subcommand (``argv``: its arguments, default ``sys.argv[1:]``); returns the
    exit code. ``prog``: the command as typed, for usage and error lines (default: see
    ``_typed_prog``)."""
    parser = build_parser(prog or _typed_prog())
    try:
        args = parser.parse_args(argv)
    except _UsageError as err:
        print(err, file=sys.stderr, flush=True)
        return 1
    except SystemExit as done:              # --help
        return done.code if isinstance(done.code, int) else 0
    name = f"{parser.prog} {args.command}"
    try:
        return int(args.run(args) or 0)
    except SwordBlockError as err:
        print(f"{name}: error: {err}", file=sys.stderr, flush=True)
        return 1
    except KeyboardInterrupt:
        print(f"{name}: cancelled", file=sys.stderr, flush=True)
        return 130
