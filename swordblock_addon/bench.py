"""``bench``: the speed figures (medians) that the README's table quotes, and the scenes and
models they run on (the tests use them too).

- ``export``: the shared CMU clip (100 bones, 60 fps sampled at 30) from the imported
  armature to the written dataset.
- ``sample``: generating the sparring session.
- ``train``: training samples per second and a batch-1 prediction of the trained model.
- ``live``: one live step (read the attacker, features, the model file's graph, pose
  write) with the attacker held and moved, and the bake, for the bundled model on the
  generated character and for a hidden-512 network on the bench rig.
- ``reallusion``: the goal on real mocap: block rate, jitter and training time of the
  default ``train`` and ``--init none`` on the shared Reallusion fighter, evaluated on
  strikes keyed on a parry clip held out of training (and the bundled model's).

Mocap comes from ``SWORDBLOCK_MOCAP`` (default ``../shared/mocap`` beside the checkout); a
bench whose clip is missing says so and is skipped.
"""

import contextlib
import math
import os
import pathlib
import statistics
import sys
import tempfile
import time

import bpy
import numpy as np

from .blender.scene import take
from .blender.scene.animation import key_columns, new_action
from .blender.setup import mocap_import, roles
from .core import console
from .core.model.file import Model, bundled_model_path
from .core.motion import dataset, features


def mocap_folder():
    """The folder of the shared mocap clips (``SWORDBLOCK_MOCAP``, default ``../shared/mocap``
    beside the checkout)."""
    default = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "mocap"
    return pathlib.Path(os.environ.get("SWORDBLOCK_MOCAP") or default)


# ---------------------------------------------------------------------- export

def key_attacker(scene, start, end, *, name="Attacker sword"):
    """An empty keyed along a simple sweep in front of the origin (bulk keys), linked to
    the scene; for tests and the bench when no attacker sword is recorded."""
    obj = bpy.data.objects.new(name, None)
    scene.collection.objects.link(obj)
    frames = np.arange(start, end + 1, 5, dtype=np.float64)
    phase = (frames - start) / max(end - start, 1) * 2 * math.pi * 3
    values = {("location", 0): 0.6 * np.sin(phase), ("location", 1): 0.8 + 0.0 * phase,
              ("location", 2): 1.3 + 0.3 * np.cos(phase), ("rotation_euler", 0): 0.5 * phase,
              ("rotation_euler", 1): 0.2 * np.sin(phase)}
    _, bag = new_action(obj, f"{name} action")
    key_columns(bag, "location", frames, np.column_stack([values[("location", i)]
                                                          for i in range(3)]))
    key_columns(bag, "rotation_euler", frames, np.column_stack([values[("rotation_euler", i)]
                                                                for i in range(2)]))
    return obj


def _export_scene(clip):
    """The CMU clip imported, roles assigned, a sword on the hand and a keyed attacker."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    mocap_import.import_mocap(scene, [str(clip)], report=console.quiet)
    roles.add_sword_to_hand(scene, report=console.quiet)
    attacker = key_attacker(scene, scene.frame_start, scene.frame_end)
    scene.swordblock.attacker.kind = 'OBJECT'
    scene.swordblock.attacker.object = attacker
    scene.swordblock.attacker.length = 0.9
    return scene


def export(repeat, as_json):
    """``bench export``: the CMU clip from the imported armature to the written dataset."""
    clip = mocap_folder() / "cmu_02_07_swordplay.bvh"
    if not clip.is_file():
        print(f"bench export: skipped: {clip.name} not found in {clip.parent} "
              "(set SWORDBLOCK_MOCAP)", file=sys.stderr)
        return
    with _stdout_to_stderr():
        figures = _export_figures(clip, repeat)
    console.figures(figures, as_json)


@contextlib.contextmanager
def _stdout_to_stderr():
    """Send everything written to stdout (the importers' chatter, C level too) to stderr."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _export_figures(clip, repeat):
    imports, exports, fast, slow, feats = [], [], [], [], []
    with tempfile.TemporaryDirectory() as folder:
        out = os.path.join(folder, "bench.npz")
        for _ in range(repeat):
            bpy.ops.wm.read_homefile(use_empty=True)
            t0 = time.perf_counter()
            mocap_import.import_mocap(bpy.context.scene, [str(clip)], report=console.quiet)
            imports.append(time.perf_counter() - t0)
        scene = _export_scene(clip)
        params = roles.read_roles(scene)
        bones = len(scene.objects[params.armature].pose.bones)
        for _ in range(repeat):
            t0 = time.perf_counter()
            result = take.read_take(scene, params, report=console.quiet)
            t1 = time.perf_counter()
            ds = dataset.Dataset.from_takes([result], report=console.quiet)
            t2 = time.perf_counter()
            ds.save(out)
            t3 = time.perf_counter()
            exports.append(t3 - t0)
            fast.append(t1 - t0)
            feats.append(t2 - t1)
        for _ in range(max(1, min(repeat, 3))):
            t0 = time.perf_counter()
            take.read_take(scene, params, method="frame_set", report=console.quiet)
            slow.append(time.perf_counter() - t0)
    frames = result.num_frames
    figures = {
        "clip": clip.name, "bones": bones, "joints": result.num_joints,
        "scene_fps": round(result.source["scene_fps"], 3), "fps": result.fps,
        "frames": frames, "sampling": result.source["sampling"], "repeat": repeat,
        "export_frames_per_s": frames / statistics.median(exports),
        "export_s": statistics.median(exports),
        "import_s": statistics.median(imports),
        "read_take_s": statistics.median(fast),
        "features_s": statistics.median(feats),
        "frame_set_read_take_s": statistics.median(slow),
        "fast_path_speedup": statistics.median(slow) / statistics.median(fast),
        "cpu_count": os.cpu_count(),
    }
    return figures


# ---------------------------------------------------------------------- sample

def sample(repeat, as_json):
    """``bench sample``: session generation, frames per second of compute (one-minute
    sessions at 30 fps)."""
    from .core.generate.sparring import generate_session
    rates = []
    for k in range(repeat):
        start = time.perf_counter()
        take, _ = generate_session(1.0, k, 30.0)
        rates.append(take.num_frames / (time.perf_counter() - start))
    console.figures({"sample_frames_per_s": statistics.median(rates), "repeat": repeat}, as_json)


# ---------------------------------------------------------------------- train

def train(repeat, as_json):
    """``bench train``: training samples per second (the default network, one epoch on a
    generated session of 26,000 frames) and one batch-1 prediction of the trained model
    file on consecutive recorded rows."""
    from .core.generate.sparring import generate_session
    from .core.model.train import TrainConfig, Trainer
    from .core.motion.dataset import Dataset
    frames = 26000
    take, _ = generate_session(frames / (30.0 * 60.0), 0, 30.0)
    data = Dataset.from_takes([take], report=console.quiet)
    speeds = []
    with tempfile.TemporaryDirectory() as folder:
        out = os.path.join(folder, "bench.onnx")
        for _ in range(min(repeat, 3)):
            speeds.append(Trainer(data, out, TrainConfig(epochs=1)).step()["samples_per_s"])
        model = Model.load(out)
        times = []
        for j in np.arange(1000, 1000 + 200 * repeat) % len(data):
            x, d, s = data.X[j:j + 1], data.direction[j:j + 1], data.thrust[j:j + 1]
            t0 = time.perf_counter()
            model.predict(x, d, s)
            times.append(time.perf_counter() - t0)
    console.figures({"train_samples_per_s": float(np.median(speeds)),
                     "infer_ms_p50": float(np.median(times[20:]) * 1e3),
                     "train_frames": int(take.num_frames), "train_examples": int(len(data))},
                    as_json)


# ---------------------------------------------------------------------- live

# A 24-joint humanoid: (name, parent, head, tail), metres, facing -Y.
BENCH_RIG = (
    ("hips", None, (0, 0, 1.0), (0, 0, 1.1)),
    ("spine", "hips", (0, 0, 1.1), (0, 0, 1.2)), ("spine1", "spine", (0, 0, 1.2), (0, 0, 1.3)),
    ("spine2", "spine1", (0, 0, 1.3), (0, 0, 1.4)), ("chest", "spine2", (0, 0, 1.4), (0, 0, 1.5)),
    ("neck", "chest", (0, 0, 1.5), (0, 0, 1.6)), ("head", "neck", (0, 0, 1.6), (0, 0, 1.8)),
    *[item for s, x in (("l", 1), ("r", -1)) for item in (
        (f"clavicle.{s}", "chest", (0.03 * x, 0, 1.45), (0.15 * x, 0, 1.45)),
        (f"upperarm.{s}", f"clavicle.{s}", (0.15 * x, 0, 1.45), (0.42 * x, 0, 1.45)),
        (f"forearm.{s}", f"upperarm.{s}", (0.42 * x, 0, 1.45), (0.67 * x, 0, 1.45)),
        (f"hand.{s}", f"forearm.{s}", (0.67 * x, 0, 1.45), (0.75 * x, 0, 1.45)),
        (f"thigh.{s}", "hips", (0.1 * x, 0, 1.0), (0.1 * x, 0, 0.55)),
        (f"shin.{s}", f"thigh.{s}", (0.1 * x, 0, 0.55), (0.1 * x, 0, 0.1)),
        (f"foot.{s}", f"shin.{s}", (0.1 * x, 0, 0.1), (0.1 * x, -0.12, 0.02)),
        (f"toe.{s}", f"foot.{s}", (0.1 * x, -0.12, 0.02), (0.1 * x, -0.2, 0.02)))],
    ("hand_end.r", "hand.r", (-0.75, 0, 1.45), (-0.8, 0, 1.45)),
)


def build_bench_scene(scene, frames=300):
    """The bench character: BENCH_RIG (24 feature joints), a sword in its right hand, an
    attacker sword keyed on a sweeping path over ``frames`` frames; roles set."""
    from mathutils import Matrix
    scene.render.fps, scene.render.fps_base = 30, 1.0
    scene.frame_start, scene.frame_end = 1, frames
    arm = bpy.data.armatures.new("Bench")
    ob = bpy.data.objects.new("Bench", arm)
    scene.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode='EDIT')
    for name, parent, head, tail in BENCH_RIG:
        eb = arm.edit_bones.new(name)
        eb.head, eb.tail = head, tail
        if parent:
            eb.parent = arm.edit_bones[parent]
    bpy.ops.object.mode_set(mode='OBJECT')
    sword = bpy.data.objects.new("Sword", None)
    sword.empty_display_type = 'SINGLE_ARROW'
    scene.collection.objects.link(sword)
    sword.matrix_world = Matrix(((0, 1, 0, -0.72), (0, 0, -1, 0), (-1, 0, 0, 1.45), (0, 0, 0, 1)))
    attacker = bpy.data.objects.new("Attacker", None)
    scene.collection.objects.link(attacker)
    t = np.arange(frames)
    loc = np.stack([0.5 * np.cos(0.1 * t), -1.0 + 0 * t, 1.3 + 0.3 * np.sin(0.1 * t)], 1)
    attacker.rotation_mode = 'XYZ'
    _, bag = new_action(attacker, "AttackerAction")
    key_columns(bag, "location", t + 1.0, loc, group="Object Transforms")
    rot = np.stack([1.2 + 0.5 * np.sin(0.07 * t), 0 * t, 0.4 * np.cos(0.05 * t)], 1)
    key_columns(bag, "rotation_euler", t + 1.0, rot, group="Object Transforms")
    s = scene.swordblock
    s.armature = ob
    s.joints.clear()
    for name, *_ in BENCH_RIG:
        s.joints.add().name = name
    s.left_foot, s.right_foot, s.centre, s.hand = "foot.l", "foot.r", "chest", "hand.r"
    s.sword.kind, s.sword.object, s.sword.length = 'OBJECT', sword, 0.9
    s.attacker.kind, s.attacker.object, s.attacker.length = 'OBJECT', attacker, 0.9
    s.fps = 30.0
    bpy.context.view_layer.update()
    return ob


def bench_model(scene, path, *, hidden=None, sets=None):
    """A model of the default shape (direction network, independent random weight sets)
    for the bench scene, its statistics from the scene so that it predicts poses near the
    start pose."""
    from .blender.scene.take import read_take
    from .blender.setup.roles import read_roles
    from .core.model.network import Network
    from .core.model.onnx_export import export_onnx
    take = read_take(scene, read_roles(scene), report=console.quiet)
    layout = features.Layout.for_take(take)
    X, Y, *_ = features.take_features(take)
    net = Network("direction", layout.in_dim, layout.out_dim, hidden=hidden, sets=sets,
                  x_mean=X.mean(0), x_std=X.std(0) + 1e-2, y_mean=Y[0], y_std=np.full(
                      layout.out_dim, 1e-3, np.float32), seed=0)
    rng = np.random.default_rng(1)        # independent sets: the cache's worst case
    for l in range(3):
        W, b = net.sets(l)
        bound = np.sqrt(6.0 / sum(W.shape[1:]))
        W[...] = rng.uniform(-bound, bound, W.shape)
        b[...] = rng.uniform(-0.1, 0.1, b.shape)
    net.sync()
    export_onnx(net, layout, path, {"bench": True})
    return Model.load(path)


def _live_figures(scene, model, frames, repeat, prefix=""):
    """One live step of ``model`` driving the scene's character, the attacker held at frame
    1 and moved along its keyed track between steps (as a user drags it); the bake of frames
    1..``frames``. Keys start with ``prefix``."""
    from .blender.drive.bake import bake
    from .blender.drive.live import LiveDrive
    attacker = scene.swordblock.attacker.object
    path = []
    for f in range(1, frames + 1):
        scene.frame_set(f)
        path.append(attacker.matrix_world.copy())
    scene.frame_set(1)

    def steps(drive, moving):
        times = []
        for k in range(frames):
            if moving:
                attacker.matrix_world = path[k]
            t0 = time.perf_counter()
            drive.step()
            times.append(time.perf_counter() - t0)
        return statistics.median(times[20:]) * 1e3

    figures = {}
    for moving, key in ((False, "live_step_ms_p50"), (True, "live_step_moving_ms_p50")):
        drive = LiveDrive(scene, model, frame_start=1, frame_end=8, report=console.quiet)
        figures[prefix + key] = statistics.median(steps(drive, moving) for _ in range(repeat))
        drive.restore()
        attacker.matrix_world = path[0]
    arm = scene.swordblock.armature
    rates = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        action = bake(scene, model, 1, frames, report=console.quiet)
        rates.append(frames / (time.perf_counter() - t0))
        arm.animation_data.action = None
        bpy.data.actions.remove(action)
    figures[prefix + "bake_frames_per_s"] = statistics.median(rates)
    return figures


def live(repeat, as_json):
    """``bench live``: the live step and the bake of the bundled model (hidden 256) on the
    generated character and its strikes (``bundled_``) and on the shared CMU rig (100 bones,
    retargeted: ``cmu_``), and of a hidden-512 network on the bench rig; 24 joints, 8 weight
    sets (4 directions x 2 thrust levels), one onnxruntime thread."""
    from .blender.data.sparring import build_session
    from .core.generate.sparring import generate_session
    frames = 300
    figures = {}
    if os.path.isfile(bundled_model_path()):
        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene
        take, info = generate_session(frames / (30.0 * 60.0), 0, 30.0)
        build_session(take, scene, info=info, report=console.quiet)
        figures.update(_live_figures(scene, Model.load(bundled_model_path()), frames, repeat,
                                     prefix="bundled_"))
        clip = mocap_folder() / "cmu_02_07_swordplay.bvh"
        if clip.is_file():                    # retargeted onto a 100-bone rig
            bpy.ops.wm.read_homefile(use_empty=True)
            scene = bpy.context.scene
            with contextlib.redirect_stdout(sys.stderr):    # the importer's notes: not --json
                mocap_import.import_mocap(scene, [clip], report=console.quiet, swords=True)
            scene.render.fps, scene.render.fps_base = 30, 1.0
            figures.update(_live_figures(scene, Model.load(bundled_model_path()), frames,
                                         repeat, prefix="cmu_"))
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    build_bench_scene(scene, frames=frames)
    with tempfile.TemporaryDirectory() as folder:
        model = bench_model(scene, os.path.join(folder, "bench.onnx"))
        figures.update(_live_figures(scene, model, frames, repeat))
    figures.update(joints=model.layout.num_joints, hidden=model.hidden, sets=model.sets,
                   levels=model.levels)
    console.figures(figures, as_json)


# ---------------------------------------------------------------------- reallusion

HELD_OUT = "RL_Avatar_Sword_ParryDown_Motion.bvh"
HELD_OUT_STRIKES = 24


def reallusion_files(folder):
    """The shared Reallusion fighter's clips in ``folder``: (training parries and idles,
    attacks, the held-out parry), or None when the folder lacks them."""
    parries = sorted(folder.glob("RL_Avatar_Sword_Parry*_Motion.bvh"))
    held = folder / HELD_OUT
    if not held.is_file() or len(parries) < 2:
        return None
    blocks = [p for p in parries if p != held] + sorted(folder.glob("RL_Avatar_Idle_*_Motion.bvh"))
    return blocks, sorted(folder.glob("RL_Avatar_Atk_*_Motion.bvh")), held


def _cli(*argv):
    """One subcommand of the command line in this process, its output on stderr."""
    from .cli import main
    with _stdout_to_stderr():
        code = main([str(a) for a in argv])
    if code:
        raise RuntimeError(f"bench reallusion: '{' '.join(map(str, argv[:1]))}' failed ({code})")


def reallusion(repeat, as_json):
    """``bench reallusion``: the goal on real mocap. The shared Reallusion fighter's parries
    but ParryDown, its idles and, as recorded attackers, its attacks are exported and
    trained on by the default ``train`` (fine-tuning the bundled model) and by ``train
    --init none`` (seeds 0 .. repeat-1); ``HELD_OUT_STRIKES`` strikes keyed by ``strikes`` on
    the imported ParryDown clip are exported and evaluated whole for the bundled model and
    each trained one. Figures: block rate and jitter ratio (the rollout's against the
    mocap's) of each, and the training time (medians over the seeds)."""
    from .core.evaluation.evaluate import evaluate
    from .core.motion.dataset import Dataset
    files = reallusion_files(mocap_folder() / "reallusion")
    if files is None:
        print(f"bench reallusion: skipped: the Reallusion clips are not in "
              f"{mocap_folder() / 'reallusion'}", file=sys.stderr, flush=True)
        return
    blocks, attacks, held = files
    with tempfile.TemporaryDirectory() as folder:
        path = pathlib.Path(folder)
        _cli("import", held, "--out", path / "held.blend")
        _cli("strikes", path / "held.blend", "--count", HELD_OUT_STRIKES,
             "--out", path / "keyed.blend")
        _cli("export", path / "keyed.blend", "--out", path / "held.npz")
        _cli("export", *blocks, "--attackers", *attacks, "--out", path / "train.npz")
        held_out = Dataset.load(path / "held.npz")

        def figures(model_path):
            fig = evaluate(Model.load(model_path), held_out, report=console.quiet)
            return {"block_rate": fig["block_rate"], "strikes": fig["strikes"],
                    "jitter_ratio": fig["jitter_ratio"], "jitter_rollout": fig["jitter_rollout"],
                    "jitter_mocap": fig["jitter_mocap"], "whips": fig["whips"]}

        out = {f"bundled_{k}": v for k, v in figures(bundled_model_path()).items()}
        for name, extra in (("default", ()), ("scratch", ("--init", "none"))):
            runs = []
            for seed in range(repeat):
                model = path / f"{name}{seed}.onnx"
                t0 = time.perf_counter()
                _cli("train", path / "train.npz", "--out", model, "--seed", seed, *extra)
                runs.append(dict(figures(model), train_s=time.perf_counter() - t0))
            for key in runs[0]:
                values = [r[key] for r in runs if r[key] is not None]
                out[f"{name}_{key}"] = float(statistics.median(values)) if values else None
        out.update(train_rows=len(Dataset.load(path / "train.npz")), repeat=repeat,
                   held_out=held.name, cpu_count=os.cpu_count())
    console.figures(out, as_json)


BENCHES = {"export": export, "sample": sample, "train": train, "live": live,
           "reallusion": reallusion}
