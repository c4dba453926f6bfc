"""Bake: simulate a frame range with the model and keep it as a new action.

The new action (Blender 5.0 slotted: one slot for the armature, one for a free character
sword) holds, per model frame, every feature bone's rotation in its own rotation mode (so
the user's rotation modes are kept; quaternions made continuous, Euler angles unwrapped),
the feature roots' locations, and one key for each bone between feature bones (their pose
at the start frame, which the baked rotations assume). Keys go in with
``keyframe_points.add`` + ``foreach_set``. The user's actions are never modified: the
armature's previous action moves to a muted NLA track named "SwordBlock: previous" (where
it keeps a user and can be brought back), and the bake gets a new name.
"""

import os
import statistics
import tempfile
import time

import bpy
import numpy as np
from bpy.props import BoolProperty, IntProperty

from ..core import console, features
from ..core.errors import SwordBlockError
from ..core.model import Model
from ..core.skeleton import orthonormal_frame, rotation_channels
from .animation import add_slot, key_columns, new_action
from .blendfile import save_blend
from .preview import LiveDrive, load_model, scene_model_path, stop_interactive, stop_playback

PREVIOUS_TRACK = "SwordBlock: previous"
BAKE_TRACK = "SwordBlock bake"

def _pure_rotation(m):
    m = np.asarray(m, dtype=np.float64)[..., :3, :3]
    return orthonormal_frame(m[..., :, 0], m[..., :, 1])


def _bone_path(name, prop):
    return f'pose.bones["{bpy.utils.escape_identifier(name)}"].{prop}'


def _key_armature(action, drive, poses, frames):
    arm, writer = drive.arm, drive.writer
    slot, bag = add_slot(action, arm)
    bases = writer.bases(np.array([r.local for r in poses]), drive.arm_root)   # (N, J, 4, 4)
    pbones = arm.pose.bones
    feature = [pbones[int(b)] for b in writer.feature]
    rotations = _pure_rotation(bases)
    channels = {}                     # feature slot -> (property, values): one call a mode
    for mode in {pb.rotation_mode for pb in feature}:
        slots = [j for j, pb in enumerate(feature) if pb.rotation_mode == mode]
        prop, values = rotation_channels(rotations[:, slots], mode)
        channels.update((j, (prop, values[:, i])) for i, j in enumerate(slots))
    for j, pb in enumerate(feature):
        if writer.feature_parents[j] < 0:
            key_columns(bag, _bone_path(pb.name, "location"), frames, bases[:, j, :3, 3],
                        group=pb.name)
        prop, values = channels[j]
        key_columns(bag, _bone_path(pb.name, prop), frames, values, group=pb.name)
    # the bones between feature bones: their start pose, which the baked rotations assume
    between = set()
    for b in writer.feature:
        a = writer.parents[b]
        while a >= 0 and a not in set(writer.feature):
            between.add(int(a))
            a = writer.parents[a]
    for b in sorted(between):
        pb = pbones[b]
        basis = writer.basis[b][None]
        key_columns(bag, _bone_path(pb.name, "location"), frames[:1], basis[:, :3, 3],
                    group=pb.name)
        prop, values = rotation_channels(_pure_rotation(basis), pb.rotation_mode)
        key_columns(bag, _bone_path(pb.name, prop), frames[:1], values, group=pb.name)
    return slot


def _key_sword(action, drive, poses, frames):
    obj = drive.sword_obj
    slot, bag = add_slot(action, obj)
    world = drive.sword_matrices(poses)
    if obj.parent is not None:
        parent = np.array(obj.parent.matrix_world) @ np.array(obj.matrix_parent_inverse)
        world = np.linalg.inv(parent) @ world
    key_columns(bag, "location", frames, world[:, :3, 3], group="Object Transforms")
    prop, values = rotation_channels(_pure_rotation(world), obj.rotation_mode)
    key_columns(bag, prop, frames, values, group="Object Transforms")
    return slot


def _assign(obj, action, slot, frame_start, nla):
    """Make the bake the object's animation; the previous action goes to a muted track."""
    anim = obj.animation_data_create()
    previous, previous_slot = anim.action, anim.action_slot
    if previous is not None:
        track = anim.nla_tracks.new()
        track.name = PREVIOUS_TRACK
        strip = track.strips.new(previous.name, int(previous.frame_range[0]), previous)
        if previous_slot is not None:
            strip.action_slot = previous_slot
        track.mute = True
        anim.action = None
    if nla:
        track = anim.nla_tracks.new()
        track.name = BAKE_TRACK
        strip = track.strips.new(action.name, int(frame_start), action)
        strip.action_slot = slot
    else:
        anim.action = action
        anim.action_slot = slot


def bake(scene, model, frame_start=None, frame_end=None, *, nla=False, blend="exact",
         report=console.report):
    """Simulate ``frame_start``..``frame_end`` (default the scene range) with ``model`` and
    write the result into a new action assigned to the character (and a free character
    sword); ``nla``: put it in an NLA strip instead. ``blend``: how a loaded Model runs
    (preview.live_model: 'exact', 'cached' or 'onnx'). Returns the action. Raises
    SwordBlockError, changing nothing, when the roles are incomplete or the model does not
    fit the character."""
    current, sub = scene.frame_current, scene.frame_subframe
    stop_playback(scene)
    stop_interactive(scene)
    drive = LiveDrive(scene, model, frame_start=frame_start, frame_end=frame_end, blend=blend,
                      report=report)
    try:
        poses = drive.simulate()
    finally:
        drive.restore()
    frames = drive.frames
    action = bpy.data.actions.new(f"{drive.arm.name}_SwordBlock")
    try:
        arm_slot = _key_armature(action, drive, poses, frames)
        sword_slot = _key_sword(action, drive, poses, frames) if drive.sword_obj else None
    except Exception:
        bpy.data.actions.remove(action)         # nothing half-written
        raise
    _assign(drive.arm, action, arm_slot, frames[0], nla)
    if sword_slot is not None:
        _assign(drive.sword_obj, action, sword_slot, frames[0], nla)
    scene.frame_set(current, subframe=sub)
    held = len(drive.messages)
    report({'WARNING'} if held else {'INFO'},
           f"SwordBlock: baked {len(frames)} frames ({frames[0]:g}-{frames[-1]:g}) into action "
           f"'{action.name}'" + (f"; {held} unsafe predictions were held, first: "
                                 f"{drive.messages[0]}" if held else ""))
    return action


class SWORDBLOCK_OT_bake(bpy.types.Operator):
    """Simulate the character's blocks over the frame range and bake them into a new action
    (your own actions are kept, in a muted NLA track)"""

    bl_idname = "swordblock.bake"
    bl_label = "Bake Blocks"
    bl_options = {'REGISTER', 'UNDO'}

    frame_start: IntProperty(name="Start",
                             description="First frame (End not after Start: the scene range)")
    frame_end: IntProperty(name="End", description="Last frame")
    nla: BoolProperty(name="To NLA strip", description="Put the bake in an NLA strip")

    @classmethod
    def poll(cls, context):
        if context.scene.swordblock.armature is None:
            cls.poll_message_set("Set the character armature first (Roles)")
            return False
        return True

    def execute(self, context):
        scene = context.scene
        start, end = (self.frame_start, self.frame_end) if self.frame_end > self.frame_start \
            else (scene.frame_start, scene.frame_end)
        try:
            model = load_model(scene_model_path(scene))
            bake(scene, model, start, end, nla=self.nla, report=self.report)
        except SwordBlockError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        return {'FINISHED'}


CLASSES = (SWORDBLOCK_OT_bake,)


def cli_bake(args):
    """``bake SCENE.blend --model MODEL.onnx --frames A-B --out OUT.blend``."""
    if not os.path.isfile(args.blend):
        raise SwordBlockError(f"scene file {args.blend} does not exist")
    model = Model.load(args.model)
    bpy.ops.wm.open_mainfile(filepath=os.path.abspath(args.blend))
    scene = bpy.context.scene
    start, end = args.frames if args.frames else (scene.frame_start, scene.frame_end)
    bake(scene, model, start, end, nla=args.nla, report=console.report)
    save_blend(args.out)
    print(f"SwordBlock: wrote {args.out}")
    return 0


# ---------------------------------------------------------------------- bench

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
    from ..core.network import Network
    from ..core.onnx_export import export_onnx
    from .roles import read_roles
    from .take import read_take
    take = read_take(scene, read_roles(scene), report=console.quiet)
    layout = features.Layout.for_take(take)
    X, Y, _, _ = features.take_features(take)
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


def _median_ms(fn, n):
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def _live_figures(scene, model, frames, repeat, prefix=""):
    """Figures of ``model`` driving the scene's character: one live step of the interactive
    drive (cached blend) and of the exact blend, the attacker held at frame 1 and moved
    along its keyed track between steps (as a user drags it); bake speed of frames
    1..``frames``. Keys start with ``prefix``."""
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
    for blend, moving, key in (("cached", False, "live_step_ms_p50"),
                               ("cached", True, "live_step_moving_ms_p50"),
                               ("exact", False, "live_step_exact_ms_p50"),
                               ("exact", True, "live_step_exact_moving_ms_p50")):
        drive = LiveDrive(scene, model, frame_start=1, frame_end=8, blend=blend,
                          report=console.quiet)
        figures[prefix + key] = statistics.median(steps(drive, moving) for _ in range(repeat))
        drive.restore()
        attacker.matrix_world = path[0]
    arm = scene.swordblock.armature
    for blend, key in (("exact", "bake_frames_per_s"), ("onnx", "bake_onnx_frames_per_s")):
        rates = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            action = bake(scene, model, 1, frames, blend=blend, report=console.quiet)
            rates.append(frames / (time.perf_counter() - t0))
            arm.animation_data.action = None
            bpy.data.actions.remove(action)
        figures[prefix + key] = statistics.median(rates)
    return figures


def bench(args):
    """``bench live``: one full live step (read the attacker from Blender, features,
    inference, pose write) of the interactive drive (the cached blend) with the attacker
    held (``live_step_ms_p50``) and moved along its keyed sweep between steps (as a user
    drags it), and with the exact blend as the baseline in the same run; inference alone
    and the cache's deviation from the exact blend; bake speed (exact blend, and the ONNX
    model file as baseline); 24 joints, hidden 512, K = 8, one onnxruntime thread. The same
    figures, prefixed ``bundled_``, for the bundled model (hidden 256) on the generated
    session's character and strikes. Medians of ``args.repeat``."""
    from ..core.cached import max_relative_deviation
    from ..core.model import bundled_model_path
    from ..core.session import generate_session
    from .preview import live_model
    from .session import build_session
    frames, repeat = 300, max(args.repeat, 1)
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    build_bench_scene(scene, frames=frames)
    with tempfile.TemporaryDirectory() as folder:
        model = bench_model(scene, os.path.join(folder, "bench.onnx"))
        figures = _live_figures(scene, model, frames, repeat)
        cached = live_model(model, "cached")
        x = np.zeros((1, model.layout.in_dim), np.float32)
        d = np.full(1, 1.0, np.float32)
        for name, predictor in (("infer_cached_ms_p50", cached), ("infer_onnx_ms_p50", model),
                                ("infer_exact_ms_p50", live_model(model, "exact"))):
            predictor.predict(x, d)
            figures[name] = statistics.median(
                _median_ms(lambda p=predictor: p.predict(x, d), 100) for _ in range(repeat))
        figures["cached_max_rel_dev"] = max_relative_deviation(model, cached)
        figures["cached_bins"] = cached.bins
    figures.update(joints=model.layout.num_joints, hidden=model.hidden, sets=model.sets)
    if os.path.isfile(bundled_model_path()):
        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene
        take, info = generate_session(frames / (30.0 * 60.0), 0, 30.0)
        build_session(take, scene, info=info, report=console.quiet)
        figures.update(_live_figures(scene, load_model(bundled_model_path()), frames, repeat,
                                     prefix="bundled_"))
    console.figures(figures, args.json)
    return 0
