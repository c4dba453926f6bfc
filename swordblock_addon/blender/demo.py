"""``python -m swordblock_addon demo --out DIR [--quick]``: the whole pipeline on the generated
sparring session.

Steps: generate the session (core/session), export its features (core/dataset), train the
default model and the MLP baseline on them (core/train), evaluate and compare both on the
held-out blocks and run the robustness rollout (core/evaluate), build a scene of the
character at guard with a test sequence of strikes from 8 directions plus stabs keyed on the
attacker sword, bake the character's reactions (blender/bake), measure the block rate of the
bake, and render a contact sheet of the moments of contact (Workbench, headless).

Writes into DIR (every file atomically): demo.blend, model.onnx (+ model.report.json,
model.loss.png: the training report), model_mlp.onnx (+ its report), dataset.npz,
evaluation.json, evaluation_directions.png, contact_sheet.png.
"""

import dataclasses
import json
import math
import os
import sys
import tempfile
import time

import bpy
import numpy as np
from mathutils import Matrix, Vector

from ..core import console
from ..core.errors import SwordBlockError
from ..core.evaluation import evaluate as core_evaluate
from ..core.evaluation import metrics
from ..core.files import save_figure, write_text
from ..core.generate import sparring
from ..core.model.file import Model
from ..core.model.network import DEFAULT_HIDDEN, mlp_hidden_for
from ..core.model.train import TrainConfig, Trainer
from ..core.motion import features
from ..core.motion.dataset import Dataset
from .scene.blendfile import save_blend

CLASSES = ()


@dataclasses.dataclass(frozen=True)
class DemoSettings:
    """How big the demo is: session minutes, training overrides, robustness minutes."""

    minutes: float
    epochs: int = None
    hidden: int = None
    robust_minutes: float = 10.0


QUICK = DemoSettings(minutes=2.0, epochs=3, hidden=64, robust_minutes=0.5)
FULL = DemoSettings(minutes=15.0, hidden=256)    # the bundled model's settings
GUARD_ROWS = 10           # the session's first rows (guard, before any strike) start the scene
SHEET_SIZE = (320, 240)   # contact sheet frame size (Workbench)
COLOURS = {"body": (0.75, 0.72, 0.66, 1.0), "sword": (0.15, 0.35, 0.95, 1.0),
           "attacker": (0.9, 0.12, 0.1, 1.0)}


def _progress(message):
    """A progress line (stderr)."""
    print(f"demo: {message}", file=sys.stderr, flush=True)


def _result(message):
    """A result line (stdout): a figure the demo measured, or what it wrote."""
    print(f"demo: {message}", flush=True)


def _report(_kinds, message):
    """``report`` for the steps the demo calls: their messages as progress lines."""
    _progress(message)


def train_model(dataset, path, config, *, label, report=_report, time_left=None):
    """Train ``config`` on ``dataset`` into ``path`` with one progress line an epoch.
    ``time_left(trainer)``: the seconds left of the whole job, for those lines (default:
    of this training, ``Trainer.eta_s``)."""
    def emit(record):
        if record.get("done"):
            report({'INFO'}, f"{label}: done after {record['epochs_run']} epochs, best validation loss "
                   f"{record['best_val_loss']:.4f} (predicting the mean: "
                   f"{record['mean_predictor_val_loss']:.4f})")
        else:
            left = time_left(trainer) if time_left else record["eta_s"]
            report({'INFO'}, f"{label}: epoch {record['epoch']}/{record['epochs']}, train loss "
                   f"{record['train_loss']:.4f}, validation {record['val_loss']:.4f}, "
                   f"{record['samples_per_s']:.0f} samples/s; about {left:.0f} s left"
                   + (" in the demo" if time_left else ""))

    trainer = Trainer(dataset, path, config, emit=emit, source="dataset.npz")
    final = trainer.run()
    if final.get("model") is None:
        raise SwordBlockError(f"{label}: training ended without a model")
    return Model.load(path)


class TimeLeft:
    """The seconds left of the whole demo, for its progress lines; ``configs``: {arch:
    TrainConfig} in the order they train.

    - The training that runs: its trainer's estimate (``Trainer.eta_s``).
    - A training still to come: the same estimate (``epochs_time``) at the last training's
      rates, scaled by the two networks' parameter counts (``work``).
    - The steps after the trainings, mostly controller steps: the evaluation's rollouts of
      each model (its windows and its free rollout: two steps a held-out row, at
      ``EVALUATE_COST`` rollout steps each for the metrics around them), the robustness
      rollout, the bake and its core twin (``BAKE_COST`` steps a frame), each at the seconds
      a step that the model file took after its first epochs (``probe``: ``PROBE_STEPS``
      steps of the recorded session, the median of three; a model still to train: the last
      one probed), then the renders (``RENDER_S`` each) and ``FIXED_S`` for building,
      saving and plotting.
    """

    # Measured on the full demo's models (15-minute session), against a probe of the same
    # model: the evaluation 1.5 probe steps a step (its metrics), the robustness rollout, the
    # bake and its core twin about 1; a Workbench render 0.3-0.4 s; the rest 4-5 s.
    PROBE_STEPS = 100
    EVALUATE_COST = 1.5
    BAKE_COST = 1.0
    RENDER_S = 0.4
    FIXED_S = 5.0

    def __init__(self, dataset, take, configs, settings, sequence):
        from ..core.generate.strikes import last_offset
        self.take, self.configs = take, dict(configs)
        self.dims = dataset.layout.in_dim, dataset.layout.out_dim
        segments = core_evaluate.held_out_segments(dataset,
                                                   core_evaluate.validation_mask(dataset))
        evaluated = self.EVALUATE_COST * sum(
            2 * (s.num_frames - 1 - features.HISTORY[-1]) for s in segments)
        frames = last_offset(sequence, take.fps) + 1
        self.steps = {arch: evaluated for arch in self.configs}
        first = next(iter(self.configs))
        self.steps[first] += (round(settings.robust_minutes * 60.0 * take.fps)
                              + (1.0 + self.BAKE_COST) * frames)
        self.after = self.RENDER_S * len(sequence) + self.FIXED_S
        self.step_s = {}                # arch -> seconds a controller step, by the probes
        self._probes = {}               # arch -> seconds a step of each probe
        self.last = None                # (arch, fit, rollout rates, train examples, rollouts)

    def work(self, arch):
        """The trained parameters of a network of ``configs[arch]``: what an epoch's time
        per example follows (every step's gradients and Adam update touch each of them)."""
        from ..core.model.network import DEFAULT_LEVELS, DEFAULT_SETS, MLP_EXTRA, parameter_count
        cfg, (n_in, n_out) = self.configs[arch], self.dims
        if arch == "direction":
            sets = (cfg.sets or DEFAULT_SETS) * (cfg.levels or DEFAULT_LEVELS)
            hidden = cfg.hidden or DEFAULT_HIDDEN
        else:
            sets, hidden = 1, cfg.hidden or mlp_hidden_for(n_in, n_out)
            n_in += MLP_EXTRA
        return parameter_count(sets, n_in, hidden, n_out)

    def probe(self, arch, path):
        """Time ``PROBE_STEPS`` controller steps of the model file ``path`` (after each of
        a training's first three epochs; the later ones keep those)."""
        if len(self._probes.get(arch, ())) >= 3:
            return
        model = Model.load(path)
        row = features.HISTORY[-1]
        core_evaluate.rollout(model, self.take, row, 2)    # onnxruntime's first run is slow
        start = time.perf_counter()
        core_evaluate.rollout(model, self.take, row, self.PROBE_STEPS)
        self._probes.setdefault(arch, []).append((time.perf_counter() - start) / self.PROBE_STEPS)
        self.step_s[arch] = float(np.median(self._probes[arch]))

    def seconds(self, trainer=None):
        """Seconds left while ``trainer`` trains (None: after the trainings)."""
        from ..core.model.train import epochs_time
        archs = list(self.configs)
        later = archs
        left = 0.0
        if trainer is not None:
            arch = trainer.config.arch
            later = archs[archs.index(arch) + 1:]
            left += trainer.eta_s()
            rates = trainer.rates()
            if rates is not None:
                self.last = (arch, *rates, len(trainer.train_idx), trainer.rollouts_per_epoch)
        if later and trainer is not None and self.last is not None:
            arch, fit, rollout, examples, rollouts = self.last
            for other in later:
                scale = self.work(other) / self.work(arch)
                left += epochs_time(self.configs[other], 0, examples, rollouts, fit * scale,
                                    rollout * scale)
        probed = list(self.step_s.values())
        for arch, steps in self.steps.items():
            left += steps * self.step_s.get(arch, probed[-1] if probed else 0.0)
        return left + self.after


# ------------------------------------------------------------------ the scene


def _box(name, half, length, colour):
    """A box mesh object from (-half, 0, -half) to (half, length, half) (bone space)."""
    verts = [(x, y, z) for x in (-half, half) for y in (0.0, length) for z in (-half, half)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    obj.color = colour
    return obj


def add_body(scene, arm, take):
    """Simple box limbs parented to the feature bones, so that renders show the character."""
    hand = take.roles["hand"]
    for j, name in enumerate(take.joint_names):
        length = float(take.lengths[j])
        half = 0.03 if j == hand or length < 0.12 else 0.045
        obj = _box(f"{arm.name} body {name}", half, length, COLOURS["body"])
        scene.collection.objects.link(obj)
        obj.parent, obj.parent_type, obj.parent_bone = arm, 'BONE', name
        obj.matrix_parent_inverse = Matrix.Identity(4)
        obj.location = (0.0, -length, 0.0)       # bone parents sit at the tail


def _camera(scene, target, eye):
    cam = bpy.data.objects.new("SwordBlock camera", bpy.data.cameras.new("SwordBlock camera"))
    scene.collection.objects.link(cam)
    cam.data.lens = 30.0
    cam.location = eye
    cam.rotation_euler = (Vector(target) - Vector(eye)).to_track_quat('-Z', 'Y').to_euler()
    scene.camera = cam
    return cam


def setup_render(scene, root):
    """Workbench, 320x240, object colours, a camera in front of the character (``root``)."""
    R, o = root[:3, :3], root[:3, 3]
    target = o + R @ np.array([0.0, 0.45, 1.1])
    eye = o + R @ np.array([-1.7, 3.0, 1.5])
    _camera(scene, target, eye)
    scene.render.engine = 'BLENDER_WORKBENCH'
    scene.display.shading.light = 'STUDIO'
    scene.display.shading.color_type = 'OBJECT'
    scene.render.resolution_x, scene.render.resolution_y = SHEET_SIZE
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = 'PNG'
    if scene.world is None:
        scene.world = bpy.data.worlds.new("SwordBlock world")
    scene.world.color = (0.28, 0.3, 0.33)


def render_frames(scene, frames, folder):
    """Render ``frames`` to PNGs in ``folder``; returns the images as (H, W, 4) float arrays.
    Blender's render lines (and the EGL warnings of headless Workbench) stay out of the
    output."""
    import matplotlib.image

    images = []
    for frame in frames:
        scene.frame_set(int(round(frame)))
        path = os.path.join(folder, f"frame_{len(images):03d}.png")
        scene.render.filepath = path
        with console.silenced():
            bpy.ops.render.render(write_still=True)
        images.append(matplotlib.image.imread(path))
    return images


def contact_sheet(images, titles, path, *, columns=5):
    """Tile ``images`` with ``titles`` into one PNG (atomically)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = max(1, math.ceil(len(images) / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(columns * 3.2, rows * 2.65), dpi=100,
                             squeeze=False)
    try:
        for ax in axes.ravel():
            ax.axis("off")
        for ax, image, title in zip(axes.ravel(), images, titles):
            ax.imshow(image)
            ax.set_title(title, fontsize=9, color="darkgreen" if "blocked" in title else "darkred")
        fig.suptitle("SwordBlock demo: the moments of contact (blue: the character's sword, "
                     "red: the attacker's)", fontsize=10)
        fig.tight_layout()
        save_figure(fig, path)
    finally:
        plt.close(fig)


def _direction_name(theta, stab):
    if stab:
        return "stab"
    names = ("right", "up-right", "overhead", "up-left", "left", "low left", "low", "low right")
    return names[int(metrics.direction_bins([theta])[0])]


# ------------------------------------------------------------------ the command


def build_demo_scene(scene, guard, model, sequence, *, report=_report):
    """The character at guard (``guard``, a short session take), the test strikes keyed on
    the attacker sword (sparse Bezier keys, as the Strikes panel keys them), the reactions
    baked with ``model``. Returns (root (4, 4), last frame)."""
    from ..core.generate.strikes import TOLERANCE
    from .data.sparring import build_session
    from .drive.bake import bake
    from .strikes import key_sequence

    build_session(guard, scene, name="SwordBlock", report=console.quiet)
    root = features.root_frames(guard)[0]
    # the strikes' keys replace all of the guard's per-frame ones: the action is the strikes'
    _first, end = key_sequence(scene, sequence, scene.frame_start, report=console.quiet,
                               tolerance=TOLERANCE)
    attacker = scene.swordblock.attacker.object
    attacker.animation_data.action.name = f"{attacker.name} strikes"
    scene.frame_end = end
    add_body(scene, scene.swordblock.armature, guard)
    report({'INFO'}, f"scene: {len(sequence)} test strikes keyed, frames {scene.frame_start}-{end}; baking")
    bake(scene, model, scene.frame_start, end, report=report)
    return root, end


def bake_block_rate(scene, sequence):
    """Read the baked scene back (blender/take) and judge the keyed ``sequence``'s strikes:
    (``metrics.block_rates`` dict, one moment per strike: the frame where the blades met, or
    where the tip entered the body, or the strike's middle when neither happened)."""
    from .scene.take import read_take
    from .setup.roles import read_roles

    take = read_take(scene, read_roles(scene), report=console.quiet)
    found = metrics.sequence_strikes(sequence, take.fps)
    outcomes = metrics.strike_results(take, [(s["start"], s["stop"]) for s in found])
    rates = metrics.block_rates([s["theta"] for s in found], [o[0] for o in outcomes],
                                [s["stab"] for s in found])
    moments = []
    for s, (blocked, contact, hit) in zip(found, outcomes):
        row = contact if blocked else (hit if hit is not None else (s["start"] + s["stop"]) / 2)
        frame = float(np.interp(row, np.arange(take.num_frames), take.frames))
        moments.append({"frame": frame, "theta_deg": math.degrees(s["theta"]), "stab": s["stab"],
                        "outcome": "blocked" if blocked else "hit" if hit is not None else "unmet"})
    return rates, moments




MODEL_FILES = {"direction": "model.onnx", "mlp": "model_mlp.onnx"}


def output_names():
    """Every file the demo writes into its folder (the models' reports and checkpoints
    included), for the check before it starts."""
    from ..core.model.report import report_paths
    from ..core.model.train import checkpoint_path
    names = ["dataset.npz", "demo.blend", "contact_sheet.png", *core_evaluate.REPORT_FILES]
    for name in MODEL_FILES.values():
        names += [name, checkpoint_path(name), *report_paths(name).values()]
    return names


def run_demo(out, settings, *, seed=0):
    """The demo with ``settings`` (QUICK, FULL or another DemoSettings) into folder ``out``:
    progress on stderr (with the time left of the whole demo), the figures and what it
    wrote on stdout. SwordBlockError, before anything is written, when ``out`` or a file
    the demo writes in it cannot be written."""
    from ..core.files import check_folder
    started = time.perf_counter()
    out = os.path.abspath(out)
    check_folder(out, "--out", output_names())
    os.makedirs(out, exist_ok=True)

    take, info = sparring.generate_session(settings.minutes, seed)
    _progress(f"generated a {settings.minutes:g}-minute sparring session (seed {seed}): "
              f"{take.num_frames} frames, {len(info.strikes)} strikes")
    Dataset.from_takes([take], report=console.quiet).save(os.path.join(out, "dataset.npz"))
    dataset = Dataset.load(os.path.join(out, "dataset.npz"))   # train on what the file holds
    _progress(f"exported {len(dataset)} training examples to dataset.npz")

    hidden = settings.hidden or DEFAULT_HIDDEN
    widths = {"direction": hidden,   # the MLP gets the direction network's parameter count
              "mlp": mlp_hidden_for(dataset.layout.in_dim, dataset.layout.out_dim, hidden)}
    configs = {arch: TrainConfig(arch=arch, seed=seed, hidden=widths[arch],
                                 epochs=settings.epochs or TrainConfig.epochs)
               for arch in MODEL_FILES}
    sequence = core_evaluate.demo_strikes()
    clock = TimeLeft(dataset, take, configs, settings, sequence)

    def time_left(trainer):
        clock.probe(trainer.config.arch, trainer.out)
        return clock.seconds(trainer)

    models = {}
    for arch, name in MODEL_FILES.items():
        _progress(f"training the {arch} network into {name}")
        models[arch] = train_model(dataset, os.path.join(out, name), configs[arch],
                                   label=f"train {arch}", time_left=time_left)

    _progress(f"evaluating both models on the held-out blocks; about {clock.seconds():.0f} s "
              "left in the demo")
    comparison = core_evaluate.compare(models, dataset, report=_report)
    for line in core_evaluate.format_table(comparison):
        _result(line)
    _progress(f"robustness: a {settings.robust_minutes:g}-minute rollout of random strikes")
    robust = core_evaluate.robustness(models["direction"], take,
                                      minutes=settings.robust_minutes, seed=seed,
                                      report=console.quiet)
    _result(f"robustness ({robust['strikes']} strikes over {robust['minutes']:g} minutes): "
            + ("ok" if robust["ok"] else "; ".join(robust["problems"])))

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    guard = take.slice(0, GUARD_ROWS)
    root, _end = build_demo_scene(scene, guard, models["direction"], sequence)
    scene.swordblock.model_path = os.path.join(out, "model.onnx")
    scene.swordblock.dataset_path = os.path.join(out, "dataset.npz")
    rates, moments = bake_block_rate(scene, sequence)
    _result(f"test sequence: {rates['block_rate']:.0%} of {rates['strikes']} strikes blocked")
    core_rates = core_evaluate.sequence_block_rate(models["direction"], take, sequence)
    _result(f"test sequence without Blender (core controller): {core_rates['block_rate']:.0%} "
            f"of {core_rates['strikes']} strikes blocked, {core_rates['whips']} whips, "
            f"{core_rates['held_frames']} predictions held")

    setup_render(scene, root)
    scene.swordblock.sword.object.color = COLOURS["sword"]
    scene.swordblock.attacker.object.color = COLOURS["attacker"]
    _progress(f"rendering {len(moments)} frames for contact_sheet.png")
    with tempfile.TemporaryDirectory() as folder:
        images = render_frames(scene, [m["frame"] for m in moments], folder)
    titles = [f"{_direction_name(math.radians(m['theta_deg']), m['stab'])}: {m['outcome']} "
              f"(frame {m['frame']:.0f})" for m in moments]
    contact_sheet(images, titles, os.path.join(out, "contact_sheet.png"))
    scene.frame_set(scene.frame_start)
    save_blend(os.path.join(out, "demo.blend"))

    report = {"format": "swordblock-demo", "settings": dataclasses.asdict(settings),
              "seed": seed, "comparison": comparison,
              "robustness": robust, "test_sequence": {**rates, "moments": moments},
              "test_sequence_core": core_rates}
    held_out = {f"{name}, held-out session": comparison["figures"][name] for name in models}
    metrics.polar_plot({"direction, test strikes (bake)": rates["block_rate_by_direction"],
                        **{k: f["block_rate_by_direction"] for k, f in held_out.items()}},
                       os.path.join(out, "evaluation_directions.png"),
                       counts={"direction, test strikes (bake)": rates["strikes_by_direction"],
                               **{k: f["strikes_by_direction"] for k, f in held_out.items()}})
    write_text(os.path.join(out, "evaluation.json"), json.dumps(report, indent=1))
    _result(f"wrote demo.blend, the models and their reports, dataset.npz, contact_sheet.png, "
            f"evaluation.json and evaluation_directions.png in "
            f"{time.perf_counter() - started:.0f} s: {out}")
    return 0
